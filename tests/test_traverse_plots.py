"""The traverse pictures (lunarviz.batch.plots) on a table built to the contract: stations where
they are, coloured by their hardness, profile on the distance axis, atomic writes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pyarrow as pa
import pytest

from lunarviz.batch import plots

STATES = ("loose", "relatively_loose", "natural", "relatively_compacted", "compacted", "none")


def contract_table(rows: list[dict]) -> pa.Table:
    """A traverse table with the contract's columns, in order; missing values filled as a failed
    or rut-less row carries them (NaN, "", 0)."""
    f64 = ["x_m", "y_m", "heading_deg", "distance_m", "depth_median_mm", "depth_p95_mm",
           "depth_sigma_mm", *(f"share_{s}" for s in STATES), "hardness_median_kgcm2",
           "hardness_lo_kgcm2", "hardness_hi_kgcm2", "reconstruct_s"]
    cols: dict[str, tuple] = {
        "session": (pa.string(), ""), "station": (pa.int64(), 0),
        "x_m": None, "y_m": None, "heading_deg": None, "time": (pa.string(), ""),
        "distance_m": None, "status": (pa.string(), "done"), "error": (pa.string(), ""),
        "verdict": (pa.string(), "ok"), "verdict_reasons": (pa.string(), ""),
        "rut_id": (pa.int32(), 0), "rut_kind": (pa.string(), ""), "n_points": (pa.int64(), 0),
        "depth_median_mm": None, "depth_p95_mm": None, "depth_sigma_mm": None,
        **{f"share_{s}": None for s in STATES},
        "hardness_median_kgcm2": None, "hardness_lo_kgcm2": None, "hardness_hi_kgcm2": None,
        "n_points_total": (pa.int64(), 0), "reconstruct_s": None,
    }
    arrays, names = [], []
    for name, spec in cols.items():
        typ, default = (pa.float64(), math.nan) if name in f64 else spec
        arrays.append(pa.array([r.get(name, default) for r in rows], type=typ))
        names.append(name)
    return pa.Table.from_arrays(arrays, names=names)


def rut(station, rut_id, h, depth, **kw):
    return dict(station=station, session=f"st{station:02d}", rut_id=rut_id, rut_kind="track",
                n_points=500, hardness_median_kgcm2=h, hardness_lo_kgcm2=h - 0.05,
                hardness_hi_kgcm2=h + 0.1, depth_median_mm=depth, depth_p95_mm=depth + 2.0, **kw)


# 5 stations along an L: two ruts, one doubtful, one failed, one without a rut, one ok
POSES = [(0.0, 0.0, 0.0), (0.0, 4.0, 0.0), (0.0, 8.0, 90.0), (3.0, 8.0, 90.0), (6.0, 8.0, 90.0)]


def table_rows():
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.array(POSES)[:, :2], axis=0).T))])
    pose = [dict(x_m=x, y_m=y, heading_deg=hd, distance_m=d) for (x, y, hd), d in zip(POSES, dist)]
    return [
        rut(0, 1, 0.60, 17.0, **pose[0]), rut(0, 2, 0.50, 16.0, **pose[0]),
        rut(1, 1, 0.40, 10.0, verdict="doubtful", **pose[1]),
        dict(station=2, session="st02", status="failed", verdict="failed",
             error="bad image", **pose[2]),
        dict(station=3, session="st03", **pose[3]),  # done, no rut
        rut(4, 1, 0.20, 4.0, **pose[4]),
    ]


@pytest.fixture(scope="module")
def stations():
    return plots.summarise(contract_table(table_rows()))


def test_summary_groups_rows_by_station(stations):
    assert [s.station for s in stations] == [0, 1, 2, 3, 4]
    assert stations[0].hardness_kgcm2 == pytest.approx(0.55)  # median of its two ruts
    assert stations[1].verdict == "doubtful" and stations[2].failed
    assert math.isnan(stations[2].hardness_kgcm2) and math.isnan(stations[3].hardness_kgcm2)
    x, label = plots.along_axis(stations)
    np.testing.assert_allclose(x, [0, 4, 8, 11, 14])
    assert label.startswith("distance")


def test_a_depression_does_not_move_the_station_hardness():
    rows = table_rows()
    rows.insert(2, rut(0, 3, 0.10, 6.0) | {"rut_kind": "depression"})  # a crater at station 0
    st = plots.summarise(contract_table(rows))
    assert st[0].hardness_kgcm2 == pytest.approx(0.55)  # its two tracks
    assert list(st[0].rut_kind) == ["track", "track", "depression"]
    only = [rut(0, 1, 0.10, 6.0) | {"rut_kind": "depression"}]
    assert plots.summarise(contract_table(only))[0].hardness_kgcm2 == pytest.approx(0.10)


def test_profile_falls_back_to_station_index():
    rows = table_rows()
    rows[2]["distance_m"] = math.nan  # station 1: one unknown distance: the index for all
    x, label = plots.along_axis(plots.summarise(contract_table(rows)))
    np.testing.assert_array_equal(x, [0, 1, 2, 3, 4])
    assert label == "station"


@pytest.mark.parametrize("span, length", [(37.0, 5.0), (14.0, 2.0), (0.3, 0.05), (1e4, 2000.0)])
def test_scale_bar_length(span, length):
    assert plots.nice_length(span) == pytest.approx(length)


def test_map_colours_each_station_by_its_hardness(stations, tmp_path):
    """The map's pixel at each station's (x, y) has the colour map's colour of that station's
    hardness; the failed station is red; the rut-less one is white inside."""
    from matplotlib import colormaps

    fig = plots.map_figure(stations)
    path = plots._save(fig, tmp_path / "map.png")
    img = cv2.imread(str(path))[:, :, ::-1].astype(float)
    ax = fig.axes[0]
    assert fig.dpi == plots.DPI  # figure and PNG pixels agree
    norm = next(c for c in ax.collections if c.get_array() is not None).norm
    hs = [0.55, 0.40, 0.20]
    assert (norm.vmin, norm.vmax) == pytest.approx((0.20, 0.55))
    for s, h in zip((stations[0], stations[1], stations[4]), hs):
        u, v = ax.transData.transform((s.x_m, s.y_m))
        rgb = img[int(round(img.shape[0] - v)), int(round(u))]
        want = np.array(colormaps[plots.HARDNESS_CMAP](norm(h))[:3]) * 255
        assert np.abs(rgb - want).max() < 12, (s.station, rgb, want)
    u, v = ax.transData.transform((stations[2].x_m, stations[2].y_m))
    rgb = img[int(round(img.shape[0] - v)), int(round(u))]
    assert rgb[0] > 150 and rgb[1] < 90 and rgb[2] < 90  # failed: red X
    u, v = ax.transData.transform((stations[3].x_m, stations[3].y_m))
    assert img[int(round(img.shape[0] - v)), int(round(u))].min() > 240  # hollow


def test_write_plots_writes_both_pngs_atomically(tmp_path):
    table = contract_table(table_rows())
    (tmp_path / plots.MAP_NAME).write_bytes(b"old")
    paths = plots.write_plots(table, tmp_path)
    assert [p.name for p in paths] == [plots.PROFILE_NAME, plots.MAP_NAME]
    for p in paths:
        img = cv2.imread(str(p))
        assert img is not None and img.shape[0] > 500 and img.shape[1] > 700
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [plots.PROFILE_NAME, plots.MAP_NAME])  # no temporary file left


def test_profile_points_at_their_distance(stations):
    """Each rut's hardness marker sits at its station's distance (ruts of one station side by
    side within 2 % of the span) and at its median."""
    fig = plots.profile_figure(stations)
    ax_h = fig.axes[0]
    pts = np.concatenate([ln.get_xydata() for ln in ax_h.lines if ln.get_marker() == "o"])
    want = np.array([[0, 0.60], [0, 0.50], [4, 0.40], [14, 0.20]])
    for x, y in want:
        d = np.abs(pts[:, 0] - x) + 100 * np.abs(pts[:, 1] - y)
        assert d.min() < 0.02 * 14
    assert len(pts) == len(want)


def test_map_without_positions(tmp_path):
    rows = [dict(station=0, session="a"), rut(1, 1, 0.3, 8.0)]
    paths = plots.write_plots(contract_table(rows), tmp_path)
    assert all(p.stat().st_size > 1000 for p in paths)


def test_a_long_traverse_in_any_row_order(tmp_path):
    """500 stations, two tracks each, rows shuffled: each station gathers its own rows (its
    hardness is the median of its two tracks), and both pictures are drawn."""
    rng = np.random.default_rng(5)
    n = 500
    h = rng.uniform(0.1, 0.9, (n, 2))
    rows = [rut(i, k + 1, float(h[i, k]), 5.0 + i % 7, x_m=float(i), y_m=float(i % 13),
                heading_deg=45.0, distance_m=float(i)) for i in range(n) for k in range(2)]
    rows = [rows[j] for j in rng.permutation(len(rows))]
    st = plots.summarise(contract_table(rows))
    assert [s.station for s in st] == list(range(n))
    np.testing.assert_allclose([s.hardness_kgcm2 for s in st], h.mean(axis=1))
    assert all(sorted(s.rut_id) == [1, 2] for s in st)
    assert all(p.stat().st_size > 10_000 for p in plots.write_plots(contract_table(rows),
                                                                    tmp_path))
