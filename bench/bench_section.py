"""Benchmark: sections along any line (lunarviz.ground.section, ``lunarviz section``) across the
demo's ruts, against the scene's analytic relief and against ``lunarviz profile``.

    .venv/bin/python bench/bench_section.py [--scales 0.5] [--seed 0] [--widths 50,100]
    .venv/bin/python bench/bench_section.py --sessions S1,S2     # reconstructed demos

For each scale a demo session is rendered and reconstructed (or the given sessions, ``lunarviz
demo`` folders, reconstructed unless their outputs are fresh). At every transverse section of
both tracks (:func:`lunarviz.ground.profiles.rut_profiles`, every 50 mm) a line 600 mm long is
drawn through the section's centre, across the track and at 30 deg to that, in the camera
frame's ground-plane coordinates, and its section taken (:func:`lines_across`). Its deepest
point is compared with

* the truth: the scene's rut relief (lunarviz.scenes.scene, without the roughness) across the
  line through the deepest point, averaged over the slab's width (:func:`true_floor`, the
  profiles' :func:`lunarviz.scenes.evaluate.true_section`);
* the floor depth of the rut's profile section there (what ``lunarviz profile`` prints).

Prints per scale, width and angle: the median error, the median and 90th percentile of
|error|, the share within 0.3 mm (the issue's target), the median |error| / sigma (a
Gaussian's: 0.674), the same against the profile, over the lines nearer than 2.5 m and over
all; then the time of one section against one profile section (the peer: ``rut_profiles``'s
time over its sections), and ``lunarviz section`` on the command line against the headless
call (the same deepest point).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lunarviz.ground.profiles import rut_profiles  # noqa: E402
from lunarviz.ground.section import section  # noqa: E402
from lunarviz.output import read_output  # noqa: E402
from lunarviz.scenes.evaluate import scene_relief, true_section  # noqa: E402
from bench.bench_profiles import demo_sessions  # noqa: E402 - one way to get the demo sessions

HALF_LENGTH_MM = 300.0


def true_floor(relief: tuple, plane, sec) -> float:
    """The scene's true floor depth under a section's deepest point: the analytic rut relief
    across the line (camera frame) through it, averaged over the slab's width."""
    e1, e2 = plane.basis()
    n = np.asarray(plane.normal, np.float64)
    u = (sec.p1_mm - sec.p0_mm) / sec.length_mm
    c = -plane.offset_mm * n + sec.deepest_xy_mm[0] * e1 + sec.deepest_xy_mm[1] * e2
    left = u[0] * e1 + u[1] * e2
    fake = SimpleNamespace(centre_mm=c, left=left, direction=np.cross(left, n))
    try:
        return true_section(relief, fake, sec.width_mm)[0]
    except ValueError:  # no ground within 200 mm beside the place (its berm is undefined)
        return math.nan


def lines_across(profiles, plane, angle_deg: float = 0.0, zmax_mm: float = math.inf,
                 half_length_mm: float = HALF_LENGTH_MM):
    """(profile section, p0, p1): a line through every track section's centre with a floor,
    across the track turned by ``angle_deg`` toward its direction, in the camera frame's
    ground-plane coordinates; sections farther than ``zmax_mm`` (camera z) left out."""
    e1, e2 = plane.basis()
    a = math.radians(angle_deg)
    out = []
    for pr in profiles:
        if pr.kind != "track":
            continue
        for s in pr.sections:
            if not math.isfinite(s.floor_depth_mm) or s.centre_mm[2] > zmax_mm:
                continue
            c = np.array([s.centre_mm @ e1, s.centre_mm @ e2])
            v = (math.cos(a) * np.array([s.left @ e1, s.left @ e2])
                 + math.sin(a) * np.array([s.direction @ e1, s.direction @ e2]))
            out.append((s, c - half_length_mm * v, c + half_length_mm * v))
    return out


def _stats(err, z):
    bad = int(np.sum(~np.isfinite(err)))
    err = err[np.isfinite(err)]
    z = z[np.isfinite(z)] if z is not None else None
    a = np.abs(err)
    return (f"median {np.nanmedian(err):+.3f}, |err| median {np.nanmedian(a):.3f} p90 "
            f"{np.nanpercentile(a, 90):.3f} mm, within 0.3 mm {np.mean(a <= 0.3):.0%}"
            + (f", |err|/sigma {np.nanmedian(z):.2f}" if z is not None else "")
            + (f" ({bad} lines without a value)" if bad else ""))


def run_session(root: Path, widths, angles, zmax: float) -> None:
    out = read_output(root / "output")
    rel = scene_relief(root)
    scale = json.loads((root / "ground_truth" / "scene.json").read_text()).get("scale")
    t0 = time.perf_counter()
    prs = rut_profiles(out.points_mm, out.depth_mm, out.sigma_depth_mm, out.rut_id, out.plane,
                       out.rut_lines, out.step_mm)
    t_prof = (time.perf_counter() - t0) / max(1, sum(len(p.sections) for p in prs))
    times = []
    for w in widths:
        for ang in angles:
            for near in (True, False):
                rows = []
                for s, p0, p1 in lines_across(prs, out.plane, ang, zmax if near else math.inf):
                    t0 = time.perf_counter()
                    sec = section(out, p0, p1, w)
                    times.append(time.perf_counter() - t0)
                    tr = true_floor(rel, out.plane, sec)
                    rows.append((sec.deepest_depth_mm - tr, sec.deepest_depth_mm - s.floor_depth_mm,
                                 abs(sec.deepest_depth_mm - tr) / sec.deepest_sigma_mm))
                R = np.array(rows)
                where = f"nearer than {zmax / 1000:g} m" if near else "all"
                print(f"scale {scale} width {w:g} mm, {ang:g} deg, {len(R)} lines ({where}): "
                      f"truth {_stats(R[:, 0], R[:, 2])}; profile {_stats(R[:, 1], None)}")
    print(f"scale {scale}: one section {np.median(times) * 1000:.1f} ms (median of "
          f"{len(times)}, {len(out)} points in the cloud), one profile section "
          f"{t_prof * 1000:.1f} ms (rut_profiles over its sections): "
          f"{np.median(times) / t_prof:.2f}x")
    s, p0, p1 = lines_across(prs, out.plane, 0.0, zmax)[0]
    cli = subprocess.run([sys.executable, "-m", "lunarviz", "section", str(root),
                          f"--from={p0[0]:.3f},{p0[1]:.3f}", f"--to={p1[0]:.3f},{p1[1]:.3f}",
                          "--json"], capture_output=True, text=True, check=True)
    d = json.loads(cli.stdout)["deepest"]
    head = section(out, np.round(p0, 3), np.round(p1, 3), 50.0)
    print(f"scale {scale}: lunarviz section at rut {s.rut} station {s.station_mm:.0f}: deepest "
          f"{d['depth_mm']} +- {d['sigma_mm']} mm (headless {head.deepest_depth_mm:.3f}, "
          f"profile floor {s.floor_depth_mm:.3f}, truth {true_floor(rel, out.plane, head):.3f})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="0.5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--widths", default="50,100", help="slab widths, mm")
    ap.add_argument("--angles", default="0,30", help="line angles to across-track, deg")
    ap.add_argument("--zmax", type=float, default=2500.0, help="'near': camera z below, mm")
    ap.add_argument("--sessions", default=None, help="comma-separated demo sessions to use")
    ap.add_argument("--keep", default=None, help="render into this folder (kept)")
    a = ap.parse_args(argv)
    lv = [sys.executable, "-m", "lunarviz"]
    roots = demo_sessions(a.sessions, a.keep, a.scales, a.seed, "bench_section_")
    for r in roots:  # a no-op when the outputs are fresh
        subprocess.run(lv + ["reconstruct", str(r)], check=True, stdout=subprocess.DEVNULL)
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.machine())
    print(f"machine: {cpu}, load {open('/proc/loadavg').read().split()[0]}")
    widths = [float(w) for w in a.widths.split(",")]
    angles = [float(x) for x in a.angles.split(",")]
    for r in roots:
        run_session(r, widths, angles, a.zmax)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
