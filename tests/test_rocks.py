"""Rocks end to end: a rendered scene with boulders (``lunarviz demo --rocks``, exact truth in
ground_truth/rocks.json, rock_ids.png and class_ids.png), reconstructed with the default
pipeline: the large boulder in view is reported as a rock (ruts.json ``rocks``: outline in the
left image and on the ground, height above the ground model, area), every rock reported lies
on a true rock, no rock is reported as a rut or a depression, and the cloud marks the rocks'
points as their own class (``in_rut`` = 4), kept out of the ground.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from lunarviz.cloud_io import read_ply


@pytest.fixture(scope="module")
def boulders(tmp_path_factory, run_cli_module):
    from lunarviz.scenes.demo import make_demo

    root = tmp_path_factory.mktemp("rocks") / "s"
    make_demo(root, seed=401, scale=0.3, ruts=0, rocks=12)
    # the craters are depressions: leave them out, so the cloud is the coarse pass's
    (root / "session.toml").write_text(
        "[reconstruct.rutfind]\nmin_depression_area_mm2 = 1e12\n")
    code, out, err = run_cli_module("reconstruct", root, "--strict")
    return root, code, out, err


@pytest.fixture(scope="module")
def run_cli_module():
    from lunarviz.cli import main

    def run(*args):
        import contextlib
        import io

        o, e = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
            try:
                code = main([str(a) for a in args])
            except SystemExit as ex:
                code = ex.code if isinstance(ex.code, int) else 1
        return code, o.getvalue(), e.getvalue()

    return run


def _raster(polys, shape, value=1):
    m = np.zeros(shape, np.uint8)
    for p in polys:
        cv2.fillPoly(m, [np.round(np.asarray(p)).astype(np.int32)], value)
    return m


def test_boulders_are_rocks_not_ruts(boulders):
    root, code, out, err = boulders
    assert code == 0, err
    assert out.strip().splitlines()[-1].startswith("verdict: ok; no rut in this pair")
    gt = root / "ground_truth"
    truth = {r["id"]: r for r in json.loads((gt / "rocks.json").read_text())["rocks"]}
    rock_ids = cv2.imread(str(gt / "rock_ids.png"), cv2.IMREAD_UNCHANGED)
    classes = cv2.imread(str(gt / "class_ids.png"), cv2.IMREAD_UNCHANGED)
    doc = json.loads((root / "output" / "ruts.json").read_text())
    assert doc["ruts"] == [] and doc["rocks"]
    # the 177 mm boulder 1.9 m away (35 mm above the ground) is one of them
    big = rock_ids == 1
    assert truth[1]["size_mm"] > 150 and big.sum() > 1000
    hits = []
    for r in doc["rocks"]:
        assert r["kind"] == "rock" and r["outline_uv"] and r["outline_xy_mm"]
        m = _raster(r["outline_uv"], rock_ids.shape) > 0
        # every reported rock lies on a true rock (boulders or pebbles, class 2)
        assert (classes[m] == 2).mean() > 0.6, r  # measured 0.8
        if (m & big).sum() > 0.3 * big.sum():
            hits.append(r)
    assert len(hits) == 1
    (r,) = hits
    assert abs(r["height_mm"] - truth[1]["height_mm"]) < 0.25 * truth[1]["height_mm"]  # 30.2 / 34.8
    assert 3000 < r["area_mm2"] < 30000
    # the cloud: the rocks' points are class 4, neither rut nor ground, on the true rock
    ply = read_ply(root / "output" / "cloud.ply")
    code4 = ply["in_rut"] == 4
    assert code4.sum() > 50 and not (ply["in_rut"] == 1).any()
    u = np.clip(np.round(ply["u"][code4]).astype(int), 0, classes.shape[1] - 1)
    v = np.clip(np.round(ply["v"][code4]).astype(int), 0, classes.shape[0] - 1)
    assert (classes[v, u] == 2).mean() > 0.6
    # depths of the rock's points are heights above the ground (negative), the ground's ~0
    assert np.median(ply["depth_mm"][code4]) < -10.0
    assert abs(np.median(ply["depth_mm"][ply["in_rut"] == 0])) < 0.5
    rep = json.loads((root / "output" / "report.json").read_text())
    assert rep["counts"]["rock_points"] == int(code4.sum())
    assert rep["ground_model"]["n_rocks"] == len(doc["rocks"])


def test_the_viewer_lists_the_rocks_beside_the_ruts(boulders):
    """The viewer's rut panel, with no rut chosen, says what ruts.json holds that is not a rut:
    here each rock with its height and area, as ruts.json gives them."""
    from lunarviz.viewer.data import load_session_output
    from lunarviz.session import open_session
    from lunarviz.viewer.panels import SET_ASIDE_SHOWN, rut_markdown

    root, code, _, _ = boulders
    assert code == 0
    rocks = json.loads((root / "output" / "ruts.json").read_text())["rocks"]
    assert rocks
    data = load_session_output(open_session(root))
    assert [d["kind"] for d in data.set_aside[:len(rocks)]] == ["rock"] * len(rocks)
    text = rut_markdown(None, data)
    assert "Also in ruts.json (not ruts):" in text
    for r in rocks[:SET_ASIDE_SHOWN]:
        assert (f"rock {r['id']}: {r['height_mm']:.0f} mm high, {r['area_mm2'] / 100:.0f} cm²"
                in text), text
