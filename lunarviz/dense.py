"""Dense matching on a rectified pair: SGBM, left-right check, slanted-window sub-pixel refinement.

Pipeline (:func:`dense_match`):

1. **Semi-global matching** (``cv2.StereoSGBM``, 3-way by default) over the region of interest
   (the rut and its margin, or the full frame when no mask is given). The disparity search
   range is estimated from a downscaled SGBM pass when the caller does not give one.
2. **Left-right consistency**: SGBM is run a second time on the horizontally flipped pair
   (right image as reference); a left pixel is kept when the right disparity found at its
   match agrees within ``lr_max_diff`` px.
3. **Sub-pixel refinement** with slanted support windows: per window a Gauss-Newton /
   Lucas-Kanade step on an affine disparity model ``d(x, y) = d0 + a*(x-cx) + b*(y-cy)``,
   iterated on a per-pixel disparity field (the warp follows the field, so the support window
   is slanted, not fronto-parallel). It starts from a *smoothed* SGBM disparity and runs
   coarse-to-fine in scale space (the images are blurred less at every stage), then checks
   convergence per pixel. All windows are solved at once: the 3x3 normal equations are
   assembled from box filters of products of gradients and coordinates.
4. **Occlusion fill** (optional, for full-frame benchmarks): invalid pixels take the smaller
   (background) disparity of the nearest valid pixels on the same row.

Libraries: OpenCV does SGBM, the box filters and the warps (``cv2.remap``). Written by hand
(no library offers them): the flipped-pair left-right check, the row-wise occlusion fill, the
affine-disparity LK step with its vectorised closed-form 3x3 solve, and the per-pixel
disparity uncertainty from the LK covariance.

Conventions: rectified images, left is the reference, a left pixel (x, y) matches the right
pixel (x - d, y); disparities in pixels, float32, NaN where there is none.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DenseConfig:
    """Parameters of dense matching (defaults are the ones the tests and bench use).

    Attributes:
        block_size: SGBM block size (odd).
        mode: "3way" (fast, default), "sgbm" or "hh" (full 8-path, slow).
        uniqueness: SGBM uniqueness ratio, percent.
        speckle_window, speckle_range: SGBM speckle filter (pixels, disparity levels).
        disparity_range: (min, max) disparity in px, or None to estimate it.
        margin_px: how far around the mask the region of interest reaches.
        lr_max_diff: left-right check tolerance in px.
        refine: run the slanted-window sub-pixel refinement.
        window: side of the refinement's support window, px (odd).
        start_smooth: side of the box used to smooth the SGBM disparity before refining.
        blur_schedule: Gaussian sigmas of the coarse-to-fine stages (image blur, px).
        iterations: Gauss-Newton iterations per stage.
        converge_px: a pixel has converged when its last update is below this.
        max_shift_px: refined disparity may move at most this far from the smoothed start.
        min_texture: minimum mean squared gradient (grey levels^2/px^2) in a window.
        highpass_sigma: before refining, subtract a Gaussian-blurred copy (this sigma, px) from
            both images, so a brightness offset between the cameras does not bias the step;
            None to refine on raw intensities.
        field_smooth: side of the box that re-centres the disparity field between iterations
            (0: the window side). Smaller keeps curved surfaces (rut walls) sharper.
        fill: fill invalid pixels from the background (rows) in the returned ``filled`` map.
    """

    block_size: int = 5
    mode: str = "3way"
    uniqueness: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    disparity_range: tuple[float, float] | None = None
    margin_px: int = 40
    lr_max_diff: float = 1.0
    refine: bool = True
    window: int = 21
    start_smooth: int = 15
    blur_schedule: tuple[float, ...] = (2.0, 1.2, 0.7)
    iterations: int = 4
    converge_px: float = 0.01
    max_shift_px: float = 1.5
    min_texture: float = 1.0
    highpass_sigma: float | None = 4.0
    field_smooth: int = 0
    fill: bool = True


@dataclass(frozen=True)
class DisparityMap:
    """Dense disparity of a rectified pair (left reference).

    Attributes:
        disparity: (h, w) float32 px, final (refined where it converged, SGBM elsewhere),
            NaN where there is no valid match.
        valid: (h, w) bool, left-right consistent (and, when refined, converged).
        refined: (h, w) bool, the value comes from the sub-pixel refinement.
        sgbm: (h, w) float32 px, raw SGBM disparity after the left-right check (NaN invalid).
        sigma_px: (h, w) float32, disparity standard deviation estimated from the LK residual
            and normal matrix (NaN where not refined). A lower bound: it ignores correlated
            errors.
        filled: (h, w) float32, ``disparity`` with the invalid pixels filled from the row
            background (for full-frame benchmarks), or None.
        roi: (x0, y0, x1, y1) rectangle of the rectified image that was matched.
        disparity_range: (min, max) px searched by SGBM.
        timings: seconds per step.
    """

    disparity: np.ndarray
    valid: np.ndarray
    refined: np.ndarray
    sgbm: np.ndarray
    sigma_px: np.ndarray
    filled: np.ndarray | None
    roi: tuple[int, int, int, int]
    disparity_range: tuple[float, float]
    timings: dict = field(default_factory=dict, compare=False)


def to_grey(img: np.ndarray) -> np.ndarray:
    """(h, w[, c]) image -> (h, w) uint8 grey (uint16 scaled down)."""
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code)
    if img.dtype == np.uint16:
        img = (img / 257.0).round().astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


def _sgbm(cfg: DenseConfig, dmin: int, ndisp: int) -> cv2.StereoSGBM:
    bs = cfg.block_size
    mode = {
        "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
        "hh": cv2.STEREO_SGBM_MODE_HH,
    }[cfg.mode]
    return cv2.StereoSGBM_create(
        minDisparity=int(dmin),
        numDisparities=int(ndisp),
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        disp12MaxDiff=-1,  # our own left-right check below
        uniquenessRatio=cfg.uniqueness,
        speckleWindowSize=cfg.speckle_window,
        speckleRange=cfg.speckle_range,
        mode=mode,
    )


def _run_sgbm(matcher, left: np.ndarray, right: np.ndarray, dmin: int) -> np.ndarray:
    d = matcher.compute(left, right).astype(np.float32) / 16.0
    d[d < dmin] = np.nan
    return d


def estimate_disparity_range(
    left: np.ndarray, right: np.ndarray, rows: tuple[int, int] | None = None, max_width: int = 480
) -> tuple[float, float]:
    """Disparity search range from SGBM on a downscaled copy of the pair.

    Args:
        left, right: (h, w) uint8 grey rectified images.
        rows: optional (y0, y1) band of rows that matters.
        max_width: the copy is downscaled to at most this width.

    Returns:
        (min, max) disparity in full-resolution pixels, widened by a safety margin.
    """
    h, w = left.shape
    s = min(1.0, max_width / w)
    ls = cv2.resize(left, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    rs = cv2.resize(right, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    ndisp = 16 * max(1, math.ceil(ls.shape[1] * 0.4 / 16))
    m = cv2.StereoSGBM_create(0, ndisp, 5, P1=200, P2=800, disp12MaxDiff=1, uniquenessRatio=15,
                              speckleWindowSize=50, speckleRange=2,
                              mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = _run_sgbm(m, ls, rs, 0)
    d[:, : ndisp] = np.nan  # no full search range at the left border
    if rows is not None:
        y0, y1 = int(rows[0] * s), max(int(rows[1] * s), int(rows[0] * s) + 1)
        d = d[y0:y1]
    # SGBM piles textureless pixels at the ends of the search range: drop them
    v = d[np.isfinite(d) & (d > 1) & (d < ndisp - 4)]
    if v.size < 50:
        return 0.0, float(16 * math.ceil(w * 0.25 / 16))
    # robust ends (a few % of wrong matches sit far out), then a generous margin
    lo, hi = np.percentile(v, [2.0, 98.0]) / s
    span = hi - lo
    return float(max(0.0, lo - 0.25 * span - 4 / s)), float(hi + 0.25 * span + 4 / s)


def left_right_check(d_left: np.ndarray, d_right: np.ndarray, max_diff: float) -> np.ndarray:
    """Left pixels whose match in the right image has a consistent disparity.

    Args:
        d_left: (h, w) disparity of the left image (NaN invalid).
        d_right: (h, w) disparity of the right image, right reference (x_l = x_r + d).
        max_diff: tolerance, px.

    Returns:
        (h, w) bool.
    """
    h, w = d_left.shape
    xr = np.round(np.arange(w, dtype=np.float32)[None, :] - d_left)
    ok = np.isfinite(xr) & (xr >= 0) & (xr < w)
    xi = np.where(ok, xr, 0).astype(np.int64)
    dr = d_right[np.arange(h)[:, None], xi]
    return ok & np.isfinite(dr) & (np.abs(dr - d_left) <= max_diff)


def fill_invalid_rows(d: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid pixels with the smaller of the nearest valid disparities left and right on
    the same row (occlusions belong to the background). Written by hand: no OpenCV equivalent.

    Args:
        d: (h, w) float disparity.
        valid: (h, w) bool.

    Returns:
        (h, w) float32; rows with no valid pixel are 0.
    """
    h, w = d.shape
    cols = np.arange(w)[None, :]
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    dl = np.where(left >= 0, d[rows, np.clip(left, 0, w - 1)], np.inf)
    dr = np.where(right < w, d[rows, np.clip(right, 0, w - 1)], np.inf)
    out = np.where(valid, d, np.minimum(dl, dr))
    out[~np.isfinite(out)] = 0.0
    return out.astype(np.float32)


def _smooth_valid(d: np.ndarray, valid: np.ndarray, size: int) -> np.ndarray:
    """Normalised box smoothing of ``d`` over ``valid`` pixels (keeps linear ramps)."""
    w = valid.astype(np.float64)
    num = cv2.boxFilter(np.where(valid, d, 0.0).astype(np.float64), cv2.CV_64F, (size, size),
                        normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(w, cv2.CV_64F, (size, size), normalize=False,
                        borderType=cv2.BORDER_CONSTANT)
    out = np.full(d.shape, np.nan)
    good = den >= 0.3 * size * size
    out[good] = num[good] / den[good]
    return out


def refine_slanted(
    left: np.ndarray,
    right: np.ndarray,
    d0: np.ndarray,
    mask: np.ndarray,
    cfg: DenseConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel refinement with slanted (affine-disparity) support windows.

    Written by hand (no library does it): for every pixel c, minimise over its window W
    ``sum_W [L(p) - R(x_p - D(p) - (d0 + a (x_p - c_x) + b (y_p - c_y)), y_p)]^2`` by
    Gauss-Newton, where D is the current per-pixel disparity field; then D(c) += d0.
    The 3x3 normal equations of all windows come from box filters of products of the
    right image's warped x-gradient with pixel coordinates; solved in closed form.

    Args:
        left, right: (h, w) uint8 / float grey rectified images (same size).
        d0: (h, w) float start disparity (already smooth), NaN where unknown.
        mask: (h, w) bool, pixels to refine and to use as support.
        cfg: window, blur_schedule, iterations, converge_px, max_shift_px, min_texture.

    Returns:
        (disparity (h, w) float32 NaN where not refined, converged (h, w) bool,
         sigma_px (h, w) float32 from the LK covariance).
    """
    h, w = left.shape
    L0 = left.astype(np.float32)
    R0 = right.astype(np.float32)
    if cfg.highpass_sigma:
        L0 = L0 - cv2.GaussianBlur(L0, (0, 0), cfg.highpass_sigma)
        R0 = R0 - cv2.GaussianBlur(R0, (0, 0), cfg.highpass_sigma)
    D = np.where(mask & np.isfinite(d0), d0, 0.0).astype(np.float32)
    m0 = (mask & np.isfinite(d0)).astype(np.float64)
    start = D.copy()
    X = np.broadcast_to(np.arange(w, dtype=np.float64)[None, :], (h, w))
    Y = np.broadcast_to(np.arange(h, dtype=np.float64)[:, None], (h, w))
    mapy = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    xs = np.arange(w, dtype=np.float32)[None, :]
    k = (cfg.window, cfg.window)

    def box(a):
        return cv2.boxFilter(a, cv2.CV_64F, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

    n_win = box(m0)
    ks = cfg.field_smooth or cfg.window
    ksz = (ks, ks)
    n_sm = cv2.boxFilter(m0, cv2.CV_64F, ksz, normalize=False, borderType=cv2.BORDER_CONSTANT)
    step = np.zeros((h, w))
    A00 = np.ones((h, w))
    inv00 = np.full((h, w), np.nan)
    ssr = np.zeros((h, w))
    for sigma in cfg.blur_schedule:
        if sigma > 0:
            Ls = cv2.GaussianBlur(L0, (0, 0), sigma)
            Rs = cv2.GaussianBlur(R0, (0, 0), sigma)
        else:
            Ls, Rs = L0, R0
        Gx = cv2.Scharr(Rs, cv2.CV_32F, 1, 0, scale=1.0 / 32.0)
        for _ in range(cfg.iterations):
            mapx = xs - D
            Rw = cv2.remap(Rs, mapx, mapy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
            Gw = cv2.remap(Gx, mapx, mapy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
            inside = (mapx >= 1) & (mapx <= w - 2)
            m = m0 * inside
            e = (Ls - Rw).astype(np.float64) * m
            g = Gw.astype(np.float64) * m
            g2 = g * g
            ge = g * e
            S = box(g2)
            Sx, Sy = box(g2 * X), box(g2 * Y)
            Sxx, Sxy, Syy = box(g2 * X * X), box(g2 * X * Y), box(g2 * Y * Y)
            B, Bx, By = box(ge), box(ge * X), box(ge * Y)
            ssr = box(e * e)
            A00 = S
            A01 = Sx - X * S
            A02 = Sy - Y * S
            A11 = Sxx - 2 * X * Sx + X * X * S
            A12 = Sxy - X * Sy - Y * Sx + X * Y * S
            A22 = Syy - 2 * Y * Sy + Y * Y * S
            # a small ridge on the slopes keeps flat-textured windows well posed
            ridge = 1e-6 * S * cfg.window**2
            A11 = A11 + ridge
            A22 = A22 + ridge
            b0 = -B
            b1 = -(Bx - X * B)
            b2 = -(By - Y * B)
            # closed-form 3x3 solve (Cramer / cofactors), only d0 is needed
            c00 = A11 * A22 - A12 * A12
            c01 = A02 * A12 - A01 * A22
            c02 = A01 * A12 - A02 * A11
            det = A00 * c00 + A01 * c01 + A02 * c02
            ok = np.abs(det) > 1e-12 * np.maximum(A00, 1e-30) ** 3
            det_safe = np.where(ok, det, 1.0)
            step = np.where(ok, (c00 * b0 + c01 * b1 + c02 * b2) / det_safe, 0.0)
            inv00 = np.where(ok, c00 / det_safe, np.nan)
            step = np.clip(step, -0.5, 0.5)
            # re-centre every window on the local plane of the field (its box mean: a
            # symmetric box keeps planes), else pixel noise in D is never damped
            Dm = cv2.boxFilter(D * m0, cv2.CV_64F, ksz, normalize=False,
                               borderType=cv2.BORDER_CONSTANT) / np.maximum(n_sm, 1e-9)
            D = np.where(m0 > 0, Dm + step, D).astype(np.float32)
    n_eff = np.maximum(n_win - 3, 1)
    sigma_px = np.sqrt(np.maximum(ssr / n_eff * inv00, 0)).astype(np.float32)
    texture = A00 / np.maximum(n_win, 1)
    converged = (
        (m0 > 0)
        & (np.abs(step) < cfg.converge_px)
        & (np.abs(D - start) <= cfg.max_shift_px)
        & (texture >= cfg.min_texture)
        & (n_win >= 0.5 * cfg.window**2)
        & np.isfinite(inv00)
    )
    out = np.where(m0 > 0, D, np.nan).astype(np.float32)
    return out, converged, sigma_px


def _roi(mask: np.ndarray | None, shape: tuple[int, int], margin: int) -> tuple[int, int, int, int]:
    h, w = shape
    if mask is None or not mask.any():
        return 0, 0, w, h
    ys, xs = np.nonzero(mask)
    return (
        max(0, int(xs.min()) - margin),
        max(0, int(ys.min()) - margin),
        min(w, int(xs.max()) + margin + 1),
        min(h, int(ys.max()) + margin + 1),
    )


def dense_match(
    left: np.ndarray,
    right: np.ndarray,
    mask: np.ndarray | None = None,
    config: DenseConfig | None = None,
) -> DisparityMap:
    """Dense disparity of a rectified pair over ``mask`` and a margin (or the full frame).

    Args:
        left, right: (h, w[, 3]) rectified images, same size.
        mask: optional (h, w) bool region of interest in the rectified left image (e.g. the
            rut); matching covers it plus ``config.margin_px`` around it.
        config: :class:`DenseConfig`.

    Returns:
        :class:`DisparityMap` in full rectified-image coordinates (NaN outside the ROI).
    """
    import time

    cfg = config or DenseConfig()
    lg, rg = to_grey(left), to_grey(right)
    if lg.shape != rg.shape:
        raise ValueError(f"rectified images differ in size: {lg.shape} vs {rg.shape}")
    h, w = lg.shape
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    region = None
    if mask is not None and mask.any():
        k = 2 * cfg.margin_px + 1
        region = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    x0, y0, x1, y1 = _roi(mask, (h, w), cfg.margin_px)
    if cfg.disparity_range is None:
        dlo, dhi = estimate_disparity_range(lg, rg, rows=(y0, y1))
    else:
        dlo, dhi = cfg.disparity_range
    dmin = int(math.floor(dlo))
    ndisp = 16 * max(1, math.ceil((math.ceil(dhi) - dmin + 1) / 16))
    t["range"] = time.perf_counter() - t0

    # crop: rows of the ROI, columns from x0 - dmax (the right image's reach) to x1
    pad = cfg.block_size + 2
    cy0, cy1 = max(0, y0 - pad), min(h, y1 + pad)
    cx0, cx1 = max(0, x0 - (dmin + ndisp) - pad), min(w, x1 + pad)
    L = np.ascontiguousarray(lg[cy0:cy1, cx0:cx1])
    R = np.ascontiguousarray(rg[cy0:cy1, cx0:cx1])
    t0 = time.perf_counter()
    matcher = _sgbm(cfg, dmin, ndisp)
    dl = _run_sgbm(matcher, L, R, dmin)
    # right-reference disparity from the flipped pair (same positive disparities)
    dr = _run_sgbm(matcher, np.ascontiguousarray(R[:, ::-1]), np.ascontiguousarray(L[:, ::-1]),
                   dmin)[:, ::-1]
    t["sgbm"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    valid = left_right_check(dl, dr, cfg.lr_max_diff)
    sg = np.where(valid, dl, np.nan).astype(np.float32)
    t["lr_check"] = time.perf_counter() - t0

    full = lambda fillv, dt: np.full((h, w), fillv, dtype=dt)  # noqa: E731
    sgbm_full = full(np.nan, np.float32)
    sgbm_full[cy0:cy1, cx0:cx1] = sg
    inroi = np.zeros((h, w), bool)
    inroi[y0:y1, x0:x1] = True
    if region is not None:
        inroi &= region
    sgbm_full[~inroi] = np.nan
    valid_full = np.isfinite(sgbm_full)

    disp = sgbm_full.copy()
    refined = np.zeros((h, w), bool)
    sigma = full(np.nan, np.float32)
    if cfg.refine:
        t0 = time.perf_counter()
        sl = (slice(cy0, cy1), slice(cx0, cx1))
        v = valid_full[sl]
        start = _smooth_valid(sgbm_full[sl], v, cfg.start_smooth)
        # refine only where the smoothed start agrees with SGBM (not across depth edges)
        ok = v & np.isfinite(start) & (np.abs(start - sgbm_full[sl]) < 1.0)
        d_ref, conv, sig = refine_slanted(L, R, start, ok, cfg)
        conv &= np.abs(d_ref - sgbm_full[sl]) < cfg.max_shift_px
        sub = disp[sl]
        sub[conv] = d_ref[conv]
        refined[sl] = conv
        sigma[sl] = np.where(conv, sig, np.nan)
        t["refine"] = time.perf_counter() - t0
        log.info("dense: refined %d of %d valid pixels", int(refined.sum()), int(valid_full.sum()))
    filled = fill_invalid_rows(disp, valid_full) if cfg.fill else None
    return DisparityMap(
        disparity=disp,
        valid=valid_full,
        refined=refined,
        sgbm=sgbm_full,
        sigma_px=sigma,
        filled=filled,
        roi=(x0, y0, x1, y1),
        disparity_range=(float(dmin), float(dmin + ndisp - 1)),
        timings=t,
    )
