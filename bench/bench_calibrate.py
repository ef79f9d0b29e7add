"""Benchmark: calibration of full-scale ``lunarviz demo --chessboard`` renders vs the true rig.

    .venv/bin/python bench/bench_calibrate.py [--views 20] [--scale 1] [--ss 4] [--out DIR]

Renders the demo rig's chessboard pairs (the paper's rig: 2592 x 1944 at scale 1, f ~ 2200 px,
100 mm baseline, distorted), calibrates them with ``lunarviz calibrate``'s defaults and prints
the errors against the saved true rig (targets of issue 3: focal < 0.1 %, baseline < 0.2 mm,
rotation < 0.05 deg, --check flatness <= 0.05 mm), the flatness the same corners give with the
TRUE rig (what the images allow), and the time of each stage.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

from lunarviz.calibration import calibrate as C
from lunarviz.scenes.demo import make_chessboards
from lunarviz.calibration.rig import load_rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--ss", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="keep the renders here (default: a temporary folder)")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    tmp = None
    if a.out:
        out = Path(a.out)
    else:
        tmp = tempfile.TemporaryDirectory()
        out = Path(tmp.name) / "boards"
    t0 = time.perf_counter()
    make_chessboards(out, views=a.views, seed=a.seed, scale=a.scale, distort=True, ss=a.ss)
    t1 = time.perf_counter()
    board = C.Board((12, 9), 30.0)
    cal = C.calibrate_folder(out, board, check=True)
    t2 = time.perf_counter()
    true, rig = load_rig(out / "calibration.yaml"), cal.rig
    f_pct = 100 * max(abs(rig.K1[0, 0] / true.K1[0, 0] - 1), abs(rig.K1[1, 1] / true.K1[1, 1] - 1),
                      abs(rig.K2[0, 0] / true.K2[0, 0] - 1), abs(rig.K2[1, 1] / true.K2[1, 1] - 1))
    with_truth = C.system_check(cal.corners, true, board)
    w, h = rig.image_size
    print(f"{a.views} pairs {w}x{h} (scale {a.scale}, ss {a.ss}); used {len(cal.views)}, "
          f"rejected {[n for n, _ in cal.rejected]}")
    print(f"render {t1 - t0:.1f} s, calibrate (detect + fit + check) {t2 - t1:.1f} s")
    print(f"stereo RMS {cal.stereo.rms_px:.4f} px; rectified residual RMS "
          f"{cal.rectification.rms_px:.4f} px")
    print(f"focal error      {f_pct:.4f} %     (target < 0.1 %)")
    print(f"baseline error   {abs(rig.baseline_mm - true.baseline_mm):.4f} mm   (target < 0.2 mm)")
    print(f"rotation error   {C.rotation_angle_deg(rig.R @ true.R.T):.4f} deg  (target < 0.05 deg)")
    print(f"flatness mean    {cal.check.mean_mm:.4f} mm   (target <= 0.05 mm; with the true rig "
          f"{with_truth.mean_mm:.4f} mm), max {cal.check.max_mm:.4f} mm")
    print(f"square measured  {cal.check.square_mean_mm:.4f} +- {cal.check.square_std_mm:.4f} mm "
          f"(nominal 30)")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
