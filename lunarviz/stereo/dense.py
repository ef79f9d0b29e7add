"""Dense matching on a rectified pair: SGBM, left-right check, slanted-window sub-pixel refinement.

Pipeline (:func:`dense_match`):

1. **Semi-global matching** (``cv2.StereoSGBM``, 3-way by default) over the region of interest
   (the rut and its margin, or the full frame when no mask is given). The disparity search
   range is estimated from a downscaled SGBM pass within the disparities the rig can produce
   (:attr:`lunarviz.stereo.rectification.Rectification.disparity_bounds`).
2. **Left-right consistency**: by default OpenCV SGBM's own check (``disp12MaxDiff``, the
   right-reference disparities come from the same cost volume); optionally SGBM is run a
   second time on the horizontally flipped pair (right image as reference) and a left pixel
   is kept when the right disparity found at its match agrees within ``lr_max_diff`` px.
3. **Sub-pixel refinement** with slanted support windows: per window a Gauss-Newton /
   Lucas-Kanade step on an affine disparity model ``d(x, y) = d0 + a*(x-cx) + b*(y-cy)``,
   iterated on a per-pixel disparity field (the warp follows the field, so the support window
   is slanted, not fronto-parallel). It starts from a *smoothed* SGBM disparity and runs
   coarse-to-fine in scale space (the images are blurred less at every stage), then checks
   convergence per pixel. All windows are solved at once: the 3x3 normal equations are
   window sums of squared gradients weighted by the offsets (1, u, v, u^2, uv, v^2) from the
   window centre (separable filters), solved in closed form. The work runs on bands of rows
   split into the column runs that hold mask pixels, so it follows the mask.
4. **Occlusion fill** (optional, for full-frame benchmarks): invalid pixels take the smaller
   (background) disparity of the nearest valid pixels on the same row.

Libraries: OpenCV does SGBM (and its left-right check), the window sums
(``cv2.sepFilter2D``) and the warps (``cv2.remap``). Written by hand (no library offers
them): the optional flipped-pair left-right check, the row-wise occlusion fill, the
affine-disparity LK step with its vectorised closed-form 3x3 solve, the per-pixel
disparity uncertainty from the LK covariance, and the calibrated per-pixel disparity sigma
(:func:`disparity_sigma_px`: LK covariance, local curvature, the window model's floor on
a surface seen at a grazing angle).

Conventions: rectified images, left is the reference, a left pixel (x, y) matches the right
pixel (x - d, y); disparities in pixels, float32, NaN where there is none.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.ndimage import median_filter

from ..imageio import to_gray_u8
from .rectification import projective_bounds

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DenseConfig:
    """Parameters of dense matching (defaults are the ones the tests and bench use).

    Attributes:
        block_size: SGBM block size (odd).
        mode: "3way" (fast, default), "sgbm" or "hh" (full 8-path, slow).
        uniqueness: SGBM uniqueness ratio, percent.
        speckle_window, speckle_range: SGBM speckle filter (pixels, disparity levels).
        margin_px: how far around the mask the region of interest reaches.
        lr_max_diff: left-right check tolerance in px.
        lr_check: "internal" (OpenCV SGBM's own check, ``disp12MaxDiff``, from the same cost
            volume: no second pass) or "flipped" (a second SGBM on the mirrored pair with the
            right image as reference, checked here; twice the cost).
        refine: run the slanted-window sub-pixel refinement.
        window: side of the refinement's support window, px (odd).
        start_smooth: side of the box used to smooth the SGBM disparity before refining.
        blur_schedule: Gaussian sigmas of the coarse-to-fine stages (image blur, px; 0: the
            images as they are). The last stage unblurred keeps the finest texture, which
            carries most of the information (the defaults against window 21, (1.5, 0.7)
            and 3 iterations: docs/measured.md; bench/analysis_dense_bias.py).
        iterations: Gauss-Newton iterations per stage.
        converge_px: a pixel has converged when its last update is below this.
        max_shift_px: refined disparity may move at most this far from the smoothed start.
        min_texture: minimum mean squared gradient (grey levels^2/px^2) in a window, of the
            left image and of the right one around the match.
        highpass_sigma: before refining, subtract a Gaussian-blurred copy (this sigma, px) from
            both images, so a brightness offset between the cameras does not bias the step;
            None to refine on raw intensities.
        field_smooth: side of the box that re-centres the disparity field between iterations
            (0: the window side). Smaller keeps curved surfaces (rut walls) sharper.
        final_field_smooth: the same box for the last stage (-1: as ``field_smooth``; 1: no
            re-centring in the last stage, each pixel keeps its own window's answer).
        field_fit: how the field is re-centred between iterations: "box" (the box mean of
            ``field_smooth``), "median_x" (the median across the columns, then the mean down
            the rows: a flat floor between walls keeps its level) or "auto" (the median where
            a rut floor of ``rut_floor_mm`` is narrower than 3 boxes, seen at the pixel's
            disparity with ``baseline_mm``: it spans d * rut_floor_mm / baseline_mm px; fully
            below 2 boxes; the box mean elsewhere, and everywhere with baseline None). With the
            box mean alone, floors 1-2 boxes wide read shallow in small images, where the
            median reads them nearly right; at full scale the box mean is kept (the median
            is noisier there). Not the default: tried with the sigma and the error model
            refitted on its own errors (bench/fit_error_model.py --dense 'field_fit="auto"'),
            it calibrates the state probabilities a little better, but in small images it
            reads the near floors of the profiles deep and their widths narrow, and its
            sigma does not carry over to full scale (the figures: docs/measured.md;
            bench/analysis_dense_bias.py).
        rut_floor_mm: the narrowest rut floor "auto" keeps (a rover wheel's flat width).
        baseline_mm: the rig's baseline; by default the paper's rig's 100 mm, replaced by
            the ``baseline_mm`` its caller gives :func:`dense_match`.
        fill: fill invalid pixels from the background (rows) in the returned ``filled`` map.
        sgbm_band: with a mask and an estimated range, SGBM runs on bands of this many rows,
            each over its own columns and its own disparity range (ground seen obliquely
            spans far less disparity within a band than over the whole ROI, so each band
            searches less). 0: one pass over the ROI.
    """

    block_size: int = 5
    mode: str = "3way"
    uniqueness: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    margin_px: int = 40
    lr_max_diff: float = 1.0
    lr_check: str = "internal"
    refine: bool = True
    window: int = 25
    start_smooth: int = 15
    blur_schedule: tuple[float, ...] = (1.5, 0.0)
    iterations: int = 4
    converge_px: float = 0.01
    max_shift_px: float = 1.5
    min_texture: float = 1.0
    highpass_sigma: float | None = 4.0
    field_smooth: int = 0
    final_field_smooth: int = -1
    field_fit: str = "box"
    rut_floor_mm: float = 100.0
    baseline_mm: float | None = 100.0
    fill: bool = False
    sgbm_band: int = 256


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


def _sgbm(cfg: DenseConfig, dmin: int, ndisp: int, internal_lr: bool = False) -> cv2.StereoSGBM:
    """OpenCV's SGBM with ``cfg``'s block, mode, uniqueness and speckle settings (P1 = 8 b^2,
    P2 = 32 b^2); ``internal_lr``: its own left-right check (``disp12MaxDiff``)."""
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
        disp12MaxDiff=max(1, int(round(cfg.lr_max_diff))) if internal_lr else -1,
        uniquenessRatio=cfg.uniqueness,
        speckleWindowSize=cfg.speckle_window,
        speckleRange=cfg.speckle_range,
        mode=mode,
    )


def _run_sgbm(matcher, left: np.ndarray, right: np.ndarray, dmin: int) -> np.ndarray:
    d = matcher.compute(left, right).astype(np.float32) / 16.0
    d[d < dmin] = np.nan
    return d


def sgbm_checked(cfg: DenseConfig, left: np.ndarray, right: np.ndarray, dmin: int,
                 ndisp: int) -> np.ndarray:
    """Left-reference SGBM disparity of a rectified 8-bit pair, left-right checked.

    The check is OpenCV's own (``disp12MaxDiff``) when ``cfg.lr_check`` is "internal", else a
    second, right-reference pass on the flipped pair (the same positive disparities) kept
    where the two agree within ``cfg.lr_max_diff`` (:func:`left_right_check`). The dense
    pass's bands and the infill's local crops both match through here.

    Args:
        cfg: the SGBM settings (:class:`DenseConfig`: block, mode, uniqueness, speckle, check).
        left, right: (h, w) uint8, C-contiguous.
        dmin, ndisp: the search, ``minDisparity`` and ``numDisparities`` (a multiple of 16).

    Returns:
        (h, w) float32 disparity in px, NaN where invalid or refused by the check.
    """
    internal = cfg.lr_check == "internal"
    matcher = _sgbm(cfg, dmin, ndisp, internal_lr=internal)
    dl = _run_sgbm(matcher, left, right, dmin)
    if not internal:
        # right-reference disparity from the flipped pair (same positive disparities)
        dr = _run_sgbm(matcher, np.ascontiguousarray(right[:, ::-1]),
                       np.ascontiguousarray(left[:, ::-1]), dmin)[:, ::-1]
        dl = np.where(left_right_check(dl, dr, cfg.lr_max_diff), dl, np.nan)
    return dl


def _lowres_disparity(left: np.ndarray, right: np.ndarray, bounds: tuple[float, float],
                      max_width: int = 480) -> tuple[np.ndarray, float]:
    """SGBM disparity of a copy downscaled to at most ``max_width`` columns (NaN invalid, in
    the copy's pixels) and the scale factor. ``bounds`` (full-resolution px) is the range the
    rig can produce (:attr:`lunarviz.stereo.rectification.Rectification.disparity_bounds`)."""
    h, w = left.shape
    s = min(1.0, max_width / w)
    ls = cv2.resize(left, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    rs = cv2.resize(right, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    # SGBM (3-way) fails or crashes at minDisparity <= -width: no such disparity exists
    dmin = max(int(math.floor(bounds[0] * s)), 1 - ls.shape[1])
    ndisp = 16 * max(1, math.ceil((bounds[1] * s - dmin + 1) / 16))
    ndisp = min(ndisp, 16 * max(1, (ls.shape[1] // 2) // 16))
    m = cv2.StereoSGBM_create(dmin, ndisp, 5, P1=200, P2=800, disp12MaxDiff=1,
                              uniquenessRatio=15, speckleWindowSize=50, speckleRange=2,
                              mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = _run_sgbm(m, ls, rs, dmin)
    d[:, : max(0, dmin + ndisp)] = np.nan  # no full search range at the left border
    # SGBM piles textureless pixels at the ends of the search range: drop them
    d[~((d > dmin + 1) & (d < dmin + ndisp - 4))] = np.nan
    return d, s


def _range_of(d: np.ndarray, s: float, bounds: tuple[float, float]
              ) -> tuple[float, float] | None:
    """Search range (full-resolution px) covering the low-resolution disparities ``d``: robust
    ends (a few % of wrong matches sit far out), then a generous margin, clipped to ``bounds``
    (what the rig can produce); None if < 50 disparities."""
    v = d[np.isfinite(d)]
    if v.size < 50:
        return None
    lo, hi = np.percentile(v, [2.0, 98.0]) / s
    span = hi - lo
    lo, hi = float(lo - 0.25 * span - 4 / s), float(hi + 0.25 * span + 4 / s)
    lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return (lo, hi) if hi > lo else None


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


def smooth_valid(d: np.ndarray, valid: np.ndarray, size: int, min_share: float = 0.3,
                 border: int = cv2.BORDER_CONSTANT) -> np.ndarray:
    """Normalised box smoothing of ``d`` over ``valid`` pixels (keeps linear ramps); float32,
    NaN where fewer than ``min_share`` of the box's pixels are valid. ``border``: OpenCV's
    border mode of the box filter."""
    num = cv2.boxFilter(np.where(valid, d, np.float32(0)).astype(np.float32, copy=False),
                        cv2.CV_32F, (size, size), normalize=False, borderType=border)
    den = cv2.boxFilter(valid.astype(np.float32), cv2.CV_32F, (size, size), normalize=False,
                        borderType=border)
    good = den >= min_share * size * size
    return np.divide(num, den, out=np.full(d.shape, np.nan, np.float32), where=good)


def refine_slanted(
    left: np.ndarray,
    right: np.ndarray,
    d0: np.ndarray,
    mask: np.ndarray,
    cfg: DenseConfig,
    right_offset: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel refinement with slanted (affine-disparity) support windows.

    Written by hand (no library does it): for every pixel c, minimise over its window W
    ``sum_W [L(p) - R(x_p - D(p) - (d0 + a (x_p - c_x) + b (y_p - c_y)), y_p)]^2`` by
    Gauss-Newton, where D is the current per-pixel disparity field; then D(c) += d0.
    The Jacobian is the LEFT image's x-gradient (at the solution the warped right image
    equals the left one, so its gradient does too; an inverse-compositional step): the 3x3
    normal matrix of every window is then fixed within a stage and only the right-hand side
    (window sums of gradient x residual, weighted by the offsets from the window centre:
    separable filters) is recomputed per iteration, solved in closed form with
    precomputed cofactors.

    Args:
        left, right: (h, w) and (h, w_r) uint8 / float grey rectified images (same rows).
        d0: (h, w) float start disparity (already smooth), NaN where unknown.
        mask: (h, w) bool, pixels to refine and to use as support.
        cfg: window, blur_schedule, iterations, converge_px, max_shift_px, min_texture.
        right_offset: column of ``right`` that corresponds to column 0 of ``left`` (when
            ``right`` is a crop reaching further left, for the disparity search).

    Returns:
        (disparity (h, w) float32 NaN where not refined, converged (h, w) bool,
         sigma_px (h, w) float32 from the LK covariance).
    """
    h, w = left.shape
    wr = right.shape[1]
    f32 = np.float32
    L0 = left.astype(f32)
    R0 = right.astype(f32)
    if cfg.highpass_sigma:
        L0 = L0 - cv2.GaussianBlur(L0, (0, 0), cfg.highpass_sigma)
        R0 = R0 - cv2.GaussianBlur(R0, (0, 0), cfg.highpass_sigma)
    mb = mask & np.isfinite(d0)
    m0 = mb.astype(f32)
    D = np.where(mb, d0, 0.0).astype(f32)  # zero off the mask, always
    start = D.copy()
    mapy = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=f32)[:, None], (h, w)))
    xs = np.ascontiguousarray(np.broadcast_to(
        np.arange(w, dtype=f32)[None, :] + f32(right_offset), (h, w)))
    r = cfg.window // 2
    ones = np.ones(2 * r + 1, f32)
    u1 = np.arange(-r, r + 1, dtype=f32)
    u2 = u1 * u1

    def sep(a, kx, ky):
        # window sums of a * kx(x - cx) * ky(y - cy) (correlation: kernel index = offset)
        return cv2.sepFilter2D(a, cv2.CV_32F, kx, ky, borderType=cv2.BORDER_CONSTANT)

    def box(a, k=cfg.window):
        return cv2.boxFilter(a, cv2.CV_32F, (k, k), normalize=False,
                             borderType=cv2.BORDER_CONSTANT)

    n_win = box(m0)
    ks_all = cfg.field_smooth or cfg.window
    step = np.zeros((h, w), f32)
    e = np.zeros((h, w), f32)
    mapx = np.empty((h, w), f32)
    tmp = np.empty((h, w), f32)
    for stage, sigma in enumerate(cfg.blur_schedule):
        last = stage == len(cfg.blur_schedule) - 1
        ks = cfg.final_field_smooth if (last and cfg.final_field_smooth > 0) else ks_all
        inv_n = 1.0 / np.maximum(n_win if ks == cfg.window else box(m0, ks), f32(1e-6))
        # where a rut floor of rut_floor_mm (d * floor / baseline px wide) is narrower than
        # 3 boxes, the box mean would mix its walls in: re-centre with the robust fit there
        wr_fit = None
        if ks > 3 and (cfg.field_fit == "median_x" or (
                cfg.field_fit == "auto" and cfg.baseline_mm and cfg.baseline_mm > 0)):
            full_box = box(m0, ks) >= ks * ks - 0.5
            if cfg.field_fit == "median_x":
                wr_fit = full_box.astype(f32)
            else:
                floor_px = D * f32(cfg.rut_floor_mm / cfg.baseline_mm)
                wr_fit = np.clip(3.0 - floor_px / f32(ks), 0.0, 1.0).astype(f32) * full_box
            if not wr_fit.any():
                wr_fit = None
        if sigma > 0:
            Ls = cv2.GaussianBlur(L0, (0, 0), sigma)
            Rs = cv2.GaussianBlur(R0, (0, 0), sigma)
        else:
            Ls, Rs = L0, R0
        # support of this stage: mask pixels whose match stays inside the right image
        np.subtract(xs, D, out=mapx)
        m = m0 * ((mapx >= 1 + cfg.max_shift_px) & (mapx <= wr - 2 - cfg.max_shift_px))
        g = cv2.Scharr(Ls, cv2.CV_32F, 1, 0, scale=1.0 / 32.0) * m
        g2 = g * g
        # the 3x3 normal equations of every window, coordinates relative to its centre
        A00 = box(g2)
        A01 = sep(g2, u1, ones)
        A02 = sep(g2, ones, u1)
        A11 = sep(g2, u2, ones)
        A12 = sep(g2, u1, u1)
        A22 = sep(g2, ones, u2)
        # a small ridge on the slopes keeps flat-textured windows well posed
        ridge = f32(1e-6 * cfg.window**2) * A00
        A11 += ridge
        A22 += ridge
        # closed-form 3x3 solve (cofactors); only the disparity offset is needed
        c00 = A11 * A22 - A12 * A12
        c01 = A02 * A12 - A01 * A22
        c02 = A01 * A12 - A02 * A11
        det = A00 * c00 + A01 * c01 + A02 * c02
        ok = np.abs(det) > 1e-9 * np.maximum(A00, 1e-12) * np.abs(c00)
        det_safe = np.where(ok, -det, f32(1.0))
        # step = -(c00 b0 + c01 b1 + c02 b2) / det with b = window sums of g e [1, u, v]
        k0, k1, k2 = (np.where(ok, c / det_safe, f32(0.0)) for c in (c00, c01, c02))
        for _ in range(cfg.iterations):
            np.subtract(xs, D, out=mapx)
            Rw = cv2.remap(Rs, mapx, mapy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
            np.subtract(Ls, Rw, out=e)
            ge = np.multiply(g, e, out=Rw)
            np.multiply(k0, box(ge), out=step)
            step += np.multiply(k1, sep(ge, u1, ones), out=tmp)
            step += np.multiply(k2, sep(ge, ones, u1), out=tmp)
            np.clip(step, -0.5, 0.5, out=step)
            # re-centre every window on the local surface of the field, else pixel noise in
            # D is never damped: its box mean (a symmetric box keeps planes) or, where rut
            # walls fall inside the box, the median across the columns (a flat floor keeps
            # its level and a wall its place; the box mean reads a narrow floor shallow:
            # bench/analysis_dense_bias.py) then the mean down the rows
            Dm = box(D, ks)
            Dm *= inv_n
            if wr_fit is not None:
                Dq = cv2.boxFilter(median_filter(D, size=(1, ks), mode="constant"), cv2.CV_32F,
                                   (1, ks), borderType=cv2.BORDER_CONSTANT)
                Dq -= Dm
                Dq *= wr_fit
                Dm += Dq
            Dm += step
            np.multiply(Dm, m0, out=D)
    e *= m
    ssr = box(e * e)
    n_eff = np.maximum(n_win - 3, 1)
    inv00 = np.where(ok, -k0, np.nan)
    sigma_px = np.sqrt(np.maximum(ssr / n_eff * inv00, 0)).astype(f32)
    texture = A00 / np.maximum(n_win, 1)
    # the Jacobian is the left image's: check that the right image has texture at the match
    # too (a blank or saturated right image must not converge on the left's texture alone)
    gr = cv2.Scharr(Rs, cv2.CV_32F, 1, 0, scale=1.0 / 32.0)
    tex_r = cv2.boxFilter(gr * gr, cv2.CV_32F, (cfg.window, cfg.window),
                          borderType=cv2.BORDER_REPLICATE)
    np.subtract(xs, D, out=mapx)
    texture_r = cv2.remap(tex_r, mapx, mapy, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    converged = (
        (m0 > 0)
        & (np.abs(step) < cfg.converge_px)
        & (np.abs(D - start) <= cfg.max_shift_px)
        & (texture >= cfg.min_texture)
        & (texture_r >= cfg.min_texture)
        & (n_win >= 0.5 * cfg.window**2)
        & ok
    )
    out = np.where(m0 > 0, D, np.nan).astype(f32)
    return out, converged, sigma_px


# The per-pixel disparity sigma (:func:`disparity_sigma_px`): coefficients of its terms,
# fitted on the rut points of 16 ``lunarviz demo`` scenes that no benchmark evaluates on,
# through the default pipeline: seeds 201-208 at scales 0.35 and 0.5 (201 the default scene,
# 202 --sun-elev 65, 203 --yaw 20, 204 --horizon, 205 --curve -7000, 206 --sun-az 200, 207
# --horizon --yaw 10, 208 --sun-elev 45; depths 2.5-20 mm, each scene's in
# bench/fit_error_model.py, the tool that fits them): median |error| = 0.674 sigma (a
# Gaussian's) per scene (pinball loss, each scene weighted alike), then scaled together so
# that the median over all their points is 0.674 too (154,163 points). The LK covariance's
# weight comes out 0 (2e-5: it sees the image noise, but on rut points the window's model
# error dominates); it is kept as a term for other images. With field_fit "auto" the same
# tool gives 0.643 / 0.623 / 0.0103 (the median's re-centring leaves less model error).
# bench/bench_sigma.py checks all of it on other seeds and scales.
SIGMA_LK = 0.0  # x the LK covariance sigma (image noise through the window's texture)
SIGMA_CURVATURE = 0.723  # x |box mean - value| of the refined field over one window
SIGMA_WINDOW_MODEL = 0.01342  # x window^2 / (f sin^2 g): a window's plane on a curved rut
# an unrefined SGBM disparity (its error: docs/design.md, "Accuracy physics")
SIGMA_SGBM_PX = 0.2


def disparity_sigma_terms(dm: DisparityMap, P1: np.ndarray, window: int,
                          at: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The per-pixel terms of :func:`disparity_sigma_px` before their coefficients, px:
    ``lk`` (the LK covariance sigma), ``curvature`` (|box mean - value| over one window),
    ``window_model`` (window^2 / (f sin^2 g)); ``refined`` and ``finite`` masks. NaN-free
    where finite (the refit, bench/fit_error_model.py, reads them at the rut points).

    ``at`` = (xs, ys) int arrays: the terms at those pixels only ((n,) arrays), the full
    frame's values there (the box means and gradients are still the frame's; the per-pixel
    arithmetic after them runs at the pixels only).
    """
    d = dm.disparity
    finite = np.isfinite(d)
    w = int(window)
    dz = np.where(finite, d, 0).astype(np.float32)
    f, cx, cy = float(P1[0, 0]), float(P1[0, 2]), float(P1[1, 2])
    h_, w_ = d.shape
    # the box mean over every disparity (the refined ones and the SGBM ones between them), as
    # the coefficients were fitted; the grazing angle from the field smoothed over two windows
    sm = smooth_valid(dz, finite, w, 0.3, cv2.BORDER_REPLICATE)
    big = smooth_valid(dz, finite, 2 * w + 1, 0.3, cv2.BORDER_REPLICATE)
    bv = np.isfinite(big)
    bz = np.where(bv, big, 0).astype(np.float32)
    gx = cv2.Sobel(bz, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(bz, cv2.CV_32F, 0, 1, ksize=3) / 8
    if at is None:
        xp = np.arange(w_, dtype=np.float32)[None, :] - np.float32(cx)
        yp = np.arange(h_, dtype=np.float32)[:, None] - np.float32(cy)
        dd, lk0, refined = d, dm.sigma_px, dm.refined
    else:  # the filters are the frame's; the per-pixel arithmetic only where it is read
        xs, ys = (np.asarray(v, np.int64) for v in at)
        sm, bv, bz, gx, gy = (a[ys, xs] for a in (sm, bv, bz, gx, gy))
        xp = xs.astype(np.float32) - np.float32(cx)
        yp = ys.astype(np.float32) - np.float32(cy)
        dd, lk0, refined = d[ys, xs], dm.sigma_px[ys, xs], dm.refined[ys, xs]
        finite = finite[ys, xs]
    curv = np.abs(sm - dd)
    curv = np.where(np.isfinite(curv), curv, 0.0)
    lk = np.where(np.isfinite(lk0), lk0, 0.0)
    g3 = (bz - xp * gx - yp * gy) / np.float32(f)
    with np.errstate(all="ignore"):
        sing = bz / (np.sqrt(gx * gx + gy * gy + g3 * g3) * np.sqrt(xp * xp + yp * yp + f * f))
    sing = np.clip(np.where(bv & np.isfinite(sing), sing, 1.0), 0.05, 1.0)
    window_model = float(w) ** 2 / max(f, 1e-9) / (sing * sing)
    return {"lk": lk, "curvature": curv, "window_model": window_model,
            "refined": finite & refined, "finite": finite}


def combine_sigma_terms(terms: dict, coefficients: tuple[float, float, float] | None = None,
                        sgbm_px: float | None = None) -> np.ndarray:
    """Add the terms of :func:`disparity_sigma_terms` in quadrature with ``coefficients``
    (lk, curvature, window model; default the module's fitted ``SIGMA_*``); unrefined
    pixels get ``sgbm_px`` (default ``SIGMA_SGBM_PX``), NaN where there is no disparity."""
    a, b, c = (SIGMA_LK, SIGMA_CURVATURE, SIGMA_WINDOW_MODEL) if coefficients is None \
        else coefficients
    sgbm_px = SIGMA_SGBM_PX if sgbm_px is None else sgbm_px
    sig = np.sqrt((a * terms["lk"]) ** 2 + (b * terms["curvature"]) ** 2
                  + (c * terms["window_model"]) ** 2)
    out = np.where(terms["refined"], sig, np.where(terms["finite"], sgbm_px, np.nan))
    return out.astype(np.float32)


def disparity_sigma_px(dm: DisparityMap, P1: np.ndarray, window: int,
                       at: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Per-pixel one-sigma disparity uncertainty (px), from what the matcher knows.

    Independent terms, added in quadrature (written by hand; the box means and gradients are
    OpenCV's):

    * the refinement's own covariance (:attr:`DisparityMap.sigma_px`: the LK residual through
      the window's texture), far too small where the window's affine model does not fit;
    * the local curvature of the refined field: |mean over one window - value|, the offset a
      window's plane makes on a curved surface (rut walls, steps of the floor);
    * the window model's floor on a rut: a slanted window of ``window`` px fits a plane to a
      surface of curvature kappa with a disparity bias ~ B kappa window^2 / (f sin^k g), g the
      grazing angle of the view on the surface (a window spans more ground along an oblique
      view); k = 2 fitted best (1 and 3 tried). g comes from the disparity field itself: for
      a plane, d = (B / h) n . (x', y', f), so the smoothed field's gradient (gx, gy) gives
      the normal n ~ (gx, gy, (d - x' gx - y' gy) / f) and sin g = d / (|n| |(x', y', f)|)
      (x', y' from the principal point).

    Pixels with an SGBM disparity only (not refined) get ``SIGMA_SGBM_PX``. The coefficients
    are calibrated once on demo scenes (see ``SIGMA_LK``); on them the errors have heavier
    tails than a Gaussian (|error| / sigma: median 0.674, p90 ~2.3 where a Gaussian has
    1.64): walls and steps the curvature term sees only in part
    (:data:`lunarviz.soil.state_probability.ERROR_MODEL` is their measured distribution).

    Args:
        dm: the dense matching result.
        P1: (3, 4) the rectified left camera's projection (f, principal point).
        window: the refinement's window side, px.
        at: (xs, ys) int pixel arrays: the sigma at those pixels only (what the full frame's
            holds there; :func:`disparity_sigma_terms`), or None for the whole frame.

    Returns:
        (h, w) float32 (or (n,) with ``at``), NaN where there is no disparity.
    """
    return combine_sigma_terms(disparity_sigma_terms(dm, P1, window, at))


def _runs(cols: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], cols.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def refine_tiled(
    left: np.ndarray,
    right: np.ndarray,
    d0: np.ndarray,
    mask: np.ndarray,
    cfg: DenseConfig,
    dmax: float,
    tile: int = 384,
    pad: int | None = None,
    workers: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`refine_slanted` on bands of ``tile`` rows, each split into the column runs that
    hold mask pixels (with a margin), so the cost follows the mask, not its bounding box.
    Each piece is solved with a margin of ``pad`` px (default one window plus one field box)
    on every side and only its core is kept: the pieces agree with one global solve far
    within the refinement's own precision (docs/measured.md). The pieces run on ``workers`` threads
    (default: OpenCV's thread count; numpy and OpenCV release the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    h, w = left.shape
    if pad is None:
        pad = cfg.window + (cfg.field_smooth or cfg.window)
    out = np.full((h, w), np.nan, np.float32)
    conv = np.zeros((h, w), bool)
    sig = np.full((h, w), np.nan, np.float32)
    pieces = []
    for y0 in range(0, h, tile):
        y1 = min(h, y0 + tile)
        cols = mask[y0:y1].any(axis=0)
        if not cols.any():
            continue
        cols = cv2.dilate(cols.astype(np.uint8)[None, :],
                          np.ones((1, 2 * pad + 1), np.uint8))[0] > 0
        ya, yb = max(0, y0 - pad), min(h, y1 + pad)
        for xa, xb in _runs(cols):
            pieces.append((y0, y1, ya, yb, int(xa), int(xb)))

    def solve(p):
        y0, y1, ya, yb, xa, xb = p
        dp = d0[ya:yb, xa:xb]
        mp = mask[ya:yb, xa:xb]
        # the right crop reaches as far left as this piece's largest disparity needs, and as
        # far right as its smallest (a negative disparity, e.g. an uncalibrated pair, matches
        # right of the piece: a crop ending at xb was empty beyond -(xb - xa) px, a traceback)
        finite = dp[mp & np.isfinite(dp)]
        reach = min(float(dmax), float(finite.max()) + cfg.max_shift_px) if finite.size else dmax
        low = float(finite.min()) if finite.size else 0.0
        xr0 = max(0, int(xa - math.ceil(max(0.0, reach)) - 8))
        xr1 = xb if low >= 0 else min(right.shape[1], xb + math.ceil(cfg.max_shift_px - low) + 8)
        d, c, sg = refine_slanted(left[ya:yb, xa:xb], right[ya:yb, xr0:xr1], dp, mp, cfg,
                                  right_offset=xa - xr0)
        core = slice(y0 - ya, y0 - ya + (y1 - y0))
        out[y0:y1, xa:xb] = d[core]
        conv[y0:y1, xa:xb] = c[core]
        sig[y0:y1, xa:xb] = sg[core]

    n = max(1, workers or cv2.getNumThreads())
    if n == 1 or len(pieces) < 2:
        for p in pieces:
            solve(p)
    else:
        with ThreadPoolExecutor(max_workers=n) as ex:
            list(ex.map(solve, pieces))
    return out, conv, sig


def _roi(mask: np.ndarray | None, shape: tuple[int, int], margin: int) -> tuple[int, int, int, int]:
    h, w = shape
    if mask is None or not mask.any():
        return 0, 0, w, h
    # row / column projections: ~100x cheaper than np.nonzero of a full-size mask
    ys = np.flatnonzero(mask.any(axis=1))
    xs = np.flatnonzero(mask.any(axis=0))
    return (
        max(0, int(xs[0]) - margin),
        max(0, int(ys[0]) - margin),
        min(w, int(xs[-1]) + margin + 1),
        min(h, int(ys[-1]) + margin + 1),
    )


def dense_match(
    left: np.ndarray,
    right: np.ndarray,
    mask: np.ndarray | None = None,
    config: DenseConfig | None = None,
    bounds: tuple[float, float] | None = None,
    surface: np.ndarray | None = None,
    baseline_mm: float | None = None,
    search: tuple[float, float] | None = None,
) -> DisparityMap:
    """Dense disparity of a rectified pair over ``mask`` and a margin (or the full frame).

    Args:
        left, right: (h, w[, 3]) rectified images, same size.
        mask: optional (h, w) bool region of interest in the rectified left image (e.g. the
            rut); matching covers it plus ``config.margin_px`` around it.
        config: :class:`DenseConfig`.
        bounds: (lo, hi) disparities the rig can produce (rectified px,
            :attr:`lunarviz.stereo.rectification.Rectification.disparity_bounds`): every
            search range is estimated within it and clipped to it. None: a rig without a
            metric's (:func:`lunarviz.stereo.rectification.projective_bounds` of the width).
        surface: optional (h, w) bool usable surface (:mod:`lunarviz.rutfinding.surface`):
            search ranges are estimated from it only (a sky's garbage disparities cannot
            widen them), and nothing off it is returned.
        baseline_mm: the rig's baseline, for ``field_fit`` "auto" (replaces the config's).
        search: a fixed (min, max) search range (px, clipped to ``bounds``) instead of the
            one estimated from a low-resolution pass (a test that knows its disparities).

    Returns:
        :class:`DisparityMap` in full rectified-image coordinates (NaN outside the ROI).
    """
    import time

    cfg = config or DenseConfig()
    if baseline_mm and math.isfinite(baseline_mm):
        cfg = replace(cfg, baseline_mm=float(baseline_mm))
    lg, rg = to_gray_u8(left), to_gray_u8(right)
    if lg.shape != rg.shape:
        raise ValueError(f"rectified images differ in size: {lg.shape} vs {rg.shape}")
    h, w = lg.shape
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    region = None
    if mask is not None and mask.any():
        k = 2 * cfg.margin_px + 1
        region = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    x0, y0, x1, y1 = _roi(mask, (h, w), cfg.margin_px)
    if cfg.lr_check not in ("internal", "flipped"):
        raise ValueError(f"lr_check {cfg.lr_check!r}: expected 'internal' or 'flipped'")
    if bounds is None:
        bounds = projective_bounds(w)
    low, s = None, 1.0
    if search is None:
        low, s = _lowres_disparity(lg, rg, bounds)
        if surface is not None:
            low[cv2.resize(surface.astype(np.uint8), (low.shape[1], low.shape[0]),
                           interpolation=cv2.INTER_NEAREST) == 0] = np.nan
        sy0 = int(y0 * s)
        roi_range = _range_of(low[sy0:max(int(y1 * s), sy0 + 1)], s, bounds) or bounds
    else:
        roi_range = (max(search[0], bounds[0]), min(search[1], bounds[1]))
    t["range"] = time.perf_counter() - t0

    # SGBM on bands of rows (one band: the ROI), each over the columns its part of the region
    # needs plus the right image's reach (its largest disparity), with its own search range
    t0 = time.perf_counter()
    pad = cfg.block_size + 2
    banded = region is not None and low is not None and cfg.sgbm_band > 0
    band = cfg.sgbm_band if banded else max(1, y1 - y0)
    sgbm_full = np.full((h, w), np.nan, np.float32)
    cx0, cx1, dlo_all, dhi_all = w, 0, math.inf, -math.inf
    for b0 in range(y0, y1, band):
        b1 = min(y1, b0 + band)
        bx0, bx1 = x0, x1
        if region is not None:
            cols = np.flatnonzero(region[b0:b1, x0:x1].any(axis=0))
            if cols.size == 0:
                continue
            bx0, bx1 = x0 + int(cols[0]), x0 + int(cols[-1]) + 1
        lo, hi = roi_range
        if banded:
            r = _range_of(low[int(b0 * s):max(int(b1 * s), int(b0 * s) + 1),
                              int(bx0 * s):int(math.ceil(bx1 * s))], s, bounds)
            if r is not None:
                lo, hi = r
        dmin = int(math.floor(lo))
        ndisp = 16 * max(1, math.ceil((math.ceil(hi) - dmin + 1) / 16))
        # rows above the band give SGBM's top-down path its context
        ya, yb = max(0, b0 - (4 * pad if banded else pad)), min(h, b1 + pad)
        # (negative disparities match right of the band: the crop reaches that far, and no
        # less far left than the band itself)
        ca = max(0, bx0 - max(0, dmin + ndisp) - pad)
        cb = min(w, bx1 + pad + max(0, -dmin))
        # a band is never narrower than its search (SGBM needs width > numDisparities; a
        # 496 px band once got a 0-752 px search and OpenCV failed to allocate): widen it
        # to the right if it can, else narrow the search to what the band can hold
        need = ndisp + max(0, dmin) + cfg.block_size + 1
        if cb - ca < need:
            cb = min(w, ca + need)
        if cb - ca < need:
            ndisp = 16 * ((cb - ca - max(0, dmin) - cfg.block_size - 1) // 16)
            if ndisp < 16:
                continue
        if dmin <= ca - cb:  # SGBM fails or crashes at minDisparity <= -width: widen left
            ca = max(0, cb + dmin - 1)
            if dmin <= ca - cb:
                continue
        L = np.ascontiguousarray(lg[ya:yb, ca:cb])
        R = np.ascontiguousarray(rg[ya:yb, ca:cb])
        dl = sgbm_checked(cfg, L, R, dmin, ndisp)
        core = slice(b0 - ya, b0 - ya + (b1 - b0)) if banded else slice(0, yb - ya)
        rows = slice(b0, b1) if banded else slice(ya, yb)
        sgbm_full[rows, ca:cb] = dl[core]
        cx0, cx1 = min(cx0, ca), max(cx1, cb)
        dlo_all, dhi_all = min(dlo_all, dmin), max(dhi_all, dmin + ndisp)
    t["sgbm"] = time.perf_counter() - t0
    if cx1 <= cx0:  # no band held region pixels (cannot happen with a non-empty mask)
        cx0, cx1, dlo_all, dhi_all = x0, x1, 0, 16
    cy0, cy1 = max(0, y0 - pad), min(h, y1 + pad)
    dmin, ndisp = int(dlo_all), int(dhi_all - dlo_all)
    L = np.ascontiguousarray(lg[cy0:cy1, cx0:cx1])
    R = np.ascontiguousarray(rg[cy0:cy1, cx0:cx1])

    full = lambda fillv, dt: np.full((h, w), fillv, dtype=dt)  # noqa: E731
    inroi = np.zeros((h, w), bool)
    inroi[y0:y1, x0:x1] = True
    if region is not None:
        inroi &= region
    if surface is not None:
        inroi &= surface
    sgbm_full[~inroi] = np.nan
    valid_full = np.isfinite(sgbm_full)

    disp = sgbm_full.copy()
    refined = np.zeros((h, w), bool)
    sigma = full(np.nan, np.float32)
    if cfg.refine:
        t0 = time.perf_counter()
        sl = (slice(cy0, cy1), slice(cx0, cx1))
        v = valid_full[sl]
        start = smooth_valid(sgbm_full[sl], v, cfg.start_smooth)
        # refine only where the smoothed start agrees with SGBM (not across depth edges)
        ok = v & np.isfinite(start) & (np.abs(start - sgbm_full[sl]) < 1.0)
        d_ref, conv, sig = refine_tiled(L, R, start, ok, cfg, dmax=dmin + ndisp)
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
