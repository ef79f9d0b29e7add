"""Where a rut's edge is, from the fine pass's blurred depths (:func:`lunarviz.rutfinding.geometry.
refine_ruts` calls these on its grid).

The fine matcher's support window, and the grid's smoothing box after it, average the depth
across a rut's wall: the measured profile is the true one blurred, and the blur's tail spills
onto the ground beside the rut. A fixed depth threshold (the noise's, or the shallowest rut
reported) cuts that tail where it falls to the threshold: the deeper the rut and the coarser
the pixels on the ground (a horizon view's far field), the farther beyond the wall
(docs/measured.md, "Horizon views: masks"). A blurred step crosses a fixed fraction of its own
height at the same place whatever its height, range or noise, so the edge is drawn there:

- :func:`floor_edge`: beside every track, the cells shallower than a fraction of the local
  floor (the deepest depth of the rut nearby) are not rut;
- :func:`near_edge_to_step`: a deep rut's hidden near wall, where the step is sharpest, back to
  its half height.

Written by hand (no library does it); the dilations and components are OpenCV's.
"""

from __future__ import annotations

import cv2
import numpy as np


def floor_edge(mask: np.ndarray, Ds: np.ndarray, seed: np.ndarray, frac: float, reach: int,
               floor_at: np.ndarray) -> np.ndarray:
    """Cells of ``mask`` shallower than ``frac`` x the local floor taken out; what stays
    connected to a ``seed`` cell is the rut.

    The local floor of a cell is the deepest measured depth of the mask's cells that lie in
    ``floor_at`` (the tracks' cells) within a disc of ``reach`` cells. Cells with no such
    floor nearby (a compact depression: a bowl's rim is truly shallow), or unmeasured ones,
    stay as they are.

    Args:
        mask: (h, w) bool rut cells (depth above the detection threshold, connected to a seed).
        Ds: (h, w) smoothed depth below the ground (mm, NaN where unmeasured).
        seed: (h, w) bool the cells that confirm a rut.
        frac: fraction of the local floor a rut cell must reach (0: no change).
        reach: radius of the floor's disc (cells).
        floor_at: (h, w) bool where the floor is taken from.

    Returns:
        (h, w) bool mask.
    """
    if frac <= 0 or not mask.any():
        return mask
    meas = mask & np.isfinite(Ds)
    dm = np.where(meas & floor_at, Ds, -1e9).astype(np.float32)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1))
    floor = cv2.dilate(dm, disc, borderType=cv2.BORDER_CONSTANT, borderValue=-1e9)
    out = mask & ~(meas & (Ds < frac * floor))
    n, lab = cv2.connectedComponents(out.astype(np.uint8), connectivity=8)
    keep = np.bincount(lab[seed & out], minlength=n) > 0
    keep[0] = False
    return keep[lab]


def near_edge_to_step(mask: np.ndarray, Ds: np.ndarray, Zs: np.ndarray, frac: float,
                      reach: int, min_floor: np.ndarray | float = 0.0) -> np.ndarray:
    """Move each rut's near edge (the side facing the camera) back to where the depth reaches
    ``frac`` of the floor's, where the floor is at least ``min_floor`` deep.

    The near wall of a deep depression faces away from the camera: in the image the ground in
    front of it and the floor seen past its rim meet at one row, a depth step. The matcher's
    support window averages across the step: the points within about half a window in front
    of it, on the ground, read depths between the ground's and the floor's (10-25 mm on the
    ground 4-10 px in front of a 40 mm pothole's rim at scale 0.5), far above the noise
    threshold, while right on the step it does not converge (no points). A step averaged by a
    symmetric window crosses half its height where the step is. So, per image column, going
    from a rut's near edge into it (at most ``reach`` cells): the cells up to the last
    measured one shallower than ``frac`` x the local floor (the deepest depth of the rut
    within ``reach`` cells behind and ``reach // 2`` beside it) before the first measured one
    deeper are peeled, the unmeasured cells between them too; unmeasured cells behind stay.

    A shallow rut's walls are seen, and there the smear of the window stays mostly below the
    threshold: the rule only applies where the floor is ``min_floor`` deep (per cell; the
    caller gives a multiple of the detection threshold). Written by hand (no library does it).

    The near side is the one where the ground's range decreases (below the rut in an upright
    image).
    """
    dz = np.diff(Zs, axis=0)
    dz = dz[np.isfinite(dz)]
    flip = dz.size > 0 and float(np.median(dz)) > 0  # range grows downward: image upside down
    m = mask[::-1].copy() if flip else mask.copy()
    d = Ds[::-1] if flip else Ds
    mf = np.broadcast_to(np.asarray(min_floor, np.float32), m.shape)
    mf = mf[::-1] if flip else mf
    meas = m & np.isfinite(d)
    dm = np.where(meas, d, -1e9).astype(np.float32)
    # the floor: the deepest measured rut depth up to ``reach`` cells behind (above) each
    # cell and ``reach // 2`` to either side
    kernel = np.ones((reach + 1, 2 * (reach // 2) + 1), np.uint8)
    floor = cv2.dilate(dm, kernel, anchor=(reach // 2, reach),
                       borderType=cv2.BORDER_CONSTANT, borderValue=-1e9)
    strong = meas & (dm >= frac * floor)
    weak = meas & ~strong & (floor >= mf)
    for x in np.flatnonzero(weak.any(axis=0)):
        # runs [top, bottom] of the column's rut cells, each walked from its near end
        e = np.diff(np.concatenate([[0], m[:, x].astype(np.int8), [0]]))
        for top, bot in zip(np.flatnonzero(e == 1), np.flatnonzero(e == -1) - 1):
            last = -1
            for y in range(bot, max(top, bot - reach) - 1, -1):
                if strong[y, x]:
                    break
                if weak[y, x]:
                    last = y
            if last >= 0:
                m[last:bot + 1, x] = False
    return m[::-1] if flip else m


__all__ = ["floor_edge", "near_edge_to_step"]
