"""Where a rendered scene's rut mask is wrong: false-positive and false-negative pixels of the
reported rut mask against the truth, binned by range, by position across and along the nearest
truth track, by truth class (rock, ripple crest, shadow) and by the rut record that carries them;
and the called points' depth significance (depth / the matcher's sigma) on and off the truth.

    .venv/bin/python bench/horizon_masks.py SESSION [SESSION ...] [--dump DIR] [--load]

``--dump DIR`` keeps each reconstruction's masks and points (``DIR/<name>.npz``); ``--load``
reads them back instead of reconstructing (the analysis alone, seconds). The pixels scored are
those of :func:`bench.bench_rutfind.score` (within 3.5 m, seen by both cameras, unreported
craters left out). Prints one block per scene.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_rutfind import _truth  # noqa: E402

RANGE_EDGES = (0, 2000, 2500, 3000, 3500)
LAT_EDGES = (0, 40, 55, 75, 95, 120, 160, 250, 1e9)  # mm from the truth centreline
CLASS_NAMES = {0: "ground", 1: "rut", 2: "rock", 3: "ripple-crest", 4: "depression",
               255: "sky"}


def dump(root: Path, out: Path) -> None:
    """Reconstruct ``root`` (default pipeline, nothing written into it) and keep what the
    analysis needs."""
    from lunarviz.reconstruct import ReconstructConfig, reconstruct
    from lunarviz.rutfinding.geometry import to_original_mask

    rec = reconstruct(root, ReconstructConfig(seed=0), write=False, force=True)
    rs = rec.rut_stage
    ids_final = np.zeros(rec.rut_mask.shape, np.int32)
    for r in rec.ruts:
        ids_final[to_original_mask(rs.rect, rs.labels_r == r.id)] = r.id
    coarse = np.zeros_like(ids_final)
    if rs.finding is not None:
        for r in rs.finding.ruts:
            coarse[to_original_mask(rs.rect, rs.finding.labels == r.id)] = r.id
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out, mask=rec.rut_mask, ids=ids_final, coarse=coarse, uv=rec.uv, in_rut=rec.in_rut,
        rut_id=rec.rut_id, depth=rec.depth_mm, sigma=rec.sigma_depth_mm,
        kinds=json.dumps({int(r.id): r.kind for r in rec.ruts}),
        coarse_kinds=json.dumps({int(r.id): r.kind for r in (rs.finding.ruts if rs.finding
                                                             else ())}))


def _tracks(feats: dict, ids: np.ndarray, P: np.ndarray, normal: np.ndarray) -> list:
    """Per truth track: its centreline as a straight line on the ground (principal axis of the
    visible centreline points, the ground normal's component removed) and the along-track
    extent of its truth pixels (the scenes analysed have straight tracks)."""
    out = []
    for k, f in feats.items():
        c = np.asarray(f.get("centreline_mm") or [], float)
        if f["kind"] != "track" or len(c) < 2:
            continue
        mu = c.mean(axis=0)
        q = c - mu
        q -= np.outer(q @ normal, normal)
        axis = np.linalg.svd(q, full_matrices=False)[2][0]
        axis -= (axis @ normal) * normal
        axis /= np.linalg.norm(axis)
        t = (P[ids == k] - mu) @ axis
        out.append((k, mu, axis, float(np.nanmin(t)), float(np.nanmax(t))))
    return out


def _lateral(P: np.ndarray, tracks, normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point: distance (mm, on the ground) to the nearest truth track's centreline, that
    track's id, and the distance past the end of its truth pixels (> 0: beyond the truth)."""
    n = len(P)
    best = np.full(n, np.inf)
    tid = np.zeros(n, np.int32)
    past = np.zeros(n)
    for k, mu, axis, t0, t1 in tracks:
        q = P - mu
        q -= np.outer(q @ normal, normal)
        t = q @ axis
        lat = np.linalg.norm(q - np.outer(t, axis), axis=1)
        p = np.maximum(t0 - t, t - t1)
        upd = lat < best
        best[upd], tid[upd], past[upd] = lat[upd], k, p[upd]
    return best, tid, past


def analyse(root: Path, npz: Path) -> dict:
    z = np.load(npz)
    pred = z["mask"]
    ids, feats, in_range = _truth(root)
    gt = root / "ground_truth"
    cls = cv2.imread(str(gt / "class_ids.png"), cv2.IMREAD_UNCHANGED)
    shadow = cv2.imread(str(gt / "shadow_mask.png"), cv2.IMREAD_UNCHANGED) > 0
    P = np.load(gt / "points_mm.npy")
    rng = np.linalg.norm(P, axis=2)
    crater = np.isin(ids, [k for k, f in feats.items() if f["source"] == "crater"])
    truth = (ids > 0) & ~crater
    care = in_range & ~(crater & ~pred)
    truth |= crater & pred
    tp = pred & truth & care
    fp = pred & ~truth & care
    fn = ~pred & truth & care
    ntp, nfp, nfn = int(tp.sum()), int(fp.sum()), int(fn.sum())
    res = {"scene": root.name, "tp": ntp, "fp": nfp, "fn": nfn,
           "iou": ntp / max(1, ntp + nfp + nfn)}
    normal = np.asarray(json.loads((gt / "plane.json").read_text())["normal"], float)
    lines = _tracks(feats, ids, P.astype(np.float64), normal)
    # per wrong pixel: range, lateral offset, along-track overrun, class, shadow, record
    for name, m in (("fp", fp), ("fn", fn), ("tp", tp)):
        v, u = np.nonzero(m)
        lat, tid, past = _lateral(P[v, u].astype(np.float64), lines, normal) if lines else (
            np.full(len(v), np.inf), np.zeros(len(v), int), np.zeros(len(v)))
        r = rng[v, u]
        res[name + "_by_range"] = {f"{lo}-{hi}": int(((r >= lo) & (r < hi)).sum())
                                   for lo, hi in zip(RANGE_EDGES[:-1], RANGE_EDGES[1:])}
        res[name + "_by_lateral_mm"] = {
            f"{lo:g}-{hi:g}": int(((lat >= lo) & (lat < hi) & (past <= 0)).sum())
            for lo, hi in zip(LAT_EDGES[:-1], LAT_EDGES[1:])}
        res[name + "_past_end"] = int((past > 0).sum())
        res[name + "_past_end_by_mm"] = {f"{lo}-{hi}": int(((past > lo) & (past <= hi)).sum())
                                         for lo, hi in ((0, 50), (50, 150), (150, 400),
                                                        (400, 1e9))}
        c = cls[v, u]
        res[name + "_by_class"] = {CLASS_NAMES.get(int(k), str(k)): int((c == k).sum())
                                   for k in np.unique(c)}
        res[name + "_shadow"] = int(shadow[v, u].sum())
        if name != "fn":
            rid = z["ids"][v, u]
            res[name + "_by_record"] = {int(k): int((rid == k).sum()) for k in np.unique(rid)}
        # in the coarse finder's mask too (the fine pass kept / added them)?
        res[name + "_in_coarse"] = int((z["coarse"][v, u] > 0).sum())
    # the called points' significance: depth / sigma on and off the truth
    uv = z["uv"]
    h, w = ids.shape
    pu = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    pv = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    called = z["in_rut"] & in_range[pv, pu]
    on = ids[pv, pu] > 0
    snr = z["depth"] / np.maximum(z["sigma"], 1e-6)
    res["points_called"] = int(called.sum())
    res["point_precision"] = float(on[called].mean()) if called.any() else None
    for nm, sel in (("on", called & on), ("off", called & ~on)):
        s = snr[sel]
        d = z["depth"][sel]
        res[f"pts_{nm}"] = int(sel.sum())
        if sel.any():
            res[f"pts_{nm}_depth_pct"] = np.round(np.nanpercentile(d, [10, 50, 90]), 2).tolist()
            res[f"pts_{nm}_snr_pct"] = np.round(np.nanpercentile(s, [10, 50, 90]), 2).tolist()
            res[f"pts_{nm}_sigma_med"] = round(float(np.nanmedian(z["sigma"][sel])), 3)
            res[f"pts_{nm}_range_pct"] = np.round(np.nanpercentile(
                rng[pv[sel], pu[sel]], [10, 50, 90])).tolist()
    off = called & ~on
    if off.any():
        c = cls[pv[off], pu[off]]
        res["pts_off_by_class"] = {CLASS_NAMES.get(int(k), str(k)): int((c == k).sum())
                                   for k in np.unique(c)}
        lat, _, past = _lateral(P[pv[off], pu[off]].astype(np.float64), lines, normal)
        res["pts_off_by_lateral_mm"] = {
            f"{lo:g}-{hi:g}": int(((lat >= lo) & (lat < hi) & (past <= 0)).sum())
            for lo, hi in zip(LAT_EDGES[:-1], LAT_EDGES[1:])}
        res["pts_off_past_end"] = int((past > 0).sum())
        rid = z["rut_id"][off]
        res["pts_off_by_record"] = {int(k): int((rid == k).sum()) for k in np.unique(rid)}
        res["pts_off_snr_by_lat"] = {}
        for lo, hi in zip(LAT_EDGES[:-1], LAT_EDGES[1:]):
            s = snr[off][(lat >= lo) & (lat < hi) & (past <= 0)]
            if s.size:
                res["pts_off_snr_by_lat"][f"{lo:g}-{hi:g}"] = np.round(
                    np.nanpercentile(s, [10, 50, 90]), 2).tolist()
    res["kinds"] = json.loads(str(z["kinds"]))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--dump", default="/tmp/hhor/dump")
    ap.add_argument("--load", action="store_true", help="analyse earlier dumps only")
    args = ap.parse_args(argv)
    for s in args.sessions:
        root = Path(s)
        npz = Path(args.dump) / f"{root.name}.npz"
        if not args.load:
            dump(root, npz)
        res = analyse(root, npz)
        sys.stdout.write(json.dumps(res, indent=None) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
