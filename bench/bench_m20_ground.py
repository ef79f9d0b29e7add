"""The real Mars 2020 Mastcam-Z 63 mm ground pair: the ground model on real terrain (issue 20).

Sol 711, ZL0/ZR0_0711_07300601..0630LMA01.IMG (``m20_stereo_pds_sol709_711``, the shared data
folder: sand, two large flat rocks and a third one with a block on it, 2.6-3 m from the
mast). The two products are the session (the rig from their CAHVOR models), reconstructed
with the default pipeline; the figures against the issue's targets:

- no rut claimed (no track, no depression);
- the large rocks reported as rocks (ruts.json ``rocks``: how many, their heights, areas);
- the ground model's residual within 3 x the matcher's noise (report.json ``ground_model``:
  after the finder's detail refit, and the verdict's ground RMS against the ground points'
  median sigma);
- the detectable depth (the matcher's noise) <= 3 mm;
- verdict ok.

With ``--preset`` the session names a rover (``[rover] preset``), so the wheel's own rules run
too (the wide-rut start, a track narrower than the wheel): still no rut may be claimed.

    .venv/bin/python bench/bench_m20_ground.py --data DIR   # DIR: the full-size m20_stereo_pds_sol709_711 products
        [--out bench/out/m20_ground] [--preset perseverance]

Prints the figures and writes OUT.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lunarviz.reconstruct import reconstruct  # noqa: E402
from lunarviz.session import open_session  # noqa: E402

PAIR = ("ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG",
        "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG")


def figures(rep: dict, ruts: dict) -> dict:
    """The target figures from report.json and ruts.json."""
    g = rep.get("ground_model") or {}
    detail = g.get("detail") or {}
    vf = rep.get("verdict_figures") or {}
    noise = (rep.get("rut") or {}).get("noise") or {}
    rms, sig = vf.get("ground_rms_mm"), vf.get("ground_sigma_mm")
    return {
        "ruts_claimed": len(ruts.get("ruts", [])),
        "rocks": [{k: r[k] for k in ("id", "height_mm", "area_mm2", "extent_mm")}
                  for r in ruts.get("rocks", [])],
        "ground_model": g.get("kind"), "reason": g.get("reason"),
        "noise_mm": g.get("noise_mm"),
        "residual_mm": g.get("residual_mm"),
        "detail_residual_mm": detail.get("residual_mm"),
        "detail_residual_over_noise": detail.get("residual_over_noise"),
        "ground_rms_mm": rms, "ground_sigma_mm": sig,
        "ground_rms_over_sigma": rms / sig if rms and sig else None,
        "plane_residual_mm": g.get("plane_residual_mm"),
        "roughness_mm": g.get("roughness_mm"), "undulation_mm": g.get("undulation_mm"),
        "slope_deg": g.get("slope_deg"),
        "min_detectable_depth_mm": noise.get("min_detectable_depth_mm"),
        "relief_min_detectable_depth_mm": noise.get("relief_min_detectable_depth_mm"),
        "verdict": rep.get("verdict"), "verdict_reasons": rep.get("verdict_reasons"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="the m20_stereo_pds_sol709_711 folder")
    ap.add_argument("--out", default=str(REPO / "bench" / "out" / "m20_ground"))
    ap.add_argument("--preset", default="",
                    help="a [rover] preset for the session (e.g. perseverance, the mission's "
                         "own rover: the wheel's rules); default none")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="lv_m20_"))
    try:
        s = work / "mastcamz_63mm"
        s.mkdir()
        for name in PAIR:
            shutil.copyfile(Path(args.data) / name, s / name)
        if args.preset:
            (s / "session.toml").write_text(f'[rover]\npreset = "{args.preset}"\n',
                                            encoding="utf-8")
        t0 = time.perf_counter()
        rec = reconstruct(open_session(s), write=True, force=True)
        elapsed = time.perf_counter() - t0
        ruts = json.loads((s / "output" / "ruts.json").read_text())
        fig = figures(rec.report, ruts)
        fig["reconstruct_s"] = round(elapsed, 2)
        fig["preset"] = args.preset or None
        fig["dropped"] = [{k: r.get(k) for k in ("reason", "was", "length_mm", "width_mm")}
                          for r in ruts.get("dropped", [])]
        fig["timings_s"] = rec.report.get("timings_s")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    targets = {
        "no rut claimed": fig["ruts_claimed"] == 0,
        "large rocks reported": len(fig["rocks"]) >= 1,
        "residual within 3 x noise": (fig["ground_rms_over_sigma"] or 99) <= 3.0,
        "detectable depth <= 3 mm": (fig["min_detectable_depth_mm"] or 99) <= 3.0,
        "verdict ok": fig["verdict"] == "ok",
    }
    fig["targets"] = targets
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(fig, indent=1))
    for k, v in fig.items():
        if k != "targets":
            sys.stdout.write(f"{k}: {v}\n")
    for k, ok in targets.items():
        sys.stdout.write(f"{'met' if ok else 'NOT met'}: {k}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
