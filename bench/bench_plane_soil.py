"""Benchmark: plane fit + depth + state + hardness for 1M points, beside Open3D's segment_plane.

    .venv/bin/python bench/bench_plane_soil.py [--points 1000000] [--repeat 3]

The cloud is a tilted ground 2.1 m from the camera (0.3 mm noise) with 30 % of the points in
two 150 mm wide ruts whose depths span 2-20 mm along their length (every state and both
overlap bands, so the overlap rule runs on about 3 % of the points). Open3D's
``segment_plane`` (1000 iterations, same threshold) runs alone on the same cloud in the same
process; the target is the whole lunarviz chain faster than
that one call. Open3D stops early by default once its confidence bound is met, so "1000
iterations" needs ``probability=1``; the early-stopping call is timed too. Best of
``--repeat`` runs each.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np


def make_cloud(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    normal = np.array([0.05, -0.72, -0.69])
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-1250, 1250, (n, 2))
    in_rut = rng.random(n) < 0.3
    # rut points lie in two 150 mm wide ruts 0.8 m apart (the dense cloud of a rut scene)
    uv[in_rut, 0] = rng.uniform(-75, 75, in_rut.sum()) + np.where(
        rng.random(in_rut.sum()) < 0.5, -400.0, 400.0
    )
    ground = ~in_rut
    far = np.abs(np.abs(uv[ground, 0]) - 400) < 75
    uv[np.flatnonzero(ground)[far], 0] += np.where(
        uv[np.flatnonzero(ground)[far], 0] > 0, 150, -150
    )
    depth = np.where(in_rut, 2 + 18 * (uv[:, 1] + 1250) / 2500, 0.0)
    pts = -1480 * normal + uv[:, :1] * e1 + uv[:, 1:] * e2
    pts -= (depth + rng.normal(0, 0.3, n))[:, None] * normal
    return pts, depth, normal


def best(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    import open3d as o3d

    from lunarviz.ground.measure import measure
    from lunarviz.ground.plane import fit_plane
    from lunarviz.soil import classify, load_model

    pts, depth, normal = make_cloud(args.points)
    model = load_model()
    measure(pts[:2000])  # warm-up: imports (scipy's KD-tree), first-call costs

    t_plane, plane = best(lambda: fit_plane(pts, threshold_mm=1.5, rng=0), args.repeat)
    t_depth, d = best(lambda: plane.depth_mm(pts), args.repeat)
    xy = plane.to_plane_xy(pts)
    t_soil, res = best(
        lambda: classify(d, xy_mm=xy, neighbour_mask=d > 1.0, model=model), args.repeat
    )
    t_chain, m = best(lambda: measure(pts, threshold_mm=1.5, model=model), args.repeat)

    def o3d_call(probability):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        return pc.segment_plane(
            distance_threshold=1.5, ransac_n=3, num_iterations=1000, probability=probability
        )

    t_conv, _ = best(lambda: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)), 1)
    # probability=1 makes Open3D run all 1000 iterations; its default (0.99999999) stops as
    # soon as that confidence is reached (~40 iterations at 70 % inliers): both are shown.
    t_o3d, (o3d_model, _) = best(lambda: o3d_call(1.0), args.repeat)
    t_o3d_early, _ = best(lambda: o3d_call(0.99999999), args.repeat)

    ours_err = np.degrees(np.arccos(min(1.0, abs(m.plane.normal @ normal))))
    o3d_n = np.asarray(o3d_model[:3]) / np.linalg.norm(o3d_model[:3])
    o3d_err = np.degrees(np.arccos(min(1.0, abs(o3d_n @ normal))))
    in_band = ((d >= 5.5) & (d <= 6)) | ((d >= 8) & (d <= 9.5))
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    print(f"cloud: {len(pts):,} points, {in_band.mean():.1%} in overlap bands")
    print(f"{'stage':36s} {'seconds':>8s}")
    print(f"{'lunarviz fit_plane':36s} {t_plane:8.3f}")
    print(f"{'lunarviz depth':36s} {t_depth:8.3f}")
    print(f"{'lunarviz classify (state+hardness)':36s} {t_soil:8.3f}")
    print(f"{'lunarviz measure (whole chain)':36s} {t_chain:8.3f}")
    print(
        f"{'Open3D segment_plane (1000 it.)':36s} {t_o3d:8.3f}"
        f"  (of which numpy->Open3D {t_conv:.3f})"
    )
    print(f"{'Open3D segment_plane (early stop)':36s} {t_o3d_early:8.3f}  (default probability)")
    print(f"ratio chain / segment_plane (1000 it.): {t_chain / t_o3d:.2f}  (target < 1)")
    print(f"ratio chain / segment_plane (early stop): {t_chain / t_o3d_early:.2f}")
    print(f"ratio fit_plane / segment_plane (early stop): {t_plane / t_o3d_early:.2f}")
    print(f"normal error: lunarviz {ours_err:.4f} deg, Open3D {o3d_err:.4f} deg")
    print(f"states: {np.bincount(res.state_code, minlength=7).tolist()}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__))
