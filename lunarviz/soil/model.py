"""Soil state and hardness from rut depth: judgment conditions a-j and eqs. 4-8.

A soil model is data, not code: a TOML file (see ``lunarviz/models/paper.toml``, the paper's
model, loaded by default) with one entry per state (depth range in mm, judgment-condition
letter, hardness polynomial in kg/cm^2 with coefficients in ascending powers of depth in mm)
and the two-state overlap answers. Everything here is vectorised numpy: the viewer colours
millions of points with it.

How depths are judged (docs/design.md, "Soil state from depth"), for the paper's model:

    depth h (mm)      state(s)                          condition
    h < 2             compacted, flagged extrapolated   e
    2 <= h < 5.5      compacted                         e
    5.5 <= h <= 6     overlap: rule on x                h / g / j
    6 < h < 8         relatively compacted              d
    8 <= h <= 9.5     overlap: rule on x                g / f / i
    9.5 < h < 12      natural                           c
    12 <= h < 16      relatively loose                  b
    16 <= h <= 20     loose                             a
    h > 20            loose, flagged extrapolated       a

Overlap bands are closed; where two ranges only touch (12, 16) the deeper state wins. For a
point in an overlap band, x is the mean depth of the point and up to ``n_neighbours`` random
points within ``radius_mm`` of it on the ground plane. x is judged by the same table and
intersected with the point's two candidate states: one state left gives (f)/(g)/(h), both left
(x itself in the band) gives (i)/(j). When x falls outside both candidates (e.g. x >= 12 for
a point at 9 mm) the nearer candidate is taken and ``mean_outside_candidates`` is flagged; the
paper does not cover this case.

Hardness is evaluated at the point's depth, or at x where the overlap rule ran (the paper:
"the depth value of sample 13 can be updated to 5.5644 mm"). Negative values (near h = 0) are
clamped to 0 and flagged; depths outside the penetrometer range (0-27.5 mm) are flagged as
extrapolations.

Physically impossible depths (:func:`implausible_depth`: deeper than 10x the calibrated range's
upper end, or more than 50 mm above the ground) are judged like invalid ones: state -1, no
condition, hardness NaN, flag ``depth_implausible``; they serve as nobody's neighbour.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import SoilModelError

KPA_PER_KGCM2 = 98.0665

FLAG_STATE_EXTRAPOLATED = 1 << 0  # depth outside the state table (2-20 mm for the paper)
FLAG_HARDNESS_EXTRAPOLATED = 1 << 1  # depth outside the penetrometer range (0-27.5 mm)
FLAG_HARDNESS_CLAMPED = 1 << 2  # a polynomial gave a negative hardness, reported as 0
FLAG_OVERLAP_RULE = 1 << 3  # depth in an overlap band: the mean depth x decided
FLAG_NO_NEIGHBOURS = 1 << 4  # the overlap rule found no neighbour: x is the point's own depth
FLAG_MEAN_OUTSIDE = 1 << 5  # x outside both candidate states: the nearer one was taken
FLAG_INVALID = 1 << 6  # depth is NaN or infinite: nothing was judged
FLAG_IMPLAUSIBLE = 1 << 7  # depth physically impossible for a rut: no state, no hardness
FLAG_HARDNESS_WITHHELD = 1 << 8  # deeper than the fits can be stretched: state, no hardness

FLAG_NAMES: dict[int, str] = {
    FLAG_STATE_EXTRAPOLATED: "state_extrapolated",
    FLAG_HARDNESS_EXTRAPOLATED: "hardness_extrapolated",
    FLAG_HARDNESS_CLAMPED: "hardness_clamped_to_zero",
    FLAG_OVERLAP_RULE: "overlap_rule",
    FLAG_NO_NEIGHBOURS: "no_neighbours",
    FLAG_MEAN_OUTSIDE: "mean_outside_candidates",
    FLAG_INVALID: "invalid_depth",
    FLAG_IMPLAUSIBLE: "depth_implausible",
    FLAG_HARDNESS_WITHHELD: "hardness_withheld",
}

# A depth beyond this factor times the upper end of the model's calibrated range (275 mm for
# the paper's 27.5 mm), or above the ground by more than ROUGH_GROUND_MM (stones and berms
# reach a few centimetres), is not a rut depth but a mismatch or a surface that is not the
# ground: it gets no state and no hardness (issue 11: a road pair wrote -701 m and 2e11 kg/cm^2).
IMPLAUSIBLE_DEPTH_FACTOR = 10.0
ROUGH_GROUND_MM = 50.0
# A hardness polynomial is not stretched beyond this factor times the calibrated range's upper
# end (55 mm for the paper): the loose fit gives 1.9 kg/cm^2 at 40 mm (a pothole, flagged
# extrapolated) but 143 at 100 mm and 1.3e4 at 270 mm, numbers no soil has. Deeper points keep
# their (extrapolated) state; their hardness is NaN and flagged hardness_withheld.
HARDNESS_MAX_EXTRAPOLATION = 2.0


def flag_names(flags: int) -> list[str]:
    """The names of the bits set in one flags value."""
    return [name for bit, name in FLAG_NAMES.items() if int(flags) & bit]


@dataclass(frozen=True)
class SoilModel:
    """A soil model: states, their depth ranges, letters and hardness polynomials.

    Attributes:
        name: short name (``paper`` for the shipped model).
        state_names: (S,) state names, as in the file.
        labels: (S,) human-readable names.
        depth_ranges_mm: (S, 2) closed depth range of each state.
        letters: (S,) judgment-condition letter when the depth alone decides.
        overlap_letters: (S,) letter when the overlap rule decides this single state.
        coefficients: (S,) arrays of polynomial coefficients, ascending powers, kg/cm^2 of mm.
        calibrated_depth_mm: (2,) depths the hardness fits are backed by, all states together
            (the span of ``state_calibrated_mm``; it scales :func:`implausible_depth`).
        state_calibrated_mm: (S, 2) depths each state's fit is backed by (a state's own
            ``calibrated_depth_mm`` in the file, else the model's): a model fitted from one
            state's readings keeps the others' fits and their ranges. The hardness of a state
            is extrapolated (flagged) outside its own range and withheld beyond
            ``HARDNESS_MAX_EXTRAPOLATION`` times its upper end.
        overlaps: ((i, j, letter), ...) state-index pairs that overlap and their letter.
        source: where the model was read from.
    """

    name: str
    state_names: tuple[str, ...]
    labels: tuple[str, ...]
    depth_ranges_mm: np.ndarray
    letters: tuple[str, ...]
    overlap_letters: tuple[str, ...]
    coefficients: tuple[np.ndarray, ...]
    calibrated_depth_mm: np.ndarray
    overlaps: tuple[tuple[int, int, str], ...]
    description: str = ""
    source: str = "<memory>"
    state_calibrated_mm: np.ndarray | None = None
    _table: dict = field(default_factory=dict, compare=False, repr=False)

    def calibrated_mm(self, state: str | int) -> tuple[float, float]:
        """(low, high) depths ``state``'s fit is backed by; -1 (no state): the model's."""
        i = self.index(state) if isinstance(state, str) else int(state)
        cal = self.calibration_table()
        lo, hi = self.calibrated_depth_mm if i < 0 else cal[i]
        return float(lo), float(hi)

    def calibration_table(self) -> np.ndarray:
        """(S, 2) every state's calibrated depths (``state_calibrated_mm``, or the model's)."""
        if self.state_calibrated_mm is not None:
            return np.asarray(self.state_calibrated_mm, np.float64)
        return np.tile(np.asarray(self.calibrated_depth_mm, np.float64), (self.n_states, 1))

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def state_range_mm(self) -> tuple[float, float]:
        """The span of the state table (2-20 mm for the paper)."""
        return float(self.depth_ranges_mm[:, 0].min()), float(self.depth_ranges_mm[:, 1].max())

    @property
    def code_names(self) -> tuple[str, ...]:
        """Name of each ``state_code``: one per state, then one per overlap pair ("a+b")."""
        pairs = tuple(f"{self.state_names[i]}+{self.state_names[j]}" for i, j, _ in self.overlaps)
        return self.state_names + pairs

    def index(self, state: str) -> int:
        """Index of a state by name; SoilModelError naming the valid names otherwise."""
        try:
            return self.state_names.index(state)
        except ValueError:
            raise SoilModelError(
                f"unknown state {state!r} (model {self.name!r} has: {', '.join(self.state_names)})"
            ) from None

    def hardness_kgcm2(self, state: str | int, depth_mm) -> np.ndarray:
        """Raw polynomial value (no clamping) of one state at ``depth_mm``."""
        i = self.index(state) if isinstance(state, str) else int(state)
        return np.polynomial.polynomial.polyval(np.asarray(depth_mm, float), self.coefficients[i])

    def hardness_reported(self, state, depth_mm, max_factor: float | None = None
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hardness (kg/cm^2) as the tool reports it, the one rule :func:`classify` and
        :func:`lunarviz.soil.state_probability.hardness_interval` share: the state's polynomial
        clamped at 0 (a fit's negative values near the surface), NaN (withheld) deeper than
        ``max_factor`` times the upper end of the state's calibrated range
        (:meth:`calibrated_mm`; None: the module's ``HARDNESS_MAX_EXTRAPOLATION``; inf:
        never), NaN where the depth is not finite or the state is -1 (none; withheld beyond
        the model's range).

        Args:
            state: a state name or index, or (n,) indices broadcast against ``depth_mm``.
            depth_mm: (n,) depths, mm.

        Returns:
            (hardness, clamped, withheld): float64 and two bool arrays of depth's shape.
        """
        d = np.asarray(depth_mm, np.float64)
        st = np.broadcast_to(self.index(state) if isinstance(state, str)
                             else np.asarray(state, np.int64), d.shape)
        factor = HARDNESS_MAX_EXTRAPOLATION if max_factor is None else float(max_factor)
        top = np.append(self.calibration_table()[:, 1], self.calibrated_depth_mm[1])
        with np.errstate(invalid="ignore"):  # state -1 reads the last entry: the model's
            withheld = d > factor * top[np.where((st >= 0) & (st < self.n_states), st, -1)]
        # only depths that get a hardness are evaluated: a polynomial at 1e308 mm overflows
        # (numpy's warning would reach the user), and a withheld value is never clamped
        y = np.full(d.shape, np.nan)
        for k, coef in enumerate(self.coefficients):
            sel = (st == k) & ~withheld & np.isfinite(d)
            if sel.any():
                with np.errstate(over="ignore", invalid="ignore"):  # -1e308 mm: NaN below
                    y[sel] = np.polynomial.polynomial.polyval(d[sel], coef)
        y[~np.isfinite(y)] = np.nan
        clamped = y < 0
        y = np.where(clamped, 0.0, y)
        return y, clamped, withheld


def state_zones(model: SoilModel) -> list[tuple[list[tuple[float, float]],
                                                 list[tuple[float, float]]]]:
    """Per state, (alone, shared): the depth intervals (mm) where it is the only candidate and
    where its range overlaps another's (an overlap band, judged on x). For the paper's model
    relatively compacted is ``([(6, 8)], [(5.5, 6), (8, 9.5)])``; ranges that only touch (12,
    16) share nothing. The one wording of the states' depths: the docs' tables, the viewer's
    legend and demo-traverse's clean bands read it. Hand-written: interval differences."""
    R = np.asarray(model.depth_ranges_mm, float)
    out = []
    for s, (lo, hi) in enumerate(R):
        shared = sorted((max(lo, a), min(hi, b)) for k, (a, b) in enumerate(R)
                        if k != s and min(hi, b) > max(lo, a))
        alone, cur = [], lo
        for a, b in shared:
            if a > cur:
                alone.append((float(cur), float(a)))
            cur = max(cur, b)
        if cur < hi:
            alone.append((float(cur), float(hi)))
        out.append((alone, [(float(a), float(b)) for a, b in shared]))
    return out


def zone_text(intervals: list[tuple[float, float]]) -> str:
    """``[(5.5, 6), (8, 9.5)]`` -> ``"5.5-6 and 8-9.5"`` (mm, as the docs write them)."""
    parts = [f"{a:g}-{b:g}" for a, b in intervals]
    return ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1] if parts \
        else ""


MODEL_KEYS = ("name", "description", "calibrated_depth_mm", "states", "overlaps")
STATE_KEYS = ("name", "label", "depth_range_mm", "letter", "overlap_letter", "coefficients",
              "calibrated_depth_mm")
OVERLAP_KEYS = ("states", "letter")


def load_model(path: str | Path | None = None) -> SoilModel:
    """Load a soil model from a TOML file; ``None`` loads the paper's model."""
    if path is None:
        text = resources.files("lunarviz").joinpath("models/paper.toml").read_text("utf-8")
        source = "lunarviz/models/paper.toml"
    else:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise SoilModelError(f"{path}: soil model file not found")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise SoilModelError(f"{path}: not a UTF-8 text file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SoilModelError(f"{source}: unreadable TOML ({e})") from None
    return model_from_dict(data, source=source)


def model_from_dict(data: dict, source: str = "<memory>") -> SoilModel:
    """Build and validate a :class:`SoilModel` from the TOML structure."""

    def fail(msg: str):
        raise SoilModelError(f"{source}: {msg}")

    def no_unknown(table: dict, known: tuple[str, ...], where: str):
        unknown = [k for k in table if k not in known]
        if unknown:  # a misspelt key would otherwise be silently ignored
            fail(
                f"unknown key(s) {', '.join(map(str, unknown))} {where}"
                f"(expected {', '.join(known)})"
            )

    no_unknown(data, MODEL_KEYS, "")
    states = data.get("states")
    if not isinstance(states, list) or not states:
        fail("no [[states]] entries")
    names, labels, ranges, letters, oletters, coeffs = [], [], [], [], [], []
    own_cal: list[list[float] | None] = []

    def depth_pair(v) -> bool:
        return (isinstance(v, list) and len(v) == 2
                and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)
                and v[0] < v[1])
    for k, st in enumerate(states):
        if not isinstance(st, dict):
            fail(f"states[{k}] is not a table")
        no_unknown(st, STATE_KEYS, f"in states[{k}] ")
        name = st.get("name")
        if not isinstance(name, str) or not name:
            fail(f"states[{k}] has no name")
        if name in names:
            fail(f"state {name!r} appears twice")
        rng = st.get("depth_range_mm")
        if (
            not isinstance(rng, list)
            or len(rng) != 2
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in rng)
            or not rng[0] < rng[1]
        ):
            fail(f"state {name!r}: depth_range_mm must be [low, high] with low < high")
        c = st.get("coefficients")
        if (
            not isinstance(c, list)
            or not c
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in c)
        ):
            fail(f"state {name!r}: coefficients must be a non-empty list of finite numbers")
        names.append(name)
        labels.append(str(st.get("label", name.replace("_", " "))))
        ranges.append([float(rng[0]), float(rng[1])])
        letters.append(str(st.get("letter", "")))
        oletters.append(str(st.get("overlap_letter", st.get("letter", ""))))
        coeffs.append(np.asarray(c, dtype=np.float64))
        sc = st.get("calibrated_depth_mm")
        if sc is not None and not depth_pair(sc):
            fail(f"state {name!r}: calibrated_depth_mm must be [low, high] with low < high")
        own_cal.append(None if sc is None else [float(sc[0]), float(sc[1])])
    ranges_a = np.asarray(ranges)
    given = [c for c in own_cal if c is not None]
    default_cal = ([min(c[0] for c in given), max(c[1] for c in given)] if given
                   else [0.0, float(ranges_a.max())])
    cal = data.get("calibrated_depth_mm", default_cal)
    if not depth_pair(cal):
        fail("calibrated_depth_mm must be [low, high]")
    state_cal = (None if not given else
                 np.asarray([c if c is not None else [float(cal[0]), float(cal[1])]
                             for c in own_cal], np.float64))

    overlaps: list[tuple[int, int, str]] = []
    for k, ov in enumerate(data.get("overlaps", [])):
        if isinstance(ov, dict):
            no_unknown(ov, OVERLAP_KEYS, f"in overlaps[{k}] ")
        pair = ov.get("states") if isinstance(ov, dict) else None
        if not isinstance(pair, list) or len(pair) != 2 or not all(p in names for p in pair):
            fail(f"overlaps[{k}]: states must name two states of this model")
        i, j = sorted(names.index(p) for p in pair)
        overlaps.append((i, j, str(ov.get("letter", ""))))
    model_kwargs = dict(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        state_names=tuple(names),
        labels=tuple(labels),
        depth_ranges_mm=ranges_a,
        letters=tuple(letters),
        overlap_letters=tuple(oletters),
        coefficients=tuple(coeffs),
        calibrated_depth_mm=np.asarray(cal, dtype=np.float64),
        state_calibrated_mm=state_cal,
        source=source,
    )
    table, overlaps = _build_table(ranges_a, overlaps, names, fail)
    return SoilModel(overlaps=tuple(overlaps), _table=table, **model_kwargs)


def _popcount(m: np.ndarray) -> np.ndarray:
    m = m.astype(np.int64)
    count = np.zeros(m.shape, np.int64)
    while np.any(m):
        count += m & 1
        m = m >> 1
    return count


def _build_table(ranges: np.ndarray, overlaps, names, fail):
    """Lookup table: breakpoints, a state bitmask per open zone and per breakpoint.

    zone k (0..B) is the open interval (bp[k-1], bp[k]); zone 0 lies below the table and
    zone B above it (extrapolated: nearest state).
    """
    S = len(names)
    bps = np.unique(ranges.ravel())
    lo, hi = ranges[:, 0], ranges[:, 1]

    def states_at(v: float, closed: bool) -> int:
        inside = (lo <= v) & (v <= hi) if closed else (lo < v) & (v < hi)
        return int(sum(1 << i for i in range(S) if inside[i]))

    def nearest(v: float) -> int:
        dist = np.maximum(lo - v, 0) + np.maximum(v - hi, 0)
        return 1 << int(np.argmin(dist))

    zone = np.zeros(len(bps) + 1, np.int64)
    zone[0], zone[-1] = nearest(bps[0] - 1.0), nearest(bps[-1] + 1.0)
    gap = np.zeros(len(bps) + 1, bool)
    gap[0] = gap[-1] = True
    for k in range(1, len(bps)):
        mid = 0.5 * (bps[k - 1] + bps[k])
        m = states_at(mid, closed=False)
        if m == 0:
            m, gap[k] = nearest(mid), True
        zone[k] = m
    point = np.zeros(len(bps), np.int64)
    for k, b in enumerate(bps):
        m = states_at(b, closed=True)
        idx = [i for i in range(S) if m >> i & 1]
        if len(idx) == 2:
            i, j = idx
            if min(hi[i], hi[j]) - max(lo[i], lo[j]) <= 0:  # ranges only touch: deeper wins
                m = 1 << (i if lo[i] > lo[j] else j)
        point[k] = m
    counts = np.concatenate([_popcount(zone), _popcount(point)])
    if counts.max() > 2:
        fail("more than two states overlap at some depth; at most two may")
    # Every two-state zone needs a pair entry (its letter may be given in [[overlaps]]).
    known = {(i, j) for i, j, _ in overlaps}
    for m in np.concatenate([zone, point]):
        idx = [i for i in range(S) if int(m) >> i & 1]
        if len(idx) == 2 and tuple(idx) not in known:
            overlaps.append((idx[0], idx[1], ""))
            known.add(tuple(idx))
    pair_code = {(i, j): S + k for k, (i, j, _) in enumerate(overlaps)}
    return {"bps": bps, "zone": zone, "point": point, "gap": gap, "pair_code": pair_code}, overlaps


def _lookup(model: SoilModel, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """State bitmask per depth and whether the depth lies outside the state table."""
    t = model._table
    bps = t["bps"]
    k = np.searchsorted(bps, depth, side="left")
    on_bp = np.zeros(depth.shape, bool)
    inside = k < len(bps)
    on_bp[inside] = bps[k[inside]] == depth[inside]
    mask = np.where(on_bp, t["point"][np.minimum(k, len(bps) - 1)], t["zone"][k])
    extrap = ~on_bp & t["gap"][k]
    return mask, extrap


@dataclass(frozen=True)
class SoilResult:
    """Per-point soil judgment. n points, S states of ``model``.

    Attributes:
        depth_mm: (n,) the input depth.
        mean_depth_mm: (n,) x of the overlap rule; NaN where it did not run.
        n_neighbours: (n,) neighbours that went into x (0 where the rule did not run).
        condition: (n,) '<U1' judgment-condition letter ('' where invalid).
        state_mask: (n, S) bool, the state(s) assigned.
        state_code: (n,) int16: state index, S + k for overlap pair k, -1 invalid.
        hardness_kgcm2: (n, S) hardness per assigned state, NaN elsewhere (clamped at 0).
        flags: (n,) uint16 bitmask, see ``FLAG_NAMES``.
        model: the soil model used.
    """

    depth_mm: np.ndarray
    mean_depth_mm: np.ndarray
    n_neighbours: np.ndarray
    condition: np.ndarray
    state_mask: np.ndarray
    state_code: np.ndarray
    hardness_kgcm2: np.ndarray
    flags: np.ndarray
    model: SoilModel

    def __len__(self) -> int:
        return len(self.depth_mm)

    @property
    def hardness_mean_kgcm2(self) -> np.ndarray:
        """(n,) mean hardness over the assigned states (NaN where invalid)."""
        return _nan_reduce(np.nanmean, self.hardness_kgcm2)

    @property
    def hardness_lo_kgcm2(self) -> np.ndarray:
        return _nan_reduce(np.nanmin, self.hardness_kgcm2)

    @property
    def hardness_hi_kgcm2(self) -> np.ndarray:
        return _nan_reduce(np.nanmax, self.hardness_kgcm2)

    def states_of(self, i: int) -> list[str]:
        """State names of point ``i``, looser first."""
        return [self.model.state_names[s] for s in np.flatnonzero(self.state_mask[i])]

    def state_names_joined(self) -> np.ndarray:
        """(n,) object array: state name, or two names joined by '+', '' where invalid."""
        names = np.array(self.model.code_names + ("",), dtype=object)
        return names[self.state_code]

    def point(self, i: int) -> dict:
        """One point as a plain dict (the ``lunarviz hardness --json`` object)."""
        states = self.states_of(i)
        idx = [self.model.index(s) for s in states]
        x = self.mean_depth_mm[i]
        return {
            "depth_mm": float(self.depth_mm[i]),
            "mean_depth_mm": None if not np.isfinite(x) else float(x),
            "n_neighbours": int(self.n_neighbours[i]),
            "condition": str(self.condition[i]),
            "states": states,
            "hardness_kgcm2": {s: float(self.hardness_kgcm2[i, k]) for s, k in zip(states, idx)},
            "hardness_kpa": {
                s: float(self.hardness_kgcm2[i, k] * KPA_PER_KGCM2) for s, k in zip(states, idx)
            },
            "flags": flag_names(self.flags[i]),
            "model": self.model.name,
        }


def _nan_reduce(fn, a: np.ndarray) -> np.ndarray:
    out = np.full(a.shape[0], np.nan)
    ok = np.isfinite(a).any(axis=1)
    if ok.any():
        out[ok] = fn(a[ok], axis=1)
    return out


def overlap_mean_depth(
    depth_mm: np.ndarray,
    xy_mm: np.ndarray,
    query: np.ndarray,
    neighbour_mask: np.ndarray | None = None,
    radius_mm: float = 200.0,
    n_neighbours: int = 10,
    rng: np.random.Generator | int | None = 0,
    return_indices: bool = False,
    max_candidates: int = 100_000,
):
    """x of the overlap rule for the points ``query`` (indices): mean depth of the point and up
    to ``n_neighbours`` random other points within ``radius_mm`` on the plane.

    Where a point has at most ``n_neighbours`` eligible neighbours, all of them are used (the
    paper's sample 13 had one). Where it has more, ``n_neighbours`` distinct ones are drawn
    uniformly over the disc's area (a uniform location in the disc, then a uniform point of the
    20 mm grid cell holding it; draws outside the disc or repeated are rejected), as the paper
    picks "ten random points" in a region, not biased toward densely matched patches. Above
    ``max_candidates`` eligible points a uniform random subset of that size serves as the
    candidates (a 200 mm circle then still holds thousands). This sampling is written here
    because no library offers it; the KD-tree (the few-neighbour case) is scipy's.

    Returns:
        x: (m,) mean depth; count: (m,) neighbours used; with ``return_indices`` also
        idx: (m, n_neighbours) indices of the neighbours used, -1 padded.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(rng)
    query = np.asarray(query, dtype=np.int64)
    m, k = len(query), int(n_neighbours)
    x = depth_mm[query].astype(np.float64).copy()
    count = np.zeros(m, np.int64)
    chosen = np.full((m, max(k, 0)), -1, np.int64)

    def done():
        return (x, count, chosen) if return_indices else (x, count)

    eligible = np.isfinite(depth_mm)
    if neighbour_mask is not None:
        eligible &= np.asarray(neighbour_mask, bool)
    cand = np.flatnonzero(eligible)
    if m == 0 or len(cand) == 0 or k <= 0:
        return done()
    if len(cand) > max_candidates:
        cand = np.sort(rng.choice(cand, max_candidates, replace=False))
    cxy = xy_mm[cand]
    q_xy = xy_mm[query]
    tree = cKDTree(cxy, balanced_tree=False)
    # k + 2 nearest within the radius: the point itself may be among them.
    dist, nn = tree.query(q_xy, k=k + 2, distance_upper_bound=radius_mm, workers=-1)
    found = np.isfinite(dist)
    nn_global = np.where(found, cand[np.minimum(nn, len(cand) - 1)], -1)
    not_self = found & (nn_global != query[:, None])
    n_found = not_self.sum(axis=1)
    few = np.flatnonzero(n_found <= k)
    if len(few):
        # all neighbours, packed to the left (stable sort keeps their order)
        order = np.argsort(~not_self[few], axis=1, kind="stable")[:, :k]
        picked = np.take_along_axis(np.where(not_self[few], nn_global[few], -1), order, axis=1)
        chosen[few] = picked
    many = np.flatnonzero(n_found > k)
    if len(many):
        cell = radius_mm / 10.0
        origin = cxy.min(axis=0)
        ij = np.floor((cxy - origin) / cell).astype(np.int64)
        ny = int(ij[:, 1].max()) + 1
        nx = int(ij[:, 0].max()) + 1
        keys = ij[:, 0] * ny + ij[:, 1]
        order = np.argsort(keys, kind="stable")
        uniq, start, cnt = np.unique(keys[order], return_index=True, return_counts=True)
        draws = 3 * k
        r = radius_mm * np.sqrt(rng.random((len(many), draws)))
        theta = rng.random((len(many), draws)) * (2 * np.pi)
        qx, qy = q_xy[many, 0:1], q_xy[many, 1:2]
        ix = np.floor((qx + r * np.cos(theta) - origin[0]) / cell).astype(np.int64)
        iy = np.floor((qy + r * np.sin(theta) - origin[1]) / cell).astype(np.int64)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        lkey = np.where(inside, ix * ny + iy, 0)
        if nx * ny <= 4_000_000:  # dense cell table: one gather per draw
            start_d = np.zeros(nx * ny, np.int64)
            cnt_d = np.zeros(nx * ny, np.int64)
            start_d[uniq], cnt_d[uniq] = start, cnt
            c_start, c_cnt = start_d[lkey], cnt_d[lkey]
        else:  # sparse: binary search among the occupied cells
            pos = np.minimum(np.searchsorted(uniq, lkey), len(uniq) - 1)
            c_start, c_cnt = start[pos], np.where(uniq[pos] == lkey, cnt[pos], 0)
        hit = inside & (c_cnt > 0)
        pick = c_start + (rng.random(lkey.shape) * c_cnt).astype(np.int64)
        g = cand[order[np.minimum(pick, len(order) - 1)]]
        dx, dy = xy_mm[g, 0] - qx, xy_mm[g, 1] - qy
        ok = hit & (dx * dx + dy * dy <= radius_mm * radius_mm)
        ok &= g != query[many, None]
        # drop repeats: sort each row, mark later copies, map back to draw order
        srt = np.argsort(np.where(ok, g, -1), axis=1, kind="stable")
        gs = np.take_along_axis(np.where(ok, g, -1), srt, axis=1)
        first = np.ones_like(ok)
        first[:, 1:] = gs[:, 1:] != gs[:, :-1]
        uniq_mask = np.empty_like(ok)
        np.put_along_axis(uniq_mask, srt, first, axis=1)
        ok &= uniq_mask
        ok &= np.cumsum(ok, axis=1) <= k  # the first k valid draws
        order2 = np.argsort(~ok, axis=1, kind="stable")[:, :k]
        chosen[many] = np.take_along_axis(np.where(ok, g, -1), order2, axis=1)
    valid = chosen >= 0
    count = valid.sum(axis=1)
    total = np.where(valid, depth_mm[np.maximum(chosen, 0)], 0.0).sum(axis=1)
    x = (x + total) / (1 + count)
    return done()


def implausible_depth(
    depth_mm,
    model: SoilModel | None = None,
    rough_limit_mm: float = ROUGH_GROUND_MM,
    depth_factor: float = IMPLAUSIBLE_DEPTH_FACTOR,
) -> np.ndarray:
    """Which depths are physically impossible for a rut (finite ones only; NaN is "invalid").

    Args:
        depth_mm: (n,) signed depth, mm (positive below the ground).
        model: the soil model whose ``calibrated_depth_mm`` upper end sets the scale (default:
            the paper's, 27.5 mm).
        rough_limit_mm: a point higher than this above the ground plane (depth below
            ``-rough_limit_mm``) is not on the ground; None or inf disables the test.
        depth_factor: a point deeper than ``depth_factor`` x the calibrated range's upper end
            is not in a rut; None or inf disables the test.

    Returns:
        (n,) bool.
    """
    model = model or load_model()
    d = np.atleast_1d(np.asarray(depth_mm, dtype=np.float64))
    out = np.zeros(d.shape, bool)
    finite = np.isfinite(d)
    if depth_factor is not None and np.isfinite(depth_factor):
        out |= finite & (d > float(depth_factor) * float(model.calibrated_depth_mm[1]))
    if rough_limit_mm is not None and np.isfinite(rough_limit_mm):
        out |= finite & (d < -float(rough_limit_mm))
    return out


def classify(
    depth_mm,
    xy_mm=None,
    neighbour_mask=None,
    model: SoilModel | None = None,
    radius_mm: float = 200.0,
    n_neighbours: int = 10,
    rng: np.random.Generator | int | None = 0,
    mean_depth_mm=None,
    rough_limit_mm: float | None = ROUGH_GROUND_MM,
    implausible_factor: float | None = IMPLAUSIBLE_DEPTH_FACTOR,
    hardness_max_factor: float | None = HARDNESS_MAX_EXTRAPOLATION,
) -> SoilResult:
    """Judge soil state(s) and hardness for every depth.

    Args:
        depth_mm: (n,) signed rut depth, mm (positive below the ground).
        xy_mm: (n, 2) coordinates on the ground plane, mm, for the overlap rule's circle.
            Without it (and without ``mean_depth_mm``) an overlap point's x is its own depth.
        neighbour_mask: (n,) bool, points that may serve as neighbours (e.g. rut points).
        model: the soil model (default: the paper's).
        radius_mm, n_neighbours: the overlap rule's circle and sample size.
        rng: seed or generator for the random neighbours.
        mean_depth_mm: (n,) x given directly (e.g. from neighbour depths a user typed);
            overrides the neighbour search. A NaN or implausible x counts as no neighbours
            (x is the point's own depth, ``FLAG_NO_NEIGHBOURS``).
        rough_limit_mm, implausible_factor: the limits of :func:`implausible_depth`; such
            depths get state -1, no condition, hardness NaN and ``FLAG_IMPLAUSIBLE`` (None
            disables a limit).
        hardness_max_factor: no hardness (NaN, ``FLAG_HARDNESS_WITHHELD``) where the
            effective depth exceeds this factor times the calibrated range's upper end (None
            disables it).

    Returns:
        A :class:`SoilResult`.
    """
    model = model or load_model()
    depth = np.atleast_1d(np.asarray(depth_mm, dtype=np.float64))
    n, S = len(depth), model.n_states
    nonfinite = ~np.isfinite(depth)
    implausible = implausible_depth(depth, model, rough_limit_mm, implausible_factor)
    invalid = nonfinite | implausible  # judged alike: nothing is judged
    dsafe = np.where(invalid, 0.0, depth)
    flags = np.zeros(n, np.uint16)
    flags[nonfinite] |= FLAG_INVALID
    flags[implausible] |= FLAG_IMPLAUSIBLE
    # An invalid or impossible depth is nobody's neighbour (the search sees dsafe, where
    # they read 0 mm).
    if neighbour_mask is not None:
        neighbour_mask = np.broadcast_to(np.asarray(neighbour_mask, bool), (n,)) & ~invalid
    elif invalid.any():
        neighbour_mask = ~invalid

    mask, extrap = _lookup(model, dsafe)
    flags[extrap & ~invalid] |= FLAG_STATE_EXTRAPOLATED
    cnt = _popcount(mask)
    over = np.flatnonzero((cnt == 2) & ~invalid)

    x_all = np.full(n, np.nan)
    n_nb = np.zeros(n, np.int64)
    if len(over):
        if mean_depth_mm is not None:
            x = np.broadcast_to(np.asarray(mean_depth_mm, np.float64), (n,))[over]
            # a given x that is no depth (NaN, or impossible like the point's own depth would
            # be) leaves the point with its own depth, as if it had no neighbours
            no_x = ~np.isfinite(x) | implausible_depth(x, model, rough_limit_mm,
                                                        implausible_factor)
            x = np.where(no_x, dsafe[over], x)
            c = np.where(no_x, 0, -1)
        elif xy_mm is not None:
            xy = np.asarray(xy_mm, dtype=np.float64).reshape(n, 2)
            x, c = overlap_mean_depth(dsafe, xy, over, neighbour_mask, radius_mm, n_neighbours, rng)
        else:
            x, c = dsafe[over].copy(), np.zeros(len(over), np.int64)
        x_all[over] = x
        n_nb[over] = np.maximum(c, 0)
        flags[over] |= FLAG_OVERLAP_RULE
        flags[over[c == 0]] |= FLAG_NO_NEIGHBOURS
        mx, _ = _lookup(model, np.where(np.isfinite(x), x, dsafe[over]))
        final = mx & mask[over]
        empty = final == 0
        if empty.any():
            cand = mask[over][empty]
            lo_bit = cand & -cand  # lowest set bit: the looser state (lower index)
            hi_bit = cand ^ lo_bit
            # Deeper than the band -> the looser candidate (lower index), else the firmer one.
            i_lo = np.log2(lo_bit).astype(int)
            i_hi = np.log2(hi_bit).astype(int)
            centre = 0.5 * (
                np.maximum(model.depth_ranges_mm[i_lo, 0], model.depth_ranges_mm[i_hi, 0])
                + np.minimum(model.depth_ranges_mm[i_lo, 1], model.depth_ranges_mm[i_hi, 1])
            )
            final[empty] = np.where(x[empty] > centre, lo_bit, hi_bit)
            flags[over[empty]] |= FLAG_MEAN_OUTSIDE
        mask = mask.copy()
        mask[over] = final

    state_mask = ((mask[:, None] >> np.arange(S)) & 1).astype(bool)
    state_mask[invalid] = False
    n_assigned = state_mask.sum(axis=1)

    # State code and condition letter.
    code = np.full(n, -1, np.int16)
    single = n_assigned == 1
    code[single] = np.argmax(state_mask[single], axis=1)
    letters = np.array(model.letters, dtype="<U1")
    oletters = np.array(model.overlap_letters, dtype="<U1")
    condition = np.full(n, "", dtype="<U1")
    ran = np.zeros(n, bool)
    ran[over] = True
    condition[single & ~ran] = letters[code[single & ~ran]]
    condition[single & ran] = oletters[code[single & ran]]
    pair_code = model._table["pair_code"]
    pair_letter = {(i, j): letter for i, j, letter in model.overlaps}
    for (i, j), pc in pair_code.items():
        sel = (n_assigned == 2) & state_mask[:, i] & state_mask[:, j]
        code[sel] = pc
        condition[sel] = pair_letter[(i, j)][:1]

    # Hardness at the effective depth (x where the overlap rule ran).
    h_eff = np.where(ran, np.where(np.isfinite(x_all), x_all, dsafe), dsafe)
    hard = np.full((n, S), np.nan)
    factor = math.inf if hardness_max_factor is None else float(hardness_max_factor)
    for s in range(S):  # each state's hardness against its own calibrated range
        sel = np.flatnonzero(state_mask[:, s])
        y, neg, withheld = model.hardness_reported(s, h_eff[sel], factor)
        lo_cal, hi_cal = model.calibrated_mm(s)
        flags[sel[neg]] |= FLAG_HARDNESS_CLAMPED
        flags[sel[withheld]] |= FLAG_HARDNESS_WITHHELD
        flags[sel[(h_eff[sel] < lo_cal) | (h_eff[sel] > hi_cal)]] |= FLAG_HARDNESS_EXTRAPOLATED
        hard[sel, s] = y

    return SoilResult(
        depth_mm=depth,
        mean_depth_mm=x_all,
        n_neighbours=n_nb,
        condition=condition,
        state_mask=state_mask,
        state_code=code,
        hardness_kgcm2=hard,
        flags=flags,
        model=model,
    )
