"""``lunarviz reconstruct`` end to end on rendered demo sessions (exact ground truth).

Scale 0.5 (1296 x 972, f = 1100 px): one pixel of disparity is ~28 mm along the ground normal,
twice the full-scale figure, so the errors roughly double. Measured here on seed 3, dense with
the true rut mask: median |depth - truth| 0.46 mm on rut-floor points, p95 1.54 mm, bias -0.04 mm,
ground normal 0.004 deg off, state right for 99.5 % of points > 1 mm from a band edge;
per-segment medians within 0.1 mm near the rover, up to 1.0 mm on the far, narrow segments;
plain SGBM on the same points: median 3.9 mm. When the image-based rut extraction finds no
rut the pipeline falls back to a depth-based rut (tested below).
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from lunarviz.cloud_io import read_ply
from lunarviz.scenes.evaluate import evaluate
from lunarviz.reconstruct import ReconstructConfig, reconstruct


@pytest.fixture(scope="module")
def demo_small(demo_seed5_025):
    """The demo of seed 5 at scale 0.25, the run's one render of it (conftest.demo_seed5_025,
    shared with test_rut): read-only, the ``session`` fixture copies it."""
    return demo_seed5_025


@pytest.fixture
def session(demo_small, tmp_path):
    dst = tmp_path / "session"
    shutil.copytree(demo_small, dst)
    return dst


def test_cli_outputs_schema_and_skip(session, run_cli):
    code, out, err = run_cli("reconstruct", session)
    assert code == 0, err
    o = session / "output"
    for name in ("cloud.ply", "points.csv", "ground.json", "report.json"):
        assert (o / name).is_file()
    assert (o / "debug" / "disparity.png").is_file()
    assert (o / "debug" / "rectified_left.png").is_file()
    assert any(p.name.startswith("rut_") for p in (o / "debug").iterdir())
    ply = read_ply(o / "cloud.ply")
    for key in ("x", "y", "z", "red", "green", "blue", "u", "v", "depth_mm", "sigma_depth_mm",
                "state", "condition", "hardness_kgcm2", "hardness_lo_kgcm2",
                "hardness_hi_kgcm2", "flags", "in_rut"):
        assert key in ply, key
    assert ply["x"].dtype == np.float32 and ply["red"].dtype == np.uint8
    # int32, not short/ushort: Open3D's tensor reader skips those (tests/test_cloud_readers.py)
    assert ply["state"].dtype == np.int32 and ply["flags"].dtype == np.int32
    n = len(ply["x"])
    rep = json.loads((o / "report.json").read_text())
    assert rep["counts"]["points"] == n > 1000
    assert set(rep["timings_s"]) >= {"rut", "rectify", "match", "triangulate", "measure"}
    header = (o / "points.csv").read_text().splitlines()
    assert header[0].startswith("u,v,x_mm,y_mm,z_mm,depth_mm,sigma_depth_mm,state,condition,"
                                "hardness_kgcm2")
    assert len(header) == n + 1
    # states in the CSV are names; conditions letters
    row = header[1 + int(np.argmax(ply["in_rut"]))].split(",")
    assert row[8] == "" or row[8].isalpha()
    g = json.loads((o / "ground.json").read_text())
    truth = json.loads((session / "ground_truth" / "plane.json").read_text())
    ang = np.degrees(np.arccos(min(1.0, abs(np.dot(g["normal"], truth["normal"])))))
    assert ang < 0.5
    # fresh -> skip; --force redoes
    code, out, err = run_cli("reconstruct", session)
    assert code == 0 and "up to date" in out
    code, out, err = run_cli("reconstruct", session, "--force")
    assert code == 0 and "up to date" not in out
    # sparse method runs too
    code, out, err = run_cli("reconstruct", session, "--method", "sparse")
    assert code == 0, err
    assert json.loads((o / "report.json").read_text())["method"] == "sparse"


def _bad(run_cli, session, message):
    code, out, err = run_cli("reconstruct", session)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert not (session / "output").exists()


def test_bad_inputs(session, run_cli):
    (session / "left.png").write_bytes(b"not an image")
    _bad(run_cli, session, "not an image file")
    img = cv2.imread(str(session / "right.png"))
    cv2.imwrite(str(session / "left.png"), cv2.resize(img, (100, 80)))
    _bad(run_cli, session, "same size")
    cv2.imwrite(str(session / "left.png"), cv2.resize(img, (100, 80)))
    cv2.imwrite(str(session / "right.png"), cv2.resize(img, (100, 80)))
    _bad(run_cli, session, "calibration is for")
    (session / "left.png").unlink()
    _bad(run_cli, session, "no left image")


def test_too_few_ground_points(session, run_cli):
    (session / "session.toml").write_text("[reconstruct]\nmin_ground_points = 100000000\n"
                                          "rut_mask_file = 'ground_truth/rut_mask.png'\n")
    _bad(run_cli, session, "ground points")


def _truth_at(root, uv):
    truth = cv2.imread(str(root / "ground_truth" / "rut_mask.png"), 0) > 0
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, truth.shape[1] - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, truth.shape[0] - 1)
    return truth[vi, ui]


def test_geometry_finder_finds_the_ruts(demo_small):
    rec = reconstruct(demo_small, ReconstructConfig(), write=False)
    rep = rec.report["rut"]
    assert rep["finder"] == "geometry" and rep["n_tracks"] == 2, rep["source"]
    tracks = [r.id for r in rec.ruts if r.kind == "track"]
    on = _truth_at(demo_small, rec.uv)
    in_track = np.isin(rec.rut_id, tracks)
    # points called track are on the true ruts, and the true ruts' points are called track;
    # the rim class (in_rut 3: matched in the gap between rut and ring, called neither rut
    # nor ground, ReconstructConfig.match_gap) is left out of the recall
    assert on[in_track].mean() > 0.95
    told = ~rec.rim if rec.rim is not None else np.ones(len(on), bool)
    assert in_track[on & told].mean() > 0.85
    # each track is long and about a wheel wide (the demo: 150 mm at the ground level)
    for r in rec.ruts:
        if r.kind == "track":
            assert r.length_mm > 1500 and 90 < r.width_mm < 200, r


def test_image_finder_and_its_depth_fallback(demo_small):
    rec = reconstruct(demo_small, ReconstructConfig(rut_finder="image"), write=False)
    assert rec.report["rut"]["source"].startswith("depth") or rec.report["rut"]["source"] == "image"
    on = _truth_at(demo_small, rec.uv)
    # points called rut are mostly on the true rut
    assert on[rec.in_rut].mean() > 0.8


def test_accuracy_scale_half(tmp_path):
    from lunarviz.scenes.demo import make_demo

    root = tmp_path / "s"
    make_demo(root, seed=3, scale=0.5)
    cfg = ReconstructConfig(rut_mask_file="ground_truth/rut_mask.png")
    rec = reconstruct(root, cfg, write=False)
    ev = evaluate(rec.uv, rec.depth_mm, root, rec.plane.normal, rec.soil.state_code)
    print({k: v for k, v in ev.items() if k != "segments"})
    assert ev["n_floor"] > 5000  # stride 2: ~9700 floor points
    assert ev["median_abs_mm"] < 0.4  # measured 0.21 (0.46 before Lanczos rectification)
    assert ev["p95_abs_mm"] < 1.5  # measured 0.80
    assert abs(ev["bias_mm"]) < 0.2  # measured +0.0004
    assert ev["normal_error_deg"] < 0.05  # measured 0.005
    assert ev["state_agreement"] > 0.95  # measured 0.996
    # each segment judged as one area (its median depth, x = that median), as the paper
    # judges a region (the two-state 5.8 / 9 mm floors are the hard ones): measured 13 of 14
    assert ev["segments_area_state_ok"] >= ev["segments_with_points"] - 1
