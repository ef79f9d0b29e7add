"""Rectified rut masks in the original left image: outlines and whole masks.

The finders work in rectified left pixels; ruts.json, the viewer and the cloud's labels speak
original pixels. :func:`rut_outline_uv` maps a mask's outline (OpenCV contours, then
:meth:`lunarviz.stereo.rectification.Rectification.to_original`), :func:`to_original_mask` a
whole mask (the inverse map sampled on a grid, then ``cv2.remap``).
"""

from __future__ import annotations

import cv2
import numpy as np


def rut_outline_uv(rect, mask_r: np.ndarray) -> list:
    """Closed polygons of a rectified mask, in original left pixels."""
    if not mask_r.any():
        return []
    cs, _ = cv2.findContours(mask_r.astype(np.uint8), cv2.RETR_EXTERNAL,
                             cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in cs:
        if len(c) < 3:
            continue
        c = cv2.approxPolyDP(c, 1.5, True).reshape(-1, 2).astype(np.float64)
        out.append(rect.to_original(c, "left"))
    return out


def to_original_mask(rect, mask_r: np.ndarray, step: int = 8) -> np.ndarray:
    """A rectified-left mask in ORIGINAL left pixels: the inverse map (original -> rectified,
    :meth:`Rectification.to_rectified`) sampled every ``step`` px, interpolated bilinearly
    (``scipy.ndimage.map_coordinates``), then ``cv2.remap`` of the mask."""
    from scipy.ndimage import map_coordinates

    W, H = rect.image_size
    gu = np.arange(0, W + step, step, dtype=np.float64)
    gv = np.arange(0, H + step, step, dtype=np.float64)
    uu, vv = np.meshgrid(gu, gv)
    xy = rect.to_rectified(np.column_stack([uu.ravel(), vv.ravel()]), "left")
    mx = xy[:, 0].reshape(uu.shape)
    my = xy[:, 1].reshape(uu.shape)
    vi, ui = np.mgrid[0:H, 0:W].astype(np.float32) / step
    mapx = map_coordinates(mx, [vi, ui], order=1, mode="nearest").astype(np.float32)
    mapy = map_coordinates(my, [vi, ui], order=1, mode="nearest").astype(np.float32)
    m = cv2.remap(mask_r.astype(np.uint8) * 255, mapx, mapy, cv2.INTER_NEAREST,
                  borderMode=cv2.BORDER_CONSTANT)
    return m > 127


__all__ = ["rut_outline_uv", "to_original_mask"]
