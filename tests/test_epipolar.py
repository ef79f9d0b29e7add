"""Rectification through the cameras' own models (lunarviz.stereo.epipolar) and the epipolar
check: the linearized pair's rows and remap residual against the models, the pose
refinement against a known turn on a flat scene, the rectification record's geometry
(P1, P2, Q, point maps) against the models, and the check on the real Mastcam-Z 63 mm and
Navcam pairs (cropped products in tests/data/m20_stereo_pds_sol709_711, README there).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import m20_models as m20
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from lunarviz.calibration import camera_models as cm
from lunarviz.calibration.importer import rig_from_models
from lunarviz.calibration.rig import load_rig, save_rig
from lunarviz.stereo import epipolar as ep
from lunarviz.stereo.rectify import rectify

DATA = Path(__file__).resolve().parent / "data" / "m20_stereo_pds_sol709_711"
MCZ = ("ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG",
       "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG")
NAV = ("NLMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG",
       "NRMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG")


def _rig(pair: str):
    gl, gr, size = m20.PAIRS[pair]
    rig, _, _ = rig_from_models(cm.from_label(gl, size), cm.from_label(gr, size), size, pair)
    return rig


def _scene_points(model, size, ranges=(1.5, 3.0, 10.0, 40.0), n=(40, 30)):
    xs, ys = np.meshgrid(np.linspace(0, size[0] - 1, n[0]), np.linspace(0, size[1] - 1, n[1]))
    o, d = model.rays(np.column_stack([xs.ravel(), ys.ravel()]))
    return np.concatenate([o + r * d for r in ranges])


def _remap_errors(rect, P):
    """|map(linear pixel) - model pixel| (px) of points P for both cameras, where the map is
    read (bilinearly) away from its border."""
    out = []
    size = np.array(rect.image_size)
    for i, side in enumerate(("left", "right")):
        m, lin = rect.native.models[i], (rect.native.pair.left, rect.native.pair.right)[i]
        q, r = m.project(P), lin.project(P)
        inner = cv2.erode(rect.valid_mask(side).astype(np.uint8), np.ones((5, 5))) > 0
        ok = np.all(np.isfinite(q) & np.isfinite(r), 1)
        ok &= np.all((r >= 0) & (r <= size - 1), 1) & np.all((q >= 0) & (q <= size - 1), 1)
        ri = np.clip(np.round(np.nan_to_num(r)).astype(int), 0, size - 1)
        ok &= inner[ri[:, 1], ri[:, 0]]
        mx = map_coordinates(rect.maps[2 * i].astype(float), [r[ok, 1], r[ok, 0]], order=1)
        my = map_coordinates(rect.maps[2 * i + 1].astype(float), [r[ok, 1], r[ok, 0]], order=1)
        out.append(np.hypot(mx - q[ok, 0], my - q[ok, 1]))
    return out


# -------------------------------------------------------------------------- the maths


@pytest.mark.parametrize("pair", list(m20.PAIRS))
def test_linearized_pair_shares_rows_and_remaps_within_a_hundredth(pair):
    rig = _rig(pair)
    rect = ep.build(rig)
    lp = rect.native.pair
    np.testing.assert_allclose(lp.left.A, lp.right.A)
    np.testing.assert_allclose(lp.left.V, lp.right.V)
    h = lp.R_rect[0]
    b = rig.models[1].center - rig.models[0].center
    np.testing.assert_allclose(h, b / np.linalg.norm(b), atol=1e-12)  # H along the baseline
    P = _scene_points(rig.models[0], rig.image_size)
    yl, yr = lp.left.project(P)[:, 1], lp.right.project(P)[:, 1]
    assert np.nanmax(np.abs(yl - yr)) < 1e-6  # one row for a point in both
    errs = _remap_errors(rect, P)
    assert all(len(e) > 500 for e in errs)
    assert max(e.max() for e in errs) <= 0.01  # target: remap residual <= 0.01 px


def test_noncentral_cahvore_is_remapped_at_the_ground():
    """A CAHVORE whose entrance pupil moves by centimetres: the maps place each ray's point on
    the ground plane z = 0 of the rover frame (z down), where they are exact; off the ground
    the pupil's shift shows."""
    left = cm.from_label(m20.NAV_L, m20.NAV_SIZE)
    right = cm.from_label(m20.NAV_R, m20.NAV_SIZE)
    big = [cm.make_model("CAHVORE", dict(C=m.C, A=m.A, H=m.H, V=m.V, O=m.O, R=m.R,
                                          E=[0.02, -0.01, 0.005], mtype=2)) for m in (left, right)]
    assert not big[0].central
    rig, _, _ = rig_from_models(*big, m20.NAV_SIZE)
    rect = ep.build(rig)
    # rays of the left linear model down to the ground z = 0 (the rover stands on it)
    lin = rect.native.pair.left
    xs, ys = np.meshgrid(np.linspace(0, 1279, 30), np.linspace(500, 959, 15))
    o, d = lin.rays(np.column_stack([xs.ravel(), ys.ravel()]))
    G = o + ((0.0 - o[:, 2]) / d[:, 2])[:, None] * d
    assert np.all(d[:, 2] > 0) and np.allclose(G[:, 2], 0)
    e = _remap_errors(rect, G)[0]
    assert len(e) > 300 and e.max() <= 0.01
    near = o + 0.5 * d  # half a metre away, not on the ground: the pupil's parallax
    assert _remap_errors(rect, near)[0].max() > 0.05


def test_refinement_recovers_a_known_turn_on_a_flat_scene():
    """Matches of points on a flat ground (the case that makes a free relative pose
    ambiguous), seen by the left model and by the right model turned by 0.05 deg: the check
    starts from the unturned models, finds the turn and leaves no row offset; the baseline
    keeps its length and (nearly) its direction."""
    rig = _rig("mcz63")
    left, right = rig.models
    turn = cv2.Rodrigues(np.radians(0.05) * np.array([0.8, -0.5, 0.3]) / np.linalg.norm(
        [0.8, -0.5, 0.3]))[0]
    true_right = right.rotated(turn)
    # the ground z = 0 of the rover frame, where the left camera looks
    xs, ys = np.meshgrid(np.linspace(50, 1600, 25), np.linspace(50, 1150, 20))
    o, d = left.rays(np.column_stack([xs.ravel(), ys.ravel()]))
    G = o + ((0.0 - o[:, 2]) / d[:, 2])[:, None] * d
    uv_l, uv_r = left.project(G), true_right.project(G)
    ok = np.all((uv_r >= 0) & (uv_r <= np.array(rig.image_size) - 1), 1)
    uv_l, uv_r = uv_l[ok], uv_r[ok]
    assert len(uv_l) > 200
    f = ep.linearize(left, right, rig.image_size).f
    before = ep.build(rig)
    dy0 = before.native.to_rectified(uv_l, 0)[:, 1] - before.native.to_rectified(uv_r, 1)[:, 1]
    assert np.median(np.abs(dy0)) > 1.0  # a 0.05 deg turn at f 8581 px
    pr = ep.refine_right_pose(left, right, uv_l, uv_r, f)
    after = ep.build(rig, (left, pr.right))
    dy = after.native.to_rectified(uv_l, 0)[:, 1] - after.native.to_rectified(uv_r, 1)[:, 1]
    assert np.max(np.abs(dy)) < 0.05
    assert abs(np.linalg.norm(pr.right.center - left.center) - np.linalg.norm(
        right.center - left.center)) < 1e-12

    assert pr.baseline_deg < 0.01 and abs(pr.rotation_deg - 0.05) < 0.02
    assert pr.scale == 1.0


def test_rectification_record_agrees_with_the_models(tmp_path):
    rig = _rig("mcz63")
    rect = ep.build(rig)
    left, right = rig.models
    lp = rect.native.pair
    P = _scene_points(left, rig.image_size, ranges=(2.0, 4.0))
    M = rig.models_to_left()
    X = P @ M[:3, :3].T + M[:3, 3]  # the left-camera frame, mm
    for Pk, lin in ((rect.P1, lp.left), (rect.P2, lp.right)):
        h = np.column_stack([X, np.ones(len(X))]) @ Pk.T
        np.testing.assert_allclose(h[:, :2] / h[:, 2:], lin.project(P), atol=1e-6)
    # Q: (x, y, d) -> the rectified left frame, mm
    xl, xr = lp.left.project(P), lp.right.project(P)
    q = np.column_stack([xl, xl[:, 0] - xr[:, 0], np.ones(len(P))]) @ rect.Q.T
    Xr = q[:, :3] / q[:, 3:]
    np.testing.assert_allclose(Xr, X @ rect.R1.T, atol=1e-6 * np.abs(X).max())
    # point maps: original <-> rectified, both ways, both cameras
    for i, m in enumerate((left, right)):
        uv = m.project(P)
        xy = rect.to_rectified(uv, ("left", "right")[i])
        np.testing.assert_allclose(rect.to_original(xy, ("left", "right")[i]), uv, atol=1e-6)
    # the calibration file keeps the models: the same rectification from the file
    save_rig(rig, tmp_path / "calibration.yaml")
    again = ep.build(load_rig(tmp_path / "calibration.yaml"))
    for a, b in zip(again.maps, rect.maps):
        assert np.max(np.abs(a - b)) < 1e-3


# --------------------------------------------------------------- the real pairs (crops)


def _product_pair(names):
    from lunarviz.products import read_product

    prods = [read_product(DATA / n) for n in names]
    models = [cm.from_label(p.camera_model, p.size, where=str(p.path)) for p in prods]
    rig, _, _ = rig_from_models(*models, prods[0].size, "crop")
    return prods[0].image(), prods[1].image(), rig


def test_epipolar_check_on_the_real_mastcamz_63mm_pair():
    """Rectified from the models alone the pair keeps a ~4.3 px vertical offset (issue 21:
    4.2 px on the full frame); the check refines the right camera's pose and the offset of
    fresh matches on the pair rectified again is within the targets (median <= 0.2 px,
    p95 <= 0.6 px)."""
    left, right, rig = _product_pair(MCZ)
    rect = rectify(left, right, rig)
    c = rect.epipolar
    assert rect.native is not None and rect.metric and c is not None
    assert c.n > 200 and 3.0 < c.median_px < 6.0 and c.refined
    assert c.after_median_px <= 0.2 and c.after_p95_px <= 0.6
    assert 0.02 < c.rotation_deg < 0.1  # a small turn: ~0.5 mrad
    assert "refined from" in rect.assumptions
    xl, xr = ep.measure(rect, left, right, rng=1)
    dy = np.abs(xl[:, 1] - xr[:, 1])
    assert len(dy) > 200
    assert np.median(dy) <= 0.2 and np.percentile(dy, 95) <= 0.6
    assert rect.stats["epipolar"]["refined"] is True


def test_epipolar_check_on_the_real_navcam_pair_needs_no_refinement():
    left, right, rig = _product_pair(NAV)
    assert rig.models[0].kind == "CAHVORE" and rig.models[0].linearity == 0.0
    rect = rectify(left, right, rig)
    c = rect.epipolar
    assert c is not None and c.n > 200 and not c.refined
    assert c.median_px <= 0.2 and c.p95_px <= 0.6
