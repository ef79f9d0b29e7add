"""``lunarviz hardness DEPTH_MM``: judge one depth the way the viewer judges a clicked point."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from ..errors import InputError, finite_number


def _depth(text: str, what: str, model) -> float:
    """A depth typed by the user: a finite number, not negative, not implausible for
    ``model`` (:func:`lunarviz.soil.model.implausible_depth`: deeper than 10 x the top of its
    calibrated range, 275 mm for the paper's), else one-line InputError."""
    from ..soil.model import IMPLAUSIBLE_DEPTH_FACTOR, implausible_depth

    v = finite_number(text, what)
    if v < 0:
        raise InputError(f"{what} {v:g} is negative: a rut depth below the ground is >= 0 mm")
    if implausible_depth([v], model, rough_limit_mm=None)[0]:
        hi = float(model.calibrated_depth_mm[1])
        raise InputError(f"{what} {v:g} mm is implausible: a rut deeper than "
                         f"{IMPLAUSIBLE_DEPTH_FACTOR * hi:g} mm ({IMPLAUSIBLE_DEPTH_FACTOR:g} x "
                         f"the {hi:g} mm the model's hardness fits reach) is not a rut depth")
    return v


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "hardness",
        help="soil state and hardness for one rut depth",
        description="Judge one rut depth (mm): judgment condition (a-j), soil state(s) and "
        "hardness (eqs. 4-8, kg/cm^2 and kPa). With --neighbours, a depth in an overlap band "
        "(5.5-6 or 8-9.5 mm) is judged on the mean x of it and its neighbours, as the "
        "paper's overlap rule does.",
    )
    p.add_argument("depth_mm", metavar="DEPTH_MM", help="rut depth below the ground, mm")
    p.add_argument(
        "--neighbours",
        metavar="D1,D2,...",
        help="depths (mm) of up to 10 points within 200 mm, for the overlap rule",
    )
    p.add_argument("--state", metavar="NAME", help="skip the judgment: hardness for this state")
    p.add_argument("--model", metavar="FILE", help="soil model TOML (default: the paper's)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from .. import soil

    model_neighbours = 10  # the paper's overlap rule: 10 points within 200 mm

    model = soil.load_model(args.model)
    depth = _depth(args.depth_mm, "depth", model)
    neighbours: list[float] = []
    if args.neighbours:
        neighbours = [_depth(t.strip(), "neighbour depth", model)
                      for t in args.neighbours.split(",") if t.strip()]
        if len(neighbours) > model_neighbours:
            raise InputError(
                f"--neighbours: {len(neighbours)} depths; the overlap rule averages a point with "
                f"at most {model_neighbours} neighbours"
            )
    if args.state:
        k = model.index(args.state)  # raises with the valid names
        y, clamped, withheld = (float(a[0]) for a in model.hardness_reported(k, [depth]))
        lo, hi = model.calibrated_mm(k)  # the state's own range
        flags = ["hardness_extrapolated"] if not lo <= depth <= hi else []
        flags += ["hardness_clamped_to_zero"] if clamped else []
        flags += ["hardness_withheld"] if withheld else []
        out = {
            "depth_mm": depth,
            "mean_depth_mm": None,
            "condition": "",
            "states": [args.state],
            "hardness_kgcm2": {args.state: y},
            "hardness_kpa": {args.state: y * soil.KPA_PER_KGCM2},
            "flags": flags + ["state_given"],
            "model": model.name,
        }
    else:
        x = float(np.mean([depth] + neighbours)) if neighbours else None
        res = soil.classify([depth], model=model, mean_depth_mm=x)
        out = res.point(0)
        out["n_neighbours"] = len(neighbours) if out["mean_depth_mm"] is not None else 0
    for key in ("hardness_kgcm2", "hardness_kpa"):  # NaN (withheld) is null in JSON
        out[key] = {k: (v if np.isfinite(v) else None) for k, v in out[key].items()}
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")
        return 0
    lines = [f"depth            {out['depth_mm']:.4f} mm"]
    if out.get("mean_depth_mm") is not None:
        lines.append(
            f"mean depth x     {out['mean_depth_mm']:.4f} mm "
            f"(point + {out.get('n_neighbours', 0)} neighbour(s), overlap rule)"
        )
    if out["condition"]:
        lines.append(f"condition        ({out['condition']})")
    if out["states"]:
        lines.append(f"state            {' + '.join(s.replace('_', ' ') for s in out['states'])}")
    else:
        lines.append("state            none: not a rut depth (depth_implausible)")
    for s in out["states"]:
        y = out["hardness_kgcm2"][s]
        if y is None:
            limit = soil.HARDNESS_MAX_EXTRAPOLATION * model.calibrated_mm(s)[1]
            lines.append(f"hardness         withheld: the penetrometer fits are not stretched "
                         f"beyond {limit:g} mm  ({s.replace('_', ' ')})")
            continue
        lines.append(
            f"hardness         {y:.4f} kg/cm^2 = "
            f"{out['hardness_kpa'][s]:.2f} kPa  ({s.replace('_', ' ')})"
        )
    if out["flags"]:
        lines.append(f"flags            {', '.join(out['flags'])}")
    lines.append(f"model            {out['model']}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
