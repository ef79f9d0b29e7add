"""The paper's statistical method as a tool: the overlap rule for one point, and circles.

* :func:`overlap_sample` — for a picked point in an overlap band (5.5-6 or 8-9.5 mm for the
  paper's model): draw up to ``n_neighbours`` random rut points within ``radius_mm`` on the
  ground plane (``lunarviz.soil.overlap_mean_depth``, seeded), their mean x and the final
  condition (f/g/h/i/j). The draw is the viewer's own (seed + point index, ``draw`` for a
  redraw): the pipeline drew once for all points, so the condition stored in the cloud may
  come from another draw; both are shown.
* :func:`circle_stats` — a circle the user places anywhere (radius editable): mean, median and
  sigma of the depth inside, and the state the mean depth is judged to be (the overlap rule
  with x = the mean, as for a region).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..soil.model import FLAG_OVERLAP_RULE, KPA_PER_KGCM2, classify, flag_names, overlap_mean_depth
from .data import ViewerData


@dataclass(frozen=True)
class Judgment:
    """A depth judged by the soil model (one point or one region)."""

    condition: str
    states: tuple[str, ...]
    hardness_kgcm2: dict
    flags: tuple[str, ...]

    @property
    def hardness_kpa(self) -> dict:
        return {k: v * KPA_PER_KGCM2 for k, v in self.hardness_kgcm2.items()}


def judge(data: ViewerData, depth_mm: float, mean_depth_mm: float | None = None) -> Judgment:
    """Judge one depth (x given for the overlap rule, or the depth itself)."""
    res = classify(np.array([depth_mm], float), model=data.model,
                   mean_depth_mm=np.array([depth_mm if mean_depth_mm is None else mean_depth_mm]))
    p = res.point(0)
    return Judgment(p["condition"], tuple(p["states"]), p["hardness_kgcm2"], tuple(p["flags"]))


def in_overlap_band(data: ViewerData, depth_mm: float) -> bool:
    """Whether a depth lies in an overlap band (the overlap rule decides it)."""
    if not np.isfinite(depth_mm):
        return False
    res = classify(np.array([depth_mm]), model=data.model)
    return bool(res.flags[0] & FLAG_OVERLAP_RULE)


@dataclass(frozen=True)
class OverlapSample:
    """The overlap rule drawn for one point.

    Attributes:
        index: the point.
        centre_mm: (3,) the circle's centre on the ground plane.
        neighbours: (k,) indices of the neighbours drawn (k <= n_neighbours).
        depth_mm: the point's depth.
        x_mm: mean depth of the point and its neighbours.
        radius_mm: the circle's radius.
        judgment: the final condition/state(s)/hardness from x.
        stored_condition: the condition in the cloud (the pipeline's own draw).
        draw: which draw (0 = the first).
    """

    index: int
    centre_mm: np.ndarray
    neighbours: np.ndarray
    depth_mm: float
    x_mm: float
    radius_mm: float
    judgment: Judgment
    stored_condition: str
    draw: int = 0


def overlap_sample(data: ViewerData, index: int, draw: int = 0) -> OverlapSample | None:
    """The overlap rule for point ``index``; None when its depth is not in an overlap band."""
    i = int(index)
    d = float(data.depth_mm[i])
    if not in_overlap_band(data, d):
        return None
    rng = np.random.default_rng([int(data.seed), i, int(draw)])
    x, _, nb = overlap_mean_depth(
        data.depth_mm, data.xy_mm, np.array([i]), neighbour_mask=data.floor,
        radius_mm=data.radius_mm, n_neighbours=data.n_neighbours, rng=rng, return_indices=True,
    )
    nb = nb[0][nb[0] >= 0]
    centre = data.plane_point(data.xy_mm[i])[0]
    return OverlapSample(i, centre, nb, d, float(x[0]), float(data.radius_mm),
                         judge(data, d, float(x[0])), str(data.condition[i]), int(draw))


@dataclass(frozen=True)
class CircleStats:
    """Depth statistics inside a user-placed circle.

    Attributes:
        centre_xy_mm: (2,) centre in plane coordinates.
        centre_mm: (3,) centre on the ground plane.
        radius_mm: radius.
        n: points inside (finite depth; rut points only when ``rut_only``).
        mean_mm, median_mm, sigma_mm: depth statistics (NaN when n == 0).
        judgment: the state of the mean depth (None when n == 0).
        rut_only: whether only rut points were counted.
    """

    centre_xy_mm: np.ndarray
    centre_mm: np.ndarray
    radius_mm: float
    n: int
    mean_mm: float
    median_mm: float
    sigma_mm: float
    judgment: Judgment | None
    rut_only: bool


class CircleSampler:
    """Circle queries on the ground plane (a KD-tree over the in-plane coordinates, built once)."""

    def __init__(self, data: ViewerData):
        from scipy.spatial import cKDTree

        self.data = data
        self.tree = cKDTree(data.xy_mm, balanced_tree=False)

    def inside(self, centre_xy_mm, radius_mm: float, rut_only: bool = True) -> np.ndarray:
        """Indices of points within ``radius_mm`` of the centre (finite depth)."""
        idx = np.asarray(self.tree.query_ball_point(np.asarray(centre_xy_mm, float),
                                                    float(radius_mm)), np.int64)
        ok = np.isfinite(self.data.depth_mm[idx])
        if rut_only:
            ok &= self.data.in_rut[idx]
        return np.sort(idx[ok])

    def stats(self, centre_xy_mm, radius_mm: float, rut_only: bool = True) -> CircleStats:
        c = np.asarray(centre_xy_mm, float).reshape(2)
        idx = self.inside(c, radius_mm, rut_only)
        d = self.data.depth_mm[idx]
        centre = self.data.plane_point(c)[0]
        if len(d) == 0:
            return CircleStats(c, centre, float(radius_mm), 0, np.nan, np.nan, np.nan, None,
                               rut_only)
        mean = float(d.mean())
        sigma = float(d.std(ddof=1)) if len(d) > 1 else 0.0
        return CircleStats(c, centre, float(radius_mm), len(d), mean, float(np.median(d)), sigma,
                           judge(self.data, mean, mean), rut_only)


def point_record(data: ViewerData, i: int) -> dict:
    """Everything the panel shows about point ``i`` (plain Python values)."""
    i = int(i)
    states = data.states_of(i)
    idx = [data.model.index(s) for s in states]
    hard = {s: float(data.state_hardness_kgcm2[i, k]) for s, k in zip(states, idx)}
    return {
        "index": i,
        "x_mm": float(data.points_mm[i, 0]),
        "y_mm": float(data.points_mm[i, 1]),
        "z_mm": float(data.points_mm[i, 2]),
        "u": float(data.uv[i, 0]),
        "v": float(data.uv[i, 1]),
        "depth_mm": float(data.depth_mm[i]),
        "sigma_depth_mm": float(data.sigma_depth_mm[i]),
        "condition": str(data.condition[i]),
        "states": states,
        "hardness_kgcm2": hard,
        "hardness_kpa": {s: v * KPA_PER_KGCM2 for s, v in hard.items()},
        "hardness_mean_kgcm2": float(data.hardness_kgcm2[i]),
        "flags": flag_names(int(data.flags[i])),
        "flags_value": int(data.flags[i]),
        "in_rut": bool(data.in_rut[i]),
        "rim": bool(data.rim[i]) if data.rim is not None else False,
    }
