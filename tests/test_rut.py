"""Rut extraction: the PSO-Otsu threshold, synthetic truth, real Mars frames, a demo scene."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.errors import InputError, SessionError
from lunarviz.imageio import to_gray_u8
from lunarviz.reconstruct import config_from_dict
from lunarviz.rutfinding.config import (
    RutConfig,
    between_class_variance,
    margin,
    pso_otsu_threshold,
)
from lunarviz.rutfinding.groundview import ground_range, load_camera, ortho_maps
from lunarviz.rutfinding.image import _extend_bands, extract_rut
from lunarviz.rutfinding.tracks import _fill_border_pockets, grow_smooth, no_surface_mask

# Everything the tests read is in the repository (tests/data/real_frames/README.md: sources,
# licences, checksums): half-size copies of real Perseverance and Spirit Navcam frames and the
# track outlines drawn by eye on them.
FRAMES = Path(__file__).parent / "data" / "real_frames"
NLF = FRAMES / "nlf_0670_half_gray.png"
SPIRIT_TRACKS = FRAMES / "2n295663162_half_u16.png"
REAL = ("nlf_0670", "nrf_0731", "2n292280938", "2n295212876", "2n295663162")
STAGES = ("gray", "flattened", "equalized", "threshold", "smoothed", "binary", "filled",
          "components", "mask")


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, f"{path} is missing (it is part of the repository)"
    return img


def _frame(name: str) -> tuple[np.ndarray, np.ndarray, dict]:
    """A real frame's copy and its hand-drawn truth (polygons scaled from source pixels)."""
    spec = json.loads((FRAMES / f"{name}_outline.json").read_text())
    img = _read(FRAMES / spec["copy"])
    assert [img.shape[1], img.shape[0]] == spec["copy_size"]
    truth = np.zeros(img.shape[:2], np.uint8)
    f = img.shape[1] / spec["size"][0]
    for poly in spec["polygons_xy"]:
        cv2.fillPoly(truth, [np.round(np.array(poly, float) * f).astype(np.int32)], 1)
    return img, truth > 0, spec


def _camera_config(name: str, img: np.ndarray) -> RutConfig:
    """The tracks cue with the frame's camera model (tests/data/real_frames/cameras.json)."""
    cams = json.loads((FRAMES / "cameras.json").read_text())["frames"]
    c = cams[name]
    spec = json.loads((FRAMES / f"{name}_outline.json").read_text())
    scale = c["model_px_per_source_px"] * spec["size"][0] / img.shape[1]
    cam = load_camera(FRAMES / c["file"], scale, c["camera_height_m"])
    return RutConfig(cue="tracks", camera=cam)


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def _synthetic(seed=0, h=480, w=640):
    """Textured ground, a long dark band (the rut) and dark round rocks/craters (not ruts)."""
    rng = np.random.default_rng(seed)
    img = 140 + 12 * cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 1.5)
    band = np.zeros((h, w), np.uint8)
    cv2.fillPoly(band, [np.array([[250, 0], [310, 0], [420, h - 1], [330, h - 1]], np.int32)], 1)
    img[band > 0] -= 45
    rocks = np.zeros((h, w), np.uint8)
    for cx, cy, r in ((80, 90, 18), (540, 120, 25), (120, 380, 30), (560, 400, 15)):
        cv2.circle(rocks, (cx, cy), r, 1, -1)
    img[rocks > 0] -= 50
    return np.clip(img, 0, 255).astype(np.uint8), band > 0, rocks > 0


# ----------------------------------------------------------------------------- PSO = Otsu


@pytest.mark.parametrize("name", ["bimodal", "spirit", "perseverance"])
def test_pso_finds_the_otsu_optimum(name):
    if name == "bimodal":
        rng = np.random.default_rng(3)
        img = np.concatenate([rng.normal(70, 12, 5000), rng.normal(170, 20, 3000)])
        img = np.clip(img, 0, 255).astype(np.uint8).reshape(80, 100)
    elif name == "spirit":
        img = to_gray_u8(_read(SPIRIT_TRACKS))
    else:
        img = to_gray_u8(_read(NLF))
    t_cv, _ = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    sb = between_class_variance(cv2.calcHist([img], [0], None, [256], [0, 256]))
    assert int(np.argmax(sb)) == int(t_cv)  # our variance table agrees with OpenCV's Otsu
    for seed in range(5):
        t = pso_otsu_threshold(img, iterations=50, rng=seed)
        assert sb[t] == pytest.approx(sb[int(t_cv)], rel=1e-9), (seed, t, t_cv)
    # a tiny swarm with no iterations does not find it: the test can fail
    assert any(sb[pso_otsu_threshold(img, iterations=0, particles=1, rng=s)] < sb[int(t_cv)]
               for s in range(5))


# ----------------------------------------------------------------------------- synthetic truth


def test_intensity_chain_keeps_the_band_and_drops_rocks():
    img, band, rocks = _synthetic()
    r = extract_rut(img, RutConfig(cue="intensity", polarity="dark"), rng=0)
    assert r.mask.dtype == bool and r.mask.shape == img.shape
    assert _iou(r.mask, band) > 0.85
    assert (r.mask & rocks).sum() < 0.02 * rocks.sum()
    assert all(name in r.stages for name in STAGES)
    assert all(s.dtype == np.uint8 and s.shape == img.shape for s in r.stages.values())
    # polarity: the same scene inverted is found with "bright" and with "auto"
    inv = 255 - img
    for pol in ("bright", "auto"):
        ri = extract_rut(inv, RutConfig(cue="intensity", polarity=pol), rng=0)
        assert _iou(ri.mask, band) > 0.85 and ri.polarity == "bright"
    # the wrong polarity does not find it
    assert _iou(extract_rut(inv, RutConfig(cue="intensity", polarity="dark")).mask, band) < 0.3
    # seeded: identical results
    r2 = extract_rut(img, RutConfig(cue="intensity", polarity="dark"), rng=0)
    assert np.array_equal(r.mask, r2.mask) and r.threshold == r2.threshold


def test_grow_smooth_takes_the_smooth_soil_beside_a_band_only():
    """Pebbly ground (fine noise), a smooth strip (a pressed track) running from a seed band to
    the frame's right border, and a smooth patch far from the seed: the strip is grown into up
    to the border and up to half the seed's width from it, the far patch and the pebbly ground
    are not; no seed, nothing grows."""
    rng = np.random.default_rng(3)
    h, w = 300, 400
    noise = rng.standard_normal((h, w)).astype(np.float32)
    img = 130 + 18 * noise
    strip = np.zeros((h, w), bool)
    strip[150:260, 330:] = True
    far = np.zeros((h, w), bool)
    far[30:80, 40:120] = True
    seed = np.zeros((h, w), bool)
    seed[220:290, 200:360] = True  # the band the search kept, overlapping the strip's foot
    for region in (strip, far, seed & ~strip):
        img[region] = 130 + 3 * noise[region]  # the same grey level, only smoother
    img = np.clip(img, 0, 255).astype(np.uint8)
    cfg = RutConfig(cue="tracks")
    out = grow_smooth(img, seed, cfg)
    assert (out & seed).sum() == seed.sum()
    near = strip.copy()
    near[:190] = False  # the seed is 70 px wide: the strip within 35 px of it
    assert (out & near).sum() / near.sum() > 0.85  # to the border, not only beside the seed
    assert not out[150:175].any()  # farther than half the band's width: not grown
    assert not (out & far).any()
    pebbly = ~(strip | far | seed)
    assert (out & pebbly).sum() < 0.02 * pebbly.sum()
    assert not grow_smooth(img, np.zeros((h, w), bool), cfg).any()
    # the same strip as pebbly as the ground: nothing to grow into (the test can fail)
    flat = np.clip(130 + 18 * noise, 0, 255).astype(np.uint8)
    assert (grow_smooth(flat, seed, cfg) & strip & ~seed).sum() < 0.1 * (strip & ~seed).sum()


def test_gaps_the_frame_edge_cuts_open_are_filled():
    """A band 60 px wide running into the right edge with a 20 px notch open onto the edge:
    the notch is filled (a hole the frame cut open); the ground around the band, which meets
    the edge over far more than the band's width, is not; nor is a notch wider than it."""
    m = np.zeros((200, 300), bool)
    m[100:160, 150:] = True
    m[120:140, 270:] = False  # a notch 20 px high, 30 px deep, open onto the right edge
    out = _fill_border_pockets(m)
    assert out[120:140, 270:].all() and (out & ~m).sum() == 20 * 30
    wide = np.zeros((200, 300), bool)
    wide[60:70, 150:] = True
    wide[150:160, 150:] = True
    wide[60:160, 150:160] = True  # a C open to the right over 80 px, the arms 10 px thick
    assert np.array_equal(_fill_border_pockets(wide), wide)


def test_margin_is_a_ring_of_the_given_width():
    m = np.zeros((100, 100), bool)
    m[40:60, 40:60] = True
    ring = margin(m, 5)
    assert not (ring & m).any()
    assert ring[40, 35] and not ring[40, 34] and ring[64, 50] and not ring[65, 50]
    assert not margin(m, 0).any()


def test_bad_options():
    img, _, _ = _synthetic()
    with pytest.raises(InputError, match="polarity"):
        extract_rut(img, RutConfig(polarity="grey"))
    with pytest.raises(InputError, match="cue"):
        extract_rut(img, RutConfig(cue="colour"))
    with pytest.raises(InputError, match="too small"):
        extract_rut(np.zeros((4, 4), np.uint8))


@pytest.mark.parametrize("key", ["ortho_search", "track_follow", "follow_min_z",
                                 "follow_turn_deg", "wheel_width_m", "track_width_factors",
                                 "ortho_px"])
def test_removed_tracks_options_are_refused_by_name(key):
    """The dropped attempts (ground-plane band search, band following; docs/design.md) left
    RutConfig: a session.toml still setting one is refused, naming the key, not ignored."""
    with pytest.raises(SessionError, match=rf"unknown \[reconstruct.rut\] key '{key}'"):
        config_from_dict({"rut": {key: 1}})
    assert config_from_dict({"rut": {"track_grow": False}}).rut.track_grow is False


# ----------------------------------------------------------------------------- real frames


def test_real_frame_copies_are_intact():
    """The copies in tests/data/real_frames match their SHA256SUMS; the Spirit copies keep the
    12-bit range of the PDS data (0..4079) as 16-bit PNGs, so the 16-bit path is exercised."""
    sums = dict(line.split()[::-1] for line in (FRAMES / "SHA256SUMS").read_text().splitlines())
    for name in REAL:
        spec = json.loads((FRAMES / f"{name}_outline.json").read_text())
        digest = hashlib.sha256((FRAMES / spec["copy"]).read_bytes()).hexdigest()
        assert sums[spec["copy"]] == digest, spec["copy"]
    img16 = _read(SPIRIT_TRACKS)
    assert img16.dtype == np.uint16 and 0 < img16.max() <= 4095
    g = to_gray_u8(img16)  # 12 bits in 16 (max 2767): shifted by 4, not crushed by >> 8
    assert g.dtype == np.uint8 and np.array_equal(g, (img16 >> 4).astype(np.uint8))
    assert len(np.unique(g)) > 120 and len(np.unique(img16 >> 8)) < 12


def test_masks_on_real_frames_with_every_cue():
    """Every cue yields a mask of the frame's shape on every real frame (8-bit Perseverance,
    16-bit Spirit) and none of them claims half the frame."""
    for name in REAL:
        img, _, _ = _frame(name)
        for cfg in (RutConfig(), RutConfig(cue="intensity", polarity="auto")):
            r = extract_rut(img, cfg, rng=0)
            assert r.mask.shape == img.shape[:2] and r.mask.dtype == bool, name
            assert 0 <= r.threshold <= 255
            assert r.mask.mean() < 0.5, (name, cfg.cue)


@pytest.fixture(scope="module")
def tracks_results():
    """The tracks cue (defaults) on every real frame, whole frame, no region of interest."""
    out = {}
    for name in REAL:
        img, truth, _ = _frame(name)
        out[name] = (extract_rut(img, RutConfig(cue="tracks"), rng=0), truth)
    return out


def test_tracks_cue_on_real_frames_against_hand_outlines(tracks_results):
    """Whole frames, against the outlines drawn by eye (tests/data/real_frames/*_outline.json).
    Measured (defaults, no camera model, these half-size copies; the full-size originals give
    the same to 0.01): NLF sol 670 IoU 0.865 (0.712 before the bands were grown into the
    smooth soil beside them, ``track_grow``; 0.579 before the mask was continued into the
    border strip); Spirit sol 1902 IoU 0.21, sol 1907 IoU 0.14; frames with no track: NRF sol
    731 claims 2.6 % of the frame (a far-field band; 2.1 % before ``track_grow``), Spirit sol
    1869 0.0 % (11.6 %, a solar panel, before the hardware-edge test).
    Before this cue: whole-frame walls and intensity cues 0.00-0.09 on every frame (the
    intensity chain needed a hand-set ROI on NLF: 0.72 inside it). The bounds below are
    regression floors just under these numbers. The Spirit IoU targets of issue 11 (0.8) are
    withdrawn (issue 19 part 7: one grey frame cannot separate trodden from undisturbed soil);
    bench/bench_rut_real_frames.py keeps measuring them. The defaults were chosen on these
    same five frames: there is no held-out real frame."""
    m = {n: (r.mask, t) for n, (r, t) in tracks_results.items()}
    for name, (mask, truth) in m.items():
        print(f"{name}: IoU {_iou(mask, truth):.3f}, claimed {mask.mean():.4f} of the frame")
    nlf, nlf_truth = m["nlf_0670"]
    assert _iou(nlf, nlf_truth) >= 0.65
    assert (nlf & nlf_truth).sum() / nlf.sum() >= 0.8  # what it claims is mostly track
    assert tracks_results["nlf_0670"][0].polarity == "dark"
    assert _iou(nlf, np.roll(nlf_truth, -60, axis=0)) < 0.1  # the IoU measures something
    for name in ("2n295212876", "2n295663162"):
        mask, truth = m[name]
        assert _iou(mask, truth) >= 0.1, name
        assert (mask & truth).sum() / max(mask.sum(), 1) >= 0.3, name
    assert m["nrf_0731"][0].mean() <= 0.03  # no track there: a far-field band of 2 %
    for name, (r, _) in tracks_results.items():
        assert list(r.stages)[-1] == "mask" and r.stages["surface"].shape == r.stages["mask"].shape
        small = cv2.resize(r.mask.astype(np.uint8), r.stages["mask"].shape[::-1],
                           interpolation=cv2.INTER_AREA) > 0
        assert _iou(small, r.stages["mask"] > 0) > 0.9 or not r.mask.any(), name


@pytest.fixture(scope="module")
def camera_results():
    """The tracks cue with each frame's camera model (far-field bands rejected)."""
    out = {}
    for name in REAL:
        img, truth, _ = _frame(name)
        out[name] = (extract_rut(img, _camera_config(name, img), rng=0), truth)
    return out


def test_camera_models_map_pixels_to_the_ground_and_back():
    """CAHV: a pixel's ground point projects back onto the pixel; ground below the camera by
    its height; the ortho maps are inverse to each other on the ground."""
    img, _, _ = _frame("2n295663162")
    cam = _camera_config("2n295663162", img).camera
    xs, ys = np.array([10.0, 256.0, 500.0]), np.array([300.0, 400.0, 500.0])
    G, ok = cam.ground_of_pixels(xs, ys)
    assert ok.all() and np.allclose(G[:, 2] - cam.C[2], 1.5)
    px, py, front = cam.project(G)
    assert front.all() and np.allclose(px, xs, atol=1e-6) and np.allclose(py, ys, atol=1e-6)
    ov = ortho_maps(cam, img.shape[:2])
    yy, xx = 400, 256
    ox, oy = ov.to_ortho_x[yy, xx], ov.to_ortho_y[yy, xx]
    assert ox >= 0 and oy >= 0
    r0, c0 = int(round(oy)), int(round(ox))
    assert abs(ov.to_image_x[r0, c0] - xx) < 3 and abs(ov.to_image_y[r0, c0] - yy) < 3
    r = ground_range(cam, img.shape[:2])
    assert np.isinf(r[0, 0]) or r[0, 0] > r[-1, 256]  # farther up the frame
    nrf, _, _ = _frame("nrf_0731")
    rn = ground_range(_camera_config("nrf_0731", nrf).camera, nrf.shape[:2])
    assert np.nanmin(rn) > 7.5  # sol 731 looks out at 13 deg down: no ground within 7.5 m


def test_tracks_cue_with_camera_models(tracks_results, camera_results):
    """With the camera model a band whose ground lies beyond ``ortho_range_m`` (8 m) is not a
    track the rover can be measuring. Measured: NRF sol 731 2.1 % -> 0.0 % claimed (its
    nearest ground is 8.2 m away; 2.6 % with ``track_grow``, which grows that band); the other
    four frames unchanged (NLF 0.865, 0.712 without ``track_grow``; Spirit 0.21 / 0.14, sol
    1869 0.0 %)."""
    for name, (r, truth) in camera_results.items():
        print(f"{name} (camera): IoU {_iou(r.mask, truth):.3f}, claimed {r.mask.mean():.4f}")
    assert camera_results["nrf_0731"][0].mask.mean() <= 0.005
    for name in ("nlf_0670", "2n295212876", "2n295663162"):
        assert _iou(camera_results[name][0].mask, camera_results[name][1]) >= _iou(
            tracks_results[name][0].mask, tracks_results[name][1]) - 0.01, name


def test_tracks_cue_grows_into_the_smooth_soil_beside_the_bands(camera_results):
    """``track_grow`` (on by default): NLF sol 670 IoU 0.712 -> 0.865 (precision 0.96 -> 0.93,
    recall 0.73 -> 0.93: the smooth second track at the right border, the pressed floor beside
    the tread marks and the gaps the frame's edge cuts open; the smooth growth alone 0.791, the
    gap filling alone 0.744), Spirit sol 1902 0.212 -> 0.212 (precision 0.84 -> 0.77), sol
    1907 unchanged, no-track frames unchanged (no band, no seed). NLF 0.846-0.871 for a texture
    threshold of 0.5-1.5 sigma, a reach of 0.3-1 band width or a 512 px grid; chosen on these
    frames (no held-out real frame)."""
    grown = {n: _iou(r.mask, t) for n, (r, t) in camera_results.items() if t.any()}
    for name in grown:
        img, truth, _ = _frame(name)
        off = extract_rut(img, replace(_camera_config(name, img), track_grow=False), rng=0)
        print(f"{name}: IoU {_iou(off.mask, truth):.3f} -> {grown[name]:.3f} with track_grow")
        assert (camera_results[name][0].mask | off.mask).sum() == camera_results[name][0].mask.sum()
        if name == "nlf_0670":
            assert grown[name] >= _iou(off.mask, truth) + 0.05
        else:
            assert grown[name] >= _iou(off.mask, truth) - 0.01, name
    assert "grown" in camera_results["nlf_0670"][0].stages


def test_tracks_cue_claims_nothing_where_a_person_sees_no_track(camera_results):
    """Issue 11's no-track target, met: on the frames where a person sees no track at most
    0.5 % of the frame is claimed. Measured (camera models): NRF sol 731 0.0 % (far-field bands
    rejected), Spirit sol 1869 0.0 % (was 11.6 %: bands beside the solar panels' straight rims
    rejected as hardware, ``RutConfig.hardware_edge_*``). With the hardware test off the panel
    is claimed again (the test can fail); the frames with tracks keep their bands."""
    for name in ("nrf_0731", "2n292280938"):
        assert camera_results[name][0].mask.mean() <= 0.005, name
    img, _, _ = _frame("2n292280938")
    off = extract_rut(img, replace(_camera_config("2n292280938", img), hardware_edge_frac=0.0),
                      rng=0)
    assert off.mask.mean() > 0.05  # the solar panel's band, without the hardware test
    for name in ("nlf_0670", "2n295212876", "2n295663162"):
        assert camera_results[name][0].mask.any(), name


def test_tracks_cue_meets_the_issue_target_on_perseverance(camera_results):
    """Issue 11, met on the copy in tests/data: NLF sol 670 whole frame IoU >= 0.85. Measured
    0.865 (precision 0.93, recall 0.93; the full-size original 0.870): the band search finds
    the tread-marked track (0.712), growing it into the smooth soil beside it and filling the
    gaps the frame's edge cuts open (:func:`lunarviz.rutfinding.tracks.grow_smooth`) adds the
    second track at the right border. Chosen on these frames with no held-out real frame, and thin: a texture
    threshold of 0.5 sigma gives 0.846, 1.5 sigma 0.871 (default 1.0)."""
    mask, truth = camera_results["nlf_0670"]
    assert _iou(mask.mask, truth) >= 0.85


def test_no_surface_mask_on_real_frames():
    """Sky (smooth, touching the top, everything above its lowest pixel per column) and the far
    field right below the horizon are not ground; a frame looking down at soil is all ground
    but for a thin border. NRF sol 731: the sky is the top ~55 % (the horizon at y ~ 540 of 968
    at the frame's centre column, read off the image)."""
    img, _, _ = _frame("nrf_0731")
    g = to_gray_u8(img)
    ground, sky = no_surface_mask(g, RutConfig())
    h, w = g.shape
    assert sky[: int(0.5 * h)].mean() > 0.97 and not sky[int(0.62 * h):].any()
    assert not ground[: int(0.5 * h)].any() and ground[int(0.7 * h):].mean() > 0.9
    img, _, _ = _frame("2n295212876")
    ground, sky = no_surface_mask(to_gray_u8(img), RutConfig())
    assert sky.mean() < 0.01 and ground.mean() > 0.9


def test_perseverance_tracks_in_the_old_region_of_interest():
    """The paper's intensity chain given a hand-set region of interest (the bottom-right corner
    of NLF sol 670, [940, 760, 1288, 968] source px) finds the dark tread tracks there:
    measured IoU 0.72 against the whole-frame outline (all but its top 15 source rows at the right
    border lie inside that ROI)."""
    img, truth, _ = _frame("nlf_0670")
    roi = (470, 380, 644, 484)  # the ROI above, in the half-size copy
    r = extract_rut(img, RutConfig(cue="intensity", polarity="auto", roi=roi), rng=0)
    iou = _iou(r.mask, truth)
    print(f"NLF sol 670 tracks, intensity chain in the ROI: IoU {iou:.3f}")
    assert r.polarity == "dark"
    assert iou >= 0.6
    assert _iou(r.mask, np.roll(truth, -60, axis=0)) < 0.2

# ----------------------------------------------------------------------------- demo scene


def test_walls_cue_on_a_demo_scene(demo_seed5_025):
    """A rendered scene with exact truth (ground_truth/rut_mask.png), seed 5 at scale 0.25 —
    a seed the defaults were not tuned on (tuning used seeds 0-2 at 0.25); the run's one
    render of it (conftest.demo_seed5_025, shared with test_reconstruct). Measured: IoU 0.902,
    recall 0.996, without the band extension 0.833 (seed 7, the scene before: 0.905, 0.995,
    0.825). The paper's intensity chain finds no rut here: the rut floor has the ground's
    albedo texture and only its shadowed and lit walls tell it apart."""
    left = cv2.imread(str(demo_seed5_025 / "left.png"), cv2.IMREAD_GRAYSCALE)
    truth = cv2.imread(str(demo_seed5_025 / "ground_truth" / "rut_mask.png"), 0) > 0
    r = extract_rut(left, RutConfig(), rng=0)
    iou = _iou(r.mask, truth)
    recall = (r.mask & truth).sum() / truth.sum()
    print(f"demo seed 5 scale 0.25: walls-cue IoU {iou:.3f}, recall {recall:.3f}")
    assert iou >= 0.8 and recall >= 0.9
    assert list(r.stages)[-1] == "mask" and np.array_equal(r.stages["mask"] > 0, r.mask)
    # without continuing the bands the shallow segment is lost: the option does something
    short = extract_rut(left, RutConfig(extend_frac=0.0), rng=0)
    assert (short.mask & truth).sum() / truth.sum() < recall - 0.05
    # no rocks or craters in the mask: it is made of long bands only
    kept = r.component_stats[r.component_stats[:, 5] > 0]
    assert len(kept) >= 1 and np.all(kept[:, 1] >= RutConfig().min_elongation)
    # the paper's intensity chain on the same image: nothing like the rut
    assert _iou(extract_rut(left, RutConfig(cue="intensity")).mask, truth) < 0.3


def test_band_extension_continues_straight_bands_only():
    h, w = 400, 300
    straight = np.zeros((h, w), bool)
    for y in range(150, h):  # a straight band, widening toward the bottom, missing its top
        c, half = 100 + 0.2 * y, 10 + 0.03 * y
        straight[y, int(c - half):int(c + half) + 1] = True
    ext = _extend_bands(straight, 0.5)
    assert ext[150:].sum() == straight[150:].sum()  # rows already covered are left alone
    assert ext[30:150].any(axis=1).all() and not ext[:20].any()  # at most half its length
    assert abs(np.nonzero(ext[100])[0].mean() - (100 + 0.2 * 100)) < 1.5
    curved = np.zeros((h, w), bool)
    for y in range(150, h):  # a curved band: left as found
        c = 60 + 0.004 * (y - 150) ** 2
        curved[y, int(c - 12):int(c + 12)] = True
    assert np.array_equal(_extend_bands(curved, 0.5), curved)
