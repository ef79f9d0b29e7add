"""Ground plane: RANSAC + least squares on a tilted synthetic plane with known truth."""

from __future__ import annotations

import numpy as np
import pytest

from lunarviz.errors import GeometryError
from lunarviz.ground.plane import fit_plane


def tilted_scene(n=60_000, outlier_frac=0.3, noise=0.2, seed=0):
    """Ground seen from a camera at the origin: 2.1 m away, normal tilted ~45 deg + a few deg."""
    rng = np.random.default_rng(seed)
    normal = np.array([0.05, -0.72, -0.69])  # toward the camera (the origin), not unit yet
    normal /= np.linalg.norm(normal)
    offset = 1480.0  # n . p + d = 0, d > 0: the origin is on the normal's side
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-1200, 1200, (n, 2))
    base = -offset * normal + uv[:, :1] * e1 + uv[:, 1:] * e2
    true_depth = np.zeros(n)
    out = rng.random(n) < outlier_frac
    # outliers: rut floor 2-25 mm below, berm/rock 3-40 mm above
    true_depth[out] = np.where(
        rng.random(out.sum()) < 0.7, rng.uniform(2, 25, out.sum()), -rng.uniform(3, 40, out.sum())
    )
    pts = base - true_depth[:, None] * normal + rng.normal(0, noise, (n, 1)) * normal
    return pts, normal, offset, true_depth, out


def test_tilted_plane_with_outliers_and_noise():
    pts, normal, offset, true_depth, out = tilted_scene()
    plane = fit_plane(pts, threshold_mm=1.0, rng=3)
    angle = np.degrees(np.arccos(np.clip(plane.normal @ normal, -1, 1)))
    assert angle < 0.05
    assert abs(plane.offset_mm - offset) < 0.05
    # known depths (noise-free positions) within 0.05 mm
    clean = -offset * normal - true_depth[:, None] * normal
    assert np.max(np.abs(plane.depth_mm(clean) - true_depth)) < 0.05
    assert np.linalg.norm(plane.normal) == pytest.approx(1.0)
    # the outliers come back as outliers, the ground as inliers
    assert not plane.inliers[out].any()
    assert plane.inliers[~out].mean() > 0.99
    assert plane.rms_mm == pytest.approx(0.2, rel=0.1)
    assert plane.n_inliers == plane.inliers.sum()


def test_normal_points_toward_the_viewpoint_and_depth_sign():
    pts, normal, offset, _, _ = tilted_scene(n=5000, outlier_frac=0.0, noise=0.0)
    plane = fit_plane(pts[::-1] * 1.0)
    assert plane.normal @ normal > 0.999  # toward the camera at the origin
    below = -offset * normal - 5.0 * normal
    above = -offset * normal + 2.0 * normal
    assert plane.depth_mm(below)[0] == pytest.approx(5.0, abs=1e-6)
    assert plane.depth_mm(above)[0] == pytest.approx(-2.0, abs=1e-6)
    # another viewpoint on the other side flips it
    flipped = fit_plane(pts, viewpoint=-3000 * normal)
    assert flipped.normal @ normal < -0.999


def test_seeded_and_in_plane_coordinates_are_isometric():
    pts, *_ = tilted_scene(n=20_000)
    a, b = fit_plane(pts, rng=7), fit_plane(pts, rng=7)
    assert np.array_equal(a.normal, b.normal) and a.offset_mm == b.offset_mm
    xy = a.to_plane_xy(pts[:200])
    d_xy = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    proj = pts[:200] - a.signed_distance(pts[:200])[:, None] * a.normal
    d_3d = np.linalg.norm(proj[:, None] - proj[None], axis=-1)
    assert np.allclose(d_xy, d_3d, atol=1e-6)


def test_nan_rows_are_ignored_and_reported_as_outliers():
    pts, normal, offset, _, _ = tilted_scene(n=3000, outlier_frac=0.0)
    pts[::10] = np.nan
    plane = fit_plane(pts)
    assert not plane.inliers[::10].any()
    assert abs(plane.offset_mm - offset) < 0.05


@pytest.mark.parametrize(
    "pts, message",
    [
        (np.zeros((2, 3)), "at least 3"),
        (np.c_[np.arange(100.0), 2 * np.arange(100.0), np.zeros(100)], "collinear"),
        (np.zeros((10, 2)), "shape"),
    ],
)
def test_degenerate_inputs(pts, message):
    with pytest.raises(GeometryError, match=message):
        fit_plane(pts)
