"""The viewer under load, at full scale: ``lunarviz serve`` in a subprocess, N concurrent clients
speaking viser's websocket protocol (``tests/viser_client.py``), each clicking known points and
waiting for each answer (the point panel update), then connect/disconnect churn.

Prints one JSON record (also written to bench/out/viewer_load.json): click latency percentiles
under load (send -> the panel's markdown update received; all clicks, and after the first
``--rss-every`` clicks per client), clicks answered, the server's RSS
every ``--rss-every`` clicks per client and after each churn round, server CPU time, wall and
CPU time of this process, and the machine's load.

    .venv/bin/python bench/bench_viewer_load.py                 # 1M-point synthetic rut
    .venv/bin/python bench/bench_viewer_load.py --points 0      # the bundled demo session
    .venv/bin/python bench/bench_viewer_load.py --clients 10 --clicks 200 --churn-rounds 5

The synthetic cloud (``lunarviz.viewer.synthetic.synthetic_rut``) is written as a PLY with all
attributes and served as a cloud file (``lunarviz serve cloud.ply``: measured again by the
server, exactly as this process measures it for the expected answers).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO))  # the bench package (its machine description)


def prepare(points: int, work: Path) -> Path:
    """What to serve: the demo session copied (0) or a synthetic rut of ``points`` as a PLY."""
    if points == 0:
        from lunarviz.scenes.demo import bundled_demo_path

        dst = work / "demo"
        shutil.copytree(bundled_demo_path(), dst)
        return dst
    from lunarviz.viewer.exports import write_cloud_ply
    from lunarviz.viewer.synthetic import synthetic_rut

    scene = synthetic_rut(points, seed=0)
    return write_cloud_ply(scene.data, work / f"rut_{points}.ply")


def _percentiles(ms: np.ndarray) -> dict:
    return {"median": round(float(np.median(ms)), 1), "p95": round(float(np.percentile(ms, 95)), 1),
            "p99": round(float(np.percentile(ms, 99)), 1), "max": round(float(ms.max()), 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000,
                    help="synthetic rut size (0: the bundled demo session)")
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--clicks", type=int, default=200, help="clicks per client")
    ap.add_argument("--rss-every", type=int, default=20, help="RSS sample every N clicks")
    ap.add_argument("--churn-rounds", type=int, default=5)
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per click at most")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from viser_client import ServeProcess, churn, plan_clicks, run_load

    from lunarviz.atomic import write_text
    from lunarviz.viewer.app import ViewerApp
    from lunarviz.viewer.data import open_any

    os.environ.setdefault("LUNARVIZ_PROGRESS", "0")
    t_start, c_start = time.time(), os.times()
    from bench.run import machine

    rec: dict = {"machine": machine(), "load_before": [round(x, 2) for x in os.getloadavg()]}
    with tempfile.TemporaryDirectory(prefix="lunarviz_load_") as tmp:
        work = Path(tmp)
        t = time.time()
        target = prepare(args.points, work)
        data = open_any(target)  # the reference (and a fresh output/ for a session)
        ref = ViewerApp(data, port=0)
        rec["prepare_s"] = round(time.time() - t, 2)
        rec["served"] = "assets/demo (copy)" if args.points == 0 else f"synthetic PLY {target.name}"
        rec["n_points"] = len(data)
        rng = np.random.default_rng(args.seed)
        plans = [plan_clicks(ref, k, args.clients, args.clicks, rng) for k in range(args.clients)]
        rec["aimed_point_picked_fraction"] = round(float(np.mean(
            [r[1] == r[2] for p in plans for r in p["rays"]])), 3)
        t = time.time()
        with ServeProcess(target, work / "serve", timeout=600) as srv:
            rec["server_start_s"] = round(time.time() - t, 2)
            rec["rss_idle_mb"] = round(srv.rss_mb(), 1)
            marks = tuple(range(args.rss_every, args.clicks, args.rss_every))
            cpu0 = srv.cpu_s()
            res = asyncio.run(run_load(srv.url, plans, srv.rss_mb, marks=marks,
                                       timeout=args.timeout))
            rec["server_cpu_clicks_s"] = round(srv.cpu_s() - cpu0, 2)
            lat = np.concatenate([np.asarray(x) for x in res["latencies"]]) * 1e3
            wrong = 0
            for c, p in zip(res["clients"], plans):
                got = [a.index for a in c.answers if a.index is not None]
                wrong += got != [r[2] for r in p["rays"]] or bool(c.foreign)
            rec.update(
                clients=args.clients, clicks_per_client=args.clicks,
                clicks_answered=int(len(lat)), clients_with_wrong_or_foreign_answers=int(wrong),
                connect_all_s=round(res["t_connect"], 2), clicks_wall_s=round(res["t_clicks"], 2),
                clicks_per_s=round(len(lat) / res["t_clicks"], 1),
                latency_ms=_percentiles(lat),
                latency_ms_after_warmup=_percentiles(np.concatenate(
                    [np.asarray(x[marks[0] if marks else 0:]) for x in res["latencies"]]) * 1e3),
                first_click_ms_max=round(max(x[0] for x in res["latencies"]) * 1e3, 1),
                bytes_per_client_mb=round(res["clients"][0].n_bytes / 1e6, 2),
                rss_mb_by_clicks={**{str(m): round(res["rss"][m], 1) for m in marks},
                                  str(args.clicks): round(res["rss"][-1], 1)},
            )
            if marks:
                rec["rss_growth_after_warmup_mb"] = round(res["rss"][-1] - res["rss"][marks[0]], 1)
            time.sleep(1.0)
            rec["rss_after_clients_left_mb"] = round(srv.rss_mb(), 1)
            rec["rss_after_churn_rounds_mb"] = asyncio.run(
                churn(srv.url, plans, args.churn_rounds, srv.rss_mb))
            rec["server_alive"] = srv.proc.poll() is None
            err = srv.stderr()
            rec["server_tracebacks"] = err.count("Traceback")
            rec["server_warnings"] = err.count("Warning")
    rec["wall_s"] = round(time.time() - t_start, 1)
    rec["cpu_s_this_process"] = round(os.times().user - c_start.user
                                      + os.times().system - c_start.system, 1)
    rec["load_after"] = [round(x, 2) for x in os.getloadavg()]
    text = json.dumps(rec, indent=2)
    print(text)
    out = REPO / "bench" / "out"
    out.mkdir(exist_ok=True)
    name = "viewer_load.json" if args.points else "viewer_load_demo.json"
    write_text(out / name, text + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
