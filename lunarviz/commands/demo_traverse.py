"""``lunarviz demo-traverse OUT --stations N``: a rendered traverse with truth."""

from __future__ import annotations

import argparse
import itertools
import sys

from .argtypes import number, seed
from .outpaths import add_parents_option, output_folder

DESCRIPTION = """\
Render N stations of a rover traverse, each a 'lunarviz demo' session (left.png, right.png,
calibration.yaml, ground_truth/, session.toml with the station's [pose]), along a gently
curving path whose soil goes loose -> compacted -> loose: at each station both tracks have
one depth, chosen inside the part of one soil state's depth band no other state shares, so
its true state, condition and hardness are known. Writes OUT/traverse.csv (session, x_m,
y_m, heading_deg, time) for 'lunarviz batch OUT' and OUT/truth.csv (station, session, pose,
distance_m, state, condition, depth_mm, true_median_depth_mm, hardness_kgcm2, seed).
x east, y north (m), heading clockwise from north."""


def register(subparsers) -> argparse.ArgumentParser:
    from ..batch.demo_traverse import DEFAULT_SCALE, DEFAULT_SPACING_M

    p = subparsers.add_parser(
        "demo-traverse", help="render a traverse of demo sessions whose soil changes, with truth",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("out_dir", metavar="OUT",
                   help="folder to write (created; its parent must exist unless --parents)")
    p.add_argument("--stations", type=int, required=True, metavar="N",
                   help="number of stations (sessions), 1-10000")
    p.add_argument("--scale", type=float, default=DEFAULT_SCALE,
                   help=f"image scale of every session, as 'lunarviz demo --scale' (default "
                   f"{DEFAULT_SCALE:g}: 1296x972)")
    p.add_argument("--seed", type=seed, default=0,
                   help="seed of the depths and of every session (default 0); the same seed "
                   "gives identical files")
    p.add_argument("--spacing", type=number(0.0, 1000.0, "m", open_low=True),
                   default=DEFAULT_SPACING_M, metavar="M",
                   help=f"distance between stations in m (default {DEFAULT_SPACING_M:g})")
    add_parents_option(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..batch.demo_traverse import make_traverse

    output_folder(args.out_dir, args.parents, "OUT")
    res = make_traverse(args.out_dir, args.stations, scale=args.scale, seed=args.seed,
                        spacing_m=args.spacing)
    states = " -> ".join(k for k, _ in itertools.groupby(
        t.state.replace("_", " ") for t in res.stations))
    sys.stdout.write(f"wrote demo traverse {args.out_dir}: {len(res.stations)} stations "
                     f"({states}), traverse.csv and truth.csv, in {sum(res.timings_s):.1f} s\n")
    return 0
