"""Server-side picking: the front-most point nearest a click ray, within a few pixels.

viser's point clouds are not clickable; a scene-level click gives the ray (origin, direction)
in world coordinates. The pick is the point within a cone of ``tol_px`` pixels around the ray
that lies on the front surface (smallest distance along the ray, within a thin slab), and
among those the one nearest the ray.

The acceleration structure is scipy's KD-tree over the points, built once. A ray is clipped
to the cloud's bounding box and covered by balls along it (spacing = the cone's radius
there); one vectorised ``query_ball_point`` call returns the candidates, which are tested
exactly. The ball cover is written here because neither scipy nor Open3D offers a ray/cone
query on points (Open3D's RaycastingScene intersects triangles only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_BALLS = 4000


@dataclass(frozen=True)
class Pick:
    """A picked point.

    Attributes:
        index: the point's index.
        t: distance along the ray (same units as the points).
        offset: perpendicular distance from the ray.
        n_candidates: points inside the pick cone.
    """

    index: int
    t: float
    offset: float
    n_candidates: int


class RayPicker:
    """Pick points along rays. Build once per cloud; ``pick`` is thread-safe (read-only).

    Args:
        points: (n, 3) float points (any unit; rays must be in the same frame and unit).
        leafsize: KD-tree leaf size.
        normal: (3,) optional direction along which the cloud is thin (the ground normal):
            rays are also clipped to the slab the points occupy along it, so an oblique ray
            is covered by a few balls instead of crossing the whole bounding box.
    """

    def __init__(self, points: np.ndarray, leafsize: int = 32, normal=None):
        from scipy.spatial import cKDTree

        self.points = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
        if self.points.ndim != 2 or self.points.shape[1] != 3 or len(self.points) == 0:
            raise ValueError(f"points must be a non-empty (n, 3) array, got {self.points.shape}")
        self.tree = cKDTree(self.points, leafsize=leafsize, balanced_tree=False)
        self.lo = self.points.min(axis=0)
        self.hi = self.points.max(axis=0)
        self.normal = None
        if normal is not None:
            self.normal = np.asarray(normal, np.float64) / np.linalg.norm(normal)
            h = self.points @ self.normal
            self.slab = (float(h.min()), float(h.max()))

    def _clip(self, o: np.ndarray, d: np.ndarray, pad: float) -> tuple[float, float] | None:
        """[t0, t1] of the ray inside the bounding box grown by ``pad`` (slab test)."""
        lo, hi = self.lo - pad, self.hi + pad
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            ta, tb = (lo - o) * inv, (hi - o) * inv
        tmin = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb))
        tmax = np.where(np.isnan(tb), np.inf, np.maximum(ta, tb))
        # d == 0 on an axis: inside the slab or never
        flat = d == 0
        if np.any(flat & ((o < lo) | (o > hi))):
            return None
        tmin = np.where(flat, -np.inf, tmin)
        tmax = np.where(flat, np.inf, tmax)
        t0, t1 = max(float(tmin.max()), 0.0), float(tmax.min())
        return (t0, t1) if t1 >= t0 else None

    def candidates(self, origin, direction, tan_tol: float, min_radius: float = 0.0):
        """Indices of points inside the cone (apex ``origin``, half-angle atan(tan_tol),
        radius at least ``min_radius``), with their t and perpendicular offset."""
        o = np.asarray(origin, np.float64).reshape(3)
        d = np.asarray(direction, np.float64).reshape(3)
        d = d / np.linalg.norm(d)
        extent = float(np.linalg.norm(self.hi - self.lo))
        r_max = min_radius + tan_tol * (np.linalg.norm(o - 0.5 * (self.lo + self.hi)) + extent)
        span = self._clip(o, d, r_max)
        empty = np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        if span is None:
            return empty
        t0, t1 = span
        if self.normal is not None:  # clip to the slab lo <= (o + t d) . n <= hi (+ r_max)
            ho, hd = float(o @ self.normal), float(d @ self.normal)
            lo, hi = self.slab[0] - r_max, self.slab[1] + r_max
            if abs(hd) < 1e-12:
                if not lo <= ho <= hi:
                    return empty
            else:
                ta, tb = sorted(((lo - ho) / hd, (hi - ho) / hd))
                t0, t1 = max(t0, ta), min(t1, tb)
                if t1 < t0:
                    return empty

        def radius(t):
            return np.maximum(min_radius, tan_tol * t)

        # Ball centres: step = the cone radius there (geometric where the cone dominates).
        ts = [t0]
        while ts[-1] < t1 and len(ts) < MAX_BALLS:
            ts.append(ts[-1] + max(float(radius(ts[-1])), 1e-9 * max(extent, 1.0)))
        ts = np.asarray(ts)
        step = np.diff(np.append(ts, ts[-1] + radius(ts[-1])))
        if ts[-1] < t1:  # too many balls: widen them to cover the rest (still a superset)
            ts = np.linspace(t0, t1, MAX_BALLS)
            step = np.full(len(ts), (t1 - t0) / (MAX_BALLS - 1))
        # A ball of radius sqrt(r(t+step)^2 + step^2) around each centre covers the cone
        # slice [t, t + step].
        rb = np.sqrt(radius(ts + step) ** 2 + step**2)
        lists = self.tree.query_ball_point(o + ts[:, None] * d, rb, return_sorted=False)
        sizes = np.fromiter((len(x) for x in lists), np.int64, len(lists))
        if sizes.sum() == 0:
            return empty
        idx = np.unique(np.concatenate([np.asarray(x, np.int64) for x in lists if x]))
        v = self.points[idx] - o
        t = v @ d
        off = np.linalg.norm(v - t[:, None] * d, axis=1)
        ok = (t > 0) & (off <= radius(t))
        return idx[ok], t[ok], off[ok]

    def pick(self, origin, direction, tan_tol: float, min_radius: float = 0.0,
             slab: float | None = None) -> Pick | None:
        """The front-most point near the ray, or None.

        Args:
            origin, direction: the ray (direction need not be unit).
            tan_tol: tangent of the pick cone's half-angle (pixels x pixel angle).
            min_radius: the cone's radius never drops below this (about half a point size).
            slab: thickness of the front surface along the ray; default 2 cone radii at the
                nearest candidate.
        """
        idx, t, off = self.candidates(origin, direction, tan_tol, min_radius)
        if len(idx) == 0:
            return None
        t_front = float(t.min())
        if slab is None:
            slab = 2.0 * max(min_radius, tan_tol * t_front)
        front = t <= t_front + slab
        rel = off[front] / np.maximum(min_radius, tan_tol * t[front])  # offset in cone radii
        k = np.flatnonzero(front)[np.argmin(rel)]
        return Pick(int(idx[k]), float(t[k]), float(off[k]), int(len(idx)))


def tan_tolerance(tol_px: float, fov_y_rad: float, image_height_px: int) -> float:
    """Tangent of the angle ``tol_px`` pixels subtend at the image centre."""
    return float(tol_px) * 2.0 * np.tan(fov_y_rad / 2.0) / max(int(image_height_px), 1)
