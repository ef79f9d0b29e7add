"""Weakly calibrated rectification with intrinsics (``--weak`` on a session with a calibration).

The demo scene is mostly a ground PLANE: its matches fit one homography to ~0.1 px, and the
planar pose has a twin (the other decomposition of that homography: baseline along the ground
normal, rotation ~3.8 deg off) that fits them almost as well. A single USAC_MAGSAC essential
matrix landed on it for the seed-42 scene at scale 0.25 (and seeds 31 and 5 at 0.5): the old
code gave a ground normal 79 deg off and a 22 mm median depth error there. The twin puts only
~50 % of the points in front of the cameras; the fix keeps the candidate (several estimators and
the homography decomposition, each refined) that passes cheirality.

Measured here (seed 42, scale 0.25; f = 550 px, so errors ~4x the full-scale ones), weak vs
calibrated: sparse median |depth - truth| 1.40 vs 1.39 mm, dense 0.94 vs 0.82 mm, ground normal
0.10 / 0.05 deg vs 0.03 deg; pose 0.006 deg rotation, 0.01 deg baseline direction off the truth.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.errors import GeometryError
from lunarviz.scenes.evaluate import evaluate
from lunarviz.reconstruct import ReconstructConfig, reconstruct
from lunarviz.stereo.rectify import rectify, rectify_weak
from lunarviz.calibration.rig import load_rig

TESTS = Path(__file__).parent


@pytest.fixture(scope="module")
def demo42(tmp_path_factory):
    """Seed 42 at scale 0.25: a scene where one MAGSAC essential matrix finds the twin."""
    from lunarviz.scenes.demo import make_demo

    root = tmp_path_factory.mktemp("weak42") / "s"
    make_demo(root, seed=42, scale=0.25)
    return root


def _pair(root):
    return cv2.imread(str(root / "left.png")), cv2.imread(str(root / "right.png"))


def _angles(rect, rig):
    """(rotation error, baseline direction error) in deg of a weak rectification vs a rig; the
    baseline from the right camera's centre (the null vector of P2, left-camera frame)."""
    rot = np.degrees(np.linalg.norm(cv2.Rodrigues(np.array(rect.stats["R_est"]) @ rig.R.T)[0]))
    c2 = np.linalg.svd(rect.P2)[2][-1]
    c2 = c2[:3] / c2[3]
    c2_true = -rig.R.T @ rig.T
    cos = c2 @ c2_true / (np.linalg.norm(c2) * np.linalg.norm(c2_true))
    return float(rot), float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def test_weak_pose_is_the_true_rig_not_the_planar_twin(demo42):
    left, right = _pair(demo42)
    rig = load_rig(demo42 / "calibration.yaml")
    truth = load_rig(demo42 / "ground_truth" / "rig.yaml")
    rect = rectify(left, right, rig, weak=True, rng=0)
    st = rect.stats
    assert rect.mode == "weak_intrinsics" and rect.metric and rect.Q is None
    rot, tdir = _angles(rect, truth)
    print(f"pose error: rotation {rot:.4f} deg, baseline direction {tdir:.3f} deg; {st}")
    assert rot < 0.05, rot  # measured 0.006 (the twin: 3.8)
    assert tdir < 0.5, tdir  # measured 0.01 (the twin: 86)
    # invariant: P1 is a valid camera (normalised det of its 3x3 part: 0.79 here, as
    # calibrated; the bug's P1 came from a wrong pose, 0 for a degenerate one)
    M = rect.P1[:, :3]
    assert abs(np.linalg.det(M)) / np.prod(np.linalg.norm(M, axis=1)) > 0.5
    assert rect.baseline_mm == pytest.approx(rig.baseline_mm)
    c2 = np.linalg.svd(rect.P2)[2][-1]
    assert np.linalg.norm(c2[:3] / c2[3]) == pytest.approx(rig.baseline_mm, rel=1e-6)
    assert st["front_fraction"] > 0.99
    # the planar twin exists on this scene and is what cheirality / the side-by-side
    # assumption rule out
    ru = st["runner_up"]
    if ru is not None and ru["baseline_deg"] > 10:
        assert ru["front_fraction"] < 0.9 or ru["baseline_tilt_deg"] > 45
    # true correspondences (ground-truth 3D points projected by the true rig) land on the same
    # rectified row and triangulate back to the truth
    P = np.load(demo42 / "ground_truth" / "points_mm.npy")
    h, w = P.shape[:2]
    ys, xs = np.mgrid[20:h - 20:23, 20:w - 20:29]
    X = P[ys.ravel(), xs.ravel()].astype(np.float64)
    X = X[np.all(np.isfinite(X), axis=1)]
    ul, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), truth.K1, truth.D1)
    ur, _ = cv2.projectPoints(X, cv2.Rodrigues(truth.R)[0], truth.T, truth.K2, truth.D2)
    rl, rr = rect.to_rectified(ul.reshape(-1, 2), "left"), rect.to_rectified(ur.reshape(-1, 2),
                                                                              "right")
    assert np.median(np.abs(rl[:, 1] - rr[:, 1])) < 0.05
    assert np.all(rl[:, 0] - rr[:, 0] > 0)  # disparities positive, as in the calibrated mode
    rel = np.linalg.norm(rect.triangulate(rl, rr) - X, axis=1) / np.linalg.norm(X, axis=1)
    assert np.median(rel) < 0.003, np.median(rel)
    # fresh matches between the rectified images: rows agree
    from lunarviz.stereo.features import FeatureConfig, match_pair

    gl, gr = rect.rectify_pair(cv2.cvtColor(left, cv2.COLOR_BGR2GRAY),
                               cv2.cvtColor(right, cv2.COLOR_BGR2GRAY))
    m = match_pair(gl, gr, rect.valid_mask("left"), None, FeatureConfig(), rng=7)
    dy = m.xy_left[m.inliers, 1] - m.xy_right[m.inliers, 1]
    assert m.inliers.sum() > 500 and np.median(np.abs(dy)) < 0.1


@pytest.fixture(scope="module")
def weak_sparse(demo42, tmp_path_factory):
    """A copy of the seed-42 scene reconstructed ``--weak --method sparse`` with its outputs
    written, once: (session, Reconstruction). The accuracy test reads the reconstruction, the
    report test its report.json (each ran the same reconstruction before)."""
    root = tmp_path_factory.mktemp("weak42_sparse") / "s"
    shutil.copytree(demo42, root)
    return root, reconstruct(root, ReconstructConfig(weak=True, method="sparse"), write=True)


@pytest.mark.parametrize("method", ["sparse", "dense"])
def test_weak_reconstruction_is_as_good_as_calibrated(demo42, method, request):
    ev = {}
    for weak in (False, True):
        if weak and method == "sparse":
            rec = request.getfixturevalue("weak_sparse")[1]
        else:
            rec = reconstruct(demo42, ReconstructConfig(weak=weak, method=method), write=False)
        ev[weak] = evaluate(rec.uv, rec.depth_mm, demo42, normal=rec.plane.normal)
    print(method, {k: {n: e[n] for n in ("median_abs_mm", "bias_mm", "normal_error_deg")}
                   for k, e in ev.items()})
    weak, cal = ev[True], ev[False]
    # old code, sparse: normal 79 deg, median 21.6 mm
    assert weak["normal_error_deg"] < min(1.0, cal["normal_error_deg"] + 0.3)  # 0.10 / 0.05
    assert weak["n_floor"] > 0.8 * cal["n_floor"]
    # measured sparse 1.40 vs 1.39 mm, dense 0.94 vs 0.82 mm
    assert weak["median_abs_mm"] < cal["median_abs_mm"] + 0.4
    assert abs(weak["bias_mm"]) < abs(cal["bias_mm"]) + 0.6


def _synthetic(normal=None):
    import sys

    sys.path.insert(0, str(TESTS))
    from synth_stereo import NORMAL, render, small_rig, texture

    rig = small_rig()
    tex = texture(seed=1)
    n = NORMAL if normal is None else normal
    return rig, render(rig, "left", tex, normal=n), render(rig, "right", tex, normal=n)


def test_a_plane_seen_on_one_side_is_refused():
    """A pure plane whose twin pose is also side by side and, on one half of the image, also
    in front of the cameras: the two poses fit every match, so the tool must refuse."""
    th = np.radians(60)  # a wall 60 deg to the side
    rig, left, right = _synthetic(np.array([-np.sin(th), 0.0, -np.cos(th)]))
    w, h = rig.image_size
    intr = (rig.K1, rig.D1, rig.K2, rig.D2)
    half = np.zeros((h, w), bool)
    half[:, : w // 2 - 20] = True
    with pytest.raises(GeometryError, match="consistent with a plane") as e:
        rectify_weak(left, right, intr, 100.0, mask_left=half, rng=0)
    assert "\n" not in str(e.value)
    # the whole image breaks the tie (the twin puts ~half the points behind the cameras)
    rect = rectify_weak(left, right, intr, 100.0, rng=0)
    assert _angles(rect, rig)[0] < 0.1


def test_the_45_degree_ground_plane_is_solved():
    """The demo's geometry without relief: the twin's baseline lies along the ground normal,
    so cheirality (and the side-by-side assumption) rule it out even on half the image."""
    rig, left, right = _synthetic()
    w, h = rig.image_size
    for cols in (np.s_[:, : w // 2 - 20], np.s_[:, w // 2 + 20:]):
        mask = np.zeros((h, w), bool)
        mask[cols] = True
        rect = rectify_weak(left, right, (rig.K1, rig.D1, rig.K2, rig.D2), 100.0,
                            mask_left=mask, rng=0)
        rot, tdir = _angles(rect, rig)
        assert rot < 0.1 and tdir < 1.0, (rot, tdir)


def test_no_parallax_and_swapped_images_are_refused():
    rig, left, right = _synthetic()
    with pytest.raises(GeometryError, match="no parallax"):
        rectify(left, left, rig, weak=True, rng=0)
    with pytest.raises(GeometryError, match="swapped"):
        rectify(right, left, rig, weak=True, rng=0)


def test_cli_refuses_a_degenerate_pair_in_one_line(demo42, tmp_path, run_cli):
    root = tmp_path / "s"
    shutil.copytree(demo42, root)
    shutil.copy(root / "left.png", root / "right.png")  # no parallax at all
    code, out, err = run_cli("reconstruct", root, "--weak", "--method", "sparse")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no parallax" in lines[0] and "Traceback" not in err, err
    assert not (root / "output" / "cloud.ply").exists()
    assert not (root / "output" / "report.json").exists()


def test_report_records_the_pose_choice(weak_sparse):
    root = weak_sparse[0]
    rep = json.loads((root / "output" / "report.json").read_text())
    r = rep["rectification"]
    assert r["mode"] == "weak_intrinsics" and "assumed" in r["assumptions"]
    assert r["stats"]["front_fraction"] > 0.99
    assert r["stats"]["pose_source"] in ("USAC_MAGSAC", "USAC_ACCURATE", "LMEDS", "RANSAC",
                                         "homography")
