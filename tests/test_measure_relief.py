"""Rut-floor depth on relief: the depth reference rests on the ground past the rut's berm.

A synthetic height field with exact truth (seen from straight above, as in test_terrain.py):
35 mm of metre-scale undulation and a slope, one rut 10 mm deep, and beside it a raised band
like the one measured beside the ruts of bench_terrain's relief scenes (the berm, spread by
the matcher's window: +0.6 mm 25 mm past the edge, +0.2 mm 45 mm past it; docs/measured.md,
"Rut-floor depth on relief"). The run's ground model is a surface refitted finer with the rut
left out, as the rut finder's detail pass does, then refined on the ring beside the rut, as
the reconstruction does.
"""

from __future__ import annotations

import numpy as np
from test_terrain import _scene

from lunarviz.ground.measure import BERM_MM, past_berm, refine_beside_ruts
from lunarviz.ground.terrain import TerrainConfig, fit_terrain, refine_terrain

DEPTH = 10.0


def _relief(x, y):
    return 0.03 * x + 20 * np.sin(2 * np.pi * y / 1500) + 15 * np.cos(2 * np.pi * x / 1800)


def _rut(x):
    s = np.abs(x)
    return np.where(s < 55, DEPTH, np.where(s < 75, DEPTH * (75 - s) / 20, 0.0))


def _berm(x, height=0.8):
    s = np.abs(x)
    return np.where(s > 75, height * np.exp(-(((s - 85) / 30) ** 2)), 0.0)


def test_rut_floor_depth_on_relief_is_taken_below_the_ground_past_the_berm():
    P, sig, grid, plane, x, y = _scene(lambda x, y: _relief(x, y) - _rut(x) + _berm(x),
                                       noise=0.2)
    cfg = TerrainConfig()
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "surface", cfg, grid)
    assert fit.model.kind == "surface"
    detail = refine_terrain(fit.model, P, sig, fit.ground & (np.abs(x) > 160), cfg,
                            smooth_mm=200.0, stat="detail")
    ring = (np.abs(x) > 100) & (np.abs(x) < 250)  # the ring starts 25 mm past the edge
    rut = np.abs(x) < 75
    floor = np.abs(x) < 50
    # the band: ring points within BERM_MM of the rut's points (the last at |x| = 67.5 mm on
    # the 7.5 mm grid) are left out, the rest kept
    past = past_berm(P, ring, rut, plane)
    assert not past[ring & (np.abs(x) < 67.5 + BERM_MM - 2)].any()
    assert past[ring & (np.abs(x) > 67.5 + BERM_MM + 2)].all()
    # the whole ring: the surface takes the band's rise across the rut (the depth over-read)
    whole = np.median(refine_terrain(detail, P, sig, ring, cfg).depth_mm(P[floor])) - DEPTH
    assert whole > 0.18
    # past the berm: within 0.15 mm of the exact depth
    ref = refine_beside_ruts(detail, P, sig, ring, rut, cfg)
    assert ref.stats["refined"]["points"] == int(past_berm(P, ring, rut, detail.plane).sum())
    assert abs(np.median(ref.depth_mm(P[floor])) - DEPTH) < 0.15


def _raised(x, height=0.6):
    """The ring's raised band as the bench scenes show it (berm and the matcher's window):
    +``height`` at the rut's edge (|x| = 75 mm), fading linearly to 0 at 60 mm past it."""
    s = np.abs(x) - 75
    return np.where(s > 0, height * np.clip(1 - s / 60, 0, 1), 0.0)


def test_rut_floor_bridge_rests_on_the_ring_not_on_a_sagging_finder_surface():
    """The finder's surface sags into the rut (on bench_terrain's relief scenes 0.1-0.34 mm
    below the true surface over the ruts, 0.1-0.2 mm within 45 mm of them): here 0.5 mm at the
    rut's axis. Refined on the ring, the reference over the floor must be the ring's bridge:
    within 0.06 mm of the exact depth (the pull toward the finder's nodes and the 45 mm band
    of before left -0.12 mm)."""
    import dataclasses

    P, sig, grid, plane, x, y = _scene(lambda x, y: _relief(x, y) - _rut(x) + _raised(x),
                                       noise=0.2)
    cfg = TerrainConfig()
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "surface", cfg, grid)
    detail = refine_terrain(fit.model, P, sig, fit.ground & (np.abs(x) > 160), cfg,
                            smooth_mm=200.0, stat="detail")
    g = detail.grid
    xs = g.x0 + g.cells[0] * np.arange(g.h.shape[1])
    sag = dataclasses.replace(g, h=g.h - 0.5 * np.exp(-(xs[None, :] / 150.0) ** 2))
    finder = dataclasses.replace(detail, grid=sag)
    ring = (np.abs(x) > 100) & (np.abs(x) < 300)
    rut = np.abs(x) < 75
    floor = np.abs(x) < 50
    assert np.median(finder.depth_mm(P[floor])) - DEPTH < -0.4  # the sag is there
    ref = refine_beside_ruts(finder, P, sig, ring, rut, cfg)
    assert abs(np.median(ref.depth_mm(P[floor])) - DEPTH) < 0.06
