"""The straightedge along a compact hollow (lunarviz.rutfinding.straightedge): a bowl lies
below the ground beyond both its ends; a gap between two raised slabs, with the sand going on
at the floor's level along it, does not. Exact synthetic grids (1 mm per pixel)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lunarviz.rutfinding.straightedge import lengthwise_dip

N = 400  # grid side, px = mm


def _grid():
    y, x = np.mgrid[0:N, 0:N].astype(np.float64)
    xy = np.dstack([x, y])
    return x, y, xy


def _shape(comp, xy):
    q = xy[comp]
    mu = q.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((q - mu).T))
    major = vecs[:, 1]
    t = (q - mu) @ major
    lo, hi = np.percentile(t, [1, 99])
    return mu, major, (lo, hi), comp.sum() / (hi - lo)


def test_a_closed_bowl_is_below_the_straightedge_by_its_depth():
    x, y, xy = _grid()
    r = np.hypot((x - 200) / 60.0, (y - 200) / 30.0)  # an elliptical bowl 120 x 60 mm
    depth = np.where(r < 1, 20.0 * (1 - r**2), 0.0)  # 20 mm deep at the centre
    comp = depth > 2.0
    mu, major, span, width = _shape(comp, xy)
    dip = lengthwise_dip(comp, xy, depth, mu, major, span, width, np.zeros_like(comp))
    floor = float(np.median(depth[comp]))
    assert dip == pytest.approx(floor, abs=0.5)


def test_a_gap_between_slabs_is_open_along_it():
    x, y, xy = _grid()
    depth = np.where(np.abs(x - 200) < 30, 0.0, -40.0)  # slabs 40 mm up either side of the gap
    comp = (np.abs(x - 200) < 30) & (np.abs(y - 200) < 60)  # where the model dipped
    mu, major, span, width = _shape(comp, xy)
    assert abs(major[1]) > 0.99  # along the gap
    dip = lengthwise_dip(comp, xy, depth, mu, major, span, width, np.zeros_like(comp))
    assert abs(dip) < 0.5
    # ... and against the slabs across it, the same gap is 40 mm deep: the straightedge
    # across would call it a hollow (which the smooth model does)
    across = np.array([-major[1], major[0]])
    q = xy[comp] - mu
    t = q @ across
    wide = lengthwise_dip(comp, xy, depth, mu, across, (t.min(), t.max()), 120.0,
                          np.zeros_like(comp))
    assert wide == pytest.approx(40.0, abs=0.5)


def test_pixels_left_out_and_the_view_edge():
    x, y, xy = _grid()
    r = np.hypot((x - 200) / 60.0, (y - 200) / 30.0)
    depth = np.where(r < 1, 20.0 * (1 - r**2), 0.0)
    comp = depth > 2.0
    mu, major, span, width = _shape(comp, xy)
    # one end in a track (excluded, as the finder excludes other ruts): the other end decides
    track = x > 270
    deep = np.where(track, 30.0, depth)
    assert lengthwise_dip(comp, xy, deep, mu, major, span, width, track) == pytest.approx(
        float(np.median(depth[comp])), abs=0.5)
    # nothing matched beyond either end: unknown
    blind = np.where(comp, depth, np.nan)
    assert math.isnan(lengthwise_dip(comp, xy, blind, mu, major, span, width,
                                     np.zeros_like(comp)))
