"""Dense matching: a synthetic slanted plane with exact disparity, and real Middlebury pairs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lunarviz.stereo.dense import DenseConfig, dense_match, fill_invalid_rows, left_right_check


def render_slanted_pair(h=360, w=480, d0=50.0, a=0.02, b=0.08, rng=0):
    """Left = texture; right(x', y) = texture(x, y) with x' = x - d(x, y), d = d0 + a x + b y
    (a plane seen obliquely: disparity changes fast along the columns). Returns L, R, D."""
    g = np.random.default_rng(rng)
    up = 2
    H, W = h * up, (w + 200) * up
    tex = cv2.GaussianBlur(g.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 1.2 * up)
    coarse = cv2.resize(cv2.GaussianBlur(g.normal(0, 1, (H // 8, W // 8)).astype(np.float32),
                                         (0, 0), 1.0), (W, H), interpolation=cv2.INTER_CUBIC)
    tex = tex / tex.std() * 25 + coarse / coarse.std() * 25 + 128
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    L = cv2.remap(tex, xx * up, yy * up, cv2.INTER_CUBIC)
    R = cv2.remap(tex, (xx + d0 + b * yy) / (1 - a) * up, yy * up, cv2.INTER_CUBIC)
    D = d0 + a * xx + b * yy

    def q(im):
        return np.clip(im + g.normal(0, 1.0, im.shape), 0, 255).round().astype(np.uint8)

    return q(L), q(R), D


def test_slanted_plane_refinement_beats_sgbm():
    L, R, D = render_slanted_pair()
    raw = dense_match(L, R, config=DenseConfig(refine=False))
    ref = dense_match(L, R)
    core = np.zeros(D.shape, bool)
    core[20:-20, 120:-20] = True
    e_raw = (raw.disparity - D)[core & raw.valid]
    e_ref = (ref.disparity - D)[core & ref.refined]
    assert ref.refined[core].mean() > 0.6
    # measured: SGBM 0.10 px median, bias -0.06 px; refined 0.005 px, bias < 0.001 px
    assert np.median(np.abs(e_raw)) > 0.05
    assert np.median(np.abs(e_ref)) < 0.015
    assert abs(np.median(e_ref)) < 0.005
    assert np.percentile(np.abs(e_ref), 95) < 0.06
    # the mask restricts matching to its ROI
    m = np.zeros(D.shape, bool)
    m[100:200, 200:300] = True
    sub = dense_match(L, R, mask=m, config=DenseConfig(margin_px=10))
    assert not np.isfinite(sub.disparity[:50]).any()
    assert np.isfinite(sub.disparity[m]).mean() > 0.9


def test_left_right_check_and_fill():
    dl = np.array([[5.0, 5.0, 5.0, 9.0, 9.0, 5.0]])
    dr = np.full((1, 6), np.nan)
    dr[0, 0] = 5.0  # x=5 -> xr=0 consistent
    dr[0, 1] = 7.0  # inconsistent with x=3 (xr = 3 - 9 < 0 anyway)
    ok = left_right_check(dl, dr, 1.0)
    assert ok.tolist() == [[False, False, False, False, False, True]]
    d = np.array([[10.0, np.nan, np.nan, 4.0, np.nan]])
    f = fill_invalid_rows(d, np.isfinite(d))
    assert f.tolist() == [[10.0, 4.0, 4.0, 4.0, 4.0]]


def _bad(disp, gt, known, thr=2.0):
    return float((np.abs(disp - gt) > thr)[known].mean())


def test_middlebury_motorcycle_bad2():
    skdata = pytest.importorskip("skimage.data")
    # bundled in scikit-image's wheel (skimage/data/motorcycle_*.png, motorcycle_disp.npz): no
    # download, no cache; checked with the network blocked and an empty HOME (0.26.0)
    left, right, gt = skdata.stereo_motorcycle()
    known = np.isfinite(gt)
    res = dense_match(left[..., ::-1], right[..., ::-1], config=DenseConfig(fill=True))
    bad = _bad(res.filled, gt, known)
    # measured 0.093 here (OpenCV SGBM with common settings, holes counted bad: 0.201)
    assert bad <= 0.18, bad


def test_middlebury_aloe_bad2(test_data):
    d = test_data / "middlebury_aloe"
    L = cv2.imread(str(d / "aloeL.jpg"))
    R = cv2.imread(str(d / "aloeR.jpg"))
    G = cv2.imread(str(d / "aloeGT.png"), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    known = G > 0
    res = dense_match(L, R, config=DenseConfig(refine=False, fill=True))
    bad = _bad(res.filled, G, known)
    print(f"aloe bad-2.0 over all ground-truth pixels: {bad:.3f}")
    # measured 0.172 here (no target in the issue: reported)
    assert bad < 0.3, bad


def test_blank_right_image_refines_nothing():
    """The refinement's Jacobian is the left image's gradient: a textureless right image must
    still leave every pixel unrefined (no convergence on the left's texture alone)."""
    L, R, D = render_slanted_pair(h=120, w=200)
    # the pair's disparities (50-64 px) reach past a rig-less pair's +-0.25 w: say where they are
    bounds = (0.0, float(np.ceil(D.max())) + 16)
    ok = dense_match(L, R, bounds=bounds)
    blank = dense_match(L, np.full_like(R, 120), bounds=bounds)
    assert ok.refined.mean() > 0.2  # measured 0.30 (the left 50 columns have no match)
    assert not blank.refined.any()



def test_narrow_rut_floors_keep_their_level(tmp_path):
    """At scale 0.3 a rut floor is 1-2 re-centring boxes wide: the box mean mixes its walls in
    and reads it shallow; field_fit "auto" (given the baseline) re-centres with the median
    across the columns there. Seed 17 is not among the calibration seeds the choice was made on."""
    import dataclasses

    from lunarviz.scenes.demo import make_demo
    from lunarviz.scenes.evaluate import evaluate
    from lunarviz.reconstruct import ReconstructConfig, reconstruct
    from lunarviz.calibration.rig import load_rig

    root = tmp_path / "s"
    make_demo(root, seed=17, scale=0.3)
    base = load_rig(root / "calibration.yaml").baseline_mm
    dense = DenseConfig(field_fit="auto", baseline_mm=base)
    cfg = dataclasses.replace(ReconstructConfig(seed=0), dense=dense)
    rec = reconstruct(root, cfg, write=False)
    bias = evaluate(rec.uv, rec.depth_mm, root, rec.plane.normal)["bias_mm"]
    # measured: -0.04 mm; with the box mean everywhere (field_fit "box") -0.47
    assert abs(bias) < 0.15, bias
