"""``lunarviz export-cloud SESSION``: a session's cloud.ply rewritten for another reader."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import InputError
from .outpaths import add_parents_option, output_file


def register(sub) -> argparse.ArgumentParser:
    from ..cloud_io import FLAVOURS

    p = sub.add_parser(
        "export-cloud",
        help="write a session's cloud.ply for CloudCompare (or in today's layout)",
        description="Rewrite a session's output/cloud.ply (or any lunarviz cloud PLY, of any "
        "version) with every attribute. Flavour 'cloudcompare' names every attribute but "
        "x y z red green blue 'scalar_<name>' (scalar_depth_mm, scalar_state, ...), the only "
        "properties CloudCompare loads as scalar fields; 'lunarviz' is the session layout "
        "(state and flags as int32, which Open3D's tensor reader keeps).",
    )
    p.add_argument("source", metavar="SESSION",
                   help="session folder (reads its output/cloud.ply), or a cloud PLY file")
    p.add_argument("--flavour", choices=FLAVOURS, default="cloudcompare",
                   help="property names: cloudcompare (scalar_ prefix) or lunarviz "
                   "(default: %(default)s)")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="PLY to write (default: the session's output/exports/"
                   "cloud_<flavour>.ply; next to a PLY source for a file)")
    add_parents_option(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from .. import __version__, cloud_io
    from ..output import CLOUD
    from ..session import open_session

    if args.output:  # before any work: a missing folder is an error unless --parents
        output_file(args.output, args.parents, "-o")
    src = Path(args.source)
    if src.is_dir():
        session = open_session(src)
        ply, exports = session.output / CLOUD, session.exports
        if not ply.is_file():
            raise InputError(f"{ply}: missing (run 'lunarviz reconstruct {src}')")
    elif src.is_file():
        ply, exports = src, src.parent
    else:
        raise InputError(f"{src}: no such session folder or PLY file")
    out = Path(args.output) if args.output else exports / f"cloud_{args.flavour}.ply"
    if out.resolve() == ply.resolve():
        raise InputError(f"{out}: is the source cloud; name another file with -o")
    out.parent.mkdir(parents=True, exist_ok=True)
    cloud_io.export_cloud(ply, out, args.flavour,
                          comment=f"lunarviz {__version__} export-cloud --flavour {args.flavour}")
    sys.stdout.write(f"{out}\n")
    return 0
