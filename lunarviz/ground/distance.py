"""Two picked points: their distance, the height difference along the ground's up, and the
horizontal distance (issue 23 part 2; headless, the viewer's two-click measurement calls it).

"Up" is the ground plane's normal (toward the camera) in the camera frame, or a frame's up
(:attr:`lunarviz.ground.section.GroundFrame.up`: the rover frame's -z). The horizontal distance
is the distance in the plane perpendicular to it, so ``distance^2 = height^2 + horizontal^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError


@dataclass(frozen=True)
class Distance:
    """Between two points ``a`` and ``b`` (mm, left-camera frame).

    Attributes:
        distance_mm: the straight distance.
        height_mm: ``b`` above ``a`` along up (negative: ``b`` lower).
        horizontal_mm: the distance perpendicular to up.
    """

    distance_mm: float
    height_mm: float
    horizontal_mm: float

    def as_dict(self) -> dict:
        return {"distance_mm": round(self.distance_mm, 3), "height_mm": round(self.height_mm, 3),
                "horizontal_mm": round(self.horizontal_mm, 3)}


def distance(a_mm, b_mm, up) -> Distance:
    """The distance from ``a_mm`` to ``b_mm`` (3,) and its parts along and across ``up`` (3,,
    any length, e.g. ``plane.normal``).

    Raises:
        GeometryError: a point or up not finite, or up of zero length.
    """
    a = np.asarray(a_mm, np.float64).ravel()
    b = np.asarray(b_mm, np.float64).ravel()
    u = np.asarray(up, np.float64).ravel()
    if a.shape != (3,) or b.shape != (3,) or u.shape != (3,) or not (
            np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(u).all()):
        raise GeometryError("a distance needs two finite 3-D points and a finite up")
    n = float(np.linalg.norm(u))
    if n == 0:
        raise GeometryError("up has zero length")
    d = b - a
    h = float(d @ u) / n
    dist = float(np.linalg.norm(d))
    return Distance(dist, h, math.sqrt(max(dist * dist - h * h, 0.0)))


__all__ = ["Distance", "distance"]
