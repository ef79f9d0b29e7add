"""The "state confidence" overlay: how sure the most probable soil state of each point is.

Each point is coloured by the probability of its most probable state
(:mod:`lunarviz.soil.state_probability`: the mass of the point's depth error in each state's band,
the overlap rule as the paper defines it) in fixed classes, so two sessions compare by eye:

    >= 0.95     sure            (dark green)
    0.80-0.95   likely          (light green)
    0.65-0.80   probable        (yellow)
    0.50-0.65   uncertain       (orange)
    < 0.50      a toss-up       (red: two or more states about as likely)
    no state    grey            (no metric depth, no sigma, or an impossible depth)

The probabilities come from cloud.ply (``state_probability``, written by ``lunarviz
reconstruct``); a cloud without them (an older session, a measured cloud file) has them
computed here from its depths and sigmas. This module owns the classes (and the legend's
caption); :mod:`lunarviz.viewer.overlays` colours and legends them like every other overlay.
Headless (no viser): the app shows the colours and the legend.
"""

from __future__ import annotations

import numpy as np

from ..soil.state_probability import column_name, probability_columns
from .data import ViewerData

OVERLAY = "confidence"
LABEL = "state confidence"
# (lower bound, label, RGB), from the surest class down
CLASSES = (
    (0.95, "sure (p >= 0.95)", (26, 120, 65)),
    (0.80, "likely (0.80-0.95)", (120, 198, 121)),
    (0.65, "probable (0.65-0.80)", (254, 224, 139)),
    (0.50, "uncertain (0.50-0.65)", (252, 141, 89)),
    (0.0, "toss-up (< 0.50)", (215, 48, 39)),
)
NONE_RGB = (110, 110, 110)
CAPTION_HTML = ("<b>state confidence</b>: probability of the most probable soil state, "
                "from the depth and its sigma (points)")

_CACHE: dict[int, tuple[ViewerData, dict]] = {}


def state_columns(data: ViewerData) -> dict[str, np.ndarray]:
    """The state-probability columns of ``data``: cloud.ply's, or computed once from its
    depths and sigmas (the overlap rule's neighbours drawn as the viewer draws them)."""
    if data.state_columns is not None:
        return data.state_columns
    hit = _CACHE.get(id(data))
    if hit is not None and hit[0] is data:
        return hit[1]
    cols = probability_columns(data.depth_mm, data.sigma_depth_mm, data.model, data.xy_mm,
                               data.floor & data.in_rut, None, data.radius_mm,
                               data.n_neighbours, data.seed)
    _CACHE.clear()  # one viewer, one cloud: keep the last only
    _CACHE[id(data)] = (data, cols)
    return cols


def classes(data: ViewerData) -> list[tuple[str, tuple[int, int, int], np.ndarray]]:
    """(label, colour, mask) of every class, in legend order (the last: no state)."""
    p = np.asarray(state_columns(data)["state_probability"], np.float64)
    known = np.isfinite(p)
    out, taken = [], np.zeros(len(p), bool)
    for lo, label, rgb in CLASSES:
        m = known & (p >= lo) & ~taken
        taken |= m
        out.append((label, rgb, m))
    out.append(("no state", NONE_RGB, ~known))
    return out


def colours(data: ViewerData) -> np.ndarray:
    """(n, 3) uint8 RGB of every point."""
    out = np.empty((len(data), 3), np.uint8)
    for _, rgb, mask in classes(data):
        out[mask] = rgb
    return out


def point_text(data: ViewerData, i: int) -> str:
    """One point's most probable state and the probability of each state, for a panel."""
    cols = state_columns(data)
    k = int(cols["state_most_probable"][i])
    if k < 0:
        return "state probabilities: none (no depth or sigma)"
    m = data.model
    ps = ", ".join(f"{m.labels[s]} {float(cols[column_name(n)][i]):.2f}"
                   for s, n in enumerate(m.state_names)
                   if float(cols[column_name(n)][i]) >= 0.005)
    lo, hi = float(cols["hardness_dlo_kgcm2"][i]), float(cols["hardness_dhi_kgcm2"][i])
    return (f"most probable state: {m.labels[k]} ({float(cols['state_probability'][i]):.2f}; "
            f"{ps}); its hardness at depth ± 1 sigma: {lo:.4f}-{hi:.4f} kg/cm²")
