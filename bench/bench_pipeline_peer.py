"""End-to-end time of ``lunarviz reconstruct`` against the plain pipeline a user would write.

The peer (issue 11): ``cv2.stereoRectify`` + ``initUndistortRectifyMap`` + ``remap``, full-frame
``StereoSGBM`` 3-way (block 5, P1 = 8 b^2, P2 = 32 b^2, the search range a user who knows the
scene picks: 0 to the largest true disparity + 10 %, rounded up to 16), ``reprojectImageTo3D``,
Open3D ``segment_plane`` (2 mm, 3 points, 1000 iterations) on every valid point, and the
distance below that plane. lunarviz runs its whole pipeline (usable surface, coarse pass over
the whole frame, rut finding, fine dense pass with refinement on the ruts, triangulation,
plane, soil, verdict) and writes its outputs into a temporary copy of the session; its
``write`` stage is timed apart (report.json's stage times), so lunarviz's time is given
without it (the figure compared since issue 11) and with it (end to end).

The ratio is lunarviz's time as a multiple of the peer's (``lunarviz / peer``: 0.3 means
lunarviz takes 0.3 of the plain pipeline's time). The two alternate in ONE process
(``--repeat`` pairs, peer first then lunarviz, then swapped), so both see the same machine
load; the ratio of the medians is the figure to compare (absolute times move 2-3x between
machines). Each run's process CPU time (all threads, ``time.process_time``) is recorded beside
its wall time: on a shared, loaded machine the CPU ratio is the steadier one. Prints the
machine and one JSON object with every run's stage times.

    .venv/bin/python bench/bench_pipeline_peer.py SESSION [--repeat 3]

SESSION is a demo session (``lunarviz demo OUT --horizon`` for sky in view) or any session
with a calibration file.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.run import machine  # noqa: E402
from lunarviz.reconstruct import ReconstructConfig, reconstruct  # noqa: E402
from lunarviz.calibration.rig import load_rig  # noqa: E402
from lunarviz.session import open_session  # noqa: E402


def _true_max_disparity(session, rig) -> int | None:
    """Largest disparity of the scene from the demo's truth (None without it)."""
    p = Path(session.root) / "ground_truth" / "points_mm.npy"
    if not p.is_file():
        return None
    P = np.load(p).reshape(-1, 3)
    P = P[np.isfinite(P).all(axis=1)]
    z = P[:, 2]
    z = z[z > 0]
    f = float(rig.K1[0, 0])
    return int(math.ceil(f * rig.baseline_mm / float(z.min())))


def plain_pipeline(session, ndisp: int) -> dict:
    """The peer: returns its stage times (s) and what it measured."""
    t: dict[str, float] = {}
    c_start = time.process_time()
    t0 = time.perf_counter()
    left = cv2.imread(str(session.left), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(session.right), cv2.IMREAD_GRAYSCALE)
    rig = load_rig(session.calibration)
    t["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    size = tuple(rig.image_size)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(rig.K1, rig.D1, rig.K2, rig.D2, size, rig.R,
                                                rig.T.reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    m1 = cv2.initUndistortRectifyMap(rig.K1, rig.D1, R1, P1, size, cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(rig.K2, rig.D2, R2, P2, size, cv2.CV_32FC1)
    rl = cv2.remap(left, *m1, cv2.INTER_LINEAR)
    rr = cv2.remap(right, *m2, cv2.INTER_LINEAR)
    t["rectify"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bs = 5
    sgbm = cv2.StereoSGBM_create(0, ndisp, bs, P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(rl, rr).astype(np.float32) / 16.0
    t["sgbm"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    xyz = cv2.reprojectImageTo3D(disp, Q)
    ok = disp > 0
    pts = xyz[ok].astype(np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    t["reproject"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    model, inl = pc.segment_plane(distance_threshold=2.0, ransac_n=3, num_iterations=1000)
    a, b, c, d = model
    depth = -(pts @ np.array([a, b, c]) + d) / math.sqrt(a * a + b * b + c * c)
    t["segment_plane"] = time.perf_counter() - t0
    cpu = time.process_time() - c_start
    return {"timings_s": {k: round(v, 3) for k, v in t.items()},
            "total_s": round(sum(t.values()), 3), "cpu_s": round(cpu, 3),
            "points": int(len(pts)),
            "inliers": int(len(inl)), "depth_p95_mm": float(np.percentile(np.abs(depth), 95))}


def session_copy(session, into: Path) -> Path:
    """A copy of the session's inputs (images, calibration, session.toml) in ``into``, so
    the write stage writes there and not into the user's output/."""
    into.mkdir(parents=True, exist_ok=True)
    root = Path(session.root)
    for p in root.iterdir():
        if p.is_file():
            shutil.copy2(p, into / p.name)
    return into


def lunarviz_run(session_dir: Path) -> dict:
    """lunarviz end to end (write included, into ``session_dir``): wall and CPU seconds with
    and without its write stage."""
    c0 = time.process_time()
    t0 = time.perf_counter()
    rec = reconstruct(session_dir, ReconstructConfig(), write=True, force=True)
    total = time.perf_counter() - t0
    cpu = time.process_time() - c0
    r = rec.report
    w = float(r["timings_s"].get("write", 0.0))
    wc = float(r.get("timings_cpu_s", {}).get("write", 0.0))
    return {"timings_s": r["timings_s"], "timings_cpu_s": r.get("timings_cpu_s"),
            "total_s": round(total - w, 3), "cpu_s": round(cpu - wc, 3),
            "total_with_write_s": round(total, 3), "cpu_with_write_s": round(cpu, 3),
            "rut_stage_s": r["rut"].get("timings_s"), "points": len(rec),
            "n_tracks": r["rut"].get("n_tracks"), "verdict": r.get("verdict")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session")
    ap.add_argument("--repeat", type=int, default=3, help="pairs of runs (default 3)")
    ap.add_argument("--ndisp", type=int, default=None,
                    help="the peer's numDisparities (default: from the demo's truth)")
    args = ap.parse_args(argv)
    session = open_session(args.session)
    rig = load_rig(session.calibration)
    ndisp = args.ndisp
    if ndisp is None:
        dmax = _true_max_disparity(session, rig)
        ndisp = 16 * math.ceil(1.1 * dmax / 16) if dmax else 256
    cv2.setNumThreads(cv2.getNumThreads())
    runs = {"peer": [], "lunarviz": []}
    with tempfile.TemporaryDirectory(prefix="lunarviz-peer-") as tmp:
        copy = session_copy(session, Path(tmp) / "session")
        for i in range(args.repeat):
            order = ("peer", "lunarviz") if i % 2 == 0 else ("lunarviz", "peer")
            for who in order:
                r = plain_pipeline(session, ndisp) if who == "peer" else lunarviz_run(copy)
                runs[who].append(r)
                sys.stderr.write(f"{who}: {r['total_s']:.2f} s, {r['cpu_s']:.2f} s CPU\n")

    def med(who, key):
        return float(np.median([r[key] for r in runs[who]]))

    lv = {k: med("lunarviz", k) for k in ("total_s", "cpu_s", "total_with_write_s",
                                          "cpu_with_write_s")}
    peer = {k: med("peer", k) for k in ("total_s", "cpu_s")}
    # paired: each lunarviz run against the peer run next to it (same load)
    pairs = [round(a["total_s"] / b["total_s"], 3)
             for a, b in zip(runs["lunarviz"], runs["peer"], strict=True)]
    out = {"machine": machine(), "session": str(session.root),
           "image_size": list(rig.image_size), "peer_ndisp": ndisp,
           "ratio_definition": "lunarviz time / plain pipeline time (lower: lunarviz faster)",
           "median_total_s": {"peer": peer["total_s"], "lunarviz": lv["total_s"]},
           "median_cpu_s": {"peer": peer["cpu_s"], "lunarviz": lv["cpu_s"]},
           "median_lunarviz_with_write_s": {"wall": lv["total_with_write_s"],
                                            "cpu": lv["cpu_with_write_s"]},
           "ratio_lunarviz_over_peer": round(lv["total_s"] / peer["total_s"], 3),
           "ratio_lunarviz_over_peer_cpu": round(lv["cpu_s"] / peer["cpu_s"], 3),
           "ratio_end_to_end_with_write": round(lv["total_with_write_s"] / peer["total_s"], 3),
           "ratio_end_to_end_with_write_cpu": round(lv["cpu_with_write_s"] / peer["cpu_s"], 3),
           "paired_ratios": pairs,
           "runs": runs}
    sys.stdout.write(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
