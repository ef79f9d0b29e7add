"""A synthetic stereo pair with exact truth: a textured ground plane seen by a distorted rig.

Used by the rectification and feature tests. Every pixel of each camera is traced to the plane
(its ray from ``cv2.undistortPoints``, so the lens distortion is exact) and the texture sampled
there; the true disparity of any rectified left pixel follows from the plane.
"""

from __future__ import annotations

import cv2
import numpy as np

from lunarviz.calibration.rig import make_rig


def small_rig(w: int = 800, h: int = 600):
    """f ~ 700 px, 100 mm baseline, slight toe-in and vertical offset, mild distortion."""
    K1 = np.array([[700.0, 0, 401.3], [0, 699.0, 297.7], [0, 0, 1]])
    K2 = np.array([[702.0, 0, 396.1], [0, 701.2, 303.9], [0, 0, 1]])
    D1 = np.array([-0.12, 0.05, 0.0008, -0.0005, 0.0])
    D2 = np.array([-0.10, 0.04, -0.0006, 0.0009, 0.0])
    R, _ = cv2.Rodrigues(np.array([0.01, -0.02, 0.004]))
    T = np.array([-100.0, 0.8, 1.5])
    return make_rig(K1, D1, K2, D2, R, T, (w, h))


def texture(n: int = 2048, seed: int = 0) -> np.ndarray:
    """Multi-scale noise like fine regolith, (n, n) float32 in 0..255."""
    rng = np.random.default_rng(seed)
    t = np.zeros((n, n), np.float32)
    for s in (1, 2, 4, 8, 16, 32):
        z = rng.standard_normal((n // s + 1, n // s + 1)).astype(np.float32)
        t += cv2.resize(z, (n, n), interpolation=cv2.INTER_CUBIC) * s**0.5
    t = cv2.GaussianBlur(t, (0, 0), 1.0)
    t = (t - t.mean()) / t.std()
    return np.clip(128 + 40 * t, 0, 255).astype(np.float32)


# ground 2 m ahead, seen at 45 degrees (normal toward the camera: up and back)
NORMAL = np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0)
POINT = np.array([0.0, 0.0, 2000.0])


def render(rig, side: str, tex: np.ndarray, normal=NORMAL, point=POINT, texel_mm: float = 1.5):
    """(h, w) uint8 image of the textured plane ``normal . (X - point) = 0`` (left-camera frame)."""
    w, h = rig.image_size
    K, D = (rig.K1, rig.D1) if side == "left" else (rig.K2, rig.D2)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.column_stack([xs.ravel(), ys.ravel()]).reshape(-1, 1, 2)
    xn = cv2.undistortPoints(pts, K, D).reshape(-1, 2)
    r = np.column_stack([xn, np.ones(len(xn))])
    if side == "right":  # ray in the left frame: centre -R^T T, direction R^T r
        C = -rig.R.T @ rig.T
        r = r @ rig.R
    else:
        C = np.zeros(3)
    t = (normal @ (point - C)) / (r @ normal)
    X = C + t[:, None] * r
    e1 = np.array([1.0, 0, 0]) - normal * normal[0]
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    s = (X - point) @ e1 / texel_mm + tex.shape[1] / 2
    q = (X - point) @ e2 / texel_mm + tex.shape[0] / 2
    img = cv2.remap(tex, s.reshape(h, w).astype(np.float32), q.reshape(h, w).astype(np.float32),
                    cv2.INTER_CUBIC)
    return np.clip(img, 0, 255).astype(np.uint8)


def plane_points(rig, uv_left: np.ndarray, normal=NORMAL, point=POINT) -> np.ndarray:
    """(n, 3) true 3D points (left frame, mm) seen at original left pixels uv_left."""
    xn = cv2.undistortPoints(uv_left.reshape(-1, 1, 2), rig.K1, rig.D1).reshape(-1, 2)
    r = np.column_stack([xn, np.ones(len(xn))])
    return ((normal @ point) / (r @ normal))[:, None] * r
