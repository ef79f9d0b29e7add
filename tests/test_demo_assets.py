"""The bundled demo session (assets/demo, package data lunarviz/data/demo) is small, opens, and is
what the command makes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lunarviz.scenes import demo
from lunarviz.scenes.render import Renderer
from lunarviz.calibration.rig import load_rig
from lunarviz.session import open_session

ASSET = Path(__file__).resolve().parents[1] / "assets" / "demo"


def test_bundled_demo_is_small_and_opens():
    from lunarviz.userdata import bundled_demo_source, data_dir

    # shipped as package data (lunarviz/data/demo links here); served from a writable copy
    assert Path(str(bundled_demo_source())).resolve() == ASSET
    copy = demo.bundled_demo_path()
    assert copy == data_dir() / "demo" and not copy.resolve().is_relative_to(ASSET.parents[1])
    assert (copy / "left.png").read_bytes() == (ASSET / "left.png").read_bytes()
    total = sum(p.stat().st_size for p in ASSET.rglob("*") if p.is_file()
                and "output" not in p.relative_to(ASSET).parts)
    assert total <= 15 * 1024 * 1024, f"assets/demo is {total / 2**20:.1f} MB"
    s = open_session(ASSET)
    assert s.calibration is not None
    meta = json.loads((ASSET / "ground_truth" / "scene.json").read_text())
    assert meta["created_by"] == "lunarviz demo"
    rig = load_rig(s.calibration)
    true = demo.demo_rig(meta["scale"], meta["distort"]).rig
    for key in ("K1", "D1", "K2", "D2", "R", "T"):
        assert np.allclose(getattr(rig, key), getattr(true, key), atol=1e-9), key
    assert rig.image_size == true.image_size


def test_bundled_truth_matches_the_current_scene():
    meta = json.loads((ASSET / "ground_truth" / "scene.json").read_text())
    scene, cams = demo.make_scene(meta["seed"], meta["scale"], meta["distort"],
                                  meta["config"]["depths_mm"])
    depth = np.load(ASSET / "ground_truth" / "depth_mm.npy")
    h, w = depth.shape
    rng = np.random.default_rng(1)
    u, v = rng.integers(0, w, 2000), rng.integers(0, h, 2000)
    hits = Renderer(scene).cast(cams.left, u.astype(float), v.astype(float))
    assert np.max(np.abs(-hits.points_ground[:, 2] - depth[v, u])) < 1e-3
