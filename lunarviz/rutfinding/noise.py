"""The depth noise by range: the rut threshold's scale and the matcher's sigma in range bins.

The geometry finder (:func:`lunarviz.rutfinding.geometry.find_ruts`) and its fine pass
(:func:`lunarviz.rutfinding.geometry.refine_ruts`) both read a robust scale of the ground's
depth in range-quantile bins (:func:`noise_bins`), the matcher's own median sigma in the same
bins (:func:`median_at`), and either at any range (:func:`noise_at`, Z^2 beyond the bins).
"""

from __future__ import annotations

import numpy as np


def noise_bins(z: np.ndarray, d: np.ndarray, a: float, n_bins: int = 12,
               min_per_bin: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The ground's depth noise by range: (range, sigma) at the centres of up to ``n_bins``
    range quantile bins, sigma = 1.4826 median |depth| (about 0, so a ground model that drifts
    with range counts as noise too), made non-decreasing with range. Stereo noise grows at
    least as Z^2; at coarse resolution the far field's texture blurs and it grows faster, so
    one a Z^2 fitted where most pixels are (near) would let far noise through as ruts."""
    ok = np.isfinite(z) & np.isfinite(d)
    z, d = z[ok], d[ok]
    nb = int(min(n_bins, len(z) // min_per_bin))
    if nb < 2:
        zz = np.array([2000.0])
        return zz, a * zz**2
    edges = np.quantile(z, np.linspace(0, 1, nb + 1))
    idx = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, nb - 1)
    zc = np.array([np.median(z[idx == i]) for i in range(nb)])
    sc = np.array([1.4826 * np.median(np.abs(d[idx == i])) for i in range(nb)])
    return zc, np.maximum.accumulate(np.maximum(sc, 1e-6))


def median_at(z: np.ndarray, v: np.ndarray, zc: np.ndarray) -> np.ndarray:
    """The median of ``v`` in range bins centred on ``zc`` (edges halfway between them)."""
    ok = np.isfinite(z) & np.isfinite(v)
    z, v = z[ok], v[ok]
    if z.size == 0:
        return np.full(len(zc), np.nan)
    edges = np.concatenate([[-np.inf], 0.5 * (zc[1:] + zc[:-1]), [np.inf]])
    idx = np.searchsorted(edges, z, side="right") - 1
    out = np.array([np.median(v[idx == i]) if (idx == i).any() else np.nan
                    for i in range(len(zc))])
    fin = np.isfinite(out)
    return np.interp(np.arange(len(zc)), np.flatnonzero(fin), out[fin]) if fin.any() else out


def noise_at(z: np.ndarray, zc: np.ndarray, sc: np.ndarray) -> np.ndarray:
    """sigma at ranges ``z`` from the bins: interpolated, Z^2 beyond either end."""
    z = np.asarray(z, np.float64)
    out = np.interp(z, zc, sc)
    lo, hi = z < zc[0], z > zc[-1]
    out[lo] = sc[0] * (z[lo] / zc[0]) ** 2
    out[hi] = sc[-1] * (z[hi] / zc[-1]) ** 2
    return out.astype(np.float32)


__all__ = ["median_at", "noise_at", "noise_bins"]
