"""A bird's-eye (ortho) view of the ground from one rover frame and its CAHV camera model.

A rover camera looks down at the ground at a slant, so a wheel track narrows with range and
converges toward the horizon. With the camera model the frame can be warped onto a flat ground
plane below the camera: there a track is a band of constant width (the wheel's), a pair of
tracks are parallel bands one gauge apart, and the far field (where a pixel covers decimetres
of ground) is cut off. :func:`ortho_maps` builds the warp both ways (``cv2.remap`` maps).

Camera model: CAHV (Yakimovsky & Cunningham 1978), the form the MER PDS labels give
(``GEOMETRIC_CAMERA_MODEL``) and the first four vectors of the Mars 2020 raw feed's CAHVORE.
A point P (metres, the rover frame: x forward, y right, z DOWN) images at
``x = (P - C).H / (P - C).A``, ``y = (P - C).V / (P - C).A`` (model pixels); a pixel's ray is
``(H - x A) x (V - y A)``. The CAHVORE radial terms (O, R, E) are ignored: Perseverance's
Navcam then misplaces the frame's corners by a few percent of their range, which bends long
straight tracks slightly but does not matter here, because the same model is used both ways
(image -> ground -> image is the identity on every ground pixel).

Ground: the plane z = ``C_z + camera_height_m`` of the model's frame (a flat ground below the
camera; slopes and the rover's tilt are ignored). Pixel grids: the model's pixels are
``scale`` times the image's (a model for a 5120 px sensor and a 1288 px browse PNG: scale 4;
a half-size copy doubles it) with the origin at the image's first pixel.

Written here; the only dependency is numpy (no library for CAHV was needed for this little).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class CameraModel:
    """A CAHV camera model with the ground below it.

    Attributes:
        C, A, H, V: the CAHV vectors (C in metres; H, V in model pixels), as tuples of 3.
        scale: model pixels per image pixel of the image it is used with.
        camera_height_m: height of the camera centre above the (flat) ground.
    """

    C: tuple[float, float, float]
    A: tuple[float, float, float]
    H: tuple[float, float, float]
    V: tuple[float, float, float]
    scale: float = 1.0
    camera_height_m: float = 1.5

    def scaled(self, f: float) -> CameraModel:
        """The same model for the image resized by ``f`` (``f`` < 1: smaller image)."""
        return CameraModel(self.C, self.A, self.H, self.V, self.scale / f, self.camera_height_m)

    def _vec(self):
        return (np.asarray(self.C, float), np.asarray(self.A, float), np.asarray(self.H, float),
                np.asarray(self.V, float))

    def project(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image pixels (x, y) of points P (..., 3), and whether each is in front."""
        C, A, H, V = self._vec()
        d = P - C
        za = d @ A
        safe = np.where(np.abs(za) > 1e-9, za, 1e-9)
        return (d @ H) / safe / self.scale, (d @ V) / safe / self.scale, za > 1e-6

    def ground_of_pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground point (..., 3) where each image pixel's ray meets the ground, and validity
        (the ray points below the horizon)."""
        C, A, H, V = self._vec()
        xs, ys = x[..., None] * self.scale, y[..., None] * self.scale
        d = np.cross(H - xs * A, V - ys * A)
        d = np.where((d @ A)[..., None] < 0, -d, d)
        dz = d[..., 2]
        ok = dz > 1e-9
        t = np.where(ok, self.camera_height_m / np.where(ok, dz, 1.0), 0.0)
        return C + t[..., None] * d, ok


def _triple(text: str) -> tuple[float, float, float]:
    v = tuple(float(s) for s in re.findall(r"[-+0-9.eE]+", text))
    if len(v) != 3:
        raise InputError(f"camera model vector {text!r}: expected 3 numbers")
    return v  # type: ignore[return-value]


def from_pds_label(label: str, scale: float = 1.0, camera_height_m: float = 1.5) -> CameraModel:
    """The CAHV(ORE) model of a PDS3 label (``GROUP = GEOMETRIC_CAMERA_MODEL``, components 1-4)."""
    m = re.search(r"GROUP\s*=\s*GEOMETRIC_CAMERA_MODEL(.*?)END_GROUP", label, re.S)
    if m is None:
        raise InputError("PDS label: no GEOMETRIC_CAMERA_MODEL group")
    comps = {}
    for k in (1, 2, 3, 4):
        c = re.search(rf"MODEL_COMPONENT_{k}\s*=\s*\(([^)]*)\)", m.group(1))
        if c is None:
            raise InputError(f"PDS label: MODEL_COMPONENT_{k} missing")
        comps[k] = _triple(c.group(1))
    return CameraModel(comps[1], comps[2], comps[3], comps[4], scale, camera_height_m)


def from_m20_metadata(meta: dict, scale: float = 1.0, camera_height_m: float = 1.9) -> CameraModel:
    """The CAHV part of a Mars 2020 raw-feed ``camera_model_component_list``."""
    parts = str(meta["camera_model_component_list"]).split(";")
    if len(parts) < 4:
        raise InputError("camera_model_component_list: fewer than 4 vectors")
    C, A, H, V = (_triple(p) for p in parts[:4])
    return CameraModel(C, A, H, V, scale, camera_height_m)


@dataclass(frozen=True)
class OrthoView:
    """The warp between an image and its ground-plane view.

    Attributes:
        px_m: ground size of one ortho pixel (metres).
        to_image_x, to_image_y: (oh, ow) float32 ``cv2.remap`` maps: ortho pixel -> image pixel.
        to_ortho_x, to_ortho_y: (h, w) float32 maps: image pixel -> ortho pixel (-1 off the
            ground or outside the ortho window).
        valid: (oh, ow) bool, ortho pixels whose image point is inside the image.
    """

    px_m: float
    to_image_x: np.ndarray
    to_image_y: np.ndarray
    to_ortho_x: np.ndarray
    to_ortho_y: np.ndarray
    valid: np.ndarray


def ortho_maps(cam: CameraModel, shape: tuple[int, int], max_range_m: float = 8.0,
               max_px: int = 640, min_px_m: float = 0.005) -> OrthoView:
    """Ground-plane view of an (h, w) image: the ground seen in the image, within
    ``max_range_m`` of the camera (horizontally), on a grid of at most ``max_px`` pixels on a
    side and no finer than ``min_px_m``. Ortho rows run from far (top) to near (bottom),
    columns from left to right as the camera sees them (the camera's heading points up)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    G, ok = cam.ground_of_pixels(xx, yy)
    C = np.asarray(cam.C, float)
    A = np.asarray(cam.A, float)
    fwd = np.array([A[0], A[1], 0.0])
    if np.linalg.norm(fwd) < 1e-6:
        fwd = np.array([1.0, 0.0, 0.0])
    fwd /= np.linalg.norm(fwd)
    right = np.array([-fwd[1], fwd[0], 0.0])  # z down: x forward, y right
    rel = G - C
    u, v = rel @ right, rel @ fwd  # right, forward (m)
    ok &= (v > 0) & (np.hypot(u, v) <= max_range_m)
    if ok.sum() < 100:
        raise InputError("camera model: almost no ground below the horizon in this image")
    umin, umax = np.percentile(u[ok], [0.5, 99.5])
    vmin, vmax = np.percentile(v[ok], [0.5, 99.5])
    px = max((umax - umin) / max_px, (vmax - vmin) / max_px, min_px_m)
    ow, oh = int(np.ceil((umax - umin) / px)) + 1, int(np.ceil((vmax - vmin) / px)) + 1
    # image -> ortho
    ox = np.where(ok, (u - umin) / px, -1.0)
    oy = np.where(ok, (vmax - v) / px, -1.0)
    outside = (ox < 0) | (ox > ow - 1) | (oy < 0) | (oy > oh - 1)
    ox[outside], oy[outside] = -1.0, -1.0
    # ortho -> image
    gy, gx = np.mgrid[0:oh, 0:ow].astype(np.float64)
    uu, vv = umin + gx * px, vmax - gy * px
    P = C + uu[..., None] * right + vv[..., None] * fwd
    P[..., 2] = C[2] + cam.camera_height_m
    ix, iy, front = cam.project(P)
    valid = front & (ix >= 0) & (ix <= w - 1) & (iy >= 0) & (iy <= h - 1)
    ix = np.where(valid, ix, -1.0)
    iy = np.where(valid, iy, -1.0)
    return OrthoView(float(px), ix.astype(np.float32), iy.astype(np.float32),
                     ox.astype(np.float32), oy.astype(np.float32), valid)



def ground_range(cam: CameraModel, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) float32: horizontal distance (metres) from the camera to the point where each
    image pixel's ray meets the ground; inf above the horizon."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    G, ok = cam.ground_of_pixels(xx, yy)
    C = np.asarray(cam.C, float)
    r = np.hypot(G[..., 0] - C[0], G[..., 1] - C[1])
    return np.where(ok, r, np.inf).astype(np.float32)


def load_camera(path, scale: float = 1.0, camera_height_m: float | None = None) -> CameraModel:
    """A camera model from a file: a Mars 2020 raw-feed metadata ``.json`` (camera height
    1.9 m unless given) or a PDS3 label text (anything else) holding a
    ``GEOMETRIC_CAMERA_MODEL`` group (1.5 m unless given: MER Navcam)."""
    import json
    from pathlib import Path

    p = Path(path)
    text = p.read_text(encoding="latin-1")
    if p.suffix.lower() == ".json":
        return from_m20_metadata(json.loads(text), scale, camera_height_m or 1.9)
    return from_pds_label(text, scale, camera_height_m or 1.5)
