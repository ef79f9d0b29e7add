"""Epipolar rectification, calibrated or weakly calibrated, with exact pixel mappings.

Modes (:attr:`Rectification.mode`):

``"calibrated"``  a full :class:`lunarviz.rig.StereoRig`: ``cv2.stereoRectify`` (Bouguet, the
    OpenCV counterpart of the paper's Fusiello method) + ``cv2.initUndistortRectifyMap``.
    Metric: P1, P2 and Q in mm.
``"weak_intrinsics"``  intrinsics (K, D per camera) but no extrinsics: SIFT matches between the
    undistorted images, the essential matrix by RANSAC (``cv2.findEssentialMat``, USAC_MAGSAC,
    5-point: well posed on near-planar ground, where an 8-point F degenerates), the pose from
    ``cv2.recoverPose``, F = K2^-T E K1^-1, then ``cv2.stereoRectifyUncalibrated`` (Hartley). The
    pose's scale is unobservable, so the baseline length is an assumption (``baseline_mm``, e.g.
    the rig's nominal 100 mm). Metric under that assumption.
``"projective"``  nothing known: F by RANSAC, Hartley rectification, the canonical camera pair
    P1 = H1 [I | 0], P2 = H2 [[e']_x F | e'] (Hartley & Zisserman, result 9.14). A reconstruction
    is projective: no millimetres.

Conventions: a rectified pixel of side s is ``M_s @ [x_n, y_n, 1]`` (homogeneous) where
(x_n, y_n) are the undistorted normalised coordinates of the original pixel (``K_s^-1`` after
removing the lens distortion D_s). M_s = P_s[:, :3] @ R_s in the calibrated case and H_s @ K_s in
the weak ones. :meth:`Rectification.to_rectified` and :meth:`Rectification.to_original` apply it
both ways (the inverse re-applies the distortion with ``cv2.projectPoints``, so a round trip is
exact up to the undistortion solver's tolerance). P1 and P2 project points of the LEFT-camera
frame (mm) to rectified pixels: triangulate rectified matches with ``cv2.triangulatePoints(P1, P2,
...)``. Q (4 x 4, ``cv2.reprojectImageTo3D``) exists only in the calibrated mode, where it maps
(x, y, disparity, 1) to the RECTIFIED left-camera frame; :attr:`Rectification.R1` rotates the
left-camera frame into it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import CalibrationError, GeometryError, InputError
from .rig import StereoRig

log = logging.getLogger(__name__)

MODES = ("calibrated", "weak_intrinsics", "projective")
_CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True)
class Rectification:
    """A rectified stereo geometry and the maps that produce it.

    Attributes:
        mode: one of ``MODES``.
        metric: True when P1/P2 give millimetres (calibrated, or weak_intrinsics under the stated
            baseline assumption).
        assumptions: human-readable statement of what the geometry assumes.
        image_size: (w, h) of the original images.
        rect_size: (w, h) of the rectified images.
        K1, D1, K2, D2: (3, 3), (5,) intrinsics used to undistort (nominal K and zero D in the
            projective mode).
        M1, M2: (3, 3) normalised undistorted coordinates -> rectified pixels (see module doc).
        P1, P2: (3, 4) projection of left-camera-frame points (mm, or projective units) to the
            rectified left / right pixels.
        Q: (4, 4) disparity-to-depth matrix (calibrated mode) or None.
        R1: (3, 3) rotation left-camera frame -> rectified left frame (calibrated) or None.
        F: (3, 3) fundamental matrix of the ORIGINAL pixels (``x_r^T F x_l = 0``, distortion
            removed first) when estimated (weak modes), else derived from the rig.
        baseline_mm: baseline length (measured, assumed, or NaN when projective).
        stats: numbers worth reporting (matches, inliers, median |dy| before/after, ...).
        maps: (map1x, map1y, map2x, map2y) float32 (h_r, w_r) for ``cv2.remap``.
    """

    mode: str
    metric: bool
    assumptions: str
    image_size: tuple[int, int]
    rect_size: tuple[int, int]
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    M1: np.ndarray
    M2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray | None
    R1: np.ndarray | None
    F: np.ndarray
    baseline_mm: float
    stats: dict = field(default_factory=dict, compare=False)
    maps: tuple = field(default=(), repr=False, compare=False)

    # ------------------------------------------------------------------ image warps

    def rectify_image(self, image: np.ndarray, side: str = "left",
                      interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """Warp one original image into the rectified frame (``cv2.remap``)."""
        i = _side(side)
        mx, my = self.maps[2 * i], self.maps[2 * i + 1]
        return cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT)

    def rectify_pair(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both images warped into the rectified frame."""
        return self.rectify_image(left, "left"), self.rectify_image(right, "right")

    def rectify_mask(self, mask: np.ndarray, side: str = "left") -> np.ndarray:
        """(H, W) bool mask in original pixels -> (h_r, w_r) bool in rectified pixels."""
        m = np.asarray(mask, bool).astype(np.uint8) * 255
        return self.rectify_image(m, side, cv2.INTER_NEAREST) > 0

    def valid_mask(self, side: str = "left") -> np.ndarray:
        """(h_r, w_r) bool: rectified pixels that come from inside the original image."""
        i = _side(side)
        mx, my = self.maps[2 * i], self.maps[2 * i + 1]
        w, h = self.image_size
        return (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)

    # ------------------------------------------------------------------ point maps

    def to_rectified(self, uv: np.ndarray, side: str = "left") -> np.ndarray:
        """Original pixels (n, 2) -> rectified pixels (n, 2)."""
        i = _side(side)
        K, D, M = (self.K1, self.D1, self.M1) if i == 0 else (self.K2, self.D2, self.M2)
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        if len(uv) == 0:
            return np.zeros((0, 2))
        xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=_CRIT).reshape(-1, 2)
        return _apply_h(M, xn)

    def to_original(self, xy: np.ndarray, side: str = "left") -> np.ndarray:
        """Rectified pixels (n, 2) -> original pixels (n, 2) (distortion re-applied)."""
        i = _side(side)
        K, D, M = (self.K1, self.D1, self.M1) if i == 0 else (self.K2, self.D2, self.M2)
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if len(xy) == 0:
            return np.zeros((0, 2))
        ray = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(M).T
        ray = ray / ray[:, 2:3]
        uv, _ = cv2.projectPoints(ray.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
        return uv.reshape(-1, 2)

    def triangulate(self, xy_left: np.ndarray, xy_right: np.ndarray) -> np.ndarray:
        """Linear least-squares triangulation (``cv2.triangulatePoints``) of rectified matches.

        Returns:
            (n, 3) points in the left-camera frame (mm when ``metric``; projective otherwise).
        """
        a = np.asarray(xy_left, np.float64).reshape(-1, 2).T
        b = np.asarray(xy_right, np.float64).reshape(-1, 2).T
        X = cv2.triangulatePoints(self.P1, self.P2, a, b)
        return (X[:3] / X[3]).T


def _side(side: str) -> int:
    if side not in ("left", "right"):
        raise InputError(f"side {side!r}: expected 'left' or 'right'")
    return 0 if side == "left" else 1


def _apply_h(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:3]


def _maps(K, D, M, size, rect_size):
    # initUndistortRectifyMap inverts (newK @ R); passing newK = M and R = I gives exactly the
    # convention "rectified pixel = M @ normalised undistorted coordinates".
    return cv2.initUndistortRectifyMap(K, D, np.eye(3), M, rect_size, cv2.CV_32FC1)


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], dtype=np.float64)


# --------------------------------------------------------------------------- calibrated


def rectify_calibrated(rig: StereoRig, alpha: float = 0.0,
                       image_size: tuple[int, int] | None = None) -> Rectification:
    """Calibrated rectification from a :class:`StereoRig` (``cv2.stereoRectify``).

    Args:
        rig: the calibration.
        alpha: OpenCV's free-scaling parameter (0: only valid pixels; 1: all source pixels).
        image_size: (w, h) of the images; must equal ``rig.image_size``.

    Raises:
        CalibrationError: the images are not the size the rig was calibrated for.
    """
    size = tuple(int(v) for v in rig.image_size)
    if image_size is not None and tuple(int(v) for v in image_size) != size:
        raise CalibrationError(
            f"calibration is for {size[0]}x{size[1]} images, the images are "
            f"{image_size[0]}x{image_size[1]}")
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        rig.K1, rig.D1, rig.K2, rig.D2, size, rig.R, rig.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    M1, M2 = P1[:, :3] @ R1, P2[:, :3] @ R2
    # P1, P2 from stereoRectify act on the rectified-left frame; compose with R1 so that they
    # act on the original left-camera frame (the frame every lunarviz point lives in).
    A = np.eye(4)
    A[:3, :3] = R1
    P1l, P2l = P1 @ A, P2 @ A
    maps = (*_maps(rig.K1, rig.D1, M1, size, size), *_maps(rig.K2, rig.D2, M2, size, size))
    E = _skew(rig.T) @ rig.R
    F = np.linalg.inv(rig.K2).T @ E @ np.linalg.inv(rig.K1)
    return Rectification(
        mode="calibrated", metric=True,
        assumptions=("calibrated: intrinsics, distortion and extrinsics from the calibration "
                     f"file; baseline {rig.baseline_mm:.3f} mm"),
        image_size=size, rect_size=size,
        K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2, M1=M1, M2=M2, P1=P1l, P2=P2l, Q=Q, R1=R1,
        F=F / np.linalg.norm(F), baseline_mm=rig.baseline_mm,
        stats={"alpha": alpha}, maps=maps,
    )


# --------------------------------------------------------------------------- weak


def nominal_intrinsics(image_size: tuple[int, int]) -> np.ndarray:
    """A nominal K (f = max(w, h), principal point at the centre) for the projective mode; it
    only conditions the numbers, the result does not depend on it."""
    w, h = image_size
    f = float(max(w, h))
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])


def rectify_weak(
    left: np.ndarray, right: np.ndarray,
    intrinsics: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    baseline_mm: float | None = None,
    mask_left: np.ndarray | None = None,
    feature_config=None,
    ransac_px: float = 1.0,
    rng: np.random.Generator | int | None = 0,
) -> Rectification:
    """Weakly calibrated rectification: F by RANSAC from SIFT matches, then Hartley.

    Args:
        left, right: (H, W) or (H, W, 3) original images, same size.
        intrinsics: optional (K1, D1, K2, D2); with it the mode is ``weak_intrinsics``.
        baseline_mm: assumed baseline length for the ``weak_intrinsics`` mode (required there:
            the scale is unobservable without it).
        mask_left: optional bool mask restricting the left features (usually None: the whole
            image constrains F best).
        feature_config: :class:`lunarviz.features.FeatureConfig` (default SIFT, at most 8000
            features, ratio 0.8, detection at half resolution above 1600 px);
            its ``ransac_px`` is overridden by ``ransac_px``.
        ransac_px: RANSAC threshold, pixels.
        rng: seed for RANSAC.

    Raises:
        InputError: the images differ in size.
        GeometryError: too few matches for a fundamental matrix, or the rectification failed.
    """
    from dataclasses import replace

    from .features import FeatureConfig, match_pair
    from .rut import to_gray_u8

    gl, gr = to_gray_u8(left), to_gray_u8(right)
    if gl.shape != gr.shape:
        raise InputError(f"left image is {gl.shape[1]}x{gl.shape[0]}, right image is "
                         f"{gr.shape[1]}x{gr.shape[0]}: they must be the same size")
    h, w = gl.shape
    size = (w, h)
    if intrinsics is not None:
        K1, D1, K2, D2 = (np.asarray(a, np.float64) for a in intrinsics)
        D1, D2 = D1.reshape(-1)[:5], D2.reshape(-1)[:5]
        if baseline_mm is None or not np.isfinite(baseline_mm) or baseline_mm <= 0:
            raise InputError("weak rectification with intrinsics needs an assumed baseline_mm > 0")
        mode = "weak_intrinsics"
    else:
        K1 = K2 = nominal_intrinsics(size)
        D1 = D2 = np.zeros(5)
        mode = "projective"
    # 8000 SIFT features constrain F amply; more only cost time. On frames larger than
    # 1600 px, detect at half resolution (2592 x 1944 demo: 18.8 s -> 3.5 s under load, fresh
    # matches after rectification 0.05 px median |dy| either way).
    default = FeatureConfig(max_features=8000)  # detect_scale None: 0.5 above 1600 px
    cfg = replace(feature_config or default, ransac_px=ransac_px)
    # Undistorted, unrectified images (identity warps in the projective mode).
    u1 = cv2.initUndistortRectifyMap(K1, D1, np.eye(3), K1, size, cv2.CV_32FC1)
    u2 = cv2.initUndistortRectifyMap(K2, D2, np.eye(3), K2, size, cv2.CV_32FC1)
    ul = gl if mode == "projective" else cv2.remap(gl, *u1, cv2.INTER_LINEAR)
    ur = gr if mode == "projective" else cv2.remap(gr, *u2, cv2.INTER_LINEAR)
    ml = None
    if mask_left is not None:
        ml = np.asarray(mask_left, bool)
        if mode != "projective":
            ml = cv2.remap(ml.astype(np.uint8), *u1, cv2.INTER_NEAREST) > 0
    pm = match_pair(ul, ur, ml, None, cfg, rng)
    if pm.F is None or pm.inliers.sum() < 15:
        raise GeometryError(
            f"weak rectification: only {int(pm.inliers.sum())} RANSAC inliers among "
            f"{len(pm.xy_left)} matches; need >= 15 to estimate the fundamental matrix")
    R_est = t_est = None
    if mode == "weak_intrinsics":
        # With intrinsics the essential matrix is the better-posed model (5-point RANSAC; F from
        # 8+ points degenerates on a near-planar scene such as flat ground): E by USAC_MAGSAC on
        # normalised coordinates, then F = K2^-T E K1^-1 for Hartley's rectification.
        n1 = cv2.undistortPoints(pm.xy_left.reshape(-1, 1, 2), K1, None).reshape(-1, 2)
        n2 = cv2.undistortPoints(pm.xy_right.reshape(-1, 1, 2), K2, None).reshape(-1, 2)
        f_mean = float(np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]]))
        cv2.setRNGSeed(int(np.random.default_rng(rng).integers(0, 2**31 - 1)))
        E, emask = cv2.findEssentialMat(n1, n2, np.eye(3), cv2.USAC_MAGSAC, 0.999,
                                        ransac_px / f_mean)
        if E is None or E.shape != (3, 3) or emask is None:
            raise GeometryError("weak rectification: the essential-matrix RANSAC failed")
        _, R_est, t_est, pmask = cv2.recoverPose(E, n1, n2, np.eye(3), mask=emask.copy())
        inl = pmask.ravel() > 0
        if inl.sum() < 15:
            raise GeometryError(f"weak rectification: only {int(inl.sum())} inliers of the "
                                "essential matrix; need >= 15")
        F = np.linalg.inv(K2).T @ _skew(t_est.ravel()) @ R_est @ np.linalg.inv(K1)
        p1, p2 = pm.xy_left[inl], pm.xy_right[inl]
    else:
        p1, p2 = pm.xy_left[pm.inliers], pm.xy_right[pm.inliers]
        F = pm.F
    ok, H1, H2 = cv2.stereoRectifyUncalibrated(p1.reshape(-1, 1, 2), p2.reshape(-1, 1, 2), F, size,
                                               threshold=5.0 * ransac_px)
    if not ok:
        raise GeometryError("weak rectification: cv2.stereoRectifyUncalibrated failed")
    H1, H2 = _fix_orientation_and_canvas(H1, H2, size)
    M1, M2 = H1 @ K1, H2 @ K2
    stats = dict(pm.counts)
    dy_raw = p1[:, 1] - p2[:, 1]
    r1, r2 = _apply_h(H1, p1), _apply_h(H2, p2)
    dy_rect = r1[:, 1] - r2[:, 1]
    stats.update(median_abs_dy_raw_px=float(np.median(np.abs(dy_raw))),
                 median_abs_dy_rectified_px=float(np.median(np.abs(dy_rect))),
                 inliers=int(len(p1)), detector=pm.detector)
    if mode == "weak_intrinsics":
        R, T = R_est, t_est.ravel() * float(baseline_mm)
        P1 = H1 @ K1 @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = H2 @ K2 @ np.hstack([R, T.reshape(3, 1)])
        metric = True
        assumptions = (
            "weakly calibrated (intrinsics known, extrinsics estimated from the essential matrix "
            f"of {len(p1)} RANSAC inliers): metric only if the intrinsics are right and the "
            f"baseline is the assumed {float(baseline_mm):.3f} mm (its length is unobservable)")
        stats["R_est"] = R.tolist()
        bl = float(baseline_mm)
    else:
        # Canonical projective cameras of F (Hartley & Zisserman result 9.14).
        _, _, vt = np.linalg.svd(F.T)
        e2 = vt[-1]  # left null vector of F: F^T e' = 0
        P1 = H1 @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = H2 @ np.hstack([_skew(e2) @ F, e2.reshape(3, 1)])
        metric = False
        assumptions = ("projective: no calibration, so the reconstruction is defined only up to "
                       "a 3D projective transformation; no millimetres, depths are not metric")
        bl = float("nan")
    maps = (*_maps(K1, D1, M1, size, size), *_maps(K2, D2, M2, size, size))
    log.info("weak rectification (%s): %s", mode, stats)
    return Rectification(
        mode=mode, metric=metric, assumptions=assumptions, image_size=size, rect_size=size,
        K1=K1, D1=D1, K2=K2, D2=D2, M1=M1, M2=M2, P1=P1, P2=P2, Q=None, R1=None,
        F=F / np.linalg.norm(F), baseline_mm=bl, stats=stats, maps=maps,
    )


def _fix_orientation_and_canvas(H1, H2, size):
    """Keep the rectified left image upright and on the canvas.

    Hartley's homographies can mirror the images or send them off the canvas. A common
    transform applied to BOTH keeps rows aligned: flip x and/or y if the left image came out
    mirrored, then scale uniformly and translate so the left image's corners fit the canvas.
    """
    w, h = size
    c = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    q = _apply_h(H1, c)
    S = np.eye(3)
    if q[1, 0] < q[0, 0]:  # x mirrored
        S = np.diag([-1.0, 1, 1]) @ S
    if q[3, 1] < q[0, 1]:  # y flipped
        S = np.diag([1.0, -1, 1]) @ S
    q = _apply_h(S @ H1, c)
    lo, hi = q.min(axis=0), q.max(axis=0)
    k = min((w - 1) / max(hi[0] - lo[0], 1e-9), (h - 1) / max(hi[1] - lo[1], 1e-9))
    k = min(k, 1.0)  # shrink only when needed: never magnify
    A = np.array([[k, 0, -k * lo[0]], [0, k, -k * lo[1]], [0, 0, 1.0]])
    # horizontal: same offset for both (disparities keep their meaning)
    return A @ S @ H1, A @ S @ H2


def rectify(
    left: np.ndarray, right: np.ndarray, rig: StereoRig | None = None, weak: bool = False,
    baseline_mm: float | None = None, rng: np.random.Generator | int | None = 0, **kw,
) -> Rectification:
    """Choose the mode: calibrated with a rig (unless ``weak``), weak_intrinsics with a rig and
    ``weak=True`` (the rig's intrinsics; the baseline assumed = ``baseline_mm`` or the rig's),
    projective without a rig."""
    h, w = np.asarray(left).shape[:2]
    if np.asarray(right).shape[:2] != (h, w):
        hr, wr = np.asarray(right).shape[:2]
        raise InputError(f"left image is {w}x{h}, right image is {wr}x{hr}: they must match")
    if rig is not None and not weak:
        return rectify_calibrated(rig, image_size=(w, h), **kw)
    if rig is not None:
        if tuple(rig.image_size) != (w, h):
            raise CalibrationError(f"calibration is for {rig.image_size[0]}x{rig.image_size[1]} "
                                   f"images, the images are {w}x{h}")
        return rectify_weak(left, right, (rig.K1, rig.D1, rig.K2, rig.D2),
                            baseline_mm or rig.baseline_mm, rng=rng, **kw)
    return rectify_weak(left, right, None, None, rng=rng, **kw)
