"""Rut extraction from one grey image: the paper's Fig. 4 chain and the walls cue.

:func:`extract_rut` is the entry point of the image cues (``RutConfig.cue``, see
:mod:`lunarviz.rutfinding.config`):

``"walls"`` (default)  a rut under a low sun is a band between a SHADOWED wall and a LIT wall;
    its floor may have the ground's albedo and texture (it does in ``lunarviz demo`` renders,
    where the paper's intensity chain finds nothing). See :func:`_walls_chain`. The shallowest
    segments cast almost no shadow; they are recovered by continuing the bands along their
    fitted edges (``RutConfig.extend_frac``, :func:`_extend_bands`).
``"intensity"``  the paper's Fig. 4 chain (:func:`_chain`), for ruts whose grey level differs
    from the ground (churned or compacted soil, tread marks).
``"tracks"``  real single rover frames (sky, horizon, rocks, rover hardware; no stereo):
    :mod:`lunarviz.rutfinding.tracks`.

How each cue does against truth, and what was tried and dropped, is in ``docs/design.md``
(section "Rut finding: what was tried").

Stages of the intensity chain (each kept as a uint8 image in :attr:`RutMask.stages`, in this
order, so the pipeline can save them in ``output/debug/``):

``gray``        the input as 8-bit grey (:func:`lunarviz.imageio.to_gray_u8`: colour converted
                to grey, 16-bit shifted by its highest bit in use).
``flattened``   optional illumination flattening (grey divided by a heavy Gaussian blur of itself);
                not in the paper, off when ``RutConfig.flatten_sigma_frac`` is 0.
``equalized``   histogram equalisation (``cv2.equalizeHist``), the paper's Fig. 4(a).
``oriented``    the equalised image turned so that the rut is BRIGHT (inverted when the rut is
                darker than the ground). The morphology below then works as in the paper: closing
                removes small dark shadows inside the rut, dilation removes the "black holes" left.
``closed``      grey closing (``cv2.morphologyEx(MORPH_CLOSE)``), Fig. 4(b).
``dilated``     grey dilation (``cv2.dilate``), Fig. 4(c).
``blurred``     optional Gaussian low-pass of ``dilated`` (``RutConfig.blur_frac``; not in the
                paper).
``threshold``   ``blurred > t`` with t maximising Otsu's between-class variance, found by particle
                swarm optimisation (:func:`lunarviz.rutfinding.config.pso_otsu_threshold`, 50
                iterations), Fig. 4(d).
``smoothed``    Gaussian smoothing of the binary image, Fig. 4(e).
``binary``      re-binarised at half level (Fig. 4(h)).
``filled``      holes filled (``scipy.ndimage.binary_fill_holes``), Fig. 4(i).
``components``  every connected component (``cv2.connectedComponentsWithStats``): kept ones 255,
                dropped ones (rocks, craters, small or compact blobs) 96.
``mask``        the final rut mask, Fig. 4(j).

The walls cue keeps the same frame (gray, flattened, equalized, threshold, smoothed, binary,
filled, components, mask) with ``shadow``, ``lit``, ``walls`` (both: shadow 255, lit 127) and
``bridged`` in between, and ``extended`` (bands continued along their fitted edges, see
``RutConfig.extend_frac``) before ``mask``.

Polarity (intensity cue): the churned soil of a track may be brighter or darker than the
ground. ``RutConfig.polarity`` is ``"dark"``, ``"bright"`` or ``"auto"`` (run both and keep the
one whose kept components score higher, see :func:`extract_rut`).

Caveat (walls and intensity cues): on textured ground an equalised histogram is flat, so Otsu's
threshold of it is close to a median split; the intensity chain therefore works when the rut
covers a good part of the image or of ``RutConfig.roi``.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import cv2
import numpy as np
from scipy import ndimage

from ..errors import InputError
from ..imageio import to_gray_u8
from .config import (
    CUES,
    POLARITIES,
    RutConfig,
    RutMask,
    big_blur,
    component_table,
    odd,
    pso_otsu_threshold,
)
from .tracks import tracks_chain, with_growth

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the chain


def _select(filled: np.ndarray, stages: dict, cfg: RutConfig, t: int, polarity: str) -> RutMask:
    """Connected components of the filled binary image: keep the long, elongated, large ones
    (the ruts), drop rocks, craters and the ground itself."""
    h, w = filled.shape
    diag = float(np.hypot(h, w))
    labels, comp = component_table(filled)
    area_ok = (comp[:, 0] >= cfg.min_area_frac * h * w) & (comp[:, 0] <= cfg.max_area_frac * h * w)
    shape_ok = (comp[:, 1] >= cfg.min_elongation) & (comp[:, 2] >= cfg.min_length_frac * diag)
    ok = area_ok & shape_ok
    score = comp[:, 0] * np.minimum(comp[:, 1], 10.0) if len(comp) else np.zeros(0)
    order = np.argsort(-np.where(ok, score, -1.0))
    keep = np.zeros(len(comp), bool)
    keep[order[: cfg.max_components]] = True
    keep &= ok
    keep_lut = np.concatenate([[False], keep])
    mask = keep_lut[labels]
    comp_img = np.where(labels > 0, 96, 0).astype(np.uint8)
    comp_img[mask] = 255
    stages["components"] = comp_img
    stages["mask"] = mask.astype(np.uint8) * 255
    stats = np.column_stack([comp, keep.astype(np.float64)]) if len(comp) else np.zeros((0, 6))
    total = float(score[keep].sum()) if len(comp) else 0.0
    return RutMask(mask, int(t), polarity, stages, stats, total)


def _chain(gray: np.ndarray, polarity: str, cfg: RutConfig, rng) -> RutMask:
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    stages: dict[str, np.ndarray] = {"gray": gray}
    roi_mask = None
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        x0, x1 = max(0, min(x0, x1)), min(w, max(x0, x1))
        y0, y1 = max(0, min(y0, y1)), min(h, max(y0, y1))
        if x1 - x0 < 2 or y1 - y0 < 2:
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
        roi_mask = np.zeros((h, w), bool)
        roi_mask[y0:y1, x0:x1] = True

    img = gray
    if cfg.flatten_sigma_frac > 0:
        # Not in the paper: divide out the slow illumination gradient (sun, vignetting) so one
        # global threshold can separate a rut from the ground everywhere in the frame.
        s = cfg.flatten_sigma_frac * diag
        bg = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), s)
        ratio = gray.astype(np.float32) / np.maximum(bg, 1.0)
        img = cv2.normalize(ratio, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    stages["flattened"] = img

    if roi_mask is None:
        eq = cv2.equalizeHist(img)
    else:
        # Equalise with the histogram of the ROI only (a lookup table built from it).
        hist = np.bincount(img[roi_mask], minlength=256).astype(np.float64)
        cdf = np.cumsum(hist)
        cdf_min = cdf[np.nonzero(hist)[0][0]]
        lut = np.clip(np.round((cdf - cdf_min) / max(cdf[-1] - cdf_min, 1) * 255), 0, 255)
        eq = lut.astype(np.uint8)[img]
    stages["equalized"] = eq
    oriented = 255 - eq if polarity == "dark" else eq
    stages["oriented"] = oriented

    kc = odd(cfg.close_frac * diag)
    kd = odd(cfg.dilate_frac * diag)
    closed = cv2.morphologyEx(oriented, cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc)))
    stages["closed"] = closed
    dilated = cv2.dilate(closed, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd)))
    stages["dilated"] = dilated
    if cfg.blur_frac > 0:
        dilated = cv2.GaussianBlur(dilated, (0, 0), cfg.blur_frac * diag)
    stages["blurred"] = dilated

    t = pso_otsu_threshold(dilated, roi_mask, cfg.pso_iterations, cfg.pso_particles, rng)
    fg = dilated > t
    if roi_mask is not None:
        fg &= roi_mask
    stages["threshold"] = fg.astype(np.uint8) * 255

    ss = max(cfg.smooth_sigma_frac * diag, 0.3)
    smooth = cv2.GaussianBlur(stages["threshold"], (0, 0), ss)
    stages["smoothed"] = smooth
    binary = smooth >= 128
    stages["binary"] = binary.astype(np.uint8) * 255
    filled = ndimage.binary_fill_holes(binary)
    stages["filled"] = filled.astype(np.uint8) * 255

    return _select(filled, stages, cfg, int(t), polarity)


def _between(a: np.ndarray, b: np.ndarray, wmax: int) -> np.ndarray:
    """Pixels lying, along their row, between an ``a`` pixel on the left and a ``b`` pixel on
    the right at most ``wmax`` apart (both included). (H, W) bool -> (H, W) bool."""
    h, w = a.shape
    idx = np.broadcast_to(np.arange(w), (h, w))
    last_a = np.maximum.accumulate(np.where(a, idx, -10 * w), axis=1)
    next_b = np.minimum.accumulate(np.where(b, idx, 20 * w)[:, ::-1], axis=1)[:, ::-1]
    return (next_b - last_a <= wmax) & (last_a >= 0) & (next_b < w)


def _line_kernel(sigma: float, angle_deg: float) -> np.ndarray:
    """A 1-D Gaussian of ``sigma`` px laid along ``angle_deg`` (0 = along image rows)."""
    half = int(np.ceil(2.5 * sigma))
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    t = np.arange(-half, half + 1, dtype=np.float64)
    a = np.deg2rad(angle_deg)
    xs, ys = half + t * np.cos(a), half + t * np.sin(a)
    wts = np.exp(-0.5 * (t / sigma) ** 2)
    # bilinear splat of each tap so that every angle has the same total weight
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, wv in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = np.clip(x0 + dx, 0, 2 * half), np.clip(y0 + dy, 0, 2 * half)
        np.add.at(k, (yi, xi), (wts * wv).astype(np.float32))
    return k / k.sum()


def _oriented_z(img: np.ndarray, sigma: float, n_angles: int) -> tuple[np.ndarray, np.ndarray]:
    """Robust z-scores of ``img`` smoothed along ``n_angles`` directions (an oriented filter bank,
    ``cv2.filter2D``); returns the per-pixel minimum and maximum over the directions. Smoothing
    ALONG a wall averages the ground texture away and keeps the wall's contrast, so faint walls
    of shallow ruts stand out. For speed the bank runs at half resolution when sigma > 20 px
    (the z maps are scaled back up linearly)."""
    h, w = img.shape
    src = img
    if sigma > 20:
        src = cv2.resize(img, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
        sigma = sigma / 2
    zmin = np.full(src.shape, np.inf, np.float32)
    zmax = np.full(src.shape, -np.inf, np.float32)
    for ang in np.arange(n_angles) * (180.0 / n_angles):
        f = cv2.filter2D(src, cv2.CV_32F, _line_kernel(sigma, ang), borderType=cv2.BORDER_REFLECT)
        sub = f[::2, ::2]
        med = float(np.median(sub))
        mad = 1.4826 * float(np.median(np.abs(sub - med))) + 1e-9
        z = (f - med) / mad
        np.minimum(zmin, z, out=zmin)
        np.maximum(zmax, z, out=zmax)
    if src is not img:
        zmin = cv2.resize(zmin, (w, h), interpolation=cv2.INTER_LINEAR)
        zmax = cv2.resize(zmax, (w, h), interpolation=cv2.INTER_LINEAR)
    return zmin, zmax


def _walls_chain(gray: np.ndarray, cfg: RutConfig, rng) -> RutMask:
    """The walls cue: a rut seen under a low sun is a band whose one wall is in shadow and
    whose other wall is lit; the floor itself may look like the ground (same albedo texture).

    Stages: ``gray``; ``flattened`` (grey / Gaussian blur, removes albedo patches larger than the
    rut); ``equalized`` (the paper's histogram equalisation, for display and the PSO-Otsu value
    reported); ``shadow``, ``lit`` (robust z thresholds of the grey level smoothed ALONG each of
    ``wall_angles`` directions — an oriented filter bank, so faint walls of shallow ruts stand out
    of the texture — then the paper's closing and dilation of each map, then only long
    components: walls); ``walls`` (both maps); ``threshold`` (pixels between a lit and a shadowed
    wall along a row, at most ``max_width_frac`` apart; both orders — shadow on the left or on
    the right of the lit wall, which depends on the sun — are tried and the one whose components
    score higher wins); ``bridged`` (closing across rows where a wall fades); then the paper's
    ``smoothed``, ``binary``, ``filled``, ``components`` and ``mask``.

    Written here (no library segments ruts). The PSO-Otsu threshold of the equalised image is
    still computed and returned as ``RutMask.threshold`` for the record, but on textured ground
    an equalised histogram is flat, so Otsu alone is a median split and cannot isolate a thin
    band; the robust z thresholds replace it in this cue.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    stages: dict[str, np.ndarray] = {"gray": gray}
    sig = max(cfg.flatten_sigma_frac, 0.0) or 0.03
    bg = big_blur(gray.astype(np.float32), sig * diag)
    ratio = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0) / np.maximum(bg, 1.0)
    lo, hi = np.percentile(ratio, [0.5, 99.5])
    stages["flattened"] = np.clip((ratio - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    eq = cv2.equalizeHist(stages["flattened"])
    stages["equalized"] = eq
    t = pso_otsu_threshold(eq, None, cfg.pso_iterations, cfg.pso_particles, rng)
    if cfg.wall_smooth_frac > 0:
        zmin, zmax = _oriented_z(ratio, cfg.wall_smooth_frac * diag, cfg.wall_angles)
    else:
        med = float(np.median(ratio))
        mad = 1.4826 * float(np.median(np.abs(ratio - med))) + 1e-9
        zmin = zmax = (ratio - med) / mad
    kc = odd(cfg.wall_close_frac * diag)
    kd = odd(cfg.wall_dilate_frac * diag)
    ker_c = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc))
    ker_d = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd))

    def walls(m: np.ndarray, name: str) -> np.ndarray:
        m8 = m.astype(np.uint8) * 255
        m8 = cv2.morphologyEx(m8, cv2.MORPH_CLOSE, ker_c)
        m8 = cv2.dilate(m8, ker_d)
        labels, comp = component_table(m8 > 0)
        ok = comp[:, 2] >= cfg.wall_min_length_frac * diag if len(comp) else np.zeros(0, bool)
        out = np.concatenate([[False], ok])[labels]
        stages[name] = out.astype(np.uint8) * 255
        return out

    inside = np.ones((h, w), bool)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        inside[:] = False
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        if not inside.any():
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
    shadow = walls((zmin < -cfg.wall_z) & inside, "shadow")
    lit = walls((zmax > cfg.wall_z) & inside, "lit")
    stages["walls"] = np.maximum(stages["shadow"], stages["lit"] // 2)  # shadow 255, lit 127
    wmax = max(2, int(round(cfg.max_width_frac * w)))
    cands = [_between(lit, shadow, wmax), _between(shadow, lit, wmax)]

    results = []
    for fg in cands:
        st = dict(stages)
        st["threshold"] = fg.astype(np.uint8) * 255
        # bridge short breaks along the rut (a wall fading out for a few rows)
        kb = odd(cfg.bridge_frac * diag)
        st["bridged"] = cv2.morphologyEx(st["threshold"], cv2.MORPH_CLOSE,
                                         cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kb, kb)))
        ss = max(cfg.smooth_sigma_frac * diag, 0.3)
        st["smoothed"] = cv2.GaussianBlur(st["bridged"], (0, 0), ss)
        binary = st["smoothed"] >= 128
        st["binary"] = binary.astype(np.uint8) * 255
        filled = ndimage.binary_fill_holes(binary)
        st["filled"] = filled.astype(np.uint8) * 255
        results.append(_select(filled, st, cfg, int(t), "walls"))
    # the right pairing order (shadow left of the lit wall, or right of it: depends on the sun)
    # finds the ruts; the other one only finds scraps (or the ground between two ruts)
    best = max(results, key=lambda r: r.score)
    log.info("rut walls cue: pairing scores %.0f / %.0f", results[0].score, results[1].score)
    if cfg.extend_frac > 0 and best.mask.any():
        ext = _extend_bands(best.mask, cfg.extend_frac)
        st = {k: v for k, v in best.stages.items() if k != "mask"}
        st["extended"] = ext.astype(np.uint8) * 255
        st["mask"] = st["extended"]  # the final stage stays last
        best = replace(best, mask=ext, stages=st)
    return best


def _extend_bands(mask: np.ndarray, frac: float, min_span: float = 0.4,
                  max_rms_frac: float = 0.004) -> np.ndarray:
    """Extend each band of ``mask`` beyond its ends along straight edges fitted to it (written
    here: a per-row left/right edge, fitted by a robust straight line in the row index; for a
    band closer to horizontal the same on the transposed mask). Only bands that are long (they
    span at least ``min_span`` of the image along their axis) and straight (edge residual RMS
    at most ``max_rms_frac`` of the image diagonal) are extended, by at most ``frac`` times
    their own length; rows the band already covers are left alone. Curved tracks are therefore
    not extrapolated."""
    out = mask.copy()
    diag = float(np.hypot(*mask.shape))
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    for lab in range(1, n):
        comp = labels == lab
        ys, xs = np.nonzero(comp)
        if len(ys) < 20:
            continue
        evals, evecs = np.linalg.eigh(np.cov(np.vstack([xs, ys])))
        major = evecs[:, 1]
        vertical = abs(major[1]) >= abs(major[0])
        c = comp if vertical else comp.T
        o = out if vertical else out.T  # a view: writing into it writes into out
        H, W = c.shape
        rows = np.nonzero(c.any(axis=1))[0]
        span = rows.max() - rows.min() + 1
        if len(rows) < 10 or span < min_span * H:
            continue
        idx = np.arange(W)
        left = np.where(c[rows], idx, W).min(axis=1).astype(float)
        right = np.where(c[rows], idx, -1).max(axis=1).astype(float)
        fits, rms = [], []
        for edge in (left, right):
            keep = np.ones(len(rows), bool)
            for _ in range(3):  # robust straight line: refit without > 3 MAD residuals
                coef = np.polyfit(rows[keep], edge[keep], 1)
                res = edge - np.polyval(coef, rows)
                mad = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep]))) + 0.5
                keep = np.abs(res) <= 3 * mad
            fits.append(coef)
            rms.append(float(np.sqrt(np.mean(res[keep] ** 2))))
        if max(rms) > max_rms_frac * diag:
            log.info("rut band %d not extended: edge RMS %.1f px (curved or ragged)", lab,
                     max(rms))
            continue
        L = int(round(frac * span))
        new_rows = np.r_[np.arange(max(0, rows.min() - L), rows.min()),
                         np.arange(rows.max() + 1, min(H, rows.max() + 1 + L))]
        if len(new_rows) == 0:
            continue
        xl = np.polyval(fits[0], new_rows)
        xr = np.polyval(fits[1], new_rows)
        for r, a, b in zip(new_rows, xl, xr, strict=True):
            if b <= a or b < 0 or a > W - 1:
                continue
            o[r, max(0, int(np.ceil(a))):min(W, int(np.floor(b)) + 1)] = True
    return out


# --------------------------------------------------------------------------- entry point


def extract_rut(
    image: np.ndarray,
    config: RutConfig | None = None,
    rng: np.random.Generator | int | None = 0,
) -> RutMask:
    """Extract the rut mask from one image (the paper's Fig. 4 chain, or the walls or tracks cue).

    Args:
        image: (H, W) grey or (H, W, 3) BGR image, uint8/uint16/float.
        config: :class:`RutConfig` (None: the defaults).
        rng: seed or generator for the PSO.

    Returns:
        :class:`RutMask`. With ``polarity="auto"`` the chain runs for both polarities with the
        same seed and the one with the higher component score (sum of area x elongation of the
        kept components) wins. The mask may be empty (no elongated component found); the caller
        decides whether that is an error.
    """
    if config is None:
        config = RutConfig()
    if config.cue not in CUES:
        raise InputError(f"rut cue {config.cue!r}: expected one of {', '.join(CUES)}")
    if config.polarity not in POLARITIES:
        raise InputError(
            f"rut polarity {config.polarity!r}: expected one of {', '.join(POLARITIES)}")
    gray = to_gray_u8(image)
    if min(gray.shape) < 8:
        raise InputError(
            f"image of {gray.shape[1]}x{gray.shape[0]} px is too small for rut extraction")
    seed = np.random.default_rng(rng).integers(0, 2**63 - 1)
    full = gray
    H, W = gray.shape
    f = 1.0
    work = config.track_work_px if config.cue == "tracks" else config.work_px
    if work and max(H, W) > work:
        f = work / max(H, W)
        gray = cv2.resize(gray, (max(8, round(W * f)), max(8, round(H * f))),
                          interpolation=cv2.INTER_AREA)
        if config.roi is not None:
            config = replace(config, roi=tuple(int(round(v * f)) for v in config.roi))
        if config.camera is not None:
            config = replace(config, camera=config.camera.scaled(f))
    if config.cue == "walls":
        best = _walls_chain(gray, config, seed)
    elif config.cue == "tracks":
        best = tracks_chain(gray, config, seed)
    elif config.polarity != "auto":
        best = _chain(gray, config.polarity, config, seed)
    else:
        results = [_chain(gray, p, config, seed) for p in ("dark", "bright")]
        best = max(results, key=lambda r: r.score)
        log.info("rut polarity auto: dark score %.0f, bright score %.0f -> %s",
                 results[0].score, results[1].score, best.polarity)
    if f != 1.0:
        up = cv2.resize(best.mask.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
        best = replace(best, mask=up >= 0.5)
    if config.cue == "tracks":
        best = with_growth(best, full, config, f)
    return best
