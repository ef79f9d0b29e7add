"""Rectification through the cameras' own models and the epipolar check, on the real Mars 2020
pairs (the full-size products tests/data/m20_stereo_pds_sol709_711 was cropped from, its README
says where they come from: Mastcam-Z 63 mm and 110 mm, Navcam), in the folder given by --data.

For each pair: the models from the labels, the linearized pair and its remaps (remap residual
against the models on a grid of 3-D points), the vertical offset of feature matches after
rectification with the models' pose (median, p95 of |dy|), the pose refinement, and the
offset measured again on the pair rectified with the refined pose (fresh matches). Full
resolution; figures go to docs/measured.md.

    .venv/bin/python bench/bench_epipolar.py --data DIR [--pairs mcz63,mcz110,navcam]
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lunarviz.calibration import camera_models as cm  # noqa: E402
from lunarviz.calibration.importer import rig_from_models  # noqa: E402
from lunarviz.stereo import epipolar as ep  # noqa: E402

PAIRS = {
    "mcz63": ("ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG",
              "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG"),
    "mcz110": ("ZL0_0711_0730064703_098RAD_N0332864ZCAM03553_1100LMA01.IMG",
               "ZR0_0711_0730064931_081RAD_N0332864ZCAM03553_1100LMA01.IMG"),
    "navcam": ("NLMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG",
               "NRMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG"),
}


def read_pds3(path: Path) -> tuple[np.ndarray, cm.CameraModel]:
    """Pixels (16-bit, grey: a raw Bayer frame demosaiced by OpenCV) and camera model of an
    attached-label PDS3 image (a stand-in for lunarviz.products, which owns this)."""
    raw = path.read_bytes()
    label = raw[:300000].replace(b"\0", b"").decode("latin-1")

    def num(key, text=label):
        return int(re.search(rf"^\s*{key}\s*=\s*(\d+)", text, re.M).group(1))

    img = re.search(r"^OBJECT\s*=\s*IMAGE\s*$(.*?)^END_OBJECT\s*=\s*IMAGE", label, re.M | re.S)
    lines, samples = num("LINES", img.group(1)), num("LINE_SAMPLES", img.group(1))
    start = (num(r"\^IMAGE") - 1) * num("RECORD_BYTES")
    a = np.frombuffer(raw, ">u2", lines * samples, start).reshape(lines, samples).astype(np.uint16)
    if re.search(r"BAYER_METHOD\s*=\s*\"?RAW_BAYER", label):
        a = cv2.cvtColor(a, cv2.COLOR_BayerBG2BGR)  # RGGB (OpenCV names it by row 2)
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    model = cm.from_label(cm.label_group(label), (samples, lines), where=path.name)
    return a, model


def remap_residual(rect, size) -> float:
    from scipy.ndimage import map_coordinates

    L, R = rect.native.models
    pair = rect.native.pair
    xs, ys = np.meshgrid(np.linspace(0, size[0] - 1, 60), np.linspace(0, size[1] - 1, 45))
    o, d = L.rays(np.column_stack([xs.ravel(), ys.ravel()]))
    worst = 0.0
    for rng in (2.0, 5.0, 20.0):
        P = o + rng * d
        for i, (m, lin) in enumerate(((L, pair.left), (R, pair.right))):
            q, r = m.project(P), lin.project(P)
            ok = np.all(np.isfinite(q), 1) & np.all((r >= 0) & (r <= np.array(size) - 1), 1)
            ok &= np.all((q >= 0) & (q <= np.array(size) - 1), 1)
            # away from the map's border, where bilinear reading mixes in the -1 of outside
            inner = cv2.erode(rect.valid_mask("left" if i == 0 else "right").astype(np.uint8),
                              np.ones((5, 5))) > 0
            ri = np.clip(np.round(r).astype(int), 0, np.array(size) - 1)
            ok &= inner[ri[:, 1], ri[:, 0]]
            if not ok.any():
                continue
            mx = map_coordinates(rect.maps[2 * i].astype(float), [r[ok, 1], r[ok, 0]], order=1)
            my = map_coordinates(rect.maps[2 * i + 1].astype(float), [r[ok, 1], r[ok, 0]],
                                 order=1)
            worst = max(worst, float(np.max(np.hypot(mx - q[ok, 0], my - q[ok, 1]))))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True,
                    help="folder holding the full-size products (see the tests/data README)")
    ap.add_argument("--pairs", default=",".join(PAIRS))
    args = ap.parse_args(argv)
    print("| pair | remap residual px | matches | before median / p95 px | refined | turn deg "
          "| right scale | after median / p95 px (fresh matches) | time s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.pairs.split(","):
        (li, lm), (ri, rm) = (read_pds3(args.data / f) for f in PAIRS[name])
        size = (li.shape[1], li.shape[0])
        rig, _, _ = rig_from_models(lm, rm, size, name)
        t = time.perf_counter()
        rect = ep.rectify_native(li, ri, rig, "auto", rng=0)
        dt = time.perf_counter() - t
        c = rect.epipolar
        xl, xr = ep.measure(rect, li, ri, rng=1)
        dy = np.abs(xl[:, 1] - xr[:, 1])
        print(f"| {name} | {remap_residual(rect, size):.5f} | {c.n} | {c.median_px:.3f} / "
              f"{c.p95_px:.3f} | {c.refined} | {c.rotation_deg:.4f} (baseline "
              f"{c.baseline_deg:.4f}) | {c.right_scale:.6f} | {np.median(dy):.3f} / "
              f"{np.percentile(dy, 95):.3f} (n {len(dy)}) | {dt:.1f} |")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(main, __file__, markdown=True))
