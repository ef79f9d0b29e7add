"""``lunarviz demo``: rendered rover-rut stereo sessions with exact ground truth, and
chessboard calibration renders of the same rig.

The rig (the paper's): two cameras 100 mm apart on a 1.5 m mast, pitched 45 deg down,
2592 x 1944 px at ``scale=1`` with f ~ 2200 px; the right camera slightly rotated. The
ground (see :mod:`lunarviz.scene`) is seen at ~2.1 m along the optical axis.

Session folder written by :func:`make_demo` (DESIGN.md contract)::

    OUT_DIR/
      left.png, right.png       8-bit grey, rendered (ss x ss rays per pixel)
      calibration.yaml          the true rig (lunarviz.rig.save_rig)
      ground_truth/
        plane.json              true ground plane, left-camera frame: unit normal toward
                                the camera, offset_mm; n.p + d = 0, depth = -(n.p + d)
        depth_mm.npy            (H, W) float32 depth below the plane of each left pixel's
                                centre ray hit (NaN where no hit)
        points_mm.npy           (H, W, 3) float32 that hit in the left-camera frame, mm
        rut_mask.png            uint8 0/255, pixels whose centre ray hits a rut (floor +
                                walls, berms excluded)
        samples.csv             sample pixels: u, v, x_mm, y_mm, z_mm, depth_mm, segment,
                                state, condition, hardness_kgcm2, flags (lunarviz.soil.
                                classify over the rows, rut rows as the overlap rule's
                                neighbours; two states and hardnesses joined by '+')
        segments.json           per rut segment: true depth, expected state(s), extents
        rig.yaml                copy of the true rig
        scene.json              scene parameters, seed, scale, timings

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

from . import atomic
from .errors import InputError
from .progress import bar
from .render import Camera, Renderer, expose, look_at_rotation, render_chessboard, rotation
from .rig import StereoRig, make_rig, save_rig
from .scene import DEFAULT_DEPTHS_MM, Scene, SceneConfig, build_scene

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
BUNDLED_DEMO = Path(__file__).resolve().parents[1] / "assets" / "demo"
TARGET_GROUND_DN = 105.0  # grey level of flat sunlit ground of albedo 1


def bundled_demo_path() -> Path:
    """The demo session shipped in ``assets/demo`` (made by ``lunarviz demo``)."""
    return BUNDLED_DEMO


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
             R_world_ground: np.ndarray | None = None) -> DemoRig:
    """The demo rig at ``scale`` (image size and K scale; distortion does not).

    ``R_world_ground`` is the tilt of the ground (G -> W); identity when None.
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
    p = math.radians(PITCH_DEG)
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


def visible_bounds(cams: list[Camera], step: int = 16) -> tuple[float, float, float, float]:
    """Bounding box (x_min, x_max, y_min, y_max) in G of the plane z = 0 seen by ``cams``."""
    xs, ys = [], []
    for cam in cams:
        w, h = cam.size
        cu, cv = np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float)
        u = np.concatenate([cu, cu, np.zeros_like(cv), np.full_like(cv, w - 1)])
        v = np.concatenate([np.zeros_like(cu), np.full_like(cu, h - 1), cv, cv])
        d = cam.ray_directions(u, v)
        if np.any(d[:, 2] >= -1e-3):
            raise InputError("the demo camera sees the horizon: the ground would not fill "
                             "the frame")
        s = -cam.C_ground[2] / d[:, 2]
        P = cam.C_ground + s[:, None] * d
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


def make_scene(seed: int = 0, scale: float = 1.0, distort: bool = False,
               depths_mm=DEFAULT_DEPTHS_MM) -> tuple[Scene, DemoRig]:
    """The demo ground and the rig over it (no rendering). The scene does not depend on
    ``scale`` or ``distort``: only on ``seed`` and ``depths_mm``."""
    demo_rig(scale, distort)  # validates scale before the slow part
    cfg = replace(SceneConfig(), depths_mm=tuple(float(d) for d in depths_mm))
    from .scene import _tilt_rotation

    R_wg = _tilt_rotation(cfg.slope_x, cfg.slope_y)
    # Bounds from the full-scale undistorted rig, so every scale/distortion sees one scene.
    full = demo_rig(1.0, False, R_wg)
    full_d = demo_rig(1.0, True, R_wg)
    bounds = visible_bounds([full.left, full.right, full_d.left, full_d.right])
    near, far = _rut_visible_y(cfg, [full.left, full.right, full_d.left, full_d.right])
    cfg = replace(cfg, rut_y_range_mm=(near + 60.0, far - 120.0))
    scene = build_scene(cfg, bounds, rng=seed)
    return scene, demo_rig(scale, distort, R_wg)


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
    """
    from . import soil

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    scene, cams = make_scene(seed, scale, distort, depths_mm)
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

    gt = out / "ground_truth"
    for name, img in imgs.items():
        _imwrite(out / f"{name}.png", img)
    save_rig(cams.rig, out / "calibration.yaml")
    save_rig(cams.rig, gt / "rig.yaml")
    _save_npy(gt / "depth_mm.npy", depth)
    _save_npy(gt / "points_mm.npy", P_cam)
    _imwrite(gt / "rut_mask.png", rut_mask)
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
            uv = np.rint(cams.left.project(np.stack([x, y, np.zeros(m)], 1)))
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
    from . import soil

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
    from . import soil

    seg_map = scene.segment_index(P[..., 0], P[..., 1], 2.0)
    out = []
    for k, seg in enumerate(scene.segments):
        d = seg.depth_mm
        r = soil.classify(np.array([d]), mean_depth_mm=np.array([d]), model=model)
        states = r.states_of(0)
        vs, us = np.nonzero(seg_map == k)
        a = 0.5 * scene.config.floor_width_mm
        y0, y1 = seg.y_range_mm
        corners_g = np.array([[seg.x_centre_mm - a, y0, -d], [seg.x_centre_mm + a, y0, -d],
                              [seg.x_centre_mm + a, y1, -d], [seg.x_centre_mm - a, y1, -d]])
        entry = {
            "name": seg.name,
            "rut": ("left", "right")[seg.rut],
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
            "ground_x_range_mm": [seg.x_centre_mm - a, seg.x_centre_mm + a],
            "ground_y_range_mm": [y0, y1],
            "floor_corners_camera_mm": cams.left.to_camera(corners_g).round(3).tolist(),
        }
        out.append(entry)
    return {
        "description": "Rut segments of constant depth (plateaus, transitions excluded). "
        "Floor pixels: left pixels whose centre ray hits the flat floor (2 mm in from its "
        "edges) of the plateau. expected_* from lunarviz.soil.classify at the nominal depth "
        "with the overlap rule's mean x = that depth. Ground frame G: x across, y along the "
        "ruts, z along the plane normal; floor_corners_camera_mm in the left-camera frame.",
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
