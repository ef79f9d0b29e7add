"""``lunarviz calibrate IMAGES_DIR -o calibration.yaml``: stereo calibration from chessboards."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .argtypes import integer, number
from .outpaths import add_parents_option, output_file, output_folder

DESCRIPTION = """\
Calibrate a stereo rig from chessboard pairs (Zhang's method, OpenCV) and write the calibration
file (K1, D1, K2, D2, R, T, image_size; X_right = R X_left + T, T in mm).

Views are paired by file name: left07.png <-> right07.png (any left*/right* names with the same
rest), or folders left/ and right/ holding files of the same name. A view in which the board is
not found is named and skipped. Each camera is calibrated alone, then the pair with the
intrinsics fixed, then everything jointly from there (--fix-intrinsics stops before that);
views whose RMS error is an outlier (> max(median + 3 MAD, 2 x median)) are dropped and
everything is re-fitted. --report DIR writes report.json and figures (per-view
errors, coverage heat maps, a rectified pair with epipolar lines).
"""


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "calibrate",
        help="stereo calibration from chessboard image pairs",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("images_dir", metavar="IMAGES_DIR", help="folder of left*/right* images")
    p.add_argument(
        "-o", "--output", required=True, metavar="FILE",
        help="calibration file to write (.yaml in OpenCV FileStorage form, or .json)",
    )
    p.add_argument(
        "--board", default="12x9", metavar="COLSxROWS",
        help="board size counted in SQUARES, as the paper does: 12x9 squares = 11x8 inner "
        "corners (default 12x9)",
    )
    p.add_argument(
        "--square-mm", type=number(1e-3, 1e4, "mm"), default=30.0, metavar="MM",
        help="side of one square in mm (default 30); T comes out in this unit",
    )
    p.add_argument("--report", metavar="DIR", help="write report.json and PNG figures here")
    p.add_argument(
        "--check", action="store_true",
        help="system-error test of the paper: triangulate every corner, fit a plane per view, "
        "report mean/max point-to-plane distance (mm) and the measured square size",
    )
    p.add_argument(
        "--no-reject", action="store_true", help="keep every view (no outlier rejection)"
    )
    p.add_argument(
        "--subpix-window", type=integer(0, 50), default=0, metavar="PX",
        help="cornerSubPix half window in px (0 = automatic: a third of the corner spacing, "
        "3..20)",
    )
    p.add_argument(
        "--subpix-eps", type=number(0.0, 10.0, "px", open_low=True), default=0.001, metavar="PX",
        help="cornerSubPix stops when a corner moves less than this (default 0.001)",
    )
    p.add_argument(
        "--subpix-blur", type=number(0.0, 20.0, "px"), default=1.5, metavar="PX",
        help="Gaussian sigma (px) of the copy corners are refined on (default 1.5; 0 = none): "
        "counters pixel-locking on sharp edges",
    )
    p.add_argument(
        "--fix-intrinsics", action="store_true",
        help="keep each camera's own intrinsics (CALIB_FIX_INTRINSIC only); default: refine "
        "everything jointly, started from that solution",
    )
    p.add_argument("--workers", type=integer(1, 64), default=2, help="threads for corner detection")
    add_parents_option(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import cv2

    from ..calibration import calibrate as cal_mod
    from ..errors import InputError
    from ..calibration.rig import save_rig

    out = Path(args.output)
    if out.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise InputError(
            f"-o {out}: unknown calibration format {out.suffix!r} (use .yaml or .json)"
        )
    if args.subpix_window < 0:
        raise InputError(f"--subpix-window {args.subpix_window}: expected 0 (auto) or a size")
    if not args.subpix_blur >= 0:
        raise InputError(f"--subpix-blur {args.subpix_blur}: expected 0 or a positive sigma")
    if not args.subpix_eps > 0:
        raise InputError(f"--subpix-eps {args.subpix_eps}: expected a positive number")
    output_file(out, args.parents, "-o")  # before the work: a missing folder is an error
    if args.report:
        output_folder(args.report, args.parents, "--report")
    board = cal_mod.Board(cal_mod.parse_board(args.board), float(args.square_mm))
    params = cal_mod.CornerParams(
        subpix_window=(args.subpix_window,) * 2 if args.subpix_window else None,
        subpix_criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, args.subpix_eps),
        subpix_blur_px=float(args.subpix_blur),
    )
    cal = cal_mod.calibrate_folder(
        args.images_dir,
        board,
        params,
        reject_outliers=not args.no_reject,
        joint=not args.fix_intrinsics,
        check=args.check,
        workers=args.workers,
    )
    save_rig(cal.rig, out)
    written = []
    if args.report:
        from ..calibration.report import write_report

        written = write_report(cal, args.report)
    _summary(cal, out, written, sys.stdout)
    return 0


def _summary(cal, out, written, f) -> None:
    rig, unit = cal.rig, "mm" if cal.board.square_mm != 1.0 else "squares"
    w = f.write
    w(f"wrote {out}: {len(cal.views)} views, board {cal.board.label} squares "
      f"({cal.board.inner[0]}x{cal.board.inner[1]} corners) of {cal.board.square_mm:g} mm\n")
    if cal.rejected:
        w(f"  rejected as outliers: {', '.join(n for n, _ in cal.rejected)} "
          f"(first fit stereo RMS {cal.initial['stereo_rms_px']:.3f} px)\n")
    if cal.skipped:
        w(f"  skipped (no board): {', '.join(n for n, _ in cal.skipped)}\n")
    for side, fit, K in (("left", cal.left, rig.K1), ("right", cal.right, rig.K2)):
        w(f"  {side:5s} RMS {fit.rms_px:.3f} px  fx {K[0, 0]:.2f} +- {fit.std[0]:.2f}  "
          f"fy {K[1, 1]:.2f} +- {fit.std[1]:.2f}  c ({K[0, 2]:.1f}, {K[1, 2]:.1f})\n")
    T = rig.T
    w(f"  stereo RMS {cal.stereo.rms_px:.3f} px  baseline {rig.baseline_mm:.3f} {unit}  "
      f"T [{T[0]:.3f}, {T[1]:.3f}, {T[2]:.3f}]\n")
    st = cal.structural
    w(f"  eq. 2 per view vs stereo: rotation <= {st.rot_diff_deg.max():.3f} deg, "
      f"translation <= {st.t_diff_mm.max():.3f} {unit}\n")
    r = cal.rectification
    w(f"  rectified residual disparity: RMS {r.rms_px:.3f} px, max {r.max_px:.3f} px\n")
    w(f"  coverage: left {100 * cal.coverage_left.cell_fraction:.0f}% / right "
      f"{100 * cal.coverage_right.cell_fraction:.0f}% of image cells\n")
    if cal.check is not None:
        c = cal.check
        w(f"  check: point-to-plane mean {c.mean_mm:.4f} {unit}, max {c.max_mm:.4f} {unit}; "
          f"square {c.square_mean_mm:.4f} +- {c.square_std_mm:.4f} vs {c.nominal_square_mm:g} "
          f"({100 * (c.square_mean_mm / c.nominal_square_mm - 1):+.3f}%)\n")
    if written:
        w(f"  report: {written[0].parent}\n")
