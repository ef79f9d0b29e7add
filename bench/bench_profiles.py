"""Benchmark: rut sections (lunarviz.ground.profiles) against the demo scene's analytic relief.

    .venv/bin/python bench/bench_profiles.py [--scales 0.35,0.5,1] [--seed 0] [--keep DIR]
    .venv/bin/python bench/bench_profiles.py --sessions S1,S2     # already rendered demos
    .venv/bin/python bench/bench_profiles.py --rim-window 7       # the gap's pass, another window

For each scale a demo session is rendered and reconstructed (or the given sessions, which
must be ``lunarviz demo`` folders, reconstructed), then every section of both tracks is
compared with the true section: the scene's rut relief (lunarviz.scenes.scene, without the
roughness) evaluated across the section and averaged over its thickness along the track:
floor depth, width at half depth, berm height, and the straightedge depth against the true
floor + berm. Three clouds per session:

* ``recon``: the reconstruction (points, depth below the fitted plane), as ``lunarviz
  reconstruct`` writes it, three ways: without the gap (gap 0), with the gap between the rut
  and its ground ring matched (gap 1, ``match_gap = true``, the default: the berms' points,
  the rim class) by the first dense pass only (rim 0) and with the gap's second,
  small-window pass (rim W, ``rim_window``, the default; :mod:`lunarviz.stereo.gap`). Their wall and
  CPU times are each other's peers (reconstruct's and its match stage's, ratios in one run);
* ``truth@points``: the same points' true surface points and depths (ground_truth/
  points_mm.npy, depth_mm.npy at their pixels) on the true plane: what the estimator makes of
  exact depths where the reconstruction has points;
* ``truth``: every 2nd pixel of the per-pixel truth (the estimator alone).

Prints median errors over the sections (and the sections nearer than 2.5 m), the median of
|floor error| / floor sigma (a Gaussian's: 0.674), per point class (rut, rim) the median
depth error against the truth at the point's pixel and the median |error| / sigma, and the
time of
``rut_profiles``. Speed peer: none does rut sections; the time is reported as a share of the
session's reconstruction (report.json's wall time).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lunarviz import cloud_io  # noqa: E402
from lunarviz.scenes.evaluate import scene_relief, true_section  # noqa: E402
from lunarviz.ground.plane import Plane  # noqa: E402
from lunarviz.ground.profiles import RutLine, rut_profiles  # noqa: E402
from lunarviz.output import read_output  # noqa: E402
from lunarviz.reconstruct import ReconstructConfig  # noqa: E402

STEP = 50.0


def errors(profiles, scene):
    rows = []
    for pr in profiles:
        if pr.kind != "track":
            continue
        for s in pr.sections:
            if not math.isfinite(s.floor_depth_mm):
                continue
            f, w, b = true_section(scene, s, STEP, dt_mm=0.25, n_along=41)
            rows.append((s.floor_depth_mm - f, s.width_mm - w, s.berm_height_mm - b,
                         s.straightedge_depth_mm - (f + b), s.centre_mm[2],
                         abs(s.floor_depth_mm - f) / s.floor_sigma_mm))
    return np.array(rows).reshape(-1, 6)


def clouds(root: Path):
    out = read_output(root / "output")
    ply = cloud_io.read_ply(root / "output" / "cloud.ply")
    gt = root / "ground_truth"
    D = np.load(gt / "depth_mm.npy")
    P = np.load(gt / "points_mm.npy")
    pl = json.loads((gt / "plane.json").read_text())
    tplane = Plane(np.array(pl["normal"]), pl["offset_mm"], None, 0.0, 0, 0.0)
    u = np.clip(np.round(ply["u"]).astype(int), 0, D.shape[1] - 1)
    v = np.clip(np.round(ply["v"]).astype(int), 0, D.shape[0] - 1)
    import cv2

    ids = cv2.imread(str(gt / "rut_ids.png"), cv2.IMREAD_UNCHANGED)
    feats = json.loads((gt / "ruts.json").read_text())["features"]
    truth_ruts = [RutLine(f["id"], f["kind"], np.array(f["centreline_mm"]), f["width_mm"])
                  for f in feats if f["kind"] == "track"]
    yield "recon", (out.points_mm, out.depth_mm, out.sigma_depth_mm, out.rut_id, out.plane,
                    out.rut_lines)
    yield "truth@points", (P[v, u].astype(np.float64), D[v, u].astype(np.float64), None,
                           out.rut_id, tplane, out.rut_lines)
    yield "truth", (P[::2, ::2].reshape(-1, 3).astype(np.float64),
                    D[::2, ::2].ravel().astype(np.float64), None, ids[::2, ::2].ravel(), tplane,
                    truth_ruts)


def point_errors(root: Path) -> dict:
    """Per point class (rut: in_rut 1-2, rim: 3) the median depth error (reconstructed - true
    at the point's pixel, mm), the median |error| / sigma and the count."""
    ply = cloud_io.read_ply(root / "output" / "cloud.ply")
    D = np.load(root / "ground_truth" / "depth_mm.npy")
    u = np.clip(np.round(ply["u"]).astype(int), 0, D.shape[1] - 1)
    v = np.clip(np.round(ply["v"]).astype(int), 0, D.shape[0] - 1)
    err = ply["depth_mm"].astype(np.float64) - D[v, u]
    z = np.abs(err) / ply["sigma_depth_mm"].astype(np.float64)
    out = {}
    for cls, sel in (("rut", np.isin(ply["in_rut"], (1, 2))), ("rim", ply["in_rut"] == 3)):
        ok = sel & np.isfinite(err) & np.isfinite(z)
        if ok.any():
            out[cls] = (float(np.median(err[ok])), float(np.median(z[ok])), int(ok.sum()))
    return out


def run_session(root: Path) -> list[dict]:
    scene = scene_relief(root)
    rep = json.loads((root / "output" / "report.json").read_text())
    rec_s = sum(v for k, v in rep.get("timings_s", {}).items() if isinstance(v, (int, float)))
    res = []
    for name, args in clouds(root):
        t0 = time.perf_counter()
        prs = rut_profiles(*args, STEP, states=name == "recon")
        dt = time.perf_counter() - t0
        E = errors(prs, scene)
        near = E[E[:, 4] < 2500.0]
        med = np.nanmedian(E[:, :4], axis=0) if len(E) else [math.nan] * 4
        mnear = np.nanmedian(near[:, :4], axis=0) if len(near) else [math.nan] * 4
        res.append({"cloud": name, "points": int(len(args[0])), "sections": int(len(E)),
                    "floor": med[0], "width": med[1], "berm": med[2], "straightedge": med[3],
                    "floor<2.5m": mnear[0], "width<2.5m": mnear[1], "berm<2.5m": mnear[2],
                    "z_floor": float(np.nanmedian(E[:, 5])) if len(E) else math.nan,
                    "time_s": dt, "share_of_reconstruct": dt / rec_s if rec_s else math.nan})
    return res


def demo_sessions(sessions: str | None, keep: str | None, scales: str, seed: int,
                  prefix: str) -> list[Path]:
    """The demo sessions a bench reads: the comma-separated ``sessions`` as given, else one
    ``lunarviz demo`` render per scale (seed ``seed``) into ``keep`` or a temporary folder."""
    if sessions:
        return [Path(s) for s in sessions.split(",")]
    base = Path(keep or tempfile.mkdtemp(prefix=prefix))
    roots = []
    for sc in scales.split(","):
        r = base / f"demo_s{sc}"
        subprocess.run([sys.executable, "-m", "lunarviz", "demo", str(r), "--scale", sc,
                        "--seed", str(seed)], check=True, stdout=subprocess.DEVNULL)
        roots.append(r)
    return roots


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="0.35,0.5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sessions", default=None, help="comma-separated demo sessions to use")
    ap.add_argument("--keep", default=None, help="render into this folder (kept)")
    ap.add_argument("--rim-window", type=int, default=None,
                    help="the rim pass's window, px (default: ReconstructConfig's)")
    a = ap.parse_args(argv)
    lv = [sys.executable, "-m", "lunarviz"]
    roots = demo_sessions(a.sessions, a.keep, a.scales, a.seed, "bench_profiles_")
    rim_w = a.rim_window if a.rim_window is not None else ReconstructConfig().rim_window
    variants = [(False, 0), (True, 0)] + ([(True, rim_w)] if rim_w else [])
    runs = []
    work = Path(tempfile.mkdtemp(prefix="bench_profiles_gap_"))
    for r in roots:
        for gap, rw in variants:  # without the gap, the gap by the first pass, the rim pass
            c = work / f"{r.name}_gap{int(gap)}_rim{rw}"
            shutil.copytree(r, c, ignore=shutil.ignore_patterns("output"))
            (c / "session.toml").write_text(f"[reconstruct]\nmatch_gap = {str(gap).lower()}\n"
                                            f"rim_window = {rw}\n")
            subprocess.run(lv + ["reconstruct", str(c)], check=True, stdout=subprocess.DEVNULL)
            runs.append((c, gap, rw))
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.machine())
    print(f"machine: {cpu}, {len(open('/proc/cpuinfo').read().split('processor')) - 1} "
          f"cores, load {open('/proc/loadavg').read().split()[0]}")
    print("median error over sections (mm): floor, width at half depth, berm, straightedge - "
          "(floor + berm); the same nearer than 2.5 m")
    walls = {}
    for r, gap, rw in runs:
        rep = json.loads((r / "output" / "report.json").read_text())
        t, c = rep.get("timings_s", {}), rep.get("timings_cpu_s", {})
        walls[(r.name.rsplit("_gap", 1)[0], gap, rw)] = (
            sum(v for v in t.values() if isinstance(v, (int, float))), sum(c.values()),
            c.get("match", math.nan), rep["counts"]["points"])
    for (name, gap, rw), (w, cpu, mt, n) in walls.items():
        peer = (name, False, 0) if not rw else (name, True, 0)
        if not gap or peer not in walls:
            continue
        what = "the gap matched vs not" if not rw else f"the rim pass ({rw} px) vs not"
        w0, cpu0, m0, n0 = walls[peer]
        print(f"{name}: {what}: points {n} vs {n0} "
              f"({n / n0:.2f}x); reconstruct CPU {cpu:.2f} vs {cpu0:.2f} s "
              f"({cpu / cpu0:.2f}x), wall {w:.2f} vs {w0:.2f} s ({w / w0:.2f}x); match stage "
              f"CPU {mt:.2f} vs {m0:.2f} s ({mt / m0:.2f}x)")
    for r, gap, rw in runs:
        scale = json.loads((r / "ground_truth" / "scene.json").read_text()).get("scale")
        for row in run_session(r):
            if (gap or rw) and row["cloud"] == "truth":
                continue  # the same as without the gap
            print(f"scale {scale} gap {int(gap)} rim {rw:2d} {row['cloud']:>13} "
                  f"{row['points']:7d} pts "
                  f"{row['sections']:4d} sections: floor {row['floor']:+.3f} width "
                  f"{row['width']:+.2f} berm {row['berm']:+.3f} straightedge "
                  f"{row['straightedge']:+.3f} | <2.5 m: floor {row['floor<2.5m']:+.3f} "
                  f"width {row['width<2.5m']:+.2f} berm {row['berm<2.5m']:+.3f} | median "
                  f"|floor err|/sigma {row['z_floor']:.2f} | {row['time_s']:.2f} s")
        for cls, (err, z, n) in point_errors(r).items():
            print(f"scale {scale} gap {int(gap)} rim {rw:2d} {cls} points: {n} median depth "
                  f"error {err:+.3f} mm, median |error| / sigma {z:.2f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
