"""Geometry-first rut finding (lunarviz.rutfinding.geometry) on rendered scenes nobody tuned for.

Reduced-scale ``lunarviz demo`` renders with exact truth (``ground_truth/rut_ids.png``,
``ruts.json``): a horizon view under a high sun (sky in view, almost no wall shadows: the
image cue's worst case), and undisturbed ground (``--ruts 0``). The 24-scene benchmark at
scale 0.5 is ``bench/bench_rutfind.py``.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from lunarviz.reconstruct import ReconstructConfig, reconstruct
from lunarviz.rutfinding.noise import noise_at, noise_bins


def _truth(root):
    ids = cv2.imread(str(root / "ground_truth" / "rut_ids.png"), cv2.IMREAD_UNCHANGED)
    feats = {f["id"]: f for f in json.loads(
        (root / "ground_truth" / "ruts.json").read_text())["features"]}
    return ids, feats


def _ids_at(ids, uv):
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, ids.shape[1] - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, ids.shape[0] - 1)
    return ids[v, u]


@pytest.fixture(scope="module")
def horizon_high_sun(tmp_path_factory):
    from lunarviz.scenes.demo import make_demo

    root = tmp_path_factory.mktemp("hz") / "s"
    make_demo(root, seed=301, scale=0.3, horizon=True, sun_elev=65.0, yaw=12.0)
    return root


def test_tracks_under_a_high_sun_with_the_sky_in_view(horizon_high_sun):
    root = horizon_high_sun
    rec = reconstruct(root, ReconstructConfig(), write=True)
    ids, feats = _truth(root)
    tracks_true = [k for k, f in feats.items() if f["kind"] == "track"]
    assert len(tracks_true) == 2
    rep = rec.report
    assert rep["verdict"] == "ok", rep["verdict_reasons"]
    assert rep["rut"]["finder"] == "geometry"
    # the sky is no surface, and no rut lies on it
    assert rep["rut"]["surface"]["no_signal"] > 0.03
    assert rep["verdict_figures"]["rut_no_surface_fraction"] == 0.0
    # every reported track lies on a true track; both true tracks are found
    hit = _ids_at(ids, rec.uv)
    reported = [r for r in rec.ruts if r.kind == "track"]
    assert len(reported) == 2
    for r in reported:
        on = hit[rec.rut_id == r.id]
        assert np.isin(on, tracks_true).mean() > 0.8, r  # measured 0.86-0.98 at scale 0.3
    mask = rec.rut_mask
    for k in tracks_true:
        P = np.load(root / "ground_truth" / "points_mm.npy")
        near = (ids == k) & (np.linalg.norm(P, axis=2) <= 3500)
        assert mask[near].mean() > 0.6, k
    # points called rut are on a rut (a crater is a depression the truth lists)
    assert (hit[rec.in_rut] > 0).mean() > 0.88  # measured 0.92 here (scale 0.5 bench: 0.97)
    # ruts.json: every rut with its outline in the left image and its centreline
    out = json.loads((root / "output" / "ruts.json").read_text())
    assert len(out["ruts"]) == len(rec.ruts) and out["n_tracks"] == 2
    for r in out["ruts"]:
        assert r["outline_uv"] and len(r["outline_uv"][0]) >= 3
        assert r["n_points"] > 0 and r["depth_mm"]["median"] > 1.0
    t = [r for r in out["ruts"] if r["kind"] == "track"]
    assert all(len(r["centreline_mm"]) >= 5 and r["length_mm"] > 1000 for r in t)


def test_undisturbed_ground_has_no_track(tmp_path):
    from lunarviz.scenes.demo import make_demo

    root = tmp_path / "s"
    make_demo(root, seed=302, scale=0.3, ruts=0, horizon=True)
    rec = reconstruct(root, ReconstructConfig(), write=False)
    ids, feats = _truth(root)
    assert not [r for r in rec.ruts if r.kind == "track"]
    hit = _ids_at(ids, rec.uv)
    for r in rec.ruts:  # a depression must be one the truth lists (a crater)
        assert (hit[rec.rut_id == r.id] > 0).mean() > 0.5, r
    assert rec.report["verdict"] == "ok", rec.report["verdict_reasons"]


def test_no_rut_in_this_pair_is_an_answer(tmp_path, run_cli):
    from lunarviz.scenes.demo import make_demo

    root = tmp_path / "s"
    make_demo(root, seed=303, scale=0.25, ruts=0)
    # craters are depressions; leave them out so the pair has nothing to report
    (root / "session.toml").write_text(
        "[reconstruct.rutfind]\nmin_depression_area_mm2 = 1e12\n")
    code, out, err = run_cli("reconstruct", root, "--strict")
    assert code == 0, err
    assert "no rut in this pair" in out
    # the last line: ok, and how deep a rut would have had to be (the matcher's noise)
    last = out.strip().splitlines()[-1]
    assert last.startswith("verdict: ok; no rut in this pair (one ") and "mm deep" in last
    rep = json.loads((root / "output" / "report.json").read_text())
    assert rep["ruts"] == {"n_tracks": 0, "n_depressions": 0, "file": "ruts.json"}
    assert json.loads((root / "output" / "ruts.json").read_text())["ruts"] == []
    from lunarviz.cloud_io import read_ply

    ply = read_ply(root / "output" / "cloud.ply")
    assert len(ply["x"]) > 1000 and not ply["in_rut"].any() and not ply["rut_id"].any()
    near = np.sqrt(ply["x"] ** 2 + ply["y"] ** 2 + ply["z"] ** 2) < 2500
    assert np.nanmedian(np.abs(ply["depth_mm"][near])) < 1.0  # the ground, measured


def test_noise_bins_follow_the_range():
    # depth noise growing as Z^3 (faster than stereo's Z^2: the coarse far field), 10 % ruts
    rng = np.random.default_rng(0)
    z = rng.uniform(1500, 7000, 60_000)
    sigma = 0.5 * (z / 2000) ** 3
    d = rng.normal(0, sigma)
    d[:6000] += 15.0  # ruts: a minority of every bin
    zc, sc = noise_bins(z, d, a=1e-7)
    assert np.all(np.diff(sc) >= 0)
    got = noise_at(np.array([2000.0, 4000.0, 6500.0]), zc, sc)
    want = 0.5 * (np.array([2000.0, 4000.0, 6500.0]) / 2000) ** 3
    assert np.all(np.abs(got / want - 1) < 0.3), (got, want)
    # one a Z^2 fitted over all of it would be far off at both ends
    a = 1.4826 * np.median(np.abs(d / z**2))
    assert a * 6500.0**2 < 0.7 * want[2]


def test_quadratic_ground_is_recovered_through_ruts():
    from lunarviz.ground.terrain import fit_quadratic as _fit_quadratic
    from lunarviz.ground.terrain import quadratic_terms as _quadratic_terms

    # a cambered road: 30 mm of crown over 3 m, 0.5 mm noise, two ruts 12 mm deep (15 %)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1500, 1500, (40_000, 2))
    c_true = np.array([2.0, 1.5, -0.8, -13.3, 0.4, 2.1])  # mm, metres in
    h = _quadratic_terms(xy) @ c_true + rng.normal(0, 0.5, len(xy))
    rut = (np.abs(xy[:, 0] - 400) < 75) | (np.abs(xy[:, 0] + 400) < 75)
    h[rut] -= 12.0
    c = _fit_quadratic(xy, h, scale=0.5)
    grid = rng.uniform(-1500, 1500, (1000, 2))
    err = _quadratic_terms(grid) @ (c - c_true)
    assert np.max(np.abs(err)) < 0.3  # the ruts do not pull the ground down


def test_ground_model_choice_is_reported_and_tracks_pair(horizon_high_sun):
    from dataclasses import replace

    from lunarviz.rutfinding.geometry import RutFindConfig

    base = ReconstructConfig()
    # flat demo ground: "auto" keeps the plane (a quadratic gains nothing), "quadratic" is used
    # when asked; the demo's tracks are 800 mm apart: the prior pairs them
    auto = reconstruct(horizon_high_sun, replace(base, rutfind=RutFindConfig(
        ground_model="auto", track_width_mm=800.0)), write=False)
    assert auto.report["rut"]["ground_model"] == "plane"
    tracks = [r for r in auto.ruts if r.kind == "track"]
    assert len(tracks) == 2 and tracks[0].pair == tracks[1].id and tracks[1].pair == tracks[0].id
    quad = reconstruct(horizon_high_sun, replace(base, rutfind=RutFindConfig(
        ground_model="quadratic")), write=False)
    assert quad.report["rut"]["ground_model"] == "quadratic"
    assert len(quad.report["rut"]["ground"]["quadratic_mm"]) == 6
    assert sum(r.kind == "track" for r in quad.ruts) == 2
    none = reconstruct(horizon_high_sun, replace(base, rutfind=RutFindConfig(
        track_width_mm=2000.0)), write=False)
    assert all(r.pair is None for r in none.ruts)


def _smeared_pothole(floor_mm: float, near_row: int = 35, half: int = 6):
    """A depression's depth on a grid (rows: range falls downward, as a rover sees the
    ground), its near rim a step at ``near_row`` (cells above it are floor), averaged over
    +-``half`` rows the way a matching window averages it, unmeasured where the window
    straddles the step."""
    h, w = 60, 30
    true = np.zeros((h, w), np.float32)
    true[10:near_row, 5:25] = floor_mm
    k = 2 * half + 1
    meas = cv2.blur(true, (1, k), borderType=cv2.BORDER_REPLICATE)
    meas[near_row - 1:near_row + 1] = np.nan  # no convergence right on the step
    Z = np.repeat((3000.0 - 20.0 * np.arange(h, dtype=np.float32))[:, None], w, axis=1)
    return true, meas, Z


@pytest.mark.parametrize("flip", [False, True])
def test_near_edge_moves_to_the_smeared_steps_half_height(flip):
    from lunarviz.rutfinding.edges import near_edge_to_step

    true, meas, Z = _smeared_pothole(40.0)
    mask = np.isfinite(meas) & (meas > 1.0) | (np.isnan(meas) & (true > 0))
    mask[33:37, 5:25] = True  # the unmeasured band is closed over, as refine_ruts does
    # the smear reaches 6 rows onto the ground in front of the rim
    assert mask[:, 10].nonzero()[0].max() == 35 + 5
    m, d, z = (mask[::-1], meas[::-1], Z[::-1]) if flip else (mask, meas, Z)
    out = near_edge_to_step(m, d, z, 0.5, reach=12)  # flip: upside down, near side above
    if flip:
        out = out[::-1]
    rows = [out[:, c].nonzero()[0].max() for c in range(8, 22)]
    assert all(abs(r - 34) <= 1 for r in rows), rows  # the last floor row is 34
    # the far side (the visible far wall) is not touched
    assert all(out[:, c].nonzero()[0].min() == mask[:, c].nonzero()[0].min()
               for c in range(8, 22))


def test_near_edge_leaves_a_shallow_rut_alone():
    from lunarviz.rutfinding.edges import near_edge_to_step

    # 1.6 mm floor, 1 mm threshold: half the floor is below the threshold, nothing to move
    true, meas, Z = _smeared_pothole(1.6)
    mask = np.isfinite(meas) & (meas > 1.0)
    out = near_edge_to_step(mask, meas, Z, 0.5, reach=12)
    assert np.array_equal(out, mask)


def test_a_potholes_hidden_near_wall_does_not_spill_onto_the_ground(tmp_path):
    """A 40 mm pothole on a horizon view: its near wall is hidden from the camera and the
    fine matcher smears the step onto the ground in front of the rim. The near edge goes
    back to the step (``RutFindConfig.near_edge_step``); without it 34 % of the points
    called rut here lie on the ground (point precision 0.658; 0.851 with it)."""
    from lunarviz.scenes.demo import make_demo

    root = tmp_path / "s"
    make_demo(root, seed=304, scale=0.25, ruts=0, depression="pothole", horizon=True)
    ids, feats = _truth(root)
    pothole = [k for k, f in feats.items() if f["source"] == "pothole"]
    assert len(pothole) == 1
    P = np.load(root / "ground_truth" / "points_mm.npy")
    near = np.linalg.norm(P, axis=2) <= 3500  # NaN (sky) compares False
    rec = reconstruct(root, ReconstructConfig(), write=False)
    u = np.clip(np.round(rec.uv[:, 0]).astype(int), 0, ids.shape[1] - 1)
    v = np.clip(np.round(rec.uv[:, 1]).astype(int), 0, ids.shape[0] - 1)
    called = rec.in_rut & near[v, u]
    # points called rut lie on the pothole (or a crater the truth lists)
    assert (ids[v, u][called] > 0).mean() >= 0.8
    # the pothole is still found, reported as a depression: only its near edge moved
    assert rec.rut_mask[(ids == pothole[0]) & near].mean() >= 0.6  # measured 0.75
    assert [r.kind for r in rec.ruts] == ["depression"]


def test_a_far_track_as_shallow_as_the_noise_is_not_reported(tmp_path):
    """A horizon view over rippled, undulating sand (scene 8 of bench_terrain at scale 0.3),
    with the ripples' field held to the gain rule alone (``min_cycles`` off: by default the
    field now comes in as periodic, and the far field then gives no such candidate): without
    ``min_track_snr`` the far field gives a third, 4.9 mm "track" at about the matcher's
    noise there; with it only the two true tracks are reported, the other one counted as
    below the noise and listed as a dropped record."""
    from lunarviz.ground.ripples import RippleFitConfig
    from lunarviz.rutfinding.geometry import RutFindConfig
    from lunarviz.scenes.demo import make_demo

    root = tmp_path / "s"
    make_demo(root, seed=309, scale=0.3, horizon=True, ripples=(8.0, 700.0), relief_mm=25.0)
    gain_only = RutFindConfig(ripples=RippleFitConfig(min_cycles=math.inf))
    rec = reconstruct(root, ReconstructConfig(rutfind=gain_only), write=False)
    ids, feats = _truth(root)
    tracks_true = [k for k, f in feats.items() if f["kind"] == "track"]
    reported = [r for r in rec.ruts if r.kind == "track"]
    assert len(tracks_true) == 2 and len(reported) == 2, [r.depth_mm for r in reported]
    hit = _ids_at(ids, rec.uv)
    for r in reported:  # each on a true track (0.77 and more here; the far-field one: none)
        assert np.isin(hit[rec.rut_id == r.id], tracks_true).mean() > 0.6, r
    n_noise = rec.report["rut"]["noise"]["tracks_below_noise"]
    assert n_noise >= 1
    # ... and listed in ruts.json's `dropped` with its figures: here the far end of true track
    # 2 (3.7-4.4 m, 4.9 mm at 1.8 x the sigma there), split from its reported near part
    noise = [d for d in rec.report["rut"]["dropped"]
             if d["reason"] == "below_noise" and d["was"] == "track"]
    assert len(noise) == n_noise and all(d["depth_over_sigma"] < 3.0 for d in noise), noise
    P = np.load(root / "ground_truth" / "points_mm.npy")
    for d in noise:
        poly = [np.round(np.asarray(p)).astype(np.int32) for p in d["outline_uv"]]
        inside = cv2.fillPoly(np.zeros(ids.shape, np.uint8), poly, 1) > 0
        assert inside.sum() > 50, d
        far = np.nanmedian(np.linalg.norm(P[inside], axis=1))
        assert far > 3500 and abs(d["range_mm"] - far) < 0.1 * far, (d, far)
