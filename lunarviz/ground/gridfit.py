"""The penalised least squares of a height field on a regular grid of nodes (bilinear between
them, regularised by a thin-plate penalty on their second differences): the design matrix,
the penalty and the solve that :func:`lunarviz.ground.terrain.fit_height_field` iterates.

Libraries: numpy, scipy.sparse (SuperLU). Written here: the grid's design and penalty.
"""

from __future__ import annotations

import math

import numpy as np


def bilinear(xy: np.ndarray, x0: float, y0: float, cx: float, cy: float, nx: int, ny: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4) node indices and bilinear weights of in-plane points (clamped to the grid)."""
    gx = np.clip((xy[:, 0] - x0) / cx, 0.0, nx - 1.0)
    gy = np.clip((xy[:, 1] - y0) / cy, 0.0, ny - 1.0)
    i = np.minimum(np.floor(gx).astype(np.int64), max(nx - 2, 0))
    j = np.minimum(np.floor(gy).astype(np.int64), max(ny - 2, 0))
    fx, fy = gx - i, gy - j
    i1, j1 = np.minimum(i + 1, nx - 1), np.minimum(j + 1, ny - 1)
    cols = np.column_stack([j * nx + i, j * nx + i1, j1 * nx + i, j1 * nx + i1])
    vals = np.column_stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    return cols, vals


def thin_plate_penalty(nx: int, ny: int, cx: float, cy: float):
    """Thin-plate penalty on the grid: the squared second derivatives along x, y and the
    mixed one (x2) as second differences over the node spacings, as a sparse (nx ny, nx ny)
    matrix (mm^-4)."""
    import scipy.sparse as sp

    def d2(n):
        if n < 3:
            return sp.csr_matrix((0, n))
        return sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(n - 2, n))

    def d1(n):
        if n < 2:
            return sp.csr_matrix((0, n))
        return sp.diags([-1.0, 1.0], [0, 1], shape=(n - 1, n))

    Ix, Iy = sp.identity(nx), sp.identity(ny)
    Dxx = sp.kron(Iy, d2(nx))
    Dyy = sp.kron(d2(ny), Ix)
    Dxy = sp.kron(d1(ny), d1(nx))
    return (Dxx.T @ Dxx / cx**4 + Dyy.T @ Dyy / cy**4
            + 2.0 * (Dxy.T @ Dxy) / (cx * cy) ** 2).tocsr()


def design_matrix(xy, x0, y0, cx, cy, nx, ny):
    """(n, nodes) sparse bilinear design matrix."""
    import scipy.sparse as sp

    cols, vals = bilinear(xy, x0, y0, cx, cy, nx, ny)
    rows = np.repeat(np.arange(len(xy)), 4)
    return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(len(xy), nx * ny))


def solve_grid(A, R, z, w, smooth_mm, prior=None, prior_w=0.0, n_extra=0):
    """Penalised weighted least squares of the height field (the nodes' heights): minimise
    sum w (z - A h)^2 + lambda h^T R h (+ prior_w w_node |h - prior|^2), lambda = w_node
    (smooth_mm / 2 pi)^4 with w_node the mean data weight of an occupied node (R of
    :func:`thin_plate_penalty`, per node area: the smoothing spline's lambda / rho).
    ``prior_w`` is one weight for every node or an array of the nodes' shape (0 where no
    pull). The last
    ``n_extra`` columns of ``A`` (a basis beside the nodes: the ripples' harmonics) are not
    penalised. M is positive definite: SuperLU's symmetric mode (no pivoting) factorises it."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu, spsolve

    n_nodes = A.shape[1]
    if n_extra:
        R = sp.block_diag((R, sp.csr_matrix((n_extra, n_extra)))).tocsr()
    AtW = A.T.multiply(w[None, :]).tocsr()
    N = (AtW @ A).tocsr()
    b = AtW @ z
    diag = N.diagonal()[:n_nodes - n_extra]
    occupied = diag > 0
    w_node = float(diag[occupied].mean()) if occupied.any() else 1.0
    lam = w_node * (smooth_mm / (2.0 * math.pi)) ** 4
    M = N + lam * R + sp.identity(n_nodes) * (1e-9 * w_node)
    pw = np.broadcast_to(np.asarray(prior_w, np.float64).ravel(), (prior.size,)) \
        if prior is not None else None
    if pw is not None and np.any(pw > 0):
        if n_extra:
            pw = np.concatenate([pw, np.zeros(n_extra)])
        M = M + sp.diags(pw * w_node)
        b = b + pw * w_node * np.concatenate([prior.ravel(), np.zeros(n_extra)])
    try:
        return np.asarray(splu(M.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                               options={"SymmetricMode": True}).solve(np.asarray(b, float)))
    except RuntimeError:  # exactly singular (degenerate data): the general solver's answer
        return np.asarray(spsolve(M.tocsc(), b))

__all__ = ["bilinear", "design_matrix", "solve_grid", "thin_plate_penalty"]
