"""``lunarviz import-calibration SRC... -o calibration.yaml``: a calibration file from the files
users already have (OpenCV, ROS, Kalibr, MATLAB, rover camera models: CAHV, CAHVOR, CAHVORE)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .outpaths import add_parents_option, output_file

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
  rover camera models, left then right: PDS3 products or labels (.IMG, .img, .lbl: CAHV,
    CAHVOR, CAHVORE) or Mars 2020 raw-feed metadata (.json). The models are written as they
    are (keys cmod_left_*, cmod_right_*, with R_left: the left camera's pose in the models'
    frame, e.g. the rover's) and lunarviz rectifies through them. K1 D1 K2 D2 R T are then
    OpenCV's approximation, for other tools: exact for CAHV; for CAHVOR/CAHVORE a fit over the
    image whose residual (px, grid rays projected both ways) is printed.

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
    add_parents_option(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..calibration.importer import import_calibration, parse_image_size
    from ..calibration.rig import save_rig
    from ..errors import InputError, SessionError

    out = Path(args.output)
    if not out.is_dir():  # a file: its folder must exist unless --parents
        output_file(out, args.parents, "-o")
    size = parse_image_size(args.image_size) if args.image_size else None
    if out.is_dir():
        from ..session import open_session

        session = open_session(out)
        if size is None:
            try:  # formats without an image size take the left image's
                size = session.left_size()
            except (SessionError, InputError):
                size = None  # rover products: their labels give it
        out = out / "calibration.yaml"
    elif out.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise InputError(
            f"-o {out}: unknown calibration format {out.suffix!r} (use .yaml or .json, or a "
            f"session folder)"
        )
    imp = import_calibration(args.sources, size, args.t_unit)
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
    if rig.models is not None:
        C = rig.models[0].center
        w(f"  camera models kept: {rig.models[0].kind} / {rig.models[1].kind}, left camera at "
          f"({C[0]:.4f}, {C[1]:.4f}, {C[2]:.4f}) m"
          + (f" in {rig.models[0].frame}" if rig.models[0].frame else "") + "\n")
    if imp.residual_px is not None:
        w(f"  fit residual {imp.residual_px:.4f} px of the OpenCV approximation written as K D "
          f"(for other tools; lunarviz uses the models): max over a grid of the image, both "
          f"cameras, rays projected both ways\n")
    for note in imp.notes:
        w(f"  note: {note}\n")
