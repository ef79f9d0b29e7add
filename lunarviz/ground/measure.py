"""From 3D points to rut depth, soil state and hardness: the stage every input shares.

Stereo reconstruction, a LiDAR cloud opened in the viewer and the benchmark all end here:
points (left-camera frame, mm) -> ground model -> signed depth (eq. 3, below the local
undisturbed ground) -> in-plane coordinates -> soil state(s) and hardness with the overlap
rule's neighbours taken among rut points. The reconstruction hands in the one ground model
of its run (:mod:`lunarviz.ground.terrain`, fitted by the rut finder and refined beside the
ruts, past their berms: :func:`refine_beside_ruts`); without one a plane is fitted here
(RANSAC, :mod:`lunarviz.ground.plane`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plane import Plane, fit_plane
from .terrain import PRIOR_W, TerrainConfig, TerrainModel, ground_inliers, refine_terrain
from ..soil.model import SoilModel, SoilResult, classify, load_model


@dataclass(frozen=True)
class Measurement:
    """Per-point measurement of n points.

    Attributes:
        points_mm: (n, 3) points, mm.
        plane: the ground plane (with a ground model: its reference plane, whose
            ``inliers`` / ``rms_mm`` are the ground points' about the model).
        depth_mm: (n,) signed depth below the ground (positive in the rut).
        xy_mm: (n, 2) in-plane coordinates (the overlap rule's circle lives here).
        rut_mask: (n,) bool, rut points.
        neighbour_mask: (n,) bool, rut-floor points: those that may serve as the overlap rule's
            neighbours (see :func:`floor_mask`).
        soil: per-point soil judgment.
        terrain: the ground model the depths are below, or None (the plane alone).
    """

    points_mm: np.ndarray
    plane: Plane
    depth_mm: np.ndarray
    xy_mm: np.ndarray
    rut_mask: np.ndarray
    neighbour_mask: np.ndarray
    soil: SoilResult
    terrain: TerrainModel | None = None


BERM_MM = 60.0  # the band beside a rut left out of its depth reference (see past_berm) ...
BERM_RIPPLES_MM = 45.0  # ... and on a model with a sand ripples' field (refine_beside_ruts)
HOLLOW_BAND_MM = 45.0  # ... and beside a compact depression (no wheel pushed a berm up there)


def past_berm(points_mm: np.ndarray, ground: np.ndarray, rut: np.ndarray, plane,
              berm_mm: float = BERM_MM) -> np.ndarray:
    """(n,) bool: the ``ground`` points farther than ``berm_mm`` from every ``rut`` point,
    measured in the ground plane (``plane``: anything with ``to_plane_xy``).

    The ground right beside a rut is not the undisturbed ground: the wheel pushes soil aside
    into a berm, and the matcher's window spreads the berm and the wall's top over the
    pixels next to them, so these points stand above the ground. A plane through the ring
    averages them away; a smooth surface follows them and carries their rise across the rut
    (its bridge matches the slope at both sides), lifting the depth reference over the
    floor. The depth reference rests on the ground past this band. Nearest-neighbour
    distances by scipy's KD-tree.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points_mm, np.float64).reshape(-1, 3)
    g = np.asarray(ground, bool) & np.isfinite(p).all(axis=1)
    r = np.asarray(rut, bool) & np.isfinite(p).all(axis=1)
    if not r.any() or not g.any() or berm_mm <= 0:
        return g
    xy = plane.to_plane_xy(p)
    d, _ = cKDTree(xy[r]).query(xy[g], k=1, distance_upper_bound=berm_mm, workers=-1)
    out = np.zeros(len(p), bool)
    out[np.flatnonzero(g)] = ~(d <= berm_mm)
    return out


def prior_weights(model: TerrainModel, points_mm: np.ndarray, rut: np.ndarray,
                  reach_mm: float | None = None, prior_w: float = PRIOR_W) -> np.ndarray | float:
    """The refinement's pull toward the finder's surface per node of ``model``'s grid:
    ``prior_w`` at the nodes farther than ``reach_mm`` (default: the grid's smoothing) from
    every ``rut`` point, 0 at the rest (a float without a grid or ruts).

    Over a rut the ring has no points, so its nodes are held by the smoothness penalty and
    this pull alone; a pull toward the finder's surface (fitted on the coarse points, its
    bridge resting on the berms) drags the bridge toward that surface instead of the ring's
    (at 200 mm smoothing on 50 mm cells the penalty's own weight per node is ~0.16 x the data's,
    so a 0.05 pull is not small there). Near the ruts the bridge is the ring's alone; the
    nodes the ring does not reach keep the finder's heights. KD-tree: scipy's.
    """
    from scipy.spatial import cKDTree

    g = model.grid
    p = np.asarray(points_mm, np.float64).reshape(-1, 3)
    r = np.asarray(rut, bool) & np.isfinite(p).all(axis=1)
    if model.kind != "surface" or g is None or not r.any():
        return prior_w
    reach = float(reach_mm if reach_mm is not None else (g.smooth_mm or 200.0))
    ny, nx = g.h.shape
    cx, cy = g.cells
    X, Y = np.meshgrid(g.x0 + cx * np.arange(nx), g.y0 + cy * np.arange(ny))
    d, _ = cKDTree(model.plane.to_plane_xy(p[r])).query(
        np.column_stack([X.ravel(), Y.ravel()]), k=1, distance_upper_bound=reach, workers=-1)
    return np.where(d <= reach, 0.0, prior_w).reshape(ny, nx)


def refine_beside_ruts(model: TerrainModel, points_mm: np.ndarray, sigma_mm: np.ndarray,
                       ground: np.ndarray, rut: np.ndarray,
                       cfg: TerrainConfig | None = None,
                       berm_mm: float | None = None,
                       hollow: np.ndarray | None = None) -> TerrainModel:
    """The run's ground model refined with the ground points beside the ruts past their
    berms (:func:`past_berm`, :func:`lunarviz.ground.terrain.refine_terrain`): the depth
    reference. When the band would leave fewer than a quarter of the ``ground`` points (a
    ring narrower than the band), the whole ring is used.

    Without a sand ripples' field the nodes near the ruts are not pulled toward the finder's
    surface (:func:`prior_weights`: that surface sags into the ruts, its bridge below the
    ground's), so the bridge rests on the ring alone, and the band is ``BERM_MM`` (the ring's
    points stand above the ground to ~60 mm past a rut's points). With a field the ring's
    residual about it is bridged: there the finder's surface (fitted jointly with the field)
    keeps its pull everywhere and the band is ``BERM_RIPPLES_MM`` (as before: the free bridge
    and the wider band read those floors worse). ``berm_mm`` overrides the band. Beside the
    ``hollow`` points (of the ``rut`` ones: compact depressions, a pothole or a footprint,
    where no wheel pushed a berm up) the band is at most ``HOLLOW_BAND_MM`` (with the wider
    band a real pothole's outline read short of its laser scan: docs/measured.md, "The real
    pothole again").
    """
    g = np.asarray(ground, bool)
    free = model.ripples is None
    band = berm_mm if berm_mm is not None else (BERM_MM if free else BERM_RIPPLES_MM)
    r = np.asarray(rut, bool)
    h = r & np.asarray(hollow, bool) if hollow is not None else np.zeros_like(r)
    past = (past_berm(points_mm, g, r & ~h, model.plane, band)
            & past_berm(points_mm, g, h, model.plane, min(band, HOLLOW_BAND_MM)))
    use = past if past.sum() >= max(20, 0.25 * g.sum()) else g
    return refine_terrain(model, points_mm, sigma_mm, use, cfg or TerrainConfig(),
                          prior_w=prior_weights(model, points_mm, rut) if free else PRIOR_W)


def floor_mask(
    points_mm: np.ndarray,
    plane: Plane,
    candidates: np.ndarray,
    max_slope_deg: float = 8.0,
    radius_mm: float = 20.0,
    k: int = 40,
    min_support: int = 6,
    max_probes: int = 50_000,
) -> np.ndarray:
    """Candidates that lie on a rut floor, not on its walls.

    The overlap rule averages the depth of the rut around a point; wall points (and ground
    points the rut mask took in) would pull that mean toward 0 and turn a 5.8 mm floor's (j)
    into (h). The local surface is fitted (total least squares over up to ``k`` candidates
    within ``radius_mm``) at one probe point per ``radius_mm / 4`` cell of the ground plane
    (at most ``max_probes``, then the nearest probe serves); each candidate takes its cell's
    slope, and is on the floor when that slope is at most
    ``max_slope_deg`` from the ground plane. A probe with fewer than ``min_support``
    neighbours has no known slope: such points are dropped in a dense cloud (they sit at its
    edges) and kept in a sparse one, where most slopes are unknown (sparse feature matches).
    Batched local PCA is written here (numpy); the KD-trees are scipy's.

    Returns:
        (n,) bool.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points_mm, dtype=np.float64)
    out = np.zeros(len(p), bool)
    idx = np.flatnonzero(np.asarray(candidates, bool) & np.isfinite(p).all(axis=1))
    if len(idx) == 0:
        return out
    q = p[idx]
    tree = cKDTree(q, balanced_tree=False)
    # One probe per (radius / 4)-sized cell on the plane; a cell's points take its slope.
    ij = (plane.to_plane_xy(q) // (radius_mm / 4)).astype(np.int64)
    ij -= ij.min(axis=0)
    keys = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    _, probes, cell_of = np.unique(keys, return_index=True, return_inverse=True)
    if len(probes) > max_probes:  # a huge cloud: an evenly spread subset of the cells
        keep = np.unique(np.linspace(0, len(probes) - 1, max_probes).astype(np.int64))
        probes = probes[keep]
    else:
        keep = None
    kk = min(k, len(q))
    dist, nn = tree.query(q[probes], k=kk, distance_upper_bound=radius_mm, workers=-1)
    dist, nn = dist.reshape(len(probes), kk), nn.reshape(len(probes), kk)  # k = 1 gives 1-D
    ok = np.isfinite(dist)
    cnt = ok.sum(axis=1)
    nb = q[np.where(ok, nn, 0)]  # (m, k, 3)
    w = ok[..., None]
    mu = (nb * w).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    r = (nb - mu[:, None, :]) * w
    _, vecs = np.linalg.eigh(np.einsum("mki,mkj->mij", r, r))
    cos = np.abs(vecs[:, :, 0] @ plane.normal)
    slope = np.where(cnt >= min_support, np.degrees(np.arccos(np.clip(cos, 0, 1))), np.nan)
    if keep is None:
        slope = slope[cell_of]
    else:  # every candidate takes its nearest probe's slope
        d1, near = cKDTree(q[probes]).query(q, k=1, workers=-1)
        slope = np.where(d1 <= radius_mm, slope[near], np.nan)
    known = np.isfinite(slope)
    if known.mean() >= 0.5:
        out[idx] = known & (slope <= max_slope_deg)
    else:
        out[idx] = ~(slope > max_slope_deg)
    return out


def measure(
    points_mm,
    ground_mask=None,
    rut_mask=None,
    model: SoilModel | None = None,
    threshold_mm: float = 2.0,
    rut_min_depth_mm: float = 1.0,
    radius_mm: float = 200.0,
    n_neighbours: int = 10,
    rng: np.random.Generator | int | None = 0,
    viewpoint=(0.0, 0.0, 0.0),
    plane: Plane | None = None,
    floor_max_slope_deg: float | None = 8.0,
    rough_limit_mm: float | None = 50.0,
    implausible_factor: float | None = 10.0,
    terrain: TerrainModel | None = None,
    sigma_mm=None,
) -> Measurement:
    """Fit the ground (or take the run's ground model), measure depth and judge the soil of
    every point.

    Args:
        points_mm: (n, 3) points, mm (left-camera frame, or any frame with ``viewpoint``).
        ground_mask: (n,) bool, points known to be undisturbed ground (the rut's surroundings);
            None fits the plane to all points (RANSAC rejects the rut as outliers).
        rut_mask: (n,) bool, points in the rut; None takes points deeper than
            ``rut_min_depth_mm``. The overlap rule's neighbours are the rut points deeper than
            ``rut_min_depth_mm`` on a floor (:func:`floor_mask`, ``floor_max_slope_deg``;
            None skips the slope test).
        model: soil model (default: the paper's).
        threshold_mm: RANSAC inlier distance.
        radius_mm, n_neighbours: the overlap rule.
        rng: seed or generator (RANSAC and the neighbour sampling).
        viewpoint: the plane's normal is turned toward it.
        plane: use this plane instead of fitting one.
        rough_limit_mm, implausible_factor: physically impossible depths (above the ground by
            more than the first, deeper than the second times the model's calibrated range)
            get no state and no hardness (:func:`lunarviz.soil.implausible_depth`).
        terrain: the run's ground model (:mod:`lunarviz.ground.terrain`): depths below it,
            no fit here; the ground points within its band
            (:func:`lunarviz.ground.terrain.ground_inliers`, with ``sigma_mm``) are the
            plane's ``inliers``.
        sigma_mm: (n,) the points' depth sigma (with ``terrain``; None: the band of the
            model's own noise).
    """
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng(rng)
    if terrain is not None:
        depth = terrain.depth_mm(p)
        gm = np.ones(len(p), bool) if ground_mask is None else np.asarray(ground_mask, bool)
        inl = ground_inliers(terrain, depth, gm, sigma_mm)
        r = depth[inl]
        base = terrain.plane
        plane = Plane(base.normal, base.offset_mm, inl,
                      float(np.sqrt(np.mean(r**2))) if r.size else float("nan"),
                      int(inl.sum()), base.threshold_mm)
    elif plane is None:
        fit_pts = p if ground_mask is None else p[np.asarray(ground_mask, bool)]
        plane = fit_plane(fit_pts, threshold_mm=threshold_mm, rng=rng, viewpoint=viewpoint)
        if ground_mask is not None:  # inliers over all points, not only the ground subset
            inl = np.zeros(len(p), bool)
            inl[np.flatnonzero(np.asarray(ground_mask, bool))] = plane.inliers
            plane = Plane(
                plane.normal,
                plane.offset_mm,
                inl,
                plane.rms_mm,
                plane.n_inliers,
                plane.threshold_mm,
            )
    if terrain is None:
        depth = plane.depth_mm(p)
    xy = plane.to_plane_xy(p)
    rut = depth > rut_min_depth_mm if rut_mask is None else np.asarray(rut_mask, bool)
    neighbours = rut & (depth > rut_min_depth_mm)
    if floor_max_slope_deg is not None:
        neighbours = floor_mask(p, plane, neighbours, max_slope_deg=floor_max_slope_deg)
    result = classify(
        depth,
        xy_mm=xy,
        neighbour_mask=neighbours,
        model=model or load_model(),
        radius_mm=radius_mm,
        n_neighbours=n_neighbours,
        rng=rng,
        rough_limit_mm=rough_limit_mm,
        implausible_factor=implausible_factor,
    )
    return Measurement(p, plane, depth, xy, rut, neighbours, result, terrain)
