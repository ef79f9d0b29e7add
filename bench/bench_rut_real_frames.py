"""Rut masks on the real Mars frames with wheel tracks, saved with every stage; and timings.

Usage: .venv/bin/python bench/bench_rut_real_frames.py [OUT_DIR]   (default bench/out/rut_real)

For each frame (Spirit sol 1902/1907 browse JPEGs, the sol-1907 16-bit PDS .img decoded per the
data README, Perseverance NLF sol 670) and each cue (walls = default, intensity with auto
polarity) it writes ``<frame>_<cue>_mask.png``, ``<frame>_<cue>_overlay.png`` and the stage
images under ``<frame>_<cue>_stages/``; for NLF it also runs the ROI of the hand-drawn outline
(tests/data/nlf_0670_tracks_outline.json) and prints the IoU. Nothing here has depth truth: the
masks are for looking at.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from lunarviz.atomic import atomic_path
from lunarviz.rut import RutConfig, extract_rut

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
MER = DATA / "mer_spirit_navcam_cahv_single"
NLF = (DATA / "m20_navcam_cahvore_single"
       / "NLF_0670_0726421423_362ECM_N0320604NCAM08111_01_095J01.png")
OUTLINE = REPO / "tests" / "data" / "nlf_0670_tracks_outline.json"


def imwrite(path: Path, img: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"cannot write {path}")


def overlay(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    g = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    g = np.ascontiguousarray(g[..., :3]).astype(np.uint8).copy()
    g[mask] = (0.5 * g[mask] + np.array([0, 0, 127])).astype(np.uint8)
    return g


def main(out: Path) -> int:
    frames = {p.name.split(".")[0] + "_jpg": cv2.imread(str(p))
              for p in sorted(MER.glob("2n295[26]*.img.jpg"))}
    raw = (MER / "2n295663162fflb1dnp1902l0m1.img").read_bytes()
    img16 = np.frombuffer(raw, ">u2", 1024 * 1024, offset=40960).reshape(1024, 1024)
    frames["2n295663162fflb1dnp1902l0m1_img16"] = img16
    frames["NLF_0670"] = cv2.imread(str(NLF))
    spec = json.loads(OUTLINE.read_text())
    runs = []
    for name, img in frames.items():
        runs.append((name, "walls", img, RutConfig()))
        runs.append((name, "intensity", img, RutConfig(cue="intensity", polarity="auto")))
    runs.append(("NLF_0670", "intensity_roi", frames["NLF_0670"],
                 RutConfig(cue="intensity", polarity="auto", roi=tuple(spec["roi"]))))
    for name, cue, img, cfg in runs:
        t0 = time.perf_counter()
        r = extract_rut(img, cfg, rng=0)
        dt = time.perf_counter() - t0
        base = f"{name}_{cue}"
        imwrite(out / f"{base}_mask.png", r.mask.astype(np.uint8) * 255)
        shown = img if img.dtype == np.uint8 else (img.astype(np.float64) * 255 / max(img.max(), 1)
                                                   ).astype(np.uint8)
        imwrite(out / f"{base}_overlay.png", overlay(shown, r.mask))
        for i, (stage, simg) in enumerate(r.stages.items()):
            imwrite(out / f"{base}_stages" / f"{i:02d}_{stage}.png", simg)
        extra = ""
        if cue == "intensity_roi":
            truth = np.zeros(r.mask.shape, np.uint8)
            cv2.fillPoly(truth, [np.array(spec["polygon_xy"], np.int32)], 1)
            truth = truth > 0
            iou = (truth & r.mask).sum() / (truth | r.mask).sum()
            extra = f"  IoU vs hand-drawn outline {iou:.3f}"
        print(f"{base:45s} {dt:5.2f} s  polarity {r.polarity:6s} threshold {r.threshold:3d}  "
              f"mask {100 * r.mask.mean():5.1f} %{extra}")
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "bench" / "out" / "rut_real"))
