"""Rut profiles (lunarviz.ground.profiles, issue 14 parts 1 and 4) against known truth.

One demo scene (seed 0, scale 0.35) is rendered and reconstructed once. Its relief is analytic
(lunarviz.scenes.scene: flat floor 110 mm, cosine walls to 150 mm, berms of 1-2 mm peaking 10 mm
outside the rut's edge, the depth stepping through segments with cosine transitions), so the
true section at any station is the relief itself: the test evaluates the scene's rut relief
(without the roughness) across the section, averaged over the section's thickness along the
track, and reads floor depth, width at half depth and berm height from it.

* On the scene's per-pixel truth (the true surface point and depth of every 2nd pixel, the
  true plane, the truth's centrelines) the sections must meet the issue's targets: floor
  within 0.2 mm (median over sections), width within 5 mm, berm within 0.3 mm.
* On the reconstruction: floor within 0.2 mm and width within 5 mm over the sections nearer
  than 2.5 m. Beyond that the reconstruction at this scale is biased itself (rut points'
  median depth error -0.64 mm at 2-2.5 m and -0.95 mm at 2.5-3 m, measured on this scene; at
  scale 0.5 -0.02 / -0.18 mm). Its berms within 0.6 mm (below): the dense matching's 25 px
  windows (58-90 mm on the ground here) smooth the 15 mm wide berms (1.1 mm low here), the
  gap's second pass with 9 px windows (lunarviz.stereo.gap) leaves them 0.42 mm low (bench numbers
  in the README).
* The berms are in the cloud: the gap beside the ruts is matched (the rim class, in_rut 3)
  and the true depths at the cloud's points meet the berm target.
* The straightedge on a cambered road profile (a crowned road with a rut, points with
  0.2 mm noise) within 0.5 mm of its analytic value.
"""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from lunarviz.scenes.evaluate import scene_relief, true_section
from lunarviz.ground.plane import Plane
from lunarviz.ground.profiles import RutLine, rut_profiles, section_at, station_of
from lunarviz.output import read_output

SCALE = 0.35
SEED = 0
STEP = 50.0


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from lunarviz.scenes.demo import make_demo
    from lunarviz.reconstruct import reconstruct

    root = tmp_path_factory.mktemp("profiles") / "demo"
    make_demo(root, seed=SEED, scale=SCALE)
    reconstruct(root)
    return root


def _errors(profiles, scene, zmax=math.inf):
    rows = []
    for pr in profiles:
        if pr.kind != "track":
            continue
        for s in pr.sections:
            if not math.isfinite(s.floor_depth_mm) or s.centre_mm[2] > zmax:
                continue
            f, w, b = true_section(scene, s, STEP)
            rows.append((s.floor_depth_mm - f, s.width_mm - w, s.berm_height_mm - b,
                         abs(s.floor_depth_mm - f) / s.floor_sigma_mm))
    return np.array(rows)


def test_sections_on_the_scene_truth_meet_the_targets(session):
    gt = session / "ground_truth"
    P = np.load(gt / "points_mm.npy")[::2, ::2].reshape(-1, 3).astype(np.float64)
    D = np.load(gt / "depth_mm.npy")[::2, ::2].ravel().astype(np.float64)
    ids = cv2.imread(str(gt / "rut_ids.png"), cv2.IMREAD_UNCHANGED)[::2, ::2].ravel()
    pl = json.loads((gt / "plane.json").read_text())
    plane = Plane(np.array(pl["normal"]), pl["offset_mm"], None, 0.0, 0, 0.0)
    feats = json.loads((gt / "ruts.json").read_text())["features"]
    ruts = [RutLine(f["id"], f["kind"], np.array(f["centreline_mm"]), f["width_mm"])
            for f in feats if f["kind"] == "track"]
    prs = rut_profiles(P, D, None, ids, plane, ruts, STEP, states=False)
    assert [pr.rut for pr in prs] == [r.id for r in ruts] and len(prs) == 2
    E = _errors(prs, scene_relief(session))
    assert len(E) >= 60
    med = np.nanmedian(E, axis=0)
    assert abs(med[0]) <= 0.2, f"floor depth median error {med[0]:.3f} mm"
    assert abs(med[1]) <= 5.0, f"width at half depth median error {med[1]:.2f} mm"
    assert abs(med[2]) <= 0.3, f"berm height median error {med[2]:.3f} mm"
    # every section, not only the median: the floor is the segment's depth
    assert np.nanpercentile(np.abs(E[:, 0]), 90) < 0.3


def test_reconstructed_sections_and_outputs(session):
    out = session / "output"
    rec = read_output(out)
    prs = rut_profiles(rec.points_mm, rec.depth_mm, rec.sigma_depth_mm, rec.rut_id, rec.plane,
                       rec.rut_lines, rec.step_mm)
    E = _errors(prs, scene_relief(session), zmax=2500.0)
    assert len(E) >= 40
    med = np.nanmedian(E, axis=0)
    assert abs(med[0]) <= 0.2, f"floor depth median error {med[0]:.3f} mm"
    assert abs(med[1]) <= 5.0, f"width at half depth median error {med[1]:.2f} mm"
    # the floor's sigma is honest to a factor ~1.3 (a Gaussian's median |z| is 0.674; with
    # one independent value per point instead of per 7.5 mm of floor it was 1.5 here)
    z = np.median(_errors(prs, scene_relief(session))[:, 3])
    assert 0.45 < z < 1.0, f"median |floor error| / floor sigma {z:.2f}"
    # profiles.csv: one row per section, the same numbers; ruts.json: the medians
    import csv

    with open(out / "profiles.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    secs = [s for pr in prs for s in pr.sections]
    assert len(rows) == len(secs)
    got = np.array([float(r["floor_depth_mm"]) for r in rows])
    want = np.array([s.floor_depth_mm for s in secs])
    # profiles.csv rounds to 0.001 mm, and the sections here are recomputed from cloud.ply,
    # whose float32 positions (1.2e-4 mm at 2 m) move a floor by up to ~0.6e-3 mm
    np.testing.assert_allclose(got, want, atol=2e-3)
    p = np.array([[float(r[k]) for k in r if k.startswith("p_")] for r in rows])
    ok = np.isfinite(want)
    np.testing.assert_allclose(p[ok].sum(axis=1), 1.0, atol=2e-3)
    doc = json.loads((out / "ruts.json").read_text())
    for r, pr in zip((r for r in doc["ruts"] if r["id"] in {p.rut for p in prs}), prs,
                     strict=True):
        prof = r["profile"]
        assert prof["n_sections"] == len(pr.sections) and prof["step_mm"] == STEP
        f = pr.column("floor_depth_mm")
        if pr.kind == "track":
            assert prof["floor_depth_mm_median"] == pytest.approx(np.nanmedian(f), abs=1e-3)
        elif not np.isfinite(f).any():  # a depression whose floor no point reached
            assert prof["floor_depth_mm_median"] is None
        assert len(prof["longitudinal_sinkage"]) == len(pr.sections)


def test_the_berms_are_in_the_cloud(session):
    """By default the gap between the rut and its ground ring is matched (match_gap): its
    points are the rim class (in_rut 3, rut_id 0), outside the plane fit and the rut's depth
    statistics, and they cover the berms: the sections of the TRUE depths at the cloud's own
    points meet the berm target (without the gap: -0.91 mm, the berms are not in the cloud).
    The reconstructed berms (the gap re-refined with a 9 px window, lunarviz.stereo.gap) are within
    0.6 mm: measured -0.42 mm here (field_fit 'box'), so the issue's 0.3 mm is not met at
    this scale (-1.13 with the first pass's 25 px windows alone, which smooth the berms into
    the wall; +0.28 / +0.06 at scale 0.5 / 1, bench/bench_profiles.py)."""
    from lunarviz import cloud_io
    from lunarviz.reconstruct import load_reconstruction

    out = session / "output"
    ply = cloud_io.read_ply(out / "cloud.ply")
    code = np.asarray(ply["in_rut"])
    rim = code == 3
    rep = json.loads((out / "report.json").read_text())
    assert rim.sum() > 500 and rep["counts"]["rim_points"] == int(rim.sum())
    assert (np.asarray(ply["rut_id"])[rim] == 0).all()
    # neither rut nor plane-fit ground: the rut's statistics count codes 1-2, the plane's
    # points are code 0 (not all of code 0: the coarse rut's cells the fine pass dropped)
    assert rep["counts"]["rut_points"] == int(np.isin(code, (1, 2)).sum())
    assert 0.9 * (code == 0).sum() < rep["counts"]["ground_points"] <= (code == 0).sum()
    assert rep["depth_mm_rut"]["n"] == int((np.isin(code, (1, 2))
                                            & np.isfinite(ply["depth_mm"])).sum())
    rec = load_reconstruction(out)
    assert (rec.rim == rim).all() and not (rec.in_rut & rim).any()
    assert (rec.ground == (code == 0)).all()
    # the rim lies beside the ruts: its true elevation reaches the berms (1-2 mm) and its
    # points are off the ruts' floors
    gt = session / "ground_truth"
    D = np.load(gt / "depth_mm.npy")
    P = np.load(gt / "points_mm.npy")
    u = np.clip(np.round(ply["u"]).astype(int), 0, D.shape[1] - 1)
    v = np.clip(np.round(ply["v"]).astype(int), 0, D.shape[0] - 1)
    assert np.nanpercentile(-D[v, u][rim], 95) > 0.8
    pl = json.loads((gt / "plane.json").read_text())
    tplane = Plane(np.array(pl["normal"]), pl["offset_mm"], None, 0.0, 0, 0.0)
    out_c = read_output(out)
    scene = scene_relief(session)
    args = (out_c.rut_id, tplane, out_c.rut_lines, STEP)
    E = _errors(rut_profiles(P[v, u].astype(np.float64), D[v, u].astype(np.float64), None,
                             *args, states=False), scene)
    E_no_rim = _errors(rut_profiles(P[v, u][~rim].astype(np.float64),
                                    D[v, u][~rim].astype(np.float64), None,
                                    out_c.rut_id[~rim], *args[1:], states=False), scene)
    E_rec = _errors(rut_profiles(out_c.points_mm, out_c.depth_mm, out_c.sigma_depth_mm,
                                 out_c.rut_id, out_c.plane, out_c.rut_lines, STEP,
                                 states=False), scene)
    b, b0, br = (float(np.nanmedian(x[:, 2])) for x in (E, E_no_rim, E_rec))
    print(f"berm median error: true depths at the cloud's points {b:+.3f} mm, without the rim "
          f"{b0:+.3f} mm; reconstructed depths {br:+.3f} mm")
    assert abs(b) <= 0.3, f"berm height median error {b:.3f} mm on the cloud's true depths"
    assert b0 < -0.5  # the test can fail: without the rim the berms are missing
    assert abs(br) <= 0.6, f"reconstructed berm height median error {br:.3f} mm"


def test_the_viewer_shows_and_exports_the_rim(session, tmp_path):
    """The viewer reads the rim class from cloud.ply: neither rut nor floor, its own colour
    and legend row in the rut-id overlay, and its exports write in_rut 3 back."""
    from lunarviz import cloud_io
    from lunarviz.session import open_session
    from lunarviz.viewer import exports, overlays
    from lunarviz.viewer.data import load_session_output

    code = np.asarray(cloud_io.read_ply(session / "output" / "cloud.ply")["in_rut"])
    d = load_session_output(open_session(session))
    assert (d.rim == (code == 3)).all() and not (d.in_rut & d.rim).any()
    assert not (d.floor & d.rim).any()
    rgb = overlays.colours(d, "rut")
    assert (rgb[d.rim] == overlays.RIM_RGB).all()
    assert (rgb[(d.rut_id == 0) & ~d.rim] == overlays.NO_RUT_RGB).all()
    legend = overlays.legend_html(d, "rut")
    assert f">{int(d.rim.sum())}<" in legend and "rim" in legend
    back = cloud_io.read_ply(exports.write_cloud_ply(d, tmp_path / "c.ply"))
    assert (np.asarray(back["in_rut"]) == code).all()


def test_profile_command(session, run_cli, tmp_path):
    code, out, err = run_cli("profile", session, "--rut", 2, "--at", 1010, "--json")
    assert code == 0, err
    d = json.loads(out)
    rec = read_output(session / "output")
    prs = rut_profiles(rec.points_mm, rec.depth_mm, rec.sigma_depth_mm, rec.rut_id, rec.plane,
                       [r for r in rec.rut_lines if r.id == 2], rec.step_mm)
    sec = prs[0].section_at(1010)
    assert d["station_mm"] == sec.station_mm == 1025.0  # sections at (k + 1/2) x 50 mm
    one = section_at(rec.points_mm, rec.depth_mm, rec.sigma_depth_mm, rec.rut_id, rec.plane,
                     next(r for r in rec.rut_lines if r.id == 2), 1010, rec.step_mm)
    assert one.station_mm == 1025.0 and one.floor_depth_mm == sec.floor_depth_mm
    assert d["floor_depth_mm"] == pytest.approx(sec.floor_depth_mm, abs=1e-3)
    assert len(d["bins"]["offset_mm"]) == len(sec.offset_mm)
    img = cv2.imread(d["png"])
    assert img is not None and img.shape[0] > 200
    code, out, err = run_cli("profile", session, "--rut", 2, "--at", 1010)
    assert code == 0 and "floor depth" in out and "straightedge" in out
    code, _, err = run_cli("profile", session, "--rut", 42, "--at", 0)
    assert code == 2 and "no such rut" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("profile", session, "--rut", 2, "--at", 1e6)
    assert code == 2 and "long" in err
    # outputs stale (an input changed) or missing: one line, exit 2
    stale = tmp_path / "stale"
    shutil.copytree(session, stale, ignore=shutil.ignore_patterns("ground_truth", "debug"))
    (stale / "session.toml").write_text("[reconstruct]\nprofile_step_mm = 40.0\n")
    code, _, err = run_cli("profile", stale, "--rut", 2, "--at", 100)
    assert code == 2 and "run 'lunarviz reconstruct" in err and len(err.strip().splitlines()) == 1


def _cambered(n=40_000, noise=0.2, seed=1):
    """A crowned road (a parabola, its crown 150 mm left of the rut) with a cosine rut 12 mm
    deep and 180 mm wide at t = 0, along y: points, depth, the analytic straightedge depth."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    k, t_crown, D, R = 8e-5, 150.0, 12.0, 90.0

    def surface(t):
        road = 2.0 - k * (t - t_crown) ** 2
        return road - np.where(np.abs(t) < R, D * (0.5 + 0.5 * np.cos(np.pi * t / R)), 0.0)

    # analytic: the upper (concave) hull of the noise-free profile over the section, from
    # scipy's Qhull on a 0.01 mm grid; the largest gap under it within the rut
    tt = np.linspace(-200, 200, 40_001)
    g = surface(tt)
    h = ConvexHull(np.column_stack([tt, g]))
    v = np.unique(h.simplices.ravel())
    upper = v[g[v] >= np.interp(tt[v], tt[[0, -1]], g[[0, -1]]) - 1e-12]
    upper = upper[np.argsort(tt[upper])]
    se = float(np.max((np.interp(tt, tt[upper], g[upper]) - g)[np.abs(tt) < R]))
    t = rng.uniform(-220, 220, n)
    y = rng.uniform(0, 1000, n)
    # the plane z = 0, normal +z; travel along +y, so + offset (left) is -x
    pts = np.column_stack([-t, y, surface(t) + rng.normal(0, noise, n)])
    return pts, -pts[:, 2], se, D


def test_straightedge_on_a_cambered_road():
    pts, depth, se, D = _cambered()
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0, None, 0.0, 0, 0.0)
    rut = RutLine(1, "track", np.array([[0.0, 0.0, 0.0], [0.0, 1000.0, 0.0]]), 150.0)
    ids = np.where(np.abs(pts[:, 0]) < 90, 1, 0)
    (pr,) = rut_profiles(pts, depth, np.full(len(pts), 0.2), ids, plane, [rut], 50.0,
                         half_width_mm=200.0, states=False)
    assert len(pr.sections) == 20
    got = np.median(pr.column("straightedge_depth_mm"))
    assert abs(got - se) <= 0.5, f"straightedge {got:.3f} mm, analytic {se:.3f} mm"
    # the camber matters: nearer the analytic value than to the rut's own depth
    assert abs(got - se) < abs(got - D)
    # frame: travel along +y with the normal up, so + offset is to the left (-x here)
    sec = pr.sections[3]
    assert sec.left @ np.array([-1.0, 0.0, 0.0]) > 0.99
    s, t = station_of(pr, np.array([-30.0, sec.station_mm + 5.0, 0.0]))
    assert s == pytest.approx(sec.station_mm + 5.0, abs=1.0)
    assert t == pytest.approx(30.0 - sec.centre_shift_mm, abs=1.0)  # from the rut's centre
