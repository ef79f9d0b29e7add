"""report.json's content: the figures of one ``lunarviz reconstruct`` run, assembled from the
stages' records.

:func:`report_dict` builds the report (counts, disparity, depths, the ground model, per-state
figures, timings, parameters); :func:`verdict_dict` the figures the verdict judges and its
answer (:func:`lunarviz.verdict.assess`). The file itself (its name, its writer, its reader) is
:mod:`lunarviz.output`'s; the pipeline that calls these is :mod:`lunarviz.reconstruct`.

``rs`` below is the rut stage's answer (``lunarviz.reconstruct._Ruts``: rectified masks, rut
ids, the ``RutFinding`` of the geometry finder or None, the run's ground model).
"""

from __future__ import annotations

import math

import numpy as np

from . import __version__
from .output import RUTS, jsonable
from .provenance import made_with
from .rover_frame import rover_up_in_left
from .rutfinding.surface import usable_surface
from .stereo.infill import unmeasured_figures
from .verdict import assess, depth_figures, dropped_figures, epipolar_figures, plane_figures


def verdict_dict(cfg, rect, rs, m, in_rut, ground, plane, soil_res, depth, sigma_depth,
                 rl, rut_id, rig=None, uncalibrated=None) -> dict:
    """The figures the verdict judges (:func:`lunarviz.verdict.assess`), and its answer.

    Args:
        cfg: the run's :class:`lunarviz.config.ReconstructConfig`.
        rect: the :class:`lunarviz.stereo.rectification.Rectification`.
        rs: the rut stage's answer (see the module docstring).
        m: the match stage's dict (``dmap`` when dense).
        in_rut, ground: (n,) bool per point; ``rut_id`` (n,) the rut ids.
        plane, soil_res, depth, sigma_depth: the measure stage's answer (None / NaN when not
            metric).
        rl: the rectified left grey image (the usable surface when no finder measured it).
        rig, uncalibrated: the rig (for the rover's up) and why a pair ran uncalibrated.

    Returns:
        The verdict's fields (:meth:`lunarviz.verdict.Verdict.as_dict`) and
        ``verdict_figures``.
    """
    surface = (rs.finding.surface if rs.finding is not None
               else usable_surface(rl, rect.valid_mask("left"), cfg.rutfind.surface))
    # the soil is judged on wheel ruts: with the geometry finder the rut figures count tracks
    # (a crater of 80 points is a depression worth showing, not a rut too thin to judge)
    tracks = [r.id for r in rs.ruts if r.kind == "track"]
    on_tracks = in_rut & np.isin(rut_id, tracks) if rs.finding is not None else in_rut
    fig: dict = {"metric": bool(rect.metric), "ground_points": int(ground.sum()),
                 "rut_points": int(on_tracks.sum()),
                 "usable_fraction": surface.fractions["usable"],
                 "n_ruts": len(tracks) if rs.finding is not None else int(bool(in_rut.any()))}
    if rs.finding is not None:
        noise = rs.finding.report["noise"]
        fig["detectable_fraction"] = noise["detectable_fraction"]
        fig["min_detectable_depth_mm"] = noise["min_detectable_depth_mm"]
        fig.update(unmeasured_figures(rs.finding.report.get("unmeasured", [])))
        fig.update(dropped_figures(rs.finding.report.get("dropped", []), len(rs.ruts),
                                   noise["min_detectable_depth_mm"]))
    if rs.rut_r.any():
        fig["rut_no_surface_fraction"] = float((~surface.usable[rs.rut_r]).mean())
    elif rs.finding is not None:
        fig["rut_no_surface_fraction"] = 0.0
    dm = m.get("dmap")
    if dm is not None:
        fig["disparity_range_px"] = list(dm.disparity_range)
    fig["rig_disparity_range_px"] = list(rect.disparity_bounds)
    fig["uncalibrated_reason"] = uncalibrated
    fig.update(epipolar_figures(rect.epipolar.as_dict() if rect.epipolar is not None else None,
                                rect.native is not None, rect.stats.get("epipolar_matches")))
    if plane is not None:
        g = ground & plane.inliers
        fig["ground_inlier_fraction"] = float(g.sum() / max(int(ground.sum()), 1))
        fig["ground_rms_mm"] = float(plane.rms_mm)  # about the ground model
        fig["ground_model"] = rs.terrain.kind if rs.terrain is not None else "plane"
        if g.any():
            fig["ground_sigma_mm"] = float(np.nanmedian(sigma_depth[g]))
        up = None
        if cfg.camera_pitch_deg is not None:
            p = math.radians(cfg.camera_pitch_deg)
            up = np.array([0.0, -math.cos(p), -math.sin(p)])  # world up in the camera frame
        else:
            up = rover_up_in_left(rig)  # the rover frame's up, when the models give it
        fig.update(plane_figures(plane.normal, plane.offset_mm, up))
    # the soil model is for wheel ruts: a pothole's or a crater's depth beyond the
    # penetrometer's range is measured right, its hardness flagged per point
    if soil_res is not None and in_rut.any():
        model = soil_res.model
        fig["implausible_depth_fraction"] = depth_figures(
            depth[in_rut], model, cfg.verdict)["implausible_depth_fraction"]
        if on_tracks.any():
            fig["depth_outside_calibrated_fraction"] = depth_figures(  # each state's range
                depth[on_tracks], model, cfg.verdict, soil_res.state_code[on_tracks]
            )["depth_outside_calibrated_fraction"]
    v = assess(fig, cfg.verdict)
    return {**v.as_dict(), "verdict_figures": jsonable(fig)}


def rut_report(rs) -> dict:
    """report.json's ``rut``: where the ruts came from, the mask's size, the image cue's
    answer and, with the geometry finder, its report and the ruts (outlines in ruts.json)."""
    rut = rs.rut
    out = {"source": rs.source, "finder": "geometry" if rs.finding is not None else "image",
           "mask_px_rectified": int(rs.rut_r.sum()),
           "image_cue": {"threshold": int(rut.threshold), "polarity": rut.polarity,
                         "mask_px": int(rut.mask.sum()), "score": float(rut.score)}}
    if rs.original is not None:
        out["mask_px"] = int(rs.original.sum())
    if rs.finding is not None:
        out.update(rs.finding.report)
        out["ruts"] = [r.as_dict() | {"outline_uv": None} for r in rs.ruts]
        out["ruts_file"] = RUTS
    return out


def summary_stats(a: np.ndarray) -> dict:
    """n, mean, median, min, max, p05 and p95 of the finite values of ``a`` ({"n": 0} when
    none)."""
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "mean": float(a.mean()), "median": float(np.median(a)),
            "min": float(a.min()), "max": float(a.max()),
            "p05": float(np.percentile(a, 5)), "p95": float(np.percentile(a, 95))}


def report_dict(session, cfg, fp, rect, rs, m, tri, pts, in_rut, ground, plane, soil_res,
                depth, sigma_depth, timings) -> dict:
    """report.json's figures but the verdict's (:func:`verdict_dict`): provenance, the
    rectification, the rut stage, counts, the disparity search, reprojection and depth
    statistics, the plane and the run's ground model, per-state depths and hardness, stage
    timings (wall and CPU) and every parameter; JSON-ready (:func:`lunarviz.output.jsonable`)."""
    counts = {
        "matches": int(len(tri.keep)),
        "dropped_reprojection": tri.n_dropped_reproj,
        "dropped_invalid": tri.n_dropped_invalid,
        "points": int(len(pts)),
        "rut_points": int(in_rut.sum()),
        "ground_points": int(ground.sum()),
        "plane_inliers": int(plane.n_inliers) if plane is not None else 0,
        "match_stages": m["counts"],
    }
    per_state = {}
    if soil_res is not None:
        names = soil_res.model.code_names
        hard = soil_res.hardness_mean_kgcm2
        for code, name in enumerate(names):
            sel = (soil_res.state_code == code) & in_rut
            if sel.any():
                per_state[name] = {"rut_points": int(sel.sum()),
                                   "depth_mm": summary_stats(depth[sel]),
                                   "hardness_kgcm2": summary_stats(hard[sel])}
        per_state["invalid"] = {"rut_points": int(((soil_res.state_code < 0) & in_rut).sum())}
    dm = m.get("dmap")
    rep = {
        "lunarviz_version": __version__,
        "fingerprint": fp,
        "made_with": made_with(session, cfg),  # the settings beyond the session's own
        "session": str(session.root),
        "method": cfg.method,
        "metric": bool(rect.metric),
        "units": "mm" if rect.metric else "projective (no millimetres)",
        "rectification": {"mode": rect.mode, "assumptions": rect.assumptions,
                          "baseline_mm": jsonable(rect.baseline_mm),
                          "stats": jsonable(rect.stats)},
        "rut": rut_report(rs),
        "ruts": ({"n_tracks": rs.finding.report["n_tracks"],
                  "n_depressions": rs.finding.report["n_depressions"], "file": RUTS}
                 if rs.finding is not None else None),
        "counts": counts,
        "disparity": {
            "range_px": list(dm.disparity_range) if dm is not None else None,
            "stated_sigma_px": cfg.sigma_d_px,
            "refine_sigma_px_median": (float(np.nanmedian(dm.sigma_px[dm.refined]))
                                       if dm is not None and dm.refined.any() else None),
            "timings": jsonable(dm.timings) if dm is not None else None,
        },
        "reprojection_px": summary_stats(tri.reproj_px[tri.keep]),
        "depth_mm_rut": summary_stats(depth[in_rut]),
        "depth_mm_ground": summary_stats(depth[ground]),
        "sigma_depth_mm": summary_stats(sigma_depth),
        "plane": plane.as_dict() if plane is not None else None,
        # the one ground model of the run (the finder's, refined beside the ruts): what
        # the depths are below, why it was chosen, and the relief on its own
        "ground_model": rs.terrain.as_dict() if rs.terrain is not None else None,
        "per_state": per_state,
        "timings_s": {k: v for k, v in timings.items() if k != "cpu"},
        "timings_cpu_s": dict(timings.get("cpu", {})),
        "parameters": cfg.as_dict(),
    }
    return jsonable(rep)
