"""Camera models: OpenCV's pinhole with distortion, and JPL's CAHV, CAHVOR and CAHVORE.

Every model has the same two operations:

* ``project(points (n, 3)) -> (n, 2)`` pixels (NaN where a point cannot be imaged: behind
  the camera, or past the model's field of view);
* ``rays(px (n, 2)) -> (origins (n, 3), dirs (n, 3))``: the ray of each pixel, unit
  directions (NaN where the model has no ray for the pixel).

and ``moved(R, t)``: the same camera in another frame (``p_new = R p + t``). Points and
centres are in the model's frame (the rover frame for a rover's model, metres); pixels are the
model's, (0, 0) the centre of the image's first pixel.

The formulas (written here: OpenCV has the pinhole model only, and no maintained Python
library for JPL's models was available):

CAHV (Yakimovsky & Cunningham 1978): a point P images at ``x = (P-C).H / (P-C).A``,
``y = (P-C).V / (P-C).A``; the ray of pixel (x, y) is ``(V - yA) x (H - xA)`` from C.

CAHVOR (Gennery 2001, "Least-squares camera calibration including lens distortion and
automatic editing of calibration points"): with ``zeta = (P-C).O``, ``lambda = P - C - zeta O``
and ``tau = |lambda|^2 / zeta^2``, the radial distortion moves P to
``P' = P + mu lambda``, ``mu = r0 + r1 tau + r2 tau^2``, which is then imaged by CAHV. The
inverse solves ``chi' = chi (1 + r0 + r1 chi^2 + r2 chi^4)`` for chi (Newton), where chi is
the tangent of the ray's angle to O and chi' that of the CAHV ray.

CAHVORE (Gennery 2006, "Generalized camera calibration including fish-eye lenses", IJCV): the
entrance pupil moves along O with the ray's angle theta to O,
``C' = C + s(theta) O``, ``s = (theta / sin theta - 1)(e0 + e1 theta^2 + e2 theta^4)``; the
angle is mapped to ``chi = tan(L theta) / L`` (L > 0), ``sin(L theta) / L`` (L < 0) or
``theta`` (L = 0), L the linearity (1 perspective, 0 fisheye, or the label's parameter for the
general type); then the radial terms as in CAHVOR, and CAHV. Projecting a point solves for
theta with Newton's method on ``zeta sin theta - lambda cos theta - (theta - sin theta)
(e0 + e1 theta^2 + e2 theta^4) = 0`` (the point lies on the ray from C'). A CAHVORE is not
central: its rays start at different points along O.

Pinhole: OpenCV's model (K, distortion D as for ``cv2.projectPoints``, pose R world ->
camera and centre C), through ``cv2.projectPoints`` and ``cv2.undistortPoints``.

Labels: :func:`from_label` takes a PDS label's ``GEOMETRIC_CAMERA_MODEL`` group as a dict
(pvl/pdr-style keys); :func:`label_group` reads that group from a label's text.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np

from ..errors import CalibrationError

TYPES = ("PINHOLE", "CAHV", "CAHVOR", "CAHVORE")
# CAHVORE linearity types (MODEL_COMPONENT_8): 1 perspective, 2 fisheye, 3 general (the
# linearity is MODEL_COMPONENT_9).
LINEARITY_TYPES = {1: "perspective", 2: "fisheye", 3: "general"}
_EPS = 1e-15
_NEWTON = 60


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _pts(points, name="points") -> np.ndarray:
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        p = p.reshape(-1, 3)
    return p


def _px(px) -> np.ndarray:
    return np.asarray(px, np.float64).reshape(-1, 2)


def _vec3(name: str, v, where: str) -> np.ndarray:
    try:
        a = np.asarray(v, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {name} is not numeric ({v!r})") from None
    if a.size != 3:
        raise CalibrationError(f"{where}: {name} has {a.size} values, expected 3")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{where}: {name} contains NaN or infinity")
    return a


class CameraModel:
    """What every camera model offers (see the module docstring)."""

    kind = ""
    central = True
    size: tuple[int, int] | None = None
    frame: str | None = None

    def project(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def rays(self, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def moved(self, R: np.ndarray, t: np.ndarray) -> CameraModel:  # pragma: no cover
        raise NotImplementedError

    def as_dict(self) -> dict:  # pragma: no cover - interface
        raise NotImplementedError

    def with_pixels(self, sx: float, ox: float, sy: float | None = None,
                    oy: float | None = None, size=None) -> CameraModel:  # pragma: no cover
        """The same camera for another pixel grid, ``x' = sx x + ox``, ``y' = sy y + oy``
        (a crop: s = 1, o = -first pixel; a block average by k: s = 1/k,
        o = (1/k - 1)/2)."""
        raise NotImplementedError

    @property
    def center(self) -> np.ndarray:
        """(3,) the camera centre (for a CAHVORE: C, the entrance pupil on the axis)."""
        return np.asarray(self.C, np.float64)  # type: ignore[attr-defined]

    def rotated(self, dR: np.ndarray) -> CameraModel:
        """The camera turned by the rotation ``dR`` (model frame) about its own centre."""
        c = self.center
        return self.moved(dR, c - dR @ c)


# ------------------------------------------------------------------------------ pinhole


@dataclass(frozen=True, eq=False)
class Pinhole(CameraModel):
    """OpenCV's pinhole camera with distortion.

    Attributes:
        K: (3, 3) camera matrix; D: distortion (OpenCV's order, 0-14 values).
        R: (3, 3) rotation, model frame -> camera frame (x right, y down, z forward).
        C: (3,) the camera centre in the model frame.
        size: (w, h) of the image, or None; frame: the model frame's name, or None.
    """

    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    C: np.ndarray
    size: tuple[int, int] | None = None
    frame: str | None = None
    kind = "PINHOLE"

    def project(self, points: np.ndarray) -> np.ndarray:
        import cv2

        p = _pts(points)
        if len(p) == 0:
            return np.zeros((0, 2))
        X = (p - self.C) @ np.asarray(self.R, np.float64).T
        uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  np.asarray(self.K, np.float64),
                                  np.asarray(self.D, np.float64).reshape(-1))
        uv = uv.reshape(-1, 2)
        uv[X[:, 2] <= 0] = np.nan
        return uv

    def rays(self, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        q = _px(px)
        if len(q) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
        xn = cv2.undistortPoints(q.reshape(-1, 1, 2), np.asarray(self.K, np.float64),
                                 np.asarray(self.D, np.float64).reshape(-1),
                                 criteria=crit).reshape(-1, 2)
        d = np.column_stack([xn, np.ones(len(xn))]) @ np.asarray(self.R, np.float64)
        return np.broadcast_to(self.C, d.shape).copy(), _unit(d)

    def moved(self, R: np.ndarray, t: np.ndarray) -> Pinhole:
        R = np.asarray(R, np.float64)
        return Pinhole(self.K, self.D, np.asarray(self.R, np.float64) @ R.T,
                       R @ self.C + np.asarray(t, np.float64), self.size, self.frame)

    def with_pixels(self, sx, ox, sy=None, oy=None, size=None) -> Pinhole:
        sy, oy = (sx, ox) if sy is None else (sy, oy)
        S = np.array([[sx, 0.0, ox], [0.0, sy, oy], [0.0, 0.0, 1.0]])
        if np.any(np.asarray(self.D) != 0) and sx != sy:
            raise CalibrationError("a pinhole with distortion cannot be rescaled anisotropically")
        return Pinhole(S @ np.asarray(self.K, np.float64), self.D, self.R, self.C, size,
                       self.frame)

    def as_dict(self) -> dict:
        return {"type": self.kind, "K": np.asarray(self.K).tolist(),
                "D": np.asarray(self.D).reshape(-1).tolist(), "R": np.asarray(self.R).tolist(),
                "C": np.asarray(self.C).tolist(), "frame": self.frame}


# --------------------------------------------------------------------------------- CAHV


@dataclass(frozen=True, eq=False)
class CAHV(CameraModel):
    """A CAHV model: centre C (model frame), unit axis A, H and V (pixels)."""

    C: np.ndarray
    A: np.ndarray
    H: np.ndarray
    V: np.ndarray
    size: tuple[int, int] | None = None
    frame: str | None = None
    kind = "CAHV"

    # the internal parameters of the CAHV part (Yakimovsky & Cunningham)
    @property
    def hc(self) -> float:
        """Column of the axis A in the image (px)."""
        return float(self.A @ self.H)

    @property
    def vc(self) -> float:
        """Row of the axis A in the image (px)."""
        return float(self.A @ self.V)

    @property
    def hs(self) -> float:
        """Horizontal focal length |A x H| (px)."""
        return float(np.linalg.norm(np.cross(self.A, self.H)))

    @property
    def vs(self) -> float:
        """Vertical focal length |A x V| (px)."""
        return float(np.linalg.norm(np.cross(self.A, self.V)))

    def _cahv_project(self, d: np.ndarray) -> np.ndarray:
        za = d @ self.A
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.column_stack([(d @ self.H) / za, (d @ self.V) / za])
        out[~(za > 0)] = np.nan
        return out

    def _cahv_rays(self, px: np.ndarray) -> np.ndarray:
        x, y = px[:, :1], px[:, 1:]
        w = np.cross(self.V - y * self.A, self.H - x * self.A)
        w = w * np.where(w @ self.A < 0, -1.0, 1.0)[:, None]
        return _unit(w)

    def project(self, points: np.ndarray) -> np.ndarray:
        return self._cahv_project(_pts(points) - self.C)

    def rays(self, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self._cahv_rays(_px(px))
        return np.broadcast_to(self.C, d.shape).copy(), d

    def _moved_vectors(self, R, t) -> dict:
        R = np.asarray(R, np.float64)
        return dict(C=R @ self.C + np.asarray(t, np.float64), A=R @ self.A, H=R @ self.H,
                    V=R @ self.V)

    def moved(self, R: np.ndarray, t: np.ndarray) -> CAHV:
        return CAHV(**self._moved_vectors(R, t), size=self.size, frame=self.frame)

    def with_pixels(self, sx, ox, sy=None, oy=None, size=None) -> CAHV:
        # x' = sx (P-C).H / (P-C).A + ox = (P-C).(sx H + ox A) / (P-C).A: only the final CAHV
        # stage sees pixels (the distortion of CAHVOR / CAHVORE acts on the rays)
        sy, oy = (sx, ox) if sy is None else (sy, oy)
        return replace(self, H=sx * self.H + ox * self.A, V=sy * self.V + oy * self.A,
                       size=None if size is None else (int(size[0]), int(size[1])))

    def as_dict(self) -> dict:
        return {"type": self.kind, **{k: np.asarray(getattr(self, k)).tolist()
                                      for k in ("C", "A", "H", "V")}, "frame": self.frame}

    def pinhole(self) -> tuple[np.ndarray, np.ndarray, float]:
        """K (3, 3, no skew), R (model frame -> camera frame: x along the image rows, y down
        the columns, z = A) and the skew (px) of the CAHV part: exactly the CAHV projection
        when the skew is 0 (``x = fx X/Z + skew Y/Z + cx``)."""
        a = self.A
        Hp, Vp = self.H - self.hc * a, self.V - self.vc * a
        fy = float(np.linalg.norm(Vp))
        if fy <= 0:
            raise CalibrationError(f"{self.kind} model: V is parallel to A (no focal length)")
        e2 = Vp / fy
        e1 = np.cross(e2, a)
        fx, skew = float(Hp @ e1), float(Hp @ e2)
        if fx <= 0:
            raise CalibrationError(f"{self.kind} model: non-positive focal length fx {fx:g} "
                                   f"(H points left of V x A: mirrored axes)")
        K = np.array([[fx, 0.0, self.hc], [0.0, fy, self.vc], [0.0, 0.0, 1.0]])
        return K, np.stack([e1, e2, a]), skew


def _solve_radial(chip: np.ndarray, r: np.ndarray) -> np.ndarray:
    """chi with ``chi (1 + r0 + r1 chi^2 + r2 chi^4) = chip`` (Newton from chip); NaN where
    it does not converge."""
    r0, r1, r2 = (float(v) for v in r)
    chi = chip / (1.0 + r0)
    for _ in range(_NEWTON):
        c2 = chi * chi
        g = chi * (1.0 + r0 + c2 * (r1 + r2 * c2)) - chip
        dg = 1.0 + r0 + c2 * (3.0 * r1 + 5.0 * r2 * c2)
        step = g / dg
        chi = chi - step
        if np.all(np.abs(step[np.isfinite(step)]) < 1e-15):
            break
    c2 = chi * chi
    bad = ~(np.abs(chi * (1.0 + r0 + c2 * (r1 + r2 * c2)) - chip) < 1e-9 * (1 + np.abs(chip)))
    bad |= ~(1.0 + r0 + c2 * (3.0 * r1 + 5.0 * r2 * c2) > 0) | (chi < 0)
    return np.where(bad, np.nan, chi)


# ------------------------------------------------------------------------------- CAHVOR


@dataclass(frozen=True, eq=False)
class CAHVOR(CAHV):
    """A CAHVOR model: CAHV plus the unit optical axis O and the radial terms R (r0, r1, r2)."""

    O: np.ndarray = None  # noqa: E741 (the model's name)
    R: np.ndarray = None
    kind = "CAHVOR"

    def project(self, points: np.ndarray) -> np.ndarray:
        d = _pts(points) - self.C
        zeta = d @ self.O
        lam = d - zeta[:, None] * self.O
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.sum(lam * lam, axis=1) / (zeta * zeta)
        mu = self.R[0] + self.R[1] * tau + self.R[2] * tau * tau
        out = self._cahv_project(d + mu[:, None] * lam)
        out[~(zeta > 0)] = np.nan
        return out

    def rays(self, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = self._cahv_rays(_px(px))
        omega = w @ self.O
        with np.errstate(divide="ignore", invalid="ignore"):
            lamv = w / omega[:, None] - self.O  # chi' times the unit radial direction
        chip = np.linalg.norm(lamv, axis=1)
        chi = _solve_radial(chip, self.R)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(chip[:, None] > 0, lamv / chip[:, None], 0.0)
        d = self.O[None, :] + chi[:, None] * u
        d[~(omega > 0)] = np.nan
        return np.broadcast_to(self.C, d.shape).copy(), _unit(d)

    def moved(self, R: np.ndarray, t: np.ndarray) -> CAHVOR:
        return CAHVOR(**self._moved_vectors(R, t), size=self.size, frame=self.frame,
                      O=np.asarray(R, np.float64) @ self.O, R=self.R)

    def as_dict(self) -> dict:
        d = super().as_dict()
        d.update(O=np.asarray(self.O).tolist(), R=np.asarray(self.R).tolist())
        return d


# ------------------------------------------------------------------------------ CAHVORE


@dataclass(frozen=True, eq=False)
class CAHVORE(CAHVOR):
    """A CAHVORE model: CAHVOR plus the entrance-pupil terms E (e0, e1, e2) and the
    linearity type ``mtype`` (1 perspective, 2 fisheye, 3 general with linearity ``mparm``)."""

    E: np.ndarray = None
    mtype: int = 1
    mparm: float = 0.0
    kind = "CAHVORE"

    @property
    def central(self) -> bool:  # type: ignore[override]
        return not np.any(np.asarray(self.E) != 0)

    @property
    def linearity(self) -> float:
        """L: 1 (perspective), 0 (fisheye) or the general type's parameter."""
        return {1: 1.0, 2: 0.0}.get(int(self.mtype), float(self.mparm))

    def _chi(self, theta):
        L = self.linearity
        if L > _EPS:
            return np.tan(L * theta) / L
        if L < -_EPS:
            return np.sin(L * theta) / L
        return theta

    def _theta(self, chi):
        L = self.linearity
        with np.errstate(invalid="ignore"):
            if L > _EPS:
                return np.arctan(L * chi) / L
            if L < -_EPS:
                return np.arcsin(L * chi) / L  # NaN past the field of view |L chi| > 1
        return chi

    def shift(self, theta: np.ndarray) -> np.ndarray:
        """s(theta): how far the entrance pupil lies along O from C for a ray at theta."""
        e0, e1, e2 = (float(v) for v in self.E)
        t2 = theta * theta
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.abs(theta) > 1e-6, theta / np.sin(theta), 1.0 + t2 / 6.0)
        return (ratio - 1.0) * (e0 + e1 * t2 + e2 * t2 * t2)

    def project(self, points: np.ndarray) -> np.ndarray:
        d = _pts(points) - self.C
        zeta = d @ self.O
        lamv = d - zeta[:, None] * self.O
        lam = np.linalg.norm(lamv, axis=1)
        e0, e1, e2 = (float(v) for v in self.E)
        theta = np.arctan2(lam, zeta)
        for _ in range(_NEWTON):  # the point on the ray from C + s(theta) O
            st, ct = np.sin(theta), np.cos(theta)
            t2 = theta * theta
            ee = e0 + e1 * t2 + e2 * t2 * t2
            g = zeta * st - lam * ct - (theta - st) * ee
            dg = (zeta * ct + lam * st - (1.0 - ct) * ee
                  - (theta - st) * (2.0 * e1 * theta + 4.0 * e2 * theta * t2))
            with np.errstate(divide="ignore", invalid="ignore"):
                step = g / dg
            theta = theta - step
            if np.all(np.abs(step[np.isfinite(step)]) < 1e-15):
                break
        chi = self._chi(theta)
        chip = chi * (1.0 + self.R[0] + self.R[1] * chi ** 2 + self.R[2] * chi ** 4)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(lam[:, None] > 0, lamv / lam[:, None], 0.0)
        out = self._cahv_project(self.O[None, :] + chip[:, None] * u)
        bad = ~np.isfinite(theta) | (theta < 0) | (np.abs(self.linearity) * theta >= np.pi / 2)
        out[bad] = np.nan
        return out

    def rays(self, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = self._cahv_rays(_px(px))
        omega = w @ self.O
        with np.errstate(divide="ignore", invalid="ignore"):
            lamv = w / omega[:, None] - self.O
        chip = np.linalg.norm(lamv, axis=1)
        chi = _solve_radial(chip, self.R)
        theta = self._theta(chi)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(chip[:, None] > 0, lamv / chip[:, None], 0.0)
        d = np.cos(theta)[:, None] * self.O + np.sin(theta)[:, None] * u
        origin = self.C + self.shift(theta)[:, None] * self.O
        d[~(omega > 0)] = np.nan
        return origin, _unit(d)

    def moved(self, R: np.ndarray, t: np.ndarray) -> CAHVORE:
        return CAHVORE(**self._moved_vectors(R, t), size=self.size, frame=self.frame,
                       O=np.asarray(R, np.float64) @ self.O, R=self.R, E=self.E,
                       mtype=self.mtype, mparm=self.mparm)

    def as_dict(self) -> dict:
        d = super().as_dict()
        d.update(E=np.asarray(self.E).tolist(), mtype=int(self.mtype), mparm=float(self.mparm))
        return d


# --------------------------------------------------------------------- building models


def make_model(kind: str, vectors: dict, size=None, frame: str | None = None,
               where: str = "camera model") -> CameraModel:
    """A model of ``kind`` from its parts (``C A H V [O R [E mtype mparm]]`` or
    ``K D R C``), validated; raises CalibrationError naming ``where``."""
    kind = str(kind).upper()
    if kind not in TYPES:
        raise CalibrationError(f"{where}: camera model type {kind} is not supported "
                               f"({', '.join(TYPES[1:])}, or PINHOLE)")
    if size is not None:
        size = (int(size[0]), int(size[1]))

    def need(k):
        if k not in vectors or vectors[k] is None:
            raise CalibrationError(f"{where}: {kind} model without {k}")
        return vectors[k]

    if kind == "PINHOLE":
        K = np.asarray(need("K"), np.float64).reshape(3, 3)
        R = np.asarray(need("R"), np.float64).reshape(3, 3)
        D = np.asarray(vectors.get("D", np.zeros(5)), np.float64).reshape(-1)
        return Pinhole(K, D, R, _vec3("C", need("C"), where), size, frame)
    C, A, H, V = (_vec3(k, need(k), where) for k in "CAHV")
    nA = float(np.linalg.norm(A))
    if abs(nA - 1.0) > 1e-3:
        raise CalibrationError(f"{where}: the model's A is not a unit vector (|A| = {nA:g})")
    A = A / nA
    if np.linalg.norm(np.cross(A, H)) <= 0 or np.linalg.norm(np.cross(A, V)) <= 0:
        raise CalibrationError(f"{where}: H or V is parallel to A (no focal length)")
    if kind == "CAHV":
        return CAHV(C, A, H, V, size, frame)
    O = _vec3("O", need("O"), where)  # noqa: E741
    if np.linalg.norm(O) <= 0:
        raise CalibrationError(f"{where}: the model's O is zero")
    O = O / np.linalg.norm(O)  # noqa: E741
    Rr = _vec3("R", need("R"), where)
    if kind == "CAHVOR":
        return CAHVOR(C, A, H, V, size, frame, O=O, R=Rr)
    E = _vec3("E", need("E"), where)
    try:
        mtype = float(vectors.get("mtype", 1))
        mparm = float(vectors.get("mparm", 0.0))
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: CAHVORE linearity type/parameter "
                               f"{vectors.get('mtype')!r}/{vectors.get('mparm')!r} are not "
                               f"numbers") from None
    if mtype != round(mtype) or int(mtype) not in LINEARITY_TYPES:
        raise CalibrationError(f"{where}: CAHVORE linearity type {mtype:g} is not 1 "
                               f"(perspective), 2 (fisheye) or 3 (general)")
    if not math.isfinite(mparm):
        raise CalibrationError(f"{where}: CAHVORE linearity parameter is not finite")
    return CAHVORE(C, A, H, V, size, frame, O=O, R=Rr, E=E, mtype=int(mtype), mparm=mparm)


def from_dict(d: dict, where: str = "camera model") -> CameraModel:
    """Inverse of ``model.as_dict()`` (plus an optional ``size``)."""
    if not isinstance(d, dict) or "type" not in d:
        raise CalibrationError(f"{where}: a camera model needs a 'type'")
    return make_model(d["type"], d, d.get("size"), d.get("frame"), where)


def _label_value(v):
    """A pvl/pdr value (a number, a tuple of numbers, a Quantity with .value, a string) as
    plain Python numbers where possible."""
    if hasattr(v, "value") and not isinstance(v, (str, bytes)):
        v = v.value
    if isinstance(v, (list, tuple)):
        return [_label_value(x) for x in v]
    if isinstance(v, str):
        s = v.strip().strip('"').strip("'")
        try:
            return float(s)
        except ValueError:
            return s
    return v


def from_label(group: dict, size: tuple[int, int] | None = None,
               where: str = "GEOMETRIC_CAMERA_MODEL") -> CameraModel:
    """The camera model of a PDS label's ``GEOMETRIC_CAMERA_MODEL`` group.

    Args:
        group: the group as a dict with pvl-style keys: ``MODEL_TYPE``, ``MODEL_COMPONENT_1``
            .. ``_9``, optionally ``MODEL_COMPONENT_ID`` (which component is which: C, A, H, V,
            O, R, E), ``REFERENCE_COORD_SYSTEM_NAME`` and ``_INDEX`` (the frame).
        size: (w, h) of the image the label describes, if known.
        where: named in errors (e.g. the product's path).

    Raises:
        CalibrationError: a missing or malformed component, an unknown type or linearity type.
    """
    g = {str(k).upper(): _label_value(v) for k, v in dict(group).items()}
    kind = str(g.get("MODEL_TYPE", "")).upper()
    if not kind:
        raise CalibrationError(f"{where}: no MODEL_TYPE in the camera model group")
    if kind not in TYPES[1:]:
        raise CalibrationError(f"{where}: camera model type {kind} is not supported "
                               f"({', '.join(TYPES[1:])})")
    n = {"CAHV": 4, "CAHVOR": 6, "CAHVORE": 7}[kind]
    ids = g.get("MODEL_COMPONENT_ID")
    names = ([str(x).upper() for x in ids] if isinstance(ids, list) and len(ids) >= n
             else list("CAHVORE"[:n]))
    parts = {}
    for i, name in enumerate(names[:n], start=1):
        key = f"MODEL_COMPONENT_{i}"
        if key not in g:
            raise CalibrationError(f"{where}: {kind} model without {key} ({name})")
        parts[name] = g[key]
    if kind == "CAHVORE":
        parts["mtype"] = g.get("MODEL_COMPONENT_8", 1)
        parts["mparm"] = g.get("MODEL_COMPONENT_9", 0.0)
    frame = g.get("REFERENCE_COORD_SYSTEM_NAME")
    if frame is not None:
        idx = g.get("REFERENCE_COORD_SYSTEM_INDEX")
        if isinstance(idx, list):
            idx = ",".join(str(int(x)) if float(x).is_integer() else str(x) for x in idx)
            frame = f"{frame} ({idx})"
        elif idx is not None:
            frame = f"{frame} ({idx})"
    return make_model(kind, parts, size, None if frame is None else str(frame), where)


def label_group(text: str, name: str = "GEOMETRIC_CAMERA_MODEL") -> dict | None:
    """The ``GROUP = name`` of a PDS3 label's text as a dict (values: numbers, tuples of
    numbers, strings), or None when the label has no such group. A plain-text reader for the
    simple ``KEY = value`` lines of a label; full labels are read by pdr."""
    m = re.search(rf"GROUP\s*=\s*{name}\b(.*?)END_GROUP\s*=\s*{name}\b", text, re.S)
    if m is None:
        return None
    out: dict = {}
    for km in re.finditer(r"^\s*([A-Z_0-9]+)\s*=\s*(\([^)]*\)|\"[^\"]*\"|[^\r\n]*)", m.group(1),
                          re.M):
        key, raw = km.group(1), km.group(2).strip()
        if raw.startswith("("):
            items = [x.strip().strip('"') for x in raw[1:-1].replace("\n", " ").split(",")]
            out[key] = [_label_value(x) for x in items if x]
        else:
            raw = re.sub(r"\s*<[^>]*>\s*$", "", raw)  # a unit: 2.0 <mm>
            out[key] = _label_value(raw)
    return out


def from_m20_metadata(meta: dict, where: str = "Mars 2020 metadata") -> CameraModel:
    """The model of a Mars 2020 raw-image feed ``*-metadata.json`` (``camera_model_type``,
    ``camera_model_component_list`` = "(C);(A);(H);(V);(O);(R);(E);mtype;mparm"). The model's
    pixels are those of the full-resolution sensor subframe, not of the browse image's:
    see the metadata's ``subframe_rect`` and ``scale_factor``."""
    kind = str(meta.get("camera_model_type", "")).upper()
    if "camera_model_component_list" not in meta:
        raise CalibrationError(f"{where}: no camera model (camera_model_component_list)")
    if kind not in TYPES[1:]:
        raise CalibrationError(f"{where}: camera model type {kind or 'none'} is not supported "
                               f"({', '.join(TYPES[1:])})")
    parts = str(meta["camera_model_component_list"]).split(";")
    n = {"CAHV": 4, "CAHVOR": 6, "CAHVORE": 7}[kind]
    if len(parts) < n:
        raise CalibrationError(f"{where}: {kind} model with {len(parts)} components, "
                               f"expected {n}")

    def nums(s, i):
        try:
            return [float(x) for x in s.strip().strip("()").split(",")]
        except ValueError:
            raise CalibrationError(f"{where}: camera model component {i + 1} ({s.strip()}) is "
                                   f"not numeric") from None

    vec = {k: nums(parts[i], i) for i, k in enumerate("CAHVORE"[:n])}
    if kind == "CAHVORE":
        vec["mtype"] = parts[7].strip() if len(parts) > 7 else 1
        vec["mparm"] = parts[8].strip() if len(parts) > 8 else 0.0
    size = None
    dim = re.findall(r"\d+", str(meta.get("dimension", "")))
    if len(dim) == 2:
        size = (int(dim[0]), int(dim[1]))
    frame = (f"rover frame at site {meta['site']} drive {meta['drive']}"
             if "site" in meta and "drive" in meta else None)
    return make_model(kind, vec, size, frame, where)


__all__ = ["CAHV", "CAHVOR", "CAHVORE", "CameraModel", "LINEARITY_TYPES", "Pinhole", "TYPES",
           "from_dict", "from_label", "from_m20_metadata", "label_group", "make_model"]
