"""Where the dense per-segment depth bias comes from, with the demo's exact ground truth.

For every reconstructed point the true surface point is read from ``ground_truth/points_mm.npy``
at the point's original left pixel (bilinear), projected with the rectified cameras, giving
the true disparity of that rectified pixel. The depth error of a rut-floor point is split into

* ``plane``: estimated plane vs the true plane, at the estimated point;
* ``point``: the estimated point's depth below the TRUE plane minus the true depth (the
  disparity error, seen along the normal).

Printed: per segment (range, error split, disparity error in px), disparity error of floor and
ground points binned by range, by sub-pixel phase of the true disparity and by image column.

    .venv/bin/python bench/analysis_dense_bias.py SESSION [SESSION ...] [--true-rut-mask]
        [--dense KEY=VALUE ...]   (DenseConfig overrides, e.g. --dense iterations=5;
                                   --dense 'field_fit="auto"' is the narrow-floor
                                   re-centring, off by default; 'baseline_mm=100' the rig's)
        [--cfg KEY=VALUE ...]     (ReconstructConfig overrides, e.g. --cfg ground_gap_frac=0.01)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.ndimage import map_coordinates

from lunarviz.stereo.dense import DenseConfig
from lunarviz.scenes.evaluate import evaluate
from lunarviz.reconstruct import ReconstructConfig, _load_inputs, reconstruct
from lunarviz.stereo.rectify import rectify
from lunarviz.session import open_session


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return map_coordinates(img.astype(np.float64), [uv[:, 1], uv[:, 0]], order=1,
                           mode="nearest", prefilter=False)


def _binned(x: np.ndarray, y: np.ndarray, edges) -> list[str]:
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        s = (x >= a) & (x < b) & np.isfinite(y)
        if s.sum() >= 50:
            out.append(f"[{a:g},{b:g}) n={int(s.sum())} med={np.median(y[s]):+.4f}")
    return out


def analyse(root: Path, cfg: ReconstructConfig) -> dict:
    rec = reconstruct(root, cfg, write=False)
    gt = root / "ground_truth"
    P = np.load(gt / "points_mm.npy")
    D = np.load(gt / "depth_mm.npy")
    plane = json.loads((gt / "plane.json").read_text())
    n_t, off_t = np.asarray(plane["normal"], float), float(plane["offset_mm"])
    left, right, rig = _load_inputs(open_session(root))
    rect = rectify(left, right, rig)
    uv = rec.uv
    Xt = np.column_stack([_bilinear(P[..., k], uv) for k in range(3)])
    true_depth = _bilinear(D, uv)
    # true disparity of the rectified pixel: project the true point with both cameras
    # (the true point is read at the pixel's own original position, so its left projection
    # is the rectified pixel to 1e-4 px: the true disparity is that pixel's x minus the right
    # projection)
    h2 = Xt @ rect.P2[:, :3].T + rect.P2[:, 3]
    d_true = rec.rect_xy[:, 0] - h2[:, 0] / h2[:, 2]
    d_err = rec.disparity_px - d_true
    dep_tp = -(rec.points_mm @ n_t + off_t)  # estimated point below the TRUE plane
    e_tot = rec.depth_mm - true_depth
    e_plane = rec.depth_mm - dep_tp
    e_point = dep_tp - true_depth
    ev = evaluate(uv, rec.depth_mm, root, rec.plane.normal)
    # floor membership as evaluate computes it (re-derived: segment quads inset 5 mm)
    from lunarviz.scenes.evaluate import _inside_quad

    segs = json.loads((gt / "segments.json").read_text())["segments"]
    ref = np.array([1.0, 0, 0])
    e1 = ref - n_t * (ref @ n_t)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_t, e1)
    H, W = D.shape
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
    Pt = P[vi, ui].astype(np.float64)
    p2 = np.column_stack([Pt @ e1, Pt @ e2])
    seg_id = np.full(len(uv), -1)
    for k, s in enumerate(segs):
        q = np.asarray(s["floor_corners_camera_mm"], float)
        inside = _inside_quad(p2, np.column_stack([q @ e1, q @ e2]), 5.0)
        seg_id[inside & (seg_id < 0)] = k
    rng_mm = np.linalg.norm(rec.points_mm, axis=1)
    # the plane the same ground pixels would give with PERFECT points (least squares on the
    # true surface points of the estimated plane's inliers): what the scene itself (roughness,
    # rocks, berms in the ring) does to the plane, independent of matching
    inl = rec.ground & np.isfinite(Xt).all(axis=1)
    if rec.plane is not None and getattr(rec.plane, "inliers", None) is not None:
        inl &= rec.plane.inliers
    c = Xt[inl].mean(axis=0)
    _, _, vt = np.linalg.svd(Xt[inl] - c, full_matrices=False)
    n_p = vt[2] * np.sign(vt[2] @ n_t)
    dep_pp = -((rec.points_mm - c) @ n_p)  # below the perfect-points plane
    e_scene_plane = dep_pp - dep_tp
    rows = []
    for k, s in enumerate(segs):
        sel = (seg_id == k) & np.isfinite(e_tot)
        if not sel.any():
            continue
        est = np.median(rec.depth_mm[sel]) - np.median(true_depth[sel])
        rows.append({
            "name": s["name"], "n": int(sel.sum()),
            "range_m": round(float(np.median(rng_mm[sel])) / 1e3, 2),
            "error_mm": round(float(est), 3),
            "plane_mm": round(float(np.median(e_plane[sel])), 3),
            "plane_from_true_pts_mm": round(float(np.median(e_scene_plane[sel])), 3),
            "point_mm": round(float(np.median(e_point[sel])), 3),
            "d_err_px": round(float(np.median(d_err[sel])), 4),
            "d_true_px": round(float(np.median(d_true[sel])), 1),
            # the floor's width in the rectified image: d * width / baseline
            "floor_px": round(float(np.median(d_true[sel])) * float(
                json.loads((gt / "segments.json").read_text())["floor_width_mm"])
                / float(np.linalg.norm(rect.P2[0, 3] / rect.P2[0, 0])), 1),
            "true_depth_mm": round(float(np.median(true_depth[sel])), 2),
        })
    floor = seg_id >= 0
    ground = rec.ground & np.isfinite(d_err)
    out = {
        "session": str(root),
        "summary": {k: ev[k] for k in ("median_abs_mm", "p95_abs_mm", "bias_mm",
                                       "segment_max_abs_error_mm")},
        "segments": rows,
        "ground_d_err_px_median": float(np.median(d_err[ground])),
        "floor_d_err_px_median": float(np.median(d_err[floor])),
        "ground_point_mm_median": float(np.median(e_point[ground])),
        "ground_true_depth_median": float(np.median(true_depth[ground])),
    }
    frac = d_true - np.floor(d_true)
    out["floor_d_err_by_phase"] = _binned(frac[floor], d_err[floor], np.linspace(0, 1, 9))
    out["ground_d_err_by_phase"] = _binned(frac[ground], d_err[ground], np.linspace(0, 1, 9))
    out["ground_d_err_by_range_m"] = _binned(rng_mm[ground] / 1e3, d_err[ground],
                                             [1.5, 2, 2.25, 2.5, 2.75, 3, 3.25, 3.5, 4])
    out["floor_d_err_by_range_m"] = _binned(rng_mm[floor] / 1e3, d_err[floor],
                                            [1.5, 2, 2.25, 2.5, 2.75, 3, 3.25, 3.5, 4])
    out["ground_d_err_by_col"] = _binned(rec.rect_xy[ground, 0], d_err[ground],
                                         np.arange(0, 2800, 400))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("sessions", nargs="+", type=Path)
    ap.add_argument("--true-rut-mask", action="store_true")
    ap.add_argument("--dense", nargs="*", default=[], help="DenseConfig KEY=VALUE overrides")
    ap.add_argument("--cfg", nargs="*", default=[], help="ReconstructConfig KEY=VALUE overrides")
    args = ap.parse_args(argv)
    kw = {}
    for item in args.dense:
        k, v = item.split("=", 1)
        kw[k] = json.loads(v)
    dense = dataclasses.replace(DenseConfig(), **{k: tuple(v) if isinstance(v, list) else v
                                                  for k, v in kw.items()})
    extra = {"rut_mask_file": "ground_truth/rut_mask.png"} if args.true_rut_mask else {}
    for item in args.cfg:
        k, v = item.split("=", 1)
        extra[k] = json.loads(v)
    cfg = ReconstructConfig(dense=dense, **extra)
    for root in args.sessions:
        res = analyse(root, cfg)
        print(json.dumps(res["summary"]))
        for r in res["segments"]:
            print("  ", r)
        for k, v in res.items():
            if k not in ("summary", "segments", "session"):
                print(" ", k, v)
    return 0


if __name__ == "__main__":
    sys.exit(main())


def make_variants(base: Path, seed: int, out: Path, ss: int = 2,
                  noise_seeds: tuple[int, ...] = (1, 99), noiseless: bool = True) -> list[Path]:
    """Sessions with the SAME scene as the demo session ``base`` (made with ``seed``, scale 1)
    and other exposures: ``noise<k>`` for each k of ``noise_seeds`` (the sensor noise drawn
    with ``default_rng([seed, k])``; k = 1 is the demo's own draw and reproduces ``base``
    exactly) and ``noiseless``; ``ss`` sub-rays per pixel axis. The radiance is rendered once
    and cached in ``out`` (the slow part)."""
    import shutil

    import cv2

    from lunarviz.scenes.demo import TARGET_GROUND_DN, make_scene
    from lunarviz.scenes.render import Renderer, expose

    scene, cams = make_scene(seed, 1.0)
    out.mkdir(parents=True, exist_ok=True)
    raw = {}
    renderer = None
    for name, cam in (("left", cams.left), ("right", cams.right)):
        cache = out / f"raw_s{seed}_ss{ss}_{name}.npy"
        if cache.is_file():
            raw[name] = np.load(cache)
        else:
            renderer = renderer or Renderer(scene)
            raw[name] = renderer.render(cam, ss=ss)
            np.save(cache, raw[name])
    gain = TARGET_GROUND_DN / (scene.config.ambient + max(scene.sun_ground[2], 0.05))
    jobs = [(f"noise{k}", np.random.default_rng([seed, k]), {}) for k in noise_seeds]
    if noiseless:
        jobs.append(("noiseless", np.random.default_rng(0),
                     {"read_noise_dn": 0.0, "electrons_per_dn": 1e30}))
    made = []
    for tag, rng, kw in jobs:
        dst = out / f"s{seed}_ss{ss}_{tag}"
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(base, dst, ignore=shutil.ignore_patterns("output", "left.png",
                                                                 "right.png"))
        for name in ("left", "right"):
            cv2.imwrite(str(dst / f"{name}.png"), expose(raw[name], rng, gain, **kw))
        made.append(dst)
    return made


def noise_floor(session: Path, noiseless_left: Path, electrons_per_dn: float = 40.0,
                read_noise_dn: float = 1.0, inset_mm: float = 5.0) -> list[dict]:
    """Cramer-Rao bound of a segment's disparity from its rut-floor pixels: for a shift
    estimated from N pixels of both images with white noise sigma_n(p) (the demo's sensor
    model: read noise + shot noise), var(d) >= 2 / sum_p (dI/dx(p) / sigma_n(p))^2, with
    dI/dx the x-gradient of the noise-free left image (central difference). An ideal
    estimator using every floor pixel cannot beat it; converted to mm along the plane normal
    with the segment's depth sensitivity ``|n.X| / Z * Z^2 / (f B)`` per px."""
    import cv2

    from lunarviz.scenes.evaluate import _inside_quad
    from lunarviz.calibration.rig import load_rig

    gt = session / "ground_truth"
    P = np.load(gt / "points_mm.npy").astype(np.float64)
    plane = json.loads((gt / "plane.json").read_text())
    n_t = np.asarray(plane["normal"], float)
    segs = json.loads((gt / "segments.json").read_text())["segments"]
    rig = load_rig(session / "calibration.yaml")
    fB = float(rig.K1[0, 0]) * rig.baseline_mm
    img = cv2.imread(str(noiseless_left), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    gx = np.zeros_like(img)
    gx[:, 1:-1] = 0.5 * (img[:, 2:] - img[:, :-2])
    sig2 = read_noise_dn**2 + np.maximum(img, 0) / electrons_per_dn
    info = gx**2 / sig2
    ref = np.array([1.0, 0, 0])
    e1 = ref - n_t * (ref @ n_t)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_t, e1)
    flat = P.reshape(-1, 3)
    ok = np.isfinite(flat).all(axis=1)
    p2 = np.column_stack([flat @ e1, flat @ e2])
    out = []
    for s in segs:
        q = np.asarray(s["floor_corners_camera_mm"], float)
        inside = ok & _inside_quad(p2, np.column_stack([q @ e1, q @ e2]), inset_mm)
        X = flat[inside]
        z = X[:, 2]
        mm_per_px = float(np.median(np.abs(X @ n_t) / z * z**2 / fB))
        crlb_px = math.sqrt(2.0 / info.reshape(-1)[inside].sum())
        out.append({"name": s["name"], "pixels": int(inside.sum()),
                    "range_m": round(float(np.median(np.linalg.norm(X, axis=1))) / 1e3, 2),
                    "crlb_px": round(crlb_px, 5), "mm_per_px": round(mm_per_px, 2),
                    "crlb_mm": round(crlb_px * mm_per_px, 4)})
    return out
