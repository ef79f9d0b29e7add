"""``lunarviz demo``'s scene options (issue 11, part 4): each changes what it should, and the
new truth (rut_ids.png, ruts.json, segment_ids.png) is exact, checked against the known
geometry and against rays cast afresh. Small renders (scale 0.2) keep the file fast."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from lunarviz import cli
from lunarviz.scenes import demo
from lunarviz.scenes.evaluate import evaluate, rut_detection
from lunarviz.scenes.render import Renderer

SCALE = 0.2


def _load(root, name):
    gt = root / "ground_truth"
    if name.endswith(".png"):
        return cv2.imread(str(gt / name), cv2.IMREAD_UNCHANGED)
    if name.endswith(".npy"):
        return np.load(gt / name)
    return json.loads((gt / name).read_text())


def _to_ground(res, P_cam):
    cam = res.cameras.left
    return np.asarray(P_cam, float) @ cam.R_cam_ground + cam.C_ground


def _horizon_row(cam, u: float) -> float:
    """Row where the plane z_G = 0's vanishing line crosses column ``u``."""
    w, h = cam.size
    v = np.linspace(-h, 2 * h, 6001)
    dz = cam.ray_directions(np.full_like(v, u), v)[:, 2]
    i = int(np.flatnonzero(np.diff(np.sign(dz)) != 0)[0])
    return float(np.interp(0.0, [dz[i + 1], dz[i]], [v[i + 1], v[i]]))


def _expected_ids(scene, features, Pg):
    """The id each G point gets from the listed features' footprints, in listing order."""
    out = np.zeros(len(Pg), np.int64)
    x, y = Pg[:, 0], Pg[:, 1]
    names = [tr.name for tr in scene.tracks]
    for f in features:
        if f["kind"] == "track":
            inside = scene.track_footprint(names.index(f["name"]), x, y)
        elif f["source"] == "crater":
            inside = scene.crater_footprint(int(f["name"].split()[-1]) - 1, x, y)
        else:
            inside = scene.depression_footprint(x, y)
        out[inside & (out == 0) & np.isfinite(x)] = f["id"]
    return out


@pytest.fixture(scope="module")
def horizon(tmp_path_factory):
    """Mast view with the far field and a black sky, tracks yawed 30 deg, a pothole."""
    return demo.make_demo(tmp_path_factory.mktemp("horizon"), seed=7, scale=SCALE,
                          horizon=True, yaw_deg=30.0, depression="pothole")


@pytest.fixture(scope="module")
def bright(tmp_path_factory):
    """Bright sky, a high sun, tracks curving right with R = 4 m."""
    return demo.make_demo(tmp_path_factory.mktemp("bright"), seed=8, scale=SCALE,
                          horizon=True, sky="bright", sun_elev_deg=65.0, curve_mm=4000.0)


@pytest.fixture(scope="module")
def bare(tmp_path_factory):
    """No track at all, a footprint."""
    return demo.make_demo(tmp_path_factory.mktemp("bare"), seed=9, scale=SCALE, ruts=0,
                          depression="footprint")


@pytest.fixture(scope="module")
def same(tmp_path_factory):
    """One track whose floor is as bright as the ground, under a high sun."""
    return demo.make_demo(tmp_path_factory.mktemp("same"), seed=10, scale=SCALE, ruts=1,
                          rut_albedo="same", sun_elev_deg=65.0)


# --------------------------------------------------------------------------- horizon, sky


def test_horizon_top_rows_are_black_sky_without_depth(horizon):
    root = horizon.root
    depth = _load(root, "depth_mm.npy")
    pts = _load(root, "points_mm.npy")
    left = cv2.imread(str(root / "left.png"), cv2.IMREAD_GRAYSCALE)
    h, w = depth.shape
    cam = horizon.cameras.left
    for u in (0, w // 2, w - 1):
        vh = _horizon_row(cam, u)
        assert 0.05 * h < vh < 0.3 * h, vh  # ~18 deg pitch: the sky in the top rows
        above = np.arange(0, int(math.floor(vh - 1.5)))
        below = np.arange(int(math.ceil(vh + 2.0)), h)
        assert np.isnan(depth[above, u]).all() and np.isnan(pts[above, u]).all()
        assert np.isfinite(depth[below, u]).all(), u
    sky = np.isnan(depth)
    assert sky[:3].all() and not sky[-3:].any()
    # no pinholes: below the first ground pixel of a column everything is ground (the far
    # field joins the height field without a gap)
    first = np.argmax(~sky, axis=0)
    assert not (sky & (np.arange(h)[:, None] >= first[None, :])).any()
    # black sky: read noise only (sigma 1 DN, clipped at 0)
    assert left[sky].mean() < 1.0 and np.percentile(left[sky], 99) <= 3
    assert 90 < np.median(left[~sky]) < 130
    meta = _load(root, "ruts.json")["camera"]
    assert meta == {"pitch_deg": 18.0, "mast_height_mm": 1500.0, "horizon": True}
    assert _load(root, "scene.json")["options"]["horizon"] is True


def test_far_field_reaches_the_horizon_flat(horizon):
    depth = _load(horizon.root, "depth_mm.npy")
    pts = _load(horizon.root, "points_mm.npy")
    h, w = depth.shape
    u = w // 2
    vh = _horizon_row(horizon.cameras.left, u)
    v = int(math.ceil(vh + 3))
    rng_mm = np.linalg.norm(pts[v, u])
    # 3 px below the vanishing line (f = 440 px) the ray dips 6.8 mrad: ~220 m at 1.5 m
    assert 100e3 < rng_mm < 400e3, rng_mm
    assert abs(depth[v, u]) < 1e-3  # the far field is the plane itself
    # the ground is continuous up the column: range grows monotonically toward the horizon
    col = np.linalg.norm(pts[v:, u], axis=1)
    assert np.all(np.diff(col) < 0)


def test_bright_sky_is_smooth_bright_and_has_no_depth(bright):
    depth = _load(bright.root, "depth_mm.npy")
    left = cv2.imread(str(bright.root / "left.png"), cv2.IMREAD_GRAYSCALE).astype(float)
    sky = np.isnan(depth)
    assert sky[:3].all() and sky.mean() > 0.05
    assert left[sky].mean() > 140
    rows = np.flatnonzero(sky.all(axis=1))
    # nearly textureless: neighbouring pixels differ by the sensor noise only (~2.5 DN)
    assert np.std(np.diff(left[rows], axis=1)) < 5.0
    # brightest toward the horizon
    assert left[rows[-1]].mean() > left[rows[0]].mean()


# --------------------------------------------------------------------------- track layout


def test_yaw_turns_the_track_centreline(horizon):
    feats = {f["name"]: f for f in _load(horizon.root, "ruts.json")["features"]}
    assert feats["left"]["kind"] == "track" and feats["right"]["kind"] == "track"
    for name in ("left", "right"):
        Pg = _to_ground(horizon, feats[name]["centreline_mm"])
        assert len(Pg) > 20
        xy = Pg[:, :2] - Pg[:, :2].mean(axis=0)
        d = np.linalg.svd(xy, full_matrices=False)[2][0]
        d *= np.sign(d[1])
        # yaw +30 deg: along-track direction (-sin 30, cos 30) in G
        ang = math.degrees(math.atan2(-d[0], d[1]))
        assert abs(ang - 30.0) < 0.3, (name, ang)
        # a straight line: residuals across it below a tenth of a millimetre
        assert np.abs(xy @ np.array([-d[1], d[0]])).max() < 0.1
        assert feats[name]["length_mm"] > 1000
    # the pair stays 800 mm apart
    a = _to_ground(horizon, feats["left"]["centreline_mm"])[:, :2]
    b = _to_ground(horizon, feats["right"]["centreline_mm"])[:, :2]
    n = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert abs((b.mean(0) - a.mean(0)) @ n - 800.0) < 0.5


def _circle(xy):
    """Least-squares circle (Kasa): centre, radius."""
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    sol = np.linalg.lstsq(A, (xy**2).sum(1), rcond=None)[0]
    c = sol[:2]
    return c, math.sqrt(sol[2] + c @ c)


def test_curve_gives_concentric_arcs_of_the_radius(bright):
    feats = {f["name"]: f for f in _load(bright.root, "ruts.json")["features"]}
    centres = []
    for name, radius in (("left", 4400.0), ("right", 3600.0)):  # R = 4000 -/+ 400 mm
        Pg = _to_ground(bright, feats[name]["centreline_mm"])
        assert len(Pg) > 20 and feats[name]["length_mm"] > 1500
        c, r = _circle(Pg[:, :2])
        assert abs(r - radius) < 0.01 * radius, (name, r)
        centres.append(c)
        assert c[0] > 0  # curving toward +x
    assert np.linalg.norm(centres[0] - centres[1]) < 20.0


def test_high_sun_casts_almost_no_wall_shadows(bright):
    ids = _load(bright.root, "segment_ids.png")
    left = cv2.imread(str(bright.root / "left.png"), cv2.IMREAD_GRAYSCALE).astype(float)
    floor = left[ids > 0]
    assert len(floor) > 500
    # at 65 deg a <= 18 mm wall's shadow reaches < 8.4 mm onto the 110 mm floor (the 25 deg
    # default: ~39 mm); shadowed floor is at the ambient level (~0.13 of the lit floor)
    assert np.mean(floor < 0.5 * np.median(floor)) < 0.04


def test_ruts_zero_is_undisturbed_ground_with_a_footprint(bare):
    root = bare.root
    feats = _load(root, "ruts.json")["features"]
    assert not [f for f in feats if f["kind"] == "track"]
    assert not _load(root, "rut_mask.png").any()
    assert not _load(root, "segment_ids.png").any()
    assert _load(root, "segments.json")["segments"] == []
    (fp,) = [f for f in feats if f["source"] == "footprint"]
    assert fp["kind"] == "depression" and 10 <= fp["depth_mm"]["min"] <= 25
    assert 280 <= fp["length_mm"] <= 320 and 110 <= fp["width_mm"] <= 130
    ids = _load(root, "rut_ids.png")
    depth = _load(root, "depth_mm.npy")
    d = depth[ids == fp["id"]]
    assert len(d) == fp["visible_px"] > 300
    # flat-bottomed at its nominal depth (floor roughness ~0.3 mm RMS), walls shallower
    assert abs(np.percentile(d, 75) - fp["depth_mm"]["max"]) < 1.0
    assert d.max() < fp["depth_mm"]["max"] + 1.5 and d.min() > -1.0
    # its outline polygon encloses its pixels
    poly = np.array(fp["outline_uv"], np.int32)
    vs, us = np.nonzero(ids == fp["id"])
    inside = [cv2.pointPolygonTest(poly, (float(u), float(v)), True) > -1.5
              for u, v in zip(us, vs)]
    assert np.mean(inside) > 0.99
    # the truth still scores: no rut anywhere, so an empty prediction is right everywhere
    r = rut_detection(np.zeros_like(ids, bool), root)
    assert r["pred_px"] == 0 and r["required"] >= 1 and r["found_required"] == 0


def test_rut_albedo_same_floor_is_lit_like_the_ground(same):
    """The floor's grey level follows the ground's texture only: the floor/ground ratio of
    mean grey equals the ratio of the texture's albedo at the same points (the 400 mm
    albedo patches alone move it by several %), so shading adds no cue either."""
    root = same.root
    seg = _load(root, "segment_ids.png")
    ids = _load(root, "rut_ids.png")
    depth = _load(root, "depth_mm.npy")
    Pg = _to_ground(same, _load(root, "points_mm.npy").reshape(-1, 3)).reshape(*seg.shape, 3)
    left = cv2.imread(str(root / "left.png"), cv2.IMREAD_GRAYSCALE).astype(float)
    tracks = [f for f in _load(root, "ruts.json")["features"] if f["kind"] == "track"]
    assert [f["name"] for f in tracks] == ["left"]
    # flat ground at the same distances (rows), away from every feature
    band = np.zeros_like(seg, bool)
    band[np.flatnonzero((seg > 0).any(axis=1))] = True
    ground = band & (ids == 0) & (np.abs(depth) < 0.6) & ~cv2.dilate(
        (ids > 0).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    floor = seg > 0
    assert floor.sum() > 500 and ground.sum() > 5000
    grey = left[floor].mean() / left[ground].mean()
    alb = (same.scene.albedo_at(Pg[floor][:, 0], Pg[floor][:, 1], 1.0).mean()
           / same.scene.albedo_at(Pg[ground][:, 0], Pg[ground][:, 1], 1.0).mean())
    assert abs(grey / alb - 1.0) < 0.01, (grey, alb)


def test_rut_albedo_option_is_the_only_albedo_cue():
    """Same seed, same texture: "darker" multiplies the floor's albedo by exactly 0.88 (walls
    in between), "same" leaves it alone; the geometry is identical."""
    a, _ = demo.make_scene(seed=4, ruts=1, sun_elev_deg=40.0)
    b, _ = demo.make_scene(seed=4, ruts=1, sun_elev_deg=40.0, rut_albedo="same")
    assert np.array_equal(a.heights_mm, b.heights_mm)
    rng = np.random.default_rng(0)
    t = rng.uniform(1200, 3000, 5000)
    for lat, ratio in ((rng.uniform(-50, 50, len(t)), 0.88), (rng.uniform(90, 500, len(t)), 1.0)):
        xy = a.track_point(-400.0 + lat, t)
        r = a.albedo_at(xy[:, 0], xy[:, 1]) / b.albedo_at(xy[:, 0], xy[:, 1])
        # (texels clipped at the albedo's floor of 0.25 keep their value)
        assert np.median(np.abs(r - ratio)) < 1e-3 and np.mean(np.abs(r - ratio) < 0.01) > 0.97


def test_ruts_three_and_four_are_parallel_tracks_beside_the_pair():
    s3, _ = demo.make_scene(seed=2, ruts=3)
    s4, _ = demo.make_scene(seed=2, ruts=4, yaw_deg=-20.0)
    assert [tr.name for tr in s3.tracks] == ["left", "right", "T3"]
    assert [tr.offset_mm for tr in s4.tracks] == [-400.0, 400.0, 1200.0, -1200.0]
    assert {s.rut for s in s4.segments} == {0, 1, 2, 3}
    # each track's depth steps: its segments' floors are at their depths (G's z = -depth)
    for sc in (s3, s4):
        for seg in sc.segments[::3]:
            t = np.linspace(*seg.y_range_mm, 9)[1:-1]
            xy = sc.track_point(seg.x_centre_mm, t)
            assert (sc.segment_index(xy[:, 0], xy[:, 1], 4.0) == sc.segments.index(seg)).all()


# --------------------------------------------------------------------------- exact truth


@pytest.mark.parametrize("which", ["horizon", "bright", "bare"])
def test_rut_ids_agree_with_rays_cast_afresh(which, request):
    res = request.getfixturevalue(which)
    ids = _load(res.root, "rut_ids.png")
    feats = _load(res.root, "ruts.json")["features"]
    mask = _load(res.root, "rut_mask.png")
    assert ids.dtype == np.uint8 and ids.shape == mask.shape
    assert sorted(np.unique(ids[ids > 0]).tolist()) == [f["id"] for f in feats]
    for f in feats:
        assert f["visible_px"] == int((ids == f["id"]).sum()) >= demo.MIN_FEATURE_PX
        assert f["kind"] in ("track", "depression") and len(f["outline_uv"]) >= 3
    track_ids = [f["id"] for f in feats if f["kind"] == "track"]
    assert np.array_equal(mask > 0, np.isin(ids, track_ids))
    h, w = ids.shape
    rng = np.random.default_rng(3)
    # random pixels plus every feature's pixels' neighbourhood (the edges are the hard part)
    near = np.argwhere(cv2.dilate((ids > 0).astype(np.uint8), np.ones((5, 5))) > 0)
    pick = np.vstack([np.stack([rng.integers(0, h, 3000), rng.integers(0, w, 3000)], 1),
                      near[rng.permutation(len(near))[:3000]]])
    v, u = pick[:, 0], pick[:, 1]
    hits = Renderer(res.scene).cast(res.cameras.left, u.astype(float), v.astype(float))
    exp = _expected_ids(res.scene, feats, hits.points_ground)
    assert np.array_equal(ids[v, u], exp)


@pytest.mark.parametrize("which", ["horizon", "bright"])
def test_segment_ids_floor_is_at_the_segment_depth_and_evaluate_uses_it(which, request):
    res = request.getfixturevalue(which)
    seg = _load(res.root, "segment_ids.png")
    depth = _load(res.root, "depth_mm.npy")
    doc = _load(res.root, "segments.json")
    assert doc["segment_ids_inset_mm"] == 5.0
    segs = doc["segments"]
    assert len(segs) == 14
    assert seg.max() <= len(segs)
    for s in segs:
        d = depth[seg == s["segment_id"]]
        assert len(d) > 5, s["name"]
        # floor roughness (halved) and grousers: within 0.6 mm of the nominal depth
        assert np.abs(d - s["depth_mm"]).max() < 0.6, s["name"]
    h, w = depth.shape
    V, U = np.mgrid[0:h, 0:w]
    ok = np.isfinite(depth)
    uv = np.column_stack([U[ok], V[ok]]).astype(float)
    out = evaluate(uv, depth[ok] + 0.25, res.root)
    assert out["n_floor"] == int((seg > 0).sum())
    assert abs(out["median_abs_mm"] - 0.25) < 1e-3
    assert all(r["n"] > 0 for r in out["segments"])


def test_rut_detection_scores_masks_in_the_working_range(horizon):
    root = horizon.root
    ids = _load(root, "rut_ids.png")
    pts = _load(root, "points_mm.npy")
    rng_mm = np.linalg.norm(pts, axis=2)
    inr = np.isfinite(rng_mm) & (rng_mm <= 3500)
    perfect = rut_detection(ids > 0, root)
    assert perfect["iou"] == 1.0 and perfect["precision"] == 1.0 and perfect["recall"] == 1.0
    assert perfect["feature_recall"] == 1.0
    assert perfect["true_px"] == int(((ids > 0) & inr).sum())
    # pixels beyond 3.5 m (and the sky) do not count on either side
    far_claim = (ids > 0) | ~inr
    assert rut_detection(far_claim, root)["iou"] == 1.0
    # only the left track: it is found, the rest is not
    left = next(f for f in _load(root, "ruts.json")["features"] if f["name"] == "left")
    r = rut_detection(ids == left["id"], root)
    found = {f["name"]: f["found"] for f in r["features"] if f["required"]}
    assert found.pop("left") is True and not any(found.values())
    assert r["precision"] == 1.0 and 0 < r["recall"] < 1
    # a mask over everything: recall 1, precision = the ruts' share of the in-range pixels
    r = rut_detection(np.ones_like(ids, bool), root)
    assert r["recall"] == 1.0 and abs(r["precision"] - r["true_px"] / inr.sum()) < 1e-12
    with pytest.raises(Exception, match="pred_mask"):
        rut_detection(np.zeros((3, 3), bool), root)
    pothole = [f for f in r["features"] if f["source"] == "pothole"]
    assert len(pothole) == 1 and pothole[0]["required"]


def test_pothole_is_deep_steep_and_away_from_the_tracks(horizon):
    feats = _load(horizon.root, "ruts.json")["features"]
    (p,) = [f for f in feats if f["source"] == "pothole"]
    assert 36 <= p["depth_mm"]["max"] <= 44 and 300 <= p["width_mm"] <= 450
    ids = _load(horizon.root, "rut_ids.png")
    depth = _load(horizon.root, "depth_mm.npy")
    d = depth[ids == p["id"]]
    assert abs(np.percentile(d, 90) - p["depth_mm"]["max"]) < 1.5
    sc = horizon.scene
    cx, cy = sc.config.depression_centre_mm
    s, _ = sc.rut_coordinates(np.array([cx]), np.array([cy]))
    assert s[0] > 0.5 * sc.config.rut_width_mm + 0.5 * p["width_mm"]
    centre_g = _to_ground(horizon, p["centreline_mm"])[0]
    assert np.allclose(centre_g, [cx, cy, -p["depth_mm"]["max"]], atol=0.05)


# --------------------------------------------------------------------------- defaults, input


def test_default_options_give_the_original_scene():
    base, cams = demo.make_scene(seed=1)
    explicit, cams2 = demo.make_scene(seed=1, horizon=False, sky="black", sun_elev_deg=25.0,
                                      sun_az_deg=60.0, yaw_deg=0.0, curve_mm=None, ruts=2,
                                      rut_albedo="darker", depression="none", rocks=0,
                                      ripples=None, relief_mm=0.0)
    assert np.array_equal(base.heights_mm, explicit.heights_mm)
    assert base.surface_mm is None and not base.config.boulders
    assert all(np.array_equal(a, b) for a, b in zip(base.albedo, explicit.albedo))
    assert base.config == explicit.config and base.far is None
    assert np.array_equal(cams.left.R_cam_ground, cams2.left.R_cam_ground)
    # the sun does not move the ground; the track layout is today's
    high, _ = demo.make_scene(seed=1, sun_elev_deg=65.0)
    assert np.array_equal(base.heights_mm, high.heights_mm)
    assert [tr.offset_mm for tr in base.tracks] == [-400.0, 400.0]
    assert not any(tr.bounded for tr in base.tracks)


def test_bad_options_are_one_line_and_exit_2(tmp_path, capsys):
    cases = [
        ["--ruts", "7"], ["--ruts", "-1"], ["--curve", "500"], ["--yaw", "120"],
        ["--sun-elev", "0"], ["--sun-elev", "95"], ["--sky", "green"],
        ["--depression", "hole"], ["--rut-albedo", "brighter"], ["--sun-az", "nan"],
    ]
    for i, args in enumerate(cases):
        assert cli.main(["demo", str(tmp_path / f"o{i}"), "--scale", "0.1", *args]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0], (args, err)
        flag = args[0]
        assert flag in err[0], (args, err)
    with pytest.raises(demo.InputError, match="--ruts: 7, expected 0-4"):
        demo.make_scene(ruts=7)
    with pytest.raises(demo.InputError, match="unexpected keyword"):
        demo.make_scene(ruts_n=2)
    # the flag spellings work as keyword arguments too
    opt = demo.SceneOptions.from_kwargs({"yaw": 10, "curve": 0, "sun_elev": 65, "sun_az": 5})
    assert opt == demo.SceneOptions(yaw_deg=10.0, sun_elev_deg=65.0, sun_az_deg=5.0)
    assert demo.SceneOptions.from_kwargs({}) == demo.SceneOptions()
