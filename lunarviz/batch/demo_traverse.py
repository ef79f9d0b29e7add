"""``lunarviz demo-traverse``: a rendered traverse with truth, to try ``lunarviz batch`` on.

N stations along a gently curving path; at each one a ``lunarviz demo`` session
(:func:`lunarviz.scenes.demo.make_demo`) whose two tracks have ONE depth along their whole length,
chosen inside the part of one soil state's depth band that no other state shares (the soil
model's ``depth_ranges_mm``), so each station's true state, condition and hardness are known.
Along the path the soil goes loose -> compacted -> loose (the state index follows a triangle
over the stations, :func:`state_sequence`; from 3 stations on).

    OUT/
      station_00/ ...           session folders (left.png, right.png, calibration.yaml,
                                ground_truth/, session.toml with [pose])
      traverse.csv              session, x_m, y_m, heading_deg, time (the batch's listing)
      truth.csv                 one row per station (TRUTH_COLUMNS)

Frames: x_m east, y_m north (metres, from the first station), heading_deg clockwise from
north (the direction of travel), time ISO-8601 UTC. ``distance_m`` in truth.csv is the
cumulative straight-line distance along the station order, as the traverse table computes it.
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import InputError

log = logging.getLogger(__name__)

TRUTH_NAME = "truth.csv"
LISTING_NAME = "traverse.csv"
DEFAULT_SPACING_M = 2.0
DEFAULT_SCALE = 0.5
MAX_STATIONS = 10_000
START_TIME = datetime.datetime(2026, 1, 1, tzinfo=datetime.UTC)
STATION_INTERVAL_S = 600.0  # ten minutes from one station to the next
START_HEADING_DEG = 30.0
TURN_DEG = 8.0  # the heading turns this much from one station to the next
JITTER = 0.25  # the depth lies within this share of the clean band's half-width of its centre
TRUTH_COLUMNS = ("station", "session", "x_m", "y_m", "heading_deg", "time", "distance_m",
                 "state", "condition", "depth_mm", "true_median_depth_mm", "hardness_kgcm2",
                 "seed")


@dataclass(frozen=True)
class StationTruth:
    """One station of a demo traverse, as truth.csv holds it.

    Attributes:
        station: 0-based order along the path.
        session: the session folder's path relative to OUT.
        x_m, y_m: position (east, north; m). heading_deg: clockwise from north.
        time: ISO-8601 UTC.
        distance_m: cumulative straight-line distance from station 0.
        state: the soil model's state name; condition: its letter.
        depth_mm: the nominal floor depth of both tracks.
        true_median_depth_mm: the rendered floors' median depth (ground_truth/segments.json).
        hardness_kgcm2: the state's polynomial at depth_mm (the soil model).
        seed: the ``lunarviz demo`` seed of the session.
    """

    station: int
    session: str
    x_m: float
    y_m: float
    heading_deg: float
    time: str
    distance_m: float
    state: str
    condition: str
    depth_mm: float
    true_median_depth_mm: float
    hardness_kgcm2: float
    seed: int


@dataclass(frozen=True)
class TraverseDemo:
    """What :func:`make_traverse` wrote.

    Attributes:
        root: OUT. stations: the truth of every station. timings_s: seconds per station.
    """

    root: Path
    stations: tuple[StationTruth, ...]
    timings_s: tuple[float, ...]


def clean_band_mm(model, state: int) -> tuple[float, float]:
    """The part of ``state``'s depth range that no other state's range covers (the depth alone
    decides there: conditions a-e): the longest of its single-state zones
    (:func:`lunarviz.soil.model.state_zones`)."""
    from ..soil.model import state_zones

    alone = state_zones(model)[state][0]
    if not alone:
        raise InputError(f"soil model {model.name!r}: state {model.state_names[state]!r} has no "
                         f"depth that only it covers")
    return max(alone, key=lambda z: z[1] - z[0])


def state_sequence(n: int, n_states: int) -> list[int]:
    """State index per station: 0 (the model's first state: loose) at both ends, the last
    (compacted) at the middle station, or the middle two when n is even, a triangle in
    between (n = 6: 0, 2, 4, 4, 2, 0). One or two stations are all loose."""
    ends = np.minimum(np.arange(n), np.arange(n)[::-1])  # stations to the nearer end
    top = max(int(ends.max()), 1)
    return [int(v) for v in np.rint(ends / top * (n_states - 1))]


def station_poses(n: int, spacing_m: float) -> list[tuple[float, float, float]]:
    """(x_m, y_m, heading_deg) of n stations ``spacing_m`` apart on a gentle arc."""
    out, x, y = [], 0.0, 0.0
    for i in range(n):
        heading = (START_HEADING_DEG + TURN_DEG * i) % 360.0
        out.append((round(x, 6), round(y, 6), heading))
        a = math.radians(heading)
        x, y = x + spacing_m * math.sin(a), y + spacing_m * math.cos(a)
    return out


def _session_toml(x_m: float, y_m: float, heading_deg: float, time: str) -> str:
    return ("# lunarviz demo-traverse: this station's pose (x east, y north, m; heading\n"
            "# clockwise from north; traverse.csv beside the stations lists the same)\n"
            f"[pose]\nx_m = {x_m!r}\ny_m = {y_m!r}\nheading_deg = {heading_deg!r}\n"
            f"time = \"{time}\"\n")


def _csv(rows: list[dict], columns) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def make_traverse(out_dir: str | Path, stations: int, scale: float = DEFAULT_SCALE,
                  seed: int = 0, spacing_m: float = DEFAULT_SPACING_M, ss: int = 2,
                  model=None, **options) -> TraverseDemo:
    """Render a demo traverse of ``stations`` sessions into ``out_dir`` (module docstring).

    Args:
        out_dir: OUT (created; existing demo files are replaced, as ``lunarviz demo`` does).
        stations: how many (1-10000).
        scale: image scale of every session (``lunarviz demo --scale``).
        seed: seeds the depths within their bands and every session (station i: a seed drawn
            from ``[seed, i]``). Same arguments, same files.
        spacing_m: distance between consecutive stations.
        ss: sub-rays per pixel along each axis (``lunarviz demo --ss``).
        model: the soil model whose bands and hardness are the truth (None: the paper's).
        **options: ``lunarviz demo`` scene options (``horizon``, ``sun_elev_deg``, ...).
    """
    import time as _time

    from ..scenes import demo
    from .. import soil
    from ..progress import bar

    if isinstance(stations, bool) or int(stations) != stations or not (
            1 <= stations <= MAX_STATIONS):
        raise InputError(f"--stations: {stations}, expected 1-{MAX_STATIONS}")
    stations = int(stations)
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise InputError(f"--spacing: {spacing_m}, expected a positive distance in m")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    demo.demo_rig(scale)  # refuses a bad --scale before anything is written
    model = soil.load_model() if model is None else model
    rng = np.random.default_rng([seed, 7])
    seq = state_sequence(stations, model.n_states)
    poses = station_poses(stations, spacing_m)
    width = max(2, len(str(stations - 1)))
    truths, timings, dist = [], [], 0.0
    with bar(stations, "demo-traverse", unit="station") as pb:
        for i, (state, (x, y, heading)) in enumerate(zip(seq, poses)):
            lo, hi = clean_band_mm(model, state)
            depth = round(0.5 * (lo + hi) + JITTER * 0.5 * (hi - lo) * rng.uniform(-1, 1), 3)
            s_seed = int(np.random.SeedSequence([seed, i]).generate_state(1)[0])
            name = f"station_{i:0{width}d}"
            when = (START_TIME + datetime.timedelta(seconds=STATION_INTERVAL_S * i)).isoformat()
            if i:
                px, py, _ = poses[i - 1]
                dist += math.hypot(x - px, y - py)
            t0 = _time.perf_counter()
            demo.make_demo(out / name, seed=s_seed, scale=scale, depths_mm=(depth,), ss=ss,
                           **options)
            atomic.write_text(out / name / "session.toml", _session_toml(x, y, heading, when))
            timings.append(_time.perf_counter() - t0)
            segs = json.loads((out / name / "ground_truth" / "segments.json").read_text())
            medians = [s["true_median_depth_mm"] for s in segs["segments"]
                       if s.get("true_median_depth_mm") is not None]
            truths.append(StationTruth(
                station=i, session=name, x_m=x, y_m=y, heading_deg=heading, time=when,
                distance_m=round(dist, 6), state=model.state_names[state],
                condition=model.letters[state], depth_mm=depth,
                true_median_depth_mm=round(float(np.median(medians)), 4) if medians
                else math.nan,
                hardness_kgcm2=round(float(model.hardness_kgcm2(state, depth)), 6),
                seed=s_seed))
            pb.update(1)
    atomic.write_text(out / LISTING_NAME, _csv(
        [dict(session=t.session, x_m=t.x_m, y_m=t.y_m, heading_deg=t.heading_deg, time=t.time)
         for t in truths], ("session", "x_m", "y_m", "heading_deg", "time")))
    atomic.write_text(out / TRUTH_NAME, _csv([asdict(t) for t in truths], TRUTH_COLUMNS))
    log.info("demo-traverse: wrote %d stations to %s in %.1f s", stations, out, sum(timings))
    return TraverseDemo(root=out, stations=tuple(truths), timings_s=tuple(timings))


def read_truth(root: str | Path) -> list[StationTruth]:
    """truth.csv of a demo traverse, typed."""
    path = Path(root) / TRUTH_NAME
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    ints, strs = {"station", "seed"}, {"session", "time", "state", "condition"}
    out = []
    for r in rows:
        out.append(StationTruth(**{k: int(r[k]) if k in ints else r[k] if k in strs
                                   else float(r[k]) for k in TRUTH_COLUMNS}))
    return out
