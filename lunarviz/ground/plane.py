"""The undisturbed ground plane and signed rut depth (eq. 3).

RANSAC finds the ground among outliers (rut floor, rocks, bad matches); a least-squares fit
(SVD of the centred inliers) then refines it, repeated until the inlier set settles. The normal
is oriented toward the viewpoint (the left camera, at the origin of its frame), so

    n . p + d = 0 on the plane,  depth_mm(p) = -(n . p + d)

is positive below the ground (in the rut) and negative above it (on berms).

:func:`reference_plane` is the rut finder's: RANSAC, then total least squares weighted by
the predicted noise (:func:`weighted_plane`), so the far field does not tilt it.

RANSAC is written here rather than taken from Open3D's ``segment_plane`` because it must be
reproducible by seed whatever the thread count and cheap on millions of points: hypotheses are
drawn in one batch and scored on a fixed random subsample; only the winner is scored on every
point. ``bench/bench_plane_soil.py`` times it against ``segment_plane``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError

MIN_POINTS = 3


def plane_basis(normal) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane of unit ``normal`` (e1 follows the camera's x axis
    where it can, e2 = normal x e1)."""
    n = np.asarray(normal, np.float64)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - n * (ref @ n)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


@dataclass(frozen=True)
class Plane:
    """A fitted plane ``normal . p + offset_mm = 0``.

    Attributes:
        normal: (3,) unit normal, pointing toward the viewpoint (up, out of the ground).
        offset_mm: d, so the signed distance of the viewpoint is positive.
        inliers: (n,) bool, the points the final fit used.
        rms_mm: RMS point-to-plane distance of the inliers.
        n_inliers: number of inliers.
        threshold_mm: the RANSAC inlier distance.
    """

    normal: np.ndarray
    offset_mm: float
    inliers: np.ndarray
    rms_mm: float
    n_inliers: int
    threshold_mm: float

    def signed_distance(self, points_mm) -> np.ndarray:
        """(n,) signed distance, positive on the viewpoint's side."""
        p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        return p @ self.normal + self.offset_mm

    def depth_mm(self, points_mm) -> np.ndarray:
        """(n,) signed depth below the plane (eq. 3 with sign): positive in the rut."""
        return -self.signed_distance(points_mm)

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Two unit vectors spanning the plane (:func:`plane_basis` of its normal)."""
        return plane_basis(self.normal)

    def to_plane_xy(self, points_mm) -> np.ndarray:
        """(n, 2) in-plane coordinates, mm (for the overlap rule's 200 mm circle)."""
        p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        e1, e2 = self.basis()
        return np.stack([p @ e1, p @ e2], axis=1)

    def as_dict(self) -> dict:
        """The ``ground.json`` contract."""
        return {
            "normal": [float(v) for v in self.normal],
            "offset_mm": float(self.offset_mm),
            "equation": "normal . p + offset_mm = 0, p in mm in the left-camera frame; "
            "depth_mm = -(normal . p + offset_mm), positive below the ground",
            "n_inliers": int(self.n_inliers),
            "rms_mm": float(self.rms_mm),
            "threshold_mm": float(self.threshold_mm),
        }


def _lsq_plane(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least squares: the normal is the right singular vector of the smallest singular
    value of the centred points, i.e. the eigenvector of the smallest eigenvalue of their 3x3
    scatter matrix (same result, without forming the n x 3 factor)."""
    c = p.mean(axis=0)
    r = p - c
    _, vecs = np.linalg.eigh(r.T @ r)
    n = vecs[:, 0]
    return n, float(-n @ c)


def fit_plane(
    points_mm,
    threshold_mm: float = 2.0,
    iterations: int = 1000,
    sample_size: int = 4096,
    confidence: float = 0.9999,
    rng: np.random.Generator | int | None = 0,
    viewpoint=(0.0, 0.0, 0.0),
    refine_rounds: int = 3,
    refine_size: int = 200_000,
) -> Plane:
    """Fit the ground plane to ``points_mm`` (n, 3) by RANSAC, then SVD least squares.

    Args:
        points_mm: (n, 3) candidate ground points, mm.
        threshold_mm: inlier distance for RANSAC and the refinement.
        iterations: most 3-point hypotheses (scored on a subsample of ``sample_size``);
            drawing stops early once ``confidence`` that an all-inlier sample was drawn is
            reached (the standard adaptive RANSAC bound, in batches of 64).
        rng: seed or generator.
        viewpoint: (3,) the normal is turned toward this point (the camera).
        refine_rounds: least-squares passes, each re-selecting the inliers.
        refine_size: at most this many random points enter the least-squares passes.

    Raises:
        GeometryError: too few points, or all points (nearly) collinear.
    """
    p = np.asarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise GeometryError(f"points must be an (n, 3) array, got shape {p.shape}")
    finite = np.isfinite(p).all(axis=1)
    idx_ok = None if finite.all() else np.flatnonzero(finite)
    n_pts = len(p) if idx_ok is None else len(idx_ok)
    if n_pts < MIN_POINTS:
        raise GeometryError(f"{n_pts} finite ground points: a plane needs at least {MIN_POINTS}")
    rng = np.random.default_rng(rng)

    def pick(k: int) -> np.ndarray:
        """Rows of up to k random finite points (all of them when there are fewer)."""
        if n_pts <= k:
            return p if idx_ok is None else p[idx_ok]
        i = rng.choice(n_pts, k, replace=False)
        return p[i if idx_ok is None else idx_ok[i]]

    sub = pick(sample_size)
    centre = sub.mean(axis=0)  # work centred: well-conditioned far from the origin
    sub = sub - centre
    extent = np.linalg.svd(sub, compute_uv=False)
    if extent[1] < 1e-9 * max(extent[0], 1e-300):
        raise GeometryError(f"the {n_pts} ground points are collinear: no unique plane")

    # All hypotheses at once: (iterations, 3) triples of subsample indices.
    tri = rng.integers(0, len(sub), size=(iterations, 3))
    a, b, c = sub[tri[:, 0]], sub[tri[:, 1]], sub[tri[:, 2]]
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    good = norm > 1e-12
    if not good.any():
        raise GeometryError("no non-degenerate 3-point sample: the points may be collinear")
    normals = normals[good] / norm[good, None]
    offsets = -np.einsum("ij,ij->i", normals, a[good])
    best_score, best = -1, 0
    for start in range(0, len(normals), 64):  # batches bound the memory to 64 x sample_size
        dist = np.abs(sub @ normals[start : start + 64].T + offsets[start : start + 64])
        score = (dist < threshold_mm).sum(axis=0)
        k = int(np.argmax(score))
        if score[k] > best_score:
            best_score, best = int(score[k]), start + k
        w = best_score / len(sub)
        needed = np.log(1 - confidence) / np.log(max(1 - w**3, 1e-12)) if w < 1 else 1
        if start + 64 >= needed:
            break
    n, d = normals[best], offsets[best]

    # Least squares on the inliers of a large random subset: beyond ~10^5 points the fit's
    # statistical error (noise / sqrt(n)) is far below any measurement noise, so the rest only
    # costs time. Inliers, RMS and depth are then evaluated on every point.
    q = pick(refine_size) - centre
    inl = np.abs(q @ n + d) < threshold_mm
    for _ in range(max(refine_rounds, 1)):
        if inl.sum() < MIN_POINTS:
            raise GeometryError(
                f"only {int(inl.sum())} of {n_pts} points lie within {threshold_mm} mm of any "
                "plane: no ground found"
            )
        n, d = _lsq_plane(q[inl])
        new = np.abs(q @ n + d) < threshold_mm
        if np.array_equal(new, inl):
            break
        inl = new
    else:
        n, d = _lsq_plane(q[inl])  # did not settle: fit the last inlier set
    d_world = d - n @ centre
    vp = np.asarray(viewpoint, dtype=np.float64)
    if n @ vp + d_world < 0:
        n, d_world = -n, -d_world
    resid_all = p @ n + d_world
    full = np.abs(resid_all) < threshold_mm  # NaN rows compare False
    resid = resid_all[full]
    return Plane(
        normal=n,
        offset_mm=float(d_world),
        inliers=full,
        rms_mm=float(np.sqrt(np.mean(resid**2))),
        n_inliers=int(full.sum()),
        threshold_mm=float(threshold_mm),
    )


def mad(v: np.ndarray) -> float:
    """1.4826 x the median absolute deviation from the median (NaN when empty)."""
    v = v[np.isfinite(v)]
    return float(1.4826 * np.median(np.abs(v - np.median(v)))) if v.size else float("nan")


def weighted_plane(p: np.ndarray, w: np.ndarray, prev: Plane) -> Plane:
    """Weighted total least squares plane (weighted centroid, smallest eigenvector of the
    weighted scatter), normal turned like ``prev``'s (toward the camera)."""
    w = w / w.sum()
    c = w @ p
    q = p - c
    _, vecs = np.linalg.eigh((q * w[:, None]).T @ q)
    n = vecs[:, 0]
    if n @ prev.normal < 0:
        n = -n
    d = -float(n @ c)
    r = q @ n
    return Plane(n, d, prev.inliers, float(np.sqrt(w @ (r * r))), len(p), prev.threshold_mm)


def reference_plane(points_mm: np.ndarray, z_mm: np.ndarray, near: np.ndarray,
                    threshold_mm: float, rng: np.random.Generator,
                    max_points: int = 60_000) -> tuple[Plane, np.ndarray, float]:
    """The reference plane of the coarse pass: RANSAC (:func:`lunarviz.ground.plane.fit_plane`)
    through the ``near`` points, then two rounds of total least squares weighted by
    1 / sigma^2 with sigma = a Z^2 (a robust over the near points), the ground = points within
    3 sigma(Z). Unweighted, the far field (noise ~ Z^2) tilts the plane.

    Returns:
        (plane, inliers (n,) bool, a) with ``a`` the last noise coefficient (mm / mm^2).
    """
    P = points_mm
    near_idx = np.flatnonzero(near)
    if len(near_idx) > max_points:  # plenty for a plane; keeps the fit ~0.05 s
        near_idx = np.sort(rng.choice(near_idx, max_points, replace=False))
    plane = fit_plane(P[near_idx], threshold_mm=threshold_mm, rng=rng, viewpoint=(0.0, 0.0, 0.0))
    depth = plane.depth_mm(P)
    # first noise model sigma(Z) = a Z^2, robust over every near point (the ruts are a
    # minority), then the ground = points within 3 sigma(Z): a fixed RANSAC threshold that
    # fits the far field takes in the near ruts, whose depth then counts as "noise"
    a = mad(depth[near] / z_mm[near] ** 2)
    inl = near & (np.abs(depth) <= np.maximum(3.0 * a * z_mm**2, 0.5))
    for _ in range(2):
        if inl.sum() < 50:
            break
        plane = weighted_plane(P[inl], 1.0 / (a * z_mm[inl] ** 2) ** 2, plane)
        depth = plane.depth_mm(P)
        a = mad(depth[near] / z_mm[near] ** 2)
        inl = near & (np.abs(depth) <= np.maximum(3.0 * a * z_mm**2, 0.5))
    return plane, inl, a
