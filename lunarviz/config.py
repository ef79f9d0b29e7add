"""The pipeline's configuration: :class:`ReconstructConfig` and how session.toml overlays it.

Precedence: defaults < session.toml ``[reconstruct]`` (and its sub-tables) < command-line flags.
One frozen dataclass per stage (``rut``, ``rutfind``, ``features``, ``dense``, ``infill``,
``verdict``) composed into one; unknown keys and keys that moved are refused in one line naming
them. This module imports no pipeline stage's code (only their config dataclasses), so the
session folder (:mod:`lunarviz.session`) and the pipeline (:mod:`lunarviz.reconstruct`) both
import it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .errors import SessionError, did_you_mean
from .output import DEFAULT_STEP_MM
from .output import jsonable as _jsonable
from .rutfinding.geometry import RutFindConfig
from .rutfinding.image import RutConfig
from .stereo.dense import DenseConfig
from .stereo.features import FeatureConfig
from .stereo.infill import InfillConfig
from .stereo.rectification import DEFAULT_MIN_RANGE_MM
from .terramechanics.rover import rover_from_config
from .verdict import VerdictLimits

METHODS = ("sparse", "dense")
RUT_FINDERS = ("geometry", "image")


@dataclass(frozen=True)
class ReconstructConfig:
    """Parameters of the whole pipeline (defaults < session.toml [reconstruct] < CLI flags).

    Attributes:
        method: "dense" (SGBM + slanted refinement) or "sparse" (features, the paper's way).
        weak: ignore the calibration's extrinsics (weakly calibrated rectification).
        baseline_mm: assumed baseline in the weak mode with intrinsics (None: the rig's).
        min_range_mm: the nearest surface the cameras look at: with the rig it bounds every
            disparity search (the rig's ``disparity_bounds``, :mod:`lunarviz.stereo.rectification`).
        ground_margin_frac: width of the ground ring around the rut whose points define the
            plane, as a fraction of the image diagonal.
        ground_gap_frac: the ring starts this far from the rut edge (fraction of the image
            diagonal; 0.01 = 32 px at full scale, ~30 mm at 2 m), leaving out the berms that
            wheels push up beside a rut: the demo's 1-2 mm berms (peak ~10 mm from the
            edge) inside the ring lifted and tilted the plane, +0.1 mm of depth on the near
            segments even with perfect points (bench/analysis_dense_bias.py).
        match_gap: match the gap between the rut and its ring too (geometry finder; on by
            default): the berms a wheel pushes up beside a rut lie there, and the profiles
            (:mod:`lunarviz.ground.profiles`) read their height from its points. They are the rim
            class (``Reconstruction.rim``, ``in_rut`` = 3, rut_id 0): matched between rut and
            ring, neither rut nor plane-fit ground, kept out of the plane fit, out of the
            ruts' refinement and out of the rut's depth statistics. Not calling them rut is
            deliberate: on the seed-5 0.25 demo 35 % of them lie on the true rut (its outer
            walls) but the others read 1.6 mm deep too (median; the dense windows smear the
            rut's depth over them), so no depth rule sorts them (calling the ones deeper than
            1.5 mm rut: rut precision 0.84; letting the refinement grow into the gap: 0.87).
            The berms need this: without it they are not in the cloud at all.
        rim_window: with ``match_gap``, the gap's pixels are refined a second time with a
            window of this many px (odd; 0: not), from the first pass's field
            (:func:`lunarviz.stereo.gap.refine_rim`): the first pass's window smooths the berms into
            the rut's wall. Only the gap's disparities and sigmas change; the rut's and the
            ring's stay the first pass's bit for bit.
        profile_step_mm: spacing of the transverse rut sections along each rut's centreline
            (output/profiles.csv, :mod:`lunarviz.ground.profiles`).
        dense_stride: keep every k-th rectified pixel along x and y in the output cloud
            (matching and refinement use every pixel).
        dense_refined_only: keep only dense pixels whose sub-pixel refinement converged.
        sigma_d_px: stated disparity uncertainty (px) for the per-point depth sigma of sparse
            and coarse matches (dense ones get one per pixel,
            :func:`lunarviz.stereo.dense.disparity_sigma_px`).
        max_reproj_px: triangulated points with a larger reprojection error are dropped.
        plane_threshold_mm: RANSAC inlier distance of the ground plane.
        min_ground_points: fewer ground points than this is an error.
        radius_mm, n_neighbours: the overlap rule's circle and sample size.
        soil_model: soil model TOML (None: the paper's).
        seed: seed of every random step (PSO, RANSAC, neighbour sampling).
        rut_mask_file: a rut mask image (session-relative path, non-zero = rut) to use instead
            of the image-based extraction.
        rut_finder: "geometry" (default: ruts are where a coarse dense pass of the whole
            usable surface lies significantly below the ground model, :mod:`lunarviz.rutfinding.geometry`;
            the image chain only reports its agreement) or "image" (the paper's Fig. 4 chain
            decides, :mod:`lunarviz.rutfinding.image`). Without a metric rectification (no calibration
            file) the image chain is used, and report.json says so.
        rut_fallback: image finder only: when the extraction finds no rut, match the whole
            frame, fit the ground to all points (RANSAC rejects the rut) and call "rut" the
            points deeper than ``rut_min_depth_mm`` (report.json says so); False makes it an
            error.
        rut_min_depth_mm: the shallowest rut: the geometry finder's floor on its threshold,
            and the image finder's fallback threshold.
        detectable_depth_mm: the shallowest rut the geometry finder should be able to tell
            (issue 20: 3 mm): when its coarse pass's noise at the default scale
            (``rutfind.work_px``) misses it, the pass runs once more on a finer copy, up to
            twice ``work_px`` (:mod:`lunarviz.rutfinding.coarse_scale`); None: never.
        camera_pitch_deg: optional: how far the left camera's optical axis points below the
            horizontal (the demo's mast camera: 45); with it the verdict checks the fitted
            ground's tilt against the one this pose expects.
        rut, rutfind, features, dense: stage configurations.
        infill: the second, local pass over the fine pass's holes inside the ruts and their
            ground (:mod:`lunarviz.stereo.infill`; the coarse pass has its own in ``rutfind``).
        verdict: the limits of the verdict's checks (:mod:`lunarviz.verdict`).
    """

    method: str = "dense"
    weak: bool = False
    baseline_mm: float | None = None
    min_range_mm: float = DEFAULT_MIN_RANGE_MM
    ground_margin_frac: float = 0.04
    ground_gap_frac: float = 0.01
    match_gap: bool = True
    rim_window: int = 9
    profile_step_mm: float = DEFAULT_STEP_MM
    dense_stride: int = 2
    dense_refined_only: bool = True
    sigma_d_px: float = 0.05
    max_reproj_px: float = 1.0
    plane_threshold_mm: float = 2.0
    min_ground_points: int = 30
    radius_mm: float = 200.0
    n_neighbours: int = 10
    soil_model: str | None = None
    seed: int = 0
    rut_mask_file: str | None = None
    rut_finder: str = "geometry"
    rut_fallback: bool = True
    rut_min_depth_mm: float = 1.0
    detectable_depth_mm: float | None = 3.0
    rut: RutConfig = RutConfig()
    camera_pitch_deg: float | None = None
    rutfind: RutFindConfig = RutFindConfig()
    features: FeatureConfig = FeatureConfig()
    dense: DenseConfig = DenseConfig()
    infill: InfillConfig = InfillConfig()
    verdict: VerdictLimits = VerdictLimits()

    def as_dict(self) -> dict:
        return _jsonable(dataclasses.asdict(self))


# keys that moved: (table, key) -> where the setting is now
_RIG_RANGE = ("is no longer a setting: every disparity search lies within the rig's range, "
              "which [reconstruct] min_range_mm bounds")
MOVED_KEYS = {("reconstruct.rutfind", "min_range_mm"): "moved to [reconstruct] min_range_mm",
              ("reconstruct.dense", "disparity_range"): _RIG_RANGE,
              ("reconstruct.features", "disparity_px"): _RIG_RANGE}


def _overlay(cur, value: dict, where: str, source: str):
    """``cur`` (a config dataclass) with the keys of ``value`` replaced, sub-tables recursively;
    unknown keys raise SessionError naming them."""
    if not isinstance(value, dict):
        raise SessionError(f"{source}: [{where}] must be a table")
    names = {f.name for f in dataclasses.fields(cur)}
    for k in value:
        if (where, k) in MOVED_KEYS:
            raise SessionError(f"{source}: [{where}] {k} {MOVED_KEYS[where, k]}")
        if k not in names:
            raise SessionError(f"{source}: unknown [{where}] key {k!r}{did_you_mean(k, names)}")
    kw = {}
    for k, v in value.items():
        sub = getattr(cur, k)
        if dataclasses.is_dataclass(sub):
            kw[k] = _overlay(sub, v, f"{where}.{k}", source)
        else:
            kw[k] = tuple(v) if isinstance(v, list) else v
    return dataclasses.replace(cur, **kw)


def config_from_dict(data: dict, base: ReconstructConfig | None = None,
                     source: str = "session.toml") -> ReconstructConfig:
    """Overlay a ``[reconstruct]`` table (with optional ``rut``/``rutfind``/``features``/
    ``dense`` sub-tables, themselves with sub-tables) on ``base``; unknown keys raise
    SessionError naming them."""
    base = base or ReconstructConfig()
    if not isinstance(data, dict):
        raise SessionError(f"{source}: [reconstruct] must be a table")
    top = {f.name for f in dataclasses.fields(base)}
    for key in data:
        if key not in top:
            raise SessionError(f"{source}: unknown [reconstruct] key {key!r}"
                               f"{did_you_mean(key, top)}")
    cfg = _overlay(base, data, "reconstruct", source)
    if cfg.method not in METHODS:
        raise SessionError(f"{source}: method {cfg.method!r}: expected one of {', '.join(METHODS)}")
    from .ground.terrain import GROUND_MODELS

    if cfg.rutfind.ground_model not in GROUND_MODELS:
        raise SessionError(f"{source}: [reconstruct.rutfind] ground_model "
                           f"{cfg.rutfind.ground_model!r}: expected one of "
                           f"{', '.join(GROUND_MODELS)}")
    if cfg.rut_finder not in RUT_FINDERS:
        raise SessionError(f"{source}: rut_finder {cfg.rut_finder!r}: expected one of "
                           f"{', '.join(RUT_FINDERS)}")
    if cfg.rim_window and (cfg.rim_window < 3 or cfg.rim_window % 2 == 0):
        raise SessionError(f"{source}: rim_window {cfg.rim_window}: expected 0 (off) or an odd "
                           "number >= 3 (px)")
    return cfg


# the wheel the finder's millimetre scales were tuned for (the lab wheel's rut, 150 mm wide)
LAB_WHEEL_MM = 150.0
CLOSE_WHEELS = 1.5  # the envelope's closing, in wheel widths
# the ground's cut-off below the model under wide ruts (Tukey's k, in scales): a rut a third
# of the ground, partly inside the symmetric 4.685, drags the field into itself round by round
WIDE_K_BELOW = 2.5


def wheel_prior(cfg: ReconstructConfig, config: dict,
                source: str = "session.toml") -> ReconstructConfig:
    """``cfg`` with the ground model set for the wheel that made the ruts.

    The width: ``[reconstruct.rutfind] wheel_width_mm`` if set, else the ``[rover]`` table's
    (its ``wheel_width_mm``, or its preset's: :func:`lunarviz.terramechanics.rover.
    rover_from_config`), else none. Wider than :data:`LAB_WHEEL_MM` (scale = width / 150 > 1),
    the ruts are a third of the ground and the strip between them narrower than the
    envelope's opening: the envelope first closes valleys narrower than :data:`CLOSE_WHEELS`
    widths (``close_mm``) and the fit's cut-off below the model is :data:`WIDE_K_BELOW`
    (``k_below``), each unless the session sets it; the smoothing stays (scaled with the
    width it followed relief and ripples no longer: docs/measured.md, "Wide ruts"). At scale
    1 (no prior, the lab wheel or a narrower one) only the width and where it came from are
    recorded (``rutfind.terrain.wheel_width_mm`` / ``wheel_from``, in report.json's terrain).
    """
    rover = config.get("rover")
    if cfg.rutfind.wheel_width_mm:
        width, where = float(cfg.rutfind.wheel_width_mm), "[reconstruct.rutfind] wheel_width_mm"
    elif isinstance(rover, dict):
        wheel = rover_from_config(config, source)
        width = float(wheel.width_mm)
        where = ("[rover] wheel_width_mm" if "wheel_width_mm" in rover
                 else f"[rover] preset {rover.get('preset')!r}")
    else:
        return cfg
    kw: dict = {"wheel_width_mm": width, "wheel_from": where}
    if width / LAB_WHEEL_MM > 1.0:
        given = (config.get("reconstruct") or {}).get("rutfind", {}).get("terrain", {})
        kw.update({k: v for k, v in (("close_mm", CLOSE_WHEELS * width),
                                      ("k_below", WIDE_K_BELOW)) if k not in given})
    return dataclasses.replace(cfg, rutfind=dataclasses.replace(
        cfg.rutfind, terrain=dataclasses.replace(cfg.rutfind.terrain, **kw)))
