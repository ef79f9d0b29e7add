"""A bird's-eye (ortho) view of the ground from one rover frame and its camera model.

A rover camera looks down at the ground at a slant, so a wheel track narrows with range and
converges toward the horizon. With the camera model the frame can be warped onto a flat ground
plane below the camera: there a track is a band of constant width (the wheel's), a pair of
tracks are parallel bands one gauge apart, and the far field (where a pixel covers decimetres
of ground) is cut off. :func:`ortho_maps` builds the warp both ways (``cv2.remap`` maps).

Camera model: any model of :mod:`lunarviz.calibration.camera_models` (CAHV, CAHVOR, CAHVORE
as the MER PDS labels and the Mars 2020 raw feed give them, with their distortion), in the
rover frame: x forward, y right, z DOWN, metres. A pixel's ground point is where its ray meets
the ground; a ground point's pixel is the model's projection.

Ground: the plane z = ``C_z + camera_height_m`` of the model's frame (a flat ground below the
camera; slopes and the rover's tilt are ignored). Pixel grids: the model's pixels are
``scale`` times the image's (a model for a 5120 px sensor and a 1288 px browse PNG: scale 4;
a half-size copy doubles it) with the origin at the image's first pixel.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calibration import camera_models as cm
from ..errors import CalibrationError, InputError


@dataclass(frozen=True)
class CameraModel:
    """A camera model with the ground below it.

    Attributes:
        model: the :class:`lunarviz.calibration.camera_models.CameraModel` (centre in metres,
            the rover frame).
        scale: model pixels per image pixel of the image it is used with.
        camera_height_m: height of the camera centre above the (flat) ground.
    """

    model: cm.CameraModel
    scale: float = 1.0
    camera_height_m: float = 1.5

    @property
    def C(self) -> np.ndarray:
        """(3,) the camera centre (metres, the model's frame)."""
        return self.model.center

    @property
    def A(self) -> np.ndarray:
        """(3,) the pointing axis."""
        m = self.model
        return np.asarray(m.R, float)[2] if isinstance(m, cm.Pinhole) else np.asarray(m.A, float)

    def scaled(self, f: float) -> CameraModel:
        """The same model for the image resized by ``f`` (``f`` < 1: smaller image)."""
        return CameraModel(self.model, self.scale / f, self.camera_height_m)

    def project(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image pixels (x, y) of points P (..., 3), and whether each is in front (imaged)."""
        P = np.asarray(P, np.float64)
        q = self.model.project(P.reshape(-1, 3)).reshape(P.shape[:-1] + (2,))
        front = np.all(np.isfinite(q), axis=-1)
        q = np.where(front[..., None], q, 0.0) / self.scale
        return q[..., 0], q[..., 1], front

    def ground_of_pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground point (..., 3) where each image pixel's ray meets the ground, and validity
        (the ray points below the horizon)."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        px = np.column_stack([x.ravel(), y.ravel()]) * self.scale
        o, d = self.model.rays(px)
        ground_z = self.C[2] + self.camera_height_m
        dz = d[:, 2]
        ok = np.isfinite(dz) & (dz > 1e-9)
        t = np.where(ok, (ground_z - o[:, 2]) / np.where(ok, dz, 1.0), 0.0)
        ok &= t > 0
        G = np.where(ok[:, None], o + t[:, None] * np.nan_to_num(d), self.C)
        return G.reshape(x.shape + (3,)), ok.reshape(x.shape)


def from_pds_label(label: str, scale: float = 1.0, camera_height_m: float = 1.5) -> CameraModel:
    """The camera model of a PDS3 label's text (``GROUP = GEOMETRIC_CAMERA_MODEL``)."""
    group = cm.label_group(label)
    if group is None:
        raise InputError("PDS label: no GEOMETRIC_CAMERA_MODEL group")
    try:
        return CameraModel(cm.from_label(group, where="PDS label"), scale, camera_height_m)
    except CalibrationError as e:
        raise InputError(str(e)) from None


def from_m20_metadata(meta: dict, scale: float = 1.0, camera_height_m: float = 1.9) -> CameraModel:
    """The model of a Mars 2020 raw-feed metadata record (``camera_model_component_list``)."""
    try:
        return CameraModel(cm.from_m20_metadata(meta), scale, camera_height_m)
    except CalibrationError as e:
        raise InputError(str(e)) from None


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
    p = Path(path)
    text = p.read_text(encoding="latin-1")
    if p.suffix.lower() == ".json":
        return from_m20_metadata(json.loads(text), scale, camera_height_m or 1.9)
    return from_pds_label(text, scale, camera_height_m or 1.5)
