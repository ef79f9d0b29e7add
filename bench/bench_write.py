"""CPU time of each part of ``lunarviz reconstruct``'s write stage (lunarviz.output), best of 3.

Reconstructs SESSION once without writing, then times, into SESSION/output/: the soil columns
(of which the state probabilities), cloud.ply, points.csv, the rut profiles and ruts.json, and
the whole ``write_outputs`` (debug images off). CPU time (process, all threads), because the
machine is shared: wall times follow the load. Prints one JSON object.

    .venv/bin/python bench/bench_write.py SESSION

Results: docs/measured.md, "Write stage".
"""

from __future__ import annotations

import argparse
import json
import time

from lunarviz import output
from lunarviz.reconstruct import reconstruct, session_config
from lunarviz.session import open_session


def _cpu(f, repeat: int = 3):
    best, r = float("inf"), None
    for _ in range(repeat):
        c = time.process_time()
        r = f()
        best = min(best, time.process_time() - c)
    return round(best, 3), r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session")
    args = ap.parse_args()
    s = open_session(args.session)
    rec = reconstruct(s, session_config(s), write=False)
    s.output.mkdir(parents=True, exist_ok=True)
    out = s.output
    t = {}
    t["soil_columns"], sc = _cpu(lambda: output._soil_columns(rec))
    t["of_which_probabilities"], _ = _cpu(lambda: output._probability_columns(rec))
    t["cloud_ply"], _ = _cpu(lambda: output.write_cloud(out / output.CLOUD, rec, sc))
    t["points_csv"], _ = _cpu(lambda: output.write_points_csv(out / output.POINTS_CSV, rec, sc))
    t["profiles"], prof = _cpu(lambda: output.rut_profiles_of(rec))
    t["ruts_json"], _ = _cpu(lambda: output.ruts_json(rec, prof))

    def whole():
        with output.DebugImages(enabled=False) as debug:
            output.write_outputs(s, rec, debug)

    t["write_outputs"], _ = _cpu(whole)
    print(json.dumps({"session": str(s.root), "points": len(rec), "cpu_s": t}))


if __name__ == "__main__":
    main()
