"""``lunarviz import-calibration SRC... -o calibration.yaml``: a calibration file from the files
users already have (OpenCV, ROS, Kalibr, PDS CAHV/CAHVOR, Mars 2020 CAHVORE)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DESCRIPTION = """\
Convert a stereo calibration into lunarviz's calibration file (K1, D1, K2, D2, R, T,
image_size; X_right = R X_left + T, T in mm). The format of each SRC is recognised from its
content:

  lunarviz's own file, also with extra keys (E, F, R1, R2, P1, P2, Q, rms: ignored, listed)
  OpenCV stereo_calib: intrinsics.yml (M1 D1 M2 D2) + extrinsics.yml (R T ...)
  ROS camera_info: left.yaml right.yaml [extrinsics]: R, T from the rectification rotations
    and the right projection matrix (Tx = -fx B), or from a third file holding R and T
  Kalibr: camchain.yaml (cam0, cam1, pinhole-radtan)
  MATLAB: a .mat holding stereoParameters saved as a struct (struct(stereoParams), cameras too)
  rover camera models, left then right: PDS3 labels (.img, .lbl: CAHV, CAHVOR) or Mars 2020
    raw-feed metadata (.json: CAHVORE). CAHV is exactly a pinhole; CAHVOR/CAHVORE are fitted
    to OpenCV's distortion model over the image and the fit residual (px, grid rays projected
    both ways) is printed; a model not represented within --max-residual is refused.

-o may be a session folder: the file is written there as calibration.yaml, and formats without
an image size take it from the session's left image. Nothing is written on any error.
"""


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "import-calibration",
        help="calibration file from OpenCV, ROS, Kalibr, MATLAB or rover (CAHV/CAHVOR/CAHVORE) "
        "models",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sources", nargs="+", metavar="SRC", help="calibration file(s), left first")
    p.add_argument(
        "-o", "--output", required=True, metavar="FILE",
        help="calibration file to write (.yaml or .json), or a session folder",
    )
    p.add_argument(
        "--image-size", metavar="WxH",
        help="image size in pixels, for formats that carry none (OpenCV stereo_calib, MATLAB "
        "without ImageSize, rover models used on other images); checked against the files "
        "that do",
    )
    p.add_argument(
        "--t-unit", choices=("mm", "cm", "m"),
        help="unit of the source's translation (default: m for ROS, Kalibr and rover models, "
        "mm otherwise)",
    )
    p.add_argument(
        "--max-residual", type=float, default=0.1, metavar="PX",
        help="refuse a fitted CAHVOR/CAHVORE model whose grid residual exceeds this (default "
        "0.1 px)",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..calibration.importer import import_calibration, parse_image_size
    from ..errors import InputError
    from ..calibration.rig import save_rig

    out = Path(args.output)
    size = parse_image_size(args.image_size) if args.image_size else None
    if out.is_dir():
        from ..session import open_session

        session = open_session(out)
        if size is None:
            size = session.left_size()
        out = out / "calibration.yaml"
    elif out.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise InputError(
            f"-o {out}: unknown calibration format {out.suffix!r} (use .yaml or .json, or a "
            f"session folder)"
        )
    if not args.max_residual > 0:
        raise InputError(f"--max-residual {args.max_residual}: expected a positive number")
    imp = import_calibration(args.sources, size, args.t_unit, args.max_residual)
    save_rig(imp.rig, out)
    _summary(imp, out, sys.stdout)
    return 0


def _summary(imp, out, f) -> None:
    w, rig = f.write, imp.rig
    w(f"wrote {out}: {imp.kind}, image {rig.image_size[0]}x{rig.image_size[1]}\n")
    for line in imp.read:
        w(f"  read {line}\n")
    for side, K in (("left", rig.K1), ("right", rig.K2)):
        w(f"  {side:5s} fx {K[0, 0]:.3f} fy {K[1, 1]:.3f} c ({K[0, 2]:.2f}, {K[1, 2]:.2f})\n")
    T = rig.T
    w(f"  baseline {rig.baseline_mm:.3f} mm  T [{T[0]:.3f}, {T[1]:.3f}, {T[2]:.3f}] mm\n")
    if imp.residual_px is not None:
        w(f"  fit residual {imp.residual_px:.4f} px (max over a grid of the image, both "
          f"cameras, rays projected both ways)\n")
    for note in imp.notes:
        w(f"  note: {note}\n")
