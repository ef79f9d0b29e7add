"""The demo ground's relief besides the tracks: smooth noise, the undisturbed surface (metre-
scale relief and sand ripples), partly buried boulders, compact depressions.

The undisturbed surface ``S(x, y)`` (G's z, mm) is what a wheel has not touched: the sum of

* relief (``relief_mm``): value noise of ~1.5 m and ~0.6 m features, its best plane over the
  view's bounds removed, scaled so its peak |height| over those bounds is ``relief_mm``;
* sand ripples (``ripple_amplitude_mm``, ``ripple_wavelength_mm``): crest lines across the
  wave vector at ``ripple_angle_deg``, wobbling sideways (``ripple_sinuosity``), with an
  asymmetric profile: a gentle cosine rise over ``ripple_stoss`` of a wavelength (the stoss
  side) and a steep cosine fall over the rest (the lee side), from -A to +A.

The tracks, craters, the depression and the pebbles are carved into (added onto) ``S``; the
boulders are ellipsoids sunk into it. ``S`` is sampled at the height field's nodes and, like the
mesh, interpolated linearly over its triangles (:func:`mesh_interp`), so the depth of a
rendered point below ``S`` is exact.

Written by hand (no library renders synthetic regolith): value noise (a random grid upsampled
bicubically with OpenCV), FFT-filtered periodic noise, the ripple profile, the boulders, and the
analytic outlines of a footprint and a pothole.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .config import Boulder, SceneConfig

RIPPLE_CREST_ZONE = 0.5  # class_ids.png: ripple height above this fraction of A
BOULDER_DIAMETERS_MM = (20.0, 300.0)
BOULDER_SIZE_EXPONENT = 1.3  # cumulative: N(> D) ~ D**-1.3 (many small, few large)


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _octave(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """Unit-variance smooth noise of ``shape`` with features ~``cell`` samples across: a
    random grid upsampled with bicubic interpolation (value noise)."""
    h, w = shape
    if cell <= 1.0:
        return rng.standard_normal(shape, dtype=np.float32)
    gh, gw = int(math.ceil(h / cell)) + 4, int(math.ceil(w / cell)) + 4
    g = rng.standard_normal((gh, gw), dtype=np.float32)
    big = cv2.resize(g, (int(round(gw * cell)), int(round(gh * cell))),
                     interpolation=cv2.INTER_CUBIC)
    o = int(round(2 * cell))
    out = big[o:o + h, o:o + w]
    out = out - out.mean()
    return out / max(float(out.std()), 1e-6)


def _periodic_noise(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, n) float32 periodic noise of unit variance with a ~1/sqrt(f) amplitude spectrum
    over wavelengths of 2 to n/4 samples (FFT-filtered white noise)."""
    white = rng.standard_normal((n, n)).astype(np.float32)
    f = np.fft.rfft2(white)
    ky = np.fft.fftfreq(n)[:, None]
    kx = np.fft.rfftfreq(n)[None, :]
    k = np.sqrt(kx * kx + ky * ky)
    filt = np.where(k > 4.0 / n, 1.0 / np.sqrt(np.maximum(k, 1e-9)), 0.0)
    filt *= np.exp(-((k / 0.35) ** 2))
    out = np.fft.irfft2(f * filt, s=(n, n)).astype(np.float32)
    out -= out.mean()
    return out / max(float(out.std()), 1e-6)



# --------------------------------------------------------------------------- depressions


def _depression_sd(config: SceneConfig, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed horizontal distance to the depression's outline (< 0 inside): a rounded
    rectangle for a footprint, a wobbly circle for a pothole."""
    cx, cy = config.depression_centre_mm
    a = math.radians(config.depression_angle_deg)
    c, s = math.cos(a), math.sin(a)
    dx, dy = x - cx, y - cy
    u = c * dx + s * dy
    v = -s * dx + c * dy
    L, W = config.depression_size_mm
    if config.depression == "footprint":
        rc = 0.45 * W
        qx = np.abs(u) - 0.5 * L + rc
        qy = np.abs(v) - 0.5 * W + rc
        outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
        return outside + np.minimum(np.maximum(qx, qy), 0.0) - rc
    # pothole: radius varies with the angle (3rd and 5th harmonics); length/width stretch
    a3, p3, a5, p5 = config.depression_shape
    un, vn = u / (0.5 * L), v / (0.5 * W)
    th = np.arctan2(vn, un)
    rho = np.hypot(un, vn) / (1.0 + a3 * np.cos(3 * th + p3) + a5 * np.cos(5 * th + p5))
    return (rho - 1.0) * 0.5 * min(L, W)


def depression_weight(config: SceneConfig, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """1 on the depression's floor, a cosine down the walls, 0 outside."""
    sd = _depression_sd(config, x, y)
    ww = config.depression_wall_mm
    return np.where(sd <= -ww, 1.0, np.where(sd >= 0.0, 0.0,
                    0.5 - 0.5 * np.cos(np.pi * np.clip(-sd / ww, 0.0, 1.0))))


def _depression_relief(config: SceneConfig, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return -config.depression_depth_mm * depression_weight(config, x, y)


def depression_radius_mm(config: SceneConfig) -> float:
    """Radius of a circle around the depression's centre that contains it."""
    if config.depression == "none":
        return 0.0
    L, W = config.depression_size_mm
    a3, _, a5, _ = config.depression_shape
    return 0.5 * max(L, W) * (1.0 + abs(a3) + abs(a5))



# --------------------------------------------------------------------------- surface


def relief_grid(config: SceneConfig, shape: tuple[int, int], xs: np.ndarray, ys: np.ndarray,
                bounds_xy_mm: tuple[float, float, float, float]) -> np.ndarray:
    """(ny, nx) float64 metre-scale relief at the nodes (``xs``, ``ys``): zero mean and no
    tilt over ``bounds_xy_mm`` (x_min, x_max, y_min, y_max), peak |height| there
    ``relief_mm``."""
    rng = np.random.default_rng([config.terrain_seed, 1])
    g = config.grid_mm
    F = (_octave(rng, shape, 1500.0 / g).astype(np.float64)
         + 0.45 * _octave(rng, shape, 600.0 / g))
    xmin, xmax, ymin, ymax = bounds_xy_mm
    j0, j1 = np.searchsorted(xs, [xmin, xmax])
    i0, i1 = np.searchsorted(ys, [ymin, ymax])
    step = max(1, int(round(50.0 / g)))
    X, Y = np.meshgrid(xs[j0:j1:step], ys[i0:i1:step])
    A = np.column_stack([np.ones(X.size), X.ravel(), Y.ravel()])
    coef, *_ = np.linalg.lstsq(A, F[i0:i1:step, j0:j1:step].ravel(), rcond=None)
    F -= coef[0] + coef[1] * xs[None, :] + coef[2] * ys[:, None]
    peak = float(np.abs(F[i0:i1, j0:j1]).max())
    return F * (config.relief_mm / max(peak, 1e-9))


def ripple_unit(config: SceneConfig, x, y) -> np.ndarray:
    """The ripples' profile at G points, in [-1, 1] (1 on a crest line); times
    ``ripple_amplitude_mm`` it is their height."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    a = math.radians(config.ripple_angle_deg)
    c, s = math.cos(a), math.sin(a)
    sa, sl, sp = config.ripple_sinuosity
    across = c * x + s * y
    if sa > 0.0 and sl > 0.0:
        across = across + sa * np.sin(2.0 * math.pi * (-s * x + c * y) / sl + sp)
    q = np.mod(across / config.ripple_wavelength_mm + config.ripple_phase, 1.0)
    st = config.ripple_stoss
    rise = -np.cos(np.pi * q / st)
    fall = np.cos(np.pi * (q - st) / (1.0 - st))
    return np.where(q < st, rise, fall)


def surface_grid(config: SceneConfig, xs: np.ndarray, ys: np.ndarray,
                 bounds_xy_mm: tuple[float, float, float, float]) -> np.ndarray | None:
    """(ny, nx) float64 undisturbed surface S at the nodes, or None when it is the plane."""
    if not config.has_surface:
        return None
    S = np.zeros((len(ys), len(xs)))
    if config.relief_mm > 0.0:
        S += relief_grid(config, S.shape, xs, ys, bounds_xy_mm)
    if config.ripple_amplitude_mm > 0.0 and config.ripple_wavelength_mm > 0.0:
        S += config.ripple_amplitude_mm * ripple_unit(config, xs[None, :], ys[:, None])
    return S


def mesh_interp(grid: np.ndarray, x0: float, y0: float, g: float, x, y,
                outside: float = 0.0) -> np.ndarray:
    """Node values ``grid`` (ny, nx; node [i, j] at (x0 + j g, y0 + i g)) interpolated at G
    points as the height-field mesh interpolates its heights: linearly over the two
    triangles of each cell, split along the diagonal from node [i, j] to [i + 1, j + 1];
    ``outside`` beyond the grid (and where x or y is NaN)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    ny, nx = grid.shape
    fx = (x - x0) / g
    fy = (y - y0) / g
    ok = (fx >= 0) & (fx <= nx - 1) & (fy >= 0) & (fy <= ny - 1)
    fxc = np.where(ok, fx, 0.0)
    fyc = np.where(ok, fy, 0.0)
    j = np.minimum(np.floor(fxc).astype(np.int64), nx - 2)
    i = np.minimum(np.floor(fyc).astype(np.int64), ny - 2)
    tx, ty = fxc - j, fyc - i
    za, zb = grid[i, j], grid[i, j + 1]
    zc, zd = grid[i + 1, j], grid[i + 1, j + 1]
    upper = za + tx * (zb - za) + ty * (zd - zb)  # triangle (a, b, d): ty <= tx
    lower = za + ty * (zc - za) + tx * (zd - zc)  # triangle (a, d, c)
    return np.where(ok, np.where(ty <= tx, upper, lower), outside)


# --------------------------------------------------------------------------- boulders


def boulder_diameters(rng: np.random.Generator, n: int,
                      limits_mm: tuple[float, float] = BOULDER_DIAMETERS_MM,
                      exponent: float = BOULDER_SIZE_EXPONENT) -> np.ndarray:
    """``n`` sizes (long axis, mm) from a truncated power law: N(> D) ~ D**-exponent."""
    lo, hi = limits_mm
    u = rng.uniform(0.0, 1.0, n)
    k = -exponent
    return (lo**k - u * (lo**k - hi**k)) ** (1.0 / k)


def draw_boulder(rng: np.random.Generator, x: float, y: float, diameter_mm: float) -> Boulder:
    """A boulder of long axis ``diameter_mm`` at (x, y): random aspect, burial, outline wobble
    and albedo."""
    a = 0.5 * diameter_mm
    return Boulder(
        x_mm=float(x), y_mm=float(y), a_mm=float(a), b_mm=float(a * rng.uniform(0.6, 1.0)),
        c_mm=float(a * rng.uniform(0.45, 0.8)), burial=float(rng.uniform(0.2, 0.6)),
        angle_deg=float(rng.uniform(0.0, 180.0)),
        e2=float(rng.uniform(0.0, 0.08)), p2=float(rng.uniform(0.0, 2 * math.pi)),
        e3=float(rng.uniform(0.0, 0.06)), p3=float(rng.uniform(0.0, 2 * math.pi)),
        albedo=float(rng.uniform(0.7, 1.5)))


def boulder_reach_mm(b: Boulder) -> float:
    """Radius around the centre that contains the whole boulder."""
    return max(b.a_mm, b.b_mm) * (1.0 + abs(b.e2) + abs(b.e3))


def boulder_base_radius_mm(b: Boulder) -> float:
    """Radius around the centre that contains the boulder's outline on a flat surface."""
    return boulder_reach_mm(b) * math.sqrt(1.0 - b.burial**2)


def boulder_rho(b: Boulder, x, y) -> np.ndarray:
    """The boulder's normalised radius at G points (< 1 inside the ellipsoid's outline)."""
    a = math.radians(b.angle_deg)
    c, s = math.cos(a), math.sin(a)
    dx = np.asarray(x, np.float64) - b.x_mm
    dy = np.asarray(y, np.float64) - b.y_mm
    un = (c * dx + s * dy) / b.a_mm
    vn = (-s * dx + c * dy) / b.b_mm
    th = np.arctan2(vn, un)
    return np.hypot(un, vn) / (1.0 + b.e2 * np.cos(2 * th + b.p2) + b.e3 * np.cos(3 * th + b.p3))


def boulder_top(b: Boulder, base_mm: float, x, y) -> np.ndarray:
    """z of the boulder's top at G points (-inf outside its outline); ``base_mm`` is the
    undisturbed surface at its centre."""
    rho = boulder_rho(b, x, y)
    cap = b.c_mm * np.sqrt(np.clip(1.0 - rho * rho, 0.0, None))
    return np.where(rho < 1.0, base_mm - b.burial * b.c_mm + cap, -np.inf)
