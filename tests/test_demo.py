"""``lunarviz demo``: the rendered session's ground truth agrees with OpenCV's camera model and
with itself, and a seed reproduces the images exactly."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from lunarviz import cli
from lunarviz.scenes import demo
from lunarviz.scenes import scene as scene_mod
from lunarviz.scenes.render import Renderer
from lunarviz.calibration.rig import load_rig
from lunarviz.session import open_session

SCALE = 0.2
SEED = 5


@pytest.fixture(scope="module")
def plain(demo_seed5_020):
    """``make_demo(seed=SEED, scale=SCALE)``'s DemoResult, the run's one render of it
    (conftest.demo_seed5_020, shared with test_batch; read-only)."""
    assert (SEED, SCALE) == (5, 0.2)
    return demo_seed5_020


@pytest.fixture(scope="module")
def distorted(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo_distorted")
    return demo.make_demo(out, seed=SEED + 1, scale=SCALE, distort=True)


def _samples(root):
    with open(root / "ground_truth" / "samples.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_session_files_follow_the_contract(plain):
    root = plain.root
    s = open_session(root)
    assert s.calibration is not None and s.calibration.name == "calibration.yaml"
    rig = load_rig(s.calibration)
    w, h = rig.image_size
    assert (w, h) == (518, 389)
    assert abs(rig.baseline_mm - 100.0) < 1.0 and rig.T[0] < -99
    assert abs(rig.K1[0, 0] - 2200 * SCALE) < 1e-9
    left = cv2.imread(str(s.left), cv2.IMREAD_UNCHANGED)
    assert left.shape == (h, w) and left.dtype == np.uint8
    gt = s.ground_truth
    depth = np.load(gt / "depth_mm.npy")
    pts = np.load(gt / "points_mm.npy")
    assert depth.shape == (h, w) and depth.dtype == np.float32
    assert pts.shape == (h, w, 3) and pts.dtype == np.float32
    assert np.isfinite(depth).all(), "the ground must fill the whole frame"
    mask = cv2.imread(str(gt / "rut_mask.png"), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) == {0, 255}
    assert 0.03 < (mask > 0).mean() < 0.3
    # Rut pixels are below the plane, the rest is near it (roughness, berms, craters, rocks).
    assert np.median(depth[mask > 0]) > 4.0
    assert abs(np.median(depth[mask == 0])) < 0.3
    copy = load_rig(gt / "rig.yaml")
    for key in ("K1", "D1", "K2", "D2", "R", "T"):
        assert np.array_equal(getattr(copy, key), getattr(rig, key)), key


def test_depth_is_the_distance_below_the_true_plane(plain):
    gt = plain.root / "ground_truth"
    plane = json.loads((gt / "plane.json").read_text())
    n, d = np.array(plane["normal"]), plane["offset_mm"]
    assert abs(np.linalg.norm(n) - 1) < 1e-12 and d > 1400  # toward the camera, ~1.5 m mast
    pts = np.load(gt / "points_mm.npy").astype(np.float64)
    depth = np.load(gt / "depth_mm.npy")
    # float32 storage of ~2 m coordinates: ~1e-4 mm.
    assert np.max(np.abs(-(pts @ n + d) - depth)) < 2e-3
    # Range ~2.1 m along the optical axis at the image centre.
    h, w = depth.shape
    assert 1900 < np.linalg.norm(pts[h // 2, w // 2]) < 2300


def test_depth_map_at_sample_pixels_equals_the_samples(plain):
    gt = plain.root / "ground_truth"
    depth = np.load(gt / "depth_mm.npy")
    pts = np.load(gt / "points_mm.npy")
    rows = _samples(plain.root)
    assert len(rows) > 100
    for r in rows:
        u, v = int(r["u"]), int(r["v"])
        assert abs(depth[v, u] - float(r["depth_mm"])) < 1e-3
        assert np.allclose(pts[v, u], [float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])],
                           atol=1e-3)
    segs = {r["segment"] for r in rows}
    assert "ground" in segs and {"L1", "R7"} <= segs


@pytest.mark.parametrize("which", ["plain", "distorted"])
def test_opencv_projection_lands_on_the_renderers_ray_hits(which, request):
    res = request.getfixturevalue(which)
    rig = load_rig(res.root / "calibration.yaml")
    assert np.any(rig.D1 != 0) == (which == "distorted")
    assert np.isfinite(np.load(res.root / "ground_truth" / "depth_mm.npy")).all()
    rows = _samples(res.root)
    uv = np.array([[float(r["u"]), float(r["v"])] for r in rows])
    P = np.array([[float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])] for r in rows])
    # Left: the true 3D points (stored with 1e-4 mm) project onto their pixel centres.
    z3 = np.zeros(3)
    pl, _ = cv2.projectPoints(P, z3, z3, rig.K1, rig.D1)
    assert np.abs(pl.reshape(-1, 2) - uv).max() < 0.05
    # Right: OpenCV's projection of each point, cast back by the renderer's right camera,
    # hits the same point (within 0.05 px of its footprint).
    rvec = cv2.Rodrigues(rig.R)[0]
    pr, _ = cv2.projectPoints(P, rvec, rig.T, rig.K2, rig.D2)
    pr = pr.reshape(-1, 2)
    renderer = Renderer(res.scene)
    cams = res.cameras
    hits = renderer.cast(cams.right, pr[:, 0], pr[:, 1])
    P_hit = cams.left.to_camera(hits.points_ground)
    px_mm = np.linalg.norm(P, axis=1) / rig.K2[0, 0]
    assert np.max(np.linalg.norm(P_hit - P, axis=1) / px_mm) < 0.05
    # And the renderer's own right-camera rays at random pixel centres project back there.
    rng = np.random.default_rng(0)
    w, h = rig.image_size
    q = np.stack([rng.integers(0, w, 300), rng.integers(0, h, 300)], 1).astype(float)
    hq = renderer.cast(cams.right, q[:, 0], q[:, 1])
    assert hq.valid.all()
    back, _ = cv2.projectPoints(cams.left.to_camera(hq.points_ground), rvec, rig.T, rig.K2,
                                rig.D2)
    assert np.abs(back.reshape(-1, 2) - q).max() < 0.05


def test_same_seed_gives_identical_files(plain, tmp_path, capsys):
    code = cli.main(["demo", str(tmp_path / "again"), "--seed", str(SEED), "--scale",
                     str(SCALE)])
    assert code == 0
    assert "wrote demo session" in capsys.readouterr().out
    for name in ("left.png", "right.png", "calibration.yaml", "ground_truth/depth_mm.npy",
                 "ground_truth/samples.csv", "ground_truth/segments.json"):
        assert (tmp_path / "again" / name).read_bytes() == (plain.root / name).read_bytes(), name


# SHA-256 of the plain session's files as the code before the terrain options (rocks, ripples,
# relief, shadowed pothole; issue 20 part 6) rendered them (seed 5, scale 0.2, this machine's
# OpenCV / Open3D / numpy): the defaults must still give these bytes. samples.csv and
# segments.json are hashed without what the soil model decides (state, condition, hardness,
# expected_*), so a change of the model does not show here; scene.json without its timings.
ORIGINAL_SHA256 = {
    "left.png": "36b0aefefa85fa37eb2b30ef1b18176326b4939ca5020012e7becbaf85fc5bb9",
    "right.png": "6681e803969e4e171873c7d3c03b1f4900ce368fe88fa683409e497af2541cb0",
    "calibration.yaml": "2eb61b150753a828785c5bb9353dfa7451aaf6ac6173fdeb7cead53b918f2b57",
    "ground_truth/depth_mm.npy":
        "e871ba31b5eeecf97be0f7d268586fa8085fccef40e8bb4557f2827a40f621eb",
    "ground_truth/points_mm.npy":
        "cecae332effec842d9460fc920c2b5feee3eff6052f5f8cac9fd3092706c883d",
    "ground_truth/rut_mask.png":
        "a5128bf7090e25fba73ecb40c40edc69b1267b849b42e42d7513d9947918a07d",
    "ground_truth/rut_ids.png": "d506e11baac84093722be8010a38837c68528015e977c499883362b373cd9412",
    "ground_truth/segment_ids.png":
        "4d3affd5b08dd4a6250530e00aacd33e52802df38fd38643866603c2b40532b6",
    "ground_truth/ruts.json": "3767b41979c5b4726ee248255cec65bc189014de1c2dbf78d0577602601f4501",
    "ground_truth/plane.json": "bf48e5a1752c4ff0617982251db4d71c1299761abe46c314660ec9d2db32fb23",
    "ground_truth/scene.json": "6e9fc53db54daf909fecceff0530f9350c72788d9bd713bba077d339b88cc6e0",
    "ground_truth/samples.csv":
        "ddc4f329a59f1117c35a8406ca463031d4c5be8b7a91f85028d43d41eaabaeaf",
    "ground_truth/segments.json":
        "541e341af04fc48c4a36be3449ebf7ea64b99ba81c87dc5665891db4f1006b62",
}


def _digest(root, name: str) -> str:
    import hashlib

    path = root / name
    if name.endswith("scene.json"):
        d = json.loads(path.read_text())
        d.pop("timings_s")
        data = json.dumps(d, sort_keys=True).encode()
    elif name.endswith("samples.csv"):
        with open(path, newline="") as f:
            data = json.dumps([r[:7] for r in csv.reader(f)]).encode()
    elif name.endswith("segments.json"):
        d = json.loads(path.read_text())
        for s in d["segments"]:
            for k in [k for k in s if k.startswith("expected_")]:
                del s[k]
        data = json.dumps(d, sort_keys=True).encode()
    else:
        data = path.read_bytes()
    return hashlib.sha256(data).hexdigest()


def test_defaults_render_the_original_scene_byte_for_byte(plain):
    """The terrain options are off by default and draw from their own random stream: the
    default session's images and truth are the bytes the code before them wrote."""
    changed = [n for n, h in ORIGINAL_SHA256.items() if _digest(plain.root, n) != h]
    assert not changed, changed
    gt = plain.root / "ground_truth"
    # the new truth agrees: below the surface is below the plane without relief or ripples
    d, ds = np.load(gt / "depth_mm.npy"), np.load(gt / "depth_below_surface_mm.npy")
    assert np.array_equal(np.isnan(d), np.isnan(ds)) and np.nanmax(np.abs(d - ds)) == 0.0
    assert json.loads((gt / "rocks.json").read_text())["rocks"] == []
    assert not cv2.imread(str(gt / "rock_ids.png"), cv2.IMREAD_UNCHANGED).any()


def test_another_seed_gives_another_ground():
    a, _ = demo.make_scene(seed=1)
    b, _ = demo.make_scene(seed=2)
    assert not np.array_equal(a.heights_mm, b.heights_mm)
    assert not np.array_equal(a.albedo[0], b.albedo[0])
    # make_scene asks for the same scene again (build_scene keeps it: the same object)...
    assert demo.make_scene(seed=1)[0] is a
    # ... and a build of the same arguments without the cache gives the same arrays (on a
    # small patch of ground: the seed drives the same noise, texture, craters and rocks)
    cfg, bounds = a.config, (-150.0, 150.0, 900.0, 1200.0)
    fresh = [scene_mod._build_scene(cfg, bounds, s, 300.0) for s in (1, 1, 2)]
    kept = scene_mod.build_scene(cfg, bounds, rng=1)
    for f in fresh[1:2] + [kept]:
        assert np.array_equal(fresh[0].heights_mm, f.heights_mm)
        assert all(np.array_equal(x, y) for x, y in zip(fresh[0].albedo, f.albedo))
        assert np.array_equal(fresh[0].craters, f.craters)
    assert not np.array_equal(fresh[0].heights_mm, fresh[2].heights_mm)
    assert not kept.heights_mm.flags.writeable  # a kept scene is shared: read-only


def test_segments_cover_every_state_and_both_overlap_bands(plain):
    seg = json.loads((plain.root / "ground_truth" / "segments.json").read_text())["segments"]
    assert len(seg) == 14
    states = {s for x in seg for s in x["expected_states"]}
    assert states == {"loose", "relatively_loose", "natural", "relatively_compacted",
                      "compacted"}
    conds = {x["expected_condition"] for x in seg}
    assert {"i", "j"} <= conds  # natural+relatively compacted, relatively compacted+compacted
    for x in seg:
        y0, y1 = x["ground_y_range_mm"]
        assert y1 - y0 >= 250.0, x["name"]
        assert x["floor_pixels"] > 20, x["name"]
        # The wheel-smoothed floor stays at its nominal depth (roughness is zero-mean).
        assert abs(x["true_median_depth_mm"] - x["depth_mm"]) < 0.1, x["name"]
    rows = _samples(plain.root)
    by_seg = {x["name"]: x for x in seg}
    agree = [r["state"] == by_seg[r["segment"]]["expected_state"]
             for r in rows if r["segment"] != "ground"]
    assert np.mean(agree) > 0.8
    two = [r for r in rows if "+" in r["state"]]
    assert two and all(len(r["hardness_kgcm2"].split("+")) == 2 for r in two)


def test_images_look_like_lit_textured_ground(plain):
    left = cv2.imread(str(plain.root / "left.png"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    right = cv2.imread(str(plain.root / "right.png"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    mask = cv2.imread(str(plain.root / "ground_truth" / "rut_mask.png"), 0) > 0
    for img in (left, right):
        assert 80 < np.median(img) < 140
        assert (img < 3).mean() < 0.002 and (img > 252).mean() < 0.002  # no border, no clipping
        # Texture everywhere (stereo matching needs it): local contrast in 7x7 windows.
        mu = cv2.blur(img, (7, 7))
        sd = np.sqrt(np.maximum(cv2.blur(img * img, (7, 7)) - mu * mu, 0))
        assert np.percentile(sd, 5) > 4.0
    # Cast shadows inside the ruts, but most of the rut floor is lit.
    assert (left[mask] < 45).mean() > 0.05
    assert (left[mask] < 45).mean() < 0.5


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    cases = [
        [str(tmp_path / "a"), "--depths", "3,x"],
        [str(tmp_path / "b"), "--depths", ",".join(["5"] * 14)],
        [str(tmp_path / "c"), "--depths", "3,-2"],
        [str(tmp_path / "d"), "--scale", "9"],
        [str(f)],
        [str(tmp_path / "e"), "--chessboard", "--views", "0"],
    ]
    for args in cases:
        assert cli.main(["demo", *args]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("lunarviz demo: error:"), (args, err)
    assert not (tmp_path / "a").exists()
