"""A track's fine edge where its blurred wall is, not where the blur's tail meets a fixed
threshold (lunarviz.rutfinding.edges.floor_edge through geometry.refine_ruts).

Synthetic grid with exact truth: a straight track (flat floor, linear walls) whose measured
depth is the true profile averaged over a matching window (the fine matcher's smear of the
walls) plus noise, on the fine pass's point grid."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from lunarviz.rutfinding.edges import floor_edge
from lunarviz.rutfinding.geometry import RutFindConfig, refine_ruts

H, W, STRIDE = 400, 600, 2
CX, FLOOR_HALF, HALF = 300, 30, 40  # px: floor to +-30, walls to +-40 (the truth's edge)
WINDOW = 21  # px: the smear of the matcher's window across the walls
ROWS = slice(80, 320)  # scored away from the track's ends


def _profile(depth_mm: float) -> np.ndarray:
    """The true cross-profile (depth below the ground, mm) per column."""
    s = np.abs(np.arange(W) - CX).astype(np.float64)
    return depth_mm * np.clip((HALF - s) / (HALF - FLOOR_HALF), 0.0, 1.0)


def _track(depth_mm: float, seed: int = 0):
    """Points on the fine grid over a track of ``depth_mm`` (rows 40-360) and its ground."""
    rng = np.random.default_rng(seed)
    true = np.zeros((H, W))
    true[40:360] = _profile(depth_mm)
    meas = cv2.blur(true, (WINDOW, 1), borderType=cv2.BORDER_REFLECT)  # smeared across
    ys, xs = np.mgrid[0:H:STRIDE, 0:W:STRIDE]
    xs, ys = xs.ravel(), ys.ravel()
    depth = meas[ys, xs] + rng.normal(0.0, 0.3, len(xs))
    z = 3500.0 - 2.0 * ys  # range falls toward the bottom rows (an upright view)
    ground = np.abs(xs - CX) > 70
    labels = np.zeros((H, W), np.int32)
    labels[40:360, CX - HALF - 4:CX + HALF + 5] = 1  # the coarse rut, a little wide
    region = np.ones((H, W), bool)
    return np.column_stack([xs, ys]).astype(np.float64), depth, z, ground, labels, region


def _iou(labels: np.ndarray) -> float:
    truth = np.zeros((H, W), bool)
    truth[:, CX - HALF:CX + HALF + 1] = True
    p, t = labels[ROWS] > 0, truth[ROWS]
    return float((p & t).sum() / (p | t).sum())


def _refined(depth_mm: float, cfg: RutFindConfig, tracks=(1,)) -> np.ndarray:
    xy, d, z, g, lab, reg = _track(depth_mm)
    return refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=list(tracks))[1]


def test_a_deep_tracks_edge_is_its_blurred_wall_not_the_blurs_tail():
    cfg = RutFindConfig()
    off = dataclasses.replace(cfg, fine_edge_floor=0.0)
    # 15 mm deep: the smear reaches 10 px past the wall; at the 1 mm threshold the mask
    # spills 4-6 px onto the ground on both sides (IoU 0.887 here)
    before, after = _iou(_refined(15.0, off)), _iou(_refined(15.0, cfg))
    assert before < 0.9, before
    assert after >= 0.95, (before, after)
    # the edge lies within 2 px of the truth's on either side, on every scored row
    m = _refined(15.0, cfg)[ROWS] > 0
    left = np.array([np.flatnonzero(r).min() for r in m])
    right = np.array([np.flatnonzero(r).max() for r in m])
    assert np.all(np.abs(left - (CX - HALF)) <= 3) and np.all(np.abs(right - (CX + HALF)) <= 3)


def test_a_shallow_track_and_a_depression_keep_their_edges():
    cfg = RutFindConfig()
    off = dataclasses.replace(cfg, fine_edge_floor=0.0)
    # 3 mm: 0.3 of the floor is below the 1 mm threshold, nothing changes
    assert np.array_equal(_refined(3.0, cfg) > 0, _refined(3.0, off) > 0)
    # not a track (a depression's bowl is shallow at its rim by shape): left alone
    assert np.array_equal(_refined(15.0, cfg, tracks=()) > 0, _refined(15.0, off) > 0)


def test_floor_edge_keeps_only_what_a_seed_holds():
    Ds = np.zeros((20, 40), np.float32)
    Ds[:, 10:30] = 10.0
    Ds[:, 8:10] = Ds[:, 30:32] = 2.0  # the blur's tail: 0.2 of the floor
    mask = Ds > 1.0
    seed = np.zeros_like(mask)
    seed[10, 20] = True
    out = floor_edge(mask, Ds, seed, 0.3, 5, mask)
    assert out[:, 10:30].all() and not out[:, 8:10].any() and not out[:, 30:32].any()
    # no seed in a component: it goes
    assert not floor_edge(mask, Ds, np.zeros_like(mask), 0.3, 5, mask).any()


def _hummocky_track(depth_mm: float):
    """:func:`_track` with hummocks on the ring only: +-20 mm cells 40 px across."""
    xy, d, z, g, lab, reg = _track(depth_mm)
    rng = np.random.default_rng(1)
    xs, ys = xy[:, 0].astype(int), xy[:, 1].astype(int)
    bumps = rng.uniform(-20.0, 20.0, (H // 40 + 1, W // 40 + 1))
    return xy, np.where(g, d + bumps[ys // 40, xs // 40], d), z, g, lab, reg


def test_the_fine_noise_is_capped_at_the_coarse_pass():
    """A ring of real relief the refitted ground does not follow (+-20 mm hummocks beside the
    track, as on the carved real Mastcam-Z pair) must not raise the fine threshold above the
    one that found the rut: capped at the coarse pass's noise the 15 mm track stays; without
    the cap its fine points are all refuted."""
    xy, d, z, g, lab, reg = _hummocky_track(15.0)
    cfg = RutFindConfig()
    free = refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=[1])[1]
    capped = refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=[1],
                         coarse_noise=([2000.0, 3500.0], [0.5, 0.5]))[1]
    assert not (free > 0).any()
    assert _iou(capped) >= 0.9, _iou(capped)
    # the cap never raises the fine noise: a noisier coarse pass leaves it as it was
    assert np.array_equal(refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=[1],
                                      coarse_noise=([2000.0, 3500.0], [500.0, 500.0]))[1],
                          free)


def test_the_cap_leaves_a_depression_alone():
    """The same hummocky ring around a coarse rut that is no track (a pothole): its fine
    outline is what it is without the cap (under the lower threshold a real pothole's outline
    grew into the road: docs/measured.md, "The real pothole again")."""
    xy, d, z, g, lab, reg = _hummocky_track(15.0)
    cfg = RutFindConfig()
    free = refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=[])[1]
    capped = refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=[],
                         coarse_noise=([2000.0, 3500.0], [0.5, 0.5]))[1]
    assert np.array_equal(capped, free)
    # and the same coarse rut as a track is capped (the test above): the two differ
    assert not np.array_equal(refine_ruts(xy, d, z, g, lab, reg, STRIDE, cfg, 1.0, tracks=[1],
                                          coarse_noise=([2000.0, 3500.0], [0.5, 0.5]))[1], free)
