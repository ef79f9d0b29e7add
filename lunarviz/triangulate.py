"""Triangulation of rectified matches with per-point reprojection error and depth uncertainty.

Points come from linear least-squares (DLT) triangulation with the rectification's P1, P2
(which act on the LEFT-camera frame), vectorised over points; ``cv2.triangulatePoints`` gives
the same points (:func:`triangulate_cv`) but runs a per-point SVD, far too slow for dense
clouds. For each point:

* the reprojection error (px): the larger of the left and right distances between the
  rectified match and the projection of the triangulated point;
* the depth uncertainty from a stated disparity uncertainty sigma_d (px). In the calibrated
  (rectified, parallel) geometry ``Z = f B / d`` so ``sigma_Z = Z^2 sigma_d / (f B)``, with Z the
  depth along the rectified optical axis; the point moves along its viewing ray
  (``dP = P * dZ / Z``), so its displacement along a unit plane normal n is
  ``|n . P| / Z * sigma_Z``. For the weak modes (no Q) the same quantities come from a central
  finite difference of the triangulation in the disparity (exact for a linear triangulation).

Points whose reprojection error exceeds a stated bound are dropped and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Triangulation:
    """Triangulated points. n = number of matches given; ``keep`` says which survived.

    Attributes:
        points_mm: (n, 3) float64 in the left-camera frame (mm when the geometry is metric).
        reproj_px: (n,) float64 reprojection error, px (max of left and right).
        z_mm: (n,) float64 depth along the rectified optical axis (calibrated) or the
            left camera's z (weak modes).
        sigma_z_mm: (n,) float64 standard deviation of z from ``sigma_d_px``.
        ray_shift_mm: (n, 3) float64 displacement of the point per +1 sigma_d of disparity
            (along its viewing ray); dot with a plane normal for the depth-below-plane sigma.
        keep: (n,) bool, finite, in front of both cameras and within ``max_reproj_px``.
        n_dropped_reproj: matches dropped by the reprojection bound.
        n_dropped_invalid: matches dropped as non-finite or behind the cameras.
        sigma_d_px: the stated disparity uncertainty used.
        max_reproj_px: the stated reprojection bound used.
    """

    points_mm: np.ndarray
    reproj_px: np.ndarray
    z_mm: np.ndarray
    sigma_z_mm: np.ndarray
    ray_shift_mm: np.ndarray
    keep: np.ndarray
    n_dropped_reproj: int
    n_dropped_invalid: int
    sigma_d_px: float
    max_reproj_px: float

    def sigma_along_mm(self, normal: np.ndarray) -> np.ndarray:
        """(n,) standard deviation of the point's position along the unit vector ``normal``."""
        n = np.asarray(normal, np.float64).reshape(3)
        return np.abs(self.ray_shift_mm @ n)


def _linear(P1: np.ndarray, P2: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Linear least-squares (DLT) triangulation, inhomogeneous form, vectorised.

    Written by hand because ``cv2.triangulatePoints`` runs one SVD per point (~15 us each,
    2 s for 140k points); this solves every point's 3x3 normal equations of the same four
    DLT rows at once (same answer for points at finite distance; the tests compare them).
    """
    n = len(a)
    if n == 0:
        return np.zeros((0, 3))
    rows = np.empty((n, 4, 4))
    rows[:, 0] = a[:, :1] * P1[2] - P1[0]
    rows[:, 1] = a[:, 1:2] * P1[2] - P1[1]
    rows[:, 2] = b[:, :1] * P2[2] - P2[0]
    rows[:, 3] = b[:, 1:2] * P2[2] - P2[1]
    # scale each row to unit norm (as the homogeneous DLT would weigh them)
    rows /= np.linalg.norm(rows[:, :, :3], axis=2, keepdims=True)
    A = rows[:, :, :3]
    c = -rows[:, :, 3]
    AtA = np.einsum("nki,nkj->nij", A, A)
    Atc = np.einsum("nki,nk->ni", A, c)
    with np.errstate(all="ignore"):
        try:
            return np.linalg.solve(AtA, Atc[..., None])[..., 0]
        except np.linalg.LinAlgError:
            out = np.full((n, 3), np.nan)
            ok = np.abs(np.linalg.det(AtA)) > 1e-300
            out[ok] = np.linalg.solve(AtA[ok], Atc[ok][..., None])[..., 0]
            return out


def triangulate_cv(P1: np.ndarray, P2: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Reference: ``cv2.triangulatePoints`` (homogeneous DLT), (n, 2) -> (n, 3)."""
    X = cv2.triangulatePoints(P1, P2, np.asarray(a, np.float64).T, np.asarray(b, np.float64).T)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (X[:3] / X[3]).T


def _project(P: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = X @ P[:, :3].T + P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:3], h[:, 2]


def triangulate(
    P1: np.ndarray,
    P2: np.ndarray,
    xy_left: np.ndarray,
    xy_right: np.ndarray,
    sigma_d_px: float = 0.05,
    max_reproj_px: float = 1.0,
    R1: np.ndarray | None = None,
    chunk: int = 500_000,
) -> Triangulation:
    """Triangulate rectified matches.

    Args:
        P1, P2: (3, 4) projections of left-camera-frame points to rectified left/right pixels.
        xy_left, xy_right: (n, 2) rectified positions of the matches (same rows after
            rectification; the right x is left x minus the disparity).
        sigma_d_px: stated disparity uncertainty (px, one sigma).
        max_reproj_px: points with a larger reprojection error are dropped.
        R1: (3, 3) rotation left-camera frame -> rectified left frame (calibrated mode); with
            it ``sigma_z_mm`` uses the closed form ``Z^2 sigma_d / (f B)``.
        chunk: points per ``cv2.triangulatePoints`` call (bounds memory).

    Returns:
        :class:`Triangulation`.
    """
    a = np.asarray(xy_left, np.float64).reshape(-1, 2)
    b = np.asarray(xy_right, np.float64).reshape(-1, 2)
    n = len(a)
    X = np.empty((n, 3))
    Xp = np.empty((n, 3))
    Xm = np.empty((n, 3))
    dx = np.array([[sigma_d_px, 0.0]])
    for s in range(0, n, chunk):
        sl = slice(s, s + chunk)
        X[sl] = _linear(P1, P2, a[sl], b[sl])
        # disparity d = xl - xr: +sigma_d means the right x moves left
        Xp[sl] = _linear(P1, P2, a[sl], b[sl] - dx)
        Xm[sl] = _linear(P1, P2, a[sl], b[sl] + dx)
    pl, wl = _project(P1, X)
    pr, wr = _project(P2, X)
    err = np.maximum(np.linalg.norm(pl - a, axis=1), np.linalg.norm(pr - b, axis=1))
    ray = 0.5 * (Xp - Xm)
    if R1 is not None:
        z = X @ np.asarray(R1)[2]
        # P2[0, 3] = -f * B for the parallel rectified pair (stereoRectify): B in mm
        fb = abs(float(P2[0, 3]) - float(P1[0, 3]))
        sigma_z = z**2 * sigma_d_px / fb if fb > 0 else np.abs(ray @ np.asarray(R1)[2])
    else:
        z = X[:, 2]
        sigma_z = np.abs(ray[:, 2])
    finite = np.all(np.isfinite(X), axis=1) & np.isfinite(err)
    if R1 is not None:  # metric, calibrated: in front of both cameras
        finite &= (wl > 0) & (wr > 0)
    else:  # homographies may flip the sign of w as a whole: keep the majority side
        sl, sr = np.sign(np.median(wl[finite])) if finite.any() else 1.0, \
            np.sign(np.median(wr[finite])) if finite.any() else 1.0
        finite &= (wl * sl > 0) & (wr * sr > 0)
    within = err <= max_reproj_px
    keep = finite & within
    return Triangulation(
        points_mm=X,
        reproj_px=err,
        z_mm=z,
        sigma_z_mm=np.asarray(sigma_z, np.float64),
        ray_shift_mm=ray,
        keep=keep,
        n_dropped_reproj=int((finite & ~within).sum()),
        n_dropped_invalid=int((~finite).sum()),
        sigma_d_px=float(sigma_d_px),
        max_reproj_px=float(max_reproj_px),
    )


def triangulate_disparity(
    P1: np.ndarray,
    P2: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    disparity: np.ndarray,
    **kw,
) -> Triangulation:
    """Triangulate dense matches given as rectified left pixels and their disparity.

    Args:
        P1, P2: as :func:`triangulate`.
        x, y: (n,) rectified left pixel coordinates.
        disparity: (n,) px, the right match is at (x - disparity, y).
        **kw: passed to :func:`triangulate`.
    """
    x = np.asarray(x, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    d = np.asarray(disparity, np.float64).ravel()
    return triangulate(P1, P2, np.column_stack([x, y]), np.column_stack([x - d, y]), **kw)
