"""Benchmarks against peers, side by side in one run; prints one table per part.

    .venv/bin/python -m bench              # = --quick: everything below, demo at --scale 0.5
    .venv/bin/python -m bench --full       # reconstruction at full scale
    .venv/bin/python bench/run.py --parts plane --plane-sizes 100000,1000000

How long a run takes (--quick minutes, --full much longer: the baseline's exhaustive
matching at full scale): docs/measured.md, "Figures moved out of the code".

Parts (``--parts``, comma-separated; default all):

1. ``plane``: ground-plane fit on the same synthetic clouds (exact plane, rut, 0.2 mm noise,
   30 % outliers; 100k and 1M points): lunarviz ``fit_plane``, Open3D ``segment_plane`` (its
   default early stop, and 1000 iterations with probability=1), PCL's
   ``pcl_sac_segmentation_plane`` (Debian pcl-tools; skipped with a note when absent). Same
   distance threshold for all. PCL runs as a process that reads a PCD file: its own printed
   RANSAC timer and the whole process are both shown, with the start-up cost measured on a
   10-point cloud.
2. ``reconstruct``: a rendered demo session (exact ground truth), lunarviz dense / plain SGBM /
   sparse vs the plain full-image SIFT + exhaustive brute-force matching baseline of
   bench/bench_reconstruct.py. ``--quick`` (the default) renders at ``--scale 0.5``
   (1296 x 972), where the baseline's exhaustive matching is short; ``--full`` renders at
   scale 1 (2592 x 1944), where it takes most of the run. No subsampling either way.
3. ``viewer``: server-side pick latency at 1M points (bench/bench_viewer.py).

Every measured item runs in its own child process (``python -m bench.run --task ...``) so that
peak memories (``ru_maxrss`` from ``os.wait4``) do not mix; a child that only imports the
libraries gives the floor every peak includes. Wall and CPU (user+sys, all threads) times are
both reported: the 2 cores may be shared. Writes bench/out/peers.json and bench/out/peers.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as bench/run.py: make the bench package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REPO = Path(__file__).resolve().parents[1]
PARTS = ("plane", "reconstruct", "viewer")
REC_METHODS = ("dense", "sgbm_plain", "sparse", "sift_bf")
REC_LABELS = {
    "dense": "lunarviz dense (SGBM + slanted refinement)",
    "sgbm_plain": "lunarviz plain SGBM (no refinement)",
    "sparse": "lunarviz sparse (features)",
    "sift_bf": "baseline: full-image SIFT + brute-force kNN + ratio 0.8",
}


# --------------------------------------------------------------------------- child tasks


def _task(name: str, a: dict) -> dict:
    """The work of one child process (imports inside: only what the task needs)."""
    if name == "imports":
        import cv2  # noqa: F401
        import numpy  # noqa: F401
        import open3d  # noqa: F401
        import scipy.spatial  # noqa: F401

        import lunarviz.ground.plane  # noqa: F401
        import lunarviz.reconstruct  # noqa: F401

        return {}
    if name == "plane":
        from bench.peers_plane import plane_part

        return plane_part(sizes=a["sizes"], repeat=a["repeat"], threshold_mm=a["threshold_mm"],
                          seed=a["seed"], pcl_tool=a["pcl_tool"])
    if name == "render":
        from lunarviz.scenes.demo import make_demo

        make_demo(Path(a["root"]), seed=a["seed"], scale=a["scale"])
        return {"root": a["root"]}
    if name == "rec":
        from bench.bench_reconstruct import baseline_sift, lunarviz_configs, run_lunarviz

        root = Path(a["root"])
        if a["method"] == "sift_bf":
            return baseline_sift(root)
        return run_lunarviz(root, lunarviz_configs()[a["method"]])
    if name == "viewer":
        from bench.bench_viewer import bench_pick

        return bench_pick(a["points"], a["rays"])
    raise ValueError(f"unknown task {name!r}")


def _child_main(name: str, args_json: str, out: Path) -> int:
    import resource

    c0, t0 = os.times(), time.perf_counter()
    res = _task(name, json.loads(args_json))
    c1 = os.times()
    res = {"result": res, "task_wall_s": time.perf_counter() - t0,
           "task_cpu_s": c1.user - c0.user + c1.system - c0.system,
           "self_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    out.write_text(json.dumps(res, default=_jsonable))  # a temp file the parent reads
    return 0


def _jsonable(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def run_task(name: str, args: dict, logs: dict) -> dict:
    """Run one task in a child process; its result, peak RSS (MB, the child and anything it
    waited for), CPU seconds, wall seconds and the load average before/after."""
    fd, tmp = tempfile.mkstemp(prefix=f"bench_{name}_", suffix=".json")
    os.close(fd)
    cmd = [sys.executable, "-m", "bench.run", "--task", name, "--task-args", json.dumps(args),
           "--task-out", tmp]
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryFile("w+") as log:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        log.seek(0)
        text = log.read()
    label = f"{name} {args.get('method', '')}".strip()
    logs[label] = text
    out = {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss_mb": ru.ru_maxrss / 1024,
           "load_before": round(load0, 2), "load_after": round(os.getloadavg()[0], 2)}
    try:
        out.update(json.loads(Path(tmp).read_text()))
    except (OSError, ValueError):
        tail = text.strip().splitlines()[-1:] or ["(no output)"]
        out["error"] = f"task {label} exited {p.returncode}: {tail[0]}"
    finally:
        Path(tmp).unlink(missing_ok=True)
    return out


# --------------------------------------------------------------------------- machine


def machine() -> dict:
    """CPU, cores, RAM, OS, Python, library versions, load average."""
    info: dict = {"platform": platform.platform(), "python": platform.python_version(),
                  "cores": os.cpu_count()}
    try:
        info["cores_usable"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["ram_gb"] = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    try:
        for line in Path("/etc/os-release").read_text().splitlines():
            if line.startswith("PRETTY_NAME="):
                info["os"] = line.split("=", 1)[1].strip('"')
    except OSError:
        pass
    from importlib.metadata import PackageNotFoundError, version

    libs = {}
    for dist in ("lunarviz", "numpy", "scipy", "open3d", "opencv-contrib-python-headless",
                 "viser"):
        try:
            libs[dist] = version(dist)
        except PackageNotFoundError:
            libs[dist] = None
    try:
        q = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "pcl-tools"],
                           capture_output=True, text=True, timeout=10)
        libs["pcl-tools"] = q.stdout.strip() if q.returncode == 0 and q.stdout else None
    except (OSError, subprocess.SubprocessError):
        libs["pcl-tools"] = None
    info["libraries"] = libs
    try:  # which code was measured: the commit, and files changed since (a shared work tree)
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "lunarviz"], cwd=REPO, capture_output=True, text=True,
                               timeout=10).stdout.split("\n")
        info["git"] = {"head": head, "modified": [d[3:] for d in dirty if d.strip()]}
    except (OSError, subprocess.SubprocessError):
        pass
    info["load_average"] = [round(v, 2) for v in os.getloadavg()]
    info["date_utc"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    return info


# --------------------------------------------------------------------------- tables


def _f(v, fmt="{:.3g}", none="—"):
    if v is None:
        return none
    if isinstance(v, str):
        return v
    return fmt.format(v)


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]

    def line(cells):
        return "| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(cells)) + " |"

    return [line(head), "|" + "|".join("-" * (x + 2) for x in w) + "|", *map(line, rows)]


def format_machine(m: dict) -> list[str]:
    libs = ", ".join(f"{k} {v}" for k, v in m["libraries"].items() if v)
    return [
        f"Machine: {m.get('cpu', platform.machine())}, {m.get('cores')} cores "
        f"({m.get('cores_usable', '?')} usable), {m.get('ram_gb', '?')} GB RAM, "
        f"{m.get('os', '')} ({m['platform']}), Python {m['python']}",
        f"Libraries: {libs}",
        f"Load average at start (1/5/15 min): {' / '.join(map(str, m['load_average']))}; "
        f"{m['date_utc']}",
    ] + ([f"Code: commit {m['git']['head']}"
          + (f", uncommitted changes in {', '.join(m['git']['modified'])}"
             if m["git"]["modified"] else "")] if m.get("git", {}).get("head") else [])


def format_plane(part: dict) -> list[str]:
    if "error" in part:
        return ["## 1. Ground-plane fit", "", f"FAILED: {part['error']}"]
    r = part["result"]
    rows = []
    for x in r["rows"]:
        proc = x["method"].startswith("PCL")
        mem = x.get("peak_rss_mb") if proc else x.get("extra_peak_mb")
        rows.append([f"{x['points']:,}", x["method"], _f(x.get("time_s"), "{:.4f}"),
                     _f(x.get("cpu_s"), "{:.3f}"),
                     _f(x.get("ratio_to_lunarviz"), "{:.2f}"),
                     _f(x["normal_error_deg"], "{:.5f}"), _f(x["offset_error_mm"], "{:.5f}"),
                     f"{x['inliers']:,}",
                     _f(mem, "{:.0f}") + (" (process)" if proc and mem is not None else "")])
    out = ["## 1. Ground-plane fit (same clouds, same threshold)", "",
           *_table(["points", "method", f"time s (median of {r['repeat']})", "CPU s",
                    "x lunarviz", "normal err deg", "offset err mm", "inliers", "memory MB"],
                   rows), ""]
    notes = [f"Cloud: {r['cloud']}. Distance threshold {r['threshold_mm']} mm for every tool; "
             "inliers = cloud points within it of the returned plane, recounted the same way "
             "for all; 'truth' = the exact plane.",
             "lunarviz: RANSAC of up to 1000 hypotheses scored on a 4096-point subsample, "
             "adaptive stop at 0.9999 confidence, 3 least-squares passes (200k-point subset). "
             "Open3D: segment_plane(num_iterations=1000), on a PointCloud built once "
             "(numpy->Open3D conversion excluded, shown in peers.json). Memory: the peak RSS "
             "rise during the call (in-process rows), the whole process's peak (PCL).",
             ]
    pcl = [x for x in r["rows"] if x["method"].startswith("PCL process")]
    if r.get("pcl_startup_10pt_s") is not None:
        per = "; ".join(f"{x['points']:,} pts: read {x['load_ms']:.0f} ms, write inliers "
                        f"{x['save_ms']:.0f} ms" for x in pcl)
        notes.append(
            f"PCL: `{Path(r['pcl_tool']).name} in.pcd out.pcd -thresh {r['threshold_mm']} "
            "-max_it 1000` (its RANSAC also stops early, at PCL's default 0.99 probability, "
            "not settable from the CLI; then refineModel). '(own timer)' = the RANSAC + "
            "refinement time the tool prints itself: the fair ratio. 'process' = wall time of "
            "the whole run, including the process start-up measured at "
            f"{r['pcl_startup_10pt_s']:.3f} s on a 10-point cloud, PCD reading and writing "
            f"({per}). Offset from its printed normal and the centroid of the inliers it "
            "wrote (the printed d has 6 digits).")
    notes += r["notes"]
    return out + [f"- {n}" for n in notes] + [
        f"- Part wall {part['wall_s']:.1f} s, peak RSS {part['peak_rss_mb']:.0f} MB, load "
        f"{part['load_before']} -> {part['load_after']}"]


def format_reconstruct(rec: dict) -> list[str]:
    head = ["method", "time s", "CPU s", "points", "rut-floor points",
            "median |depth err| mm", "p95 mm", "peak RSS MB", "load"]
    rows = []
    for m in REC_METHODS:
        x = rec["methods"].get(m)
        if x is None:
            continue
        if "error" in x or "error" in x.get("result", {}):
            rows.append([REC_LABELS[m], "FAILED", x.get("error") or x["result"]["error"],
                         *[""] * 6])
            continue
        r = x["result"]
        acc = r.get("accuracy") or r.get("accuracy_true_plane")
        t = r.get("wall_s", r.get("total_s"))
        rows.append([REC_LABELS[m], _f(t, "{:.2f}"), _f(x["task_cpu_s"], "{:.1f}"),
                     f"{r.get('points', r.get('matches', 0)):,}", f"{acc['n_floor']:,}",
                     _f(acc["median_abs_mm"], "{:.3f}"), _f(acc["p95_abs_mm"], "{:.2f}"),
                     _f(x["peak_rss_mb"], "{:.0f}"),
                     f"{x['load_before']}->{x['load_after']}"])
    s = rec["session"]
    base = rec["methods"].get("sift_bf", {}).get("result", {})
    notes = [
        f"Session: demo seed {rec['seed']} rendered at --scale {rec['scale']} "
        f"({s.get('size', '?')}), exact ground truth; rut-floor points of the 14 segments. "
        f"Mode: {rec['mode']}.",
        "Timed: lunarviz = `reconstruct(session, write=False)` wall (image reading, rectification, "
        "matching, triangulation, plane, depth, soil), CPU = the child's CPU during that call. "
        "Baseline = SIFT detection on both full images + exhaustive BFMatcher kNN (k=2, no "
        "subsampling) + ratio test + triangulation (image reading excluded); its depths use the "
        "TRUE plane (favours the baseline).",
    ]
    if base.get("keypoints"):
        notes.append(f"Baseline: {base['keypoints'][0]:,} / {base['keypoints'][1]:,} keypoints, "
                     f"{base['matches']:,} matches; detect {base['detect_s']} s, match "
                     f"{base['match_s']} s.")
    notes.append("Peak RSS: the child process (one per method) including the imports floor "
                 f"({rec.get('imports_peak_mb', 0):.0f} MB for numpy+cv2+open3d+lunarviz).")
    return ["## 2. Reconstruction vs the plain SIFT baseline", "", *_table(head, rows), "",
            *[f"- {n}" for n in notes]]


def format_viewer(part: dict) -> list[str]:
    if "error" in part:
        return ["## 3. Viewer pick latency", "", f"FAILED: {part['error']}"]
    r = part["result"]
    return ["## 3. Viewer pick latency", "",
            *_table(["points", "rays", "median ms", "p95 ms", "max ms", "target", "peak RSS MB"],
                    [[f"{r['points']:,}", str(r["rays"]), f"{r['median_ms']:.2f}",
                      f"{r['p95_ms']:.2f}", f"{r['max_ms']:.2f}", "<= 20 ms",
                      f"{part['peak_rss_mb']:.0f}"]]), "",
            f"- Server-side RayPicker.pick on a synthetic {r['points']:,}-point rut (KD-tree "
            "built once), "
            "6 px tolerance, rays toward random points; "
            f"load {part['load_before']} -> {part['load_after']}."]


def format_memory(res: dict) -> list[str]:
    rows = []
    if "imports" in res:
        rows.append(["imports only (floor)", f"{res['imports']['peak_rss_mb']:.0f}"])
    if "plane" in res and "peak_rss_mb" in res["plane"]:
        rows.append(["plane (all sizes, all tools; PCL processes included)",
                     f"{res['plane']['peak_rss_mb']:.0f}"])
    for m, x in res.get("reconstruct", {}).get("methods", {}).items():
        rows.append([f"reconstruct: {REC_LABELS[m]}", f"{x['peak_rss_mb']:.0f}"])
    if "viewer" in res and "peak_rss_mb" in res["viewer"]:
        n = res["viewer"].get("result", {}).get("points", 0)
        rows.append([f"viewer pick ({n:,} points)", f"{res['viewer']['peak_rss_mb']:.0f}"])
    return ["## 4. Peak memory (ru_maxrss of one child process each)", "",
            *_table(["part", "peak RSS MB"], rows)]


def render_report(res: dict) -> str:
    lines = ["# lunarviz against peers", "", *format_machine(res["machine"]), ""]
    if "plane" in res:
        lines += [*format_plane(res["plane"]), ""]
    if "reconstruct" in res:
        lines += [*format_reconstruct(res["reconstruct"]), ""]
    if "viewer" in res:
        lines += [*format_viewer(res["viewer"]), ""]
    lines += format_memory(res)
    lines.append(f"\nTotal wall {res['total_wall_s']:.0f} s; load average at the end "
                 f"{' / '.join(map(str, res['load_end']))}. Command: {res['command']}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench",
                                 description="lunarviz benchmarks against peers, one run.")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true",
                      help="default: reconstruction on a scale-0.5 demo (about 2-3 min in all)")
    mode.add_argument("--full", action="store_true",
                      help="reconstruction at full scale 2592x1944 (5-25 min: the baseline)")
    ap.add_argument("--parts", default=",".join(PARTS), help="comma-separated: " + ",".join(PARTS))
    ap.add_argument("--plane-sizes", default="100000,1000000")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per plane tool (median)")
    ap.add_argument("--threshold", type=float, default=1.0, help="plane distance threshold, mm")
    ap.add_argument("--pcl-tool", default="pcl_sac_segmentation_plane")
    ap.add_argument("--scale", type=float, default=None, help="override the demo scale")
    ap.add_argument("--seed", type=int, default=11, help="demo session seed")
    ap.add_argument("--session", type=Path, default=None, help="reuse a rendered demo session")
    ap.add_argument("--methods", default=",".join(REC_METHODS))
    ap.add_argument("--viewer-points", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out")
    ap.add_argument("--task", help=argparse.SUPPRESS)
    ap.add_argument("--task-args", help=argparse.SUPPRESS)
    ap.add_argument("--task-out", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.task:
        return _child_main(a.task, a.task_args, a.task_out)

    from lunarviz.atomic import write_text

    parts = [p.strip() for p in a.parts.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        ap.error(f"unknown part(s) {bad}; choose from {', '.join(PARTS)}")
    scale = a.scale if a.scale is not None else (1.0 if a.full else 0.5)
    t_start = time.perf_counter()
    cmd = "python -m bench " + " ".join(sys.argv[1:] if argv is None else argv)
    res: dict = {"machine": machine(), "command": cmd.strip()}
    logs: dict = {}
    print("\n".join(format_machine(res["machine"])), file=sys.stderr)
    res["imports"] = run_task("imports", {}, logs)
    if "plane" in parts:
        print("plane: fitting ...", file=sys.stderr)
        sizes = [int(s) for s in a.plane_sizes.split(",") if s.strip()]
        res["plane"] = run_task("plane", {"sizes": sizes, "repeat": a.repeat,
                                          "threshold_mm": a.threshold, "seed": 0,
                                          "pcl_tool": a.pcl_tool}, logs)
        for n in res["plane"].get("result", {}).get("notes", []):
            print(n, file=sys.stderr)
    if "reconstruct" in parts:
        rec: dict = {"scale": scale, "seed": a.seed, "methods": {},
                     "mode": "full (scale 1)" if scale == 1.0 else
                     f"quick (scale {scale}; --full for 2592x1944)",
                     "imports_peak_mb": res["imports"].get("peak_rss_mb", 0)}
        tmpdir = None
        root = a.session
        if root is None:
            tmpdir = tempfile.mkdtemp(prefix="bench_peers_")
            root = Path(tmpdir) / "session"
            print(f"reconstruct: rendering the demo at scale {scale} ...", file=sys.stderr)
            r = run_task("render", {"root": str(root), "scale": scale, "seed": a.seed}, logs)
            rec["render"] = r
        rec["session"] = {"path": str(root)}
        try:
            import cv2

            img = cv2.imread(str(root / "left.png"), cv2.IMREAD_UNCHANGED)
            if img is not None:
                rec["session"]["size"] = f"{img.shape[1]}x{img.shape[0]}"
        except ImportError:
            pass
        for m in [m.strip() for m in a.methods.split(",") if m.strip()]:
            if m not in REC_METHODS:
                ap.error(f"unknown method {m!r}; choose from {', '.join(REC_METHODS)}")
            print(f"reconstruct: {m} ...", file=sys.stderr)
            rec["methods"][m] = run_task("rec", {"root": str(root), "method": m}, logs)
        if tmpdir is not None:
            import shutil

            shutil.rmtree(tmpdir, ignore_errors=True)
        res["reconstruct"] = rec
    if "viewer" in parts:
        print("viewer: picking ...", file=sys.stderr)
        res["viewer"] = run_task("viewer", {"points": a.viewer_points, "rays": 300}, logs)
    res["total_wall_s"] = time.perf_counter() - t_start
    res["load_end"] = [round(v, 2) for v in os.getloadavg()]
    report = render_report(res)
    print(report)
    a.out.mkdir(parents=True, exist_ok=True)
    res["logs"] = logs
    write_text(a.out / "peers.json", json.dumps(res, indent=2, default=_jsonable) + "\n")
    write_text(a.out / "peers.md", report)
    print(f"wrote {a.out / 'peers.md'} and {a.out / 'peers.json'}", file=sys.stderr)
    failed = [k for k in ("plane", "viewer") if "error" in res.get(k, {})]
    failed += [m for m, x in res.get("reconstruct", {}).get("methods", {}).items()
               if "error" in x or "error" in x.get("result", {})]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
