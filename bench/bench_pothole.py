"""The real asphalt pothole of the pothole_stereo_laser_model2 data set: found and measured?

Usage: .venv/bin/python bench/bench_pothole.py --data DIR [OUT_DIR] [--pairs 9,14]
       [--no-infill] [--ground-model MODEL]
(OUT_DIR default bench/out/pothole; DIR: the data set's folder with L9.png, R9.png, L14.png,
R14.png and gt_model_1.ply, the files of the upstream snapshot named in
tests/data/pothole_stereo_laser_model2/README.md)

For each full-size pair (L9/R9, L14/R14: 2079 x 1040, already rectified) a session is made in
OUT_DIR with the calibration the data's README gives as working values (f 1390 px, principal
point at the image centre, baseline 119.4 mm, no distortion, identity rotation,
T = (-119.4, 0, 0) mm: X_right = X_left + T) and ``lunarviz reconstruct`` runs on it
(defaults; ``--no-infill`` switches the second, local pass off in both passes to measure the
before state; ``--ground-model`` sets ``[reconstruct.rutfind] ground_model``).

Printed per pair: how many depressions and tracks were found, the pothole's record (the
deepest depression), its deepest point (the maximum and the 99th percentile of its fine
points' depths, and the coarse pass's maximum), its footprint (:func:`footprint_mm`: the rut
outline cast onto the measuring plane, the sides of its minimum-area rectangle), the
unmeasured regions, the verdict, and the time of the reconstruction and of the second pass
(both passes' calls). Then the scan's own figures from gt_model_1.ply (:func:`scan_figures`):
deepest point and the same footprint measure at 1 mm below the road (the README's 77 x 94 mm
is its axis-aligned box).

Targets (issue 20): the pothole reported as ONE depression, deepest point within 5 mm of the
scan's 38.9 mm, footprint within 15 mm of 77 x 94 mm. Measured figures: docs/measured.md
("Holes inside the ground: the second, local pass").
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lunarviz.reconstruct import reconstruct  # noqa: E402

F_PX, BASELINE_MM = 1390.0, 119.4
SCAN_DEEPEST_MM, SCAN_FOOTPRINT_MM = 38.9, (77.0, 94.0)


def working_calibration(width: int, height: int, f: float = F_PX, cx: float | None = None,
                        cy: float | None = None) -> dict:
    """The README's working values as a calibration file's dict (rig.py's keys)."""
    cx = (width - 1) / 2 if cx is None else cx
    cy = (height - 1) / 2 if cy is None else cy
    K = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
    return {"K1": K, "D1": [0.0] * 5, "K2": K, "D2": [0.0] * 5,
            "R": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], "T": [-BASELINE_MM, 0.0, 0.0],
            "image_size": [int(width), int(height)]}


def footprint_mm(rec, rut) -> tuple[float, float] | None:
    """A rut's footprint on the measuring plane: its outline (original left pixels) cast along
    the viewing rays onto ``rec.plane``, the sides (short, long) of the polygon's minimum-area
    rectangle (``cv2.minAreaRect``), mm."""
    if rec.plane is None or not rut.outline_uv:
        return None
    rect = rec.rut_stage.rect
    M = np.linalg.inv(np.asarray(rect.P1, float)[:, :3])
    n, d = np.asarray(rec.plane.normal, float), float(rec.plane.offset_mm)
    e1, e2 = rec.plane.basis()
    q = []
    for poly in rut.outline_uv:
        xy = rect.to_rectified(np.asarray(poly, float), "left")
        rays = np.column_stack([xy, np.ones(len(xy))]) @ M.T
        t = -d / (rays @ n)
        P = rays * t[:, None]
        q.append(np.column_stack([P @ e1, P @ e2]))
    q = np.concatenate(q).astype(np.float32)
    (_, _), (a, b), _ = cv2.minAreaRect(q)
    return (float(min(a, b)), float(max(a, b)))


def scan_figures(ply: Path, level_mm: float = 1.0) -> dict:
    """The scan's deepest point and footprint (points deeper than ``level_mm``): the
    axis-aligned box and the minimum-area rectangle, mm."""
    import trimesh

    v = np.asarray(trimesh.load(ply).vertices, float)
    q = v[v[:, 2] > level_mm, :2]
    (_, _), (a, b), _ = cv2.minAreaRect(q.astype(np.float32))
    box = q.max(axis=0) - q.min(axis=0)
    return {"deepest_mm": float(v[:, 2].max()), "box_mm": sorted(float(x) for x in box),
            "min_rect_mm": sorted([float(a), float(b)])}


def pothole_figures(rec) -> dict:
    """What the reconstruction says about the pothole (its deepest depression)."""
    deps = [r for r in rec.ruts if r.kind == "depression"]
    rep = rec.report.get("rut", {})
    out = {"n_depressions": len(deps), "n_tracks": sum(r.kind == "track" for r in rec.ruts),
           "verdict": rec.report.get("verdict"),
           "reasons": rec.report.get("verdict_reasons", []),
           "unmeasured": [{k: u[k] for k in ("stage", "area_px", "area_mm2", "shadowed")}
                          for u in rep.get("unmeasured", [])],
           "infill_coarse": rep.get("infill"),
           "infill_fine": {k[7:]: v for k, v in rec.report["counts"]["match_stages"].items()
                           if k.startswith("infill_")}}
    if not deps:
        return out
    depth = {r.id: rec.depth_mm[rec.rut_id == r.id] for r in deps}
    best = max(deps, key=lambda r: np.nanmax(depth[r.id]) if np.isfinite(depth[r.id]).any()
               else -math.inf)
    dd = depth[best.id]
    dd = dd[np.isfinite(dd)]
    out.update({"id": best.id, "n_points": int(dd.size),
                "deepest_max_mm": float(dd.max()) if dd.size else None,
                "deepest_p99_mm": float(np.percentile(dd, 99)) if dd.size else None,
                "coarse_max_mm": best.depth_mm.get("max"),
                "area_mm2": best.area_mm2, "footprint_mm": footprint_mm(rec, best)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", nargs="?", default=str(ROOT / "bench" / "out" / "pothole"))
    ap.add_argument("--data", required=True, help="the data set's folder")
    ap.add_argument("--pairs", default="9,14")
    ap.add_argument("--no-infill", action="store_true")
    ap.add_argument("--ground-model", default=None)
    a = ap.parse_args(argv)
    data, out = Path(a.data), Path(a.out)
    scan = scan_figures(data / "gt_model_1.ply")
    rows = []
    for p in a.pairs.split(","):
        s = out / f"pair{p}{'_noinfill' if a.no_infill else ''}"
        s.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(data / f"L{p}.png", s / "left.png")
        shutil.copyfile(data / f"R{p}.png", s / "right.png")
        h, w = cv2.imread(str(s / "left.png"), cv2.IMREAD_UNCHANGED).shape[:2]
        (s / "calibration.json").write_text(json.dumps(working_calibration(w, h), indent=1))
        toml = []
        if a.no_infill:
            toml += ["[reconstruct.infill]", "enabled = false",
                     "[reconstruct.rutfind.infill]", "enabled = false"]
        if a.ground_model:
            toml += ["[reconstruct.rutfind]", f'ground_model = "{a.ground_model}"']
        (s / "session.toml").write_text("\n".join(toml) + "\n")
        t0 = time.perf_counter()
        rec = reconstruct(s, force=True)
        dt = time.perf_counter() - t0
        f = pothole_figures(rec)
        f["pair"], f["time_s"] = p, round(dt, 2)
        f["timings_s"] = rec.report.get("timings_s")
        ic = (f.get("infill_coarse") or {}).get("timings_s", {}).get("infill", 0.0)
        fi = ((rec.report.get("disparity") or {}).get("timings") or {}).get("infill", 0.0)
        f["infill_s"] = round(float(ic) + float(fi or 0.0), 3)
        f["ground_model"] = rec.report.get("rut", {}).get("ground_model")
        rows.append(f)
        print(json.dumps(f, default=float))
    print(f"scan: deepest {scan['deepest_mm']:.1f} mm, box at 1 mm "
          f"{scan['box_mm'][0]:.1f} x {scan['box_mm'][1]:.1f} mm, min-area rectangle "
          f"{scan['min_rect_mm'][0]:.1f} x {scan['min_rect_mm'][1]:.1f} mm")
    print("pair | depressions | deepest max / p99 / coarse (mm) | footprint (mm) | "
          "unmeasured | verdict | time (s) | second pass (s)")
    for f in rows:
        fp = f.get("footprint_mm")
        dm = f.get("deepest_max_mm")
        print(f"{f['pair']} | {f['n_depressions']} | "
              + (f"{dm:.1f} / {f['deepest_p99_mm']:.1f} / {f['coarse_max_mm']:.1f}"
                 if dm is not None else "-")
              + f" | {f'{fp[0]:.0f} x {fp[1]:.0f}' if fp else '-'} | {len(f['unmeasured'])} | "
              f"{f['verdict']} | {f['time_s']} | {f['infill_s']}")
    (out / "pothole.json").write_text(json.dumps({"scan": scan, "pairs": rows}, indent=1,
                                                 default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
