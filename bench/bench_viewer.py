"""Viewer benchmarks.

1. Server-side pick latency at 1M points (target <= 20 ms): a synthetic rut of 1M points, the
   KD-tree built once, then rays toward random points with a 6-pixel tolerance (800 px tall
   view, 60 deg vertical fov), timed per pick.
2. Time to the first full render of the demo in headless chromium (target <= 5 s): from
   navigation to the first screenshot in which the cloud is drawn and settled. The demo
   session (assets/demo) is opened (reconstructed first when output/ is stale) before timing.

    .venv/bin/python bench/bench_viewer.py [--points 1000000] [--no-browser]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def bench_pick(n: int, rays: int = 300) -> dict:
    """Print and return the pick latency (ms) at ``n`` points over ``rays`` rays."""
    from lunarviz.viewer.picking import RayPicker, tan_tolerance
    from lunarviz.viewer.synthetic import synthetic_rut

    t = time.perf_counter()
    scene = synthetic_rut(n, seed=0)
    print(f"synthetic rut of {n} points measured in {time.perf_counter() - t:.2f} s")
    pts = scene.data.points_mm
    t = time.perf_counter()
    picker = RayPicker(pts, normal=scene.data.plane.normal)  # as the app builds it
    print(f"KD-tree built in {(time.perf_counter() - t) * 1e3:.0f} ms (once per cloud)")
    rng = np.random.default_rng(0)
    tt = tan_tolerance(6, np.radians(60), 800)
    origin = np.array([0.0, -400.0, -300.0])
    times, hits = [], 0
    for i in rng.choice(n, rays, replace=False):
        t = time.perf_counter()
        p = picker.pick(origin, pts[i] - origin, tt, min_radius=1.0)
        times.append(time.perf_counter() - t)
        hits += p is not None
    ms = np.array(times) * 1e3
    print(f"pick latency at {n} points: median {np.median(ms):.2f} ms, p95 "
          f"{np.percentile(ms, 95):.2f} ms, max {ms.max():.2f} ms over {rays} rays "
          f"({hits} hits; target <= 20 ms)")
    return {"points": n, "rays": rays, "hits": int(hits), "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)), "max_ms": float(ms.max())}


def bench_render() -> None:
    from viewer_browser import CHROMIUM_ARGS, VIEWPORT, chromium_path, free_port, wait_rendered

    from lunarviz.viewer.app import ViewerApp
    from lunarviz.viewer.data import open_any

    if chromium_path() is None:
        print("chromium missing: skipping the render benchmark")
        return
    from playwright.sync_api import sync_playwright

    t = time.perf_counter()
    data = open_any(None)
    print(f"demo opened ({len(data)} points) in {time.perf_counter() - t:.1f} s "
          "(reconstruction included when output/ was stale)")
    app = ViewerApp(data, port=free_port()).start()
    out = REPO / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
            for run in range(2):  # the first run includes chromium's shader compilation
                page = browser.new_page(viewport=VIEWPORT)
                t = time.perf_counter()
                page.goto(app.url)
                img = wait_rendered(page, min_pixels=2000, timeout=60)
                dt = time.perf_counter() - t
                print(f"run {run + 1}: first full render of the demo after {dt:.2f} s "
                      "(target <= 5 s; includes ~0.1 s per settle screenshot)")
                page.close()
            import cv2

            cv2.imwrite(str(out / "viewer_demo.png"), img[:, :, ::-1])
            print(f"screenshot: {out / 'viewer_demo.png'}")
            browser.close()
    finally:
        app.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    bench_pick(args.points)
    if not args.no_browser:
        bench_render()


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
