"""``lunarviz fit-soil READINGS.csv -o model.toml``: a soil model from penetrometer readings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import InputError
from .outpaths import add_parents_option, output_file


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "fit-soil",
        help="fit hardness polynomials from cone-penetrometer readings",
        description="Fit one polynomial y(h) per soil state from cone-penetrometer readings "
        "(CSV columns: state, depth_mm, hardness_kgcm2), the way the paper got eqs. 4-8: "
        "the surface point 0 mm / 0 kg/cm^2 is added unless the readings have a 0 mm row; the "
        "degree is given or chosen by leave-one-out cross-validation (2-4). The depth-to-state "
        "table comes from --base. Writes a soil model TOML that --model options load.",
    )
    p.add_argument("readings", metavar="READINGS.csv")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.toml")
    p.add_argument("--degree", type=int, choices=(1, 2, 3, 4, 5, 6), help="fixed degree")
    p.add_argument("--base", metavar="MODEL.toml", help="model giving the state table (paper's)")
    p.add_argument(
        "--no-surface-point", action="store_true", help="do not add the 0 mm / 0 kg/cm^2 point"
    )
    p.add_argument("--name", default=None, help="model name (default: the output file's stem)")
    add_parents_option(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..soil import fit
    from .. import soil

    out = Path(args.output)
    if out.suffix.lower() != ".toml":
        raise InputError(f"{out}: the model file must end in .toml")
    if out.resolve() == Path(args.readings).resolve():
        raise InputError(f"{out}: refusing to overwrite the readings file")
    output_file(out, args.parents, "-o")
    readings = fit.read_readings(args.readings)
    base = soil.load_model(args.base)
    model, fits = fit.fit_model(
        readings,
        base=base,
        degree=args.degree,
        surface_point=not args.no_surface_point,
        name=args.name or out.stem,
        source=str(args.readings),
    )
    fit.save_model(model, out, fits)
    w = sys.stdout.write
    w(f"{'state':22s} {'deg':>3s} {'points':>6s} {'R^2':>9s} {'RMSE':>10s} {'max|res|':>10s}\n")
    for f in fits:
        w(
            f"{f.state:22s} {f.degree:3d} {len(f.depth_mm):6d} {f.r2:9.6f} "
            f"{f.rmse_kgcm2:10.3g} {abs(f.residuals_kgcm2).max():10.3g}\n"
        )
        w("    coefficients (ascending powers): " + ", ".join(f"{c:.6g}" for c in f.coefficients))
        w("\n    residuals (kg/cm^2) at depth (mm): ")
        w(", ".join(f"{h:g}:{r:+.3g}" for h, r in zip(f.depth_mm, f.residuals_kgcm2)) + "\n")
    kept = fit.kept_states(base, readings)
    w("fitted: " + ", ".join(f"{f.state} (calibrated {_range(model, f.state)} mm)" for f in fits)
      + "\n")
    if kept:  # one line saying so: their polynomials are the base model's, not the readings'
        w(f"kept from {base.name}: " + ", ".join(f"{s} (calibrated {_range(model, s)} mm)"
                                                  for s in kept) + "\n")
    w(f"wrote {out}\n")
    return 0


def _range(model, state: str) -> str:
    lo, hi = model.calibrated_mm(state)
    return f"{lo:g}-{hi:g}"
