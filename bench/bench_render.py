"""Render time of ``lunarviz demo`` (targets on 2 cores: --scale 1 <= 60 s, --scale 0.5 <= 15 s;
scenes with the horizon in view within ~2x the default scene's time).

Usage: .venv/bin/python bench/bench_render.py [--scales 1,0.5] [--seed 0] [--distort]
       [--variants default,horizon,horizon-bright-curve]

Prints one row per scale and scene variant: image size, rays cast, wall seconds per stage
(scene = height field + albedo texture, mesh = Open3D BVH, render = both images + the left
truth rays, truth = files), total wall time, CPU seconds over all threads (rendering runs one
thread per core, so on 2 idle cores the wall time is about cpu / 2 plus the single-threaded
scene build), and the peak resident memory of the process so far. The load average is
printed because other processes on the same cores stretch the wall time.

Variants (keyword options of ``lunarviz.scenes.demo.make_demo``): ``default``; ``horizon`` (mast
view, far field and black sky); ``horizon-bright-curve`` (bright sky, sun at 65 deg, tracks
curving with R = 5 m, yawed 15 deg, a pothole); ``four-ruts`` (4 tracks, a footprint,
rut floor albedo same).

The horizon scenes cost about what the default does: sky rays are cheap misses, the far
field is 8 triangles, and the fine height field stops at 5 m. Figures: docs/measured.md, "Demo
render time" (and "Figures moved out of the code").
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lunarviz.scenes import demo  # noqa: E402

VARIANTS = {
    "default": {},
    "horizon": {"horizon": True},
    "horizon-bright-curve": {"horizon": True, "sky": "bright", "sun_elev_deg": 65.0,
                             "curve_mm": 5000.0, "yaw_deg": 15.0, "depression": "pothole"},
    "four-ruts": {"ruts": 4, "depression": "footprint", "rut_albedo": "same"},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="1,0.5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--distort", action="store_true")
    ap.add_argument("--ss", type=int, default=2)
    ap.add_argument("--variants", default="default",
                    help=f"comma-separated, of {', '.join(VARIANTS)} (default: default)")
    args = ap.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"--variants: {v!r}, expected one of {', '.join(VARIANTS)}")
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    print(f"{'variant':>20} {'scale':>5} {'size':>11} {'Mrays':>6} {'scene':>6} {'mesh':>5} "
          f"{'render':>7} {'truth':>6} {'total':>6} {'cpu':>6} {'target':>6} {'peakMB':>7} "
          f"{'load':>5}")
    for s in (float(x) for x in args.scales.split(",")):
        for name in variants:
            with tempfile.TemporaryDirectory() as tmp:
                t0, c0 = time.perf_counter(), time.process_time()
                res = demo.make_demo(Path(tmp) / "demo", seed=args.seed, scale=s,
                                     distort=args.distort, ss=args.ss, **VARIANTS[name])
                total = time.perf_counter() - t0
                cpu = time.process_time() - c0
            w, h = res.rig.image_size
            # primary + shadow rays for both images, plus one truth ray per left pixel.
            mrays = (2 * 2 * w * h * args.ss**2 + w * h) / 1e6
            t = res.timings_s
            target = 60.0 if s >= 1 else 15.0 if s >= 0.5 else float("nan")
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"{name:>20} {s:>5} {f'{w}x{h}':>11} {mrays:>6.1f} {t['scene_s']:>6.1f} "
                  f"{t['mesh_s']:>5.1f} {t['render_s']:>7.1f} {t['truth_s']:>6.1f} "
                  f"{total:>6.1f} {cpu:>6.1f} {target:>6.0f} {peak:>7.0f} "
                  f"{os.getloadavg()[0]:>5.2f}", flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f} (other processes share the cores)")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
