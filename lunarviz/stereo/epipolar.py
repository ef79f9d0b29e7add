"""Epipolar geometry through the cameras' own models: the linearized pair, its remaps, and the
pose refinement of the epipolar check.

Linearization (what JPL's "linearized" stereo products are): both models are replaced by one
common pair of CAHV models that share A and V, with H along the baseline:
``h = (C_r - C_l) / |C_r - C_l|``, ``a`` the mean of the two pointing axes made orthogonal to
h, ``v = a x h``; each camera keeps its centre, and ``H = f h + hc a``, ``V = f v + vc a``
(one focal length f, the mean of the models' own; ``vc`` common, ``hc`` per camera so that
each rectified image is centred on its own camera's axis, which keeps a toed-in pair's
views on the canvas; the disparity at infinity is then ``hc_l - hc_r``). A point has the same
row in both linear models, so matching runs along rows.

Remaps: for each rectified pixel, its ray through the linear model, a point on it, and that
point projected through the original model (``cv2.remap`` maps). For central models (CAHV,
CAHVOR, a CAHVORE without E, pinholes) the point's range does not matter; a non-central
CAHVORE sees a point through an entrance pupil that moves along O, so the range is taken
where the ray meets the ground plane ``z = ground_z`` of the models' frame (the Mars 2020
rover frame has its origin on the ground under the rover, z down: ``ground_z = 0``), or
``far_m`` for a ray that does not meet it closer.

Pose refinement (written here; no library refines a stereo pose on rectified rows): the
right camera turned by a small rotation about its centre and its centre moved on the sphere of
the baseline's length about the left one (five parameters), least squares
(``scipy.optimize.least_squares``, soft-L1) on the rows' differences of the matches in the
linearized pair, with a weak prior towards the models' pose that holds what the matches cannot
tell (a flat scene leaves some directions free), worth 1e-4 of the matches' weight in each.
The left camera, the intrinsics and the baseline length are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import camera_models as cm
from ..errors import CalibrationError, GeometryError

GROUND_Z = 0.0
FAR_M = 50.0
_CHUNK = 250_000


@dataclass(frozen=True)
class EpipolarPair:
    """The common epipolar CAHV pair of two camera models.

    Attributes:
        left, right: the linear :class:`~lunarviz.calibration.camera_models.CAHV` models.
        R_rect: (3, 3) rotation, models' frame -> rectified frame (rows h, v, a).
        f: the common focal length (px); hc: (left, right) columns of the axis; vc: its row.
        baseline_m: |C_r - C_l| (metres).
    """

    left: cm.CAHV
    right: cm.CAHV
    R_rect: np.ndarray
    f: float
    hc: tuple[float, float]
    vc: float
    baseline_m: float

    def K(self, side: int) -> np.ndarray:
        """(3, 3) camera matrix of one linear model in the rectified frame."""
        return np.array([[self.f, 0.0, self.hc[side]], [0.0, self.f, self.vc], [0.0, 0.0, 1.0]])


def _axis(m: cm.CameraModel) -> np.ndarray:
    return np.asarray(m.R, float)[2] if isinstance(m, cm.Pinhole) else np.asarray(m.A, float)


def _focal(m: cm.CameraModel) -> float:
    if isinstance(m, cm.Pinhole):
        return float(0.5 * (m.K[0][0] + m.K[1][1]))
    return 0.5 * (m.hs + m.vs)


def rect_frame(left: cm.CameraModel, right: cm.CameraModel, a_left=None, a_right=None):
    """(R_rect, baseline_m): the rectified frame's axes (rows h along the baseline, v, a) in
    the models' frame."""
    b = right.center - left.center
    bl = float(np.linalg.norm(b))
    if bl <= 0:
        raise CalibrationError("camera models: the two centres coincide (no baseline)")
    h = b / bl
    a = (_axis(left) if a_left is None else a_left) + (_axis(right) if a_right is None
                                                          else a_right)
    a = a - (a @ h) * h
    if np.linalg.norm(a) < 1e-6:
        raise CalibrationError("camera models: the cameras look along their baseline")
    a /= np.linalg.norm(a)
    return np.stack([h, np.cross(a, h), a]), bl


def linearize(left: cm.CameraModel, right: cm.CameraModel, size: tuple[int, int],
              f: float | None = None) -> EpipolarPair:
    """The common epipolar CAHV pair of ``left`` and ``right`` for (w, h) images (see the
    module docstring). Raises CalibrationError for a degenerate pair."""
    R, bl = rect_frame(left, right)
    h, v, a = R
    f = float(f) if f is not None else float(np.mean([_focal(left), _focal(right)]))
    w, hh = size
    cx, cy = (w - 1) / 2.0, (hh - 1) / 2.0
    q = [R @ _axis(m) for m in (left, right)]  # each camera's axis in the rectified frame
    hc = tuple(float(cx - f * qi[0] / qi[2]) for qi in q)
    vc = float(cy - f * np.mean([qi[1] / qi[2] for qi in q]))
    lin = [cm.CAHV(m.center.copy(), a.copy(), f * h + hci * a, f * v + vc * a, (w, hh),
                   m.frame) for m, hci in zip((left, right), hc)]
    return EpipolarPair(lin[0], lin[1], R, f, hc, vc, bl)


def _depth(m: cm.CameraModel, o: np.ndarray, d: np.ndarray, ground_z: float, far_m: float):
    """Distance along each ray to the point used for it (1 for a central model)."""
    if m.central:
        return np.ones(len(o))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z - o[:, 2]) / d[:, 2]
    return np.where(np.isfinite(t) & (t > 0) & (t < far_m), t, far_m)


def lin_to_original(model: cm.CameraModel, lin: cm.CAHV, xy: np.ndarray,
                    ground_z: float = GROUND_Z, far_m: float = FAR_M) -> np.ndarray:
    """Rectified pixels (n, 2) of ``lin`` -> the original model's pixels (NaN: not imaged)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    o, d = lin.rays(xy)
    # the linear model shares the centre C; a non-central model's pupil moves by
    # millimetres, so the point is placed where the ray meets the scene
    t = _depth(model, o, d, ground_z, far_m)
    return model.project(o + t[:, None] * d)


def original_to_lin(model: cm.CameraModel, lin: cm.CAHV, uv: np.ndarray,
                    ground_z: float = GROUND_Z, far_m: float = FAR_M) -> np.ndarray:
    """Original pixels (n, 2) -> rectified pixels of ``lin`` (NaN: no ray)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    o, d = model.rays(uv)
    t = _depth(model, o, d, ground_z, far_m)
    return lin.project(o + t[:, None] * d)


def remap_maps(model: cm.CameraModel, lin: cm.CAHV, rect_size: tuple[int, int],
               image_size: tuple[int, int], ground_z: float = GROUND_Z,
               far_m: float = FAR_M, step: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps (float32, (h_r, w_r)): rectified pixel -> original pixel; -1 where
    the original model does not image the pixel's ray or the point falls off the image.

    The warp is computed exactly on a grid of every ``step``-th pixel and interpolated between
    by a bicubic spline (``scipy.interpolate.RectBivariateSpline``); where the grid holds a
    pixel the model cannot image, every pixel is computed exactly."""
    from scipy.interpolate import RectBivariateSpline

    wr, hr = rect_size
    w, h = image_size
    gx = np.unique(np.r_[np.arange(0, wr, step), wr - 1]).astype(np.float64)
    gy = np.unique(np.r_[np.arange(0, hr, step), hr - 1]).astype(np.float64)
    X, Y = np.meshgrid(gx, gy)
    coarse = lin_to_original(model, lin, np.column_stack([X.ravel(), Y.ravel()]), ground_z,
                             far_m)
    if step > 1 and len(gx) >= 4 and len(gy) >= 4 and np.all(np.isfinite(coarse)):
        xs, ys = np.arange(wr, dtype=np.float64), np.arange(hr, dtype=np.float64)
        out = [RectBivariateSpline(gy, gx, coarse[:, k].reshape(len(gy), len(gx)))(ys, xs)
               for k in (0, 1)]
        mx, my = out
    else:
        ys, xs = np.mgrid[0:hr, 0:wr]
        xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
        full = np.empty_like(xy)
        for i in range(0, len(xy), _CHUNK):
            full[i:i + _CHUNK] = lin_to_original(model, lin, xy[i:i + _CHUNK], ground_z, far_m)
        mx, my = full[:, 0].reshape(hr, wr), full[:, 1].reshape(hr, wr)
    bad = ~(np.isfinite(mx) & np.isfinite(my))
    bad |= (mx < -1) | (mx > w) | (my < -1) | (my > h)
    mx, my = np.where(bad, -1.0, mx), np.where(bad, -1.0, my)
    return mx.astype(np.float32), my.astype(np.float32)


def vertical_offsets(pair: EpipolarPair, d_left: np.ndarray, d_right: np.ndarray) -> np.ndarray:
    """Row differences (px, left - right) of rays (n, 3) in the linear pair."""
    v, a = pair.R_rect[1], pair.R_rect[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return pair.f * ((d_left @ v) / (d_left @ a) - (d_right @ v) / (d_right @ a))


@dataclass(frozen=True)
class PoseRefinement:
    """What the epipolar check changed in the right camera's pose.

    Attributes:
        right: the right model after the refinement.
        rotation_deg: the right camera's turn about its centre.
        rotation_vec: (3,) that turn as a rotation vector (rad, models' frame).
        baseline_deg: how far the baseline direction turned (its length is kept).
        n: matches used; cost_before, cost_after: robust costs (sum of soft-L1, px^2).
        scale: the right camera's magnification (1: kept).
    """

    right: cm.CameraModel
    rotation_deg: float
    rotation_vec: np.ndarray
    baseline_deg: float
    n: int
    cost_before: float
    cost_after: float
    scale: float = 1.0


def refine_right_pose(left: cm.CameraModel, right: cm.CameraModel, uv_left: np.ndarray,
                      uv_right: np.ndarray, f: float, f_scale_px: float = 0.5,
                      prior: float = 1e-4, scale: bool = False) -> PoseRefinement:
    """The right camera's pose refined from matches (original pixels of each image) on their
    rows in the linearized pair; the left camera, the intrinsics and the baseline length are
    kept (see the module docstring). ``prior``: the pull towards the models' pose, as a
    fraction of the matches' weight. ``scale``: also refine the right camera's magnification
    about its principal point (a sixth parameter: zoom lenses' models are interpolated in
    zoom, and a relative focal-length error leaves row offsets that grow with the row, which
    no pose explains). Raises GeometryError with fewer than 15 matches."""
    from scipy.optimize import least_squares

    uv_left = np.asarray(uv_left, np.float64).reshape(-1, 2)
    uv_right = np.asarray(uv_right, np.float64).reshape(-1, 2)
    _, d1 = left.rays(uv_left)
    _, d2 = right.rays(uv_right)
    ok = np.all(np.isfinite(d1), axis=1) & np.all(np.isfinite(d2), axis=1)
    d1, d2, uv_r = d1[ok], d2[ok], uv_right[ok]
    c = _principal_point(right)
    n = len(d1)
    if n < 15:
        raise GeometryError(f"epipolar check: only {n} matches to refine the pose (need 15)")
    b0 = right.center - left.center
    bl = float(np.linalg.norm(b0))
    u0 = b0 / bl
    e1 = np.cross(u0, _axis(left))
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u0, e1)
    a1, a2 = _axis(left), _axis(right)
    # a direction the matches fix (n residuals moving ~f px per radian) shrinks by 1 / (1 +
    # prior); one they hardly see (less than sqrt(prior) of that) stays at the models' pose
    w = float(prior) ** 0.5 * n ** 0.5 * f

    def pose(p):
        Rw = cv2.Rodrigues(np.asarray(p[:3], float))[0]
        u = cv2.Rodrigues(p[3] * e1 + p[4] * e2)[0] @ u0
        return Rw, u

    def residual(p):
        Rw, u = pose(p)
        a = a1 + Rw @ a2
        a = a - (a @ u) * u
        a /= np.linalg.norm(a)
        v = np.cross(a, u)
        r2 = (right.rays(c + (uv_r - c) / (1.0 + p[5]))[1] if scale else d2) @ Rw.T
        with np.errstate(divide="ignore", invalid="ignore"):
            dy = f * ((d1 @ v) / (d1 @ a) - (r2 @ v) / (r2 @ a))
        return np.concatenate([np.nan_to_num(dy, nan=1e3), w * np.asarray(p)])

    p0 = np.zeros(6 if scale else 5)
    sol = least_squares(residual, p0, loss="soft_l1", f_scale=f_scale_px, x_scale=1e-4,
                        ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=300)
    Rw, u = pose(sol.x)
    c2 = left.center + bl * u
    k = 1.0 + float(sol.x[5]) if scale else 1.0
    new = right.with_pixels(k, (1 - k) * c[0], k, (1 - k) * c[1], size=right.size) \
        if scale else right
    new = new.rotated(Rw)
    new = new.moved(np.eye(3), c2 - new.center)
    cost0 = float(np.sum(_soft_l1(residual(p0)[:n], f_scale_px)))
    cost1 = float(np.sum(_soft_l1(residual(sol.x)[:n], f_scale_px)))
    return PoseRefinement(
        right=new, rotation_deg=float(np.degrees(np.linalg.norm(sol.x[:3]))),
        rotation_vec=np.asarray(sol.x[:3], float).copy(),
        baseline_deg=float(np.degrees(np.arccos(np.clip(u @ u0, -1.0, 1.0)))), n=n,
        cost_before=cost0, cost_after=cost1, scale=k)


def _principal_point(m: cm.CameraModel) -> np.ndarray:
    if isinstance(m, cm.Pinhole):
        return np.array([m.K[0][2], m.K[1][2]], float)
    return np.array([m.hc, m.vc])


def _soft_l1(r, s):
    return 2 * s * s * (np.sqrt(1 + (r / s) ** 2) - 1)


def lk_refine(rect_left: np.ndarray, rect_right: np.ndarray, xy_left: np.ndarray,
              xy_right: np.ndarray, win: int = 21) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel right positions of matches (rectified grey images, uint8), by pyramidal
    Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) from the detector's positions, checked
    forward-backward; returns (right positions (n, 2), ok (n,))."""
    p0 = np.asarray(xy_left, np.float32).reshape(-1, 1, 2)
    p1 = np.asarray(xy_right, np.float32).reshape(-1, 1, 2).copy()
    if len(p0) == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-3)
    q, st, _ = cv2.calcOpticalFlowPyrLK(rect_left, rect_right, p0, p1, winSize=(win, win),
                                        maxLevel=1, criteria=crit,
                                        flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(rect_right, rect_left, q, p0.copy(),
                                            winSize=(win, win), maxLevel=1, criteria=crit,
                                            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    q = q.reshape(-1, 2).astype(np.float64)
    fb = np.linalg.norm(back.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
    moved = np.linalg.norm(q - np.asarray(xy_right, float).reshape(-1, 2), axis=1)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < 0.1) & (moved < 3.0)
    return q, ok


# ------------------------------------------------------------ the rectification it makes

# the epipolar check refines the pose when the matches' vertical offset exceeds these (px)
REFINE_MEDIAN_PX = 0.5
REFINE_P95_PX = 1.0
# ... and also refines the right camera's magnification when a pose alone leaves more than these
TARGET_MEDIAN_PX = 0.2
TARGET_P95_PX = 0.6


@dataclass(frozen=True)
class NativeGeometry:
    """The point maps of a rectification through the cameras' own models.

    Attributes:
        models: (left, right) original models (the right one as refined by the check).
        pair: the :class:`EpipolarPair` they were linearized into.
        ground_z, far_m: where a non-central model's rays are taken to meet the scene.
    """

    models: tuple
    pair: EpipolarPair
    ground_z: float = GROUND_Z
    far_m: float = FAR_M

    def _lin(self, i: int) -> cm.CAHV:
        return self.pair.left if i == 0 else self.pair.right

    def to_rectified(self, uv: np.ndarray, i: int) -> np.ndarray:
        """Original pixels (n, 2) of camera i (0 left, 1 right) -> rectified pixels."""
        return original_to_lin(self.models[i], self._lin(i), uv, self.ground_z, self.far_m)

    def to_original(self, xy: np.ndarray, i: int) -> np.ndarray:
        """Rectified pixels (n, 2) of camera i -> original pixels."""
        return lin_to_original(self.models[i], self._lin(i), xy, self.ground_z, self.far_m)


@dataclass(frozen=True)
class EpipolarCheck:
    """The vertical offset of feature matches after rectification (px, rectified, left row
    minus right row), before and after the pose refinement.

    Attributes:
        n: matches measured.
        median_px, p95_px, signed_median_px: |dy| median and 95th percentile, and the median
            of dy, with the models' pose.
        refined: whether the pose was refined (offset above the thresholds, or asked).
        after_median_px, after_p95_px, after_signed_median_px: the same after the refinement
            (equal to the first when it did not run).
        rotation_deg, baseline_deg: the refinement's turn of the right camera and of the
            baseline direction (0 when it did not run).
        rotation_vec: (3,) that turn as a rotation vector (rad, the models' frame).
        right_scale: the right camera's magnification after the refinement (1: kept; changed
            only when a pose alone leaves more than ``TARGET_MEDIAN_PX`` / ``TARGET_P95_PX``).
        disparity_px: (1st, 99th) percentile of the matches' disparities ``x_l - x_r`` in the
            final rectified pair: where the scene lies in the rig's range
            (:attr:`lunarviz.stereo.rectification.Rectification.disparity_bounds`).
    """

    n: int
    median_px: float
    p95_px: float
    signed_median_px: float
    refined: bool
    after_median_px: float
    after_p95_px: float
    after_signed_median_px: float
    rotation_deg: float = 0.0
    baseline_deg: float = 0.0
    rotation_vec: tuple = (0.0, 0.0, 0.0)
    right_scale: float = 1.0
    disparity_px: tuple = ()

    def as_dict(self) -> dict:
        """Plain numbers for report.json."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _offsets(dy: np.ndarray) -> tuple[float, float, float]:
    a = np.abs(dy)
    return float(np.median(a)), float(np.percentile(a, 95)), float(np.median(dy))


def _disparities(xl: np.ndarray, xr: np.ndarray) -> tuple[float, float]:
    lo, hi = np.percentile(xl[:, 0] - xr[:, 0], [1.0, 99.0])
    return float(lo), float(hi)


def build(rig, models=None, ground_z: float = GROUND_Z, far_m: float = FAR_M):
    """A :class:`~lunarviz.stereo.rectification.Rectification` of a rig holding native models
    (``models`` overrides them, e.g. with a refined right camera): the linearized pair, the
    remaps, and P1, P2, Q, R1 in lunarviz's left-camera frame (``rig.R_left``)."""
    from .rectification import Rectification

    left, right = models or rig.models
    size = tuple(int(v) for v in rig.image_size)
    pair = linearize(left, right, size)
    maps = (*remap_maps(left, pair.left, size, size, ground_z, far_m),
            *remap_maps(right, pair.right, size, size, ground_z, far_m))
    b_mm = 1000.0 * pair.baseline_m
    R1 = pair.R_rect @ np.asarray(rig.R_left, float).T  # left-camera frame -> rectified frame
    K1r, K2r = pair.K(0), pair.K(1)
    P1 = K1r @ np.hstack([R1, np.zeros((3, 1))])
    P2 = K2r @ np.hstack([R1, np.array([[-b_mm], [0.0], [0.0]])])
    d_inf = pair.hc[0] - pair.hc[1]
    Q = np.array([[1.0, 0, 0, -pair.hc[0]], [0, 1.0, 0, -pair.vc], [0, 0, 0, pair.f],
                  [0, 0, 1.0 / b_mm, -d_inf / b_mm]])
    # the fundamental matrix of the OpenCV approximation (the models have none)
    tx = np.array([[0, -rig.T[2], rig.T[1]], [rig.T[2], 0, -rig.T[0]], [-rig.T[1], rig.T[0], 0]])
    F = np.linalg.inv(rig.K2).T @ tx @ rig.R @ np.linalg.inv(rig.K1)
    kinds = f"{left.kind}/{right.kind}"
    note = ("" if left.central and right.central else
            f"; a non-central model's rays meet the scene at the ground z = {ground_z:g} m of "
            f"its frame (or {far_m:g} m)")
    return Rectification(
        mode="calibrated", metric=True,
        assumptions=(f"calibrated through the cameras' own models ({kinds}, linearized into "
                     f"one epipolar CAHV pair, f {pair.f:.1f} px); baseline {b_mm:.3f} mm"
                     + note),
        image_size=size, rect_size=size, K1=rig.K1, D1=rig.D1, K2=rig.K2, D2=rig.D2,
        M1=K1r @ R1, M2=K2r @ R1, P1=P1, P2=P2, Q=Q, R1=R1, F=F / np.linalg.norm(F),
        baseline_mm=b_mm, stats={"native": kinds, "d_inf_px": float(d_inf)}, maps=maps,
        native=NativeGeometry((left, right), pair, ground_z, far_m))


def _stretched(image: np.ndarray) -> np.ndarray:
    """Grey uint8 of any image, its 0.5-99.5 % range stretched to 0-255 (a rover frame often
    holds a few bright pixels and little contrast besides)."""
    g = np.asarray(image)
    if g.ndim == 3:
        g = cv2.cvtColor(g[..., :3], cv2.COLOR_BGR2GRAY)
    g = g.astype(np.float32)
    lo, hi = np.percentile(g[::4, ::4], [0.5, 99.5])
    return np.clip((g - lo) * (255.0 / max(hi - lo, 1e-6)), 0, 255).astype(np.uint8)


def measure(rect, left: np.ndarray, right: np.ndarray, rng=0, max_features: int = 4000):
    """Feature matches of a rectified pair, sub-pixel: SIFT on the rectified grey images
    (:func:`lunarviz.stereo.features.match_pair`, RANSAC on F), then Lucas-Kanade
    (:func:`lk_refine`). Returns (left, right) rectified positions (n, 2) of the kept ones."""
    from .features import FeatureConfig, match_pair

    rl, rr = rect.rectify_pair(_stretched(left), _stretched(right))
    vl, vr = rect.valid_mask("left"), rect.valid_mask("right")
    cv2.setRNGSeed(int(np.random.default_rng(rng).integers(0, 2**31 - 1)))
    pm = match_pair(rl, rr, cv2.erode(vl.astype(np.uint8), np.ones((25, 25))) > 0,
                    cv2.erode(vr.astype(np.uint8), np.ones((25, 25))) > 0,
                    FeatureConfig(max_features=max_features, ransac_px=2.0), rng)
    xl, xr = pm.xy_left[pm.inliers], pm.xy_right[pm.inliers]
    q, ok = lk_refine(rl, rr, xl, xr)
    return xl[ok], q[ok]


def rectify_native(left: np.ndarray, right: np.ndarray, rig, refine: str = "auto",
                   rng=0, ground_z: float = GROUND_Z, far_m: float = FAR_M):
    """Rectify a pair through the rig's own models, with the epipolar check.

    Args:
        left, right: the original images (grey or colour, any depth).
        rig: a :class:`~lunarviz.calibration.rig.StereoRig` holding models (``rig.native``).
        refine: ``"auto"`` (refine the pose when the matches' vertical offset exceeds
            ``REFINE_MEDIAN_PX`` median or ``REFINE_P95_PX`` p95), ``"always"``, ``"never"``
            (measure only) or ``"off"`` (no check at all).
        rng: seed of the feature matching.
        ground_z, far_m: see the module docstring (non-central models only).

    Returns:
        the :class:`~lunarviz.stereo.rectification.Rectification`, its ``epipolar`` the
        :class:`EpipolarCheck` (None with ``refine="off"``).

    Raises:
        GeometryError: too few matches to measure (with ``refine="always"``).
    """
    from dataclasses import replace

    if refine not in ("auto", "always", "never", "off"):
        raise ValueError(f"refine {refine!r}: expected auto, always, never or off")
    rect = build(rig, None, ground_z, far_m)
    if refine == "off":
        return rect
    xl, xr = measure(rect, left, right, rng)
    if len(xl) < 15:
        if refine == "always":
            raise GeometryError(f"epipolar check: only {len(xl)} feature matches after "
                                f"rectification (need 15)")
        stats = dict(rect.stats, epipolar_matches=int(len(xl)))
        return replace(rect, stats=stats)
    med, p95, sgn = _offsets(xl[:, 1] - xr[:, 1])
    do = refine == "always" or (refine == "auto" and (med > REFINE_MEDIAN_PX
                                                       or p95 > REFINE_P95_PX))
    if not do:
        check = EpipolarCheck(len(xl), med, p95, sgn, False, med, p95, sgn,
                              disparity_px=_disparities(xl, xr))
        return replace(rect, epipolar=check, stats=dict(rect.stats, epipolar=check.as_dict()))
    nat = rect.native
    uv_l, uv_r = nat.to_original(xl, 0), nat.to_original(xr, 1)

    def attempt(scale):
        pr = refine_right_pose(nat.models[0], nat.models[1], uv_l, uv_r, nat.pair.f,
                               scale=scale)
        new = build(rig, (nat.models[0], pr.right), ground_z, far_m)
        # the same features, through the refined geometry
        yl = new.native.to_rectified(uv_l, 0)
        yr = new.native.to_rectified(uv_r, 1)
        ok = np.all(np.isfinite(yl), axis=1) & np.all(np.isfinite(yr), axis=1)
        return pr, new, _offsets(yl[ok, 1] - yr[ok, 1]), _disparities(yl[ok], yr[ok])

    pr, new, (med2, p952, sgn2), disp = attempt(False)
    if med2 > TARGET_MEDIAN_PX or p952 > TARGET_P95_PX:  # a pose alone does not do
        alt = attempt(True)
        if alt[2][1] < 0.8 * p952:
            pr, new, (med2, p952, sgn2), disp = alt
    check = EpipolarCheck(len(xl), med, p95, sgn, True, med2, p952, sgn2, pr.rotation_deg,
                          pr.baseline_deg, tuple(float(v) for v in pr.rotation_vec), pr.scale,
                          disp)
    kept = ("its length and the intrinsics kept" if pr.scale == 1.0 else
            f"its length kept, the right magnification x {pr.scale:.6f}")
    assumptions = new.assumptions + (
        f"; right camera's pose refined from {pr.n} feature matches (turned "
        f"{pr.rotation_deg:.4f} deg, baseline direction {pr.baseline_deg:.4f} deg; {kept}): "
        f"vertical offset median {med:.2f} -> {med2:.2f} px, p95 {p95:.2f} -> {p952:.2f} px")
    return replace(new, assumptions=assumptions, epipolar=check,
                   stats=dict(new.stats, epipolar=check.as_dict()))


__all__ = ["EpipolarCheck", "EpipolarPair", "FAR_M", "GROUND_Z", "NativeGeometry",
           "PoseRefinement", "REFINE_MEDIAN_PX", "REFINE_P95_PX", "build", "lin_to_original",
           "linearize", "lk_refine", "measure", "original_to_lin", "rect_frame",
           "rectify_native", "refine_right_pose", "remap_maps", "vertical_offsets"]
