"""Rut masks on real single Mars rover frames, whole frame, against outlines drawn by eye.

Usage: .venv/bin/python bench/bench_rut_real_frames.py [OUT_DIR] [--originals DIR]
(OUT_DIR default bench/out/rut_real)

Frames: the half-size copies in tests/data/real_frames (Perseverance NLF sol 670 with tread
tracks, NRF sol 731 with none; Spirit sol 1869 with none, sols 1902 and 1907 with tracks) and,
with ``--originals DIR`` (the data folder the copies were made from, see
tests/data/real_frames/README.md), the full-size originals (Spirit decoded from the 16-bit PDS
.img). Truth: tests/data/real_frames/*_outline.json
(polygons in source pixels; empty = a person sees no track). For each frame and cue (walls =
default, intensity with auto polarity, tracks; and for NLF the intensity chain in the hand-set
region of interest the old test used) it prints IoU, precision, recall, the share of the frame
claimed and the time, and writes ``<frame>_<cue>_mask.png``, ``_overlay.png`` (mask red, outline
cyan) and the stage images under ``<frame>_<cue>_stages/``.

Cues ``tracks_cam*`` add the frame's camera model (tests/data/real_frames/cameras.json, see
lunarviz/rutfinding/groundview.py): far-field bands rejected; ``_nohw``: without the
rover-hardware test (bands beside long straight edges kept, as before); ``_nogrow``: without
growing the bands into the smooth soil beside them (``track_grow``). The ground-plane band
search and band following (``tracks_ortho*``, ``tracks_cam_follow``) were dropped from the
product (they did worse: docs/design.md, "Rut finding: what was tried").

The last lines of a run compare the tracks cue with issue 11's targets: NLF IoU >= 0.85 and
nothing claimed on the no-track frames are tested (tests/test_rut.py); the Spirit IoU targets
(>= 0.8) are WITHDRAWN (issue 19 part 7: one grey frame cannot separate trodden from
undisturbed soil), measured and printed here only.

Figures: docs/measured.md, "The image rut cue on real rover frames" (today's) and "Figures
moved out of the code" (the history of the tracks cue's figures).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from lunarviz.atomic import atomic_path
from lunarviz.imageio import to_gray_u8
from lunarviz.rutfinding.config import RutConfig
from lunarviz.rutfinding.groundview import load_camera
from lunarviz.rutfinding.image import extract_rut

REPO = Path(__file__).resolve().parents[1]
FRAMES = REPO / "tests" / "data" / "real_frames"
NAMES = ("nlf_0670", "nrf_0731", "2n292280938", "2n295212876", "2n295663162")
NLF_ROI = (940, 760, 1288, 968)  # source px: the corner the old ROI test used


def imwrite(path: Path, img: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"cannot write {path}")


def read_source(spec: dict, originals: Path | None) -> np.ndarray | None:
    """The full-size original (``spec["image"]`` under ``originals``), or None without it."""
    if originals is None:
        return None
    path = originals / spec["image"]
    if not path.exists():
        return None
    if path.suffix == ".img":  # PDS3, attached label, pixels from byte 40960 (data README)
        raw = path.read_bytes()
        return np.frombuffer(raw, ">u2", 1024 * 1024, offset=40960).reshape(1024, 1024)
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def truth_for(spec: dict, shape: tuple[int, ...]) -> np.ndarray:
    f = shape[1] / spec["size"][0]
    t = np.zeros(shape[:2], np.uint8)
    for poly in spec["polygons_xy"]:
        cv2.fillPoly(t, [np.round(np.array(poly, float) * f).astype(np.int32)], 1)
    return t > 0


def overlay(img: np.ndarray, mask: np.ndarray, truth: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(to_gray_u8(img), cv2.COLOR_GRAY2BGR)
    g[mask] = (0.5 * g[mask] + np.array([0, 0, 127])).astype(np.uint8)
    contours, _ = cv2.findContours(truth.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(g, contours, -1, (255, 255, 0), 1)
    return g


def main(out: Path, originals: Path | None = None) -> int:
    runs = []
    for name in NAMES:
        spec = json.loads((FRAMES / f"{name}_outline.json").read_text())
        copy = cv2.imread(str(FRAMES / spec["copy"]), cv2.IMREAD_UNCHANGED)
        for label, img in (("copy", copy), ("original", read_source(spec, originals))):
            if img is None:
                continue
            cfgs = {"walls": RutConfig(), "intensity": RutConfig(cue="intensity", polarity="auto"),
                    "tracks": RutConfig(cue="tracks")}
            cam_spec = json.loads((FRAMES / "cameras.json").read_text())["frames"][name]
            cam = load_camera(FRAMES / cam_spec["file"], cam_spec["model_px_per_source_px"]
                              * spec["size"][0] / img.shape[1], cam_spec["camera_height_m"])
            cc = RutConfig(cue="tracks", camera=cam)
            cfgs["tracks_cam"] = cc
            cfgs["tracks_cam_nohw"] = replace(cc, hardware_edge_frac=0.0)
            cfgs["tracks_cam_nogrow"] = replace(cc, track_grow=False)
            if name == "nlf_0670":
                f = img.shape[1] / spec["size"][0]
                cfgs["intensity_roi"] = RutConfig(cue="intensity", polarity="auto",
                                                  roi=tuple(int(round(v * f)) for v in NLF_ROI))
            for cue, cfg in cfgs.items():
                runs.append((name, label, cue, img, cfg, truth_for(spec, img.shape)))
    results = {}
    print(f"{'frame':12s} {'input':8s} {'cue':19s} {'IoU':>6s} {'prec':>5s} {'recall':>6s} "
          f"{'claimed':>8s} {'time':>6s}")
    for name, label, cue, img, cfg, truth in runs:
        t0 = time.perf_counter()
        r = extract_rut(img, cfg, rng=0)
        dt = time.perf_counter() - t0
        m = r.mask
        inter = float((m & truth).sum())
        iou = inter / max(float((m | truth).sum()), 1.0)
        prec = inter / max(float(m.sum()), 1.0)
        rec = inter / float(truth.sum()) if truth.any() else float("nan")
        results[(name, label, cue)] = (iou, m.mean())
        print(f"{name:12s} {label:8s} {cue:19s} {iou:6.3f} {prec:5.2f} {rec:6.2f} "
              f"{100 * m.mean():7.2f}% {dt:5.2f}s")
        base = f"{name}_{label}_{cue}"
        imwrite(out / f"{base}_mask.png", m.astype(np.uint8) * 255)
        imwrite(out / f"{base}_overlay.png", overlay(img, m, truth))
        for i, (stage, simg) in enumerate(r.stages.items()):
            imwrite(out / f"{base}_stages" / f"{i:02d}_{stage}.png", simg)
    print("\nissue 11 targets (tracks cue with the camera models, copies; the Spirit IoU "
          "targets are withdrawn, issue 19 part 7):")
    targets = (("nlf_0670", "IoU", 0.85), ("2n295212876", "IoU (withdrawn)", 0.8),
               ("2n295663162", "IoU (withdrawn)", 0.8), ("nrf_0731", "claimed", 0.0),
               ("2n292280938", "claimed", 0.0))
    for name, what, goal in targets:
        iou, claimed = results[(name, "copy", "tracks_cam")]
        if what.startswith("IoU"):
            ok = iou >= goal
            print(f"  {name:12s} IoU {iou:.3f} ({what} target >= {goal}): "
                  f"{'met' if ok else 'NOT met'}")
        else:
            ok = claimed <= 0.005
            print(f"  {name:12s} no track, {100 * claimed:.1f} % of the frame claimed (target: "
                  f"none, <= 0.5 %): {'met' if ok else 'NOT met'}")
    print(f"written to {out}")
    return 0


def _cli() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path, default=REPO / "bench" / "out" / "rut_real")
    ap.add_argument("--originals", type=Path, default=None,
                    help="folder holding the full-size originals (the outlines' 'image' paths)")
    args = ap.parse_args()
    return main(args.out, args.originals)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.docs_sections import run_bench  # adds --write-docs (docs/measured.md)

    sys.exit(run_bench(_cli, __file__))
