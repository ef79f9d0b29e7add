"""Rut finding on scenes nobody tuned for: >= 24 rendered demo scenes mixing every option.

Each scene is a ``lunarviz demo`` render (default scale 0.5, seeds 101.. that no test or
tuning used) with a mix of ``--horizon`` (black or bright sky), ``--sun-elev``/``--sun-az``
(down to a high sun without wall shadows), ``--yaw``, ``--curve``, ``--ruts`` 0-4,
``--rut-albedo same`` and ``--depression``; ``lunarviz reconstruct``'s default pipeline
(geometry-first rut finding) then runs on it, and its rut mask and points are compared with
the scene's truth (``ground_truth/rut_ids.png``, ``ruts.json``) within the paper's working
range (3.5 m from the camera) on the pixels both cameras see:

- rut-level recall: every truth track, footprint and pothole with >= 50 in-range pixels
  covered >= 50 % (craters are depressions the finder may report but need not);
- phantoms: a reported TRACK must lie on a truth track, a reported depression on any truth
  feature (a crater is a depression the truth lists), >= 50 % of its points;
- mask IoU / precision / recall (pixels; an unreported crater's pixels are left out on both
  sides), point precision (points called rut that lie on a truth feature), the verdict.

Targets (issue 11): recall 100 %, no phantom track (none at all on ``--ruts 0``), IoU median
>= 0.85 and min >= 0.7, point precision >= 0.95, verdict ok on all.

    .venv/bin/python bench/bench_rutfind.py [--n 24] [--scale 0.5] [--first-seed 101]
        [--only I ...] [--keep DIR]

Prints one line per scene and a summary table; writes the JSON to bench/out/rutfind.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lunarviz.reconstruct import ReconstructConfig, reconstruct  # noqa: E402

# (flags) per scene; a deterministic mix of every option, seeds 101.. assigned in order
SCENES: list[list[str]] = [
    [],
    ["--horizon"],
    ["--horizon", "--sun-elev", "65"],
    ["--horizon", "--sky", "bright", "--yaw", "20"],
    ["--sun-elev", "65", "--yaw", "-25"],
    ["--ruts", "0"],
    ["--ruts", "0", "--horizon", "--depression", "pothole"],
    ["--curve", "6000"],
    ["--curve", "-9000", "--horizon"],
    ["--ruts", "1", "--rut-albedo", "same"],
    ["--ruts", "3", "--sun-az", "150"],
    ["--ruts", "4", "--horizon", "--sun-elev", "45"],
    ["--depression", "footprint"],
    ["--depression", "pothole", "--sun-elev", "65", "--rut-albedo", "same"],
    ["--yaw", "35", "--sun-az", "270"],
    ["--horizon", "--yaw", "-30", "--sky", "bright"],
    ["--rut-albedo", "same", "--sun-elev", "65", "--horizon"],
    ["--curve", "8000", "--yaw", "15", "--sun-elev", "55"],
    ["--ruts", "1", "--horizon", "--curve", "-7000"],
    ["--ruts", "3", "--yaw", "-15", "--depression", "footprint"],
    ["--ruts", "0", "--sun-elev", "65"],
    ["--ruts", "4", "--curve", "12000", "--rut-albedo", "same"],
    ["--sun-az", "200", "--sun-elev", "35", "--horizon", "--sky", "bright"],
    ["--yaw", "10", "--curve", "-6000", "--depression", "pothole", "--sun-elev", "65"],
]


def render(root: Path, seed: int, scale: float, flags: list[str]) -> float:
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "lunarviz", "demo", str(root), "--seed", str(seed),
           "--scale", str(scale), *flags]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                   env={"LUNARVIZ_PROGRESS": "0", "PATH": "/usr/bin:/bin"})
    return time.perf_counter() - t0


def _truth(root: Path):
    ids = cv2.imread(str(root / "ground_truth" / "rut_ids.png"), cv2.IMREAD_UNCHANGED)
    feats = json.loads((root / "ground_truth" / "ruts.json").read_text())["features"]
    P = np.load(root / "ground_truth" / "points_mm.npy")
    in_range = np.linalg.norm(P, axis=2) <= 3500.0  # NaN (sky) compares False
    # ... and seen by the right camera too (the left image's outer columns are not: no
    # stereo method can measure them)
    from lunarviz.calibration.rig import load_rig

    rig = load_rig(root / "calibration.yaml")
    ok = np.isfinite(P).all(axis=2)
    q = P[ok].reshape(-1, 1, 3).astype(np.float64)
    rvec, _ = cv2.Rodrigues(rig.R)
    uv, _ = cv2.projectPoints(q, rvec, rig.T.reshape(3, 1), rig.K2, rig.D2)
    uv = uv.reshape(-1, 2)
    w, h = rig.image_size
    seen = np.zeros(ok.shape, bool)
    seen[ok] = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    return ids, {f["id"]: f for f in feats}, in_range & seen


def score(root: Path, rec) -> dict:
    """Rut-level and pixel-level agreement with the truth (see the module docstring).

    Required features: every track, footprint and pothole with >= 50 pixels within 3.5 m.
    Craters are depressions the finder MAY report (not phantoms) but need not: their pixels
    are left out of the IoU on both sides when not reported.
    """
    ids, feats, in_range = _truth(root)
    pred = rec.rut_mask
    track_ids = [k for k, f in feats.items() if f["kind"] == "track"]
    required, found, missed = [], 0, []
    for k, f in feats.items():
        px = (ids == k) & in_range
        if f["source"] == "crater" or px.sum() < 50:
            continue
        cov = float(pred[px].mean())
        required.append(k)
        if cov >= 0.5:
            found += 1
        else:
            missed.append({"id": k, "kind": f["kind"], "source": f["source"],
                           "covered": round(cov, 3)})
    # phantoms: each reported rut must lie on a truth feature (a track on a truth track)
    phantoms = []
    for r in rec.ruts:
        sel = rec.rut_id == r.id
        u = np.clip(np.round(rec.uv[sel, 0]).astype(int), 0, ids.shape[1] - 1)
        v = np.clip(np.round(rec.uv[sel, 1]).astype(int), 0, ids.shape[0] - 1)
        hit = ids[v, u]
        on = np.isin(hit, track_ids) if r.kind == "track" else hit > 0
        if sel.sum() == 0 or on.mean() < 0.5:
            phantoms.append({"id": r.id, "kind": r.kind, "on_truth": float(on.mean()) if
                             sel.any() else 0.0, "area_mm2": round(r.area_mm2)})
    # pixels: required features + reported craters vs the mask; unreported craters ignored
    crater = np.isin(ids, [k for k, f in feats.items() if f["source"] == "crater"])
    truth = (ids > 0) & ~crater
    care = in_range & ~(crater & ~pred)
    truth |= crater & pred
    tp = int((pred & truth & care).sum())
    fp = int((pred & ~truth & care).sum())
    fn = int((~pred & truth & care).sum())
    iou = tp / (tp + fp + fn) if tp + fp + fn else None
    # point precision: points called rut (in range) that lie on a truth feature
    u = np.clip(np.round(rec.uv[:, 0]).astype(int), 0, ids.shape[1] - 1)
    v = np.clip(np.round(rec.uv[:, 1]).astype(int), 0, ids.shape[0] - 1)
    called = rec.in_rut & in_range[v, u]
    pp = float((ids[v, u][called] > 0).mean()) if called.any() else None
    return {
        "iou": iou, "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
        "features_required": len(required), "features_found": found, "missed": missed,
        "phantoms": phantoms, "point_precision": pp,
        "tracks_reported": sum(r.kind == "track" for r in rec.ruts),
        "depressions_reported": sum(r.kind == "depression" for r in rec.ruts),
        "verdict": rec.report.get("verdict"), "reasons": rec.report.get("verdict_reasons"),
        "rut_stage_s": rec.report["timings_s"].get("rut"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=len(SCENES))
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--first-seed", type=int, default=101)
    ap.add_argument("--keep", default=None, help="keep the sessions in this folder")
    ap.add_argument("--only", type=int, nargs="*", default=None, help="scene indices")
    args = ap.parse_args(argv)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="lv_rutfind_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    idx = args.only if args.only is not None else range(min(args.n, len(SCENES)))
    for i in idx:
        flags = SCENES[i]
        seed = args.first_seed + i
        root = work / f"s{i:02d}"
        if not (root / "ground_truth" / "ruts.json").is_file():
            if root.exists():
                shutil.rmtree(root)
            t_render = render(root, seed, args.scale, flags)
        else:
            t_render = None
        t0 = time.perf_counter()
        rec = reconstruct(root, ReconstructConfig(seed=0), write=False, force=True)
        t_rec = time.perf_counter() - t0
        row = {"scene": i, "seed": seed, "flags": " ".join(flags) or "(default)",
               "render_s": t_render, "reconstruct_s": round(t_rec, 2), **score(root, rec)}
        rows.append(row)
        sys.stdout.write(
            f"{i:2d} seed {seed} {row['flags']:<48s} IoU {row['iou'] or 0:.3f} "
            f"found {row['features_found']}/{row['features_required']} "
            f"phantoms {len(row['phantoms'])} pp {row['point_precision'] or 0:.3f} "
            f"tracks {row['tracks_reported']} dep {row['depressions_reported']} "
            f"{row['verdict']} {t_rec:.1f}s\n")
        sys.stdout.flush()
    ious = [r["iou"] for r in rows if r["iou"] is not None and r["features_required"]]
    pps = [r["point_precision"] for r in rows if r["point_precision"] is not None]
    summary = {
        "scenes": len(rows), "scale": args.scale,
        "recall_rut_level": (sum(r["features_found"] for r in rows)
                             / max(1, sum(r["features_required"] for r in rows))),
        "phantom_tracks": sum(sum(p["kind"] == "track" for p in r["phantoms"]) for r in rows),
        "phantom_depressions": sum(sum(p["kind"] == "depression" for p in r["phantoms"])
                                   for r in rows),
        "iou_median": float(np.median(ious)) if ious else None,
        "iou_min": float(np.min(ious)) if ious else None,
        "point_precision_min": float(np.min(pps)) if pps else None,
        "point_precision_median": float(np.median(pps)) if pps else None,
        "verdict_ok": sum(r["verdict"] == "ok" for r in rows),
    }
    out = REPO / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "rutfind.json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    sys.stdout.write(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
