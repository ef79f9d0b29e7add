"""The ripple stage's shortcuts (lunarviz.rutfinding.ripples) give what the full path gives:
the second round's search above only the ground the first round chose, and the field let go
after its first joint fit."""

import numpy as np
import pytest

from lunarviz.ground.plane import Plane
from lunarviz.ground.ripples import RippleFitConfig
from lunarviz.ground.rocks import ImageGrid
from lunarviz.ground.terrain import TerrainConfig, fit_terrain
from lunarviz.rutfinding import ripples as rr

H = 1500.0


def _scene(amp, wl, noise=0.3, nx=120, ny=100, cell=16.0):
    """Ripples of ``amp`` mm at ``wl`` mm (crests at 80 deg, asymmetric) and a rut 6 mm deep
    along y at x = 300 mm, with ``noise`` mm of depth noise; (points, sigma, plane, grid, x,
    rut)."""
    rng = np.random.default_rng(0)
    ys, xs = np.mgrid[0:ny, 0:nx]
    x, y = (xs - nx / 2) * cell, (ys - ny / 2) * cell
    a = np.radians(170.0)
    q = np.mod((np.cos(a) * x + np.sin(a) * y) / wl + 0.3, 1.0)
    hgt = amp * np.where(q < 0.7, -np.cos(np.pi * q / 0.7), np.cos(np.pi * (q - 0.7) / 0.3))
    rut = np.where(np.abs(x - 300.0) < 60.0, 6.0, 0.0)
    P = np.dstack([x, y, H - hgt + rut + rng.normal(0, noise, x.shape)]).reshape(-1, 3)
    grid = ImageGrid(ys.ravel(), xs.ravel(), (ny, nx), np.full(nx * ny, cell * cell))
    plane = Plane(np.array([0.0, 0.0, -1.0]), H, np.ones(len(P), bool), 0.0, len(P), 2.0)
    return P, np.full(len(P), noise), plane, grid, x.ravel(), rut.ravel() > 0


@pytest.mark.parametrize("wl", [250.0, 600.0])
def test_the_second_rounds_single_search_gives_the_full_paths_field(wl):
    """Ripples of 4 mm at 250 mm (found alike above the smooth and the smoother ground) and at
    600 mm (the 450 mm smooth ground follows them in part: found above the smoother one): the
    search above only the ground the first round chose gives the field of the search above
    both, to the last bit, at the true wavelength and amplitude."""
    P, sig, plane, grid, x, rut = _scene(4.0, wl)
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "surface", TerrainConfig(), grid)
    use = ~(np.abs(x - 300.0) < 120.0)
    sm = rr._smooth(fit.model, P)
    xy = plane.to_plane_xy(P)
    args = (sm, fit.model, sig, use, use, xy, RippleFitConfig(), TerrainConfig())
    full, rep, d_full, won = rr._with_ripples(*args)
    one, rep1, d_one, won1 = rr._with_ripples(*args, above=(won,))
    assert rep["used"] and rep1["used"] and won1 == won
    if wl > 450.0:
        assert won == rr.SMOOTHER
    assert np.array_equal(full.ripples.coef, one.ripples.coef)
    assert np.array_equal(d_full, d_one)
    assert abs(full.ripples.wavelength_mm - wl) < 0.05 * wl  # 3 to 8 wavelengths in view
    assert abs(full.ripples.amplitude_mm - 4.0) < 0.4
    # the depth returned is the model's
    assert np.allclose(d_full, full.depth_mm(P), atol=1e-9, rtol=0)
    assert abs(np.median(d_full[rut]) - 6.0) < 0.3


@pytest.mark.parametrize("amp", [0.0, 3.0])
def test_the_early_rejection_decides_as_the_full_judgement(amp, monkeypatch):
    """Without ripples (a noisy ground) the field is let go after its first joint fit, as the
    full path (refinement, second joint fit, then the gain rule) lets it go; with 3 mm
    ripples at 300 mm it is not let go early, and both paths give the same model."""
    P, sig, plane, grid, x, rut = _scene(amp, 300.0, noise=1.0 if not amp else 0.3)
    fit = fit_terrain(P, sig, plane, np.ones(len(P), bool), "surface", TerrainConfig(), grid)
    use = ~(np.abs(x - 300.0) < 120.0)
    xy = plane.to_plane_xy(P)
    m, rep = rr.with_ripples(fit.model, P, sig, use, use, xy, RippleFitConfig(),
                             TerrainConfig())
    monkeypatch.setattr(rr, "EARLY_MARGIN", np.inf)  # the full path
    m_full, rep_full = rr.with_ripples(fit.model, P, sig, use, use, xy, RippleFitConfig(),
                                       TerrainConfig())
    assert rep["used"] == rep_full["used"] == bool(amp)
    if not amp:
        assert m.ripples is None and m_full.ripples is None
        assert "after its first joint fit" in rep["reason"]
        assert "after its first joint fit" not in rep_full["reason"]
    else:
        assert np.array_equal(m.ripples.coef, m_full.ripples.coef)
        assert abs(m.ripples.amplitude_mm - 3.0) < 0.3
