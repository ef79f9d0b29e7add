"""Sessions of just two rover products, end to end, on the three full-size Mars 2020 pairs
(m20_stereo_pds_sol709_711: Mastcam-Z 63 mm and 110 mm, Navcam; not in the repository, give
its folder with --data).

For each pair: a session folder holding only the two .IMG files (symbolic links), ``lunarviz
reconstruct SESSION`` run as a user runs it (its exit code, and whether a traceback reached
the terminal), then from report.json: where the rig came from, the epipolar check (vertical
offset of feature matches before and after, the correction), the camera height above the
fitted ground against the left camera's height in the rover frame (``-C_z``: the frame's
origin lies on the ground under the rover), the ground's tilt against the rover's up, the
verdict and the time. With --grey, also the SIFT matches of each pair brought to 8 bits by
the highest-bit shift (imageio.to_gray_u8) and by the joint stretch (imageio.pair_to_u8).

    .venv/bin/python bench/bench_rover.py --data DIR [--pairs mcz63,mcz110,navcam] [--grey]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_epipolar import PAIRS  # noqa: E402 - the three pairs, named once


def run_session(data: Path, name: str, tmp: Path) -> dict:
    """One pair: the session, the command, the figures of its report.json."""
    s = tmp / name
    s.mkdir()
    for f in PAIRS[name]:
        (s / f).symlink_to((data / f).resolve())
    t0 = time.perf_counter()
    # this checkout's lunarviz, as its command runs
    p = subprocess.run([sys.executable, "-m", "lunarviz", "reconstruct", str(s)], cwd=ROOT,
                       capture_output=True, text=True)
    row = {"pair": name, "exit": p.returncode, "traceback": "Traceback" in p.stderr,
           "time_s": time.perf_counter() - t0, "stderr": p.stderr.strip().splitlines()[-1:]}
    rep_path = s / "output" / "report.json"
    if not rep_path.is_file():
        return row
    r = json.loads(rep_path.read_text())
    e, rf = r.get("epipolar") or {}, r.get("rover_frame") or {}
    row.update(source=r["calibration"]["source"], n=e.get("n"),
               before=(e.get("median_px"), e.get("p95_px")),
               after=(e.get("after_median_px"), e.get("after_p95_px")),
               refined=e.get("refined"), turn=e.get("rotation_deg"),
               scale=e.get("right_scale"), h=rf.get("camera_height_mm"),
               cz=rf.get("camera_height_frame_mm"), ratio=rf.get("camera_height_ratio"),
               tilt=rf.get("plane_tilt_deg"), verdict=r.get("verdict"),
               points=r["counts"]["points"], epi_check=r["checks"]["epipolar_alignment"]["status"])
    return row


def grey_matches(data: Path, name: str) -> tuple[int, int]:
    """SIFT matches (4000 features, ratio 0.7, RANSAC on F at 1 px) of a pair brought to 8
    bits by the highest-bit shift and by the joint stretch."""
    import cv2
    import numpy as np

    from lunarviz.imageio import pair_to_u8, to_gray_u8
    from lunarviz.products import read_product
    from lunarviz.stereo.features import FeatureConfig, match_pair

    left, right = (read_product(data / f).image() for f in PAIRS[name])
    out = []
    for a, b in ((to_gray_u8(left), to_gray_u8(right)),
                 tuple(to_gray_u8(x) for x in pair_to_u8(left, right))):
        cv2.setRNGSeed(0)
        m = np.ones(a.shape, bool)
        pm = match_pair(a, b, m, m, FeatureConfig(max_features=4000, ratio=0.7, ransac_px=1.0),
                        0)
        out.append(int(pm.inliers.sum()))
    return out[0], out[1]


def _f(v, fmt="{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True,
                    help="folder holding the full-size products (m20_stereo_pds_sol709_711)")
    ap.add_argument("--pairs", default=",".join(PAIRS))
    ap.add_argument("--grey", action="store_true", help="also count SIFT matches per grey")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here too")
    args = ap.parse_args(argv)
    names = args.pairs.split(",")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-rover-") as tmp:
        for name in names:
            rows.append(run_session(args.data, name, Path(tmp)))
            print(f"# {name}: {json.dumps(rows[-1])}", file=sys.stderr, flush=True)
    print("| pair | exit / traceback | rig | matches | before: median / p95 px | refined "
          "(turn deg, right scale) | after: median / p95 px | camera height above the fitted "
          "ground mm | -C_z mm | ratio | ground tilt deg | verdict | points | time s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ok = True
    for r in rows:
        if "source" not in r:
            print(f"| {r['pair']} | {r['exit']} / {r['traceback']} | - | - | - | - | - | - | - "
                  f"| - | - | {' '.join(r['stderr'])} | - | {r['time_s']:.1f} |")
            ok = False
            continue
        ref = (f"yes ({r['turn']:.4f}, {r['scale']:.6f})" if r["refined"] else "no")
        print(f"| {r['pair']} | {r['exit']} / {'yes' if r['traceback'] else 'no'} | "
              f"{r['source']} | {r['n']} | {_f(r['before'][0])} / {_f(r['before'][1])} | {ref} "
              f"| {_f(r['after'][0])} / {_f(r['after'][1])} | {_f(r['h'], '{:.0f}')} | "
              f"{_f(r['cz'], '{:.0f}')} | {_f(r['ratio'], '{:.4f}')} | {_f(r['tilt'], '{:.1f}')} "
              f"| {r['verdict']} | {r['points']} | {r['time_s']:.1f} |")
        ok &= r["exit"] == 0 and not r["traceback"]
    if args.grey:
        print()
        print("| pair | SIFT inliers, highest-bit shift | SIFT inliers, joint 0.5-99.5 % "
              "stretch |")
        print("|---|---|---|")
        for name in names:
            a, b = grey_matches(args.data, name)
            print(f"| {name} | {a} | {b} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=list) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
