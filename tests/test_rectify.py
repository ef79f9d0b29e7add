"""Rectification: a synthetic distorted rig (exact truth) and the real Curiosity Navcam pair."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.errors import CalibrationError, InputError
from lunarviz.stereo.features import FeatureConfig, match_pair
from lunarviz.stereo.rectify import rectify, rectify_calibrated, rectify_weak
from lunarviz.calibration.rig import make_rig

NAVCAM = Path(__file__).resolve().parent / "data" / "msl_navcam_stereo_sol1431"


def synthetic_rig(w=1296, h=972):
    """The paper's kind of rig: f ~ 1100 px here (half scale), 100 mm baseline, a small toe-in
    and vertical misalignment, and real-looking lens distortion on both cameras."""
    K1 = np.array([[1102.0, 0, 640.3], [0, 1098.5, 492.7], [0, 0, 1]])
    K2 = np.array([[1096.0, 0, 655.1], [0, 1095.2, 481.9], [0, 0, 1]])
    D1 = np.array([-0.21, 0.12, 0.0011, -0.0007, -0.03])
    D2 = np.array([-0.19, 0.09, -0.0009, 0.0012, -0.02])
    R, _ = cv2.Rodrigues(np.array([0.012, -0.035, 0.006]))
    T = np.array([-100.5, 1.3, 2.2])
    return make_rig(K1, D1, K2, D2, R, T, (w, h))


def project(rig, X, side):
    if side == "left":
        uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), rig.K1, rig.D1)
    else:
        uv, _ = cv2.projectPoints(X, cv2.Rodrigues(rig.R)[0], rig.T, rig.K2, rig.D2)
    return uv.reshape(-1, 2)


def random_points(rig, n=400, seed=0):
    """3D points in front of the rig (1.5-3 m) that land well inside both images."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.7, 0.7, n * 3), rng.uniform(-0.5, 0.5, n * 3),
                         np.ones(n * 3)]) * rng.uniform(1500, 3000, (n * 3, 1))
    w, h = rig.image_size
    ul, ur = project(rig, X, "left"), project(rig, X, "right")
    ok = np.all((ul > 60) & (ul < [w - 60, h - 60]) & (ur > 60) & (ur < [w - 60, h - 60]), axis=1)
    return X[ok][:n], ul[ok][:n], ur[ok][:n]


def test_calibrated_rows_agree_and_round_trip_is_exact():
    rig = synthetic_rig()
    rect = rectify_calibrated(rig)
    assert rect.mode == "calibrated" and rect.metric and rect.Q is not None
    X, ul, ur = random_points(rig)
    assert len(X) > 200
    rl, rr = rect.to_rectified(ul, "left"), rect.to_rectified(ur, "right")
    dy = np.abs(rl[:, 1] - rr[:, 1])
    assert dy.max() < 0.05, dy.max()
    # the raw pair is far from row-aligned: the test would catch an identity "rectification"
    assert np.median(np.abs(ul[:, 1] - ur[:, 1])) > 5.0
    # original pixel -> rectified -> original, both cameras
    for uv, side in ((ul, "left"), (ur, "right")):
        back = rect.to_original(rect.to_rectified(uv, side), side)
        assert np.abs(back - uv).max() < 0.01
    # P1, P2 act on the left-camera frame: projections equal the mapped pixels, triangulation
    # gives the 3D points back
    Xh = np.column_stack([X, np.ones(len(X))])
    p1 = Xh @ rect.P1.T
    assert np.abs(p1[:, :2] / p1[:, 2:] - rl).max() < 0.01
    Xt = rect.triangulate(rl, rr)
    assert np.abs(Xt - X).max() < 0.5  # mm at 1.5-3 m range, from 0.05 px row agreement
    # Q: (x, y, d) -> rectified left frame; R1^T back to the left-camera frame
    d = rl[:, 0] - rr[:, 0]
    q = np.column_stack([rl, d, np.ones(len(d))]) @ rect.Q.T
    Xq = (q[:, :3] / q[:, 3:]) @ rect.R1
    assert np.abs(Xq - X).max() < 0.5


def test_calibrated_maps_match_point_mapping():
    """The image warp and the point mapping agree: the map of a rectified pixel lands on the
    original pixel that to_original gives (so images and coordinates use one convention)."""
    rig = synthetic_rig()
    rect = rectify_calibrated(rig)
    mx, my = rect.maps[0], rect.maps[1]
    ys, xs = np.mgrid[100:900:97, 100:1200:131]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    from_map = np.column_stack([mx[ys.ravel(), xs.ravel()], my[ys.ravel(), xs.ravel()]])
    assert np.abs(rect.to_original(xy, "left") - from_map).max() < 0.01
    # original_at (what reconstruct's dense path uses) is that map lookup, on either side
    np.testing.assert_array_equal(rect.original_at(xs.ravel(), ys.ravel()), from_map)
    assert np.abs(rect.to_original(xy, "right")
                  - rect.original_at(xs.ravel(), ys.ravel(), "right")).max() < 0.01


def test_size_mismatch_is_a_calibration_error():
    rig = synthetic_rig()
    with pytest.raises(CalibrationError, match="1296x972"):
        rectify(np.zeros((480, 640), np.uint8), np.zeros((480, 640), np.uint8), rig)
    with pytest.raises(InputError, match="same size|must match"):
        rectify(np.zeros((480, 640), np.uint8), np.zeros((480, 600), np.uint8))


def _navcam():
    name = "B_524534514EDR_F0562034NCAM00280M_.jpeg"
    left = cv2.imread(str(NAVCAM / f"NL{name}"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(NAVCAM / f"NR{name}"), cv2.IMREAD_GRAYSCALE)
    assert left is not None and right is not None, f"Navcam pair not found in {NAVCAM}"
    return left, right


def test_weak_rectification_of_the_curiosity_navcam_pair():
    left, right = _navcam()
    # raw pair, measured the way the data README did (ORB + RANSAC F): ~2.4 px
    orb = FeatureConfig(detector="orb", max_features=10000)
    raw = match_pair(left, right, config=orb, rng=1)
    dy_raw = raw.xy_left[raw.inliers, 1] - raw.xy_right[raw.inliers, 1]
    assert raw.inliers.sum() > 1000
    assert 2.0 <= np.median(np.abs(dy_raw)) <= 2.8, np.median(np.abs(dy_raw))

    rect = rectify_weak(left, right, rng=0)
    assert rect.mode == "projective" and not rect.metric and "projective" in rect.assumptions
    assert rect.stats["inliers"] > 1000
    assert rect.stats["median_abs_dy_rectified_px"] <= 0.5
    # an independent check: fresh SIFT matches between the RECTIFIED images, new RANSAC seed
    rl, rr = rect.rectify_pair(left, right)
    valid = rect.valid_mask("left") & rect.rectify_mask(np.ones_like(left, bool), "left")
    after = match_pair(rl, rr, valid, None, FeatureConfig(), rng=7)
    dy = after.xy_left[after.inliers, 1] - after.xy_right[after.inliers, 1]
    assert after.inliers.sum() > 1000
    med = float(np.median(np.abs(dy)))
    print(f"navcam median |dy|: raw {np.median(np.abs(dy_raw)):.2f} px -> rectified {med:.3f} px")
    assert med <= 0.5
    # the disparities stay plausible (README: 13-33 px raw) and the map round trip is exact
    uv = raw.xy_left[raw.inliers][:200]
    assert np.abs(rect.to_original(rect.to_rectified(uv)) - uv).max() < 1e-6


def test_weak_modes_on_a_synthetic_textured_pair():
    """Intrinsics only: Hartley rectification + pose from the essential matrix; with the true
    baseline length as the assumption, triangulated points are metric. Nothing known: rows are
    aligned but the result is flagged projective."""
    from synth_stereo import plane_points, render, small_rig, texture

    rig = small_rig()
    tex = texture(seed=1)
    left, right = render(rig, "left", tex), render(rig, "right", tex)
    rect = rectify(left, right, rig, weak=True, rng=0)
    assert rect.mode == "weak_intrinsics" and rect.metric and rect.Q is None
    assert "assumed 100.0" in rect.assumptions
    assert rect.stats["median_abs_dy_rectified_px"] < 0.2
    R_est = np.array(rect.stats["R_est"])
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(R_est @ rig.R.T)[0]))
    assert angle < 0.2, angle
    # triangulate true correspondences through the weak geometry: metric within ~1 %
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(150, 650, 300), rng.uniform(150, 450, 300)])
    X = plane_points(rig, uv)
    ur, _ = cv2.projectPoints(X, cv2.Rodrigues(rig.R)[0], rig.T, rig.K2, rig.D2)
    rl, rr = rect.to_rectified(uv, "left"), rect.to_rectified(ur.reshape(-1, 2), "right")
    assert np.median(np.abs(rl[:, 1] - rr[:, 1])) < 0.2
    Xt = rect.triangulate(rl, rr)
    rel = np.linalg.norm(Xt - X, axis=1) / np.linalg.norm(X, axis=1)
    assert np.median(rel) < 0.01, np.median(rel)

    proj = rectify(left, right, None, rng=0)
    assert proj.mode == "projective" and not proj.metric and np.isnan(proj.baseline_mm)
    assert proj.stats["median_abs_dy_rectified_px"] < 0.2
    # the projective cameras reproduce the rectified correspondences
    pl = proj.to_rectified(uv, "left")
    pr = proj.to_rectified(ur.reshape(-1, 2), "right")
    Xp = proj.triangulate(pl, pr)
    h = np.column_stack([Xp, np.ones(len(Xp))])
    for P, x in ((proj.P1, pl), (proj.P2, pr)):
        q = h @ P.T
        # lens distortion is unmodelled in the projective mode, so allow a few px
        assert np.median(np.linalg.norm(q[:, :2] / q[:, 2:] - x, axis=1)) < 3.0
