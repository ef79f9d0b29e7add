"""The demo's stereo rig (the paper's) posed over the ground frame G of a scene.

Two cameras 100 mm apart on a 1.5 m mast, pitched 45 deg down (``--horizon``: 18 deg),
2592 x 1944 px at ``scale=1`` with f ~ 2200 px; the right camera slightly rotated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..calibration.rig import StereoRig, make_rig
from ..errors import InputError
from .render import Camera, look_at_rotation, rotation

FULL_SIZE = (2592, 1944)
MAST_HEIGHT_MM = 1500.0
PITCH_DEG = 45.0
# Intrinsics at scale 1 (pixel-centre convention: integer u, v at pixel centres).
K1_FULL = (2200.0, 2200.0, 1299.8, 968.4)
K2_FULL = (2196.5, 2196.5, 1293.1, 973.6)
D1_DISTORTED = (-0.062, 0.081, 0.0006, -0.0004, -0.021)
D2_DISTORTED = (-0.058, 0.074, -0.0003, 0.0005, -0.018)
RVEC_LEFT_RIGHT = (0.0035, -0.0087, 0.0021)  # right camera slightly rotated (~0.57 deg)
C_RIGHT_IN_LEFT_MM = (100.0, 0.35, -0.6)  # right optical centre in the left-camera frame
ROLL_DEG = 0.4
HORIZON_PITCH_DEG = 18.0  # --horizon: a rover mast camera's view, the sky in the top rows


@dataclass(frozen=True)
class DemoRig:
    """The true rig and its two cameras posed over the ground frame G of a scene.

    Attributes:
        rig: the calibration (left-camera frame, mm).
        left, right: the cameras in G.
    """

    rig: StereoRig
    left: Camera
    right: Camera


def _K(full: tuple[float, float, float, float], scale: float) -> np.ndarray:
    fx, fy, cx, cy = full
    return np.array([[fx * scale, 0.0, (cx + 0.5) * scale - 0.5],
                     [0.0, fy * scale, (cy + 0.5) * scale - 0.5],
                     [0.0, 0.0, 1.0]])


def image_size(scale: float) -> tuple[int, int]:
    """(width, height) at ``scale``."""
    return int(round(FULL_SIZE[0] * scale)), int(round(FULL_SIZE[1] * scale))


def demo_rig(scale: float = 1.0, distort: bool = False,
             R_world_ground: np.ndarray | None = None,
             pitch_deg: float = PITCH_DEG) -> DemoRig:
    """The demo rig at ``scale`` (image size and K scale; distortion does not).

    ``R_world_ground`` is the tilt of the ground (G -> W); identity when None.
    ``pitch_deg``: the cameras' pitch below the horizontal (45; ``--horizon`` 18).
    """
    if not (0.05 <= scale <= 2.0):
        raise InputError(f"--scale: {scale} is outside 0.05-2")
    size = image_size(scale)
    K1, K2 = _K(K1_FULL, scale), _K(K2_FULL, scale)
    D1 = np.array(D1_DISTORTED if distort else (0.0,) * 5)
    D2 = np.array(D2_DISTORTED if distort else (0.0,) * 5)
    R_lr = rotation(RVEC_LEFT_RIGHT)
    c_r = np.array(C_RIGHT_IN_LEFT_MM)
    T = -R_lr @ c_r
    p = math.radians(pitch_deg)
    # World W: x right, y forward, z up. Camera rows x, y (down in the image), z (forward).
    R_cw = look_at_rotation([0.0, math.cos(p), -math.sin(p)], [1.0, 0.0, 0.0])
    R_cw = rotation([0.0, 0.0, math.radians(ROLL_DEG)]) @ R_cw
    C_w = np.array([-50.0, 0.0, MAST_HEIGHT_MM])
    R_wg = np.eye(3) if R_world_ground is None else np.asarray(R_world_ground, np.float64)
    R_cg = R_cw @ R_wg
    C_g = R_wg.T @ C_w
    left = Camera(K1, D1, R_cg, C_g, size)
    right = Camera(K2, D2, R_lr @ R_cg, C_g + R_cg.T @ c_r, size)
    rig = make_rig(K1, D1, K2, D2, R_lr, T, size, meta={"created_by": "lunarviz demo (true rig)"})
    return DemoRig(rig=rig, left=left, right=right)



def _ground_hits(cam: Camera, u, v, max_range_mm: float | None = None):
    """G points where the pixel rays meet z = 0 (rows of NaN beyond the range or above
    the horizon)."""
    d = cam.ray_directions(u, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d[:, 2] < -1e-6, -cam.C_ground[2] / d[:, 2], np.nan)
    P = cam.C_ground + s[:, None] * d
    if max_range_mm is not None:
        r = np.hypot(P[:, 0] - cam.C_ground[0], P[:, 1] - cam.C_ground[1])
        P[~(r <= max_range_mm)] = np.nan
    return P



def _in_view(cam: Camera, P_ground: np.ndarray, margin_px: float = 2.0) -> np.ndarray:
    w, h = cam.size
    front = cam.to_camera(P_ground)[:, 2] > 1.0
    uv = cam.project(np.where(front[:, None], P_ground, cam.C_ground + cam.R_cam_ground[2]))
    return front & (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px) & (
        uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)

