"""measure(): points -> plane -> depth -> soil, on a synthetic rut with exact truth."""

from __future__ import annotations

import numpy as np

from lunarviz.measure import measure
from lunarviz.soil import load_model


def rut_scene(n=40_000, seed=0):
    rng = np.random.default_rng(seed)
    normal = np.array([0.05, -0.72, -0.69])
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-1000, 1000, (n, 2))
    segments = np.array([3.0, 7.0, 10.5, 14.0, 18.0])  # one per single-state zone
    seg = np.clip(((uv[:, 1] + 1000) / 400).astype(int), 0, 4)
    in_rut = np.abs(uv[:, 0]) < 75
    depth = np.where(in_rut, segments[seg], 0.0)
    pts = -1500 * normal + uv[:, :1] * e1 + uv[:, 1:] * e2 - depth[:, None] * normal
    return pts, depth, in_rut, seg, normal


def test_measure_recovers_depths_and_states():
    pts, depth, in_rut, seg, normal = rut_scene()
    m = measure(pts, ground_mask=~in_rut, rut_mask=in_rut)
    assert m.plane.normal @ normal > 0.99999
    assert np.max(np.abs(m.depth_mm - depth)) < 1e-6
    names = np.array(load_model().code_names)[m.soil.state_code[in_rut]]
    expected = np.array(["compacted", "relatively_compacted", "natural", "relatively_loose",
                         "loose"])[seg[in_rut]]
    assert np.array_equal(names, expected)
    assert m.plane.inliers[~in_rut].all() and not m.plane.inliers[in_rut].any()


def test_measure_without_masks_finds_the_ground_by_ransac():
    pts, depth, in_rut, _, _ = rut_scene(seed=1)
    m = measure(pts)
    assert np.max(np.abs(m.depth_mm - depth)) < 1e-6
    assert np.array_equal(m.rut_mask, depth > 1.0)
