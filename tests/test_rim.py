"""The gap's small-window second pass (lunarviz.stereo.gap) against known truth.

One demo scene (seed 17, scale 0.35: not the scene test_profiles or the bench use; the run's
one render of it, shared with test_sigma: conftest.demo_seed17_035) is reconstructed twice
in memory, with the rim pass (``rim_window``, the default) and without it (0). Its relief is
analytic (lunarviz.scenes.scene: berms of 1-2 mm, ~15 mm wide, peaking 10 mm outside each
rut's edge).

* Only the gap changes: the rut's and the ground ring's points (positions, depths, sigmas) and
  the plane are the first pass's bit for bit.
* The berm height of the sections (median over the 94 sections of both tracks) is within
  the issue's 0.3 mm and nearer the truth than without the pass by more than 0.2 mm
  (measured on seed 17: -0.05 mm with it, -1.15 without; on seed 2, the scene before, +0.00 /
  -1.15; on the bench's seed 0 at this scale it was -0.42 / -1.13, bench/bench_profiles.py).
* The rim points' sigma is honest: median |depth error| / sigma within 0.5-1.0 (a Gaussian's
  0.674; measured 0.71 on seed 17, 0.70 on seed 2), against the truth at each point's pixel.
* On a synthetic textured plane the pass moves only the gap's pixels and takes a first pass
  off by 0.1 px per pixel to the true disparity.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lunarviz.stereo.dense import DenseConfig, DisparityMap
from lunarviz.scenes.evaluate import scene_relief, true_section
from lunarviz.ground.profiles import rut_profiles
from lunarviz.reconstruct import ReconstructConfig, reconstruct
from lunarviz.stereo.gap import refine_rim

STEP = 50.0


@pytest.fixture(scope="module")
def pair(demo_seed17_035):
    """The run's seed-17 scene (conftest.demo_seed17_035, shared with test_sigma) as the
    defaults reconstruct it (with the rim pass) and without the pass."""
    root, with_rim = demo_seed17_035
    cfg = ReconstructConfig()
    assert cfg.rim_window > 0 and cfg.match_gap
    without = reconstruct(root, dataclasses.replace(cfg, rim_window=0), write=False)
    return root, with_rim, without


def _keyed(rec, sel):
    xy = rec.rect_xy[sel]
    order = np.lexsort((xy[:, 0], xy[:, 1]))
    return np.flatnonzero(sel)[order]


def test_only_the_gap_changes(pair):
    _, a, b = pair
    assert a.rim is not None and b.rim is not None
    for cls in ("rut", "ground"):
        sa = a.in_rut if cls == "rut" else a.ground
        sb = b.in_rut if cls == "rut" else b.ground
        ia, ib = _keyed(a, sa), _keyed(b, sb)
        assert len(ia) == len(ib) > 100, cls
        np.testing.assert_array_equal(a.rect_xy[ia], b.rect_xy[ib])
        np.testing.assert_array_equal(a.points_mm[ia], b.points_mm[ib])
        np.testing.assert_array_equal(a.depth_mm[ia], b.depth_mm[ib])
        np.testing.assert_array_equal(a.sigma_depth_mm[ia], b.sigma_depth_mm[ib])
    np.testing.assert_array_equal(a.plane.normal, b.plane.normal)
    assert a.plane.offset_mm == b.plane.offset_mm
    # the gap did change, and its points are still neither rut nor ground
    counts = a.report["counts"]["match_stages"]
    assert counts["rim_changed_px"] > 0.5 * counts["rim_first_pass_px"]
    assert not (a.rim & (a.in_rut | a.ground)).any()


def _berm_errors(root, rec):
    scene = scene_relief(root)
    prs = rut_profiles(rec.points_mm, rec.depth_mm, rec.sigma_depth_mm, rec.rut_id, rec.plane,
                       rec.ruts, STEP, states=False)
    err = []
    for pr in prs:
        if pr.kind != "track":
            continue
        for s in pr.sections:
            if math.isfinite(s.floor_depth_mm) and math.isfinite(s.berm_height_mm):
                _, _, b = true_section(scene, s, STEP)
                err.append(s.berm_height_mm - b)
    return np.array(err)


def test_berms_nearer_the_truth(pair):
    root, a, b = pair
    ea, eb = _berm_errors(root, a), _berm_errors(root, b)
    assert len(ea) >= 40 and len(eb) >= 40
    ma, mb = float(np.median(ea)), float(np.median(eb))
    assert abs(ma) <= 0.3, f"berm median error with the rim pass {ma:+.3f} mm"
    assert abs(ma) < abs(mb) - 0.2, f"berm median error {ma:+.3f} mm, without the pass {mb:+.3f}"


def test_rim_sigma_is_honest(pair):
    root, a, _ = pair
    D = np.load(root / "ground_truth" / "depth_mm.npy")
    u = np.clip(np.round(a.uv[:, 0]).astype(int), 0, D.shape[1] - 1)
    v = np.clip(np.round(a.uv[:, 1]).astype(int), 0, D.shape[0] - 1)
    z = np.abs(a.depth_mm - D[v, u]) / a.sigma_depth_mm
    zr = z[a.rim & np.isfinite(z)]
    assert len(zr) > 500
    assert 0.5 < float(np.median(zr)) < 1.0, f"rim median |error| / sigma {np.median(zr):.2f}"


def _synthetic(h=80, w=160, d=20.37, seed=0):
    """A textured fronto-parallel plane at disparity ``d`` px (right(x - d) = left(x))."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + 64)).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    xs = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :] + 32, (h, w))
    ys = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    left = tex[:, 32:32 + w]
    right = cv2.remap(tex, np.ascontiguousarray(xs + np.float32(d)), np.ascontiguousarray(ys),
                      cv2.INTER_LANCZOS4)
    return left.astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8)


def test_refine_rim_moves_only_the_gap_and_recovers_the_disparity():
    truth = 20.37
    left, right = _synthetic(d=truth)
    h, w = left.shape
    rng = np.random.default_rng(1)
    # a first pass off by 0.1 px per pixel (its median |error| 0.067 px)
    disp = np.float32(truth) + rng.normal(0, 0.1, (h, w)).astype(np.float32)
    disp[:, :40] = np.nan  # no disparity reaches past the left edge
    refined = np.isfinite(disp)
    dm = DisparityMap(disparity=disp, valid=refined, refined=refined, sgbm=disp.copy(),
                      sigma_px=np.full((h, w), 0.01, np.float32), filled=None,
                      roi=(0, 0, w, h), disparity_range=(0.0, 48.0))
    gap = np.zeros((h, w), bool)
    gap[30:50, 60:120] = True
    r = refine_rim(left, right, dm, gap, DenseConfig(), window=9)
    assert not (r.changed & ~gap).any()
    np.testing.assert_array_equal(r.after.disparity[~gap], dm.disparity[~gap])
    np.testing.assert_array_equal(r.after.sigma_px[~gap], dm.sigma_px[~gap])
    ch = r.changed
    assert ch.sum() > 0.8 * gap.sum()
    err = np.abs(r.after.disparity[ch] - truth)
    assert np.median(err) < 0.03, f"median |d - truth| {np.median(err):.3f} px"
    with pytest.raises(ValueError):
        refine_rim(left, right, dm, gap, DenseConfig(), window=8)
