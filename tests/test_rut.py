"""Rut extraction: the PSO-Otsu threshold, synthetic truth, real Mars frames, a demo scene."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.errors import InputError
from lunarviz.rut import (
    RutConfig,
    between_class_variance,
    extract_rut,
    margin,
    pso_otsu_threshold,
    to_gray_u8,
)

DATA = Path(__file__).parents[1].parent / "shared" / "data"
MER = DATA / "mer_spirit_navcam_cahv_single"
M20 = DATA / "m20_navcam_cahvore_single"
OUTLINE = Path(__file__).parent / "data" / "nlf_0670_tracks_outline.json"
STAGES = ("gray", "flattened", "equalized", "threshold", "smoothed", "binary", "filled",
          "components", "mask")


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        pytest.skip(f"{path} not found")
    return img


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
        img = to_gray_u8(_read(MER / "2n295663162fflb1dnp1902l0m1.img.jpg"))
    else:
        img = to_gray_u8(_read(M20 / "NLF_0670_0726421423_362ECM_N0320604NCAM08111_01_095J01.png"))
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


# ----------------------------------------------------------------------------- real frames


def test_masks_on_real_spirit_and_perseverance_frames():
    """Masks are produced on every real frame with wheel tracks (JPEG browse products, the 16-bit
    PDS .img decoded per the data README, and the Perseverance PNG), with both cues."""
    frames = {p.name: _read(p) for p in sorted(MER.glob("2n295[26]*.img.jpg"))}
    raw = (MER / "2n295663162fflb1dnp1902l0m1.img").read_bytes()
    img16 = np.frombuffer(raw, ">u2", 1024 * 1024, offset=40960).reshape(1024, 1024)
    assert 0 < img16.max() <= 4095
    frames["2n295663162fflb1dnp1902l0m1.img"] = img16
    frames["NLF"] = _read(M20 / "NLF_0670_0726421423_362ECM_N0320604NCAM08111_01_095J01.png")
    assert len(frames) == 4
    g16 = to_gray_u8(img16).astype(float)
    gj = to_gray_u8(frames["2n295663162fflb1dnp1902l0m1.img.jpg"]).astype(float)
    assert np.corrcoef(g16.ravel(), gj.ravel())[0, 1] > 0.98  # README: 0.988-0.997
    for name, img in frames.items():
        for cfg in (RutConfig(), RutConfig(cue="intensity", polarity="auto")):
            r = extract_rut(img, cfg, rng=0)
            assert r.mask.shape == img.shape[:2] and r.mask.dtype == bool, name
            assert 0 <= r.threshold <= 255
            assert r.mask.mean() < 0.5, (name, cfg.cue)


def test_perseverance_tracks_against_a_hand_drawn_outline():
    """The tread tracks in the bottom-right corner of NLF sol 670, against a coarse polygon drawn
    by eye (tests/data/nlf_0670_tracks_outline.json). The extraction runs in the region of
    interest stored with the outline (the corner where the tracks are; the rest of this frame is
    a sandy slope with no tracks), intensity cue, auto polarity (finds dark). Measured IoU: 0.72."""
    spec = json.loads(OUTLINE.read_text())
    img = _read(DATA / spec["image"])
    truth = np.zeros(img.shape[:2], np.uint8)
    cv2.fillPoly(truth, [np.array(spec["polygon_xy"], np.int32)], 1)
    truth = truth > 0
    cfg = RutConfig(cue="intensity", polarity="auto", roi=tuple(spec["roi"]))
    r = extract_rut(img, cfg, rng=0)
    iou = _iou(r.mask, truth)
    print(f"NLF sol 670 tracks: IoU {iou:.3f} vs the hand-drawn outline "
          f"(polarity {r.polarity}, threshold {r.threshold})")
    assert r.polarity == "dark"
    assert iou >= 0.5
    # an outline shifted off the tracks scores low: the IoU measures something
    assert _iou(r.mask, np.roll(truth, -120, axis=0)) < 0.2


# ----------------------------------------------------------------------------- demo scene


def test_walls_cue_on_a_demo_scene(tmp_path):
    """A rendered scene with exact truth (ground_truth/rut_mask.png), seed 7 at scale 0.25 —
    a seed the defaults were not tuned on (tuning used seeds 0-2 at 0.25). Measured: IoU 0.905.
    The paper's intensity chain finds no rut here: the rut floor has the ground's albedo
    texture and only its shadowed and lit walls tell it apart."""
    demo = pytest.importorskip("lunarviz.demo")
    demo.make_demo(tmp_path / "s", seed=7, scale=0.25)
    left = cv2.imread(str(tmp_path / "s" / "left.png"), cv2.IMREAD_GRAYSCALE)
    truth = cv2.imread(str(tmp_path / "s" / "ground_truth" / "rut_mask.png"), 0) > 0
    r = extract_rut(left, RutConfig(), rng=0)
    iou = _iou(r.mask, truth)
    recall = (r.mask & truth).sum() / truth.sum()
    print(f"demo seed 7 scale 0.25: walls-cue IoU {iou:.3f}, recall {recall:.3f}")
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
    from lunarviz.rut import _extend_bands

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
