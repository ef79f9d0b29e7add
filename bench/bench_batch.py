"""Throughput of ``lunarviz batch`` with 1 and 2 worker processes, and Dask's own cost per task.

1. Throughput: a traverse of ``--sessions`` copies of the bundled demo session (assets/demo,
   907 x 680, the scene of ``lunarviz demo --scale 0.35``) on a LocalCluster of 1, then 2
   worker processes (one thread each, as ``lunarviz batch`` starts them). Each cluster first
   runs the traverse once to warm its workers (imports, first-call costs), then the timed run
   (``run_batch(..., scheduler=address, force=True)``): sessions per minute, the ratio 2 / 1
   workers (the peer is the 1-worker run, same machine, same minute), the median per-session
   reconstruct time (wall, and the CPU of its stages from report.json: on a shared machine the
   wall time says how busy the cores were, the CPU what a free core needs), and each worker's
   peak memory (``ru_maxrss`` read inside the worker).
2. Scheduler cost: 10,000 no-op tasks through ``client.map`` then the same ``as_completed``
   loop the runner uses (``with_results=True``), on the 2-worker cluster: seconds per task, all
   overheads included (submission, scheduling, the result's trip back); beside it
   ``client.gather`` of the same map and the plain loop (``fut.result()`` per task). From
   both, the time of 1e4 and 1e5 sessions on N workers,
   ``N_sessions * (t_session / N + t_task)`` (the scheduler is one process: its cost is
   serial), printed for N = 2, 8, 32, 128.

    .venv/bin/python bench/bench_batch.py [--sessions 8] [--tasks 10000]

Prints the machine, the load average before and after, and one JSON object (also written to
bench/out/batch.json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.run import machine  # noqa: E402
from lunarviz.batch.runner import WORKER_ENV, read_status, run_batch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "assets" / "demo"


def _noop(x):
    return x


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _traverse(root: Path, n: int) -> Path:
    for i in range(n):
        dst = root / f"st{i:03d}"
        shutil.copytree(DEMO, dst, ignore=shutil.ignore_patterns("output"))
    return root


def throughput(trav: Path, workers: int) -> dict:
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                      env=dict(WORKER_ENV), dashboard_address=None) as cluster, \
            Client(cluster, set_as_default=False) as client:
        start_s = time.perf_counter() - t0
        warm = run_batch(trav, scheduler=cluster.scheduler_address, force=True, progress=False)
        load0 = os.getloadavg()[0]
        res = run_batch(trav, scheduler=cluster.scheduler_address, force=True, progress=False)
        load1 = os.getloadavg()[0]
        peaks = client.run(_peak_rss_mb)
    walls = [e["wall_s"] for e in read_status(trav).values()]
    cpus = []  # process CPU of each session's stages (report.json): what a free core would take
    for rep in sorted(trav.glob("*/output/report.json")):
        cpus.append(sum(json.loads(rep.read_text())["timings_cpu_s"].values()))
    n = len(res.done)
    return {"workers": workers, "sessions": n, "failed": len(res.failed),
            "cluster_start_s": round(start_s, 2), "warm_run_s": round(warm.elapsed_s, 2),
            "run_s": round(res.elapsed_s, 2),
            "sessions_per_min": round(60 * n / res.elapsed_s, 2),
            "session_wall_s_median": round(statistics.median(walls), 3),
            "session_cpu_s_median": round(statistics.median(cpus), 3),
            "peak_rss_mb_per_worker": sorted(round(v, 1) for v in peaks.values()),
            "load_during": [round(load0, 2), round(load1, 2)]}


def scheduler_cost(workers: int, tasks: int) -> dict:
    from distributed import Client, LocalCluster, as_completed

    with LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                      dashboard_address=None) as cluster, \
            Client(cluster, set_as_default=False) as client:
        client.gather(client.map(_noop, range(100), pure=False))  # warm
        t0 = time.perf_counter()
        futs = client.map(_noop, range(tasks), pure=False)
        t_submit = time.perf_counter() - t0
        client.gather(futs)
        t_wait = time.perf_counter() - t0
        del futs
        t0 = time.perf_counter()
        futs = client.map(_noop, range(tasks), pure=False)
        for f, _ in as_completed(futs, loop=client.loop, with_results=True,
                                 raise_errors=False):  # as the runner loops
            f.release()
        t_loop = time.perf_counter() - t0
        del futs
        t0 = time.perf_counter()
        futs = client.map(_noop, range(tasks), pure=False)
        for f in as_completed(futs, loop=client.loop):  # the plain loop, for comparison
            f.result()
            f.release()
        t_plain = time.perf_counter() - t0
    return {"tasks": tasks, "workers": workers, "map_s": round(t_submit, 3),
            "map_gather_s": round(t_wait, 3), "map_as_completed_s": round(t_loop, 3),
            "as_completed_plain_result_s": round(t_plain, 3),
            "per_task_ms": round(1000 * t_loop / tasks, 4)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--tasks", type=int, default=10000)
    a = ap.parse_args()
    os.environ.setdefault("LUNARVIZ_PROGRESS", "0")
    info = machine()
    out: dict = {"machine": info, "load_before": os.getloadavg()}
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        trav = _traverse(Path(tmp) / "trav", a.sessions)
        out["throughput"] = [throughput(trav, w) for w in (1, 2)]
    one, two = out["throughput"]
    out["ratio_2_over_1"] = round(two["sessions_per_min"] / one["sessions_per_min"], 3)
    out["scheduler"] = scheduler_cost(2, a.tasks)
    t_task = out["scheduler"]["per_task_ms"] / 1000
    for key, t_sess in (("projection_h", one["session_wall_s_median"]),
                        ("projection_free_cores_h", one["session_cpu_s_median"])):
        out[key] = {str(n): {str(w): round(n * (t_sess / w + t_task) / 3600, 2)
                             for w in (2, 8, 32, 128)} for n in (10_000, 100_000)}
    out["projection_note"] = (
        "N * (t_session / workers + t_task); t_session (1 worker, median, 907 x 680) = "
        f"{one['session_wall_s_median']} s wall here (projection_h), "
        f"{one['session_cpu_s_median']} s CPU (projection_free_cores_h: one free core per "
        f"worker); t_task = {t_task * 1000:.3f} ms")
    out["load_after"] = os.getloadavg()
    text = json.dumps(out, indent=1)
    print(text)
    dest = REPO / "bench" / "out" / "batch.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
