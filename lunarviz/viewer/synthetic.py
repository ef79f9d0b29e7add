"""A synthetic rut with exact truth, for the viewer's tests and benchmarks.

Ground seen from a camera at the origin pitched ~45 deg (as the paper's rig), ~2.1 m away; a
straight rut 160 mm wide running away from the camera in segments of stepped depths (by
default every state and both overlap bands). Points are uniform over the ground area.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ground.measure import measure
from .data import CameraPose, ViewerData, from_measurement

DEFAULT_DEPTHS_MM = (3.0, 5.8, 7.0, 9.0, 10.5, 14.0, 18.0)
RUT_HALF_WIDTH_MM = 80.0
SEGMENT_MM = 260.0
MARGIN_MM = 260.0
F_PX, W_PX, H_PX = 1100.0, 1296, 972


@dataclass(frozen=True)
class SyntheticRut:
    """Truth of a synthetic scene (n points).

    Attributes:
        data: the measured scene, ready for the viewer.
        true_depth_mm: (n,) depth each point was made at.
        segment: (n,) rut segment index (-1 on the ground).
        normal, offset_mm: the true plane (normal toward the camera).
        depths_mm: the segments' depths, nearest first.
        segment_centres_mm: (S, 3) centre of each segment's floor.
    """

    data: ViewerData
    true_depth_mm: np.ndarray
    segment: np.ndarray
    normal: np.ndarray
    offset_mm: float
    depths_mm: tuple[float, ...]
    segment_centres_mm: np.ndarray


def synthetic_rut(n: int = 50_000, depths_mm=DEFAULT_DEPTHS_MM, noise_mm: float = 0.0,
                  seed: int = 0, exports_dir="exports") -> SyntheticRut:
    """Make a synthetic rut scene of ``n`` points and measure it (measure(), seeded)."""
    rng = np.random.default_rng(seed)
    normal = np.array([0.03, -0.72, -0.69])
    normal /= np.linalg.norm(normal)
    offset = 1480.0
    # In-plane axes: e_across ~ camera x, e_along = away from the camera along the ground.
    e_across = np.array([1.0, 0.0, 0.0]) - normal * normal[0]
    e_across /= np.linalg.norm(e_across)
    e_along = np.cross(normal, e_across)
    if e_along[2] < 0:
        e_along = -e_along
    # Where the optical axis meets the ground.
    centre = np.array([0.0, 0.0, offset / -normal[2]])
    length = SEGMENT_MM * len(depths_mm)
    along0 = -length / 2
    a = rng.uniform(-RUT_HALF_WIDTH_MM - MARGIN_MM, RUT_HALF_WIDTH_MM + MARGIN_MM, n)
    b = rng.uniform(along0 - MARGIN_MM / 2, along0 + length + MARGIN_MM / 2, n)
    seg = np.floor((b - along0) / SEGMENT_MM).astype(np.int64)
    in_rut = (np.abs(a) <= RUT_HALF_WIDTH_MM) & (seg >= 0) & (seg < len(depths_mm))
    seg = np.where(in_rut, seg, -1)
    depth = np.where(in_rut, np.asarray(depths_mm, float)[np.maximum(seg, 0)], 0.0)
    pts = (centre + a[:, None] * e_across + b[:, None] * e_along
           - (depth + rng.normal(0, noise_mm, n) if noise_mm else depth)[:, None] * normal)
    # Colour: grey regolith with speckle, the rut floor a little darker.
    g = np.clip(rng.normal(150, 18, n) - 25 * in_rut, 0, 255).astype(np.uint8)
    rgb = np.stack([g, g, (g * 0.95).astype(np.uint8)], axis=1)
    uv = np.stack([F_PX * pts[:, 0] / pts[:, 2] + W_PX / 2,
                   F_PX * pts[:, 1] / pts[:, 2] + H_PX / 2], axis=1)
    sigma = 0.25 * (pts[:, 2] / 2000.0) ** 2
    meas = measure(pts, ground_mask=~in_rut, rut_mask=in_rut, rng=seed)
    fov = 2 * np.arctan2(H_PX / 2, F_PX)
    cams = (CameraPose("left", np.eye(3), np.zeros(3), float(fov), W_PX / H_PX),
            CameraPose("right", np.eye(3), np.array([100.0, 0.0, 0.0]), float(fov), W_PX / H_PX))
    data = from_measurement(meas, rgb=rgb, uv=uv, sigma_depth_mm=sigma, source="synthetic rut",
                            exports_dir=exports_dir, cameras=cams, seed=seed)
    seg_centres = np.array([centre + (along0 + (k + 0.5) * SEGMENT_MM) * e_along - d * normal
                            for k, d in enumerate(depths_mm)])
    return SyntheticRut(data, depth, seg, normal, offset, tuple(depths_mm), seg_centres)
