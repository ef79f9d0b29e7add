"""A session's output folder: its file names, its writers and its one reader.

    output/
      cloud.ply      every point with every per-point column (layout: :mod:`lunarviz.cloud_io`)
      points.csv     the same points, one row each (columns and formats: :data:`CSV_FORMATS`)
      ground.json    the ground plane (:meth:`lunarviz.ground.plane.Plane.as_dict`), or
                     ``{"metric": false, ...}`` for a projective reconstruction
      ruts.json      the geometry finder's ruts (:func:`ruts_json`)
      surface.ply    the whole usable surface as context (:func:`write_surface`;
                     :mod:`lunarviz.ground.context`)
      profiles.csv   the ruts' transverse sections (:func:`lunarviz.ground.profiles.sections_table`)
      report.json    every figure of the run, written last: its fingerprint marks the rest fresh
      debug/         PNG images of the stages (:class:`DebugImages`)
      exports/       what the viewer and ``lunarviz export-cloud`` write on request

    annotations.json (beside output/, in the session folder) the viewer's labelled picks,
                     samples, measurements and sections (:mod:`lunarviz.annotations`)

Every name above is spelled here only (:data:`CLOUD` ...). :func:`write_outputs` writes the
folder from a :class:`lunarviz.reconstruct.Reconstruction` (any object with its attributes:
this module does not import the pipeline); :func:`read_output` reads it back into one
:class:`OutputRecord`, which every reader of the folder (the pipeline's skip path, the
profiles, the viewer, the traverse table, the commands) goes through.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, atomic, cloud_io
from .errors import InputError, OutputError, SessionError

# the session's folders and the files lunarviz writes into them
OUTPUT_DIR = "output"
DEBUG_DIR = "debug"
EXPORTS_DIR = "exports"
CLOUD = "cloud.ply"
POINTS_CSV = "points.csv"
GROUND = "ground.json"
RUTS = "ruts.json"
PROFILES_CSV = "profiles.csv"
REPORT = "report.json"
SURFACE = "surface.ply"
ANNOTATIONS = "annotations.json"  # SESSION/annotations.json: the viewer's saved annotations
OUTPUT_FILES = (CLOUD, POINTS_CSV, GROUND, REPORT)  # written by every run
JSON_FILES = (GROUND, RUTS, REPORT)
DEFAULT_STEP_MM = 50.0  # profile_step_mm of a report that does not give it

CSV_FORMATS = {
    "u": "%.3f", "v": "%.3f", "x_mm": "%.4f", "y_mm": "%.4f", "z_mm": "%.4f",
    "depth_mm": "%.4f", "sigma_depth_mm": "%.4f", "state": "%s", "condition": "%s",
    "hardness_kgcm2": "%.5f", "hardness_lo_kgcm2": "%.5f", "hardness_hi_kgcm2": "%.5f",
    "flags": "%d", "in_rut": "%d", "red": "%d", "green": "%d", "blue": "%d",
    # the state probabilities (the paper's states; another model's p_<state> are "%.5f" too)
    "p_loose": "%.5f", "p_relatively_loose": "%.5f", "p_natural": "%.5f",
    "p_relatively_compacted": "%.5f", "p_compacted": "%.5f", "state_most_probable": "%d",
    "state_probability": "%.5f", "hardness_dlo_kgcm2": "%.5f", "hardness_dhi_kgcm2": "%.5f",
    "rut_id": "%d",
}


def jsonable(v):
    """``v`` for ``json.dumps``: numpy arrays and scalars as lists and Python numbers, NaN and
    inf as None (report.json, ruts.json and the configuration's ``as_dict``)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    return v


# --------------------------------------------------------------------------- debug images


def colour_disparity(d: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 TURBO picture of a disparity map (1-99 % stretch, black where NaN)."""
    import cv2  # here: the session's folder names above import without OpenCV

    ok = np.isfinite(d)
    img = np.zeros(d.shape + (3,), np.uint8)
    if ok.any():
        lo, hi = np.percentile(d[ok], [1, 99])
        u8 = np.clip((d - lo) / max(hi - lo, 1e-6) * 255, 0, 255)
        u8 = np.where(ok, u8, 0).astype(np.uint8)
        img = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)
        img[~ok] = 0
    return img


class DebugImages:
    """Debug images, PNG-encoded on one background thread while the pipeline runs (OpenCV
    releases the GIL, and most stages use one core), written to ``debug/`` only once every
    stage has succeeded. Fast compression (level 1). Disabled (``add`` does nothing) when
    nothing is written."""

    def __init__(self, enabled: bool = True):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="lunarviz-png")
                      if enabled else None)
        self._jobs: list = []

    def add(self, name: str, image) -> None:
        """Queue ``image`` ((h, w[, 3]) uint8, or a callable making it) as ``debug/name``."""
        if self._pool is not None:
            self._jobs.append((name, self._pool.submit(_encode_png, name, image)))

    def write(self, folder: Path) -> None:
        """Wait for the encodings and write them atomically into ``folder``."""
        for name, job in self._jobs:
            data = job.result()
            with atomic.atomic_path(folder / name) as tmp, open(tmp, "wb") as f:
                f.write(data)
        self._jobs = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        return False


def _encode_png(name: str, image) -> np.ndarray:
    import cv2

    img = image() if callable(image) else image
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise OutputError(f"{DEBUG_DIR}/{name}: could not encode the image")
    return buf


def queue_rut_images(debug: DebugImages, rs, rl: np.ndarray) -> None:
    """The geometry finder's stages: usable surface, coarse depth, the ruts over the image
    (``rs``: the pipeline's rut stage, its ``finding``, ``ruts`` and ``labels_r``)."""
    import cv2

    f = rs.finding
    if f is None:
        return

    def surface():
        vis = cv2.cvtColor(rl, cv2.COLOR_GRAY2BGR)
        bad = ~f.surface.usable
        vis[bad] = (0.4 * vis[bad] + np.array([0, 0, 150])).astype(np.uint8)
        return vis

    def depth():
        d = f.depth
        ok = np.isfinite(d)
        u8 = np.clip((np.where(ok, d, 0) + 5.0) / 30.0 * 255, 0, 255).astype(np.uint8)
        img = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)
        img[~ok] = 0
        return img

    def ruts():
        vis = cv2.cvtColor(rl, cv2.COLOR_GRAY2BGR)
        cols = [(0, 200, 255), (255, 120, 0), (0, 255, 0), (255, 0, 255), (0, 0, 255)]
        for r in rs.ruts:
            m = (rs.labels_r == r.id).astype(np.uint8)
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(vis, cs, -1, cols[(r.id - 1) % len(cols)], 2)
            if cs:
                x, y, _, _ = cv2.boundingRect(max(cs, key=cv2.contourArea))
                cv2.putText(vis, f"{r.id} {r.kind}", (x, max(12, y - 4)),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.6, cols[(r.id - 1) % len(cols)], 2)
        return vis

    debug.add("ruts_00_surface.png", surface)
    debug.add("ruts_01_coarse_depth.png", depth)
    debug.add("ruts_02_found.png", ruts)


def queue_match_images(debug: DebugImages, m: dict, rl: np.ndarray, rr: np.ndarray) -> None:
    """The match stage's pictures: the dense disparity (refined, SGBM, refined mask) or the
    sparse matches drawn across the rectified pair."""
    import cv2

    dm = m.get("dmap")
    if dm is not None:
        debug.add("disparity.png", lambda: colour_disparity(dm.disparity))
        debug.add("disparity_sgbm.png", lambda: colour_disparity(dm.sgbm))
        debug.add("refined_mask.png", lambda: dm.refined.astype(np.uint8) * 255)
        return
    sm = m.get("sparse")
    if sm is None:  # no rut: the coarse pass's points are the cloud (ruts_* images show it)
        return

    def draw():
        vis = cv2.cvtColor(np.hstack([rl, rr]), cv2.COLOR_GRAY2BGR)
        w = rl.shape[1]
        step = max(1, len(sm) // 2000)
        for (x0, y0), (x1, y1) in zip(sm.rect_left[::step], sm.rect_right[::step],
                                      strict=True):
            cv2.line(vis, (int(x0), int(y0)), (int(x1) + w, int(y1)), (0, 255, 0), 1)
        return vis

    debug.add("sparse_matches.png", draw)


# --------------------------------------------------------------------------- ruts and profiles


def rut_profiles_of(rec) -> list:
    """The ruts' transverse sections (:func:`lunarviz.ground.profiles.rut_profiles`, every
    ``profile_step_mm`` of the report's parameters); [] without a metric plane or ruts."""
    if rec.plane is None or not rec.ruts:
        return []
    from .ground.profiles import rut_profiles

    par = rec.report.get("parameters", {})
    step = float(par.get("profile_step_mm") or DEFAULT_STEP_MM)
    model = rec.soil.model if rec.soil is not None else None
    return rut_profiles(rec.points_mm, rec.depth_mm, rec.sigma_depth_mm, rec.rut_id, rec.plane,
                        rec.ruts, step, model=model)


def ruts_json(rec, profiles: list | None = None, slips: dict | None = None,
              wheel=None, n: float | None = None) -> dict:
    """The ``output/ruts.json`` contract: every rut with its outline (original left pixels),
    centreline (left-camera frame, mm), size and depth statistics, the coarse ones of the
    finder and the fine ones of the measured points; with ``profiles`` (of
    :func:`rut_profiles_of`) each rut's "profile" summary (:meth:`RutProfile.summary`); and
    the regions inside the ground no pass could match ("unmeasured", kind "unmeasured":
    outline, area in px and mm^2, shadowed; :class:`lunarviz.stereo.infill.Unmeasured`); the
    coarse ruts the fine pass dropped and the tracks within the matcher's noise ("dropped",
    kind "dropped": outline, area, reason; :mod:`lunarviz.rutfinding.dropped`); the
    rocks the finder found ("rocks", kind "rock": outline in the left image and on the ground,
    height, area; :class:`lunarviz.ground.rocks.Rock`); with
    a rover frame (report.json's ``rover_frame``, :func:`lunarviz.rover_frame.rover_figures`)
    each rut's ``centreline_rover_mm`` and the ground, camera and heights in that frame; with
    ``slips`` (:func:`lunarviz.terramechanics.slip.rut_slips`) each track's slip, its sigma,
    imprint spacing, ``resolved`` and ``slip_reason``; every rut its Bekker ``k_eq``,
    ``k_eq_interval``, ``k_eq_n`` and the simulants it is consistent with under ``wheel`` (the
    [rover] table's, :func:`lunarviz.terramechanics.soils.rut_k_eq`, in ``n``, session.toml's
    ``[soil] n``, when given; None and ``k_eq_why_none`` without one)."""
    from .terramechanics.soils import rut_k_eq

    rep = rec.report.get("rut", {})
    by_id = {pr.rut: pr for pr in profiles or ()}
    rover = dict(rec.report.get("rover_frame") or {})  # lunarviz.rover_frame.rover_figures
    rover_lines = {r["id"]: r["centreline_mm"] for r in rover.pop("ruts", [])}
    ruts = []
    for r in rec.ruts:
        d = r.as_dict()
        d["depth_mm_coarse"] = d.pop("depth_mm")
        sel = (rec.rut_id == r.id) if rec.rut_id is not None else np.zeros(len(rec), bool)
        dd = rec.depth_mm[sel]
        dd = dd[np.isfinite(dd)]
        d["n_points"] = int(sel.sum())
        d["depth_mm"] = ({"median": float(np.median(dd)), "p95": float(np.percentile(dd, 95)),
                          "max": float(dd.max()), "mean": float(dd.mean())} if dd.size else None)
        if r.id in by_id:
            d["profile"] = by_id[r.id].summary()
        if r.id in (slips or {}):  # lunarviz.terramechanics.slip.RutSlip: the whole track's
            d.update(slips[r.id].whole.as_dict())
        if r.id in rover_lines:
            d["centreline_rover_mm"] = rover_lines[r.id]
        if rec.soil is not None:  # most probable state of the rut's depth and its sigma
            from .soil.state_probability import rut_state

            st = rut_state(rec.depth_mm[sel], rec.sigma_depth_mm[sel], rec.soil.model)
            d["state"] = ({"most_probable": st["most_probable"],
                           "probability": st["probability"], "depth_mm": st["depth_mm"],
                           "sigma_mm": st["sigma_mm"]} if st is not None else None)
        d.update(rut_k_eq(d, wheel, n))  # Bekker's k_eq from the floor depth ([rover] wheel)
        ruts.append(d)
    return jsonable({
        "ruts": ruts, "n_tracks": rep.get("n_tracks", 0),
        "n_depressions": rep.get("n_depressions", 0),
        "ground_model": rep.get("ground_model"), "source": rep.get("source"),
        "unmeasured": rep.get("unmeasured", []),
        "dropped": rep.get("dropped", []),  # lunarviz.rutfinding.dropped
        "rocks": rep.get("rocks", []),
        **({"rover_frame": rover} if rover else {}),
        "frames": "outline_uv: original left image pixels; centreline_mm: left-camera frame, mm"
                  + ("; centreline_rover_mm, rover_frame: the camera models' frame "
                     f"({rover.get('frame')}), mm" if rover else ""),
    })


# --------------------------------------------------------------------------- writers


def check_writable(session) -> None:
    """Refuse before any work when an output cannot be written (output/ or debug/ a file,
    an output file a folder), so a failed write never leaves a partial output/. ``session``:
    a :class:`lunarviz.session.Session` (its ``output``, ``debug`` and ``root``)."""
    out, dbg = session.output, session.debug
    for folder in (out, dbg):
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"{folder}: exists and is not a folder (lunarviz writes its "
                              f"outputs there)")
    for name in OUTPUT_FILES:
        if (out / name).is_dir():
            raise OutputError(f"{out / name}: is a folder, cannot write the output file")
    probe = out if out.is_dir() else session.root
    if not os.access(probe, os.W_OK):
        raise OutputError(f"{probe}: not writable")


def write_outputs(session, rec, debug: DebugImages) -> None:
    """Write output/ (cloud.ply, points.csv, debug images, profiles.csv, ruts.json,
    ground.json, report.json last: it carries the time of the other writes as its ``write``
    stage)."""
    out = session.output
    t0, c0 = time.perf_counter(), time.process_time()
    sc = _soil_columns(rec)  # once for both files (the hardness columns are computed)
    write_cloud(out / CLOUD, rec, sc)
    write_points_csv(out / POINTS_CSV, rec, sc)
    ctx = getattr(rec, "surface", None)
    if ctx is not None:
        write_surface(out / SURFACE, ctx)
        rec.report["surface"] = {"file": SURFACE, **ctx.counts}
    elif (out / SURFACE).is_file():  # no context this time (no geometry finder): none stale
        (out / SURFACE).unlink()
    debug.write(session.debug)
    profiles = rut_profiles_of(rec)
    from .terramechanics.rover import rover_from_config
    from .terramechanics.slip import rut_slips, slip_columns
    from .terramechanics.soils import given_n, k_eq_columns

    wheel = rover_from_config(session.config, "session.toml")  # None without [rover]
    soil_n = given_n(session.config, "session.toml")  # [soil] n, None: from the soil catalogue
    slips = rut_slips(rec, profiles, wheel)  # grouser imprints: slip per rut/window
    if profiles:
        from .ground.profiles import sections_table

        cols, fmt = sections_table(profiles, rec.soil.model if rec.soil is not None else None)
        if slips:
            for c, f in zip(slip_columns(profiles, slips), (cols, fmt), strict=True):
                f.update(c)
        for c, f in zip(k_eq_columns(profiles, wheel, soil_n), (cols, fmt), strict=True):
            f.update(c)  # k_eq per 400 mm window (none without a wheel with a load)
        cloud_io.write_csv(out / PROFILES_CSV, cols, fmt)
    elif (out / PROFILES_CSV).is_file():  # no ruts this time: no stale sections
        (out / PROFILES_CSV).unlink()
    if rec.ruts or rec.report.get("rut", {}).get("finder") == "geometry":
        atomic.write_text(out / RUTS, json.dumps(ruts_json(
            rec, profiles, slips, wheel=wheel, n=soil_n),
            indent=1) + "\n")
    ground = ({"metric": True, **rec.plane.as_dict()} if rec.plane is not None else
              {"metric": False, "note": "projective reconstruction: no ground plane in mm"})
    if rec.plane is not None and getattr(rec, "terrain", None) is not None:
        ground["model"] = rec.terrain.as_dict()  # the ground model the depths are below
    atomic.write_text(out / GROUND, json.dumps(ground, indent=2) + "\n")
    rec.report.setdefault("timings_s", {})["write"] = round(time.perf_counter() - t0, 4)
    rec.report.setdefault("timings_cpu_s", {})["write"] = round(time.process_time() - c0, 4)
    atomic.write_text(out / REPORT, json.dumps(rec.report, indent=2) + "\n")


def _soil_columns(rec) -> dict:
    """The soil's per-point columns of both files: PLY types, the CSV's state names and
    condition letters as labels (:class:`lunarviz.cloud_io.Labels`), the probabilities."""
    n = len(rec)
    s = rec.soil
    if s is None:
        return {"state": np.full(n, -1, np.int32), "condition": np.zeros(n, np.uint8),
                "hardness_kgcm2": np.full(n, np.nan, np.float32),
                "hardness_lo_kgcm2": np.full(n, np.nan, np.float32),
                "hardness_hi_kgcm2": np.full(n, np.nan, np.float32),
                "flags": np.zeros(n, np.int32), "names": cloud_io.Labels(np.zeros(n, np.int64),
                                                                       ("",)),
                "letters": cloud_io.Labels(np.zeros(n, np.int64), ("",)),
                "prob": _probability_columns(rec)}
    code = condition_codes(s.condition)
    return {"state": s.state_code.astype(np.int32), "condition": code,  # int32: PLY types
            "hardness_kgcm2": s.hardness_mean_kgcm2.astype(np.float32),
            "hardness_lo_kgcm2": s.hardness_lo_kgcm2.astype(np.float32),
            "hardness_hi_kgcm2": s.hardness_hi_kgcm2.astype(np.float32),
            "flags": s.flags.astype(np.int32),
            # SoilResult.state_names_joined: code k -> code_names[k], -1 -> ""
            "names": cloud_io.Labels(s.state_code, s.model.code_names + ("",)),
            "letters": cloud_io.Labels(code, _LETTERS), "prob": _probability_columns(rec)}


_LETTERS = ("",) + tuple(chr(i) for i in range(1, 256))  # condition code -> its letter


def condition_codes(condition) -> np.ndarray:
    """(n,) uint8 ASCII code of each judgment-condition letter ('' -> 0, 'a' -> 97)."""
    cond = np.asarray(condition, dtype="<U1")
    return cond.view(np.uint32).astype(np.uint8)  # the letters are ASCII


def _probability_columns(rec) -> dict:
    """The state-probability columns (:func:`lunarviz.soil.state_probability.probability_columns`):
    the overlap rule's neighbours as the judgment drew them."""
    from .soil.state_probability import probability_columns

    s, par = rec.soil, rec.report.get("parameters", {})
    if s is None or rec.plane is None:
        return probability_columns(rec.depth_mm, rec.sigma_depth_mm, None)
    return probability_columns(
        rec.depth_mm, rec.sigma_depth_mm, s.model, rec.plane.to_plane_xy(rec.points_mm),
        rec.floor, s, par.get("radius_mm", 200.0), par.get("n_neighbours", 10),
        par.get("seed", 0))


#: the class codes of surface.ply and their names, the one table of them: cloud.ply's in_rut
#: codes (in_rut_code), extended by 5, 6; surface.ply's header names each (``comment class N
#: name``), report.json's ``surface`` counts each by :func:`surface_count_key`
#: (:mod:`lunarviz.ground.context` takes its codes from here)
SURFACE_CLASSES = {0: "ground", 1: "rut", 2: "rut floor", 3: "rim", 4: "rock",
                   5: "unmeasured", 6: "no-ground"}


def surface_count_key(code: int) -> str:
    """report.json's ``surface`` key counting class ``code`` (:data:`SURFACE_CLASSES`): its
    name with spaces and hyphens as underscores, then ``_points`` (6 -> ``no_ground_points``)."""
    return SURFACE_CLASSES[code].replace("-", "_").replace(" ", "_") + "_points"


# surface.ply's properties in order (PLY types: float, uchar)
SURFACE_FIELDS = (("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"),
                  ("blue", "u1"), ("u", "f4"), ("v", "f4"), ("depth_mm", "f4"),
                  ("sigma_depth_mm", "f4"), ("class", "u1"), ("rut_id", "u1"))


def write_surface(path: Path, ctx) -> None:
    """surface.ply (:data:`SURFACE_FIELDS`, binary little-endian, atomic) from a
    :class:`lunarviz.ground.context.SurfaceContext`."""
    p = ctx.points_mm
    cols = {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "red": ctx.colour[:, 0],
            "green": ctx.colour[:, 1], "blue": ctx.colour[:, 2], "u": ctx.uv[:, 0],
            "v": ctx.uv[:, 1], "depth_mm": ctx.depth_mm, "sigma_depth_mm": ctx.sigma_depth_mm,
            "class": ctx.cls, "rut_id": ctx.rut_id}
    comments = [f"lunarviz {__version__} surface context (coarse pass)",
                "frame: left camera (x right, y down, z forward), mm",
                *(f"class {k} {v}" for k, v in SURFACE_CLASSES.items())]
    cloud_io.write_ply(path, cols, comments, types={k: np.dtype(t) for k, t in SURFACE_FIELDS})


def in_rut_code(in_rut, floor=None, rim=None, rock=None) -> np.ndarray:
    """The ``in_rut`` column from the masks: 0 ground margin, 1 rut, 2 rut floor (the
    overlap rule's neighbour candidates), 3 rim (matched in the gap between rut and ring:
    neither rut nor plane-fit ground), 4 rock (a protrusion above the ground model,
    :mod:`lunarviz.ground.terrain`: neither rut nor ground)."""
    in_rut = np.asarray(in_rut, bool)
    code = in_rut.astype(np.uint8)
    if floor is not None:
        code = code + (np.asarray(floor, bool) & in_rut).astype(np.uint8)
    if rim is not None:
        code[np.asarray(rim, bool) & ~in_rut] = 3
    if rock is not None:
        code[np.asarray(rock, bool) & ~in_rut] = 4
    return code


def _rut_ids(rec) -> np.ndarray:
    """(n,) uint8 rut id per point (0: none)."""
    if rec.rut_id is None:
        return rec.in_rut.astype(np.uint8)
    return np.asarray(rec.rut_id, np.uint8)


def cloud_comments(rec) -> list[str]:
    """cloud.ply's header comments: who wrote it, the frame, the state codes' names."""
    comments = [f"lunarviz {__version__} reconstruct ({rec.report.get('method')})",
                "frame: left camera (x right, y down, z forward), "
                + ("mm" if rec.metric else "projective units")]
    if rec.soil is not None:
        comments += [f"state {i} {name}" for i, name in enumerate(rec.soil.model.code_names)]
        comments.append("state -1 invalid")
    return comments


def write_cloud(path: Path, rec, sc: dict | None = None) -> None:
    """cloud.ply (layout in :mod:`lunarviz.cloud_io`); ``sc``: :func:`_soil_columns` of rec."""
    sc = sc if sc is not None else _soil_columns(rec)
    p = rec.points_mm
    cols = {
        "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
        "red": rec.colour[:, 0], "green": rec.colour[:, 1], "blue": rec.colour[:, 2],
        "u": rec.uv[:, 0], "v": rec.uv[:, 1],
        "depth_mm": rec.depth_mm, "sigma_depth_mm": rec.sigma_depth_mm,
        "state": sc["state"], "condition": sc["condition"],
        "hardness_kgcm2": sc["hardness_kgcm2"], "hardness_lo_kgcm2": sc["hardness_lo_kgcm2"],
        "hardness_hi_kgcm2": sc["hardness_hi_kgcm2"], "flags": sc["flags"],
        "in_rut": in_rut_code(rec.in_rut, rec.floor, rec.rim, getattr(rec, "rock", None)),
        "rut_id": _rut_ids(rec),
        **sc["prob"],  # p_<state>..., state_most_probable, state_probability, hardness_d*
    }
    # CLOUD_FIELDS types (every reader keeps them), cast as the record is filled
    cloud_io.write_cloud(path, cols, cloud_comments(rec))


def write_points_csv(path: Path, rec, sc: dict | None = None) -> None:
    """points.csv, one row per point (state names joined by '+' for two states); ``sc``:
    :func:`_soil_columns` of rec."""
    sc = sc if sc is not None else _soil_columns(rec)
    cols = {
        "u": rec.uv[:, 0], "v": rec.uv[:, 1],
        "x_mm": rec.points_mm[:, 0], "y_mm": rec.points_mm[:, 1], "z_mm": rec.points_mm[:, 2],
        "depth_mm": rec.depth_mm, "sigma_depth_mm": rec.sigma_depth_mm,
        "state": sc["names"], "condition": sc["letters"],
        "hardness_kgcm2": sc["hardness_kgcm2"], "hardness_lo_kgcm2": sc["hardness_lo_kgcm2"],
        "hardness_hi_kgcm2": sc["hardness_hi_kgcm2"], "flags": sc["flags"],
        "in_rut": in_rut_code(rec.in_rut, rec.floor, rec.rim, getattr(rec, "rock", None)),
        "red": rec.colour[:, 0], "green": rec.colour[:, 1], "blue": rec.colour[:, 2],
        **sc["prob"], "rut_id": _rut_ids(rec),
    }
    cloud_io.write_csv(path, cols, csv_formats(sc["prob"]))


def csv_formats(prob_columns) -> dict[str, str]:
    """points.csv's formats for the state-probability columns ``prob_columns`` (any soil
    model's ``p_<state>`` names) on top of :data:`CSV_FORMATS`."""
    return dict(CSV_FORMATS, **{k: ("%d" if k == "state_most_probable" else "%.5f")
                                for k in prob_columns})


# --------------------------------------------------------------------------- the reader


def output_dir(where) -> Path:
    """The output folder of ``where``: a :class:`lunarviz.session.Session` (its ``output``)
    or the path of an output folder."""
    return Path(where.output) if hasattr(where, "output") else Path(where)


def is_fresh(where, fp: str) -> bool:
    """Every file of :data:`OUTPUT_FILES` exists and report.json carries fingerprint ``fp``."""
    out = output_dir(where)
    if not all((out / name).is_file() for name in OUTPUT_FILES):
        return False
    try:
        rep = json.loads((out / REPORT).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return False
    return isinstance(rep, dict) and rep.get("fingerprint") == fp


@dataclass(frozen=True)
class OutputRecord:
    """A session's output folder as read by :func:`read_output`.

    Attributes:
        folder: the output folder.
        cloud: cloud.ply's vertex properties by name, as stored ({} when not read).
        comments: cloud.ply's header comments.
        report, ground, ruts: the parsed report.json, ground.json and ruts.json (None when
            missing, not read, or unreadable: ``unreadable`` says why).
        unreadable: {file name: reason} of the files that could not be read.
        surface: surface.ply's properties by name ({} when missing or not read;
            ``read_output(..., surface=True)``).
    """

    folder: Path
    cloud: dict = field(default_factory=dict, repr=False)
    comments: tuple[str, ...] = ()
    report: dict | None = field(default=None, repr=False)
    ground: dict | None = field(default=None, repr=False)
    ruts: dict | None = field(default=None, repr=False)
    unreadable: dict = field(default_factory=dict)
    surface: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.cloud["x"]) if "x" in self.cloud else 0

    def path(self, name: str) -> Path:
        """The path of file ``name`` (one of this module's names) in the folder."""
        return self.folder / name

    def check(self, *names: str) -> None:
        """Raise :class:`SessionError` when one of the files ``names`` could not be read (a
        missing file passes)."""
        for name in names:
            if name in self.unreadable:
                msg = self.unreadable[name]
                raise SessionError(msg if str(self.folder / name) in msg else
                                   f"{self.folder / name}: unreadable ({msg})")

    def column(self, name: str, dtype=np.float64, fill=np.nan) -> np.ndarray:
        """cloud.ply's property ``name`` as ``dtype``, ``fill`` where the cloud lacks it."""
        if name in self.cloud:
            return self.cloud[name].astype(dtype)
        return np.full(len(self), fill, dtype)

    @property
    def points_mm(self) -> np.ndarray:
        """(n, 3) float64 x, y, z."""
        c = self.cloud
        return np.column_stack([c["x"], c["y"], c["z"]]).astype(np.float64)

    @property
    def uv(self) -> np.ndarray:
        """(n, 2) float64 pixel in the original left image."""
        return np.column_stack([self.column("u"), self.column("v")])

    @property
    def colour(self) -> np.ndarray:
        """(n, 3) RGB as stored (uint8)."""
        c = self.cloud
        return np.column_stack([c["red"], c["green"], c["blue"]])

    @property
    def depth_mm(self) -> np.ndarray:
        """(n,) float64 signed depth below the ground plane."""
        return self.column("depth_mm")

    @property
    def sigma_depth_mm(self) -> np.ndarray:
        """(n,) float64 depth sigma (NaN when the cloud lacks it)."""
        return self.column("sigma_depth_mm")

    @property
    def in_rut_code(self) -> np.ndarray:
        """(n,) uint8: 0 ground margin, 1 rut, 2 rut floor, 3 rim, 4 rock (:func:`in_rut_code`)."""
        return self.column("in_rut", np.uint8, 0)

    @property
    def rut_id(self) -> np.ndarray | None:
        """(n,) rut id per point as stored (0 none); None when the cloud has no ``rut_id``."""
        return self.cloud.get("rut_id")

    @property
    def state_names(self) -> dict[int, str]:
        """{state code: name} from the ``state i name`` comments ("a+b": two states)."""
        out = {}
        for c in self.comments:
            parts = c.split(" ", 2)
            if len(parts) == 3 and parts[0] == "state":
                try:
                    out[int(parts[1])] = parts[2]
                except ValueError:
                    continue
        return out

    @property
    def metric(self) -> bool:
        """Millimetres (report.json's ``metric``; True when it does not say)."""
        return bool((self.report or {}).get("metric", True))

    @property
    def plane(self):
        """ground.json's :class:`lunarviz.ground.plane.Plane` (``inliers`` None), or None
        (no ground.json, or a projective reconstruction)."""
        g = self.ground
        if not g or not g.get("metric", True) or "normal" not in g:
            return None
        from .ground.plane import Plane

        return Plane(np.asarray(g["normal"], np.float64), float(g["offset_mm"]), None,
                     float(g.get("rms_mm", math.nan)), int(g.get("n_inliers", 0)),
                     float(g.get("threshold_mm", math.nan)))

    @property
    def step_mm(self) -> float:
        """The profiles' section spacing (report.json's ``profile_step_mm``)."""
        par = (self.report or {}).get("parameters") or {}
        return float(par.get("profile_step_mm") or DEFAULT_STEP_MM)

    @property
    def rut_lines(self) -> tuple:
        """ruts.json's ruts as :class:`lunarviz.ground.profiles.RutLine` (what the profiles
        need); () without ruts.json."""
        from .ground.profiles import RutLine

        out = []
        for r in (self.ruts or {}).get("ruts", []):
            out.append(RutLine(int(r["id"]), str(r.get("kind", "track")),
                               np.asarray(r.get("centreline_mm") or np.zeros((0, 3)),
                                          np.float64).reshape(-1, 3),
                               float(r.get("width_mm") or math.nan),
                               float(r.get("length_mm") or math.nan)))
        return tuple(out)


def read_output(where, need: tuple[str, ...] = (), cloud: bool = True,
                surface: bool = False) -> OutputRecord:
    """Read a session's output folder: cloud.ply (when ``cloud``) and the JSON files that exist.

    Args:
        where: a :class:`lunarviz.session.Session` or the path of its output folder.
        need: the file names (:data:`CLOUD`, :data:`GROUND`, ...) that must be there and
            readable.
        cloud: read cloud.ply (False: only the JSON files, e.g. to look at the verdict first).
        surface: read surface.ply too (when it exists: the viewer's context).

    Raises:
        SessionError: a needed file missing or unreadable (one line naming it and what to do).
    """
    out = output_dir(where)
    session_root = getattr(where, "root", out.parent)
    for name in need:
        if not (out / name).is_file():
            raise SessionError(f"{out / name}: missing (run 'lunarviz reconstruct "
                               f"{session_root}' first)")
    docs, unreadable = {}, {}
    for name in JSON_FILES:
        p = out / name
        if not p.is_file():
            continue
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError too
            unreadable[name] = str(e)
            continue
        if not isinstance(doc, dict):
            unreadable[name] = f"expected a JSON object, found {type(doc).__name__}"
            continue
        docs[name] = doc
    ply, comments = {}, ()
    if cloud and (out / CLOUD).is_file():
        try:
            ply = cloud_io.read_ply(out / CLOUD)
            comments = tuple(ply.pop("comments"))
        except InputError as e:
            unreadable[CLOUD] = str(e)
            ply = {}
    surf = {}
    if surface and (out / SURFACE).is_file():
        try:
            surf = cloud_io.read_ply(out / SURFACE)
            surf.pop("comments", None)
        except InputError as e:
            unreadable[SURFACE] = str(e)
    rec = OutputRecord(folder=out, cloud=ply, comments=comments, report=docs.get(REPORT),
                       ground=docs.get(GROUND), ruts=docs.get(RUTS), unreadable=unreadable,
                       surface=surf)
    rec.check(*need)
    return rec
