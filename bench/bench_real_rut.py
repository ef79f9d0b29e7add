"""A rut pair carved into a real Mars 2020 pair (exact truth, the pair's own texture and noise).

The unmodified pair is reconstructed as a user does (a session of the two .IMG); its cloud,
smoothed into a height field above its ground plane, is the real surface. A rut pair (two
tracks: floor of depth h, cosine walls) is carved into it and the RIGHT product re-synthesised
(:mod:`lunarviz.scenes.inject`); the left product is unchanged. Each carved session is
reconstructed with the default pipeline plus the rover prior, and scored against the truth in
original left pixels: each track found (covered >= 0.5 by a reported rut's outline), phantoms,
mask IoU / precision, point precision, the reported depth vs h, the verdict, and what ruts.json
drops.

The carving is checked first: h = 0 must give back the real right image exactly; and in the
rut, what the matcher saw of it (:func:`carve_check`: the floor's drop below the real surface
against h, and the change of the right image x against the one the carving intended).

    .venv/bin/python bench/bench_real_rut.py --data DIR  # the full-size products' folder
        [--depths 2,3,5,10,20] [--pair mastcam63|navcam] [--min-track-length MM]
        [--out bench/out/real_rut]

Prints one row per depth and writes OUT.json.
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

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_epipolar import PAIRS as _PRODUCTS  # noqa: E402 - the products' file names
from lunarviz.output import read_output  # noqa: E402
from lunarviz.reconstruct import reconstruct  # noqa: E402
from lunarviz.scenes import inject as inj  # noqa: E402

PAIRS = {"mastcam63": _PRODUCTS["mcz63"], "navcam": _PRODUCTS["navcam"]}


def surface_of(pair: str, base) -> inj.HeightField:
    """The real surface: the fine cloud (Mastcam-Z: it covers the view), or with the coarse
    surface context within 8 m and 300 mm of the ground plane, on a 20 mm grid (Navcam: the
    fine cloud of a pair without a rut covers only a patch of it; the rover's deck is in
    view)."""
    if pair == "mastcam63":
        return inj.baseline_surface(base)
    return inj.baseline_surface(base, cell_mm=20.0, smooth_mm=60.0, context=True,
                                max_range_mm=8000.0, max_height_mm=300.0)


def layout(pair: str, base, depth_mm: float) -> inj.RutPair:
    """The rut pair for a view, in the real surface's ground frame (g1 along the left
    camera's x, g2 away from it).

    Mastcam-Z 63 mm (a ~0.5 x 0.5 m footprint at 2.7-3 m, two flat rocks and a raised block
    in the middle that the product lists as a rock): a small lab rover, tracks across the
    view (along g1) in the sand bands above and below the block, 350 mm apart, 80 mm
    wheels, across all of the view (1st to 99th percentile along g1: a rover's pass crosses
    a narrow view; where a track meets a plate at the end, the plate is carved too). Navcam:
    Perseverance's wheels (400 mm, the rover preset's width) 2.3 m apart, along the view
    over the ground 3-6 m away."""
    hf = surface_of(pair, base)
    c = base.cloud if pair == "mastcam63" else base.surface
    P = np.column_stack([c["x"], c["y"], c["z"]]).astype(float)
    g1, g2, _ = hf.ground(P)
    if pair == "mastcam63":
        lo2, hi2 = np.percentile(g2, [1, 99])
        lo1, hi1 = np.percentile(g1, [1, 99])
        return inj.RutPair(depth_mm=depth_mm, wheel_width_mm=80.0, track_width_mm=350.0,
                           wall_mm=15.0, centre_mm=(0.5 * (lo1 + hi1), 0.5 * (lo2 + hi2)),
                           heading_deg=90.0, length_mm=float(hi1 - lo1))
    # Navcam: Perseverance's wheels (lunarviz.terramechanics.rover's preset: 400 mm wide) and
    # a track width of 2.3 m, along the view, over the ground 3-6 m away
    rng = np.linalg.norm(P, axis=1)
    mid = (rng >= 3000.0) & (rng <= 6000.0)
    if mid.sum() < 100:
        mid = np.isfinite(rng)
    a2, b2 = np.percentile(g2[mid], [5, 95])
    centre = (float(np.median(g1[mid])), float(0.5 * (a2 + b2)))
    return inj.RutPair(depth_mm=depth_mm, wheel_width_mm=400.0, track_width_mm=2300.0,
                       wall_mm=60.0, centre_mm=centre, heading_deg=0.0,
                       length_mm=float(b2 - a2))


def carve_check(base, out, carving, pair, hf=None) -> dict:
    """What the matcher saw of the carving, from the carved reconstruction's points.

    ``drop_mm``: their median height above the real surface (the baseline's height field)
    on the truth floor minus the same beside the ruts (truth: -h); ``drop_vs_real_mm``: the
    same less the unmodified pair's points' (the height field is smoothed). ``disparity``:
    each point reprojected into the right model, minus the right image x of its left pixel's
    ray on the real surface, on the floor minus beside the ruts, against the carving's
    intended change of the right image x on the floor (its median; both in px)."""
    hf = hf or inj.baseline_surface(base)
    c = out.cloud
    P = np.column_stack([c["x"], c["y"], c["z"]]).astype(float)
    uv = np.column_stack([c["u"], c["v"]]).astype(float)
    H, W = carving.depth_mm.shape
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
    d = np.nan_to_num(carving.depth_mm[vi, ui])
    h = float(np.nanmax(carving.depth_mm))
    floor, beside = d >= h - 1e-6, d == 0
    if not floor.any() or not beside.any():
        return {"floor_points": int(floor.sum())}
    g1, g2, hz = hf.ground(P)
    rel = hz - hf.height(g1, g2)
    R, t = pair["to_models"]

    def right_x(X):
        return pair["right_model"].project((X @ R.T + t) / 1000.0)[:, 0]

    # the same about the unmodified pair's points at the same truth pixels (the height field
    # is smoothed: the real surface there may lie a little above or below it)
    b = base.cloud
    Pb = np.column_stack([b["x"], b["y"], b["z"]]).astype(float)
    bu = np.clip(np.round(np.asarray(b["u"], float)).astype(int), 0, W - 1)
    bv = np.clip(np.round(np.asarray(b["v"], float)).astype(int), 0, H - 1)
    db = np.nan_to_num(carving.depth_mm[bv, bu])
    a1, a2, az = hf.ground(Pb)
    relb = az - hf.height(a1, a2)
    fb, sb = db >= h - 1e-6, db == 0
    base_drop = (float(np.median(relb[fb]) - np.median(relb[sb])) if fb.any() and sb.any()
                 else 0.0)
    C, D = inj.left_rays(pair["left_model"], uv, pair["to_models"])
    P0 = C + inj.surface_hit(C, D, hf)[:, None] * D
    dx = right_x(P) - right_x(P0)
    return {"floor_points": int(floor.sum()),
            "drop_mm": round(float(np.median(rel[floor]) - np.median(rel[beside])), 3),
            "drop_vs_real_mm": round(float(np.median(rel[floor]) - np.median(rel[beside]))
                                     - base_drop, 3),
            "disparity_px": round(float(np.nanmedian(dx[floor]) - np.nanmedian(dx[beside])),
                                  3),
            "intended_px": round(float(np.median(
                carving.disparity_change_px[vi[floor], ui[floor]])), 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="the m20_stereo_pds_sol709_711 folder")
    ap.add_argument("--depths", default="2,3,5,10,20")
    ap.add_argument("--pair", choices=sorted(PAIRS), default="mastcam63")
    ap.add_argument("--min-track-length", type=float, default=None,
                    help="[reconstruct.rutfind] min_track_length_mm in the carved sessions "
                         "(default: the finder's)")
    ap.add_argument("--extra", default="{}", help="further [reconstruct.rutfind] keys, JSON")
    ap.add_argument("--out", default=str(REPO / "bench" / "out" / "real_rut"))
    ap.add_argument("--keep", default=None, help="keep the sessions in this folder")
    args = ap.parse_args(argv)
    depths = [float(x) for x in args.depths.split(",") if x]
    extra = json.loads(args.extra)
    if args.min_track_length is not None:
        extra["min_track_length_mm"] = args.min_track_length
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="lv_realrut_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        base_dir = work / f"{args.pair}_real"
        base_dir.mkdir(exist_ok=True)
        names = PAIRS[args.pair]
        for n in names:
            shutil.copyfile(Path(args.data) / n, base_dir / n)
        left, right = base_dir / names[0], base_dir / names[1]
        t0 = time.perf_counter()
        reconstruct(base_dir, write=True, force=True)
        base_s = time.perf_counter() - t0
        base = read_output(base_dir / "output", surface=True)
        pair = inj.load_pair(left, right)
        hf = surface_of(args.pair, base)
        # the carving's own check: h = 0 gives the real right image back
        zero = inj.carve(pair["left_model"], pair["right_model"], pair["size"],
                         pair["right_dn"], hf,
                         layout(args.pair, base, 0.0), pair["to_models"], pair["cfa"])
        d0 = zero.right_dn.astype(np.int64) - pair["right_dn"].astype(np.int64)
        check = {"h0_changed_px": int((d0 != 0).sum()), "h0_max_abs_dn": int(np.abs(d0).max())}
        sys.stdout.write(f"real pair: verdict {base.report.get('verdict')}, "
                         f"{len(base.ruts.get('ruts', []))} rut(s); h = 0 carve: "
                         f"{check['h0_changed_px']} px changed\n")
        for h in depths:
            rut = layout(args.pair, base, h)
            folder = work / f"{args.pair}_h{h:g}"
            t0 = time.perf_counter()
            c = inj.inject(base, left, right, rut, folder, extra=extra, pair=pair, surface=hf)
            carve_s = time.perf_counter() - t0
            if args.keep:  # the truth beside the session
                np.savez_compressed(folder / "truth.npz", depth_mm=c.depth_mm,
                                    track_ids=c.track_ids,
                                    disparity_change_px=c.disparity_change_px)
            t0 = time.perf_counter()
            reconstruct(folder, write=True, force=True)
            rec_s = time.perf_counter() - t0
            out = read_output(folder / "output")
            s = inj.score(out, c)
            s["carve_check"] = carve_check(base, out, c, pair, hf)
            s.update(carve_s=round(carve_s, 1), reconstruct_s=round(rec_s, 1),
                     carve_info=c.info, rut=rut.__dict__)
            rows.append(s)
            tr = " ".join(f"T{t['id']}:{'found' if t['found'] else 'MISSED'}"
                          f"({t['covered']:.2f},{t.get('depth_median_mm', math.nan)})"
                          for t in s["tracks"])
            sys.stdout.write(
                f"h {h:5.1f} mm  {tr}  phantoms {len(s['phantoms'])}  IoU {s['iou']:.3f}  "
                f"point precision {s.get('point_precision', math.nan):.3f}  floor err "
                f"{(s.get('floor_depth_error_mm') or {}).get('median')}  verdict "
                f"{s['verdict']}  dropped {len(s['dropped'])}  below_noise "
                f"{len(s['below_noise'])}  carve {s['carve_check']}\n")
            sys.stdout.flush()
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    doc = {"pair": args.pair, "extra": extra, "check": check, "baseline_s": round(base_s, 1),
           "rows": rows}
    out_path = Path(args.out).with_suffix(".json")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(doc, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
