"""``lunarviz reconstruct SESSION``: stereo pair -> measured rut (cloud, ground, soil, report)."""

from __future__ import annotations

import argparse
import sys


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "reconstruct",
        help="3D points, ground plane, rut depth, soil state and hardness from a session",
        description="Reconstruct the rut of a session folder: rut mask, rectification, sparse "
        "or dense matching, triangulation, ground plane, depth, soil state and hardness. "
        "Writes SESSION/output/ (cloud.ply, points.csv, ground.json, report.json, debug/). "
        "Skips when the outputs are newer than the inputs with the same parameters.",
    )
    p.add_argument("session", metavar="SESSION", help="session folder (left/right images, "
                   "optional calibration.yaml|json, optional session.toml)")
    p.add_argument("--method", choices=("sparse", "dense"), default=None,
                   help="matching: dense (default: SGBM + slanted sub-pixel refinement) or "
                   "sparse (features, the paper's way)")
    p.add_argument("--weak", action="store_true", default=None,
                   help="weakly calibrated rectification (fundamental matrix + Hartley) even "
                   "with a calibration file")
    p.add_argument("--baseline-mm", type=float, default=None,
                   help="assumed baseline for --weak (default: the calibration's)")
    p.add_argument("--seed", type=int, default=None, help="seed of every random step")
    p.add_argument("--force", action="store_true", help="recompute even when outputs are fresh")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..reconstruct import reconstruct, session_config
    from ..session import open_session

    session = open_session(args.session)
    cfg = session_config(session, {"method": args.method, "weak": args.weak,
                                   "baseline_mm": args.baseline_mm, "seed": args.seed})
    rec = reconstruct(session, cfg, write=True, force=args.force)
    r = rec.report
    if r.get("skipped"):
        sys.stdout.write(f"{session.output}: up to date (use --force to redo)\n")
        return 0
    c = r["counts"]
    line = (f"{session.output}: {c['points']} points ({c['rut_points']} on the rut, "
            f"{c['ground_points']} ground), {c['dropped_reprojection']} dropped by reprojection")
    if rec.metric and r.get("depth_mm_rut", {}).get("n"):
        d = r["depth_mm_rut"]
        line += f"; rut depth median {d['median']:.2f} mm, p95 {d['p95']:.2f} mm"
    else:
        line += "; projective reconstruction: no millimetres"
    sys.stdout.write(line + "\n")
    return 0
