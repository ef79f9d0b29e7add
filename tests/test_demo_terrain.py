"""``lunarviz demo``'s terrain like real terrain (issue 20, part 6): boulders, sand ripples,
metre-scale relief with a slope, a pothole in deep shadow, and the truth that goes with them
(depth_below_surface_mm.npy, class_ids.png, rock_ids.png, rocks.json, shadow_mask.png).

The figures are measured from the rendered truth (the per-pixel points and depths) and the
left image, against what was asked for. Two small renders (scale 0.15) keep the file fast."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from lunarviz import cli
from lunarviz.errors import InputError
from lunarviz.scenes import demo
from lunarviz.scenes.evaluate import evaluate, point_classes

SCALE = 0.15
RIPPLES = (5.0, 250.0)
RELIEF_MM = 40.0


def _truth(root) -> dict:
    gt = root / "ground_truth"
    out = {n: np.load(gt / f"{n}.npy") for n in ("depth_mm", "depth_below_surface_mm",
                                                  "points_mm")}
    for n in ("class_ids", "rock_ids", "segment_ids", "shadow_mask", "rut_ids", "rut_mask"):
        out[n] = cv2.imread(str(gt / f"{n}.png"), cv2.IMREAD_UNCHANGED)
    for n in ("rocks", "segments", "scene", "plane", "ruts"):
        out[n] = json.loads((gt / f"{n}.json").read_text())
    out["left"] = cv2.imread(str(root / "left.png"), cv2.IMREAD_GRAYSCALE)
    return out


def _ground_points(res, P_cam) -> np.ndarray:
    cam = res.cameras.left
    return np.asarray(P_cam, np.float64) @ cam.R_cam_ground + cam.C_ground


@pytest.fixture(scope="module")
def rippled(tmp_path_factory):
    """30 boulders in rippled sand, the two tracks."""
    res = demo.make_demo(tmp_path_factory.mktemp("rippled"), seed=21, scale=SCALE, rocks=30,
                         ripples=RIPPLES)
    return res, _truth(res.root)


@pytest.fixture(scope="module")
def undulating(tmp_path_factory):
    """40 mm of relief with a slope, a shadowed pothole (the sun lowered to 10 deg)."""
    res = demo.make_demo(tmp_path_factory.mktemp("undulating"), seed=22, scale=SCALE,
                         relief_mm=RELIEF_MM, depression="shadowed-pothole")
    return res, _truth(res.root)


def test_boulders_have_the_requested_sizes_and_heights(rippled):
    res, t = rippled
    rocks = t["rocks"]["rocks"]
    assert len(rocks) == 30 == len(res.scene.config.boulders)
    sizes = np.array([r["size_mm"] for r in rocks])
    assert sizes.min() >= 20.0 and sizes.max() <= 300.0
    assert np.median(sizes) < 60.0 and (sizes > 100).sum() <= 6  # many small, few large
    dbs, ids = t["depth_below_surface_mm"], t["rock_ids"]
    checked = 0
    for r in rocks:
        a, b, c = r["axes_mm"]
        assert a == pytest.approx(r["size_mm"] / 2, abs=1e-3) and b <= a and c < a
        # the meshed top is the ellipsoid's, sampled at the 5 mm grid nodes
        assert r["height_mm"] == pytest.approx(r["nominal_height_mm"], rel=0.1, abs=0.7)
        assert r["visible_px"] == int((ids == r["id"]).sum())
        if r["visible_px"] < 15:
            continue
        checked += 1
        # highest rendered point of the rock above the true undisturbed surface
        top = -float(np.nanmin(dbs[ids == r["id"]]))
        assert 0.85 * r["height_mm"] - 0.3 <= top <= r["height_mm"] + 0.05, r
        # its apex projects onto its own pixels (or next to them)
        u, v = np.rint(res.cameras.left.project(np.array([r["apex_ground_mm"]]))[0]).astype(int)
        win = ids[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3]
        assert (win == r["id"]).any(), r["id"]
    assert checked >= 8
    assert (t["class_ids"][ids > 0] == 2).all()


def test_boulders_stay_off_the_tracks(rippled):
    res, t = rippled
    scene = res.scene
    half = 0.5 * scene.config.rut_width_mm
    ring = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for b in scene.config.boulders:
        x = b.x_mm + 1.15 * b.a_mm * np.cos(ring)
        y = b.y_mm + 1.15 * b.a_mm * np.sin(ring)
        s, _ = scene.rut_coordinates(x, y)
        assert s.min() > half + 20.0  # clear of the floor, the walls and the berm's crest
    # no rock pixel on a rut floor, no rut pixel on a rock
    assert not (t["class_ids"][t["segment_ids"] > 0] == 2).any()
    assert not ((t["rock_ids"] > 0) & (t["rut_mask"] > 0)).any()


def test_ripple_amplitude_and_wavelength_from_the_truth_heights(rippled):
    """Heights of the visible undisturbed ground (G's z of the truth points) binned on a
    10 mm grid: the FFT's peak gives the crest spacing and direction, the spread the
    amplitude; crest-zone pixels stand high."""
    res, t = rippled
    cfg = res.scene.config
    P = _ground_points(res, t["points_mm"].reshape(-1, 3))
    cls = t["class_ids"].ravel()
    C = res.cameras.left.C_ground
    ok = np.isin(cls, (0, 3)) & np.isfinite(P[:, 0]) & (
        np.hypot(P[:, 0] - C[0], P[:, 1] - C[1]) < 3000.0)
    x, y, z = P[ok, 0], P[ok, 1], P[ok, 2]
    amp = 0.5 * (np.percentile(z, 99.5) - np.percentile(z, 0.5))
    assert amp == pytest.approx(RIPPLES[0], rel=0.15)
    g = 10.0
    ix, iy = ((x - x.min()) / g).astype(int), ((y - y.min()) / g).astype(int)
    grid = np.zeros((iy.max() + 1, ix.max() + 1))
    n = np.zeros_like(grid)
    np.add.at(grid, (iy, ix), z)
    np.add.at(n, (iy, ix), 1)
    have = n > 0
    grid[have] /= n[have]
    F = np.abs(np.fft.fft2(np.where(have, grid - grid[have].mean(), 0.0)))
    F[0, 0] = 0.0
    i, j = np.unravel_index(np.argmax(F), F.shape)
    ky, kx = np.fft.fftfreq(grid.shape[0], g)[i], np.fft.fftfreq(grid.shape[1], g)[j]
    assert 1.0 / np.hypot(kx, ky) == pytest.approx(RIPPLES[1], rel=0.06)
    ang = np.degrees(np.arctan2(ky, kx)) % 180.0
    assert min(abs(ang - cfg.ripple_angle_deg % 180.0),
               180.0 - abs(ang - cfg.ripple_angle_deg % 180.0)) < 5.0
    crest = cls[ok] == 3
    assert 0.25 < crest.mean() < 0.45  # above half the amplitude: ~1/3 of a period
    assert np.median(z[crest]) > np.median(z[~crest]) + 0.9 * RIPPLES[0]


def test_ruts_are_carved_below_the_undisturbed_surface(rippled, undulating):
    """On the plateau floors the depth below the true undisturbed surface is the segment's
    nominal depth (the roughness and the 0.15 mm grousers aside), where the depth below the
    plane is not; evaluate() scores against the former."""
    for res, t in (rippled, undulating):
        dbs, d = t["depth_below_surface_mm"], t["depth_mm"]
        off_plane = []
        for s in t["segments"]["segments"]:
            sel = t["segment_ids"] == s["segment_id"]
            if sel.sum() < 50:
                continue
            e = dbs[sel] - s["depth_mm"]
            assert abs(np.median(e)) < 0.05, s["name"]
            assert np.percentile(np.abs(e), 99) < 0.5, s["name"]
            assert s["true_median_depth_mm"] == pytest.approx(s["depth_mm"], abs=0.05)
            off_plane.append(abs(float(np.median(d[sel])) - s["depth_mm"]))
        assert max(off_plane) > 1.0  # the terrain moves the floors off the plane
        vs, us = np.nonzero(t["segment_ids"] > 0)
        depths = {s["segment_id"]: s["depth_mm"] for s in t["segments"]["segments"]}
        nominal = np.array([depths[k] for k in t["segment_ids"][vs, us]])
        ev = evaluate(np.column_stack([us, vs]).astype(float), nominal, res.root)
        assert ev["median_abs_mm"] < 0.15 and abs(ev["bias_mm"]) < 0.03


def test_relief_amplitude_and_slope(undulating):
    res, t = undulating
    cls, d = t["class_ids"], t["depth_mm"]
    ground = (cls == 0) & np.isfinite(d)
    z = -d.astype(np.float64)
    # the heights of the undisturbed ground, rid of the roughness (a 7 px median)
    zm = cv2.medianBlur(np.where(ground, z, 0.0).astype(np.float32), 5)[ground]
    peak = float(np.abs(zm).max())
    assert 0.6 * RELIEF_MM <= peak <= 1.05 * RELIEF_MM
    assert 0.15 * RELIEF_MM < float(np.sqrt(np.mean(zm**2))) < 0.6 * RELIEF_MM
    # metre-scale: neighbouring pixels (< 10 mm apart on the ground) differ by little
    h = np.where(ground, z, np.nan)
    step = np.abs(np.diff(h, axis=1))
    assert np.nanmedian(step) < 0.6
    tilt = t["plane"]["tilt_from_level_deg"]
    assert 0.5 <= tilt <= demo.MAX_SLOPE_DEG + 1e-9
    assert t["scene"]["config"]["relief_mm"] == RELIEF_MM


def test_shadowed_pothole_lies_in_deep_shadow(undulating):
    res, t = undulating
    f = [f for f in t["ruts"]["features"] if f["source"] == "shadowed-pothole"]
    assert len(f) == 1 and 45.0 <= f[0]["depth_mm"]["max"] <= 60.0
    pot = t["rut_ids"] == f[0]["id"]
    shadow = t["shadow_mask"] > 0
    assert shadow[pot].mean() > 0.8
    assert t["plane"]["sun_elevation_over_plane_deg"] < 15.0
    lit_ground = (t["class_ids"] == 0) & ~shadow
    dark = t["left"][pot & shadow].mean()
    assert dark < 0.25 * t["left"][lit_ground].mean()
    # ... darker than a cast shadow on open ground, which still gets all the ambient light
    open_shadow = (t["class_ids"] == 0) & shadow
    if open_shadow.sum() > 50:
        assert dark < 0.6 * t["left"][open_shadow].mean()
    # the mask agrees with shadow rays cast afresh at a few truth points
    from lunarviz.scenes.render import Renderer

    P = _ground_points(res, t["points_mm"].reshape(-1, 3))
    idx = np.random.default_rng(0).choice(np.flatnonzero(np.isfinite(P[:, 0])), 3000)
    lit = Renderer(res.scene).sunlit(P[idx])
    assert (lit == ~shadow.ravel()[idx]).mean() > 0.995


def test_class_ids_follow_the_legend(rippled):
    res, t = rippled
    cls = t["class_ids"]
    assert set(np.unique(cls)) <= {0, 1, 2, 3, 4, 255}
    assert {"0", "1", "2", "3", "4", "255"} == set(t["rocks"]["class_legend"])
    assert ((t["rut_mask"] > 0) == (cls == 1)).all()  # no rock lies in a track
    dep = [f["id"] for f in t["ruts"]["features"] if f["kind"] == "depression"]
    assert (cls[np.isin(t["rut_ids"], dep)] != 0).all()
    vs, us = np.nonzero(cls == 2)
    assert (point_classes(np.column_stack([us, vs]), res.root) == 2).all()
    cfg = t["scene"]["config"]
    assert cfg["ripple_amplitude_mm"] == RIPPLES[0] and len(cfg["boulders"]) == 30
    assert t["scene"]["options"]["rocks"] == 30


def test_terrain_options_are_validated(tmp_path, capsys):
    opt = demo.SceneOptions.from_kwargs({"rocks": 5, "ripples": "4,300", "relief": 20})
    assert opt == demo.SceneOptions(rocks=5, ripples=(4.0, 300.0), relief_mm=20.0)
    assert demo.SceneOptions.from_kwargs({"ripples": (0, 300), "rocks": 0}) == demo.SceneOptions()
    for kw, msg in (({"rocks": 300}, "--rocks: 300"), ({"rocks": 2.5}, "--rocks"),
                    ({"ripples": (20, 100)}, "amplitude 20 mm"),
                    ({"ripples": "5"}, "AMPLITUDE_MM,WAVELENGTH_MM"),
                    ({"ripples": (5, 10)}, "wavelength 10 mm"),
                    ({"relief": -1}, "--relief: -1"), ({"relief": float("nan")}, "--relief"),
                    ({"depression": "crater"}, "shadowed-pothole")):
        with pytest.raises(InputError, match=msg):
            demo.SceneOptions.from_kwargs(kw)
    code = cli.main(["demo", str(tmp_path / "d"), "--ripples", "5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--ripples" in err[0]
