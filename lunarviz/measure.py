"""From 3D points to rut depth, soil state and hardness: the stage every input shares.

Stereo reconstruction, a LiDAR cloud opened in the viewer and the benchmark all end here:
points (left-camera frame, mm) -> ground plane -> signed depth (eq. 3) -> in-plane coordinates
-> soil state(s) and hardness with the overlap rule's neighbours taken among rut points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plane import Plane, fit_plane
from .soil import SoilModel, SoilResult, classify, load_model


@dataclass(frozen=True)
class Measurement:
    """Per-point measurement of n points.

    Attributes:
        points_mm: (n, 3) points, mm.
        plane: the fitted ground plane.
        depth_mm: (n,) signed depth below the plane (positive in the rut).
        xy_mm: (n, 2) in-plane coordinates (the overlap rule's circle lives here).
        rut_mask: (n,) bool, points that may serve as the overlap rule's neighbours.
        soil: per-point soil judgment.
    """

    points_mm: np.ndarray
    plane: Plane
    depth_mm: np.ndarray
    xy_mm: np.ndarray
    rut_mask: np.ndarray
    soil: SoilResult


def measure(
    points_mm,
    ground_mask=None,
    rut_mask=None,
    model: SoilModel | None = None,
    threshold_mm: float = 2.0,
    rut_min_depth_mm: float = 1.0,
    radius_mm: float = 200.0,
    n_neighbours: int = 10,
    rng: np.random.Generator | int | None = 0,
    viewpoint=(0.0, 0.0, 0.0),
    plane: Plane | None = None,
) -> Measurement:
    """Fit the ground, measure depth and judge the soil of every point.

    Args:
        points_mm: (n, 3) points, mm (left-camera frame, or any frame with ``viewpoint``).
        ground_mask: (n,) bool, points known to be undisturbed ground (the rut's surroundings);
            None fits the plane to all points (RANSAC rejects the rut as outliers).
        rut_mask: (n,) bool, points in the rut (neighbour candidates for the overlap rule);
            None takes points deeper than ``rut_min_depth_mm``.
        model: soil model (default: the paper's).
        threshold_mm: RANSAC inlier distance.
        radius_mm, n_neighbours: the overlap rule.
        rng: seed or generator (RANSAC and the neighbour sampling).
        viewpoint: the plane's normal is turned toward it.
        plane: use this plane instead of fitting one.
    """
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng(rng)
    if plane is None:
        fit_pts = p if ground_mask is None else p[np.asarray(ground_mask, bool)]
        plane = fit_plane(fit_pts, threshold_mm=threshold_mm, rng=rng, viewpoint=viewpoint)
        if ground_mask is not None:  # inliers over all points, not only the ground subset
            inl = np.zeros(len(p), bool)
            inl[np.flatnonzero(np.asarray(ground_mask, bool))] = plane.inliers
            plane = Plane(
                plane.normal, plane.offset_mm, inl, plane.rms_mm, plane.n_inliers,
                plane.threshold_mm,
            )
    depth = plane.depth_mm(p)
    xy = plane.to_plane_xy(p)
    rut = depth > rut_min_depth_mm if rut_mask is None else np.asarray(rut_mask, bool)
    result = classify(
        depth,
        xy_mm=xy,
        neighbour_mask=rut,
        model=model or load_model(),
        radius_mm=radius_mm,
        n_neighbours=n_neighbours,
        rng=rng,
    )
    return Measurement(p, plane, depth, xy, rut, result)
