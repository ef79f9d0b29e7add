"""From a stereo pair to a measured rut: the ``lunarviz reconstruct`` pipeline.

Stages (each timed in ``report.json``)::

    load         left, right (images or rover products) and the rig (calibration file, or the
                 products' camera models), read and checked
    rectify      calibrated stereoRectify, the cameras' own models linearised into one
                 epipolar pair with the epipolar check (lunarviz.stereo.epipolar), weak (pose
                 from matches) or uncalibrated (Hartley)
    rut          where the ruts are (lunarviz.rutfinding.geometry: a coarse dense pass, the
                 ground model fitted once, depressions below it, rocks above it; or the
                 paper's image chain)
    match        sparse features or dense SGBM + slanted refinement over the ruts, their
                 ground ring and the gap between; a second, local pass over the holes
                 (lunarviz.stereo.infill)
    triangulate  linear least squares; reprojection error; depth sigma per point
    measure      the run's ground model refined with the fine points, depth below it,
                 judgment condition, state(s), hardness (lunarviz.ground.measure); verdict
    write        the output folder (lunarviz.output)

Outputs are written only after every stage succeeded, each file atomically, report.json last
(it holds the fingerprint, :mod:`lunarviz.provenance`, that makes a rerun skip when fresh).
The configuration is :class:`lunarviz.config.ReconstructConfig`.

Python API: :func:`reconstruct` returns a :class:`Reconstruction`; the command is a thin
wrapper around it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .config import (  # noqa: F401 - the configuration's names, imported from here too
    METHODS,
    MOVED_KEYS,
    RUT_FINDERS,
    ReconstructConfig,
    config_from_dict,
)
from .errors import CalibrationError, GeometryError, InputError, SessionError
from .ground.context import surface_context
from .output import (  # noqa: F401 - the writers' and reader's names, imported from here too
    CLOUD,
    CSV_FORMATS,
    DEFAULT_STEP_MM,
    OUTPUT_FILES,
    REPORT,
    RUTS,
    DebugImages,
    OutputRecord,
    _probability_columns,
    check_writable,
    in_rut_code,
    read_output,
    rut_profiles_of,
    ruts_json,
    write_cloud,
    write_outputs,
    write_points_csv,
)
from .output import jsonable as _jsonable
from .output import queue_match_images as _queue_match_images
from .output import queue_rut_images as _queue_rut_images
from .progress import bar
from .provenance import (  # noqa: F401 - the freshness names, imported from here too
    RECONSTRUCT_FLAGS,
    fingerprint,
    is_fresh,
    made_with,
    made_with_text,
    output_config,
    resolve_config,
    session_config,
)
from .rover_frame import epipolar_line, report_fields
from .run_report import report_dict, verdict_dict
from .session import Session, open_session
from .stereo.dense import DisparityMap, dense_match
from .stereo.infill import fill_unmatched, merge_unmeasured
from .stereo.triangulate import Triangulation, triangulate, triangulate_disparity

log = logging.getLogger(__name__)

STAGES = ("load", "rectify", "rut", "match", "triangulate", "measure", "context", "write")


@dataclass(frozen=True)
class Reconstruction:
    """The measured rut. n points.

    Attributes:
        points_mm: (n, 3) float64, left-camera frame (mm; projective units when not metric).
        uv: (n, 2) float64 pixel in the ORIGINAL left image.
        colour: (n, 3) uint8 RGB from the left image.
        depth_mm: (n,) float64 signed depth below the ground plane (NaN when not metric).
        sigma_depth_mm: (n,) float64 one-sigma depth uncertainty along the plane normal from
            the stated disparity uncertainty.
        in_rut: (n,) bool, on the rut mask (False: ground margin).
        floor: (n,) bool, rut-floor points, the overlap rule's neighbour candidates
            (:func:`lunarviz.ground.measure.floor_mask`); written as ``in_rut`` = 2.
        ground: (n,) bool, the ground points offered to the plane fit (off the rut, on the ring
            around it; in the depth fallback: plane inliers off the rut).
        rim: (n,) bool or None, the rim class: matched in the gap between the rut and its
            ground ring (``match_gap``), neither rut nor plane-fit ground (``in_rut`` = 3).
        soil: :class:`lunarviz.soil.SoilResult` or None (not metric, or loaded from files).
        plane: :class:`lunarviz.ground.plane.Plane` or None (not metric).
        rect_xy: (n, 2) float64 rectified left pixel.
        disparity_px: (n,) float64.
        metric: millimetres (False in the projective mode).
        report: the ``report.json`` dict.
        rut_mask: (H, W) bool rut mask in the original left image (None when loaded); a
            property, mapped from the rectified mask of ``rut_stage`` on first use (a cost the
            pipeline itself never needs to pay).
        rut_stage: the rut stage's answer (rectified masks and ids), or None when loaded.
        disparity: the dense :class:`lunarviz.stereo.dense.DisparityMap` (None for sparse / loaded).
        rut_id: (n,) uint8, the id of the rut a point lies in (``ruts``; 0 none).
        ruts: the :class:`lunarviz.rutfinding.geometry.Rut` records (geometry finder; empty otherwise).
        rock: (n,) bool or None, on a rock the finder found (``in_rut`` = 4): neither rut nor
            ground.
        terrain: the run's ground model (:class:`lunarviz.ground.terrain.TerrainModel`) the
            depths are below, or None (a plane fitted in the measure stage, or loaded).
        surface: the whole surface as context (:func:`lunarviz.ground.context.surface_context`,
            ``surface.ply``), or None (no geometry finder, or loaded).
    """

    points_mm: np.ndarray
    uv: np.ndarray
    colour: np.ndarray
    depth_mm: np.ndarray
    sigma_depth_mm: np.ndarray
    in_rut: np.ndarray
    ground: np.ndarray
    soil: object | None
    plane: object | None
    rect_xy: np.ndarray
    disparity_px: np.ndarray
    metric: bool
    report: dict = field(default_factory=dict, compare=False)
    rut_stage: object | None = field(default=None, repr=False, compare=False)
    disparity: DisparityMap | None = field(default=None, repr=False, compare=False)
    floor: np.ndarray | None = field(default=None, repr=False, compare=False)
    rut_id: np.ndarray | None = field(default=None, repr=False, compare=False)
    ruts: tuple = field(default=(), repr=False, compare=False)
    rim: np.ndarray | None = field(default=None, repr=False, compare=False)
    rock: np.ndarray | None = field(default=None, repr=False, compare=False)
    terrain: object | None = field(default=None, repr=False, compare=False)
    surface: object | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.points_mm.shape[0])

    @property
    def rut_mask(self) -> np.ndarray | None:
        return None if self.rut_stage is None else self.rut_stage.rut_mask_original()


# --------------------------------------------------------------------------- inputs


def _read_image(path: Path, what: str) -> np.ndarray:
    """The image at its stored depth (:func:`_load_inputs` brings the pair to 8 bits)."""
    from .imageio import read_image

    return read_image(path, what, "color", native=True)


# --------------------------------------------------------------------------- pipeline


def reconstruct(
    session_path: str | Path | Session,
    config: ReconstructConfig | None = None,
    write: bool = True,
    force: bool = False,
) -> Reconstruction:
    """Run the pipeline on a session folder.

    Args:
        session_path: session folder (or an opened :class:`Session`).
        config: parameters; None = defaults overlaid with the session's ``[reconstruct]``.
        write: write ``output/``; False computes only.
        force: recompute even when the outputs are fresh.

    Returns:
        :class:`Reconstruction`. When the outputs are fresh and not ``force``, it is read back
        from ``output/`` (``soil`` and ``plane`` None, ``report["skipped"]`` True).

    Raises:
        InputError, CalibrationError, SessionError, GeometryError: one-line messages; nothing is
        written to ``output/`` when any stage fails.
    """
    session = session_path if isinstance(session_path, Session) else open_session(session_path)
    cfg = config if config is not None else session_config(session)
    if cfg.method not in METHODS:
        raise InputError(f"method {cfg.method!r}: expected one of {', '.join(METHODS)}")
    cfg = resolve_config(session, cfg)
    fp = fingerprint(session, cfg)
    if write and not force and is_fresh(session, fp):
        log.info("outputs in %s are fresh: skipping (use --force to redo)", session.output)
        return load_reconstruction(session.output, skipped=True)

    if write:
        check_writable(session)
    try:
        return _run(session, cfg, fp, write)
    except GeometryError as e:
        msg = str(e)
        if str(session.root) not in msg:
            msg = f"{session.root}: {msg}"
        raise GeometryError(msg) from None


def _run(session: Session, cfg: ReconstructConfig, fp: str, write: bool) -> Reconstruction:
    timings: dict[str, float] = {}
    with bar(len(STAGES), desc="reconstruct", unit="stage") as pbar, \
            _DebugImages(enabled=write) as debug:

        def stage(name: str):
            pbar.set_postfix_str(name)
            return _Timer(name, timings, pbar)

        with stage("load"):
            left, right, rig, uncalibrated = _load_inputs(session)
        with stage("rectify"):
            rect, rl, rr, rl_colour = _rectify_stage(left, right, rig, cfg)
        debug.add("rectified_left.png", rl)
        debug.add("rectified_right.png", rr)
        with stage("rut"):
            rs = _rut_stage(session, left, rect, rl, rr, cfg)
        for i, (name, img) in enumerate(rs.rut.stages.items()):
            debug.add(f"rut_{i:02d}_{name}.png", img)
        _queue_rut_images(debug, rs, rl)
        with stage("match"):
            m = _match_stage(left, right, rect, rl, rr, rs, cfg)
        _queue_match_images(debug, m, rl, rr)
        with stage("triangulate"):
            tri, keep_idx = _triangulate_stage(rect, m, cfg)
        xy = m["rect_xy"][keep_idx]
        disp = m["disparity"][keep_idx]
        if m["uv"] is not None:
            uv = m["uv"][keep_idx]
        else:
            uv = rect.to_original(xy, "left")
        pts = tri.points_mm[tri.keep]
        hr, wr = rs.rut_r.shape
        xi = np.clip(np.round(xy[:, 0]).astype(np.int64), 0, wr - 1)
        yi = np.clip(np.round(xy[:, 1]).astype(np.int64), 0, hr - 1)
        H, W = left.shape[:2]
        ui = np.clip(np.round(uv[:, 0]).astype(np.int64), 0, W - 1)
        vi = np.clip(np.round(uv[:, 1]).astype(np.int64), 0, H - 1)
        rut_id = rs.labels_r[yi, xi].clip(0, 255).astype(np.uint8)
        in_rut = rs.rut_r[yi, xi]
        # rocks (the finder's protrusions above the ground model): neither rut nor ground
        rock = ((rs.rock_r[yi, xi] > 0) & ~in_rut) if rs.rock_r is not None else None
        ground = ~in_rut & rs.ring_r[yi, xi]
        if rock is not None:
            ground &= ~rock
        # the rim class: matched in the gap, neither rut nor ground (ReconstructConfig.match_gap)
        rim = (rs.gap_r[yi, xi] & ~in_rut & ~ground) if rs.gap_r is not None else None
        if rim is not None and rock is not None:
            rim &= ~rock
        colour = _colours(rl_colour, left, xy, ui, vi, cfg.method)
        with stage("measure"):
            plane, soil_res, floor = None, None, None
            depth = np.full(len(pts), np.nan)
            sigma_depth = np.full(len(pts), np.nan)
            if rect.metric:
                fallback = rs.source.startswith("depth")
                if rs.finding is not None and in_rut.any() and "dmap" in m:
                    in_rut, ground, rut_id = _refine_ruts(rs, pts, xy, tri, in_rut, ground,
                                                          rut_id, cfg, rim)
                    if rock is not None:
                        rock &= ~in_rut
                # one ground per run: the finder's model (refined beside the ruts)
                terrain = None if fallback else rs.terrain
                sig = (tri.sigma_along_mm(terrain.normal)[tri.keep] if terrain is not None
                       else None)
                meas = _measure_stage(pts, None if fallback else ground,
                                      None if fallback else in_rut, cfg, terrain, sig)
                plane, soil_res, depth = meas.plane, meas.soil, meas.depth_mm
                floor = meas.neighbour_mask
                if fallback:
                    in_rut = meas.rut_mask
                    ground = plane.inliers & ~in_rut
                sigma_depth = tri.sigma_along_mm(plane.normal)[tri.keep]
        with stage("context"):  # the whole surface seen, from the coarse pass's matches
            ctx = surface_context(rect, rs.finding, rs.terrain, rl_colour, rs.labels_r, rs.rock_r,
                                  rs.gap_r, cfg.rutfind.max_range_mm) if rect.metric else None
        report = report_dict(session, cfg, fp, rect, rs, m, tri, pts, in_rut, ground,
                             plane, soil_res, depth, sigma_depth, timings)
        if rim is not None:
            report["counts"]["rim_points"] = int(rim.sum())
        if rock is not None:
            report["counts"]["rock_points"] = int(rock.sum())
        report.update(verdict_dict(cfg, rect, rs, m, in_rut, ground, plane, soil_res, depth,
                                   sigma_depth, rl, rut_id, rig, uncalibrated))
        report.update(_jsonable(report_fields(rect, rig, plane, rs.ruts, uncalibrated,
                                              session.calibration)))
        rec = Reconstruction(
            points_mm=pts, uv=uv, colour=colour, depth_mm=depth, sigma_depth_mm=sigma_depth,
            in_rut=in_rut, ground=ground, soil=soil_res, plane=plane, rect_xy=xy,
            disparity_px=disp, metric=bool(rect.metric), report=report,
            rut_stage=rs, disparity=m.get("dmap"), floor=floor,
            rut_id=rut_id, ruts=rs.ruts, rim=rim, rock=rock, terrain=rs.terrain, surface=ctx,
        )
        if write:
            with stage("write"):
                write_outputs(session, rec, debug)
        else:
            pbar.update(1)
    return rec


class _Timer:
    """Wall time of a stage into ``timings[name]``, process CPU time (all threads, user +
    system) into ``timings["cpu"][name]``."""

    def __init__(self, name, timings, pbar):
        self.name, self.timings, self.pbar = name, timings, pbar

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        return self

    def __exit__(self, *exc):
        self.timings[self.name] = round(time.perf_counter() - self.t0, 4)
        self.timings.setdefault("cpu", {})[self.name] = round(time.process_time() - self.c0, 4)
        if exc[0] is None:
            self.pbar.update(1)
        return False


def _load_inputs(session: Session):
    """(left, right, rig, note): the pair as 8-bit BGR (a deeper pair with one gain,
    :func:`lunarviz.imageio.pair_to_u8`), the rig (the calibration file's; without one, a
    pair of rover products' label models, :func:`lunarviz.rover_frame.rig_from_products`;
    else None) and why a pair of products runs uncalibrated (None otherwise)."""
    from .calibration.importer import load_calibration
    from .calibration.rig import load_rig
    from .imageio import pair_to_u8
    from .rover_frame import rig_from_products

    left = _read_image(session.left, "left")
    right = _read_image(session.right, "right")
    if left.shape[:2] != right.shape[:2]:
        raise InputError(
            f"{session.right}: right image is {right.shape[1]}x{right.shape[0]}, left image is "
            f"{left.shape[1]}x{left.shape[0]}: they must have the same size")
    left, right = pair_to_u8(left, right)
    rig, note = None, None
    if session.calibration is None:
        rig, note = rig_from_products(session.left, session.right,
                                      (left.shape[1], left.shape[0]))
        if note:
            log.warning("%s", note)
    else:
        try:  # lunarviz's own file (its image size checked below, as always)
            rig = load_rig(session.calibration)
        except CalibrationError:  # every other one-file format, sized by the images
            rig = load_calibration(session.calibration, (left.shape[1], left.shape[0]))
        if tuple(rig.image_size) != (left.shape[1], left.shape[0]):
            raise CalibrationError(
                f"{session.calibration}: calibration is for {rig.image_size[0]}x"
                f"{rig.image_size[1]} images, the images are {left.shape[1]}x{left.shape[0]}")
    return left, right, rig, note


@dataclass
class _Ruts:
    """The rut stage's answer, in RECTIFIED left pixels (where the matching happens).

    Attributes:
        rut: the image chain's :class:`lunarviz.rutfinding.image.RutMask` (its stages are debug images; an
            empty one when the image chain did not run).
        source: where the rut came from, for report.json ("geometry ...", "image", "file: ...",
            "depth (...)").
        rut_r, labels_r, ring_r, region_r: (h_r, w_r) rut mask, rut ids (0 none), ground ring,
            matching region.
        ruts: :class:`lunarviz.rutfinding.geometry.Rut` records (geometry finder).
        finding: the :class:`lunarviz.rutfinding.geometry.RutFinding` (geometry finder) or None.
        original: the rut mask in original left pixels when known (image / file sources).
        gap_r: (h_r, w_r) the gap between the rut and its ring, matched too (``match_gap``),
            or None.
        terrain: the run's ground model (the finder's; refined by :func:`_refine_ruts`), or
            None.
        rock_r: (h_r, w_r) rock ids (the finder's), or None.
    """

    rut: object
    source: str
    rut_r: np.ndarray
    labels_r: np.ndarray
    ring_r: np.ndarray
    region_r: np.ndarray
    rect: object
    ruts: tuple = ()
    finding: object | None = None
    original: np.ndarray | None = None
    gap_r: np.ndarray | None = None
    terrain: object | None = None
    rock_r: np.ndarray | None = None

    def rut_mask_original(self) -> np.ndarray:
        if self.original is None:
            from .rutfinding.outlines import to_original_mask

            self.original = to_original_mask(self.rect, self.rut_r)
        return self.original


def _ring(rut_r: np.ndarray, cfg: ReconstructConfig) -> np.ndarray:
    from .rutfinding.config import margin

    h, w = rut_r.shape
    diag = math.hypot(w, h)
    gap = cfg.ground_gap_frac * diag
    outer = margin(rut_r, gap + cfg.ground_margin_frac * diag)
    return outer & ~margin(rut_r, gap) if gap > 0 else outer


def _rut_stage(session: Session, left: np.ndarray, rect, rl: np.ndarray, rr: np.ndarray,
               cfg: ReconstructConfig) -> _Ruts:
    """Rut mask, rut ids, ground ring and matching region (rectified left pixels)."""
    from .rutfinding.image import RutMask, extract_rut

    H, W = left.shape[:2]
    valid = rect.valid_mask("left")
    shape_r = valid.shape
    if cfg.rut_mask_file:
        path = session.inside(cfg.rut_mask_file, "rut_mask_file")
        from .imageio import read_image

        m = read_image(path, "rut mask", mode="gray", error=InputError)
        if m.shape != (H, W):
            raise InputError(f"{path}: rut mask is {m.shape[1]}x{m.shape[0]}, the images are "
                             f"{W}x{H}")
        rut = RutMask(m > 0, 0, "file", {}, None, 0.0)
        return _from_original(rut, f"file: {cfg.rut_mask_file}", rect, valid, cfg)
    geometric = cfg.rut_finder == "geometry" and rect.metric
    want_image = not geometric or cfg.rutfind.image_cue
    # as a cue beside the geometry (agreement only) the chain runs on a 640 px copy: faster,
    # and nearly the same mask (docs/measured.md, 'Figures moved out of the code')
    rcfg = dataclasses.replace(cfg.rut, work_px=min(cfg.rut.work_px or 640, 640)) \
        if geometric else cfg.rut
    rut = extract_rut(left, rcfg, rng=cfg.seed) if want_image else \
        RutMask(np.zeros((H, W), bool), 0, "none", {}, None, 0.0)
    if not geometric:
        if cfg.rut_finder == "geometry":
            log.info("no metric rectification: the rut comes from the image chain")
        if not rut.mask.any():
            if not cfg.rut_fallback:
                raise GeometryError("no rut found in the left image (rut extraction kept no "
                                    "component)")
            log.info("rut extraction found no rut: matching the whole frame, the rut is what "
                     "lies deeper than %.1f mm below the RANSAC ground", cfg.rut_min_depth_mm)
            z = np.zeros(shape_r, bool)
            return _Ruts(rut, f"depth (image extraction found no rut): points deeper than "
                         f"{cfg.rut_min_depth_mm} mm below the RANSAC ground plane",
                         z, z.astype(np.int32), valid, valid, rect,
                         original=np.zeros((H, W), bool))
        src = "image" if cfg.rut_finder == "image" else \
            "image (no metric rectification for the geometry finder)"
        return _from_original(rut, src, rect, valid, cfg)
    from .rutfinding.coarse_scale import find_ruts_to_depth

    cue_r = rect.rectify_mask(rut.mask) if rut.mask.any() else None
    finding = find_ruts_to_depth(  # the coarse scale: finer when the rig needs it (once)
        rect, rl, rr, cfg.rutfind, cfg.detectable_depth_mm, 2 * cfg.rutfind.work_px,
        rut_min_depth_mm=cfg.rut_min_depth_mm, image_cue_mask=cue_r, rng=cfg.seed)
    rut_r = finding.mask
    usable = finding.surface.usable
    gap = None
    if rut_r.any():
        ring = _ring(rut_r, cfg) & usable
        region = (rut_r | ring) & valid
        if cfg.match_gap and cfg.ground_gap_frac > 0:
            from .rutfinding.config import margin

            gap = margin(rut_r, cfg.ground_gap_frac * math.hypot(*shape_r)) & usable & valid
    else:  # no rut in this pair: the coarse cloud of the ground is the answer
        ring, region = usable & valid, np.zeros(shape_r, bool)
    return _Ruts(rut, _geometry_source(finding.report), rut_r, finding.labels, ring, region,
                 rect, finding.ruts, finding, gap_r=gap, terrain=finding.terrain,
                 rock_r=finding.rock_labels)


def _geometry_source(rep: dict) -> str:
    s = (f"geometry: {rep['n_tracks']} track(s), {rep['n_depressions']} depression(s) below "
         f"the {rep['ground_model']} ground")
    if rep.get("dropped_by_fine_pass"):
        s += f" ({rep['dropped_by_fine_pass']} coarse candidate(s) not confirmed by the fine pass)"
    return s


def _from_original(rut, source: str, rect, valid: np.ndarray, cfg: ReconstructConfig) -> _Ruts:
    rut_r = rect.rectify_mask(rut.mask) & valid
    ring = _ring(rut_r, cfg) & valid
    return _Ruts(rut, source, rut_r, rut_r.astype(np.int32), ring, (rut_r | ring) & valid, rect,
                 original=rut.mask)


def _rectify_stage(left, right, rig, cfg: ReconstructConfig):
    from .imageio import to_gray_u8
    from .stereo.rectify import rectify

    rect = rectify(left, right, rig, weak=cfg.weak, baseline_mm=cfg.baseline_mm,
                   rng=cfg.seed).looking_from(cfg.min_range_mm)
    if not rect.metric:
        log.info("no calibration: the reconstruction is projective (no millimetres, "
                 "no depth or soil state)")
    epi = epipolar_line(rect)  # never match a misaligned pair silently
    if epi is not None:
        log.log(*epi)
    # Lanczos, not INTER_CUBIC: OpenCV's cubic (Keys, a = -0.75) does not reproduce a linear
    # ramp, it moves the image content by up to +-0.033 px (as the refinement sees the demo
    # texture) depending on the sampling phase of the map; left and right phases differ, so
    # disparities came out biased by up to 0.05 px per rut segment (2.8 mm at 3.3 m, scale
    # 0.5). Lanczos4 moves it by <= 0.002 px (tests/test_reconstruct_distort.py).
    rl = rect.rectify_image(to_gray_u8(left), "left", cv2.INTER_LANCZOS4)
    rr = rect.rectify_image(to_gray_u8(right), "right", cv2.INTER_LANCZOS4)
    rl_colour = rect.rectify_image(left, "left", cv2.INTER_LINEAR)
    return rect, rl, rr, rl_colour


def _match_stage(left, right, rect, rl, rr, rs: _Ruts, cfg: ReconstructConfig) -> dict:
    region_r = rs.region_r if rs.gap_r is None else rs.region_r | rs.gap_r
    if rs.finding is not None and not region_r.any():
        return _coarse_points(rect, rs.finding)
    if cfg.method == "sparse":
        from .stereo.features import sparse_match

        region = rs.rut_mask_original() | rect_to_original_region(rect, rs)
        sm = sparse_match(left, right, rect, region, cfg.features, rng=cfg.seed,
                          rectified=(rl, rr))
        return {"rect_xy": sm.rect_left, "rect_right": sm.rect_right,
                "disparity": sm.disparity, "uv": sm.uv_left, "counts": dict(sm.counts),
                "sparse": sm}
    if not region_r.any():
        raise GeometryError("the rut region is empty after rectification")
    # every search stays within what the rig can produce (a sky once made it 0-1151 px)
    bounds = rect.disparity_bounds
    surface = rs.finding.surface.usable if rs.finding is not None else None
    dm = dense_match(rl, rr, region_r, cfg.dense, bounds=bounds, surface=surface,
                     baseline_mm=rect.baseline_mm if rect.metric else None)
    # holes inside the ruts and their ground (a pothole's shadowed floor): a second, local
    # pass; what stays unmatched replaces the coarse pass's unmeasured records in the region
    kept = dm.refined if cfg.dense_refined_only and cfg.dense.refine else dm.valid
    fill = fill_unmatched(rl, rr, dm, kept & region_r,
                          region_r if surface is None else region_r & surface, cfg.infill,
                          cfg.dense, bounds=bounds, rect=rect, stage="fine")
    # where the refinement converges on most of the ground, the second pass's values join the
    # cloud only where the first pass found no match at all (InfillConfig.converged_share)
    joins = fill.filled
    if fill.counts.get("typical_share", 0.0) >= cfg.infill.converged_share:
        joins = fill.filled & ~dm.valid
    dm = fill.after
    if rs.finding is not None:
        rep = rs.finding.report
        rep["unmeasured"] = merge_unmeasured(rep.get("unmeasured", []), fill, region_r)
    rim = None
    if rs.gap_r is not None and cfg.rim_window and cfg.dense.refine:
        from .stereo.gap import refine_rim

        rim = refine_rim(rl, rr, dm, rs.gap_r & ~rs.region_r, cfg.dense, cfg.rim_window)
        dm = rim.after
    sel = region_r & np.isfinite(dm.disparity)
    if cfg.dense_refined_only and cfg.dense.refine:
        sel &= dm.refined | joins
    if cfg.dense_stride > 1:
        s = int(cfg.dense_stride)
        grid = np.zeros_like(sel)
        grid[::s, ::s] = True
        sel &= grid
    ys, xs = np.nonzero(sel)
    if len(xs) == 0:
        raise GeometryError("dense matching found no valid disparity on the rut region")
    d = dm.disparity[ys, xs].astype(np.float64)
    counts = {
        "region_px": int(region_r.sum()),
        "sgbm_valid_px": int((region_r & dm.valid).sum()),
        "refined_px": int((region_r & dm.refined).sum()),
        "kept_px": int(len(xs)),
    }
    uv = rect.original_at(xs, ys)
    out = {"rect_xy": np.column_stack([xs, ys]).astype(np.float64), "disparity": d, "uv": uv,
           "counts": counts, "dmap": dm, "region_r": region_r}
    if rim is not None:
        counts.update({f"rim_{k}": v for k, v in rim.counts.items()})
        out["rim"] = rim
    counts.update({f"infill_{k}": v for k, v in fill.counts.items()})
    return out


def rect_to_original_region(rect, rs: _Ruts) -> np.ndarray:
    """The ground ring of ``rs`` in original left pixels (the sparse matcher's region)."""
    from .rutfinding.outlines import to_original_mask

    return to_original_mask(rect, rs.ring_r)


def _coarse_points(rect, finding) -> dict:
    """No rut in the pair: the coarse pass's matches (every refined coarse pixel) are the
    cloud, all ground."""
    xy, d = finding.coarse_xy, finding.coarse_disparity
    if len(xy) == 0:
        raise GeometryError("the coarse pass matched no pixel")
    out = {"rect_xy": xy, "disparity": d, "uv": rect.to_original(xy, "left"),
           "counts": {"coarse_px": int(len(xy))}}
    if finding.coarse_sigma_d is not None:  # the matcher's own sigma, not the stated one
        out["sigma_d"] = finding.coarse_sigma_d
    return out


def _triangulate_stage(rect, m: dict, cfg: ReconstructConfig) -> tuple[Triangulation, np.ndarray]:
    if "rect_right" in m:
        tri = triangulate(rect.P1, rect.P2, m["rect_xy"], m["rect_right"], cfg.sigma_d_px,
                          cfg.max_reproj_px, R1=rect.R1)
    else:
        xy = m["rect_xy"]
        sigma_d = m.get("sigma_d", cfg.sigma_d_px)
        if "dmap" in m:  # dense: one sigma per pixel from what the matcher knows
            from .stereo.dense import disparity_sigma_px

            rim = m.get("rim")  # the gap's second pass: its own sigma there, the rest as is
            at = np.round(xy[:, 0]).astype(np.int64), np.round(xy[:, 1]).astype(np.int64)
            sig = disparity_sigma_px(rim.before if rim else m["dmap"], rect.P1,
                                     cfg.dense.window, at)  # at the matched pixels only
            if rim is not None:
                sig = rim.sigma_px(sig, rect.P1, at)
            sigma_d = sig.astype(np.float64)
        tri = triangulate_disparity(rect.P1, rect.P2, xy[:, 0], xy[:, 1], m["disparity"],
                                    sigma_d_px=sigma_d, max_reproj_px=cfg.max_reproj_px,
                                    R1=rect.R1)
    if not tri.keep.any():
        raise GeometryError(
            f"no triangulated point within {cfg.max_reproj_px} px reprojection error "
            f"({tri.n_dropped_reproj} dropped, {tri.n_dropped_invalid} invalid)")
    return tri, np.flatnonzero(tri.keep)


def _colours(rl_colour, left, xy, ui, vi, method) -> np.ndarray:
    if method == "dense":
        xi = np.clip(np.round(xy[:, 0]).astype(np.int64), 0, rl_colour.shape[1] - 1)
        yi = np.clip(np.round(xy[:, 1]).astype(np.int64), 0, rl_colour.shape[0] - 1)
        bgr = rl_colour[yi, xi]
    else:
        bgr = left[vi, ui]
    return np.ascontiguousarray(bgr[:, ::-1]).astype(np.uint8)


def _refine_ruts(rs: _Ruts, pts, xy, tri, in_rut, ground, rut_id, cfg: ReconstructConfig,
                 rim: np.ndarray | None = None):
    """The ruts' edges redrawn from the fine points (:func:`lunarviz.rutfinding.geometry.refine_ruts`):
    the run's ground model (the finder's) is refined once with the ring's fine points past
    the ruts' berms (:func:`lunarviz.ground.measure.refine_beside_ruts`, on
    :func:`lunarviz.ground.terrain.refine_terrain`; kept in ``rs.terrain``: the measure
    stage's depths are below the same model), and the depths below it redraw the edges.
    Updates ``rs`` (mask, labels, outlines, terrain) and returns (in_rut, ground, rut_id) per
    point. The ``rim`` points (the gap's) take no part: the refinement sees the points it saw
    without them, and they stay off the ruts."""
    from .ground.measure import refine_beside_ruts
    from .rutfinding.dropped import COARSE_REASONS, dropped_records, joined
    from .rutfinding.geometry import refine_ruts
    from .rutfinding.outlines import rut_outline_uv

    if int(ground.sum()) < cfg.min_ground_points or rs.terrain is None:
        return in_rut, ground, rut_id  # the measure stage refuses it with its message
    sigma = tri.sigma_along_mm(rs.terrain.normal)[tri.keep]
    hollow = in_rut & np.isin(rut_id, [r.id for r in rs.ruts if r.kind == "depression"])
    rs.terrain = refine_beside_ruts(rs.terrain, pts, sigma, ground, in_rut, cfg.rutfind.terrain,
                                    hollow=hollow)
    z = tri.z_mm[tri.keep]
    use = np.ones(len(pts), bool) if rim is None else ~rim
    ids = np.zeros(len(pts), np.int32)
    ids[use], labels = refine_ruts(xy[use], rs.terrain.depth_mm(pts[use]), z[use],
                                   ground[use], rs.labels_r, rs.region_r, cfg.dense_stride,
                                   cfg.rutfind, cfg.rut_min_depth_mm,
                                   tracks=[r.id for r in rs.ruts if r.kind == "track"],
                                   coarse_noise=_coarse_noise(rs))
    # a coarse rut the fine points do not confirm (< min_rut_points left: coarse noise, or
    # unmatched) is dropped, never silently (its record says why); the rest renumbered 1..
    counts = np.bincount(ids, minlength=len(rs.ruts) + 1)
    kept = [r for r in rs.ruts if counts[r.id] >= cfg.rutfind.min_rut_points]
    dropped = dropped_records(rs.ruts, rs.labels_r, xy[use], counts, cfg.dense_stride,
                              cfg.rutfind.min_rut_points)
    remap = np.zeros(max(len(rs.ruts), int(labels.max())) + 1, np.int32)
    for new, r in enumerate(kept, start=1):
        remap[r.id] = new
    ids, labels = remap[ids], remap[labels]
    rs.labels_r, rs.rut_r, rs.original = labels, labels > 0, None
    rs.ruts = tuple(
        dataclasses.replace(r, id=new, outline_uv=rut_outline_uv(rs.rect, labels == new),
                            pair=int(remap[r.pair]) if r.pair and remap[r.pair] else None)
        for new, r in enumerate(kept, start=1))
    if rs.finding is not None:
        rep = rs.finding.report
        rep["n_tracks"] = sum(r.kind == "track" for r in rs.ruts)
        rep["n_depressions"] = sum(r.kind == "depression" for r in rs.ruts)
        rep["dropped_by_fine_pass"] = len(counts) - 1 - len(kept)
        rep["dropped"] = joined(dropped, [r for r in rep.get("dropped", [])
                                          if r.get("reason") in COARSE_REASONS])
        rs.source = _geometry_source(rep)
    in_rut = ids > 0
    return in_rut, ground & ~in_rut, ids.clip(0, 255).astype(np.uint8)


def _coarse_noise(rs: _Ruts):
    """The coarse pass's noise bins (range_mm, sigma_mm) from its report, or None."""
    noise = (rs.finding.report.get("noise") or {}) if rs.finding is not None else {}
    zc, sc = noise.get("range_mm"), noise.get("sigma_mm")
    return (zc, sc) if zc and sc and len(zc) == len(sc) else None


def _measure_stage(pts, ground, in_rut, cfg: ReconstructConfig, terrain=None, sigma=None):
    """Depths, states and hardness (:func:`lunarviz.ground.measure.measure`): below the run's
    ground model ``terrain`` when the geometry finder made one (no fit here), else below a
    plane fitted to ``ground``."""
    from .ground.measure import measure
    from .soil.model import load_model

    n = len(pts) if ground is None else int(ground.sum())
    if n < cfg.min_ground_points:
        raise GeometryError(
            f"only {n} ground points around the rut (need >= {cfg.min_ground_points}) "
            f"for a plane")
    return measure(pts, ground_mask=ground, rut_mask=in_rut,
                   rut_min_depth_mm=cfg.rut_min_depth_mm,
                   model=load_model(cfg.soil_model), threshold_mm=cfg.plane_threshold_mm,
                   radius_mm=cfg.radius_mm, n_neighbours=cfg.n_neighbours, rng=cfg.seed,
                   viewpoint=(0.0, 0.0, 0.0), rough_limit_mm=cfg.verdict.rough_ground_mm,
                   implausible_factor=cfg.verdict.implausible_depth_factor,
                   terrain=terrain, sigma_mm=sigma)


# --------------------------------------------------------------------------- outputs
# written and read by lunarviz.output (its names are imported above, so they import from here)

_DebugImages = DebugImages


def load_reconstruction(output: str | Path, skipped: bool = False) -> Reconstruction:
    """Read output/cloud.ply + report.json back (:func:`lunarviz.output.read_output`) into a
    :class:`Reconstruction` (soil and plane None; the per-point soil columns are in the PLY)."""
    try:
        out = read_output(output, need=(CLOUD, REPORT))
    except SessionError as e:
        raise InputError(f"{e} (run with --force to redo the reconstruction)") from None
    report = dict(out.report, skipped=True) if skipped else out.report
    n = len(out)
    code = out.in_rut_code
    return Reconstruction(
        points_mm=out.points_mm, uv=out.uv, colour=out.colour, depth_mm=out.column("depth_mm"),
        sigma_depth_mm=out.column("sigma_depth_mm"), in_rut=(code == 1) | (code == 2),
        ground=code == 0, soil=None, plane=None, rect_xy=np.full((n, 2), np.nan),
        disparity_px=np.full(n, np.nan), metric=out.metric, report=report,
        floor=code == 2, rut_id=out.rut_id, rim=code == 3, rock=code == 4,
    )
