"""``lunarviz demo``: rendered rover-rut stereo sessions with exact ground truth, and
chessboard calibration renders of the same rig.

The rig (the paper's): two cameras 100 mm apart on a 1.5 m mast, pitched 45 deg down,
2592 x 1944 px at ``scale=1`` with f ~ 2200 px; the right camera slightly rotated. The
ground (see :mod:`lunarviz.scenes.scene`) is seen at ~2.1 m along the optical axis.

Session folder written by :func:`make_demo` (DESIGN.md contract)::

    OUT_DIR/
      left.png, right.png       8-bit grey, rendered (ss x ss rays per pixel)
      calibration.yaml          the true rig (lunarviz.calibration.rig.save_rig)
      ground_truth/
        plane.json              true ground plane, left-camera frame: unit normal toward
                                the camera, offset_mm; n.p + d = 0, depth = -(n.p + d)
        depth_mm.npy            (H, W) float32 depth below the plane of each left pixel's
                                centre ray hit (NaN where no hit)
        points_mm.npy           (H, W, 3) float32 that hit in the left-camera frame, mm
        rut_mask.png            uint8 0/255, pixels whose centre ray hits a track (floor +
                                walls, berms excluded); tracks only, no depressions
        rut_ids.png             uint8, 0 = no rut/depression, k = id of the ruts.json
                                feature whose footprint (floor + walls; berms and crater
                                rims excluded) the centre ray hits
        ruts.json               {"features": [{id, kind (track|depression), source (track|
                                crater|footprint|pothole), name (left/right/T3/T4/crater k/
                                footprint/pothole), depth_mm {min, max} (nominal floor),
                                width_mm, length_mm (visible length), visible_px,
                                outline_uv (largest outer contour, ~1 px), outlines_uv (all),
                                centreline_mm (left-camera frame; depressions: the centre)}],
                                "camera": {pitch_deg, mast_height_mm, horizon}}; only
                                features with >= 30 visible pixels (also in rut_ids.png)
        segment_ids.png         uint8, i + 1 = segment i of segments.json whose plateau floor
                                (shrunk by 5 mm) the centre ray hits, 0 elsewhere
        samples.csv             sample pixels: u, v, x_mm, y_mm, z_mm, depth_mm, segment,
                                state, condition, hardness_kgcm2, flags (lunarviz.soil.
                                classify over the rows, rut rows as the overlap rule's
                                neighbours; two states and hardnesses joined by '+')
        segments.json           per rut segment: true depth, expected state(s), extents
        rig.yaml                copy of the true rig
        scene.json              scene parameters, seed, scale, timings

Scene options (keyword arguments of :func:`make_demo` and :func:`make_scene`, flags of
``lunarviz demo``; :class:`SceneOptions`): ``horizon`` (18 deg pitch, the ground continues
as a far field to 3 km, rays that hit nothing are sky: ``depth_mm`` NaN), ``sky``,
``sun_elev_deg``/``sun_az_deg``, ``yaw_deg``, ``curve_mm``, ``ruts`` (0-4), ``rut_albedo``,
``depression``. Their defaults reproduce the original scene file for file (the random draws
happen in the same order).

Per-pixel truth is at pixel centres (the ray through (u, v) = (column, row)); the images are
shaded with ``ss x ss`` sub-rays per pixel, so the truth is the point seen at the centre of
a pixel whose grey value averages the pixel's area.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from .. import atomic
from ..errors import InputError
from ..progress import bar
from .render import Camera, Renderer, expose, look_at_rotation, render_chessboard, rotation
from ..calibration.rig import StereoRig, make_rig, save_rig
from .scene import (
    DEFAULT_DEPTHS_MM,
    DEPRESSIONS,
    TRACK_OFFSETS_MM,
    Scene,
    SceneConfig,
    _depth_along,
    _end_window,
    _track_order,
    build_scene,
    depression_radius_mm,
    layout_coords,
    layout_tracks,
    track_point,
)

log = logging.getLogger(__name__)

FULL_SIZE = (2592, 1944)
MAST_HEIGHT_MM = 1500.0
PITCH_DEG = 45.0
# Intrinsics at scale 1 (pixel-centre convention: integer u, v at pixel centres).
K1_FULL = (2200.0, 2200.0, 1299.8, 968.4)
K2_FULL = (2196.5, 2196.5, 1293.1, 973.6)
D1_DISTORTED = (-0.062, 0.081, 0.0006, -0.0004, -0.021)
D2_DISTORTED = (-0.058, 0.074, -0.0003, 0.0005, -0.018)
RVEC_LEFT_RIGHT = (0.0035, -0.0087, 0.0021)  # right camera slightly rotated (~0.57 deg)
C_RIGHT_IN_LEFT_MM = (100.0, 0.35, -0.6)  # right optical centre in the left-camera frame
ROLL_DEG = 0.4
TARGET_GROUND_DN = 105.0  # grey level of flat sunlit ground of albedo 1
HORIZON_PITCH_DEG = 18.0  # --horizon: a rover mast camera's view, the sky in the top rows
FINE_RANGE_MM = 5000.0  # --horizon: the height field reaches this ground distance
SEGMENT_RANGE_MM = 4000.0  # --horizon: depth segments lie within this ground distance
WORKING_RANGE_MM = 3500.0  # the paper's working range
MIN_FEATURE_PX = 30  # truth features with fewer visible pixels are not listed
SEGMENT_INSET_MM = 5.0  # segment_ids.png: plateau floors shrunk by this much
SKIES = ("black", "bright")
RUT_ALBEDOS = ("darker", "same")


def bundled_demo_path() -> Path:
    """A writable copy, in the user's data folder, of the demo session shipped as package data
    (``lunarviz/data/demo`` = ``assets/demo``, made by ``lunarviz demo``): what ``lunarviz serve``
    opens, so its outputs and exports never land in the package or the source tree
    (:func:`lunarviz.userdata.demo_session`)."""
    from ..userdata import demo_session

    return demo_session()


@dataclass(frozen=True)
class DemoRig:
    """The true rig and its two cameras posed over the ground frame G of a scene.

    Attributes:
        rig: the calibration (left-camera frame, mm).
        left, right: the cameras in G.
    """

    rig: StereoRig
    left: Camera
    right: Camera


def _K(full: tuple[float, float, float, float], scale: float) -> np.ndarray:
    fx, fy, cx, cy = full
    return np.array([[fx * scale, 0.0, (cx + 0.5) * scale - 0.5],
                     [0.0, fy * scale, (cy + 0.5) * scale - 0.5],
                     [0.0, 0.0, 1.0]])


def image_size(scale: float) -> tuple[int, int]:
    """(width, height) at ``scale``."""
    return int(round(FULL_SIZE[0] * scale)), int(round(FULL_SIZE[1] * scale))


def demo_rig(scale: float = 1.0, distort: bool = False,
             R_world_ground: np.ndarray | None = None,
             pitch_deg: float = PITCH_DEG) -> DemoRig:
    """The demo rig at ``scale`` (image size and K scale; distortion does not).

    ``R_world_ground`` is the tilt of the ground (G -> W); identity when None.
    ``pitch_deg``: the cameras' pitch below the horizontal (45; ``--horizon`` 18).
    """
    if not (0.05 <= scale <= 2.0):
        raise InputError(f"--scale: {scale} is outside 0.05-2")
    size = image_size(scale)
    K1, K2 = _K(K1_FULL, scale), _K(K2_FULL, scale)
    D1 = np.array(D1_DISTORTED if distort else (0.0,) * 5)
    D2 = np.array(D2_DISTORTED if distort else (0.0,) * 5)
    R_lr = rotation(RVEC_LEFT_RIGHT)
    c_r = np.array(C_RIGHT_IN_LEFT_MM)
    T = -R_lr @ c_r
    p = math.radians(pitch_deg)
    # World W: x right, y forward, z up. Camera rows x, y (down in the image), z (forward).
    R_cw = look_at_rotation([0.0, math.cos(p), -math.sin(p)], [1.0, 0.0, 0.0])
    R_cw = rotation([0.0, 0.0, math.radians(ROLL_DEG)]) @ R_cw
    C_w = np.array([-50.0, 0.0, MAST_HEIGHT_MM])
    R_wg = np.eye(3) if R_world_ground is None else np.asarray(R_world_ground, np.float64)
    R_cg = R_cw @ R_wg
    C_g = R_wg.T @ C_w
    left = Camera(K1, D1, R_cg, C_g, size)
    right = Camera(K2, D2, R_lr @ R_cg, C_g + R_cg.T @ c_r, size)
    rig = make_rig(K1, D1, K2, D2, R_lr, T, size, meta={"created_by": "lunarviz demo (true rig)"})
    return DemoRig(rig=rig, left=left, right=right)


def visible_bounds(cams: list[Camera], step: int = 16, max_range_mm: float | None = None,
                   ) -> tuple[float, float, float, float]:
    """Bounding box (x_min, x_max, y_min, y_max) in G of the plane z = 0 seen by ``cams``.

    A ray that meets the plane beyond ``max_range_mm`` (ground distance from the camera) or
    not at all (it sees the horizon) counts as the point at that distance in its horizontal
    direction; without ``max_range_mm`` such rays are clipped at ``FINE_RANGE_MM``.
    """
    xs, ys = [], []
    for cam in cams:
        w, h = cam.size
        cu, cv = np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float)
        u = np.concatenate([cu, cu, np.zeros_like(cv), np.full_like(cv, w - 1)])
        v = np.concatenate([np.zeros_like(cu), np.full_like(cu, h - 1), cv, cv])
        d = cam.ray_directions(u, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -cam.C_ground[2] / d[:, 2]
            P = cam.C_ground + s[:, None] * d
        limit = max_range_mm
        if limit is None and np.any(d[:, 2] >= -1e-3):
            limit = FINE_RANGE_MM
        if limit is not None:
            r = np.hypot(P[:, 0] - cam.C_ground[0], P[:, 1] - cam.C_ground[1])
            far = (d[:, 2] >= -1e-3) | ~(r <= limit)
            hd = d[far, :2] / np.linalg.norm(d[far, :2], axis=1, keepdims=True)
            P[far, :2] = cam.C_ground[:2] + limit * hd
        xs += [P[:, 0].min(), P[:, 0].max()]
        ys += [P[:, 1].min(), P[:, 1].max()]
    return min(xs), max(xs), min(ys), max(ys)


def _rut_visible_y(cfg: SceneConfig, cams: list[Camera]) -> tuple[float, float]:
    """(near, far) y in G of the stretch of both rut centre lines that every camera sees."""
    near, far = -np.inf, np.inf
    for cam in cams:
        w, h = cam.size
        u = np.linspace(0, w - 1, 512)
        for row, pick in ((h - 1, "near"), (0, "far")):
            d = cam.ray_directions(u, np.full_like(u, row))
            s = -cam.C_ground[2] / d[:, 2]
            P = cam.C_ground + s[:, None] * d
            for xc in cfg.rut_centres_x_mm:
                y = float(np.interp(xc, P[:, 0], P[:, 1]))
                if pick == "near":
                    near = max(near, y)
                else:
                    far = min(far, y)
    return near, far


@dataclass(frozen=True)
class DemoResult:
    """What :func:`make_demo` wrote and measured.

    Attributes:
        root: the session folder.
        rig: the true rig.
        scene: the ground that was rendered.
        cameras: the two cameras in G.
        timings_s: seconds per stage.
    """

    root: Path
    rig: StereoRig
    scene: Scene
    cameras: DemoRig
    timings_s: dict


def parse_depths(text: str) -> tuple[float, ...]:
    """``"3,5.8,7"`` -> (3.0, 5.8, 7.0); InputError on anything else."""
    try:
        vals = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise InputError(f"--depths: {text!r} is not a comma-separated list of mm") from None
    if not vals:
        raise InputError(f"--depths: {text!r} is empty")
    return vals


@dataclass(frozen=True)
class SceneOptions:
    """What ``lunarviz demo`` can change in the scene (defaults: the original scene).

    Attributes:
        horizon: pitch the cameras 18 deg down (instead of 45) so the far field and the sky
            are in view; the ground continues to the horizon.
        sky: ``"black"`` (lunar: ~0 DN plus sensor noise) or ``"bright"`` (smooth, Mars-like,
            may saturate). Only seen with ``horizon``.
        sun_elev_deg, sun_az_deg: the sun in W (azimuth from +y toward +x).
        yaw_deg: rotate the track layout about G's z axis (positive: counterclockwise seen
            from above, the far end toward -x).
        curve_mm: signed radius of the tracks' (concentric) arcs; None or 0 = straight.
        ruts: number of tracks, 0-4.
        rut_albedo: ``"darker"`` or ``"same"`` (no albedo cue on the rut floor).
        depression: ``"none"``, ``"footprint"`` or ``"pothole"``.
    """

    horizon: bool = False
    sky: str = "black"
    sun_elev_deg: float = 25.0
    sun_az_deg: float = 60.0
    yaw_deg: float = 0.0
    curve_mm: float | None = None
    ruts: int = 2
    rut_albedo: str = "darker"
    depression: str = "none"

    def validated(self) -> SceneOptions:
        """Self with normalised values; InputError naming the option otherwise."""
        if self.sky not in SKIES:
            raise InputError(f"--sky: {self.sky!r}, expected black or bright")
        if not (math.isfinite(self.sun_elev_deg) and 0.0 < self.sun_elev_deg <= 90.0):
            raise InputError(f"--sun-elev: {self.sun_elev_deg}, expected 0-90 deg (above 0)")
        if not math.isfinite(self.sun_az_deg):
            raise InputError(f"--sun-az: {self.sun_az_deg}, expected an angle in deg")
        if not (math.isfinite(self.yaw_deg) and -90.0 <= self.yaw_deg <= 90.0):
            raise InputError(f"--yaw: {self.yaw_deg}, expected -90-90 deg")
        ruts = self.ruts
        if isinstance(ruts, bool) or int(ruts) != ruts or not 0 <= ruts <= 4:
            raise InputError(f"--ruts: {ruts}, expected 0-4")
        curve = self.curve_mm
        if curve is not None and not math.isfinite(curve):
            raise InputError(f"--curve: {curve}, expected a radius in mm")
        curve = None if not curve else float(curve)
        if curve is not None:
            need = 2000.0 + max((abs(o) for o in TRACK_OFFSETS_MM[:int(ruts)]), default=0.0)
            if abs(curve) < need:
                raise InputError(f"--curve: {curve:g}, expected |R| >= {need:.0f} mm "
                                 f"(0 = straight)")
        if self.rut_albedo not in RUT_ALBEDOS:
            raise InputError(f"--rut-albedo: {self.rut_albedo!r}, expected darker or same")
        if self.depression not in DEPRESSIONS:
            raise InputError(f"--depression: {self.depression!r}, expected none, footprint "
                             f"or pothole")
        return replace(self, curve_mm=curve, ruts=int(ruts),
                       sun_elev_deg=float(self.sun_elev_deg), sun_az_deg=float(self.sun_az_deg),
                       yaw_deg=float(self.yaw_deg))

    @classmethod
    def from_kwargs(cls, options: dict) -> SceneOptions:
        """Validated options from keyword arguments; the flag names (``sun_elev``,
        ``sun_az``, ``yaw``, ``curve``) are accepted for the unit-carrying ones."""
        alias = {"sun_elev": "sun_elev_deg", "sun_az": "sun_az_deg", "yaw": "yaw_deg",
                 "curve": "curve_mm"}
        kw = {}
        for k, v in options.items():
            name = alias.get(k, k)
            if name in kw:
                raise InputError(f"make_demo: {k} given twice (as {name})")
            kw[name] = v
        try:
            return cls(**kw).validated()
        except TypeError as e:
            raise InputError(f"make_demo: {e}") from None

    @property
    def pitch_deg(self) -> float:
        return HORIZON_PITCH_DEG if self.horizon else PITCH_DEG

    def plain_tracks(self) -> bool:
        """The original track layout: two straight tracks along y, no far field."""
        return (not self.horizon and self.yaw_deg == 0.0 and self.curve_mm is None
                and self.ruts == 2)


def _ground_hits(cam: Camera, u, v, max_range_mm: float | None = None):
    """G points where the pixel rays meet z = 0 (rows of NaN beyond the range or above
    the horizon)."""
    d = cam.ray_directions(u, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d[:, 2] < -1e-6, -cam.C_ground[2] / d[:, 2], np.nan)
    P = cam.C_ground + s[:, None] * d
    if max_range_mm is not None:
        r = np.hypot(P[:, 0] - cam.C_ground[0], P[:, 1] - cam.C_ground[1])
        P[~(r <= max_range_mm)] = np.nan
    return P


def _pivot_y(cam: Camera, max_range_mm: float | None) -> float:
    """y in G of the middle of the ground seen along the image's centre column."""
    w, h = cam.size
    v = np.linspace(0, h - 1, 400)
    P = _ground_hits(cam, np.full_like(v, (w - 1) / 2), v, max_range_mm)
    y = P[np.isfinite(P[:, 1]), 1]
    return float(0.5 * (y.min() + y.max()))


def _in_view(cam: Camera, P_ground: np.ndarray, margin_px: float = 2.0) -> np.ndarray:
    w, h = cam.size
    front = cam.to_camera(P_ground)[:, 2] > 1.0
    uv = cam.project(np.where(front[:, None], P_ground, cam.C_ground + cam.R_cam_ground[2]))
    return front & (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px) & (
        uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)


def _track_visible_ranges(cfg: SceneConfig, cams: list[Camera],
                          max_range_mm: float | None) -> list[tuple[float, float]]:
    """Per track, (start, end) along it of the longest stretch of its centre line that every
    camera sees (within ``max_range_mm`` ground distance); (0, 0) when none."""
    py = cfg.track_pivot_mm[1]
    R = cfg.curve_radius_mm
    reach = min(0.9 * math.pi * abs(R), 20000.0) if R else 20000.0
    t = py + np.arange(-reach, reach, 10.0)
    out = []
    for tr in layout_tracks(cfg):
        xy = track_point(cfg, tr.offset_mm, t)
        P = np.column_stack([xy, np.zeros(len(t))])
        ok = np.ones(len(t), bool)
        for cam in cams:
            ok &= _in_view(cam, P)
            if max_range_mm is not None:
                ok &= np.hypot(P[:, 0] - cam.C_ground[0], P[:, 1] - cam.C_ground[1]) \
                    <= max_range_mm
        if not ok.any():
            out.append((0.0, 0.0))
            continue
        # longest run of consecutive visible samples
        edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        i = int(np.argmax(ends - starts))
        out.append((float(t[starts[i]]), float(t[ends[i] - 1])))
    return out


def _place_depression(cfg: SceneConfig, cam: Camera, kind: str,
                      rng: np.random.Generator) -> SceneConfig:
    """``cfg`` with a footprint or pothole at a random spot in view, within 3 m, away from
    the tracks."""
    if kind == "footprint":
        size = (float(rng.uniform(280.0, 320.0)), float(rng.uniform(110.0, 130.0)))
        depth, wall, shape = float(rng.uniform(10.0, 25.0)), 12.0, (0.0, 0.0, 0.0, 0.0)
    else:
        diam = float(rng.uniform(300.0, 450.0))
        size = (diam * float(rng.uniform(1.0, 1.12)), diam)
        depth, wall = float(rng.uniform(36.0, 44.0)), 10.0
        shape = (float(rng.uniform(0.03, 0.07)), float(rng.uniform(0, 2 * math.pi)),
                 float(rng.uniform(0.015, 0.035)), float(rng.uniform(0, 2 * math.pi)))
    cfg = replace(cfg, depression=kind, depression_size_mm=size, depression_depth_mm=depth,
                  depression_wall_mm=wall, depression_shape=shape,
                  depression_angle_deg=float(rng.uniform(0.0, 180.0)))
    rad = depression_radius_mm(cfg)
    clear = 0.5 * cfg.rut_width_mm + rad + 40.0
    w, h = cam.size
    ring = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    for _ in range(400):
        u = rng.uniform(0.1, 0.9) * (w - 1)
        v = rng.uniform(0.3, 0.92) * (h - 1)
        P = _ground_hits(cam, [u], [v], 3200.0)[0]
        if not np.isfinite(P).all():
            continue
        lat, _ = layout_coords(cfg, P[0], P[1])
        if any(abs(float(lat) - o) < clear for o in cfg.rut_centres_x_mm):
            continue
        edge = np.column_stack([P[0] + 1.1 * rad * np.cos(ring), P[1] + 1.1 * rad * np.sin(ring),
                                np.zeros(len(ring))])
        if not _in_view(cam, edge, 4.0).all():
            continue
        return replace(cfg, depression_centre_mm=(float(P[0]), float(P[1])))
    raise InputError(f"--depression: {kind}: no room in view away from the "
                     f"{len(cfg.rut_centres_x_mm)} tracks")


def make_scene(seed: int = 0, scale: float = 1.0, distort: bool = False,
               depths_mm=DEFAULT_DEPTHS_MM, **options) -> tuple[Scene, DemoRig]:
    """The demo ground and the rig over it (no rendering). The scene does not depend on
    ``scale`` or ``distort``: only on ``seed``, ``depths_mm`` and the options.

    Keyword options: those of :class:`SceneOptions` (``horizon``, ``sky``, ``sun_elev_deg``,
    ``sun_az_deg``, ``yaw_deg``, ``curve_mm``, ``ruts``, ``rut_albedo``, ``depression``; the
    flag spellings ``sun_elev``, ``sun_az``, ``yaw``, ``curve`` work too); their defaults give
    the original scene, bit for bit.
    """
    opt = SceneOptions.from_kwargs(options)
    demo_rig(scale, distort)  # validates scale before the slow part
    cfg = replace(SceneConfig(), depths_mm=tuple(float(d) for d in depths_mm))
    if opt != SceneOptions():
        cfg = replace(cfg, sun_elevation_deg=opt.sun_elev_deg, sun_azimuth_deg=opt.sun_az_deg,
                      sky=opt.sky, rut_albedo=opt.rut_albedo, far_field=opt.horizon,
                      rut_centres_x_mm=TRACK_OFFSETS_MM[:opt.ruts], yaw_deg=opt.yaw_deg,
                      curve_radius_mm=opt.curve_mm)
    from .scene import _tilt_rotation

    R_wg = _tilt_rotation(cfg.slope_x, cfg.slope_y)
    # Bounds from the full-scale undistorted rig, so every scale/distortion sees one scene.
    full = demo_rig(1.0, False, R_wg, opt.pitch_deg)
    full_d = demo_rig(1.0, True, R_wg, opt.pitch_deg)
    cams4 = [full.left, full.right, full_d.left, full_d.right]
    bounds = visible_bounds(cams4, max_range_mm=FINE_RANGE_MM if opt.horizon else None)
    if opt.plain_tracks():
        near, far = _rut_visible_y(cfg, cams4)
        cfg = replace(cfg, rut_y_range_mm=(near + 60.0, far - 120.0))
    else:
        cfg = replace(cfg, track_pivot_mm=(0.0, _pivot_y(
            full.left, WORKING_RANGE_MM if opt.horizon else None)))
        vis = _track_visible_ranges(cfg, cams4, SEGMENT_RANGE_MM if opt.horizon else None)
        ranges = tuple((a + 60.0, b - 120.0) if b - a > 180.0 else (a, a) for a, b in vis)
        cfg = replace(cfg, track_ranges_mm=ranges)
        if ranges:
            cfg = replace(cfg, rut_y_range_mm=max(ranges, key=lambda r: r[1] - r[0]))
    if opt.depression != "none":
        cfg = _place_depression(cfg, full.left, opt.depression, np.random.default_rng([seed, 4]))
    scene = build_scene(cfg, bounds, rng=seed)
    return scene, demo_rig(scale, distort, R_wg, opt.pitch_deg)


def plane_in_camera(scene: Scene, cam: Camera) -> tuple[np.ndarray, float]:
    """Ground plane z_G = 0 in ``cam``'s frame: unit normal toward the camera and offset d
    (n.p + d = 0); depth = -(n.p + d) = -z_G."""
    n = cam.R_cam_ground @ np.array([0.0, 0.0, 1.0])
    return n, float(cam.C_ground[2])


def make_demo(
    out_dir: str | Path,
    seed: int = 0,
    scale: float = 1.0,
    distort: bool = False,
    depths_mm=DEFAULT_DEPTHS_MM,
    ss: int = 2,
    samples_per_segment: int = 16,
    ground_samples: int = 60,
    **options,
) -> DemoResult:
    """Render a stereo session with ground truth into ``out_dir`` (see the module docstring).

    Args:
        out_dir: the session folder (created; existing demo files are replaced).
        seed: seeds the ground (roughness, texture, rocks, craters), the samples and the
            sensor noise. Same seed and arguments -> identical files.
        scale: image size and K scale (1 = 2592 x 1944, f = 2200 px).
        distort: apply (and record) OpenCV distortion.
        depths_mm: rut segment depths, nearest first in the left rut.
        ss: sub-rays per pixel along each axis.
        samples_per_segment, ground_samples: rows of ``samples.csv``.
        **options: scene options (:class:`SceneOptions`: ``horizon``, ``sky``,
            ``sun_elev_deg``, ``sun_az_deg``, ``yaw_deg``, ``curve_mm``, ``ruts``,
            ``rut_albedo``, ``depression``); the defaults give the original scene.
    """
    from .. import soil

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    scene, cams = make_scene(seed, scale, distort, depths_mm, **options)
    opt = SceneOptions.from_kwargs(options)
    timings["scene_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    renderer = Renderer(scene)
    timings["mesh_s"] = time.perf_counter() - t0
    rng = np.random.default_rng([seed, 1])
    w, h = cams.rig.image_size

    t0 = time.perf_counter()
    gain = TARGET_GROUND_DN / (scene.config.ambient + max(scene.sun_ground[2], 0.05))
    with bar(3 * h, f"demo: render {w}x{h}", unit="row") as pb:
        imgs = {}
        for name, cam in (("left", cams.left), ("right", cams.right)):
            imgs[name] = expose(renderer.render(cam, ss=ss, pbar=pb), rng, gain)
        # Per-pixel truth: the left camera's centre rays.
        P = np.empty((h, w, 3), np.float64)
        rows_per = max(1, 2_000_000 // w)
        for r0 in range(0, h, rows_per):
            r1 = min(h, r0 + rows_per)
            P[r0:r1] = renderer.cast_pixels(cams.left, slice(r0, r1)).points_ground.reshape(
                r1 - r0, w, 3)
            pb.update(r1 - r0)
    timings["render_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth = (-P[..., 2]).astype(np.float32)
    P_cam = cams.left.to_camera(P.reshape(-1, 3)).reshape(h, w, 3).astype(np.float32)
    rut_mask = np.where(scene.rut_footprint(P[..., 0], P[..., 1]) & np.isfinite(depth),
                        255, 0).astype(np.uint8)
    n_c, d_c = plane_in_camera(scene, cams.left)
    rut_ids, features = _truth_features(scene, renderer, cams, P)
    seg_ids = scene.segment_index(P[..., 0], P[..., 1], SEGMENT_INSET_MM) + 1
    seg_ids = np.where(np.isfinite(depth), seg_ids, 0).astype(np.uint8)

    gt = out / "ground_truth"
    for name, img in imgs.items():
        _imwrite(out / f"{name}.png", img)
    save_rig(cams.rig, out / "calibration.yaml")
    save_rig(cams.rig, gt / "rig.yaml")
    _save_npy(gt / "depth_mm.npy", depth)
    _save_npy(gt / "points_mm.npy", P_cam)
    _imwrite(gt / "rut_mask.png", rut_mask)
    _imwrite(gt / "rut_ids.png", rut_ids)
    _imwrite(gt / "segment_ids.png", seg_ids)
    camera_meta = {"pitch_deg": opt.pitch_deg, "mast_height_mm": MAST_HEIGHT_MM,
                   "horizon": opt.horizon}
    atomic.write_text(gt / "ruts.json", json.dumps({
        "description": "Truth features of the left image: tracks (wheel ruts) and compact "
        "depressions (craters, a footprint, a pothole). id = value in rut_ids.png (0 = none); "
        "footprint = floor + walls, berms and crater rims excluded (rut_mask.png: tracks "
        f"only). Features with < {MIN_FEATURE_PX} visible pixels are neither listed nor in "
        "rut_ids.png. depth_mm: nominal floor depths (a crater: its bowl's centre). "
        "length_mm: visible length (tracks: of the centre line seen by the left camera). "
        "outline_uv: the largest outer contour of the feature's pixels (cv2.findContours, "
        "approxPolyDP 1 px), outlines_uv: all of them. centreline_mm: left-camera frame, mm, "
        "nominal floor points of the visible centre line (depressions: the centre).",
        "features": features,
        "camera": camera_meta,
    }, indent=1) + "\n")
    tilt = math.degrees(math.acos(float(np.clip(scene.R_world_ground[2, 2], -1, 1))))
    atomic.write_text(gt / "plane.json", json.dumps({
        "frame": "left camera (OpenCV: x right, y down, z forward), mm",
        "convention": "n . p + offset_mm = 0; depth_mm = -(n . p + offset_mm), positive below "
                      "the ground; n is the unit normal toward the camera",
        "normal": n_c.tolist(),
        "offset_mm": d_c,
        "camera_height_mm": d_c,
        "tilt_from_level_deg": tilt,
        "sun_direction_camera": (cams.left.R_cam_ground @ scene.sun_ground).tolist(),
        "sun_elevation_over_plane_deg": math.degrees(math.asin(float(scene.sun_ground[2]))),
    }, indent=2) + "\n")

    samples = _samples(scene, renderer, cams, rng, samples_per_segment, ground_samples)
    model = soil.load_model()
    is_rut = samples["segment"] >= 0
    res = soil.classify(samples["depth"], xy_mm=samples["xy"], neighbour_mask=is_rut,
                        model=model, rng=seed)
    _write_samples(gt / "samples.csv", samples, res, scene)
    segs = _segments_json(scene, cams, P, depth, model)
    atomic.write_text(gt / "segments.json", json.dumps(segs, indent=2) + "\n")
    timings["truth_s"] = time.perf_counter() - t0
    atomic.write_text(gt / "scene.json", json.dumps({
        "created_by": "lunarviz demo",
        "seed": seed, "scale": scale, "distort": distort, "ss": ss,
        "image_size": [w, h],
        "truth_at": "pixel centres (one ray per pixel); images average ss x ss sub-rays",
        "config": _jsonable(asdict(scene.config)),
        "R_world_ground": scene.R_world_ground.tolist(),
        "left_camera_in_ground": {"R_cam_ground": cams.left.R_cam_ground.tolist(),
                                  "C_ground_mm": cams.left.C_ground.tolist()},
        "craters_xyr_mm": scene.craters.round(2).tolist(),
        "rocks_xyr_mm": scene.rocks.round(2).tolist(),
        "options": asdict(opt),
        "camera": camera_meta,
        "tracks": [{"name": tr.name, "offset_mm": tr.offset_mm, "range_mm": list(tr.range_mm),
                    "extent_mm": [v if math.isfinite(v) else None for v in tr.extent_mm]}
                   for tr in scene.tracks],
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }, indent=2) + "\n")
    log.info("demo: wrote %s (%dx%d) in %.1f s", out, w, h, sum(timings.values()))
    return DemoResult(root=out, rig=cams.rig, scene=scene, cameras=cams, timings_s=timings)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _imwrite(path: Path, img: np.ndarray) -> None:
    with atomic.atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise InputError(f"{path}: could not write the image")


def _save_npy(path: Path, arr: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, arr)
    atomic.write_bytes(path, buf.getvalue())


def _outlines(mask: np.ndarray) -> list[list[list[int]]]:
    """Outer contours of ``mask`` (largest first), approximated to ~1 px."""
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cs = sorted(cs, key=lambda c: -cv2.contourArea(c) - len(c))
    return [cv2.approxPolyDP(c, 1.0, True).reshape(-1, 2).tolist() for c in cs]


def _track_centreline(scene: Scene, renderer: Renderer, cam: Camera, tr,
                      step_mm: float = 5.0) -> np.ndarray:
    """(n, 3) G nominal floor points of the track's centre line that the camera sees (its
    pixel ray meets the surface within 10 mm of the point)."""
    cfg = scene.config
    ny, nx = scene.heights_mm.shape
    if tr.bounded:
        a, b = tr.extent_mm
    else:  # through the whole height field: its along range is y
        a, b = scene.y0, scene.y0 + scene.grid_mm * (ny - 1)
    t = np.arange(a, b, step_mm)
    xy = track_point(cfg, tr.offset_mm, t)
    order, y_range = _track_order(tr, scene.segments)
    z = -_depth_along(cfg, order, t, y_range) * _end_window(tr, t)
    P = np.column_stack([xy, z])
    ok = _in_view(cam, P, 0.0)
    idx = np.flatnonzero(ok)
    if len(idx):
        uv = cam.project(P[idx])
        hits = renderer.cast(cam, uv[:, 0], uv[:, 1])
        err = np.linalg.norm(hits.points_ground[:, :2] - P[idx, :2], axis=1)
        ok[idx] = hits.valid & (err < 10.0)
    return P[ok]


def _truth_features(scene: Scene, renderer: Renderer, cams: DemoRig, P: np.ndarray,
                    ) -> tuple[np.ndarray, list[dict]]:
    """``rut_ids.png`` and the ``features`` of ``ruts.json`` from the left pixels' true G
    points ``P`` (h, w, 3)."""
    cfg = scene.config
    X, Y = P[..., 0], P[..., 1]
    hit = np.isfinite(X)
    cands = []
    for tr in scene.tracks:
        segs = [s.depth_mm for s in scene.segments if s.rut == tr.index] or [tr.depths_mm[0]]
        cands.append(("track", "track", tr.name, scene.track_footprint(tr.index, X, Y), {
            "depth_mm": {"min": min(segs), "max": max(segs)},
            "width_mm": cfg.rut_width_mm, "track": tr}))
    if cfg.depression != "none":
        L, W = cfg.depression_size_mm
        cx, cy = cfg.depression_centre_mm
        d = cfg.depression_depth_mm
        cands.append(("depression", cfg.depression, cfg.depression,
                      scene.depression_footprint(X, Y), {
                          "depth_mm": {"min": d, "max": d}, "width_mm": W, "length_mm": L,
                          "centre": (cx, cy, -d), "profile": "flat"}))
    for k, (cx, cy, rad) in enumerate(scene.craters):
        d = 0.2 * rad
        cands.append(("depression", "crater", f"crater {k + 1}",
                      scene.crater_footprint(k, X, Y), {
                          "depth_mm": {"min": d, "max": d}, "width_mm": 2 * rad,
                          "length_mm": 2 * rad, "centre": (cx, cy, -d), "profile": "bowl"}))
    ids = np.zeros(X.shape, np.uint8)
    features = []
    for kind, source, name, mask, extra in cands:
        m = mask & hit & (ids == 0)
        n = int(m.sum())
        if n < MIN_FEATURE_PX or len(features) >= 255:
            continue
        fid = len(features) + 1
        ids[m] = fid
        outlines = _outlines(m)
        f = {"id": fid, "kind": kind, "source": source, "name": name,
             "depth_mm": extra["depth_mm"], "width_mm": float(extra["width_mm"])}
        if kind == "track":
            tr = extra["track"]
            C = _track_centreline(scene, renderer, cams.left, tr)
            f["length_mm"] = float(5.0 * len(C))
            keep = C[::10] if len(C) else C
            if len(C) and (len(C) - 1) % 10:
                keep = np.vstack([keep, C[-1:]])
            f["centreline_mm"] = cams.left.to_camera(keep).round(2).tolist() if len(C) else []
            f["lateral_offset_mm"] = tr.offset_mm
        else:
            f["length_mm"] = float(extra["length_mm"])
            f["centreline_mm"] = cams.left.to_camera(np.array([extra["centre"]])).round(2).tolist()
            f["centre_ground_mm"] = [round(float(v), 2) for v in extra["centre"]]
            f["profile"] = extra["profile"]
        f["visible_px"] = n
        f["outline_uv"] = outlines[0] if outlines else []
        f["outlines_uv"] = outlines
        features.append(f)
    return ids, features


def _samples(scene: Scene, renderer: Renderer, cams: DemoRig, rng: np.random.Generator,
             per_segment: int, n_ground: int) -> dict:
    """Sample pixels with exact truth: rut-floor points of every segment, plus ground."""
    cfg = scene.config
    w, h = cams.rig.image_size
    rows_uv, rows_seg = [], []
    margin = 12.0
    for k, seg in enumerate(scene.segments):
        y0, y1 = seg.y_range_mm
        got = 0
        for _ in range(6):  # a few rounds of candidates until per_segment are found
            m = 4 * per_segment
            x = seg.x_centre_mm + rng.uniform(-1, 1, m) * (0.5 * cfg.floor_width_mm - margin)
            y = rng.uniform(y0 + margin, y1 - margin, m)
            xy = track_point(cfg, x, y)  # lateral, along -> G (identity by default)
            uv = np.rint(cams.left.project(np.stack([xy[:, 0], xy[:, 1], np.zeros(m)], 1)))
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            uv = np.unique(uv[ok], axis=0)
            if len(uv) == 0:
                continue
            uv = uv[rng.permutation(len(uv))]
            hits = renderer.cast(cams.left, uv[:, 0], uv[:, 1])
            Pg = hits.points_ground
            good = hits.valid & (scene.segment_index(Pg[:, 0], Pg[:, 1], 4.0) == k)
            good &= _visible(renderer, cams.right, Pg)
            for q in uv[good][: per_segment - got]:
                if not any((q == r).all() for r in rows_uv):
                    rows_uv.append(q)
                    rows_seg.append(k)
                    got += 1
            if got >= per_segment:
                break
    # Undisturbed ground: away from ruts, berms, craters and rocks.
    got = 0
    for _ in range(6):
        m = 4 * n_ground
        uv = np.stack([rng.integers(0, w, m), rng.integers(0, h, m)], 1).astype(np.float64)
        hits = renderer.cast(cams.left, uv[:, 0], uv[:, 1])
        Pg = hits.points_ground
        s, _ = scene.rut_coordinates(Pg[:, 0], Pg[:, 1])
        good = hits.valid & (s > 0.5 * cfg.rut_width_mm + 40.0)
        for feats, f in ((scene.craters, 2.5), (scene.rocks, 1.5)):
            for cx, cy, rad in feats:
                good &= np.hypot(Pg[:, 0] - cx, Pg[:, 1] - cy) > f * rad
        if cfg.depression != "none":
            good &= scene.depression_sd(Pg[:, 0], Pg[:, 1]) > 40.0
        if scene.far is not None:  # on the height field, not the far plane
            fx0, fy0, fx1, fy1 = scene.far.fine_rect
            good &= (Pg[:, 0] > fx0) & (Pg[:, 0] < fx1) & (Pg[:, 1] > fy0) & (Pg[:, 1] < fy1)
        good &= _visible(renderer, cams.right, Pg)
        for q in uv[good][: n_ground - got]:
            rows_uv.append(q)
            rows_seg.append(-1)
            got += 1
        if got >= n_ground:
            break
    uv = np.array(rows_uv, dtype=np.float64).reshape(-1, 2)
    hits = renderer.cast(cams.left, uv[:, 0], uv[:, 1])
    Pg = hits.points_ground
    return {
        "uv": uv.astype(np.int64),
        "P_ground": Pg,
        "P_cam": cams.left.to_camera(Pg),
        "xy": Pg[:, :2].copy(),
        "depth": -Pg[:, 2],
        "segment": np.array(rows_seg, dtype=np.int64),
    }


def _visible(renderer: Renderer, cam: Camera, Pg: np.ndarray, tol_mm: float = 0.05) -> np.ndarray:
    """True where the G points are the first hit of ``cam``'s ray toward them."""
    uv = cam.project(Pg)
    w, h = cam.size
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    hits = renderer.cast(cam, uv[:, 0], uv[:, 1])
    err = np.linalg.norm(hits.points_ground - Pg, axis=1)
    return inside & hits.valid & (err < tol_mm)


def _write_samples(path: Path, s: dict, res, scene: Scene) -> None:
    from .. import soil

    names = res.state_names_joined()
    model = res.model
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["u", "v", "x_mm", "y_mm", "z_mm", "depth_mm", "segment", "state",
                 "condition", "hardness_kgcm2", "flags"])
    for i in range(len(s["uv"])):
        states = res.states_of(i)
        hard = "+".join(f"{res.hardness_kgcm2[i, model.index(st)]:.4f}" for st in states)
        seg = scene.segments[s["segment"][i]].name if s["segment"][i] >= 0 else "ground"
        x, y, z = s["P_cam"][i]
        wr.writerow([int(s["uv"][i, 0]), int(s["uv"][i, 1]), f"{x:.4f}", f"{y:.4f}", f"{z:.4f}",
                     f"{s['depth'][i]:.4f}", seg, names[i], res.condition[i], hard,
                     "|".join(soil.flag_names(res.flags[i]))])
    atomic.write_text(path, buf.getvalue())


def _segments_json(scene: Scene, cams: DemoRig, P: np.ndarray, depth: np.ndarray,
                   model) -> dict:
    from .. import soil

    seg_map = scene.segment_index(P[..., 0], P[..., 1], 2.0)
    out = []
    for k, seg in enumerate(scene.segments):
        d = seg.depth_mm
        r = soil.classify(np.array([d]), mean_depth_mm=np.array([d]), model=model)
        states = r.states_of(0)
        vs, us = np.nonzero(seg_map == k)
        a = 0.5 * scene.config.floor_width_mm
        y0, y1 = seg.y_range_mm
        cfg = scene.config
        lat = np.array([seg.x_centre_mm - a, seg.x_centre_mm + a, seg.x_centre_mm + a,
                        seg.x_centre_mm - a])
        xy = track_point(cfg, lat, np.array([y0, y0, y1, y1]))
        corners_g = np.column_stack([xy, np.full(4, -d)])
        # The floor's outline sampled along its edges (for curved tracks its bounding box).
        tt = np.linspace(y0, y1, 33)
        edge = np.concatenate([track_point(cfg, seg.x_centre_mm - a, tt),
                               track_point(cfg, seg.x_centre_mm + a, tt)])
        entry = {
            "name": seg.name,
            "rut": scene.tracks[seg.rut].name,
            "segment_id": k + 1,
            "index": seg.index,
            "depth_mm": d,
            "expected_states": states,
            "expected_state": "+".join(states),
            "expected_condition": str(r.condition[0]),
            "expected_hardness_kgcm2": {st: float(r.hardness_kgcm2[0, model.index(st)])
                                        for st in states},
            "floor_pixels": int(len(vs)),
            "true_median_depth_mm": float(np.median(depth[vs, us])) if len(vs) else None,
            "true_mean_depth_mm": float(np.mean(depth[vs, us])) if len(vs) else None,
            "pixel_bbox_uv": [int(us.min()), int(vs.min()), int(us.max()), int(vs.max())]
            if len(vs) else None,
            "ground_x_range_mm": [float(edge[:, 0].min()), float(edge[:, 0].max())],
            "ground_y_range_mm": [float(edge[:, 1].min()), float(edge[:, 1].max())],
            "along_range_mm": [y0, y1],
            "lateral_offset_mm": seg.x_centre_mm,
            "floor_is_rectangle": not cfg.curve_radius_mm,
            "floor_corners_camera_mm": cams.left.to_camera(corners_g).round(3).tolist(),
        }
        out.append(entry)
    return {
        "description": "Rut segments of constant depth (plateaus, transitions excluded). "
        "Floor pixels: left pixels whose centre ray hits the flat floor (2 mm in from its "
        "edges) of the plateau. expected_* from lunarviz.soil.classify at the nominal depth "
        "with the overlap rule's mean x = that depth. Ground frame G: x across, y along the "
        "ruts, z along the plane normal; floor_corners_camera_mm in the left-camera frame "
        "(on curved tracks the chord quadrilateral, floor_is_rectangle false). "
        "ground_truth/segment_ids.png: segment_id of the plateau floor (shrunk by "
        "segment_ids_inset_mm on every side) each left pixel's centre ray hits, 0 elsewhere; "
        "along_range_mm and lateral_offset_mm are in the track layout's coordinates "
        "(= y and x of G for the default layout).",
        "segment_ids_inset_mm": SEGMENT_INSET_MM,
        "rut_width_mm": scene.config.rut_width_mm,
        "floor_width_mm": scene.config.floor_width_mm,
        "transition_mm": scene.config.transition_mm,
        "segments": out,
    }


# --------------------------------------------------------------------------- chessboards


def board_poses(cams: DemoRig, n: int, squares: tuple[int, int], square_mm: float,
                rng: np.random.Generator, margin_px: float = 8.0,
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random board poses (R, t: X_left = R X_board + t) fully seen by both cameras."""
    cols, rows = squares
    cam_l = replace(cams.left, R_cam_ground=np.eye(3), C_ground=np.zeros(3))
    R_lr, T = cams.rig.R, cams.rig.T
    cam_r = replace(cams.right, R_cam_ground=R_lr, C_ground=-R_lr.T @ T)
    outline = _board_outline(squares, square_mm)
    centre_b = np.array([(cols - 2) / 2 * square_mm, (rows - 2) / 2 * square_mm, 0.0])
    K = cams.left.K
    w, h = cams.left.size
    poses = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > 200 * n:
            raise InputError("--chessboard: could not place the board in view of both cameras")
        z = rng.uniform(500.0, 1200.0)
        R = rotation([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)])
        ux, vy = rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h
        c = np.array([(ux - K[0, 2]) / K[0, 0] * z, (vy - K[1, 2]) / K[1, 1] * z, z])
        t = c - R @ centre_b
        P_l = outline @ R.T + t
        if np.any(P_l[:, 2] < 200):
            continue
        ok = True
        for cam in (cam_l, cam_r):
            uv = cam.project(P_l)
            if (uv[:, 0].min() < margin_px or uv[:, 1].min() < margin_px
                    or uv[:, 0].max() > w - 1 - margin_px or uv[:, 1].max() > h - 1 - margin_px):
                ok = False
                break
        if ok:
            poses.append((R, t))
    return poses


def _board_outline(squares, square_mm, border=1.0, per_edge=24) -> np.ndarray:
    cols, rows = squares
    x0, x1 = (-1 - border) * square_mm, (cols - 1 + border) * square_mm
    y0, y1 = (-1 - border) * square_mm, (rows - 1 + border) * square_mm
    s = np.linspace(0, 1, per_edge)
    pts = [np.stack([x0 + (x1 - x0) * s, np.full_like(s, y0)], 1),
           np.stack([x0 + (x1 - x0) * s, np.full_like(s, y1)], 1),
           np.stack([np.full_like(s, x0), y0 + (y1 - y0) * s], 1),
           np.stack([np.full_like(s, x1), y0 + (y1 - y0) * s], 1)]
    p = np.concatenate(pts)
    return np.concatenate([p, np.zeros((len(p), 1))], 1)


def make_chessboards(
    out_dir: str | Path,
    views: int = 20,
    squares: tuple[int, int] = (12, 9),
    square_mm: float = 30.0,
    seed: int = 0,
    scale: float = 1.0,
    distort: bool = False,
    ss: int = 4,
) -> DemoRig:
    """Render ``views`` chessboard pairs (``left_NN.png``, ``right_NN.png``) of the demo rig,
    with the true rig (``calibration.yaml``) and the board poses (``boards.json``) beside them.

    ``squares`` counts squares as the paper does (12 x 9 squares = 11 x 8 inner corners).
    """
    if views < 1:
        raise InputError(f"--views: {views}, expected at least 1")
    if min(squares) < 3:
        raise InputError(f"--board: {squares[0]}x{squares[1]} squares, expected at least 3x3")
    if not (square_mm > 0):
        raise InputError(f"--square-mm: {square_mm}, expected a positive size")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    cams = demo_rig(scale, distort)
    rng = np.random.default_rng([seed, 2])
    poses = board_poses(cams, views, squares, square_mm, rng)
    cam_l = replace(cams.left, R_cam_ground=np.eye(3), C_ground=np.zeros(3))
    R_lr, T = cams.rig.R, cams.rig.T
    cam_r = replace(cams.right, R_cam_ground=R_lr, C_ground=-R_lr.T @ T)
    outline = _board_outline(squares, square_mm)
    records = []
    nd = max(2, len(str(views)))
    jobs = []
    for i, (R, t) in enumerate(poses):
        for name, cam, Rc, tc in (("left", cam_l, R, t), ("right", cam_r, R_lr @ R, R_lr @ t + T)):
            jobs.append((f"{name}_{i + 1:0{nd}d}.png", cam, Rc, tc, cam.project(outline @ R.T + t)))
        records.append({"view": i + 1, "R_left_board": R.tolist(), "t_left_board_mm": t.tolist()})

    def one(job):
        _, cam, Rc, tc, uv = job
        return _render_board_bbox(cam, Rc, tc, squares, square_mm, ss, uv)

    w, h = cams.rig.image_size
    with bar(len(jobs), f"demo: chessboards {w}x{h}", unit="img") as pb, \
            ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as ex:
        # Rendering in threads; the noise is drawn in order, so files do not depend on timing.
        for job, img in zip(jobs, ex.map(one, jobs)):
            _imwrite(out / job[0], expose(img, rng, 230.0))
            pb.update(1)
    written = {job[0] for job in jobs}
    stale = sorted(p.name for p in out.glob("*.png")
                   if p.name.startswith(("left", "right")) and p.name not in written)
    if stale:
        log.warning("%s: %d older view(s) not from this run are still there (e.g. %s); "
                    "calibrate would pair them too", out, len(stale), stale[0])
    save_rig(cams.rig, out / "calibration.yaml")
    atomic.write_text(out / "boards.json", json.dumps({
        "created_by": "lunarviz demo --chessboard",
        "squares": list(squares), "inner_corners": [squares[0] - 1, squares[1] - 1],
        "square_mm": square_mm, "seed": seed, "scale": scale, "distort": distort,
        "board_frame": "origin at the first inner corner, x along the columns, y along the "
                       "rows (mm); X_left = R X_board + t",
        "views": records,
    }, indent=2) + "\n")
    return cams


def _render_board_bbox(cam, R, t, squares, square_mm, ss, outline_uv) -> np.ndarray:
    """Render only the board's bounding box at ``ss`` x ``ss``; the rest is background."""
    w, h = cam.size
    background = 0.35
    img = np.full((h, w), background, np.float32)
    u0 = max(0, int(np.floor(outline_uv[:, 0].min())) - 4)
    u1 = min(w, int(np.ceil(outline_uv[:, 0].max())) + 5)
    v0 = max(0, int(np.floor(outline_uv[:, 1].min())) - 4)
    v1 = min(h, int(np.ceil(outline_uv[:, 1].max())) + 5)
    K = cam.K.copy()
    K[0, 2] -= u0
    K[1, 2] -= v0
    # A crop keeps the model exact only without distortion's dependence on the centre:
    # distortion acts on normalised coordinates, so shifting the principal point is exact.
    sub = Camera(K, cam.D, cam.R_cam_ground, cam.C_ground, (u1 - u0, v1 - v0))
    img[v0:v1, u0:u1] = render_chessboard(sub, R, t, squares, square_mm, ss=ss,
                                          background=background)
    return img
