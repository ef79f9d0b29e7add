"""The ground model (lunarviz.ground.terrain, .rocks) on synthetic height fields with exact
truth.

Each field is seen from straight above (the left camera at the origin, the ground 2 m away
along +z), sampled on a regular grid that is also the "image" grid, with Gaussian depth
noise of a stated sigma (the matcher's): relief far above the noise (a slope with metre-scale
undulation, a cambered road), rocks beside a rut, and flat rocks covering most of a close
view, as on the Mars 2020 Mastcam-Z pair (sand between two large plates).
"""

from __future__ import annotations

import numpy as np
import pytest

from lunarviz.ground.plane import Plane
from lunarviz.ground.rocks import ImageGrid, envelope
from lunarviz.ground.terrain import TerrainConfig, fit_terrain, ground_inliers, refine_terrain

H = 2000.0  # the camera's height above the ground, mm


def _scene(height, nx=160, ny=120, cell=7.5, noise=0.3, seed=0):
    """Points of the height field ``height(x, y)`` (mm above the plane z = H), their grid,
    sigma and the plane (normal toward the camera)."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:ny, 0:nx]
    x, y = (xs - nx / 2) * cell, (ys - ny / 2) * cell
    hgt = height(x, y)
    P = np.dstack([x, y, H - hgt + rng.normal(0, noise, hgt.shape)]).reshape(-1, 3)
    grid = ImageGrid(ys.ravel(), xs.ravel(), (ny, nx), np.full(nx * ny, cell * cell))
    plane = Plane(np.array([0.0, 0.0, -1.0]), H, np.ones(len(P), bool), 0.0, len(P), 2.0)
    return P, np.full(len(P), noise), grid, plane, x.ravel(), y.ravel()


def _ruts(x, y, depth=20.0, centres=(-300.0, 300.0)):
    """Two wheel ruts along y: 110 mm flat floor, 20 mm linear walls (150 mm wide)."""
    d = np.zeros_like(x)
    for c in centres:
        s = np.abs(x - c)
        d = np.maximum(d, np.where(s < 55, depth, np.where(s < 75, depth * (75 - s) / 20, 0)))
    return d


def _undulation(x, y):
    """A 5 % slope and 25 + 15 mm of metre-scale undulation: 80 mm of relief over the view."""
    return 0.05 * x + 25 * np.sin(2 * np.pi * y / 1500) + 15 * np.cos(2 * np.pi * x / 1800)


def _rocks(x, y):
    """Three half-buried boulders (domes) of 240, 160 and 80 mm, 60, 40 and 25 mm high."""
    r = np.zeros_like(x)
    for cx, cy, rad, hh in ((-450, -200, 120, 60), (150, 200, 80, 40), (450, -250, 40, 25)):
        q = 1 - ((x - cx) ** 2 + (y - cy) ** 2) / rad**2
        r = np.maximum(r, hh * np.sqrt(np.clip(q, 0, 1)))
    return r


def test_ruts_on_sloping_rolling_ground_are_measured_below_the_local_surface():
    P, sig, grid, plane, x, y = _scene(lambda x, y: _undulation(x, y) - _ruts(x, y))
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "auto", TerrainConfig(), grid)
    m = fit.model
    assert m.kind == "surface" and "not a plane" in m.reason
    # the true undisturbed surface lies on the model: depth of its points ~ 0
    truth = np.column_stack([x, y, H - _undulation(x, y)])
    err = np.abs(m.depth_mm(truth))
    inner = (np.abs(x) < 450) & (np.abs(y) < 300)
    assert np.percentile(err[inner], 99) < 1.0  # measured 0.68
    # within 150 mm of the edge of the view the field cannot follow a trough that steep
    # (the edge rows leave the fit): measured p95 3.8 over the whole view
    assert np.median(err) < 0.3 and np.percentile(err, 95) < 5.0
    floor = _ruts(x, y) > 19.9
    assert abs(np.median(fit.depth_mm[floor]) - 20.0) < 0.3  # measured 19.89
    # the ruts are not ground; nearly all the rest is
    assert fit.ground[floor].mean() < 0.01
    assert fit.ground[_ruts(x, y) == 0].mean() > 0.88  # measured 0.91 (the edge rows leave)
    # noise is the matcher's, the relief reported on its own
    st = m.stats
    assert st["noise_mm"] == pytest.approx(0.3)
    assert st["residual_mm"] < 2.0 * 0.3
    assert st["plane_residual_mm"] > 10.0 and st["undulation_mm"] > 20.0
    assert not fit.rocks


def test_rocks_beside_a_rut_are_rocks_and_stay_out_of_the_ground():
    P, sig, grid, plane, x, y = _scene(lambda x, y: _rocks(x, y) - _ruts(x, y))
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "auto", TerrainConfig(), grid)
    assert fit.model.kind == "plane"  # flat ground: the plane is within the noise
    rk = _rocks(x, y)
    assert len(fit.rocks) == 3
    # heights (p98 above the ground), ordered by area like the truth's
    for r, h_true in zip(fit.rocks, (60.0, 40.0, 25.0)):
        assert abs(r.height_mm - h_true) < 1.5, r
    areas = [np.pi * 120.0**2, np.pi * 80.0**2, np.pi * 40.0**2]
    for r, a in zip(fit.rocks, areas):
        assert 0.85 < r.area_mm2 / a < 1.35, (r.area_mm2, a)  # measured 1.05-1.40 (skirts)
        assert r.outline_xy_mm and len(r.outline_xy_mm[0]) >= 4
    assert fit.rock[rk > 5].mean() > 0.98 and fit.rock[rk == 0].mean() < 0.02  # skirts: 0.01
    assert not (fit.ground & (rk > 2)).any()
    floor = _ruts(x, y) > 19.9
    assert abs(np.median(fit.depth_mm[floor]) - 20.0) < 0.1
    assert abs(np.median(fit.depth_mm[(rk == 0) & (_ruts(x, y) == 0)])) < 0.05


def test_flat_rocks_covering_most_of_a_close_view_leave_the_ground_on_the_sand():
    # the Mars 2020 Mastcam-Z view: ~0.5 x 0.4 m, two large plates (260-270 mm, 25-33 mm
    # high, 56 % of the view) and a small one, on sand sloping 2 %
    def plates(x, y):
        r = np.zeros_like(x)
        for cx, cy, a, b in ((-125, 20, 130, 120), (140, 30, 135, 125), (200, -170, 90, 50)):
            q = ((x - cx) / a) ** 2 + ((y - cy) / b) ** 2
            r = np.maximum(r, np.where(q < 1, 25.0 + 8 * (1 - q), 0))
        return r

    P, sig, grid, plane, x, y = _scene(lambda x, y: plates(x, y) + 0.02 * y, nx=260, ny=190,
                                       cell=2.0)
    pl = plates(x, y)
    assert (pl > 0).mean() > 0.5
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "auto", TerrainConfig(), grid)
    sand = pl == 0
    assert abs(np.median(fit.depth_mm[sand])) < 0.3  # the ground is the sand (measured 0.2)
    assert np.median(fit.depth_mm[pl > 0]) < -25.0  # the plates stand above it
    assert fit.ground[sand].mean() > 0.9 and not fit.ground[pl > 5].any()
    assert len(fit.rocks) >= 2 and fit.rock[pl > 0].mean() > 0.95
    assert fit.model.stats["residual_mm"] < 3 * 0.3


def test_envelope_opens_rocks_away_and_keeps_ground_between_ruts():
    P, sig, grid, plane, x, y = _scene(lambda x, y: _rocks(x, y) - _ruts(x, y))
    xy, z = plane.to_plane_xy(P), -plane.depth_mm(P)
    g0 = envelope(xy, z, np.ones(len(z), bool), 400.0)
    rk, rut = _rocks(x, y), _ruts(x, y)
    # rocks opened away to the ground level; the ground strips (450 mm between the ruts,
    # 225 mm out to the edge of the view) kept
    assert np.percentile(np.abs(g0[rk > 10]), 90) < 1.0
    assert np.percentile(np.abs(g0[(rut == 0) & (rk == 0)]), 90) < 1.0


def test_refined_ground_is_the_ring_beside_the_rut():
    # the finder's model from the whole view, refined with the points beside one rut only,
    # where the ground lies 3 mm higher than elsewhere (a local plane beside the rut)
    P, sig, grid, plane, x, y = _scene(lambda x, y: -_ruts(x, y, centres=(0.0,)) +
                                       np.where(np.abs(x) < 300, 3.0, 0.0))
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "plane", TerrainConfig(), grid)
    ring = (np.abs(x) > 100) & (np.abs(x) < 250)
    ref = refine_terrain(fit.model, P, sig, ring)
    floor = _ruts(x, y, centres=(0.0,)) > 19.9
    assert ref.kind == "plane"
    assert abs(np.median(ref.depth_mm(P[floor])) - 20.0) < 0.1  # below the local ground
    assert ref.stats["refined"]["points"] == int(ring.sum())
    inl = ground_inliers(ref, ref.depth_mm(P), ring, sig)
    assert inl[ring].mean() > 0.98
    # a surface model refined the same way: the ring's ground bridged over the rut
    fs = fit_terrain(P, sig, plane, np.ones(len(P), bool), "surface", TerrainConfig(), grid)
    rs = refine_terrain(fs.model, P, sig, ring)
    assert rs.kind == "surface"
    assert abs(np.median(rs.depth_mm(P[floor])) - 20.0) < 0.5


def test_an_unknown_model_is_refused():
    from lunarviz.errors import GeometryError

    P, sig, grid, plane, x, y = _scene(lambda x, y: 0 * x, nx=40, ny=30)
    with pytest.raises(GeometryError, match="ground_model 'spline'"):
        fit_terrain(P, sig, plane, np.ones(len(P), bool), "spline")


def _ripples(x, y, amp=3.0, wl=300.0, angle_deg=40.0):
    """Sand ripples: crest lines at ``angle_deg`` from the x axis... as the demo draws them
    (asymmetric: a gentle rise over 0.7 of a wavelength, a steep fall), wobbling sideways."""
    a = np.radians(angle_deg + 90.0)  # the wave vector, across the crests
    across = np.cos(a) * x + np.sin(a) * y
    across = across + 0.1 * wl * np.sin(2 * np.pi * (-np.sin(a) * x + np.cos(a) * y) / (5 * wl))
    q = np.mod(across / wl + 0.3, 1.0)
    st = 0.7
    return amp * np.where(q < st, -np.cos(np.pi * q / st), np.cos(np.pi * (q - st) / (1 - st)))


def _iou(a, b):
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.parametrize("crest_deg, amp", [(90.0, 4.0), (70.0, 6.0)])
def test_shallow_ruts_on_sand_ripples_are_told_from_their_troughs(crest_deg, amp):
    """Ruts 4 mm deep on ripples of 3-6 mm amplitude (6-12 mm crest to trough, 300 mm apart,
    sinuous crests), parallel to the crests or crossing them at 70 deg: below the smooth
    ground model the troughs are as deep as the ruts, pixel by pixel. With the ripples'
    periodic field fitted away from the ruts seen and made part of the ground
    (:func:`lunarviz.rutfinding.ripples.with_ripples`) only the ruts stay, at their depth.
    (The line means along the crests this replaced: IoU 0.10 / 0.33 on such fields.)"""
    from lunarviz.ground.ripples import RippleFitConfig
    from lunarviz.rutfinding.ripples import with_ripples

    rut = lambda x, y: _ruts(x, y, depth=4.0, centres=(-400.0, 400.0))  # noqa: E731
    P, sig, grid, plane, x, y = _scene(
        lambda x, y: _ripples(x, y, amp=amp, angle_deg=crest_deg) - rut(x, y), nx=120,
        ny=100, cell=16.0)
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "auto", TerrainConfig(), grid)
    truth = rut(x, y) > 2.0  # the ruts' floors and the deeper half of their walls
    floor = rut(x, y) >= 4.0
    inner = (np.abs(x) < 900) & (np.abs(y) < 750)
    before = _iou(truth & inner, (fit.model.depth_mm(P) > 2.0) & inner)
    seen = np.abs(np.abs(x) - 400.0) < 120.0  # the ruts as the finder sees them, left out
    m, rep = with_ripples(fit.model, P, sig, ~seen, ~seen, plane.to_plane_xy(P),
                          RippleFitConfig(), TerrainConfig())
    assert rep["used"] and m.ripples is not None
    assert abs(m.ripples.wavelength_mm - 300.0) < 6.0  # measured 299.8 / 300.0
    assert abs(m.ripples.amplitude_mm - amp) < 0.1 * amp  # measured 4.02 / 6.04
    d = m.depth_mm(P)
    after = _iou(truth & inner, (d > 2.0) & inner)
    assert before < 0.5  # measured 0.19 / 0.16
    assert after >= 0.9  # measured 0.934 / 0.938
    assert abs(np.median(d[floor & inner]) - 4.0) < 0.3  # measured 4.016 / 4.018
    off = ~(rut(x, y) > 0) & inner
    assert np.percentile(np.abs(d[off]), 99) < 1.5  # noise 0.3 mm; measured 0.78 / 0.78
    # isotropic roughness is no ripple field
    P2, sig2, grid2, plane2, x2, y2 = _scene(lambda x, y: -rut(x, y), nx=120, ny=100,
                                             cell=16.0, noise=1.0)
    fit2 = fit_terrain(P2, sig2, plane2, np.ones(len(P2), bool), "surface", TerrainConfig(),
                       grid2)
    ground2 = fit2.model.depth_mm(P2) < 1.5
    m2, rep2 = with_ripples(fit2.model, P2, sig2, ground2, ground2, plane2.to_plane_xy(P2),
                            RippleFitConfig(), TerrainConfig())
    assert m2.ripples is None and not rep2["used"]


@pytest.mark.parametrize("ny", [280, 140])
def test_long_ripples_the_smooth_ground_follows_are_kept_under_the_ruts(ny):
    """Ripples 5 mm high and 1200 mm apart, crossing two 6 mm ruts. On the ground the smooth
    surface follows them itself, so the field lowers the ground's residual little (0.36 ->
    0.31 mm) and the gain rule lets it go. Under the ruts, though, the smooth ground bridges
    from beside them and cannot follow. Seen over 3.7 wavelengths (ny 280) the field comes in
    the second way: periodic, and explaining the height above its own smooth surface. The
    floors' depth error p95 then falls from 0.91-0.93 to 0.60 mm. Seen over 2.2 wavelengths
    (ny 140) a wave cannot be told from relief, and the field is let go."""
    from lunarviz.ground.ripples import RippleFitConfig
    from lunarviz.rutfinding.ripples import with_ripples

    rut = lambda x, y: _ruts(x, y, depth=6.0, centres=(-400.0, 400.0))  # noqa: E731
    P, sig, grid, plane, x, y = _scene(
        lambda x, y: _ripples(x, y, amp=5.0, wl=1200.0, angle_deg=10.0) - rut(x, y), nx=160,
        ny=ny, cell=16.0)
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "auto", TerrainConfig(), grid)
    seen = np.abs(np.abs(x) - 400.0) < 120.0  # the ruts as the finder sees them, left out
    floor = (rut(x, y) >= 6.0) & (np.abs(x) < 0.45 * 160 * 16) & (np.abs(y) < 0.45 * ny * 16)

    def floor_p95(cfg):
        m, rep = with_ripples(fit.model, P, sig, ~seen, ~seen, plane.to_plane_xy(P), cfg,
                              TerrainConfig())
        return rep, float(np.percentile(np.abs(m.depth_mm(P)[floor] - 6.0), 95))

    gain_only, p95_gain = floor_p95(RippleFitConfig(min_cycles=np.inf))
    assert not gain_only["used"]  # the gain rule alone lets the field go
    rep, p95 = floor_p95(RippleFitConfig())
    if ny == 140:
        assert not rep["used"]  # 2.2 wavelengths in view
        return
    assert rep["used"] and rep["judged_by"].startswith("periodic over")
    assert rep["cycles"] >= 3.0  # measured 3.69
    assert p95_gain > 0.85  # measured 0.93
    assert p95 < 0.7  # measured 0.60


def test_a_track_seen_in_part_is_left_out_over_its_length():
    """The corridor of a track seen over its middle third covers the whole rut (continued
    along it), and little ground beside it."""
    from lunarviz.rutfinding.lines import track_corridors

    ys, xs = np.mgrid[-1500:1500:10.0, -1000:1000:10.0]
    x, y = xs.ravel(), ys.ravel()
    centre = 300.0 + 2e-5 * y**2  # a gentle curve (radius 25 m)
    in_rut = np.abs(x - centre) < 75
    seen = in_rut & (np.abs(y) < 500)
    corr = track_corridors(np.column_stack([x, y]), [np.column_stack([x[seen], y[seen]])])
    full = in_rut & (np.abs(y) < 1400)
    assert corr[full].mean() > 0.97
    beside = (np.abs(x - centre) > 150) & (np.abs(y) < 1400)
    assert corr[beside].mean() < 0.01


def _far_noisy_scene(amp, far_noise=2.0, near_noise=0.3, far_y=-400.0):
    """Ripples of ``amp`` mm at 300 mm (0: none) seen as on a view toward the horizon: the
    points beyond ``far_y`` (three quarters of them) carry ``far_noise`` mm of depth noise
    (their sigma says so), the near ones ``near_noise``."""
    nx, ny, cell = 96, 80, 20.0
    rng = np.random.default_rng(0)
    ys, xs = np.mgrid[0:ny, 0:nx]
    x, y = (xs - nx / 2) * cell, (ys - ny / 2) * cell
    hgt = _ripples(x, y, amp=amp, angle_deg=80.0) if amp else 0.0 * x
    sg = np.where(y > far_y, far_noise, near_noise)
    P = np.dstack([x, y, H - hgt + rng.normal(0.0, 1.0, hgt.shape) * sg]).reshape(-1, 3)
    grid = ImageGrid(ys.ravel(), xs.ravel(), (ny, nx), np.full(nx * ny, cell * cell))
    plane = Plane(np.array([0.0, 0.0, -1.0]), H, np.ones(len(P), bool), 0.0, len(P), 2.0)
    return P, sg.ravel(), grid, plane


@pytest.mark.parametrize("amp", [2.0, 0.0])
def test_ripples_are_judged_where_the_near_field_shows_them(amp):
    """A 2 mm field at 300 mm whose far three quarters carry 2 mm of matcher noise (the
    ripples' amplitude: over all points the median sigma is the amplitude, and the field
    was judged within the noise): judged on the points whose sigma is at most a third of
    the amplitude it is used, at its true amplitude and wavelength, and the near ground's
    residual falls to the noise. The same far noise over flat ground: no field."""
    from lunarviz.ground.ripples import RippleFitConfig
    from lunarviz.ground.terrain import robust_scale
    from lunarviz.rutfinding.ripples import with_ripples

    P, sig, grid, plane = _far_noisy_scene(amp)
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "surface", TerrainConfig(), grid)
    al = np.ones(len(P), bool)
    m, rep = with_ripples(fit.model, P, sig, al, al, plane.to_plane_xy(P), RippleFitConfig(),
                          TerrainConfig())
    if not amp:
        assert m.ripples is None and not rep["used"]
        return
    assert rep["used"] and m.ripples is not None
    assert np.median(sig) >= amp  # over all points the field is not above the noise
    assert "sigma <= amplitude" in rep["judged_on"]
    assert abs(m.ripples.wavelength_mm - 300.0) < 3.0  # measured 299.4
    assert abs(m.ripples.amplitude_mm - amp) < 0.1 * amp  # measured 2.00
    near = sig < 1.0
    assert rep["residual_smooth_mm"] > 3.0 * 0.3  # the ripples left in (measured 1.05)
    assert abs(robust_scale(m.depth_mm(P)[near]) - 0.3) < 0.05  # measured 0.30
