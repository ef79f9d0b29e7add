"""Full-scale (--scale 1, 2592 x 1944) accuracy and timing of ``lunarviz reconstruct``.

Renders a demo session (seed never used by the tests unless given), then runs in one process:
dense (SGBM + slanted refinement), plain SGBM (no refinement), sparse (features), and a plain
full-image SIFT + brute-force matching + triangulation baseline. Prints one JSON object.

    .venv/bin/python bench/bench_reconstruct.py [--seed 11] [--scale 1] [--session DIR]

Each part reports the rut-floor depth error against the render's truth (median, p95, bias),
the ground normal's error, the share of points given their true state, the per-segment
errors and the time and peak memory. Figures: docs/measured.md, "Dense reconstruction at full
scale" (and "Figures moved out of the code").
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from lunarviz.stereo.dense import DenseConfig
from lunarviz.scenes.evaluate import evaluate
from lunarviz.reconstruct import ReconstructConfig, reconstruct


def _summary(ev: dict) -> dict:
    keys = ("n_floor", "median_abs_mm", "p95_abs_mm", "bias_mm", "segment_max_abs_error_mm",
            "normal_error_deg", "state_agreement", "segments_state_ok", "segments_rule_state_ok",
            "segments_area_state_ok",
            "segments_with_points")
    out = {k: (round(ev[k], 4) if isinstance(ev.get(k), float) else ev.get(k)) for k in keys}
    out["segments"] = {s["name"]: round(s["error_mm"], 3)
                       for s in ev["segments"] if "error_mm" in s}
    return out


def baseline_sift(root: Path) -> dict:
    """Plain full-image SIFT + brute-force + ratio test + triangulation (no rectification
    constraint beyond the rig, no refinement)."""
    from lunarviz.calibration.rig import load_rig

    L = cv2.imread(str(root / "left.png"), cv2.IMREAD_GRAYSCALE)
    R = cv2.imread(str(root / "right.png"), cv2.IMREAD_GRAYSCALE)
    rig = load_rig(root / "calibration.yaml")
    t0 = time.perf_counter()
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(L, None)
    k2, d2 = sift.detectAndCompute(R, None)
    t_det = time.perf_counter() - t0
    bf = cv2.BFMatcher(cv2.NORM_L2)
    mm = bf.knnMatch(d1, d2, k=2)
    good = [m for m, n in (p for p in mm if len(p) == 2) if m.distance < 0.8 * n.distance]
    t_match = time.perf_counter() - t0 - t_det
    a = np.float64([k1[m.queryIdx].pt for m in good])
    b = np.float64([k2[m.trainIdx].pt for m in good])
    P1, P2 = rig.projection_matrices()
    au = cv2.undistortPoints(a.reshape(-1, 1, 2), rig.K1, rig.D1, P=rig.K1).reshape(-1, 2)
    bu = cv2.undistortPoints(b.reshape(-1, 1, 2), rig.K2, rig.D2, P=rig.K2).reshape(-1, 2)
    X = cv2.triangulatePoints(P1, P2, au.T, bu.T)
    X = (X[:3] / X[3]).T
    t_total = time.perf_counter() - t0
    plane = json.loads((root / "ground_truth" / "plane.json").read_text())
    depth = -(X @ np.asarray(plane["normal"]) + plane["offset_mm"])
    ev = evaluate(a, depth, root)
    return {"keypoints": [len(k1), len(k2)], "matches": len(good),
            "detect_s": round(t_det, 2), "match_s": round(t_match, 2), "total_s": round(t_total, 2),
            "accuracy_true_plane": _summary(ev)}


def lunarviz_configs(true_rut_mask: bool = False) -> dict[str, ReconstructConfig]:
    """The lunarviz variants compared: dense (SGBM + refinement), plain SGBM, sparse."""
    extra = {"rut_mask_file": "ground_truth/rut_mask.png"} if true_rut_mask else {}
    return {
        "dense": ReconstructConfig(**extra),
        "sgbm_plain": ReconstructConfig(dense=DenseConfig(refine=False), **extra),
        "sparse": ReconstructConfig(method="sparse", **extra),
    }


def run_lunarviz(root: Path, cfg: ReconstructConfig) -> dict:
    """One ``reconstruct`` (no writes) timed and evaluated against the session's truth."""
    t0 = time.perf_counter()
    try:
        rec = reconstruct(root, cfg, write=False)
    except Exception as e:  # report and go on
        return {"error": str(e)}
    wall = time.perf_counter() - t0
    ev = evaluate(rec.uv, rec.depth_mm, root, rec.plane.normal, rec.soil.state_code)
    return {"wall_s": round(wall, 2), "stages_s": rec.report["timings_s"],
            "points": len(rec), "rut_source": rec.report["rut"]["source"],
            "accuracy": _summary(ev)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--session", type=Path, default=None, help="reuse a rendered session")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the full-image SIFT + brute-force baseline (3-15 min here)")
    ap.add_argument("--true-rut-mask", action="store_true",
                    help="use ground_truth/rut_mask.png instead of the image extraction")
    args = ap.parse_args(argv)
    root = args.session
    result: dict = {"seed": args.seed, "scale": args.scale}
    if root is None:
        from lunarviz.scenes.demo import make_demo

        root = Path(tempfile.mkdtemp(prefix="bench_rec_")) / "s"
        t0 = time.perf_counter()
        make_demo(root, seed=args.seed, scale=args.scale)
        result["render_s"] = round(time.perf_counter() - t0, 1)
    result["session"] = str(root)
    for name, cfg in lunarviz_configs(args.true_rut_mask).items():
        result[name] = run_lunarviz(root, cfg)
        print(name, json.dumps(result[name]), file=sys.stderr)
    if not args.no_baseline:
        result["baseline_sift_bf"] = baseline_sift(root)
        print("baseline_sift_bf", json.dumps(result["baseline_sift_bf"]), file=sys.stderr)
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
