"""The straightedge along a compact hollow: is it below the ground beyond its ends too?

A smooth ground model laid over flat slabs dips where the sand between them widens, so a gap
between two slabs reads as a closed hollow below the model: deep across (the slabs either
side), open along (the sand goes on beyond both ends at the floor's level). A pothole, a
footprint or a crater lies below the ground on every side. :func:`lengthwise_dip` lays the
paper's straightedge along the hollow's long axis instead of across it: the floor's depth
below the line through the ground beyond its two ends, measured on the ground plane (not the
smooth model). Written here: the end strips on the coarse grid (numpy only).
"""

from __future__ import annotations

import math

import numpy as np

MIN_END_PX = 12  # fewest coarse pixels an end strip needs to count


def lengthwise_dip(comp: np.ndarray, xy_img: np.ndarray, depth_plane: np.ndarray,
                   mu: np.ndarray, major: np.ndarray, span: tuple[float, float],
                   width_mm: float, exclude: np.ndarray) -> float:
    """How far the hollow's floor lies below a straightedge along its long axis (mm).

    Args:
        comp: (h, w) bool, the hollow's coarse pixels.
        xy_img: (h, w, 2) in-plane position of each coarse pixel (mm; NaN: unmatched).
        depth_plane: (h, w) depth below the ground plane (mm, positive below; NaN: none).
        mu, major: (2,) the hollow's centre and unit long axis in the plane.
        span: (lo, hi) the hollow's extent along ``major`` about ``mu`` (mm).
        width_mm: its width; each end strip is this wide, half its length long (>= 30 mm).
        exclude: (h, w) bool, pixels no end strip may use (other ruts, rocks).

    Returns:
        The floor's median depth below the plane minus the mean of the two end strips'
        (NaN when neither end has ``MIN_END_PX`` pixels; one end alone when the other lies
        outside the view).
    """
    lo, hi = span
    ext = max(0.5 * (hi - lo), 30.0)
    minor = np.array([-major[1], major[0]])
    rel = xy_img - mu
    t = rel @ major
    s = np.abs(rel @ minor)
    ok = np.isfinite(t) & np.isfinite(s) & np.isfinite(depth_plane) & ~comp & ~exclude
    ok &= s <= max(0.5 * width_mm, 10.0)
    ends = []
    for a, b in ((hi, hi + ext), (lo - ext, lo)):
        m = ok & (t >= a) & (t <= b)
        if m.sum() >= MIN_END_PX:
            ends.append(float(np.median(depth_plane[m])))
    floor = depth_plane[comp & np.isfinite(depth_plane)]
    if not ends or floor.size == 0:
        return math.nan
    return float(np.median(floor)) - float(np.mean(ends))


__all__ = ["lengthwise_dip"]
