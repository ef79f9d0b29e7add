"""Ground-plane fit beside its peers on the same clouds: lunarviz ``plane.fit_plane``, Open3D
``PointCloud.segment_plane`` (default early stop, and all 1000 iterations with probability=1)
and PCL's ``pcl_sac_segmentation_plane`` command-line tool (Debian ``pcl-tools``).

Run by :mod:`bench.run` (``python -m bench --parts plane``), one child process for the part.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PCL_TOOL = "pcl_sac_segmentation_plane"
TRUE_NORMAL = np.array([0.05, -0.72, -0.69]) / np.linalg.norm([0.05, -0.72, -0.69])
TRUE_OFFSET_MM = 1483.217  # camera (origin) ~1.48 m above the ground; not round, so PCL's
# 6-digit printout of d cannot match the truth by rounding luck


@dataclass(frozen=True)
class Cloud:
    """A synthetic ground cloud with an exactly known plane ``normal . p + offset_mm = 0``.

    Attributes:
        points_mm: (n, 3) points, mm (float64; the PCD file given to PCL holds them as float32).
        normal: (3,) true unit normal, toward the camera at the origin.
        offset_mm: true offset d.
        kind: (n,) uint8, 0 ground, 1 rut, 2 outlier.
    """

    points_mm: np.ndarray
    normal: np.ndarray
    offset_mm: float
    kind: np.ndarray


def make_cloud(n: int, seed: int = 0, noise_mm: float = 0.2, outliers: float = 0.3,
               rut: float = 0.15) -> Cloud:
    """Tilted ground 2.5 m x 2.5 m with one 150 mm wide rut (2-20 mm deep along its length),
    ``noise_mm`` Gaussian noise along the normal, and a fraction ``outliers`` of points spread
    uniformly within +-300 mm of the plane (mismatches, rocks)."""
    rng = np.random.default_rng(seed)
    nrm = TRUE_NORMAL
    e1 = np.cross(nrm, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nrm, e1)
    kind = rng.choice(3, size=n, p=[1 - outliers - rut, rut, outliers]).astype(np.uint8)
    uv = rng.uniform(-1250, 1250, (n, 2))
    r = kind == 1
    uv[r, 0] = rng.uniform(-75, 75, r.sum()) + 300.0
    g = kind == 0
    in_rut_strip = g & (np.abs(uv[:, 0] - 300.0) < 75)
    uv[in_rut_strip, 0] -= 200.0  # ground points leave the rut strip
    h = rng.normal(0, noise_mm, n)  # height above the true plane
    h[r] -= 2 + 18 * (uv[r, 1] + 1250) / 2500
    o = kind == 2
    h[o] = rng.uniform(-300, 300, o.sum())
    pts = -TRUE_OFFSET_MM * nrm + uv[:, :1] * e1 + uv[:, 1:] * e2 + h[:, None] * nrm
    return Cloud(pts, nrm.copy(), TRUE_OFFSET_MM, kind)


def plane_errors(normal, offset, cloud: Cloud, threshold_mm: float) -> dict:
    """Normal error (deg), offset error (mm, after orienting like the truth) and the number of
    cloud points within ``threshold_mm`` of the plane (recounted the same way for every tool)."""
    n = np.asarray(normal, dtype=np.float64)
    s = np.linalg.norm(n)
    n, d = n / s, float(offset) / s
    if n @ cloud.normal < 0:
        n, d = -n, -d
    err = np.degrees(np.arccos(np.clip(n @ cloud.normal, -1.0, 1.0)))
    inl = int((np.abs(cloud.points_mm @ n + d) < threshold_mm).sum())
    return {"normal_error_deg": float(err), "offset_error_mm": abs(d - cloud.offset_mm),
            "inliers": inl}


def _rss_kb(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def _reset_peak() -> bool:
    """Give freed heap back to the OS (glibc ``malloc_trim``), then reset this process's peak
    RSS (Linux: ``echo 5 > /proc/self/clear_refs``), so the next peak counts only new memory."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def timed(fn, repeat: int) -> dict:
    """Median wall and CPU (user+sys, all threads) seconds of ``repeat`` calls, and the largest
    peak RSS above the RSS before a call (MB; None where the peak cannot be reset)."""
    walls, cpus, extra = [], [], []
    out = None
    for _ in range(repeat):
        ok = _reset_peak()
        rss0 = _rss_kb("VmRSS")
        c0, t0 = os.times(), time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
        c1 = os.times()
        cpus.append(c1.user - c0.user + c1.system - c0.system)
        hwm = _rss_kb("VmHWM")
        if ok and rss0 is not None and hwm is not None:
            extra.append((hwm - rss0) / 1024)
    return {"time_s": float(np.median(walls)), "cpu_s": float(np.median(cpus)),
            "times_s": [round(t, 4) for t in walls],
            "extra_peak_mb": round(max(extra), 1) if extra else None, "result": out}


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def parse_pcl_output(text: str) -> dict:
    """Coefficients, inlier count and the tool's own timings from its console output:
    ``Loading f [done, X ms : N points]``, ``[done, X ms, plane has : N points]`` (RANSAC +
    refinement, timed by the tool itself), ``Model coefficients: [a b c d]`` (printed %g)."""
    text = _ANSI.sub("", text)
    out: dict = {}
    m = re.search(r"Loading .*?\[done, ([0-9.eE+-]+) ms", text)
    if m:
        out["load_ms"] = float(m.group(1))
    m = re.search(r"\[done, ([0-9.eE+-]+) ms, plane has : (\d+) points\]", text)
    if m:
        out["compute_ms"], out["inliers_own"] = float(m.group(1)), int(m.group(2))
    m = re.search(r"Model coefficients: \[([^\]]+)\]", text)
    if m:
        out["coefficients"] = [float(v) for v in m.group(1).split()]
    m = re.search(r"Saving .*?\[done, ([0-9.eE+-]+) ms", text)
    if m:
        out["save_ms"] = float(m.group(1))
    return out


def run_pcl(tool: str, pcd_in: Path, pcd_out: Path, threshold_mm: float,
            max_it: int = 1000) -> dict:
    """One run of the PCL tool as its own process: wall time (process start, PCD read, RANSAC,
    write), its CPU time and peak RSS (``os.wait4``), and what it printed."""
    cmd = [tool, str(pcd_in), str(pcd_out), "-thresh", repr(float(threshold_mm)),
           "-max_it", str(max_it)]
    with tempfile.TemporaryFile("w+") as log:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        log.seek(0)
        text = log.read()
    info = parse_pcl_output(text)
    info.update(wall_s=wall, cpu_s=ru.ru_utime + ru.ru_stime, peak_rss_mb=ru.ru_maxrss / 1024,
                returncode=p.returncode)
    if p.returncode != 0 or "coefficients" not in info:
        info["error"] = f"{tool} exited {p.returncode}: {text.strip().splitlines()[-1:]}"
    return info


def pcl_offset_from_inliers(pcd_out: Path, coeffs) -> tuple[float | None, np.ndarray | None]:
    """PCL's offset at full precision: its final refinement is least squares, a plane through
    the centroid of its inliers, so d = -n . centroid of the inlier PCD it wrote (the printed %g
    d has ~0.005 mm resolution at 1.5 m). Also returns the float64 least-squares normal of those
    inliers (a diagnostic: PCL's own refinement sums in single precision)."""
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(pcd_out))
    q = np.asarray(pc.points)
    if len(q) < 3:
        return None, None
    n = np.asarray(coeffs[:3], dtype=np.float64)
    c = q.mean(axis=0)
    refit = np.linalg.svd(q - c, full_matrices=False)[2][-1]
    return float(-(c @ n)), refit


def plane_part(sizes=(100_000, 1_000_000), repeat: int = 5, threshold_mm: float = 1.0,
               seed: int = 0, pcl_tool: str = PCL_TOOL) -> dict:
    """All plane rows for every cloud size. Returns {"rows": [...], "notes": [...], ...}."""
    import open3d as o3d

    from lunarviz.ground.plane import fit_plane

    tool = shutil.which(pcl_tool)
    notes = []
    if tool is None:
        notes.append(f"{pcl_tool} not found (Debian package pcl-tools; "
                     "`bash scripts/setup.sh --bench` installs it): PCL rows skipped")
    rows: list[dict] = []
    tmp = Path(tempfile.mkdtemp(prefix="peers_plane_"))
    try:
        startup = None
        if tool is not None:  # process start + tiny read/write: the fixed cost of each call
            tiny = tmp / "tiny.pcd"
            c10 = make_cloud(10, seed=seed)
            o3d.io.write_point_cloud(str(tiny), o3d.geometry.PointCloud(
                o3d.utility.Vector3dVector(c10.points_mm)), write_ascii=False)
            runs = [run_pcl(tool, tiny, tmp / "tiny_out.pcd", threshold_mm)
                    for _ in range(max(repeat, 3))]
            startup = float(np.median([r["wall_s"] for r in runs]))
        fit_plane(make_cloud(5000, seed=seed).points_mm, threshold_mm=threshold_mm, rng=0)
        for n in sizes:
            cloud = make_cloud(n, seed=seed)
            base = {"points": n}
            truth = plane_errors(cloud.normal, cloud.offset_mm, cloud, threshold_mm)
            rows.append({**base, "method": "truth (exact plane)", **truth, "time_s": None})

            r = timed(lambda c=cloud: fit_plane(c.points_mm, threshold_mm=threshold_mm, rng=0),
                      repeat)
            pl = r.pop("result")
            rows.append({**base, "method": "lunarviz fit_plane", **r,
                         **plane_errors(pl.normal, pl.offset_mm, cloud, threshold_mm),
                         "inliers_own": pl.n_inliers})
            t_ours = r["time_s"]

            t = time.perf_counter()
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points_mm))
            conv = time.perf_counter() - t
            for label, prob in (("Open3D segment_plane, early stop (default p)", None),
                                ("Open3D segment_plane, 1000 it. (p=1)", 1.0)):
                kw = {} if prob is None else {"probability": prob}
                o3d.utility.random.seed(0)
                r = timed(lambda kw=kw, pc=pc: pc.segment_plane(
                    distance_threshold=threshold_mm, ransac_n=3, num_iterations=1000, **kw),
                    repeat)
                model, inl = r.pop("result")
                rows.append({**base, "method": label, **r,
                             **plane_errors(model[:3], model[3], cloud, threshold_mm),
                             "inliers_own": len(inl), "numpy_to_open3d_s": round(conv, 4)})
            if tool is not None:
                pcd = tmp / f"cloud_{n}.pcd"
                o3d.io.write_point_cloud(str(pcd), pc, write_ascii=False)
                runs = [run_pcl(tool, pcd, tmp / f"out_{n}.pcd", threshold_mm)
                        for _ in range(repeat)]
                bad = [r for r in runs if "error" in r]
                if bad:
                    notes.append(f"PCL at {n} points: {bad[0]['error']}")
                    continue
                last = runs[-1]
                c = last["coefficients"]
                d_full, refit = pcl_offset_from_inliers(tmp / f"out_{n}.pcd", c)
                if refit is not None:
                    e64 = plane_errors(refit, 0.0, cloud, threshold_mm)["normal_error_deg"]
                    notes.append(f"PCL at {n:,} points: a float64 least-squares refit of the "
                                 f"{last['inliers_own']:,} inliers it wrote has a normal error "
                                 f"of {e64:.5f} deg (its own: see the table)")
                err = plane_errors(c[:3], c[3] if d_full is None else d_full, cloud,
                                   threshold_mm)
                err_printed = plane_errors(c[:3], c[3], cloud, threshold_mm)
                common = {**base, **err, "inliers_own": last["inliers_own"],
                          "coefficients_printed": c,
                          "offset_error_printed_mm": err_printed["offset_error_mm"],
                          "peak_rss_mb": round(max(r["peak_rss_mb"] for r in runs), 1)}
                rows.append({**common, "method": "PCL sac_segmentation_plane (own timer)",
                             "time_s": float(np.median([r["compute_ms"] for r in runs])) / 1e3,
                             "cpu_s": None, "times_s": [r["compute_ms"] / 1e3 for r in runs]})
                rows.append({**common, "method": "PCL process (start+read+fit+write)",
                             "time_s": float(np.median([r["wall_s"] for r in runs])),
                             "cpu_s": float(np.median([r["cpu_s"] for r in runs])),
                             "times_s": [round(r["wall_s"], 4) for r in runs],
                             "load_ms": float(np.median([r["load_ms"] for r in runs])),
                             "save_ms": float(np.median([r["save_ms"] for r in runs])),
                             "startup_10pt_s": startup})
            for row in rows:
                if row["points"] == n and row.get("time_s"):
                    row["ratio_to_lunarviz"] = row["time_s"] / t_ours
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"rows": rows, "notes": notes, "threshold_mm": threshold_mm, "repeat": repeat,
            "pcl_tool": tool, "pcl_startup_10pt_s": startup,
            "cloud": "tilted ground 2.5 x 2.5 m at 1.48 m, one rut 150 mm wide 2-20 mm deep "
                     "(15 % of points), 0.2 mm noise, 30 % outliers within +-300 mm, seed "
                     f"{seed}"}
