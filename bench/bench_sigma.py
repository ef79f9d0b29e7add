"""Honest sigma: |depth - truth| / sigma_depth on the rut points of rendered demo scenes.

Each scene is a ``lunarviz demo`` render (seeds 301.. with mixed depths and options; the
per-pixel sigma's coefficients and the error model were fitted on seeds 201-208 by
bench/fit_error_model.py, see ``lunarviz.stereo.dense``), run
through ``lunarviz reconstruct``'s default pipeline (with the rig's baseline given to the
matcher, as reconstruct gives it). A rut point is a reconstructed point on
a found rut (``in_rut``); its true depth is ``ground_truth/depth_mm.npy`` at its original
left pixel (bilinear, as :func:`lunarviz.scenes.evaluate.evaluate` reads it). For a Gaussian error
with the right sigma, |error| / sigma has a median of 0.674, a p90 of 1.645 and 5 % beyond 2.

Peer in the same run: the stated disparity sigma (``sigma_d_px`` = 0.05 px for every pixel),
the sigma before this benchmark's target (issue 14).

Target (issue 14): the median of |error| / sigma within 0.6-0.8 at scale 0.35, 0.5 and 1
(pooled over the scenes of a scale).

    .venv/bin/python bench/bench_sigma.py [--scales 0.35,0.5,1] [--n 6] [--n-full 1]
        [--keep DIR]

Prints one line per scene and a summary per scale; writes bench/out/sigma.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# (flags) per scene, seeds 301.. in order; depths chosen so every state and both overlap
# bands are hit (bench_state_calibration.py uses the same scenes)
DEPTHS = ["3,5.8,7,9,10,14,18", "2.5,4,6.5,8.8,11,13", "5.7,7.5,9.2,12,15,19",
          "4.5,5.6,8.2,9.4,11.5,16.5", "3.5,6.2,8.5,10.5,13.5,17", "5.9,7.8,9.6,12.5,15.5,20"]
SCENES: list[list[str]] = [
    ["--depths", DEPTHS[0]],
    ["--depths", DEPTHS[1], "--sun-elev", "65"],
    ["--depths", DEPTHS[2], "--yaw", "-15"],
    ["--depths", DEPTHS[3], "--horizon"],
    ["--depths", DEPTHS[4], "--curve", "8000"],
    ["--depths", DEPTHS[5], "--sun-az", "150"],
]
FIRST_SEED = 301


def render(root: Path, seed: int, scale: float, flags: list[str]) -> None:
    if (root / "ground_truth" / "segments.json").is_file():
        return
    if root.exists():
        shutil.rmtree(root)
    cmd = [sys.executable, "-m", "lunarviz", "demo", str(root), "--seed", str(seed),
           "--scale", str(scale), *flags]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                   env={"LUNARVIZ_PROGRESS": "0", "PATH": "/usr/bin:/bin"})


def scene_root(work: Path, i: int, scale: float) -> Path:
    return work / f"s{FIRST_SEED + i}_{scale:g}"


def truth_and_px_sigma(root: Path, rec, sigma_d_px: float):
    """Per point of ``rec``: the truth's depth at its pixel (ground_truth/depth_mm.npy,
    bilinear) and the depth sigma along the plane normal of ``sigma_d_px`` px of disparity
    (triangulate_disparity's ray shift)."""
    from scipy.ndimage import map_coordinates

    from lunarviz.stereo.triangulate import triangulate_disparity

    D = np.load(root / "ground_truth" / "depth_mm.npy").astype(np.float64)
    true = map_coordinates(D, [rec.uv[:, 1], rec.uv[:, 0]], order=1, mode="nearest",
                           prefilter=False)
    xy, rect = rec.rect_xy, rec.rut_stage.rect
    tri = triangulate_disparity(rect.P1, rect.P2, xy[:, 0], xy[:, 1], rec.disparity_px,
                                sigma_d_px=sigma_d_px, max_reproj_px=np.inf, R1=rect.R1)
    return true, tri.sigma_along_mm(rec.plane.normal)


def rut_points(root: Path):
    """Reconstruct ``root``; per rut point: error (mm), the new sigma and the stated one, plus
    the reconstruction (for the calibration benchmark). The rig's baseline reaches the
    matcher through reconstruct (dense_match's ``baseline_mm``)."""
    from lunarviz.reconstruct import ReconstructConfig, reconstruct

    cfg = ReconstructConfig(seed=0)
    rec = reconstruct(root, cfg, write=False, force=True)
    # the stated sigma's depth sigma: the same points, sigma_d = cfg.sigma_d_px everywhere
    true, stated = truth_and_px_sigma(root, rec, cfg.sigma_d_px)
    err = rec.depth_mm - true
    sel = rec.in_rut & np.isfinite(err) & np.isfinite(rec.sigma_depth_mm)
    return err[sel], rec.sigma_depth_mm[sel], stated[sel], true[sel], rec, sel


def zstats(z: np.ndarray) -> dict:
    return {"n": int(len(z)), "median": float(np.median(z)),
            "p90": float(np.percentile(z, 90)), "beyond_2": float(np.mean(z > 2))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scales", default="0.35,0.5,1")
    ap.add_argument("--n", type=int, default=len(SCENES), help="scenes per scale below 1")
    ap.add_argument("--n-full", type=int, default=1, help="scenes at scale 1 (slow)")
    ap.add_argument("--keep", default=None, help="keep the sessions in this folder")
    args = ap.parse_args(argv)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="lv_sigma_"))
    work.mkdir(parents=True, exist_ok=True)
    from bench.run import machine

    rows, summary = [], {}
    for scale in [float(s) for s in args.scales.split(",")]:
        n = args.n_full if scale >= 1 else args.n
        zs, zs_old = [], []
        for i in range(min(n, len(SCENES))):
            root = scene_root(work, i, scale)
            render(root, FIRST_SEED + i, scale, SCENES[i])
            t0 = time.perf_counter()
            err, sig, stated, _, _, _ = rut_points(root)
            z, z_old = np.abs(err) / sig, np.abs(err) / stated
            zs.append(z)
            zs_old.append(z_old)
            row = {"scale": scale, "seed": FIRST_SEED + i, "flags": " ".join(SCENES[i]),
                   "median_abs_error_mm": float(np.median(np.abs(err))),
                   "p95_abs_error_mm": float(np.percentile(np.abs(err), 95)),
                   "median_sigma_mm": float(np.median(sig)),
                   "median_stated_sigma_mm": float(np.median(stated)),
                   "z": zstats(z), "z_stated": zstats(z_old),
                   "seconds": round(time.perf_counter() - t0, 1)}
            rows.append(row)
            sys.stdout.write(
                f"scale {scale:g} seed {row['seed']} {row['flags']:<44s} |err| med "
                f"{row['median_abs_error_mm']:.3f} p95 {row['p95_abs_error_mm']:.2f} mm  sigma "
                f"{row['median_sigma_mm']:.3f} (stated {row['median_stated_sigma_mm']:.3f})  "
                f"z med {row['z']['median']:.3f} p90 {row['z']['p90']:.2f} >2: "
                f"{row['z']['beyond_2']:.3f}  (stated: {row['z_stated']['median']:.3f})\n")
            sys.stdout.flush()
        z, z_old = np.concatenate(zs), np.concatenate(zs_old)
        summary[f"{scale:g}"] = {"scenes": len(zs), "z": zstats(z), "z_stated": zstats(z_old),
                                 "target_met": bool(0.6 <= np.median(z) <= 0.8)}
    out = {"machine": machine(), "load_average": os.getloadavg()[0], "summary": summary,
           "rows": rows}
    (REPO / "bench" / "out").mkdir(exist_ok=True)
    (REPO / "bench" / "out" / "sigma.json").write_text(json.dumps(out, indent=1))
    sys.stdout.write(json.dumps({"machine": out["machine"], "summary": summary}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
