"""``lunarviz export-cloud SESSION``: a session's cloud.ply rewritten for another reader (a PLY
for CloudCompare or in today's layout, or LAS / LAZ for surveying and GIS tools)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import InputError, SessionError
from .outpaths import add_parents_option, output_file

FORMATS = ("ply", "las", "laz")
FRAMES = ("auto", "rover", "camera")


def register(sub) -> argparse.ArgumentParser:
    from ..cloud_io import FLAVOURS

    p = sub.add_parser(
        "export-cloud",
        help="write a session's cloud.ply for CloudCompare, or as LAS / LAZ",
        description="Rewrite a session's output/cloud.ply (or any lunarviz cloud PLY, of any "
        "version) with every attribute. As PLY: flavour 'cloudcompare' names every attribute "
        "but x y z red green blue 'scalar_<name>' (scalar_depth_mm, scalar_state, ...), the "
        "only properties CloudCompare loads as scalar fields; 'lunarviz' is the session layout "
        "(state and flags as int32, which Open3D's tensor reader keeps). As LAS 1.4 / LAZ: "
        "coordinates in metres (scale 0.0001 m), in the rover frame when the session knows it, "
        "every attribute an extra dimension under its cloud.ply name, the classification from "
        "in_rut (ground margin 2, rut 64, rut floor 65, rim 66, rock 67).",
    )
    p.add_argument("source", metavar="SESSION",
                   help="session folder (reads its output/cloud.ply), or a cloud PLY file")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="ply, las or laz (default: from the -o file's suffix, else ply)")
    p.add_argument("--flavour", choices=FLAVOURS, default="cloudcompare",
                   help="PLY property names: cloudcompare (scalar_ prefix) or lunarviz "
                   "(default: %(default)s)")
    p.add_argument("--frame", choices=FRAMES, default="auto",
                   help="LAS / LAZ coordinates: rover (the camera models' frame; an error when "
                   "the session has none), camera (left camera: x right, y down, z forward) or "
                   "auto, the rover frame when known (default: %(default)s)")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="file to write (default: the session's output/exports/"
                   "cloud_<flavour>.ply, cloud.las or cloud.laz; next to a PLY source for a "
                   "file)")
    add_parents_option(p)
    p.set_defaults(func=run)
    return p


def _format(args) -> str:
    suffix = Path(args.output).suffix.lower().lstrip(".") if args.output else ""
    fmt = args.format or (suffix if suffix in FORMATS else "ply")
    if args.output and suffix in FORMATS and suffix != fmt:
        raise InputError(f"-o {args.output}: a .{suffix} file for --format {fmt} (name a "
                         f".{fmt} file)")
    return fmt


def run(args) -> int:
    from .. import __version__, cloud_io
    from ..output import CLOUD
    from ..session import open_session

    fmt = _format(args)
    if args.output:  # before any work: a missing folder is an error unless --parents
        output_file(args.output, args.parents, "-o")
    src = Path(args.source)
    session = None
    if src.is_dir():
        session = open_session(src)
        ply, exports = session.output / CLOUD, session.exports
        if not ply.is_file():
            raise InputError(f"{ply}: missing (run 'lunarviz reconstruct {src}')")
    elif src.is_file():
        ply, exports = src, src.parent
    else:
        raise InputError(f"{src}: no such session folder or PLY file")
    default = f"cloud_{args.flavour}.ply" if fmt == "ply" else f"cloud.{fmt}"
    out = Path(args.output) if args.output else exports / default
    if out.resolve() == ply.resolve():
        raise InputError(f"{out}: is the source cloud; name another file with -o")
    out.parent.mkdir(parents=True, exist_ok=True)
    how = f"lunarviz {__version__} export-cloud"
    if fmt == "ply":
        cloud_io.export_cloud(ply, out, args.flavour, comment=f"{how} --flavour {args.flavour}")
    else:
        _export_las(ply, out, session, args.frame, fmt == "laz",
                    f"{how} --format {fmt} --frame {args.frame}")
    sys.stdout.write(f"{out}\n")
    return 0


def _export_las(ply: Path, out: Path, session, frame: str, compress: bool, how: str) -> None:
    """cloud PLY ``ply`` as LAS / LAZ ``out`` (:func:`lunarviz.las_io.write_las`), in the rover
    frame when ``frame`` asks for it and the session (or the output folder holding ``ply``)
    knows it."""
    from .. import cloud_io, las_io
    from .. import __version__
    from ..output import CLOUD, REPORT, OutputRecord, read_output

    if session is not None or (ply.name == CLOUD and (ply.parent / REPORT).is_file()):
        rec = read_output(session if session is not None else ply.parent, need=(CLOUD,))
    else:  # a PLY file on its own: no report, the camera frame
        cloud_io.check_ply(ply)
        cols = cloud_io.read_ply(ply)
        rec = OutputRecord(folder=ply.parent, cloud=cols, comments=tuple(cols.pop("comments")))
    cols, report = dict(rec.cloud), rec.report
    if not rec.metric:
        raise SessionError(f"{ply}: a projective reconstruction (no millimetres): LAS / LAZ "
                           "need coordinates in metres")
    pre = cloud_io.CLOUDCOMPARE_PREFIX
    cols = cloud_io.cloud_layout({(k[len(pre):] if k.startswith(pre) else k): v
                                  for k, v in cols.items()})
    pose = None
    if frame != "camera":
        pose = las_io.session_rover_pose(session, report) if session is not None else None
        if pose is None and frame == "rover":
            raise SessionError(f"{ply}: the session knows no rover frame (its report.json has "
                               "no rover_frame: no camera models); use --frame camera")
    las_io.write_las(out, cols, compress=compress, frame=pose[0] if pose else "camera",
                     left_to_frame=pose[1] if pose else None, state_names=rec.state_names,
                     comments=list(rec.comments) + [how],
                     software=f"lunarviz {__version__} export-cloud")

