"""The demo ground's relief besides the tracks: smooth noise, compact depressions.

Written by hand (no library renders synthetic regolith): value noise (a random grid upsampled
bicubically with OpenCV), FFT-filtered periodic noise, and the analytic outlines of a footprint
and a pothole.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .config import SceneConfig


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


def _depression_relief(config: SceneConfig, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    sd = _depression_sd(config, x, y)
    ww = config.depression_wall_mm
    w = np.where(sd <= -ww, 1.0, np.where(sd >= 0.0, 0.0,
                 0.5 - 0.5 * np.cos(np.pi * np.clip(-sd / ww, 0.0, 1.0))))
    return -config.depression_depth_mm * w


def depression_radius_mm(config: SceneConfig) -> float:
    """Radius of a circle around the depression's centre that contains it."""
    if config.depression == "none":
        return 0.0
    L, W = config.depression_size_mm
    a3, _, a5, _ = config.depression_shape
    return 0.5 * max(L, W) * (1.0 + abs(a3) + abs(a5))

