"""The shortest track where the view is shorter than a track (lunarviz.rutfinding.geometry.
track_min_length): a narrow camera's footprint (a Mastcam-Z 63 mm view is ~0.48 m long at
2.7 m) can never hold the 600 mm a track needs in a wide view, so a track crossing all of it
counts."""

from __future__ import annotations

import dataclasses

import numpy as np

from lunarviz.rutfinding.geometry import RutFindConfig, track_min_length


def _view(length_mm: float, width_mm: float, n: int = 20000) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.column_stack([rng.uniform(0, width_mm, n), rng.uniform(0, length_mm, n)])


def test_a_wide_view_keeps_the_configured_length():
    cfg = RutFindConfig()
    assert track_min_length(cfg, _view(4000.0, 3000.0), np.array([0.0, 1.0])) == 600.0
    assert track_min_length(cfg, np.zeros((0, 2)), np.array([0.0, 1.0])) == 600.0


def test_a_narrow_view_asks_for_most_of_its_extent_along_the_track():
    cfg = RutFindConfig()
    # 480 mm along the track's axis (y), 480 across: 0.8 x 470 (1st-99th percentile)
    got = track_min_length(cfg, _view(480.0, 480.0), np.array([0.0, 1.0]))
    assert abs(got - 0.8 * 0.98 * 480.0) < 3.0, got
    # along the long side of a 300 x 1000 mm view: the configured 600 is shorter than 0.8 x 980
    assert track_min_length(cfg, _view(1000.0, 300.0), np.array([0.0, 1.0])) == 600.0
    # across it: 0.8 x 294
    assert abs(track_min_length(cfg, _view(1000.0, 300.0), np.array([1.0, 0.0])) - 235.2) < 3
    # the share is a setting; it never lengthens the configured minimum
    half = dataclasses.replace(cfg, view_span=0.5)
    assert abs(track_min_length(half, _view(480.0, 480.0), np.array([0.0, 1.0])) - 235.2) < 3
    long = dataclasses.replace(cfg, view_span=5.0)
    assert track_min_length(long, _view(480.0, 480.0), np.array([0.0, 1.0])) == 600.0
