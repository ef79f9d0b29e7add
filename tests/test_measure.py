"""measure(): points -> plane -> depth -> soil, on a synthetic rut with exact truth."""

from __future__ import annotations

import numpy as np

from lunarviz.ground.measure import measure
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
    expected = np.array(
        ["compacted", "relatively_compacted", "natural", "relatively_loose", "loose"]
    )[seg[in_rut]]
    assert np.array_equal(names, expected)
    assert m.plane.inliers[~in_rut].all() and not m.plane.inliers[in_rut].any()


def test_measure_without_masks_finds_the_ground_by_ransac():
    pts, depth, in_rut, _, _ = rut_scene(seed=1)
    m = measure(pts)
    assert np.max(np.abs(m.depth_mm - depth)) < 1e-6
    assert np.array_equal(m.rut_mask, depth > 1.0)


def test_overlap_neighbours_come_from_the_rut_floor_not_its_walls():
    """A 5.8 mm rut with 20 mm walls each side: with wall points as neighbours x drops below
    5.5 mm and (j) becomes (h); on the floor alone x stays 5.8 mm -> (j)."""
    rng = np.random.default_rng(2)
    n = 60_000
    a = rng.uniform(-300, 300, n)  # across the rut
    b = rng.uniform(-150, 150, n)  # along it
    depth = np.clip((75 - np.abs(a)) / 20, 0, 1) * 5.8  # floor |a| < 55, walls 55-75
    normal = np.array([0.0, 0.0, -1.0])  # camera above (z toward it is negative)
    pts = np.c_[a, b, 2000 + depth]
    in_rut = np.abs(a) < 75
    m = measure(pts, ground_mask=~in_rut, rut_mask=in_rut)
    assert m.plane.normal @ normal > 0.9999
    inner = np.abs(b) < 140  # one-sided differences at the cloud's edge
    walls = in_rut & (np.abs(a) > 57) & (np.abs(a) < 73) & inner
    floor = (np.abs(a) < 53) & inner
    assert (
        m.neighbour_mask[walls].mean() < 0.02
    )  # probes near the foot of a wall may be on the floor
    assert m.neighbour_mask[floor].mean() > 0.98
    centre = np.flatnonzero(floor & (np.abs(b) < 20))
    assert set(m.soil.condition[centre]) == {"j"}
    # a sparse cloud (slopes unknown) keeps its rut points as candidates
    sparse = rng.choice(n, 300, replace=False)
    ms = measure(pts[sparse], ground_mask=~in_rut[sparse], rut_mask=in_rut[sparse])
    assert ms.neighbour_mask[in_rut[sparse] & (depth[sparse] > 1)].mean() > 0.9
    # the same cloud without the slope test: walls are neighbours, x drops, (h) appears
    m2 = measure(pts, ground_mask=~in_rut, rut_mask=in_rut, floor_max_slope_deg=None)
    assert (m2.soil.condition[centre] == "h").mean() > 0.5
