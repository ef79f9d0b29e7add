"""Accuracy of a reconstruction against a ``lunarviz demo`` session's ground truth.

Used by the tests and ``bench/bench_reconstruct.py``. Rut-bottom points are reconstructed
points whose true surface point (``ground_truth/points_mm.npy`` at the nearest left pixel)
lies on the flat floor of a rut segment, shrunk by ``inset_mm``: read from the per-pixel
truth ``ground_truth/segment_ids.png`` (segment i + 1 of ``segments.json``, made with
``segment_ids_inset_mm``), so curved and yawed tracks are exact too; sessions without it
(older renders) or another inset fall back to the rectangle ``floor_corners_camera_mm``.
The true depth of a point is its depth below the true undisturbed surface,
``ground_truth/depth_below_surface_mm.npy`` (``depth_mm.npy``, below the true plane, in renders
made before it existed: without relief or ripples the two are the same), bilinearly
interpolated at its (u, v).

:func:`rut_detection` scores a predicted rut mask against ``ground_truth/rut_ids.png`` and
``ruts.json`` within the working range; :func:`point_classes` reads the class of each point's
pixel (``ground_truth/class_ids.png``: ground, rut, rock, ripple crest, depression), e.g. to
check that no rock is reported as a depression. :func:`scene_relief` and :func:`true_section`
give the analytic relief across a rut section (floor, width at half depth, berm), for the
profiles.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

log = logging.getLogger(__name__)


def _inside_quad(p2: np.ndarray, quad2: np.ndarray, inset: float) -> np.ndarray:
    c = quad2.mean(axis=0)
    ok = np.ones(len(p2), bool)
    for i in range(4):
        a, b = quad2[i], quad2[(i + 1) % 4]
        e = b - a
        nrm = np.array([-e[1], e[0]]) / np.linalg.norm(e)
        if (c - a) @ nrm < 0:
            nrm = -nrm
        ok &= (p2 - a) @ nrm >= inset
    return ok


def evaluate(uv: np.ndarray, depth_mm: np.ndarray, session_root: str | Path,
             normal=None, state_code=None, inset_mm: float = 5.0) -> dict:
    """Compare per-point depths (and optionally plane normal and states) with the truth.

    Args:
        uv: (n, 2) original left pixels of the points.
        depth_mm: (n,) estimated depth below the ground (the undisturbed surface).
        session_root: the demo session folder.
        normal: (3,) estimated ground normal (left-camera frame) or None.
        state_code: (n,) estimated SoilResult.state_code or None.
        inset_mm: rut-floor rectangles are shrunk by this much.

    Returns:
        dict: per-point stats on rut-bottom points (median, p95, bias of depth - truth, mm),
        per-segment (median estimated vs median true depth), normal angle (deg), state
        agreement.
    """
    from .. import soil as soil_mod

    gt = Path(session_root) / "ground_truth"
    below_surface = gt / "depth_below_surface_mm.npy"
    D = np.load(below_surface if below_surface.exists() else gt / "depth_mm.npy").astype(
        np.float32)
    P = np.load(gt / "points_mm.npy").astype(np.float32)
    seg_doc = json.loads((gt / "segments.json").read_text())
    segs = seg_doc["segments"]
    plane = json.loads((gt / "plane.json").read_text())
    n_true = np.asarray(plane["normal"], float)
    H, W = D.shape
    uv = np.asarray(uv, np.float64)
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
    from scipy.ndimage import map_coordinates

    true = map_coordinates(D.astype(np.float64), [uv[:, 1], uv[:, 0]], order=1, mode="nearest",
                           prefilter=False)
    Pt = P[vi, ui].astype(np.float64)
    # in-plane basis of the true plane
    ref = np.array([1.0, 0, 0])
    e1 = ref - n_true * (ref @ n_true)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_true, e1)
    p2 = np.column_stack([Pt @ e1, Pt @ e2])
    seg_id = np.full(len(uv), -1)
    ids_png = gt / "segment_ids.png"
    exact = ids_png.exists() and seg_doc.get("segment_ids_inset_mm") == inset_mm
    if exact:
        ids = cv2.imread(str(ids_png), cv2.IMREAD_UNCHANGED)
        if ids is None or ids.shape != (H, W):
            raise InputError(f"{ids_png}: unreadable or not {W}x{H}")
        seg_id = ids[vi, ui].astype(np.int64) - 1
        seg_id[~np.isfinite(Pt).all(axis=1)] = -1
    else:
        if not all(s.get("floor_is_rectangle", True) for s in segs):
            log.warning("evaluate: inset %.1f mm differs from segment_ids.png's; curved "
                        "floors approximated by their chord quadrilaterals", inset_mm)
        for k, s in enumerate(segs):
            q = np.asarray(s["floor_corners_camera_mm"], float)
            q2 = np.column_stack([q @ e1, q @ e2])
            inside = _inside_quad(p2, q2, inset_mm) & np.isfinite(Pt).all(axis=1)
            seg_id[inside & (seg_id < 0)] = k
    err = np.asarray(depth_mm, float) - true
    floor = (seg_id >= 0) & np.isfinite(err)
    out: dict = {"n_points": int(len(uv)), "n_floor": int(floor.sum())}
    if floor.any():
        e = err[floor]
        out.update(median_abs_mm=float(np.median(np.abs(e))),
                   p95_abs_mm=float(np.percentile(np.abs(e), 95)),
                   bias_mm=float(np.median(e)))
    # The overlap rule applied to the TRUE depths at the same points, neighbours drawn among the
    # true rut-floor points: the answer a perfect measurement would give. On the demo's 0.4 m
    # segments a 200 mm circle reaches the adjacent segments, so a 5.8 mm floor is not always
    # (j): compare with this, not only with the nominal state.
    rule_codes = None
    if state_code is not None and floor.any():
        rule_codes = soil_mod.classify(
            np.where(np.isfinite(true), true, 0.0), xy_mm=p2, neighbour_mask=floor, rng=0
        ).state_code
    per_seg = []
    for k, s in enumerate(segs):
        sel = floor & (seg_id == k)
        row = {"name": s["name"], "depth_mm": s["depth_mm"], "n": int(sel.sum())}
        if sel.any():
            row["median_est_mm"] = float(np.median(np.asarray(depth_mm)[sel]))
            row["median_true_mm"] = float(np.median(true[sel]))
            row["error_mm"] = row["median_est_mm"] - row["median_true_mm"]
            if state_code is not None:
                model = soil_mod.load_model()
                names = np.array(model.code_names + ("",), dtype=object)
                codes, counts = np.unique(np.asarray(state_code)[sel], return_counts=True)
                mode = str(names[codes[np.argmax(counts)]])
                exp = "+".join(s["expected_states"])
                row["state"] = mode
                row["expected_state"] = exp
                row["state_ok"] = mode == exp
                # the segment judged as one area, as the paper judges a region: its median
                # measured depth, with x = that median
                med = row["median_est_mm"]
                area = soil_mod.classify([med], model=model, mean_depth_mm=[med]).state_code[0]
                row["area_state"] = str(names[area])
                row["area_state_ok"] = row["area_state"] == exp
                rc, rn = np.unique(rule_codes[sel], return_counts=True)
                row["rule_state"] = str(names[rc[np.argmax(rn)]])
                row["rule_state_ok"] = mode == row["rule_state"]
        per_seg.append(row)
    out["segments"] = per_seg
    errs = [abs(r["error_mm"]) for r in per_seg if "error_mm" in r]
    out["segment_max_abs_error_mm"] = float(max(errs)) if errs else None
    if normal is not None:
        c = abs(float(np.dot(np.asarray(normal, float), n_true)))
        out["normal_error_deg"] = math.degrees(math.acos(min(1.0, c)))
    if state_code is not None and floor.any():
        model = soil_mod.load_model()
        edges = np.unique(model.depth_ranges_mm.ravel())
        far = floor & (np.min(np.abs(true[:, None] - edges[None, :]), axis=1) > 1.0)
        if far.any():
            ref_codes = soil_mod.classify(true[far], model=model).state_code
            out["state_agreement"] = float(np.mean(np.asarray(state_code)[far] == ref_codes))
            out["state_points"] = int(far.sum())
        out["segments_state_ok"] = int(sum(bool(r.get("state_ok")) for r in per_seg))
        out["segments_rule_state_ok"] = int(sum(bool(r.get("rule_state_ok")) for r in per_seg))
        out["segments_area_state_ok"] = int(sum(bool(r.get("area_state_ok")) for r in per_seg))
        out["segments_with_points"] = int(sum(r["n"] > 0 for r in per_seg))
    return out


def rut_detection(pred_mask: np.ndarray, session_root: str | Path,
                  max_range_mm: float = 3500.0, min_required_px: int = 50) -> dict:
    """Score a predicted rut mask against a demo session's truth features.

    Only pixels whose true 3D point lies within ``max_range_mm`` of the left camera count,
    on both sides (farther pixels and sky are excluded from the prediction too).

    Args:
        pred_mask: (H, W) bool, True where a rut or depression is predicted, in the
            original left image.
        session_root: the demo session folder (``ground_truth/rut_ids.png``, ``ruts.json``,
            ``points_mm.npy``).
        max_range_mm: the working range (the paper's: 3.5 m).
        min_required_px: features with fewer in-range pixels are not required.

    Returns:
        dict: ``iou``, ``precision``, ``recall`` (pixels, in range; NaN when undefined),
        ``true_px``, ``pred_px``, ``in_range_px``; ``features``: per truth feature ``id``,
        ``kind``, ``source``, ``name``, ``in_range_px``, ``covered`` (fraction of its
        in-range pixels inside pred_mask), ``found`` (covered >= 0.5), ``required``
        (in_range_px >= min_required_px); ``required``/``found_required`` counts and
        ``feature_recall`` (found / required, NaN without required features).
    """
    gt = Path(session_root) / "ground_truth"
    ids_png = gt / "rut_ids.png"
    if ids_png.exists():
        ids = cv2.imread(str(ids_png), cv2.IMREAD_UNCHANGED)
        meta = json.loads((gt / "ruts.json").read_text())["features"]
    else:  # an older render: the tracks' mask, one feature per connected region
        mask = cv2.imread(str(gt / "rut_mask.png"), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise InputError(f"{gt}: no rut_ids.png or rut_mask.png")
        n, ids = cv2.connectedComponents((mask > 0).astype(np.uint8))
        ids = ids.astype(np.uint8)
        meta = [{"id": k, "kind": "track", "source": "track", "name": f"region {k}"}
                for k in range(1, n)]
    P = np.load(gt / "points_mm.npy", mmap_mode="r")
    pred = np.asarray(pred_mask)
    if pred.shape != ids.shape:
        raise InputError(f"rut_detection: pred_mask is {pred.shape}, the session's left "
                         f"image is {ids.shape}")
    pred = pred.astype(bool)
    rng_mm = np.sqrt(np.einsum("hwc,hwc->hw", P, P, dtype=np.float64))
    inr = np.isfinite(rng_mm) & (rng_mm <= max_range_mm)
    out = mask_scores(pred, ids, inr, meta, min_required_px)
    out["max_range_mm"] = float(max_range_mm)
    return out


def mask_scores(pred: np.ndarray, ids: np.ndarray, inr: np.ndarray, meta: list,
                min_required_px: int = 50) -> dict:
    """Score a predicted rut mask against per-pixel truth ids (the part of
    :func:`rut_detection` that reads no files; :mod:`lunarviz.scenes.inject` uses it too).

    Args:
        pred: (H, W) bool predicted rut mask.
        ids: (H, W) truth feature id per pixel (0: none).
        inr: (H, W) bool, the pixels that count (both sides).
        meta: the truth features: dicts with ``id``, ``kind``, ``source``, ``name``.
        min_required_px: features with fewer counted pixels are not required.

    Returns:
        dict: as :func:`rut_detection` (without ``max_range_mm``).
    """
    pred = np.asarray(pred).astype(bool)
    truth = (ids > 0) & inr
    p = pred & inr
    tp = int((truth & p).sum())
    n_t, n_p = int(truth.sum()), int(p.sum())
    union = int((truth | p).sum())
    nan = float("nan")
    out: dict = {
        "iou": tp / union if union else nan,
        "precision": tp / n_p if n_p else nan,
        "recall": tp / n_t if n_t else nan,
        "true_px": n_t, "pred_px": n_p, "in_range_px": int(inr.sum()),
    }
    feats = []
    for f in meta:
        m = (ids == f["id"]) & inr
        n = int(m.sum())
        cov = float((m & pred).sum() / n) if n else 0.0
        feats.append({"id": int(f["id"]), "kind": f["kind"], "source": f.get("source"),
                      "name": f.get("name"), "in_range_px": n, "covered": cov,
                      "found": bool(n and cov >= 0.5), "required": n >= min_required_px})
    req = [f for f in feats if f["required"]]
    out["features"] = feats
    out["required"] = len(req)
    out["found_required"] = sum(f["found"] for f in req)
    out["feature_recall"] = out["found_required"] / len(req) if req else nan
    return out


def point_classes(uv: np.ndarray, session_root: str | Path) -> np.ndarray:
    """(n,) uint8 class of the left pixel nearest each point's original (u, v), from
    ``ground_truth/class_ids.png`` (its legend in ``rocks.json``: 0 ground, 1 rut, 2 rock,
    3 ripple crest zone, 4 depression, 255 no hit)."""
    path = Path(session_root) / "ground_truth" / "class_ids.png"
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if ids is None:
        raise InputError(f"{path}: missing or unreadable (rendered before class_ids.png "
                         f"existed? render the scene again)")
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, ids.shape[1] - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, ids.shape[0] - 1)
    return ids[v, u]


def scene_relief(session_root: str | Path) -> tuple:
    """The demo scene's analytic relief from ``ground_truth/scene.json``: (SceneConfig,
    R_cam_ground, C_ground_mm, tracks, segments), for :func:`true_section`."""
    import ast

    from .config import SceneConfig
    from .tracks import layout_segments, layout_tracks

    sj = json.loads((Path(session_root) / "ground_truth" / "scene.json").read_text())

    def lit(v):
        return ast.literal_eval(v) if isinstance(v, str) else v

    cfg = SceneConfig(**{k: tuple(v) if isinstance(v, list) else v
                         for k, v in lit(sj["config"]).items()})
    lc = lit(sj["left_camera_in_ground"])
    tracks = layout_tracks(cfg)
    return (cfg, np.array(lc["R_cam_ground"]), np.array(lc["C_ground_mm"]), tracks,
            layout_segments(cfg, tracks))


def true_section(relief: tuple, sec, step_mm: float, dt_mm: float = 0.5,
                 n_along: int = 21) -> tuple[float, float, float]:
    """(floor depth, width at half depth, berm height), mm, of the scene's analytic relief
    (no roughness) across the section ``sec`` (a :class:`lunarviz.ground.profiles.Section`: its
    centre, direction and left in the camera frame), averaged over ``n_along`` lines within
    +-step/2 along the track, sampled every ``dt_mm`` across it; the berm is the highest point
    within 60 mm outside the half-depth crossings, as the profiles measure it."""
    from .tracks import _rut_relief

    cfg, R, C, tracks, segs = relief
    c, d, lf = R.T @ sec.centre_mm + C, R.T @ sec.direction, R.T @ sec.left
    t = np.arange(-200.0, 200.0 + dt_mm / 50, dt_mm)
    a = np.linspace(-step_mm / 2, step_mm / 2, n_along)
    z = _rut_relief(cfg, c[0] + t[None, :] * lf[0] + a[:, None] * d[0],
                    c[1] + t[None, :] * lf[1] + a[:, None] * d[1], tracks, segs).mean(axis=0)
    i0 = int(np.argmin(z))
    floor = -float(z[i0])
    lo = i0 - int(np.argmax(z[i0::-1] >= -floor / 2))
    hi = i0 + int(np.argmax(z[i0:] >= -floor / 2))
    berm = max(z[(t < t[lo]) & (t > t[lo] - 60)].max(), z[(t > t[hi]) & (t < t[hi] + 60)].max())
    return floor, float(t[hi] - t[lo]), float(berm)
