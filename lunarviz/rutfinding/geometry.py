"""Geometry-first rut finding: ruts are where the surface lies below the ground.

The image cue (the paper's Fig. 4 chain, :mod:`lunarviz.rutfinding.image`) finds a rut where
it is darker, or between a shadowed and a lit wall; on a rover's images (sky in view, a high
sun, real asphalt) it lands on the sky or a random patch. Geometry does not care about light:

1. **Coarse pass** over the whole usable surface (:mod:`lunarviz.rutfinding.surface`): the
   rectified pair downscaled so its longer side is ``work_px`` (~1/4 of a 5 MP frame), SGBM
   within the disparity range the rig can produce, then the slanted-window refinement with a
   small window (:func:`lunarviz.stereo.dense.dense_match`).
2. **Ground model**, fitted once for the run (:func:`lunarviz.ground.terrain.fit_terrain`):
   the reference plane (RANSAC through the coarse points within ``max_range_mm``, refitted
   weighted by 1/sigma^2, :func:`lunarviz.ground.plane.reference_plane`: unweighted, the far
   field tilted it by -0.9 mm near the rover on a horizon view), then the plane, a quadratic
   or a smooth surface over it (``ground_model``, "auto" by default: the plane when its
   residual is within the matcher's noise, else the surface; the choice and why are
   reported), with the rocks that stand on the ground (:mod:`lunarviz.ground.rocks`) kept
   out of it and listed. Every sigma is the matcher's own (the coarse pass's per-pixel
   :func:`lunarviz.stereo.dense.disparity_sigma_px`), never the terrain's relief; the relief
   is reported on its own. The reconstruction refines the same model with the fine points
   beside the ruts and measures every depth below it.
3. **Noise model**: the robust scale of the smoothed coarse depth below the model in range
   bins (the ground's own pixels where the model is not the plane; rocks left out), made
   non-decreasing with range (stereo noise grows at least as Z^2; the coarse far field's
   grows faster); a pixel is significantly below the ground when its smoothed depth exceeds
   ``max(k sigma(Z), rut_min_depth_mm)``, and a rut starts only where sigma(Z) is at most
   ``max_seed_sigma_mm``. The detectable figures of the verdict are the matcher's noise's
   (the same rule with its sigma); the roughness' are reported beside them.
4. **Ruts** = connected regions of such pixels (hysteresis: grown into pixels deeper than
   ``grow`` times that threshold), closed and hole-filled, measured in 3D on the ground
   plane: area, length (principal axis), width (area / length). Elongated regions are
   ``track``s; compact ones of a footprint's size or more are ``depression``s (a footprint, a
   pothole, a crater); the rest is noise. An optional prior (``track_width_mm``) pairs
   parallel tracks of one vehicle.
5. **Image cue** (optional): the paper's chain on the left image; each rut reports the share of
   its pixels the image cue agrees with. It does not move the mask: on the scenes of
   ``bench/bench_rutfind.py`` the image cue alone scores far below the geometry (it fails
   outright under a high sun or a bright sky), and neither adding its pixels near a geometric
   rut nor intersecting with it helps (docs/measured.md).
6. **Edges from the fine pass** (:func:`refine_ruts`, run by :mod:`lunarviz.reconstruct`):
   the fine points' own depths redraw each rut's edges, and a rut they do not confirm is
   dropped. A deep rut's near wall is hidden from the camera and the matcher smears its depth
   step onto the ground in front: there the edge goes back to the step's half height
   (:func:`lunarviz.rutfinding.edges.near_edge_to_step`).

The fine dense pass of :mod:`lunarviz.reconstruct` then runs only on the ruts and their
ground ring.

Libraries: OpenCV (resizing, SGBM via :mod:`lunarviz.stereo.dense`, morphology, components,
contours), numpy. Written here (no library does it): the noise model, the hysteresis on a
range-dependent threshold and the rut shape measures.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..stereo.dense import (SIGMA_SGBM_PX, DenseConfig, dense_match, disparity_sigma_px,
                            smooth_valid)
from ..stereo.infill import InfillConfig, fill_unmatched
from ..errors import GeometryError
from ..ground.plane import Plane, reference_plane
from ..ground.rocks import ImageGrid, fill_holes
from ..ground.terrain import (GROUND_MODELS, TerrainConfig, TerrainModel, fit_terrain,
                              refine_terrain)
from ..ground.ripples import RippleFitConfig
from .dropped import (below_noise_records, bridged_records, joined, narrow_records,
                      open_records, short_records)
from .edges import floor_edge, near_edge_to_step
from .lines import track_corridors
from .noise import median_at, noise_at, noise_bins
from .outlines import rut_outline_uv, to_original_mask
from .straightedge import lengthwise_dip
from .ripples import ripple_ground
from .surface import SurfaceConfig, SurfaceMask, usable_surface
from ..stereo.triangulate import triangulate_disparity

log = logging.getLogger(__name__)

COARSE_DENSE = DenseConfig(window=11, start_smooth=7, blur_schedule=(1.0, 0.0), iterations=4,
                           converge_px=0.03, margin_px=0, sgbm_band=96)


@dataclass(frozen=True)
class RutFindConfig:
    """Parameters of the geometry-first rut finder (``[reconstruct.rutfind]`` in session.toml).

    Attributes:
        work_px: longer side of the coarse pass's images (px).
        max_range_mm: the ground model is fitted to, and ruts are looked for among, points
            within this range of the camera (beyond it this rig's depth noise is centimetres).
        ground_model: the ground model (:mod:`lunarviz.ground.terrain`): "plane",
            "quadratic", "surface" or "auto" (default: the plane when the ground's residual
            about it is within the matcher's noise, else the surface; the choice and why are
            reported).
        k_sigma: a pixel is below the ground when its smoothed depth exceeds k sigma(Z).
        grow: hysteresis: a rut grows into neighbouring pixels deeper than this fraction of the
            threshold (its walls, down to the zero crossing).
        fine_grow: the same for the fine pass's redrawing of the edges (1: none). Stereo
            smears a depth step (an occluded rut wall seen at a grazing angle) over half a
            matching window; below the full threshold that smear is most of what grows.
        fine_erode: peel one grid cell off every side of the redrawn ruts: on the 24-scene
            bench it raises the point precision but lowers the mask's overlap with the truth
            (the walls go too). Off by default.
        fine_erode_near: peel this many grid cells off the side of each rut that faces the
            camera (below it in the image), where the occluded near wall's smear spills onto
            the ground (the default 2 raises the point precision and the worst scene's
            overlap with the truth; 0: none).
        near_edge_step: where a rut's floor is deep, its near wall is hidden and the matcher
            smears the depth step there over most of a window onto the ground in front: the
            near edge goes back to where the depth reaches this fraction of the floor's (0.5:
            an averaged step's half height, where the step is; 0: off). It mends the deep horizon
            pothole of the 24-scene bench and leaves the other scenes as they were.
        near_edge_min_depth: ... where the floor is at least this many detection thresholds
            deep (a shallow rut's walls are seen and its smear stays mostly below the
            threshold). Chosen on the bench, and not scale-free: 8 lowered IoU by 0.010 on a
            yawed track scene; 16 left the bench pothole at 0.979 but a scale-0.25 one at
            0.746 (12: 0.851, off: 0.658), where the threshold is larger against the floor.
        near_edge_reach_px: how far into the rut (rectified px) the near edge may move, and
            how far behind it the floor is looked for (about one fine matching window).
        fine_edge_floor: beside a track, a fine cell shallower than this fraction of the local
            floor (the deepest depth within ``fine_edge_reach_px``) is the blurred wall's tail,
            not rut (:func:`lunarviz.rutfinding.edges.floor_edge`; 0: off).
        smooth_px: side of the box that smooths the coarse depth (coarse pixels).
        min_track_length_mm: shortest track (a crater cut by the image border can look
            elongated over 400-450 mm; a wheel track in view is longer), or ``view_span`` of
            the measured ground's extent along the region's axis where the view is shorter
            (a narrow camera's footprint, a Mastcam-Z view half a metre long).
        view_span: see ``min_track_length_mm``.
        min_elongation: length / width of a track.
        min_track_snr: a track's median depth must reach this many times the matcher's median
            depth sigma along it (the ones that do not are counted in the report's
            ``noise.tracks_below_noise``; 0: off), and a compact depression's over it (both
            become ``below_noise`` dropped records).
        min_track_wheel_share: with a wheel width known (``terrain.wheel_width_mm`` from the
            ``[rover]`` table, or ``wheel_width_mm``), a track narrower than this share of it
            is not that wheel's rut (a rigid wheel sinks over its whole width: sand between
            slabs, a narrower groove) and is not reported (a ``narrow`` dropped record; 0:
            off). No wheel known: no such rule.
        min_depression_dip: a compact depression's floor must lie this share of its depth
            below a straightedge along its long axis, onto the ground beyond its ends
            (:mod:`lunarviz.rutfinding.straightedge`): the sand between two slabs dips
            below the smooth ground model but goes on at the floor's level along the gap
            (an ``open`` dropped record; 0: off).
        depression_core_share: a region deep enough for a depression but neither a
            depression (too elongated) nor a track (too short) is classed again as its core
            alone: the connected part around its deepest point deeper than this share of its
            maximum depth (a real pothole in a shallow dish of the road, seen in a narrow
            strip, grows along the strip at a 1 mm threshold; 0: off).
        min_depression_area_mm2: smallest compact depression reported (a boot print is
            ~30 000 mm^2, a 62 mm bowl 3 000 mm^2; smaller dips are the ground's roughness
            or noise).
        min_depression_depth_mm: a compact depression must reach this deep (and twice its
            threshold): the demo's undisturbed ground has 1-2 mm dips 100 mm across, a boot
            print is 5-25 mm deep, a crater's bowl a fifth of its radius.
        min_seed_px: a region needs this many coarse pixels above the full threshold.
        min_rut_points: a rut the fine pass confirms with fewer points is dropped.
        max_seed_sigma_mm: a rut starts only where the coarse depth noise is at most this (3
            sigma = 6 mm: the demo rig reaches it at ~3.3 m on a horizon view at scale 0.5,
            farther at full scale); it may grow beyond.
        track_width_mm: optional prior: the distance between the wheel tracks of the rover
            (centre to centre); parallel tracks this far apart (+- wheel_width_mm) are paired.
        wheel_width_mm: optional prior: the wheel width (the pairing tolerance; default 150).
        image_cue: run the paper's image chain too and report each rut's agreement with it.
        surface: the usable-surface mask's parameters.
        dense: the coarse pass's dense matching.
        terrain: the ground model's parameters (``[reconstruct.rutfind.terrain]``).
        infill: the second, local pass over the coarse pass's holes inside the ground
            (:mod:`lunarviz.stereo.infill`); what it cannot match either is reported.
        ripples: on a surface model, the sand ripples' periodic field, fitted and made part
            of the ground (:mod:`lunarviz.rutfinding.ripples`; ``[reconstruct.rutfind.
            ripples]``; ``n_angles = 0``: off).
    """

    work_px: int = 680
    max_range_mm: float = 8000.0
    ground_model: str = "auto"
    k_sigma: float = 3.0
    grow: float = 0.5
    fine_grow: float = 1.0
    fine_erode: bool = False
    fine_erode_near: int = 2
    near_edge_step: float = 0.5
    near_edge_min_depth: float = 12.0
    near_edge_reach_px: int = 24
    fine_edge_floor: float = 0.3
    fine_edge_reach_px: int = 32
    smooth_px: int = 5
    min_track_length_mm: float = 600.0
    view_span: float = 0.8
    min_elongation: float = 3.0
    min_track_snr: float = 3.0
    min_track_wheel_share: float = 0.6
    min_depression_area_mm2: float = 3000.0
    min_depression_depth_mm: float = 3.0
    min_depression_dip: float = 0.5
    depression_core_share: float = 0.1
    min_seed_px: int = 12
    min_rut_points: int = 50
    max_seed_sigma_mm: float = 2.0
    track_width_mm: float | None = None
    wheel_width_mm: float | None = None
    image_cue: bool = True
    surface: SurfaceConfig = SurfaceConfig()
    dense: DenseConfig = COARSE_DENSE
    infill: InfillConfig = InfillConfig()
    terrain: TerrainConfig = TerrainConfig()
    ripples: RippleFitConfig = RippleFitConfig()


@dataclass(frozen=True)
class Rut:
    """One rut (a wheel track or a compact depression).

    Attributes:
        id: 1.. in order of decreasing area.
        kind: "track" or "depression".
        area_mm2, length_mm, width_mm: on the ground plane.
        depth_mm: statistics of the coarse depth (median, p95, max, mean), mm.
        n_px: coarse pixels.
        centreline_mm: (m, 3) left-camera frame polyline on the rut floor (one point for a
            depression).
        outline_uv: list of (k, 2) closed polygons in the ORIGINAL left image (pixels).
        image_cue_agreement: share of its pixels the image cue marks too (None: not run).
        pair: id of the parallel track paired with it by the track-width prior, or None.
    """

    id: int
    kind: str
    area_mm2: float
    length_mm: float
    width_mm: float
    depth_mm: dict
    n_px: int
    centreline_mm: np.ndarray
    outline_uv: list
    image_cue_agreement: float | None = None
    pair: int | None = None

    def as_dict(self) -> dict:
        return {
            "id": self.id, "kind": self.kind, "area_mm2": round(self.area_mm2, 1),
            "length_mm": round(self.length_mm, 1), "width_mm": round(self.width_mm, 1),
            "depth_mm": {k: round(v, 3) for k, v in self.depth_mm.items()},
            "n_px_coarse": self.n_px,
            "centreline_mm": np.round(self.centreline_mm, 2).tolist(),
            "outline_uv": [np.round(p, 1).tolist() for p in self.outline_uv],
            "image_cue_agreement": (None if self.image_cue_agreement is None
                                    else round(self.image_cue_agreement, 3)),
            "pair": self.pair,
        }


@dataclass(frozen=True)
class RutFinding:
    """What the coarse pass found.

    Attributes:
        labels: (h_r, w_r) int32 at full rectified resolution: 0 none, k = rut id k.
        ruts: the :class:`Rut` records.
        surface: the usable surface (full rectified resolution).
        plane: the ground plane (left-camera frame).
        report: numbers for report.json (coarse size, disparity ranges, ground model, noise
            model, counts, timings).
        depth: (hc, wc) float32 coarse depth below the ground model (debug image).
        scale: coarse / full rectified scale.
        coarse_xy: (m, 2) full-resolution rectified positions of the coarse matches.
        coarse_disparity: (m,) their disparities (full-resolution px).
        terrain: the ground model (:class:`lunarviz.ground.terrain.TerrainModel`), fitted
            once here; the reconstruction refines it with the fine points.
        rocks: the :class:`lunarviz.ground.rocks.Rock` records.
        rock_labels: (h_r, w_r) int32 rock id per rectified pixel (0: none).
        coarse_sigma_d: (m,) the coarse matches' disparity sigma (full-resolution px, the
            matcher's own: :func:`lunarviz.stereo.dense.disparity_sigma_px`).
        coarse_points_mm, coarse_ray_shift_mm: (m, 3) the coarse matches triangulated (left-
            camera frame) and their shift per +1 sigma of disparity (the surface context,
            :mod:`lunarviz.ground.context`, reuses them), or None.
    """

    labels: np.ndarray
    ruts: tuple[Rut, ...]
    surface: SurfaceMask
    plane: Plane
    report: dict
    depth: np.ndarray = field(repr=False)
    scale: float = 1.0
    coarse_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    coarse_disparity: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    terrain: TerrainModel | None = None
    rocks: tuple = ()
    rock_labels: np.ndarray | None = field(default=None, repr=False)
    coarse_sigma_d: np.ndarray | None = field(default=None, repr=False)
    coarse_points_mm: np.ndarray | None = field(default=None, repr=False)
    coarse_ray_shift_mm: np.ndarray | None = field(default=None, repr=False)

    @property
    def mask(self) -> np.ndarray:
        return self.labels > 0


def _smooth(d: np.ndarray, ok: np.ndarray, k: int, min_share: float = 0.4) -> np.ndarray:
    """:func:`lunarviz.stereo.dense.smooth_valid` with the image edge reflected (a rut reaching the
    border keeps its depth there)."""
    return smooth_valid(d, ok, k, min_share, border=cv2.BORDER_REFLECT_101)


def _mad(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(1.4826 * np.median(np.abs(v - np.median(v)))) if v.size else math.nan


def find_ruts(rect, rl: np.ndarray, rr: np.ndarray, cfg: RutFindConfig | None = None,
              rut_min_depth_mm: float = 1.0, image_cue_mask: np.ndarray | None = None,
              rng: int | np.random.Generator | None = 0) -> RutFinding:
    """Find the ruts of a rectified pair from geometry.

    Args:
        rect: the :class:`lunarviz.stereo.rectify.Rectification` (metric).
        rl, rr: (h_r, w_r) rectified grey images (uint8).
        cfg: :class:`RutFindConfig`.
        rut_min_depth_mm: the shallowest rut reported (``ReconstructConfig.rut_min_depth_mm``).
        image_cue_mask: optional (h_r, w_r) bool image-cue rut mask in rectified pixels.
        rng: seed of the RANSAC ground fit.

    Returns:
        :class:`RutFinding`.

    Raises:
        GeometryError: no usable surface, or too few coarse points for a ground model.
    """
    cfg = cfg or RutFindConfig()
    if cfg.ground_model not in GROUND_MODELS:
        raise GeometryError(f"ground_model {cfg.ground_model!r}: expected one of "
                            f"{', '.join(GROUND_MODELS)}")
    if not rect.metric:
        raise GeometryError("geometry-first rut finding needs a metric rectification "
                            "(a calibration file)")
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    h, w = rl.shape[:2]
    surface = usable_surface(rl, rect.valid_mask("left"), cfg.surface)
    if surface.fractions["usable"] < 0.02:
        raise GeometryError(f"only {100 * surface.fractions['usable']:.1f} % of the left image "
                            f"is usable surface (no signal {surface.fractions['no_signal']:.2f}, "
                            f"saturated {surface.fractions['saturated']:.2f}, textureless "
                            f"{surface.fractions['textureless']:.2f})")
    t["surface"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    s = min(1.0, cfg.work_px / max(h, w))
    ls = cv2.resize(rl, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rl
    rs = cv2.resize(rr, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rr
    hc, wc = ls.shape[:2]
    us = cv2.resize(surface.usable.astype(np.uint8), (wc, hc),
                    interpolation=cv2.INTER_NEAREST) > 0
    lo, hi = rect.disparity_bounds
    bounds_c = (lo * s, hi * s)
    dm = dense_match(ls, rs, us, cfg.dense, bounds=bounds_c, surface=us)
    t["coarse_dense"] = time.perf_counter() - t0
    # holes inside the ground (a pothole's shadowed interior): a second, local pass
    fill = fill_unmatched(ls, rs, dm, dm.refined & us, us, cfg.infill, cfg.dense,
                          bounds=bounds_c, rect=rect, scale=s, stage="coarse")
    dm = fill.after
    t["infill"] = fill.timings["infill"]

    t0 = time.perf_counter()
    ok = fill.matched & us
    ys, xs = np.nonzero(ok)
    if len(xs) < 200:
        raise GeometryError(f"the coarse pass matched only {len(xs)} pixels of the usable "
                            f"surface: no ground to measure")
    d = dm.disparity[ys, xs].astype(np.float64)
    X = (xs + 0.5) / s - 0.5
    Y = (ys + 0.5) / s - 0.5
    # the matcher's own disparity sigma per coarse pixel (full-resolution px): the ground
    # model's noise (never the terrain's relief)
    P1c = np.diag([s, s, 1.0]) @ np.asarray(rect.P1, float)
    sig_d = disparity_sigma_px(dm, P1c, cfg.dense.window, (xs, ys)).astype(np.float64) / s
    sig_d = np.where(np.isfinite(sig_d), sig_d, SIGMA_SGBM_PX / s)
    tri = triangulate_disparity(rect.P1, rect.P2, X, Y, d / s, sigma_d_px=sig_d,
                                max_reproj_px=math.inf, R1=rect.R1)
    P = tri.points_mm
    rng_ = np.linalg.norm(P, axis=1)
    good = np.isfinite(P).all(axis=1) & (tri.z_mm > 0)
    near = good & (rng_ <= cfg.max_range_mm)
    if near.sum() < 200:
        near = good
    # noise at the median range, first guess from the refinement's own sigma
    z_med = float(np.median(tri.z_mm[near]))
    fb = abs(float(rect.P2[0, 3]) - float(rect.P1[0, 3]))
    sig_px = dm.sigma_px[ys, xs]
    sig_guess = float(np.nanmedian(sig_px)) if np.isfinite(sig_px).any() else 0.05
    thr0 = max(2.0, 4.0 * z_med**2 * max(sig_guess, 0.02) / s / fb)
    gen = np.random.default_rng(rng)
    plane, inl, a_raw = reference_plane(P, tri.z_mm, near, thr0, gen)
    # the ground model, once: the surface tells ground from rut and rock; the model (or the
    # "auto" choice) is what depths are measured below
    R1 = np.eye(3) if rect.R1 is None else np.asarray(rect.R1, float)
    fc = float((np.asarray(rect.P1, float)[:, :3] @ R1.T)[0, 0]) * s  # coarse focal length
    cos = np.abs(P @ plane.normal) / np.maximum(rng_, 1e-9)
    foot = (P[:, 2] / fc) ** 2 / np.maximum(cos, 0.05)  # mm^2 per coarse pixel
    grid = ImageGrid(ys, xs, (hc, wc), np.where(good, foot, np.nan))
    plane_0, sig_0 = plane, tri.sigma_along_mm(plane.normal)  # (plane is refitted below)

    def fit_ground(tcfg: TerrainConfig):
        return fit_terrain(P, sig_0, plane_0, near, cfg.ground_model, tcfg, grid)

    fit = fit_ground(cfg.terrain)
    unclosed: dict = {}  # the ground without the wide ruts' closing, fitted when asked for

    def unclosed_depth() -> np.ndarray:
        """(hc, wc) depth below the ground model fitted without the envelope's closing: a
        hollow the closing bridged that is a hollow against this ground too is one in the
        ground, not the gap between higher slabs."""
        if "D" not in unclosed:
            f0 = fit_ground(replace(cfg.terrain, close_mm=0.0, k_below=TerrainConfig().k_below))
            unclosed["D"] = np.full((hc, wc), np.nan)
            unclosed["D"][ys, xs] = np.where(good, f0.depth_mm, np.nan)
        return unclosed["D"]
    terrain = fit.model
    rock_c = fit.rock_labels if fit.rock_labels is not None else np.zeros((hc, wc), np.int32)
    if terrain.kind == "plane" and terrain.plane is plane:
        depth_pts = plane.depth_mm(P)  # the reference plane as it was: its 3-sigma ground
    else:
        plane = terrain.plane
        depth_pts = terrain.depth_mm(P)
        inl = fit.ground & near
    inl &= ~fit.rock
    xy = plane.to_plane_xy(P)
    model = terrain.kind
    mad_plane = _mad(plane.depth_mm(P)[inl])
    t["ground"] = time.perf_counter() - t0
    wheel_mm = cfg.terrain.wheel_width_mm or cfg.wheel_width_mm  # the wheel, if one is known

    t0 = time.perf_counter()
    sig_n = tri.sigma_along_mm(plane.normal)
    D_plane = np.full((hc, wc), np.nan, np.float32)  # depth below the plane (the straightedge)
    D_plane[ys, xs] = np.where(good, plane.depth_mm(P), np.nan)

    def detect(depth_pts, inl):
        """The noise model and the rut candidates below the ground model (coarse grid)."""
        D = np.full((hc, wc), np.nan, np.float32)
        Z = np.full((hc, wc), np.nan, np.float32)
        D[ys, xs] = np.where(good, depth_pts, np.nan)
        Z[ys, xs] = np.where(good, tri.z_mm, np.nan)
        okD = np.isfinite(D)
        k = max(1, int(cfg.smooth_px) | 1)
        Ds = _smooth(D, okD, k)
        Zs = _smooth(Z, okD, k)
        ground_px = np.zeros((hc, wc), bool)
        ground_px[ys[inl], xs[inl]] = True
        # the noise by range, robust over every matched pixel within max_range (the ruts are a
        # minority of each range bin): the ground's own inlier set would truncate the far tails
        in_range = np.isfinite(Ds) & (Zs <= cfg.max_range_mm) & (rock_c == 0)
        gsel = ground_px & np.isfinite(Ds)
        a = _mad(Ds[gsel] / Zs[gsel] ** 2) if gsel.sum() >= 50 else a_raw
        if not math.isfinite(a) or a <= 0:
            a = a_raw
        # the ground's own pixels (a rock's unflagged margin is no noise; wide ruts, a third
        # of the view, would inflate it)
        if model != "plane" or cfg.terrain.close_mm > 0:
            g_img = np.zeros((hc, wc), bool)
            g_img[ys[inl], xs[inl]] = True
            bins_at = in_range & (cv2.dilate(g_img.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
        else:
            bins_at = in_range
        z_bins, s_bins = noise_bins(Zs[bins_at], Ds[bins_at], a)
        m_bins = median_at(tri.z_mm[inl], sig_n[inl], z_bins)
        sigma = noise_at(Zs, z_bins, s_bins)
        m_sig = noise_at(Zs, z_bins, np.maximum.accumulate(np.nan_to_num(m_bins, nan=np.inf)))
        thr = np.maximum(cfg.k_sigma * sigma, rut_min_depth_mm)
        fin = in_range  # no rut is looked for beyond max_range (sigma there is centimetres)
        # a rut starts only where the noise lets a few-mm rut be told from it; it may grow
        # beyond (a track running into the far field), but correlated far-field noise blobs of
        # 10 mm at 6 m (sigma 5 mm) cannot start one
        can_start = fin & (sigma <= cfg.max_seed_sigma_mm)
        seed = can_start & (Ds > thr)
        low = fin & (Ds > cfg.grow * thr)
        seed = cv2.morphologyEx(seed.astype(np.uint8), cv2.MORPH_OPEN,
                                np.ones((2, 2), np.uint8)) > 0
        n, lab = cv2.connectedComponents(low.astype(np.uint8), connectivity=8)
        if n > 1:
            cnt = np.bincount(lab[seed], minlength=n)
            keep = cnt >= cfg.min_seed_px
            keep[0] = False
            region = keep[lab]
        else:
            region = np.zeros((hc, wc), bool)
        # close small gaps (unmatched pixels, noise) and fill holes
        region = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_CLOSE,
                                  cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
        region &= us
        region = fill_holes(region)

        # measure the regions in 3D
        nrm = plane.normal
        n, lab, stats, _ = cv2.connectedComponentsWithStats(region.astype(np.uint8), connectivity=8)
        Pimg = np.full((hc, wc, 3), np.nan, np.float32)
        Pimg[ys, xs] = P
        XYimg = np.full((hc, wc, 2), np.nan, np.float32)
        XYimg[ys, xs] = xy
        cands, short = [], []
        q_all = XYimg[np.isfinite(XYimg).all(axis=2)].astype(np.float64)

        def matcher_sigma(sel) -> float:
            """The matcher's median depth sigma over a candidate's coarse pixels."""
            ms = m_sig[sel]
            return float(np.median(ms[np.isfinite(ms)])) if np.isfinite(ms).any() else math.nan

        comps = [(lab == i, False) for i in range(1, n)]
        while comps:
            comp, cored = comps.pop(0)
            sel = comp & okD
            if sel.sum() < cfg.min_seed_px:
                continue
            Pi = Pimg[sel].astype(np.float64)
            ri = np.linalg.norm(Pi, axis=1)
            cos = np.abs(Pi @ nrm) / np.maximum(ri, 1e-9)
            foot = (Pi[:, 2] / fc) ** 2 / np.maximum(cos, 0.05)  # mm^2 per coarse pixel
            area = float(np.median(foot) * comp.sum())
            q = XYimg[sel].astype(np.float64)
            mu = q.mean(axis=0)
            _, vecs = np.linalg.eigh(np.cov((q - mu).T))
            major = vecs[:, 1]
            t_ = (q - mu) @ major
            lo_t, hi_t = np.percentile(t_, [1, 99])
            length = float(max(hi_t - lo_t, 1.0))
            width = area / length
            dd = Ds[sel]
            dd = dd[np.isfinite(dd)]
            depth = {"median": float(np.median(D[sel])), "p95": float(np.percentile(D[sel], 95)),
                     "max": float(np.max(dd)) if dd.size else math.nan,
                     "mean": float(np.mean(D[sel]))}
            elong = length / max(width, 1e-6)
            # only a few times the matcher's own noise there deep (a track or a compact
            # hollow alike): not reported
            msig = matcher_sigma(sel)
            faint = depth["median"] < cfg.min_track_snr * msig
            # deep and large enough for a compact depression (whatever its shape)
            hollow = (area >= cfg.min_depression_area_mm2 and depth["max"] >= max(
                cfg.min_depression_depth_mm, 2.0 * float(np.nanmedian(thr[sel]))))
            min_len = (track_min_length(cfg, q_all, major) if length < cfg.min_track_length_mm
                       and elong >= cfg.min_elongation else cfg.min_track_length_mm)
            if elong >= cfg.min_elongation and length >= min_len:
                kind = "track"
                # why a track is not reported (a `dropped` record, but left out of the ground
                # fits like the rest; "": reported): within the noise, or much narrower than a
                # known wheel (which sinks over its whole width)
                why = ("below_noise" if faint else
                       "narrow" if wheel_mm and width < cfg.min_track_wheel_share * wheel_mm
                       else "")
            elif hollow and elong < cfg.min_elongation:
                kind = "depression"
                # within the noise, as a track; or: the wide ruts' start closed every valley
                # narrower than close_mm, so a compact hollow that narrow may be the gap
                # between higher ground (sand between slabs), claimed only if it is one below
                # the ground fitted without the closing too (else a `dropped` record)
                why = "below_noise" if faint else (
                    "bridged" if (cfg.terrain.close_mm > 0 and width < cfg.terrain.close_mm
                                  and not np.nanmedian(unclosed_depth()[sel])
                                  > float(np.nanmedian(thr[sel]))) else "")
            else:
                if hollow and cfg.depression_core_share > 0 and not cored:
                    # its deep core alone, classed again (a pothole in a shallow dish of
                    # the ground: the dish drew the region out)
                    deep_px = comp & (Ds > cfg.depression_core_share * depth["max"])
                    _, cl = cv2.connectedComponents(deep_px.astype(np.uint8), connectivity=8)
                    iy, ix = np.unravel_index(np.nanargmax(np.where(comp, Ds, -np.inf)),
                                              comp.shape)
                    core = cl == cl[iy, ix]
                    if cl[iy, ix] > 0 and core.sum() < comp.sum():
                        comps.insert(0, (core, True))
                        continue
                if hollow:
                    # deep enough for a depression but too elongated for one, too short for
                    # a track: neither reported nor left out, but never silent (a record)
                    short.append(dict(comp=comp, area=area, length=length, width=width,
                                      depth=depth, n_px=int(comp.sum()), min_len=min_len,
                                      range_mm=float(np.median(ri))))
                continue
            # centreline: median floor position in bins along the principal axis
            nb = max(2, min(40, int(length // 50))) if kind == "track" else 1
            edges = np.linspace(lo_t, hi_t, nb + 1)
            line = []
            for b in range(nb):
                m = (t_ >= edges[b]) & (t_ <= edges[b + 1])
                if m.sum() >= 3:
                    line.append(np.median(Pi[m], axis=0))
            cands.append(dict(comp=comp, kind=kind, why=why, area=area, length=length,
                              width=width, depth=depth, n_px=int(comp.sum()), q=q, msig=msig,
                              range_mm=float(np.median(ri)), span=(lo_t, hi_t),
                              line=np.array(line).reshape(-1, 3), major=major, mu=mu))
        if cfg.min_depression_dip > 0:  # open along its axis: the sand between slabs
            taken = (rock_c > 0) | np.any([c["comp"] for c in cands], axis=0)
            for c in (c for c in cands if c["kind"] == "depression" and not c["why"]):
                c["dip"] = lengthwise_dip(c["comp"], XYimg, D_plane, c["mu"], c["major"],
                                          c["span"], c["width"], taken)
                if c["dip"] < cfg.min_depression_dip * c["depth"]["median"]:
                    c["why"] = "open"
        cands.sort(key=lambda c: -c["area"])
        return dict(D=D, Ds=Ds, cands=cands, z_bins=z_bins, s_bins=s_bins, m_bins=m_bins,
                    m_sig=m_sig, a=a, can_start=can_start, fin=fin, short=short)

    det = detect(depth_pts, inl)
    base, out_c = terrain, np.zeros((hc, wc), bool)
    rounds = cfg.terrain.detail_rounds if model == "surface" and cfg.terrain.detail_mm else 0
    rip_rep: dict = {"used": False}
    start_h = None

    def leave_out(cands) -> np.ndarray:
        """The ruts found (dilated) and the corridors of the tracks among them, prolonged
        (the finer ground bridges them from the ground beside them)."""
        f = np.zeros((hc, wc), np.uint8)
        for c in cands:
            f[c["comp"]] = 1
        f = cv2.dilate(f, np.ones((5, 5), np.uint8))
        corr = track_corridors(xy, [c["q"] for c in cands if c["kind"] == "track"]) & good
        f[ys[corr], xs[corr]] = 1
        return f > 0

    if rounds and cfg.ripples.n_angles > 0:
        # the sand ripples' periodic field made part of the ground, fitted away from the
        # ruts seen (:mod:`lunarviz.rutfinding.ripples`), and the ruts looked for below it
        t_r, seen = time.perf_counter(), good & near & ~fit.rock & det["fin"][ys, xs] & (
            det["m_sig"][ys, xs] <= cfg.max_seed_sigma_mm)
        base, det, rip_rep = ripple_ground(base, P, sig_n, xy, fit.ground & near, seen, ys, xs,
                                           det, detect, leave_out, cfg.ripples, cfg.terrain, inl)
        terrain, depth_pts = base, base.depth_mm(P)
        t["ripples"] = time.perf_counter() - t_r
    for _ in range(rounds):
        # the surface again, finer (sand ripples, a rut's own undulating ground), with every
        # rut found so far left out: it bridges them from the ground beside them; again
        # while a finer ground shows ruts the coarser one hid
        found = leave_out(det["cands"])
        if _ and not (found & ~out_c).any():
            break
        out_c |= found
        keep_g = fit.ground & ~out_c[ys, xs]
        terrain = refine_terrain(base, P, sig_n, keep_g, cfg.terrain,
                                 smooth_mm=cfg.terrain.detail_mm, stat="detail",
                                 start_mm=start_h)
        depth_pts = terrain.depth_mm(P)
        inl = keep_g & near
        det = detect(depth_pts, inl)
    Ds = det["Ds"]
    # the candidates reported, and those not (`why`: within the noise, narrower than the
    # wheel, bridged by the closed envelope, open at their ends)
    cands, noisy = ([c for c in det["cands"] if bool(c["why"]) == q] for q in (False, True))
    z_bins, s_bins, m_bins, m_sig, a = (det[k] for k in ("z_bins", "s_bins", "m_bins",
                                                          "m_sig", "a"))
    can_start, fin = det["can_start"], det["fin"]

    def full(img_c: np.ndarray) -> np.ndarray:  # a coarse image at full resolution
        return cv2.resize(img_c, (w, h), interpolation=cv2.INTER_NEAREST) if s < 1 else img_c

    labels_c = np.zeros((hc, wc), np.int32)
    for j, c in enumerate(cands, start=1):
        labels_c[c["comp"]] = j
    labels = np.where(surface.usable, full(labels_c), 0).astype(np.int32)
    # the outlines of the candidates not reported (the dropped records')
    noisy, short = ([{**c, "outline_uv": rut_outline_uv(
        rect, surface.usable & (full(c["comp"].astype(np.uint8)) > 0))} for c in group]
        for group in (noisy, det["short"]))
    rock_labels = np.where(surface.usable & (labels == 0), full(rock_c), 0).astype(np.int32)
    pairs = _pair_tracks(cands, cfg)
    ruts = []
    for j, c in enumerate(cands, start=1):
        agree = None
        if image_cue_mask is not None:
            m = labels == j
            agree = float(image_cue_mask[m].mean()) if m.any() else 0.0
        ruts.append(Rut(
            id=j, kind=c["kind"], area_mm2=c["area"], length_mm=c["length"],
            width_mm=c["width"], depth_mm=c["depth"], n_px=c["n_px"],
            centreline_mm=c["line"], outline_uv=rut_outline_uv(rect, labels == j),
            image_cue_agreement=agree, pair=pairs.get(j)))
    t["ruts"] = time.perf_counter() - t0 - t.get("ripples", 0.0)
    report = {
        "method": "geometry",
        "coarse": {"scale": round(s, 4), "size": [wc, hc],
                   "disparity_bounds_px": [round(lo, 2), round(hi, 2)],
                   "disparity_range_px": [round(v / s, 2) for v in dm.disparity_range],
                   "matched_px": int(len(xs)), "usable_px": int(us.sum())},
        "surface": {**{k: round(v, 4) for k, v in surface.fractions.items()},
                    "texture_dn": {k: round(v, 3) for k, v in surface.texture_dn.items()}},
        "ground_model": model,
        "ground": {"normal": [float(v) for v in plane.normal],
                   "offset_mm": float(plane.offset_mm), "threshold_mm": round(thr0, 3),
                   "inlier_fraction": round(float(inl.sum() / max(near.sum(), 1)), 4),
                   "rms_mm": round(float(plane.rms_mm), 4),
                   "mad_mm": round(mad_plane, 4),
                   "quadratic_mm": (None if terrain.quad is None
                                    else [float(v) for v in terrain.quad])},
        "terrain": terrain.as_dict(),
        "ripples": rip_rep,
        "rocks": [r.as_dict(rut_outline_uv(rect, rock_labels == r.id)) for r in fit.rocks],
        "noise": {"model": "sigma(Z): robust scale (1.4826 median |depth|) of the smoothed "
                           "coarse depth below the ground model in range bins (rocks left "
                           "out), non-decreasing, Z^2 beyond (the rut threshold: noise and "
                           "the roughness the model does not follow); matcher_sigma_mm: the "
                           "matcher's own median depth sigma of the ground in the same bins "
                           "(the detectable figures)",
                  "range_mm": [round(float(v), 1) for v in z_bins],
                  "sigma_mm": [round(float(v), 4) for v in s_bins],
                  "matcher_sigma_mm": [round(float(v), 4) for v in m_bins],
                  "a_per_mm": a, "sigma_mm_at_2m": float(noise_at(np.array([2000.0]), z_bins,
                                                                   s_bins)[0]),
                  "k_sigma": cfg.k_sigma,
                  "tracks_below_noise": sum(c["why"] == "below_noise" and c["kind"] == "track"
                                            for c in noisy),
                  # where the matcher's noise lets a rut be told and the finder lets one
                  # start (the ground's scale about its model within the same bound: ruts
                  # the model follows widen it), and the shallowest one the matcher's noise
                  # lets it tell there (the verdict's figures; the relief's on their own)
                  "detectable_fraction": round(float(
                      (can_start & (m_sig <= cfg.max_seed_sigma_mm)).sum()
                      / max(fin.sum(), 1)), 4),
                  "matcher_detectable_fraction": round(float(
                      (fin & (m_sig <= cfg.max_seed_sigma_mm)).sum() / max(fin.sum(), 1)), 4),
                  "min_detectable_depth_mm": round(float(max(cfg.k_sigma * m_bins[0],
                                                             rut_min_depth_mm)), 3),
                  # the same with the ground's own roughness about the model (what a rut
                  # must stand out of pixel by pixel here: relief, reported on its own)
                  "relief_detectable_fraction": round(float(can_start.sum()
                                                            / max(fin.sum(), 1)), 4),
                  "relief_min_detectable_depth_mm": round(float(max(
                      cfg.k_sigma * s_bins[0], rut_min_depth_mm)), 3)},
        "n_tracks": sum(r.kind == "track" for r in ruts),
        "n_depressions": sum(r.kind == "depression" for r in ruts),
        "infill": fill.report(),
        "unmeasured": [u.as_dict() for u in fill.unmeasured],
        "dropped": joined(  # the fine pass adds its own
            below_noise_records([c for c in noisy if c["why"] == "below_noise"],
                                cfg.min_track_snr),
            narrow_records([c for c in noisy if c["why"] == "narrow"], wheel_mm,
                           cfg.min_track_wheel_share),
            bridged_records([c for c in noisy if c["why"] == "bridged"],
                            cfg.terrain.close_mm),
            open_records([c for c in noisy if c["why"] == "open"], cfg.min_depression_dip),
            short_records(short, cfg.min_elongation)),
        "timings_s": {k: round(v, 4) for k, v in t.items()},
    }
    return RutFinding(labels=labels, ruts=tuple(ruts), surface=surface, plane=plane,
                      report=report, depth=Ds, scale=s,
                      coarse_xy=np.column_stack([X, Y])[good], coarse_disparity=(d / s)[good],
                      terrain=terrain, rocks=fit.rocks, rock_labels=rock_labels,
                      coarse_sigma_d=sig_d[good], coarse_points_mm=P[good],
                      coarse_ray_shift_mm=tri.ray_shift_mm[good])


def refine_ruts(xy: np.ndarray, depth_mm: np.ndarray, z_mm: np.ndarray, ground: np.ndarray,
                labels_r: np.ndarray, region_r: np.ndarray, stride: int,
                cfg: RutFindConfig | None = None, rut_min_depth_mm: float = 1.0,
                tracks=None, coarse_noise=None) -> tuple[np.ndarray, np.ndarray]:
    """Redraw the coarse ruts' edges with the fine dense pass's depths.

    The coarse pass sees the rut at ~1/4 resolution with ~1 mm of noise: its edges are a
    coarse pixel off and its shallow walls missing. The fine points (on a grid of ``stride``
    rectified pixels) have much less noise. Their depth (below the run's ground model) is
    smoothed on that grid; the noise by range comes from the ground ring's points; a rut is
    every connected set of grid cells deeper than ``grow`` x the threshold that holds a cell of
    a coarse rut deeper than the threshold, within the matched region. Cells take the id of the
    nearest confirmed coarse cell.

    Args:
        xy: (n, 2) rectified pixels of the points (multiples of ``stride``).
        depth_mm, z_mm: (n,) depth below the ground model and range of each point.
        ground: (n,) bool, the ring's ground points (the noise by range).
        labels_r: (h_r, w_r) coarse rut ids; region_r: (h_r, w_r) matched region.
        stride: grid step of the points.
        tracks: ids of the coarse ruts that are tracks (``fine_edge_floor``; None: all).
        coarse_noise: (range_mm, sigma_mm) of the coarse pass's noise bins (report.json's
            ``rut.noise``): at the tracks and within ``fine_edge_reach_px`` of them the fine
            noise is at most that (the finer pass sees less noise; a ring of real relief its
            ground model does not follow must not raise the threshold above the one that
            found the ruts). None: not capped.

    Returns:
        (rut id per point (n,) int32, refined labels (h_r, w_r) int32).
    """
    from scipy.ndimage import distance_transform_edt

    cfg = cfg or RutFindConfig()
    h, w = labels_r.shape
    st = max(1, int(stride))
    hg, wg = (h + st - 1) // st, (w + st - 1) // st
    gx = np.clip(np.round(xy[:, 0]).astype(np.int64) // st, 0, wg - 1)
    gy = np.clip(np.round(xy[:, 1]).astype(np.int64) // st, 0, hg - 1)
    fin = np.isfinite(depth_mm) & np.isfinite(z_mm)
    D = np.full((hg, wg), np.nan, np.float32)
    Z = np.full((hg, wg), np.nan, np.float32)
    D[gy[fin], gx[fin]] = depth_mm[fin]
    Z[gy[fin], gx[fin]] = z_mm[fin]
    ok = np.isfinite(D)
    # ~40 % of the grid has no point (the refinement did not converge there, scattered):
    # a 5-cell box over whatever converged
    Ds = _smooth(D, ok, 5, 0.2)
    Zs = _smooth(Z, ok, 5, 0.2)
    g = ground & fin
    Lg = labels_r[::st, ::st][:hg, :wg]
    if g.sum() < 100:
        return Lg[gy, gx].astype(np.int32), labels_r
    zd = Zs[gy[g], gx[g]]
    dd = Ds[gy[g], gx[g]]
    a = _mad(dd / zd**2)
    zb, sb = noise_bins(zd, dd, a if math.isfinite(a) else 1e-7)
    fz = np.isfinite(Zs)
    sig = np.full((hg, wg), np.inf, np.float32)
    sig[fz] = noise_at(Zs[fz], zb, sb)
    is_track = np.isin(Lg, tracks) if tracks is not None else Lg > 0
    if coarse_noise is not None and len(coarse_noise[0]) and is_track.any():
        # at the tracks and beside them only: a compact depression's fine outline grows
        # into the ground around it under the lower threshold (a real pothole's did:
        # docs/measured.md, "The real pothole again")
        sbc = np.minimum(sb, noise_at(zb, *(np.asarray(v, np.float64) for v in coarse_noise)))
        reach = 2 * max(1, round(cfg.fine_edge_reach_px / st)) + 1
        near = cv2.dilate(is_track.astype(np.uint8), np.ones((reach, reach), np.uint8)) > 0
        sig[fz & near] = noise_at(Zs[fz & near], zb, sbc)
    thr = np.maximum(cfg.k_sigma * sig, rut_min_depth_mm)
    reg = region_r[::st, ::st][:hg, :wg]
    good = np.isfinite(Ds) & reg
    seed = good & (Lg > 0) & (Ds > thr)
    # coarse rut cells the fine pass could not measure (a shadowed floor that did not
    # converge) stay rut; the ones it measured shallow are dropped
    unknown = reg & (Lg > 0) & ~np.isfinite(Ds)
    low = (good & (Ds > cfg.fine_grow * thr)) | unknown
    n, lab = cv2.connectedComponents(low.astype(np.uint8), connectivity=8)
    keep = np.bincount(lab[seed], minlength=n) > 0
    keep[0] = False
    mask = floor_edge(keep[lab], Ds, seed, cfg.fine_edge_floor, max(1, round(
        cfg.fine_edge_reach_px / st)), np.isin(Lg, tracks) if tracks is not None else Lg > 0)
    mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
    mask = fill_holes(mask) & reg
    if cfg.fine_erode:
        # the matcher smears a depth step over 1-2 grid cells (a rut wall occluded at a grazing
        # view): the outermost cell of a rut is more often the smear than the wall
        mask = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    # the occluded wall is the one nearer the camera, below the rut in the image: there the
    # smear spills onto the ground in front of it; peel the rut's lowest cells per column
    for _ in range(int(cfg.fine_erode_near)):
        below = np.zeros_like(mask)
        below[:-1] = mask[1:]
        mask &= below
    if cfg.near_edge_step > 0:
        # a deep rut's near wall, hidden from the camera: the edge to the smeared step's
        # half height (where the floor is >= near_edge_min_depth thresholds deep)
        mask = near_edge_to_step(mask, Ds, Zs, cfg.near_edge_step,
                                 max(1, round(cfg.near_edge_reach_px / st)),
                                 cfg.near_edge_min_depth * thr)
    if not seed.any():
        return np.zeros(len(xy), np.int32), np.zeros_like(labels_r)
    _, (iy, ix) = distance_transform_edt(~seed, return_indices=True)
    Lnew = np.where(mask, Lg[iy, ix], 0).astype(np.int32)
    big = cv2.resize(Lnew, (wg * st, hg * st), interpolation=cv2.INTER_NEAREST)[:h, :w]
    return Lnew[gy, gx].astype(np.int32), big.astype(np.int32)


def track_min_length(cfg: RutFindConfig, ground_xy: np.ndarray, axis: np.ndarray) -> float:
    """The shortest track along ``axis`` (unit, in-plane): ``cfg.min_track_length_mm``, or
    ``cfg.view_span`` of the measured ground's extent along it (``ground_xy``: (m, 2) in-plane
    positions; 1st to 99th percentile) where that is shorter: a track may cross all of a
    narrow view."""
    if len(ground_xy) == 0:
        return cfg.min_track_length_mm
    lo, hi = np.percentile(np.asarray(ground_xy, np.float64) @ np.asarray(axis), [1, 99])
    return min(cfg.min_track_length_mm, cfg.view_span * float(hi - lo))


def _pair_tracks(cands: list, cfg: RutFindConfig) -> dict[int, int]:
    """Pair parallel tracks whose centrelines lie ``track_width_mm`` apart (the rover's prior)."""
    if cfg.track_width_mm is None:
        return {}
    tol = cfg.wheel_width_mm or 150.0
    tracks = [(j, c) for j, c in enumerate(cands, start=1) if c["kind"] == "track"]
    out: dict[int, int] = {}
    for a in range(len(tracks)):
        for b in range(a + 1, len(tracks)):
            ja, ca = tracks[a]
            jb, cb = tracks[b]
            if ja in out or jb in out:
                continue
            if abs(float(ca["major"] @ cb["major"])) < math.cos(math.radians(10)):
                continue
            perp = np.array([-ca["major"][1], ca["major"][0]])
            sep = abs(float((cb["mu"] - ca["mu"]) @ perp))
            if abs(sep - cfg.track_width_mm) <= tol:
                out[ja], out[jb] = jb, ja
    return out


__all__ = ["GROUND_MODELS", "Rut", "RutFindConfig", "RutFinding", "find_ruts",
           "to_original_mask"]
