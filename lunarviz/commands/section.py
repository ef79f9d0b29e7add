"""``lunarviz section SESSION --from X,Y --to X,Y``: a section along any line on the ground."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

from ..errors import GeometryError, InputError, SessionError
from .argtypes import number
from .outpaths import add_parents_option, output_file

FRAME_HELP = (
    "frame of --from/--to (default camera). camera: the fitted ground plane's own coordinates "
    "(ground.json): X along the left camera's x axis laid into the plane (to the right as the "
    "camera looks), Y along the ground away from the camera (normal x X), origin at the foot "
    "of the left camera's centre on the plane. rover: the rover navigation frame's x and y "
    "(Mars 2020: x forward, y right), for a session whose rig comes with camera models in "
    "that frame (report.json's rover_frame; the pose as export-cloud's)")


def xy_pair(text: str) -> tuple[float, float]:
    """An argparse type: ``X,Y`` in mm (two finite numbers)."""
    parts = text.split(",")
    try:
        v = tuple(float(p) for p in parts)
    except ValueError:
        v = ()
    if len(v) != 2 or not all(math.isfinite(x) and abs(x) <= 1e7 for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected X,Y in mm (two numbers, e.g. "
                                         "-300,1800)")
    return v


xy_pair.__name__ = "X,Y"


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "section",
        help="a section along any line on the ground: distance vs height above the ground "
        "model, the straightedge and the deepest point (CSV, PNG)",
        description="Read a reconstructed session's output/ (cloud.ply, ground.json, "
        "report.json) and take the points within a slab WIDTH mm wide along the line from "
        "--from to --to (X,Y in mm in the ground-plane coordinates of --frame). Prints the "
        "deepest point (its depth below the ground model with its sigma, read as the rut "
        "profiles read a floor: eq. 3 over the central 60 % of the width at half depth), "
        "the straightedge depth there and the width at half depth. --csv writes the profile "
        "binned along the line, --png draws it (points, ground line, straightedge, deepest "
        "point). The outputs must be fresh: run 'lunarviz reconstruct' first.",
    )
    p.add_argument("session", metavar="SESSION", help="session folder (reads its output/)")
    p.add_argument("--from", dest="p0", type=xy_pair, required=True, metavar="X,Y",
                   help="the line's first end, mm in --frame's ground-plane coordinates "
                   "(distance along the section counts from here)")
    p.add_argument("--to", dest="p1", type=xy_pair, required=True, metavar="X,Y",
                   help="the line's other end, mm in --frame's ground-plane coordinates")
    p.add_argument("--width", type=number(0.0, 10_000.0, "mm", open_low=True), default=50.0,
                   metavar="MM", help="full width of the slab across the line, mm (default 50: "
                   "the rut profiles' section thickness)")
    p.add_argument("--frame", choices=("camera", "rover"), default="camera", help=FRAME_HELP)
    p.add_argument("--csv", metavar="FILE",
                   help="CSV to write: one row per 5 mm bin along the line (distance_mm, count, "
                   "height_mm, sigma_mm, ground_mm, straightedge_mm, ground_above_plane_mm)")
    p.add_argument("--png", metavar="FILE", help="PNG of the section to write")
    p.add_argument("--json", action="store_true",
                   help="print the section as JSON (bins included) instead of text")
    add_parents_option(p)
    # "-300,1800" is a value, not an option: Python 3.13's rule for negative numbers (a '-'
    # then a digit, or '.' and a digit), which 3.11's argparse only applies to plain numbers
    p._negative_number_matcher = re.compile(r"-\.?\d")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from .. import atomic
    from ..cloud_io import write_csv
    from ..ground.section import section, section_png, section_table, section_text
    from ..output import CLOUD, GROUND, REPORT, read_output
    from ..reconstruct import fingerprint, is_fresh, made_with, made_with_text, output_config
    from ..session import open_session

    # before any work: a missing folder is an error unless --parents
    csv = output_file(args.csv, args.parents, "--csv") if args.csv else None
    png = output_file(args.png, args.parents, "--png") if args.png else None
    if tuple(args.p0) == tuple(args.p1):
        raise InputError(f"--from {args.p0[0]:g},{args.p0[1]:g} and --to: the same point")
    session = open_session(args.session)
    cfg = output_config(session)
    if not is_fresh(session, fingerprint(session, cfg)):
        flags = made_with_text(made_with(session, cfg))
        raise SessionError(f"{session.output}: outputs missing or stale: run 'lunarviz "
                           f"reconstruct {args.session}{' ' + flags if flags else ''}' first")
    out = read_output(session, need=(CLOUD, GROUND, REPORT))
    if out.plane is None:
        raise SessionError(f"{out.path(GROUND)}: projective reconstruction: no ground plane in "
                           "mm, no section")
    pose = None
    if args.frame == "rover":
        from ..las_io import session_rover_pose  # the rover frame's pose, export-cloud's too

        found = session_rover_pose(session, out.report)
        if found is None:
            raise InputError(f"--frame rover: {out.path(REPORT)}: no rover frame (the session's "
                             "rig carries no camera models in the rover's frame): use --frame "
                             "camera")
        pose = found[1]
    try:
        sec = section(out, args.p0, args.p1, args.width, args.frame, rover_pose=pose)
    except GeometryError as e:
        raise InputError(f"--frame {args.frame}: {out.path(GROUND)}: {e}") from None
    if sec.n_points == 0:
        raise InputError(f"--from {args.p0[0]:g},{args.p0[1]:g} --to {args.p1[0]:g},"
                         f"{args.p1[1]:g} (--frame {args.frame}, --width {args.width:g}): no "
                         f"measured point within the slab (the cloud is in {out.path(CLOUD)})")
    written = []
    if csv is not None:
        csv.parent.mkdir(parents=True, exist_ok=True)
        cols, fmt = section_table(sec)
        write_csv(csv, cols, fmt)
        written.append(str(csv))
    if png is not None:
        png.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_bytes(png, section_png(sec))
        written.append(str(png))
    if args.json:
        d = sec.as_dict()
        d["written"] = written
        sys.stdout.write(json.dumps(d) + "\n")
    else:
        sys.stdout.write(section_text(sec) + "".join(f"\nwrote {w}" for w in written) + "\n")
    return 0
