"""Pictures of a traverse (matplotlib, Agg): the profile along the traverse and the station map.

:func:`write_plots` reads the traverse table (one row per session and rut; the columns of
``lunarviz.batch.table``) and writes, atomically, beside it:

- ``traverse_profile.png``: hardness (median of each rut with its lo-hi interval as error
  bars) and sinkage (each rut's depth median and p95) along the traverse, distance on x
  (``distance_m``; the station index when no distance is known). Failed stations are marked
  on the x axis, doubtful ones drawn hollow.
- ``traverse_map.png``: the stations at (x_m, y_m) coloured by hardness (the median of the
  station's tracks' medians) with a colour bar, the path in station order, heading ticks, a
  north arrow, a scale bar and a legend for failed, doubtful and rut-less stations.

Figures are ``matplotlib.figure.Figure`` objects (no pyplot: no global state, no display).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import atomic
from ..verdict import VERDICT_COLOURS

PROFILE_NAME = "traverse_profile.png"
MAP_NAME = "traverse_map.png"
DPI = 120
HARDNESS_CMAP = "viridis"
MAX_LABELS = 60  # more stations than this: no per-station tick or label


@dataclass(frozen=True)
class StationSummary:
    """One station of the table, its ruts' rows gathered (arrays: one entry per rut row).

    Attributes:
        station: 0-based order along the traverse.
        session: the session's path relative to the traverse folder.
        x_m, y_m, heading_deg, distance_m: pose (NaN unknown).
        status: done | skipped | failed.
        verdict: ok | doubtful | failed | "".
        rut_id: (k,) rut ids (0: the station's one row without a rut).
        rut_kind: (k,) "track" | "depression" | "".
        hardness_median, hardness_lo, hardness_hi: (k,) kg/cm^2, NaN where withheld.
        depth_median, depth_p95: (k,) mm.
        n_points: (k,) points of each rut.
    """

    station: int
    session: str
    x_m: float
    y_m: float
    heading_deg: float
    distance_m: float
    status: str
    verdict: str
    rut_id: np.ndarray
    rut_kind: np.ndarray
    hardness_median: np.ndarray
    hardness_lo: np.ndarray
    hardness_hi: np.ndarray
    depth_median: np.ndarray
    depth_p95: np.ndarray
    n_points: np.ndarray

    @property
    def failed(self) -> bool:
        return self.status == "failed" or self.verdict == "failed"

    @property
    def hardness_kgcm2(self) -> float:
        """The station's hardness: the median of its tracks' medians (the wheel ruts; of every
        rut's when it has no track; NaN when none)."""
        ok = (self.rut_id > 0) & np.isfinite(self.hardness_median)
        tracks = ok & (self.rut_kind == "track")
        h = self.hardness_median[tracks if tracks.any() else ok]
        return float(np.median(h)) if len(h) else math.nan


def _column(table, name: str, dtype=None) -> np.ndarray:
    col = table.column(name).to_pylist()
    if dtype is float:
        return np.array([math.nan if v is None else float(v) for v in col], np.float64)
    if dtype is int:
        return np.array([0 if v is None else int(v) for v in col], np.int64)
    return np.array(["" if v is None else str(v) for v in col], dtype=object)


def summarise(table) -> list[StationSummary]:
    """The table's rows gathered by station, in station order."""
    station = _column(table, "station", int)
    cols = {n: _column(table, n, float) for n in (
        "x_m", "y_m", "heading_deg", "distance_m", "hardness_median_kgcm2", "hardness_lo_kgcm2",
        "hardness_hi_kgcm2", "depth_median_mm", "depth_p95_mm")}
    rut_id = _column(table, "rut_id", int)
    rut_kind = _column(table, "rut_kind")
    n_points = _column(table, "n_points", int)
    session, status, verdict = (_column(table, n) for n in ("session", "status", "verdict"))
    out = []
    order = np.argsort(station, kind="stable")  # rows of one station together, in table order
    firsts = np.flatnonzero(np.r_[True, np.diff(station[order]) != 0])
    for m in np.split(order, firsts[1:]):
        s, i = station[m[0]], m[0]
        out.append(StationSummary(
            station=int(s), session=str(session[i]), x_m=float(cols["x_m"][i]),
            y_m=float(cols["y_m"][i]), heading_deg=float(cols["heading_deg"][i]),
            distance_m=float(cols["distance_m"][i]), status=str(status[i]),
            verdict=str(verdict[i]), rut_id=rut_id[m], rut_kind=rut_kind[m],
            hardness_median=cols["hardness_median_kgcm2"][m],
            hardness_lo=cols["hardness_lo_kgcm2"][m], hardness_hi=cols["hardness_hi_kgcm2"][m],
            depth_median=cols["depth_median_mm"][m], depth_p95=cols["depth_p95_mm"][m],
            n_points=n_points[m]))
    return out


def along_axis(stations: list[StationSummary]) -> tuple[np.ndarray, str]:
    """x positions of the stations in the profile and the axis label: ``distance_m`` when every
    station has one, else the station index."""
    d = np.array([s.distance_m for s in stations], np.float64)
    if len(d) and np.isfinite(d).all():
        return d, "distance along the traverse (m)"
    return np.array([s.station for s in stations], np.float64), "station"


def _save(fig, path: Path) -> Path:
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return path


def profile_figure(stations: list[StationSummary]):
    """The hardness and sinkage profile (a ``Figure``)."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(9.0, 6.0), dpi=DPI, layout="constrained")
    ax_h, ax_d = fig.subplots(2, 1, sharex=True)
    x, xlabel = along_axis(stations)
    span = float(np.ptp(x)) if len(x) > 1 else 1.0
    gaps = np.diff(np.sort(x))
    gap = float(np.median(gaps[gaps > 0])) if (gaps > 0).any() else (span or 1.0)
    step = min(0.012 * (span or 1.0), 0.2 * gap)  # ruts of one station side by side
    dense = len(stations) > MAX_LABELS  # small markers, no caps
    ms = {"o": 2.5, "D": 2.0} if dense else {"o": 6, "D": 5}
    # gathered per style and drawn with one call each (a long traverse has 10^4+ rows)
    hard: dict[tuple[str, bool], list] = {}
    depth: dict[tuple[str, bool], list] = {}
    p95: dict[bool, list] = {}
    failed, no_rut = [], []
    for s, xs in zip(stations, x):
        ruts = np.flatnonzero(s.rut_id > 0)
        hollow = s.verdict == "doubtful"
        if s.failed:
            failed.append(xs)
            continue
        if not len(ruts):  # done, but no rut found: sinkage 0 drawn grey
            no_rut.append(xs)
        for k, j in enumerate(ruts):
            xj = xs + (k - (len(ruts) - 1) / 2.0) * step
            h, lo, hi = s.hardness_median[j], s.hardness_lo[j], s.hardness_hi[j]
            mark = "o" if s.rut_kind[j] == "track" else "D"  # a depression: a crater, a pit
            if np.isfinite(h):
                hard.setdefault((mark, hollow), []).append(
                    (xj, h, max(h - lo, 0.0) if np.isfinite(lo) else 0.0,
                     max(hi - h, 0.0) if np.isfinite(hi) else 0.0))
            depth.setdefault((mark, hollow), []).append((xj, s.depth_median[j]))
            p95.setdefault(hollow, []).append((xj, s.depth_p95[j]))
    blue, red = "#1f5fa8", "#b5446e"
    for (mark, hollow), rows in hard.items():
        a = np.array(rows, np.float64)
        ax_h.errorbar(a[:, 0], a[:, 1], yerr=a[:, 2:].T, fmt=mark, color=blue,
                      mfc="white" if hollow else blue, capsize=0 if dense else 3, ms=ms[mark],
                      elinewidth=0.5 if dense else 1.0)
    for (mark, hollow), rows in depth.items():
        a = np.array(rows, np.float64)
        ax_d.plot(a[:, 0], a[:, 1], mark, color=blue, mfc="white" if hollow else blue,
                  ms=ms[mark])
    for hollow, rows in p95.items():
        a = np.array(rows, np.float64)
        ax_d.plot(a[:, 0], a[:, 1], "v", color=red, mfc="white" if hollow else red,
                  ms=ms["o"])
    if failed:
        for ax in (ax_h, ax_d):
            ax.vlines(failed, 0, 1, transform=ax.get_xaxis_transform(),
                      colors=VERDICT_COLOURS["failed"], lw=1.0, ls=":", alpha=0.8)
        ax_d.plot(failed, np.zeros(len(failed)), "x", color=VERDICT_COLOURS["failed"], ms=9,
                  mew=2, clip_on=False, zorder=5)
    if no_rut:
        ax_d.plot(no_rut, np.zeros(len(no_rut)), "o", color="#777777", mfc="white", ms=7,
                  clip_on=False, zorder=5)
    # the station hardness, joined along the traverse
    hs = np.array([s.hardness_kgcm2 for s in stations])
    ok = np.isfinite(hs)
    if ok.sum() > 1:
        ax_h.plot(x[ok], hs[ok], "-", color="#1f5fa8", alpha=0.35, lw=1.2)
    ax_h.set_ylabel("hardness (kg/cm²)")
    ax_h.set_title("Hardness along the traverse (rut median, lo-hi interval; line: station "
                   "median of the tracks)")
    ax_d.set_ylabel("sinkage: rut depth (mm)")
    ax_d.set_title("Sinkage along the traverse")
    ax_d.set_xlabel(xlabel)
    ax_d.set_ylim(bottom=0.0)
    ax_h.set_ylim(bottom=0.0)
    if xlabel == "station" and len(x) <= MAX_LABELS:
        ax_d.set_xticks(x)
    for ax in (ax_h, ax_d):
        ax.grid(True, alpha=0.3)
    handles = [
        Line2D([], [], marker="o", ls="", color="#1f5fa8", label="track median"),
        Line2D([], [], marker="D", ls="", color="#1f5fa8", ms=5, label="depression median"),
        Line2D([], [], marker="v", ls="", color="#b5446e", label="rut p95 (sinkage)"),
        Line2D([], [], marker="o", ls="", color="#1f5fa8", mfc="white", label="doubtful"),
        Line2D([], [], marker="x", ls=":", color=VERDICT_COLOURS["failed"], mew=2,
               label="failed"),
        Line2D([], [], marker="o", ls="", color="#777777", mfc="white", label="no rut"),
    ]
    fig.legend(handles=handles, loc="outside lower center", fontsize=8, ncols=len(handles))
    return fig


def nice_length(span: float) -> float:
    """A 1-2-5 x 10^k length near a fifth of ``span`` (the scale bar's length)."""
    if not np.isfinite(span) or span <= 0:
        return 1.0
    target = span / 5.0
    k = math.floor(math.log10(target))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0 ** k <= target:
            return m * 10.0 ** k
    return 10.0 ** k


def _length_label(length_m: float) -> str:
    if length_m >= 1000:
        return f"{length_m / 1000:g} km"
    if length_m >= 1:
        return f"{length_m:g} m"
    return f"{length_m * 100:g} cm"


def map_figure(stations: list[StationSummary]):
    """The station map (a ``Figure``): x east, y north (m); heading clockwise from north."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    fig = Figure(figsize=(8.0, 7.0), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    xy = np.array([[s.x_m, s.y_m] for s in stations], np.float64).reshape(-1, 2)
    known = np.isfinite(xy).all(axis=1)
    ax.set_title("Stations coloured by hardness")
    if not known.any():
        ax.text(0.5, 0.5, "no station position known\n(x_m, y_m: traverse.csv or [pose])",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return fig
    hs = np.array([s.hardness_kgcm2 for s in stations])
    finite_h = hs[known & np.isfinite(hs)]
    vmax = float(finite_h.max()) if len(finite_h) else 1.0
    vmin = float(finite_h.min()) if len(finite_h) else 0.0
    if vmax - vmin < 1e-6:
        vmin, vmax = vmin - 0.05, vmax + 0.05
    norm = Normalize(vmin=vmin, vmax=vmax)
    p = xy[known]
    ax.plot(p[:, 0], p[:, 1], "-", color="#999999", lw=1.0, zorder=1)
    span = float(max(np.ptp(p[:, 0]), np.ptp(p[:, 1]))) if len(p) > 1 else 1.0
    span = span or 1.0
    many = int(known.sum()) > MAX_LABELS
    gaps = np.linalg.norm(np.diff(p, axis=0), axis=1) if len(p) > 1 else np.zeros(0)
    gap = float(np.median(gaps[gaps > 0])) if (gaps > 0).any() else span
    tick = min(0.06 * span, 1.5 * gap)
    size = 10 if many else 110  # marker area, pt^2
    head = np.radians(np.array([s.heading_deg for s in stations]))
    has_head = known & np.isfinite(head)
    if has_head.any():  # heading ticks: clockwise from north (+y)
        a0 = xy[has_head]
        a1 = a0 + tick * np.column_stack([np.sin(head[has_head]), np.cos(head[has_head])])
        ax.add_collection(LineCollection(np.stack([a0, a1], axis=1), colors="#333333",
                                         linewidths=0.5 if many else 1.5, zorder=2))
    fail = known & np.array([s.failed for s in stations])
    doubtful = known & ~fail & np.array([s.verdict == "doubtful" for s in stations])
    good = known & ~fail & np.isfinite(hs)
    if fail.any():
        ax.scatter(xy[fail, 0], xy[fail, 1], marker="X", s=size, color=VERDICT_COLOURS["failed"],
                   zorder=4)
    for sel, edge, lw in ((good & ~doubtful, "black", 0.0 if many else 0.8),
                          (good & doubtful, VERDICT_COLOURS["doubtful"], 1.0 if many else 2.5)):
        if sel.any():
            ax.scatter(xy[sel, 0], xy[sel, 1], c=hs[sel], cmap=HARDNESS_CMAP, norm=norm, s=size,
                       zorder=3, edgecolors=edge, linewidths=lw)
    none = known & ~fail & ~np.isfinite(hs)
    if none.any():
        ax.scatter(xy[none, 0], xy[none, 1], marker="o", s=0.8 * size, facecolors="white",
                   edgecolors="#777777", linewidths=1.5, zorder=3)
    if not many:
        for s, (x, y), kn in zip(stations, xy, known):
            if kn:
                ax.annotate(str(s.station), (x, y), xytext=(6, 6), textcoords="offset points",
                            fontsize=8)
    sm = ScalarMappable(norm=norm, cmap=HARDNESS_CMAP)
    fig.colorbar(sm, ax=ax, label="hardness (kg/cm²), station median of the tracks")
    # a square view, the stations inside its middle two thirds (the corners hold the north
    # arrow and the scale bar)
    centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
    half = 0.5 * span + 0.25 * span
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x, east (m)")
    ax.set_ylabel("y, north (m)")
    ax.grid(True, alpha=0.3)
    length = nice_length(span)
    ax.add_artist(AnchoredSizeBar(ax.transData, length, _length_label(length), "lower right",
                                  pad=0.6, sep=4, frameon=True, size_vertical=0.01 * span))
    ax.annotate("N", xy=(0.06, 0.97), xytext=(0.06, 0.87), xycoords="axes fraction",
                ha="center", va="center", fontsize=12, fontweight="bold",
                arrowprops=dict(arrowstyle="-|>", color="black", lw=1.5))
    handles = [
        Line2D([], [], marker="o", ls="", mfc="#55aa77", mec="black", ms=9, label="ok"),
        Line2D([], [], marker="o", ls="", mfc="#55aa77", mec=VERDICT_COLOURS["doubtful"],
               mew=2.5, ms=9, label="doubtful"),
        Line2D([], [], marker="X", ls="", color=VERDICT_COLOURS["failed"], ms=9, label="failed"),
        Line2D([], [], marker="o", ls="", mfc="white", mec="#777777", ms=9,
               label="no hardness"),
        Line2D([], [], ls="-", color="#333333", label="heading"),
    ]
    fig.legend(handles=handles, loc="outside lower center", fontsize=8, ncols=len(handles))
    return fig


def write_plots(table, out_dir) -> list[Path]:
    """Write ``traverse_profile.png`` and ``traverse_map.png`` into ``out_dir`` (atomically);
    returns their paths. ``table``: a ``pyarrow.Table`` of the traverse table's columns."""
    out = Path(out_dir)
    stations = summarise(table)
    paths = []
    for name, make in ((PROFILE_NAME, profile_figure), (MAP_NAME, map_figure)):
        fig = make(stations)
        paths.append(_save(fig, out / name))
    return paths
