"""How the finder judged the sand ripples' field on bench_terrain's scenes: for each scene, every
judgement of a field (:func:`lunarviz.rutfinding.ripples._judge`) with the field's amplitude and
wavelength, the ground's residual about the smooth ground, with the field, and about the joint
fit's own smooth surface, and how many wavelengths the judged points span across the crests;
beside them the scene's true ripples (its ``--ripples`` flag) and the field's final answer.

    .venv/bin/python bench/ripple_judgement.py --keep DIR [--only I ...] [--full]

``DIR`` holds bench_terrain's renders (``bench/bench_terrain.py --keep DIR`` makes them);
``--full`` holds off the early rejection after the first joint fit, so that every field the
search returns reaches its full judgement (the figures of docs/measured.md, "Horizon views:
the ripple field the gain rule lets go"). Reconstructs each scene once, nothing written into it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_terrain import SCENES  # noqa: E402


def judge_scene(root: Path, full: bool) -> tuple[list[dict], dict]:
    """Reconstruct ``root`` with ``_judge`` observed: (the judgements, the final report)."""
    from lunarviz.reconstruct import ReconstructConfig, reconstruct
    from lunarviz.rutfinding import ripples as rr

    seen: list[dict] = []
    judge, margin = rr._judge, rr.EARLY_MARGIN

    def observed(sm, model, use, sig, xy):
        out = judge(sm, model, use, sig, xy)
        s_plain, s1, s_own, cycles = out[:4]
        seen.append({"amplitude_mm": model.ripples.amplitude_mm,
                     "wavelength_mm": model.ripples.wavelength_mm, "s_plain": s_plain,
                     "s_with": s1, "s_own": s_own, "cycles": cycles})
        return out

    rr._judge = observed
    if full:
        rr.EARLY_MARGIN = 1e9
    try:
        rec = reconstruct(root, ReconstructConfig(seed=0), write=False, force=True)
    finally:
        rr._judge, rr.EARLY_MARGIN = judge, margin
    return seen, rec.report.get("rut", {}).get("ripples") or {}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keep", required=True, help="bench_terrain's renders (--keep DIR)")
    ap.add_argument("--only", type=int, nargs="*", default=None, help="scene indices")
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--full", action="store_true", help="no early rejection")
    args = ap.parse_args(argv)
    print("| # | true ripples | field amp. / wavelength mm | residual smooth / with / own mm "
          "| own / with | wavelengths spanned | used |")
    print("|---|---|---|---|---|---|---|")
    for i in args.only if args.only is not None else range(len(SCENES)):
        root = Path(args.keep) / f"t{i:02d}_s{args.scale:g}"
        if not (root / "ground_truth").is_dir():
            sys.stderr.write(f"{root}: no render (run bench/bench_terrain.py --keep first)\n")
            return 2
        flags = SCENES[i]
        truth = flags[flags.index("--ripples") + 1] if "--ripples" in flags else "none"
        seen, final = judge_scene(root, args.full)
        last = seen[-1] if seen else None
        if last is None:
            print(f"| {i} | {truth} | no field found | | | | {final.get('used', False)} |")
            continue
        print(f"| {i} | {truth} | {last['amplitude_mm']:.2f} / {last['wavelength_mm']:.0f} | "
              f"{last['s_plain']:.2f} / {last['s_with']:.2f} / {last['s_own']:.2f} | "
              f"{last['s_own'] / max(last['s_with'], 1e-9):.2f} | {last['cycles']:.2f} | "
              f"{final.get('used', False)} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
