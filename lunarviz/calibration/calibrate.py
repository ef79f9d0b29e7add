"""Stereo calibration from chessboard pairs (Zhang's method, via OpenCV), with quality figures.

Pipeline (:func:`calibrate_folder` runs all of it):

1. :func:`lunarviz.calibration.chessboard.pair_views` pairs the images of a folder by name
   (``left07.png`` <-> ``right07.png``, or folders ``left/`` and ``right/``).
2. :func:`lunarviz.calibration.chessboard.detect_pairs` finds the inner corners of every view
   (``cv2.findChessboardCorners``, then ``cv2.cornerSubPix``). A view without a board is named
   and skipped. The board, the pairing and the corners live in
   :mod:`lunarviz.calibration.chessboard`; this module imports its public names, so
   ``calibrate.Board``, ``calibrate.pair_views`` etc. keep working.
3. :func:`fit_stereo` calibrates each camera alone (``cv2.calibrateCameraExtended``, Zhang), then
   the pair (``cv2.stereoCalibrateExtended``) in two steps: first with ``CALIB_FIX_INTRINSIC``
   (R, T only), then, by default, a joint refinement of everything started from that solution
   (``CALIB_USE_INTRINSIC_GUESS | CALIB_USE_EXTRINSIC_GUESS``). Why: OpenCV advises fixing the
   intrinsics because a joint fit from scratch can diverge; started from the mono and fixed
   solutions it cannot wander far, and it adds the constraint that both cameras see the same
   board pose (its effect on rendered boards with a known rig: docs/measured.md, "Figures
   moved out of the code"). If the joint RMS is not lower than the fixed one, the fixed
   solution is kept (with a warning).
   Outlier views are rejected by the rule of :func:`outlier_mask` and everything is re-fitted
   once.
4. Quality: per-view RMS of each camera and of the pair, standard deviations of the intrinsics,
   the structural parameters of the paper's eq. 2 computed per view from the two mono poses,
   pattern coverage per camera, residual vertical disparity after rectification and, with
   ``check=True``, the paper's system-error test (:func:`system_check`).

Conventions: the board's object frame has its origin at the first inner corner OpenCV returns,
x along the corner rows, y along the columns, z = 0 on the board, units of ``square_mm``; the
rig follows the calibration-file contract (``X_right = R X_left + T``, mm). ``--board 12x9``
counts SQUARES like the paper (12 x 9 squares = 11 x 8 inner corners).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import __version__
from ..errors import CalibrationError
from .chessboard import (
    DEFAULT_SUBPIX_CRITERIA,
    IMAGE_SUFFIXES,
    Board,
    CornerParams,
    Detections,
    PairCorners,
    ViewPair,
    auto_subpix_window,
    detect_corners,
    detect_pairs,
    pair_views,
    parse_board,
    read_gray,
)
from .rig import StereoRig, make_rig

#: The public names of calibration, those of :mod:`lunarviz.calibration.chessboard` included.
__all__ = [
    "DEFAULT_CALIB_CRITERIA", "DEFAULT_SUBPIX_CRITERIA", "IMAGE_SUFFIXES", "INTRINSIC_NAMES",
    "JOINT_FLAGS", "MIN_PAIRS", "REJECTION_RULE", "Board", "Calibration", "CameraFit",
    "CornerParams", "Coverage", "Detections", "PairCorners", "Rectification", "StereoFit",
    "Structural", "SystemCheck", "ViewPair", "auto_subpix_window", "calibrate_folder",
    "coverage", "detect_corners", "detect_pairs", "fit_camera", "fit_pair", "fit_stereo",
    "outlier_mask", "pair_views", "parse_board", "read_gray", "rectification_residuals",
    "rotation_angle_deg", "structural_parameters", "system_check", "triangulate",
]

log = logging.getLogger(__name__)

MIN_PAIRS = 3
#: Names of the standard deviations kept from ``calibrateCameraExtended`` (its first 9 values).
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
#: Levenberg-Marquardt of calibrateCamera / stereoCalibrate.
DEFAULT_CALIB_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12)


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraFit:
    """One camera calibrated alone (Zhang's method).

    Attributes:
        K: (3, 3) camera matrix. D: (5,) distortion k1, k2, p1, p2, k3.
        rms_px: overall RMS reprojection error.
        per_view_rms_px: (n,) RMS per view.
        std: (9,) standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3 (0 = not estimated).
        rvecs, tvecs: (n, 3) board pose per view (board frame -> camera frame, tvecs in mm).
    """

    K: np.ndarray
    D: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    std: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray


@dataclass(frozen=True)
class StereoFit:
    """The pair step. R, T: X_right = R X_left + T (mm); per_view_rms_px: (n, 2) left, right."""

    R: np.ndarray
    T: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    flags: int

    @property
    def pair_view_rms_px(self) -> np.ndarray:
        """(n,) RMS per view over both images."""
        return np.sqrt(np.mean(self.per_view_rms_px**2, axis=1))


@dataclass(frozen=True)
class Structural:
    """The paper's eq. 2, per view: right camera into the left camera from the mono poses.

    ``R_eq2 = R1 R2^-1``, ``t_eq2 = t1 - R1 R2^-1 t2`` (X_left = R_eq2 X_right + t_eq2); the same
    transform in the file's convention is ``R = R_eq2^T``, ``T = -R_eq2^T t_eq2``.

    Attributes:
        R: (n, 3, 3), T: (n, 3) per view, file convention (X_right = R X_left + T).
        R_mean: (3, 3) chordal mean of the per-view rotations; T_median: (3,) per-axis median.
        rot_diff_deg: (n,) angle between each view's R and stereoCalibrate's R.
        t_diff_mm: (n,) |T_view - T_stereo|.
        mean_rot_diff_deg, mean_t_diff_mm: the consensus (R_mean, T_median) vs stereoCalibrate.
    """

    R: np.ndarray
    T: np.ndarray
    R_mean: np.ndarray
    T_median: np.ndarray
    rot_diff_deg: np.ndarray
    t_diff_mm: np.ndarray
    mean_rot_diff_deg: float
    mean_t_diff_mm: float


@dataclass(frozen=True)
class Rectification:
    """Residual disparity across the epipolar lines after ``cv2.stereoRectify``.

    Attributes:
        R1, R2, P1, P2, Q: stereoRectify's outputs (alpha = 0).
        vertical: True when the rig is side by side (the residual is in y), False if stacked.
        per_view_rms_px, per_view_max_px: (n,) per view, over all corners.
        rms_px, mean_abs_px, max_px: over all corners of all views.
        residuals_px: (n, n_corners) signed residual per corner (y_left - y_right).
    """

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    vertical: bool
    per_view_rms_px: np.ndarray
    per_view_max_px: np.ndarray
    rms_px: float
    mean_abs_px: float
    max_px: float
    residuals_px: np.ndarray


@dataclass(frozen=True)
class Coverage:
    """Where the pattern was seen in one camera.

    Attributes:
        grid_counts: (rows, cols) number of corners per cell (all kept views).
        cell_fraction: fraction of cells holding at least one corner.
        heat: (h, w) uint16 number of views whose board outline covers each pixel, image
            downscaled by ``scale``.
        scale: heat-map pixels per image pixel.
        area_fraction: fraction of the image covered by at least one board outline.
    """

    grid_counts: np.ndarray
    cell_fraction: float
    heat: np.ndarray
    scale: float
    area_fraction: float


@dataclass(frozen=True)
class SystemCheck:
    """The paper's system-error test: corners triangulated, one plane fitted per view.

    Attributes:
        points_mm: (n, n_corners, 3) triangulated corners, left-camera frame.
        per_view_mean_mm, per_view_max_mm: (n,) mean / max |point-to-plane distance|.
        mean_mm: mean over all corners; max_mm: maximum over all corners.
        square_mm: (n,) mean measured side of a square per view (adjacent corners, 3D).
        square_mean_mm, square_std_mm: over all adjacent-corner distances of all views.
        nominal_square_mm: the board's nominal square.
        plane_fitter: "lunarviz.ground.plane.fit_plane" or "svd" (which fit was used).
    """

    points_mm: np.ndarray
    per_view_mean_mm: np.ndarray
    per_view_max_mm: np.ndarray
    mean_mm: float
    max_mm: float
    square_mm: np.ndarray
    square_mean_mm: float
    square_std_mm: float
    nominal_square_mm: float
    plane_fitter: str


@dataclass(frozen=True)
class Calibration:
    """Everything :func:`calibrate_folder` found; ``rig`` is what goes into the file.

    Attributes:
        rig: the calibrated pair.
        board: the board used.
        image_size: (width, height).
        views: names of the views in the final fit, in order (index of every per-view array).
        corners: the :class:`PairCorners` of those views.
        left, right: final mono fits (their K, D are the mono ones; the rig's may be jointly
            refined). stereo: final pair fit. stereo_fixed: the CALIB_FIX_INTRINSIC step.
        joint: True when the rig holds the joint refinement.
        structural: eq. 2 per view. rectification: residual vertical disparity.
        coverage_left, coverage_right: pattern coverage.
        rejected: (name, reason) of the views dropped as outliers before the re-fit.
        skipped: (name, reason) of views that were never usable (no board, unpaired, ...).
        initial: summary numbers of the fit before outlier rejection.
        check: the system-error test, or None.
        warnings: every warning raised on the way, one line each.
        rejection_rule: the outlier rule in words.
    """

    rig: StereoRig
    board: Board
    image_size: tuple[int, int]
    views: tuple[str, ...]
    corners: tuple[PairCorners, ...]
    left: CameraFit
    right: CameraFit
    stereo: StereoFit
    stereo_fixed: StereoFit
    joint: bool
    structural: Structural
    rectification: Rectification
    coverage_left: Coverage
    coverage_right: Coverage
    rejected: tuple[tuple[str, str], ...]
    skipped: tuple[tuple[str, str], ...]
    initial: dict
    check: SystemCheck | None = None
    warnings: tuple[str, ...] = ()
    rejection_rule: str = ""


# --------------------------------------------------------------------------------------------
# 3. Fits
# --------------------------------------------------------------------------------------------


def _names(items, limit: int = 10) -> str:
    names = [n for n, _ in items]
    if not names:
        return "none"
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def fit_camera(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    image_size: tuple[int, int],
    flags: int = 0,
    criteria: tuple | None = DEFAULT_CALIB_CRITERIA,
) -> CameraFit:
    """Zhang's calibration of one camera (``cv2.calibrateCameraExtended``)."""
    kwargs = {"flags": flags}
    if criteria is not None:
        kwargs["criteria"] = criteria
    try:
        rms, K, D, rvecs, tvecs, std_in, _std_ex, per_view = cv2.calibrateCameraExtended(
            object_points, image_points, tuple(image_size), None, None, **kwargs
        )
    except cv2.error as e:
        raise CalibrationError(f"calibrateCamera failed: {_cv_msg(e)}") from None
    return CameraFit(
        K=np.asarray(K, float),
        D=np.asarray(D, float).ravel()[:5],
        rms_px=float(rms),
        per_view_rms_px=np.asarray(per_view, float).ravel(),
        std=np.asarray(std_in, float).ravel()[:9],
        rvecs=np.asarray(rvecs, float).reshape(-1, 3),
        tvecs=np.asarray(tvecs, float).reshape(-1, 3),
    )


def _cv_msg(e: cv2.error) -> str:
    lines = [s for s in str(e).strip().splitlines() if s.strip()]
    return lines[-1].strip() if lines else "OpenCV error"


def fit_pair(
    object_points: list[np.ndarray],
    left_points: list[np.ndarray],
    right_points: list[np.ndarray],
    left: CameraFit,
    right: CameraFit,
    image_size: tuple[int, int],
    flags: int = cv2.CALIB_FIX_INTRINSIC,
    criteria: tuple = DEFAULT_CALIB_CRITERIA,
    R0: np.ndarray | None = None,
    T0: np.ndarray | None = None,
) -> tuple[StereoFit, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``cv2.stereoCalibrateExtended`` from the mono fits (``R0``, ``T0``: starting R, T, used
    with ``CALIB_USE_EXTRINSIC_GUESS``).

    Returns:
        (StereoFit, K1, D1, K2, D2) — the intrinsics are the mono ones unless ``flags`` lets
        the pair step refine them.
    """
    try:
        out = cv2.stereoCalibrateExtended(
            object_points,
            left_points,
            right_points,
            left.K.copy(),
            left.D.reshape(1, 5).copy(),
            right.K.copy(),
            right.D.reshape(1, 5).copy(),
            tuple(image_size),
            None if R0 is None else np.asarray(R0, float).copy(),
            None if T0 is None else np.asarray(T0, float).reshape(3, 1).copy(),
            flags=flags,
            criteria=criteria,
        )
    except cv2.error as e:
        raise CalibrationError(f"stereoCalibrate failed: {_cv_msg(e)}") from None
    rms, K1, D1, K2, D2, R, T = out[:7]
    per_view = np.asarray(out[-1], float).reshape(-1, 2)
    fit = StereoFit(np.asarray(R, float), np.asarray(T, float).ravel(), float(rms), per_view, flags)
    return (
        fit,
        np.asarray(K1, float),
        np.asarray(D1, float).ravel()[:5],
        np.asarray(K2, float),
        np.asarray(D2, float).ravel()[:5],
    )


REJECTION_RULE = (
    "a view is an outlier when its RMS reprojection error in any series (left camera, right "
    "camera, the pair) exceeds max(median + 3 * 1.4826 * MAD, 2 * median, 0.1 px) of that "
    "series (below 0.1 px a view is never an outlier: that is corner-detection noise); at "
    "most a quarter of the views (the worst ones) are dropped and at least 3 kept, then "
    "everything is re-fitted once"
)


def outlier_mask(
    series: list[np.ndarray], max_fraction: float = 0.25, keep: int = 3, floor_px: float = 0.1
) -> np.ndarray:
    """Views to reject by :data:`REJECTION_RULE`.

    Args:
        series: arrays (n,) of per-view RMS (one per camera/pair).
        max_fraction: at most this fraction of the views is rejected (worst first).
        keep: never leave fewer views than this.
        floor_px: errors below this are never outliers, however tight the others are.

    Returns:
        (n,) bool, True = reject.
    """
    n = len(series[0])
    ratio = np.zeros(n)
    for v in series:
        v = np.asarray(v, float)
        med = float(np.median(v))
        mad = 1.4826 * float(np.median(np.abs(v - med)))
        thr = max(med + 3.0 * mad, 2.0 * med, floor_px)
        if thr > 0:
            ratio = np.maximum(ratio, v / thr)
    flagged = np.flatnonzero(ratio > 1.0)
    limit = min(int(math.floor(max_fraction * n)), max(0, n - keep))
    worst = flagged[np.argsort(-ratio[flagged])][:limit]
    mask = np.zeros(n, bool)
    mask[worst] = True
    return mask


@dataclass(frozen=True)
class _Fit:
    left: CameraFit
    right: CameraFit
    stereo: StereoFit
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    fixed: StereoFit  # the CALIB_FIX_INTRINSIC step
    note: str = ""


JOINT_FLAGS = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_USE_EXTRINSIC_GUESS


def _fit_all(corners, board, image_size, mono_flags, joint, criteria) -> _Fit:
    obj = [board.object_points() for _ in corners]
    il = [c.left.reshape(-1, 1, 2) for c in corners]
    ir = [c.right.reshape(-1, 1, 2) for c in corners]
    left = fit_camera(obj, il, image_size, mono_flags, criteria)
    right = fit_camera(obj, ir, image_size, mono_flags, criteria)
    crit = criteria or DEFAULT_CALIB_CRITERIA
    fixed, K1, D1, K2, D2 = fit_pair(
        obj, il, ir, left, right, image_size, cv2.CALIB_FIX_INTRINSIC, crit
    )
    if not joint:
        return _Fit(left, right, fixed, K1, D1, K2, D2, fixed)
    # the joint step keeps the mono model: whatever mono_flags fixed stays fixed
    flags = JOINT_FLAGS | (mono_flags & ~cv2.CALIB_USE_INTRINSIC_GUESS)
    note = ""
    try:
        out = fit_pair(obj, il, ir, left, right, image_size, flags, crit, fixed.R, fixed.T)
    except CalibrationError as e:
        out, note = None, f"joint stereo refinement failed ({e}); intrinsics kept fixed"
    if out is not None and not out[0].rms_px <= fixed.rms_px * (1 + 1e-9):
        note = (
            f"joint stereo refinement did not lower the RMS ({out[0].rms_px:.4f} vs "
            f"{fixed.rms_px:.4f} px); intrinsics kept fixed"
        )
        out = None
    if out is None:
        return _Fit(left, right, fixed, K1, D1, K2, D2, fixed, note)
    stereo, K1, D1, K2, D2 = out
    return _Fit(left, right, stereo, K1, D1, K2, D2, fixed)


def fit_stereo(
    detections: Detections,
    board: Board,
    reject_outliers: bool = True,
    mono_flags: int = 0,
    joint: bool = True,
    criteria: tuple | None = DEFAULT_CALIB_CRITERIA,
    check: bool = False,
    warnings: list[str] | None = None,
) -> Calibration:
    """Calibrate both cameras and the pair from detected corners, with all quality numbers.

    Args:
        detections: from :func:`detect_pairs`.
        board: the board.
        reject_outliers: apply :data:`REJECTION_RULE` and re-fit.
        mono_flags: calibrateCamera flags (0 = fx, fy, cx, cy, k1, k2, p1, p2, k3 free).
        joint: after the CALIB_FIX_INTRINSIC step, refine intrinsics and extrinsics jointly
            (see the module docstring); False = keep each camera's own intrinsics.
        criteria: Levenberg-Marquardt termination (None = OpenCV's default).
        check: run the paper's system-error test.
        warnings: earlier warnings (pairing, detection) to carry into the result.

    Raises:
        CalibrationError: fewer than 3 usable pairs, or OpenCV fails.
    """
    warnings = list(warnings or [])
    corners = list(detections.pairs)
    if len(corners) < MIN_PAIRS:
        # one line: the first skip reason names a file and what was wrong with it
        first = (
            "; " + re.sub(r", pair \S+ skipped$", "", detections.skipped[0][1])
            if detections.skipped else ""
        )
        raise CalibrationError(
            f"only {len(corners)} usable pair(s) with a full {board.label}-square board "
            f"({board.inner[0]}x{board.inner[1]} inner corners) in both views; need at least "
            f"{MIN_PAIRS} (skipped: {_names(detections.skipped)}{first})"
        )
    size = detections.image_size
    fit = _fit_all(corners, board, size, mono_flags, joint, criteria)
    initial = {
        "views": len(corners),
        "left_rms_px": fit.left.rms_px,
        "right_rms_px": fit.right.rms_px,
        "stereo_rms_px": fit.stereo.rms_px,
        "baseline": float(np.linalg.norm(fit.stereo.T)),
        # per-view arrays of the first fit (for the report's figure; not in report.json)
        "_names": [c.name for c in corners],
        "_left_per_view": fit.left.per_view_rms_px.tolist(),
        "_right_per_view": fit.right.per_view_rms_px.tolist(),
        "_pair_per_view": fit.stereo.pair_view_rms_px.tolist(),
    }
    rejected: list[tuple[str, str]] = []
    if reject_outliers:
        series = [fit.left.per_view_rms_px, fit.right.per_view_rms_px, fit.stereo.pair_view_rms_px]
        mask = outlier_mask(series)
        if mask.any():
            for i in np.flatnonzero(mask):
                reason = (
                    f"view {corners[i].name}: RMS left {series[0][i]:.3f}, right "
                    f"{series[1][i]:.3f}, pair {series[2][i]:.3f} px (medians "
                    f"{np.median(series[0]):.3f}, {np.median(series[1]):.3f}, "
                    f"{np.median(series[2]):.3f}): rejected as an outlier"
                )
                log.warning(reason)
                warnings.append(reason)
                rejected.append((corners[i].name, reason))
            corners = [c for c, m in zip(corners, mask, strict=True) if not m]
            fit = _fit_all(corners, board, size, mono_flags, joint, criteria)

    if fit.note:
        log.warning(fit.note)
        warnings.append(fit.note)
    K1, D1, K2, D2, R, T = fit.K1, fit.D1, fit.K2, fit.D2, fit.stereo.R, fit.stereo.T
    structural = structural_parameters(fit.left, fit.right, R, T)
    rect = rectification_residuals(corners, K1, D1, K2, D2, R, T, size)
    cov_l = coverage([c.left for c in corners], board, size)
    cov_r = coverage([c.right for c in corners], board, size)
    for side, cov in (("left", cov_l), ("right", cov_r)):
        if cov.cell_fraction < 0.5:
            msg = (
                f"{side} camera: the board covered only {100 * cov.cell_fraction:.0f}% of the "
                "image cells; distortion far from the covered area is extrapolated"
            )
            log.warning(msg)
            warnings.append(msg)
    meta = {
        "rms_px": float(fit.stereo.rms_px),
        "board": f"{board.label} squares",
        "square_mm": float(board.square_mm),
        "views": len(corners),
        "created_by": f"lunarviz calibrate {__version__}",
    }
    rig = make_rig(K1, D1, K2, D2, R, T, size, meta=meta, source="calibration result")
    sys_check = system_check(corners, rig, board) if check else None
    return Calibration(
        rig=rig,
        board=board,
        image_size=tuple(size),
        views=tuple(c.name for c in corners),
        corners=tuple(corners),
        left=fit.left,
        right=fit.right,
        stereo=fit.stereo,
        stereo_fixed=fit.fixed,
        joint=fit.stereo is not fit.fixed,
        structural=structural,
        rectification=rect,
        coverage_left=cov_l,
        coverage_right=cov_r,
        rejected=tuple(rejected),
        skipped=tuple(detections.skipped),
        initial=initial,
        check=sys_check,
        warnings=tuple(warnings),
        rejection_rule=REJECTION_RULE if reject_outliers else "off",
    )


# --------------------------------------------------------------------------------------------
# 4. Quality
# --------------------------------------------------------------------------------------------


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees (robust near 0 and 180)."""
    c = (np.trace(R) - 1.0) / 2.0
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(s, c)))


def structural_parameters(
    left: CameraFit, right: CameraFit, R: np.ndarray, T: np.ndarray
) -> Structural:
    """Eq. 2 per view from the two mono poses, compared with stereoCalibrate's (R, T)."""
    Rs, Ts = [], []
    for rv1, tv1, rv2, tv2 in zip(left.rvecs, left.tvecs, right.rvecs, right.tvecs, strict=True):
        R1, R2 = cv2.Rodrigues(rv1)[0], cv2.Rodrigues(rv2)[0]
        R_eq2 = R1 @ R2.T  # eq. 2: R = R_C1 R_C2^-1 (right camera -> left camera)
        t_eq2 = tv1 - R_eq2 @ tv2  # eq. 2: t = t_C1 - R_C1 R_C2^-1 t_C2
        Rs.append(R_eq2.T)  # the file's convention: X_right = R X_left + T
        Ts.append(-R_eq2.T @ t_eq2)
    Rs, Ts = np.array(Rs), np.array(Ts)
    # Chordal L2 mean of rotations: project the arithmetic mean back onto SO(3) (hand-written:
    # three lines; scipy's Rotation.mean does the same on quaternions).
    U, _, Vt = np.linalg.svd(Rs.mean(axis=0))
    R_mean = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    T_med = np.median(Ts, axis=0)
    return Structural(
        R=Rs,
        T=Ts,
        R_mean=R_mean,
        T_median=T_med,
        rot_diff_deg=np.array([rotation_angle_deg(r @ R.T) for r in Rs]),
        t_diff_mm=np.linalg.norm(Ts - T, axis=1),
        mean_rot_diff_deg=rotation_angle_deg(R_mean @ R.T),
        mean_t_diff_mm=float(np.linalg.norm(T_med - T)),
    )


def rectification_residuals(corners, K1, D1, K2, D2, R, T, image_size) -> Rectification:
    """Rectify (``cv2.stereoRectify``, alpha 0) and measure the residual disparity across the
    epipolar lines of matched corners (``cv2.undistortPoints`` with R1/P1, R2/P2)."""
    size = tuple(int(v) for v in image_size)
    D1, D2 = np.asarray(D1, float).reshape(1, -1), np.asarray(D2, float).reshape(1, -1)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        K1, D1, K2, D2, size, R, np.asarray(T, float).reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
    )
    vertical = abs(P2[0, 3]) >= abs(P2[1, 3])  # side by side: residual in y
    axis = 1 if vertical else 0
    res = []
    for c in corners:
        ul = cv2.undistortPoints(c.left.reshape(-1, 1, 2).astype(np.float64), K1, D1, R=R1, P=P1)
        ur = cv2.undistortPoints(c.right.reshape(-1, 1, 2).astype(np.float64), K2, D2, R=R2, P=P2)
        res.append(ul.reshape(-1, 2)[:, axis] - ur.reshape(-1, 2)[:, axis])
    res = np.array(res)
    return Rectification(
        R1=R1,
        R2=R2,
        P1=P1,
        P2=P2,
        Q=Q,
        vertical=bool(vertical),
        per_view_rms_px=np.sqrt(np.mean(res**2, axis=1)),
        per_view_max_px=np.abs(res).max(axis=1),
        rms_px=float(np.sqrt(np.mean(res**2))),
        mean_abs_px=float(np.mean(np.abs(res))),
        max_px=float(np.abs(res).max()),
        residuals_px=res,
    )


def coverage(
    points: list[np.ndarray], board: Board, image_size: tuple[int, int], cols: int = 8
) -> Coverage:
    """Corner counts on a coarse grid and a heat map of board outlines for one camera."""
    w, h = image_size
    rows = max(1, round(cols * h / w))
    counts = np.zeros((rows, cols), int)
    scale = min(1.0, 320.0 / max(w, h))
    hw, hh = max(1, round(w * scale)), max(1, round(h * scale))
    heat = np.zeros((hh, hw), np.uint16)
    ic, ir = board.inner
    for p in points:
        cx = np.clip((p[:, 0] / w * cols).astype(int), 0, cols - 1)
        cy = np.clip((p[:, 1] / h * rows).astype(int), 0, rows - 1)
        np.add.at(counts, (cy, cx), 1)
        g = p.reshape(ir, ic, 2)
        # outline of the corner grid: its four outer edges, in order
        ring = np.concatenate([g[0, :], g[1:, -1], g[-1, -2::-1], g[-2:0:-1, 0]])
        mask = np.zeros((hh, hw), np.uint8)
        cv2.fillPoly(mask, [np.round(ring * scale * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        heat += mask
    return Coverage(
        grid_counts=counts,
        cell_fraction=float(np.mean(counts > 0)),
        heat=heat,
        scale=scale,
        area_fraction=float(np.mean(heat > 0)),
    )


def _plane_distances(points: np.ndarray, board: Board) -> tuple[np.ndarray, str]:
    """Unsigned point-to-plane distances (n,) of one view's corners, and the fitter's name."""
    try:
        from ..ground.plane import fit_plane  # lands with the ground-plane issue
    except ImportError:
        fit_plane = None
    if fit_plane is not None:
        try:
            # threshold = one square: every corner of a board is an inlier unless triangulation
            # failed badly; the distances are then measured on ALL corners
            plane = fit_plane(points, threshold_mm=float(board.square_mm), rng=0)
            n = np.asarray(plane.normal, float)
            return np.abs(points @ n + float(plane.offset_mm)) / np.linalg.norm(n), (
                "lunarviz.ground.plane.fit_plane"
            )
        except Exception as e:  # pragma: no cover - fall back rather than lose the check
            log.info("fit_plane failed (%s); using the SVD plane", e)
    # TODO: drop this fallback once lunarviz.ground.plane.fit_plane is in main.
    c = points.mean(axis=0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][-1]
    return np.abs((points - c) @ n), "svd"


def triangulate(
    left_px: np.ndarray, right_px: np.ndarray, rig: StereoRig
) -> np.ndarray:
    """(n, 3) points (mm, left-camera frame) from matched (n, 2) pixels, linear least squares
    (``cv2.triangulatePoints`` on undistorted normalised coordinates)."""
    nl = cv2.undistortPoints(left_px.reshape(-1, 1, 2).astype(np.float64), rig.K1, rig.D1)
    nr = cv2.undistortPoints(right_px.reshape(-1, 1, 2).astype(np.float64), rig.K2, rig.D2)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([rig.R, rig.T.reshape(3, 1)])
    X = cv2.triangulatePoints(P1, P2, nl.reshape(-1, 2).T, nr.reshape(-1, 2).T)
    return (X[:3] / X[3]).T


def system_check(corners, rig: StereoRig, board: Board) -> SystemCheck:
    """The paper's system-error test on every kept pair: triangulate every corner, fit a plane
    per view, measure point-to-plane distances and the side of the squares."""
    ic, ir = board.inner
    pts, means, maxs, sq, all_d, all_sq = [], [], [], [], [], []
    fitter = "svd"
    for c in corners:
        X = triangulate(c.left, c.right, rig)
        d, fitter = _plane_distances(X, board)
        g = X.reshape(ir, ic, 3)
        sides = np.concatenate(
            [np.linalg.norm(np.diff(g, axis=1), axis=2).ravel(),
             np.linalg.norm(np.diff(g, axis=0), axis=2).ravel()]
        )
        pts.append(X)
        means.append(d.mean())
        maxs.append(d.max())
        sq.append(sides.mean())
        all_d.append(d)
        all_sq.append(sides)
    all_d, all_sq = np.concatenate(all_d), np.concatenate(all_sq)
    return SystemCheck(
        points_mm=np.array(pts),
        per_view_mean_mm=np.array(means),
        per_view_max_mm=np.array(maxs),
        mean_mm=float(all_d.mean()),
        max_mm=float(all_d.max()),
        square_mm=np.array(sq),
        square_mean_mm=float(all_sq.mean()),
        square_std_mm=float(all_sq.std()),
        nominal_square_mm=float(board.square_mm),
        plane_fitter=fitter,
    )


# --------------------------------------------------------------------------------------------
# Everything
# --------------------------------------------------------------------------------------------


def calibrate_folder(
    images_dir: str | Path,
    board: Board | None = None,
    corner_params: CornerParams | None = None,
    reject_outliers: bool = True,
    mono_flags: int = 0,
    joint: bool = True,
    criteria: tuple | None = DEFAULT_CALIB_CRITERIA,
    check: bool = False,
    workers: int = 2,
) -> Calibration:
    """Pair, detect, calibrate and measure. See :func:`fit_stereo` for the arguments."""
    board = board or Board()
    # Warnings are logged only when the calibration goes on: a fatal error is ONE line
    # (carrying the first warning), not a screen of warnings above it.
    pairs, warnings = pair_views(images_dir)
    if len(pairs) < MIN_PAIRS:
        raise CalibrationError(
            f"{images_dir}: only {len(pairs)} left/right pair(s); need at least {MIN_PAIRS}"
            + (f" ({warnings[0]})" if warnings else "")
        )
    det = detect_pairs(pairs, board, corner_params, workers=workers)
    if len(det.pairs) >= MIN_PAIRS:
        for w in warnings + [r for _, r in det.skipped]:
            log.warning(w)
    warnings += [r for _, r in det.skipped]
    return fit_stereo(
        det,
        board,
        reject_outliers=reject_outliers,
        mono_flags=mono_flags,
        joint=joint,
        criteria=criteria,
        check=check,
        warnings=warnings,
    )
