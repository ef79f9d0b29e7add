"""``lunarviz reconstruct SESSION``: stereo pair -> measured rut (cloud, ground, soil, report).

The last line printed is the verdict (:mod:`lunarviz.verdict`, report.json's ``verdict`` and
``verdict_reasons``): ``verdict: ok`` on stdout, ``verdict: doubtful — <reasons>`` or
``verdict: failed — <reasons>`` on stderr. A "no rut" answer says how deep a rut would have
had to be to be seen, on the last stdout line (``no rut in this pair (one 2.9 mm deep or
more would have been seen)``, appended to ``verdict: ok``). Exit codes: 0 done (whatever the
verdict, unless ``--strict``), 2 input errors (the CLI's), 3 with ``--strict`` when the
verdict is not ok.
"""

from __future__ import annotations

import argparse
import sys

from .argtypes import number, seed

EXIT_NOT_OK = 3  # --strict: the verdict is doubtful, failed or missing


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "reconstruct",
        help="3D points, ground plane, rut depth, soil state and hardness from a session",
        description="Reconstruct the rut of a session folder: rut mask, rectification, sparse "
        "or dense matching, triangulation, ground plane, depth, soil state and hardness. "
        "Writes SESSION/output/ (cloud.ply, points.csv, ground.json, ruts.json, profiles.csv, "
        "report.json, debug/). "
        "Skips when the outputs are newer than the inputs with the same parameters. "
        "The last line printed is the verdict on the result: 'verdict: ok' (stdout), or "
        "'verdict: doubtful — <reasons>' / 'verdict: failed — <reasons>' (stderr), each "
        "reason a measured figure against its limit ([reconstruct.verdict] of session.toml). "
        "Exit status: 0 done, 2 input error, 3 with --strict when the verdict is not ok.",
    )
    p.add_argument("session", metavar="SESSION", help="session folder (left/right images, "
                   "optional calibration.yaml|json, optional session.toml)")
    p.add_argument("--method", choices=("sparse", "dense"), default=None,
                   help="matching: dense (default: SGBM + slanted sub-pixel refinement) or "
                   "sparse (features, the paper's way)")
    p.add_argument("--weak", action="store_true", default=None,
                   help="ignore the calibration's extrinsics: the pose from feature matches "
                   "(essential matrix or ground homography) with its intrinsics, the baseline "
                   "assumed (--baseline-mm); without a calibration file Hartley's projective "
                   "rectification runs anyway")
    p.add_argument("--baseline-mm", type=number(1.0, 1e5, "mm"), default=None,
                   help="assumed baseline for --weak (default: the calibration's)")
    p.add_argument("--seed", type=seed, default=None, help="seed of every random step")
    p.add_argument("--force", action="store_true", help="recompute even when outputs are fresh")
    p.add_argument("--strict", action="store_true",
                   help=f"exit {EXIT_NOT_OK} when the verdict is doubtful or failed (or missing, "
                   "from an old report.json): for scripts that must not use an untrusted result "
                   "(input errors stay exit 2)")
    p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                   help="also print each stage's wall and CPU time (report.json's timings_s "
                   "and timings_cpu_s) on stderr, before the verdict, and log progress details")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..reconstruct import reconstruct, session_config
    from ..session import open_session

    session = open_session(args.session)
    cfg = session_config(session, {"method": args.method, "weak": args.weak,
                                   "baseline_mm": args.baseline_mm, "seed": args.seed})
    _say_if_replacing(session, cfg)
    rec = reconstruct(session, cfg, write=True, force=args.force)
    r = rec.report
    if r.get("skipped"):
        sys.stdout.write(f"{session.output}: up to date (use --force to redo)\n")
    else:
        sys.stdout.write(summary_line(session.output, rec.metric, r) + "\n")
    if no_rut(r):
        sys.stdout.write(no_rut_line(r) + "\n")
    sys.stdout.flush()
    if getattr(args, "verbose", False) and not r.get("skipped"):
        sys.stderr.write("".join(line + "\n" for line in stage_times_lines(r)))
        sys.stderr.flush()
    status, line = verdict_line(r)
    if status == "ok" and no_rut(r):  # the last stdout line says how deep one had to be
        line += "; " + no_rut_line(r)
    (sys.stdout if status == "ok" else sys.stderr).write(line + "\n")
    return EXIT_NOT_OK if args.strict and status != "ok" else 0


def _say_if_replacing(session, cfg) -> None:
    """One line on stderr when fresh outputs made with other settings are about to be
    replaced (``reconstruct S`` after ``reconstruct S --method sparse``): flags are not kept
    from run to run, but a result is not replaced without a word."""
    from ..reconstruct import (fingerprint, is_fresh, made_with, made_with_text,
                               output_config, resolve_config)

    old, new = output_config(session), resolve_config(session, cfg)
    if old.as_dict() == new.as_dict() or not is_fresh(session, fingerprint(session, old)):
        return
    was = made_with_text(made_with(session, old)) or "the session's own settings"
    now = made_with_text(made_with(session, new)) or "the session's own settings"
    sys.stderr.write(f"lunarviz reconstruct: {session.output} was made with {was}: "
                     f"replacing it with {now}\n")


def summary_line(output, metric: bool, r: dict) -> str:
    """Points, rut and ground counts, and the rut depth, in one line."""
    c = r.get("counts", {})
    line = (f"{output}: {c.get('points', 0)} points ({c.get('rut_points', 0)} on the rut, "
            f"{c.get('ground_points', 0)} ground), {c.get('dropped_reprojection', 0)} dropped by "
            "reprojection")
    d = r.get("depth_mm_rut") or {}
    if not metric:
        line += "; projective reconstruction: no millimetres"
    elif d.get("n"):
        line += f"; rut depth median {d['median']:.2f} mm, p95 {d['p95']:.2f} mm"
    return line


def stage_times_lines(r: dict) -> list[str]:
    """The stage times of report.json (``timings_s``, ``timings_cpu_s``) as lines: one per
    stage in pipeline order, wall and CPU seconds, and their total."""
    wall = r.get("timings_s") or {}
    cpu = r.get("timings_cpu_s") or {}
    names = [k for k in wall if isinstance(wall[k], (int, float))]
    if not names:
        return []
    lines = [f"{'stage':<12} {'wall s':>8} {'CPU s':>8}"]
    for k in names + ["total"]:
        w = sum(wall[n] for n in names) if k == "total" else wall[k]
        c = (sum(float(cpu.get(n, 0.0)) for n in names) if k == "total" else cpu.get(k))
        cs = f"{c:8.2f}" if isinstance(c, (int, float)) else f"{'-':>8}"
        lines.append(f"{k:<12} {w:8.2f} {cs}")
    return lines


def no_rut_line(r: dict) -> str:
    """"no rut in this pair", and how deep a rut would have had to be to be seen: the
    matcher's noise (report.json's ``rut.noise.min_detectable_depth_mm``), and, where the
    ground's roughness about its model hides more, that depth too; and how many coarse
    candidates the fine pass did not confirm (ruts.json's ``dropped`` records, but for the
    tracks within the matcher's noise), which the claim does not cover."""
    rut = r.get("rut") or {}
    noise = rut.get("noise") or {}
    d, rel = noise.get("min_detectable_depth_mm"), noise.get("relief_min_detectable_depth_mm")
    n = sum(isinstance(x, dict) and x.get("reason") in ("shallow", "unmatched")
            for x in rut.get("dropped") or [])
    but = (f"; {n} candidate{'s' if n != 1 else ''} the coarse pass found "
           f"{'were' if n != 1 else 'was'} not confirmed by the fine pass: ruts.json 'dropped'"
           if n else "")
    if d is None:
        return "no rut in this pair" + (f" ({but[2:]})" if n else "")
    line = f"no rut in this pair (one {d:.1f} mm deep or more would have been seen"
    if rel is not None and rel > 1.5 * d:
        line += (f"; against this ground's roughness one {rel:.1f} mm deep or more, pixel by "
                 "pixel")
    return line + but + ")"


def no_rut(r: dict) -> bool:
    """report.json says the pair holds no rut (no track and no depression found)."""
    ruts = r.get("ruts")
    if not isinstance(ruts, dict) or "n_tracks" not in ruts:
        return False
    return ruts.get("n_tracks") == 0 and ruts.get("n_depressions", 0) == 0


def verdict_line(r: dict) -> tuple[str, str]:
    """(status, the line to print) from report.json's ``verdict`` / ``verdict_reasons``;
    ("not assessed", ...) for a report without them (one written before verdicts existed)."""
    status = r.get("verdict")
    if status not in ("ok", "doubtful", "failed"):
        return "not assessed", "verdict: not assessed (report.json has no verdict)"
    reasons = [str(x) for x in r.get("verdict_reasons") or []]
    if status == "ok":
        return status, "verdict: ok"
    return status, f"verdict: {status} — " + ("; ".join(reasons) or "no reason given")
