"""The per-pixel disparity sigma (lunarviz.stereo.dense.disparity_sigma_px) and the depth sigma it gives
(lunarviz.stereo.triangulate): its terms on fields with known geometry, per-point sigmas through the
triangulation, and on a rendered demo scene (a seed the sigma was not fitted on) the ratio of
the true depth error to sigma and the state probabilities against the truth's states."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from lunarviz.stereo import dense
from lunarviz.stereo.dense import DisparityMap, disparity_sigma_px
from lunarviz.stereo.triangulate import triangulate_disparity


def _dmap(d, refined=None, lk=None):
    h, w = d.shape
    return DisparityMap(
        disparity=d.astype(np.float32),
        valid=np.isfinite(d), refined=np.isfinite(d) if refined is None else refined,
        sgbm=d.astype(np.float32),
        sigma_px=np.zeros((h, w), np.float32) if lk is None else lk.astype(np.float32),
        filled=None, roi=(0, 0, w, h), disparity_range=(0.0, 100.0))


def _plane_field(n, h_mm=1500.0, B=100.0, f=800.0, shape=(240, 320)):
    """Disparity of the plane n . X = h seen by a rectified pair (d = (B / h) n . (x', y', f))
    and the true sine of the grazing angle at every pixel."""
    H, W = shape
    cx, cy = W / 2.0, H / 2.0
    xp = np.arange(W)[None, :] - cx
    yp = np.arange(H)[:, None] - cy
    n = np.asarray(n, float) / np.linalg.norm(n)
    dot = n[0] * xp + n[1] * yp + n[2] * f
    d = B / h_mm * dot
    sing = np.abs(dot) / np.sqrt(xp**2 + yp**2 + f**2)
    P1 = np.array([[f, 0, cx, 0], [0, f, cy, 0], [0, 0, 1, 0]], float)
    return d, sing, P1


@pytest.mark.parametrize("normal", [(0, -0.7, 0.7), (0.1, -0.95, 0.3)])  # 45 deg, oblique
def test_window_floor_follows_the_grazing_angle_of_a_plane(normal):
    d, sing, P1 = _plane_field(normal)
    w = 25
    sig = disparity_sigma_px(_dmap(d), P1, w)
    want = dense.SIGMA_WINDOW_MODEL * w**2 / P1[0, 0] / sing**2  # a plane: no curvature
    inner = (slice(2 * w, -2 * w), slice(2 * w, -2 * w))
    np.testing.assert_allclose(sig[inner], want[inner], rtol=0.02)


def test_curvature_term_and_unrefined_pixels():
    d, _, P1 = _plane_field((0, -0.7, 0.7))
    H, W = d.shape
    yy, xx = np.mgrid[0:H, 0:W]
    bump = 0.5 * np.exp(-((xx - 160) ** 2 + (yy - 120) ** 2) / (2 * 12.0**2))  # a 0.5 px hill
    flat = disparity_sigma_px(_dmap(d), P1, 25)
    hill = disparity_sigma_px(_dmap(d + bump), P1, 25)
    assert hill[120, 160] > 3 * flat[120, 160]  # the window's plane misses the hill's top
    assert np.abs(hill[10, 10] - flat[10, 10]) < 1e-4  # far from it, nothing changes
    refined = np.ones_like(d, bool)
    refined[50, 60] = False
    dd = d.copy()
    dd[70, 80] = np.nan
    s = disparity_sigma_px(_dmap(dd, refined), P1, 25)
    assert s[50, 60] == pytest.approx(dense.SIGMA_SGBM_PX) and np.isnan(s[70, 80])


def test_per_point_sigma_through_the_triangulation():
    f, B = 800.0, 100.0
    P1 = np.array([[f, 0, 320, 0], [0, f, 240, 0], [0, 0, 1, 0]], float)
    P2 = P1.copy()
    P2[0, 3] = -f * B
    x = np.array([100.0, 300.0, 500.0])
    y = np.array([200.0, 240.0, 400.0])
    disp = np.array([40.0, 50.0, 60.0])
    sig = np.array([0.02, 0.05, 0.1])
    tri = triangulate_disparity(P1, P2, x, y, disp, sigma_d_px=sig, R1=np.eye(3))
    for k in range(3):
        one = triangulate_disparity(P1, P2, x[k:k + 1], y[k:k + 1], disp[k:k + 1],
                                    sigma_d_px=float(sig[k]), R1=np.eye(3))
        assert tri.sigma_z_mm[k] == pytest.approx(one.sigma_z_mm[0])
        np.testing.assert_allclose(tri.ray_shift_mm[k], one.ray_shift_mm[0])
    Z = f * B / disp
    np.testing.assert_allclose(tri.sigma_z_mm, Z**2 * sig / (f * B), rtol=1e-9)
    assert tri.sigma_d_px == pytest.approx(0.05)  # the median


@pytest.fixture(scope="module")
def demo_rec(demo_seed17_035):
    """A scale-0.35 demo (seed 17: not among the sigma's calibration seeds 201-208) through
    the default pipeline (the run's one reconstruction of it, shared with test_rim:
    conftest.demo_seed17_035); its rut points with their true depths."""
    from lunarviz.reconstruct import ReconstructConfig

    assert ReconstructConfig() == ReconstructConfig(seed=0)  # the pipeline's seed is 0
    root, rec = demo_seed17_035
    D = np.load(root / "ground_truth" / "depth_mm.npy").astype(np.float64)
    true = map_coordinates(D, [rec.uv[:, 1], rec.uv[:, 0]], order=1, mode="nearest",
                           prefilter=False)
    return rec, true


def test_sigma_is_honest_on_a_rendered_rut(demo_rec):
    rec, true = demo_rec
    sel = rec.in_rut & np.isfinite(rec.depth_mm) & np.isfinite(true)
    z = np.abs(rec.depth_mm[sel] - true[sel]) / rec.sigma_depth_mm[sel]
    # a Gaussian's median |z| is 0.674 (bench/bench_sigma.py: 0.6-0.8 over 6 scenes per scale);
    # one scene spreads more
    assert 0.55 <= np.median(z) <= 0.85, np.median(z)
    # the stated 0.05 px of before gave ~0.35: the sigma is smaller now on the rut, and
    # larger than the median error
    assert np.median(rec.sigma_depth_mm[sel]) > np.median(np.abs(rec.depth_mm[sel] - true[sel]))


def test_state_probabilities_of_the_pipeline_against_the_truth(demo_rec):
    from lunarviz.reconstruct import _probability_columns
    from lunarviz.soil import classify

    rec, true = demo_rec
    cols = _probability_columns(rec)
    model = rec.soil.model
    P = np.column_stack([cols[f"p_{s}"] for s in model.state_names]).astype(np.float64)
    sel = rec.in_rut & np.isfinite(true)
    ok = sel & (cols["state_most_probable"] >= 0)
    np.testing.assert_allclose(P[ok].sum(axis=1), 1.0, atol=1e-5)
    assert (np.argmax(P[ok], axis=1) == cols["state_most_probable"][ok]).all()
    # the surest points are the truth's state almost always (its own rule, no neighbours)
    truth = classify(true[ok], model=model, mean_depth_mm=true[ok]).state_mask
    most = cols["state_most_probable"][ok]
    hit = truth[np.arange(ok.sum()), most]
    sure = cols["state_probability"][ok] >= 0.95
    assert sure.sum() > 200 and hit[sure].mean() >= 0.9
    # and the unsure ones are right less often than the sure ones
    unsure = cols["state_probability"][ok] < 0.6
    assert hit[unsure].mean() < hit[sure].mean() - 0.2


def test_each_rut_gets_the_state_of_its_median_depth(demo_rec):
    from lunarviz.reconstruct import ruts_json
    from lunarviz.soil.state_probability import state_probabilities

    rec, _ = demo_rec
    doc = ruts_json(rec)
    assert doc["ruts"]
    for r in doc["ruts"]:
        sel = rec.rut_id == r["id"]
        med = float(np.median(rec.depth_mm[sel]))
        sig = float(np.median(rec.sigma_depth_mm[sel]))
        st = r["state"]
        assert st["depth_mm"] == pytest.approx(med) and st["sigma_mm"] == pytest.approx(sig)
        sp = state_probabilities(med, sig, rec.soil.model)
        assert st["most_probable"] == rec.soil.model.state_names[sp.most_probable[0]]
        assert st["probability"] == pytest.approx(sp.p_most[0])
        assert st["probability"] >= 1.0 / rec.soil.model.n_states


def test_sigma_is_its_terms_with_the_fitted_coefficients():
    d, _, P1 = _plane_field((0.1, -0.95, 0.3))
    lk = np.full(d.shape, 0.01)
    dm = _dmap(d, lk=lk)
    terms = dense.disparity_sigma_terms(dm, P1, 25)
    want = np.sqrt((dense.SIGMA_LK * 0.01) ** 2 + (dense.SIGMA_WINDOW_MODEL
                                                    * terms["window_model"]) ** 2
                   + (dense.SIGMA_CURVATURE * terms["curvature"]) ** 2)
    np.testing.assert_allclose(disparity_sigma_px(dm, P1, 25), want, rtol=1e-5)
    np.testing.assert_allclose(dense.combine_sigma_terms(terms, (0.0, 0.0, 1.0)),
                               terms["window_model"], rtol=1e-6)


def test_refit_recovers_known_coefficients_and_mixture():
    """bench/fit_error_model.py's two fits on errors drawn from a known sigma and mixture."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench lives at the root
    from bench.fit_error_model import fit_mixture, fit_sigma, sigma_px

    rng = np.random.default_rng(5)
    true_c = (0.5, 0.7, 0.012)
    scenes = []
    for n in (4000, 10000, 6000):
        s = {"lk": rng.uniform(0.005, 0.04, n), "curvature": rng.exponential(0.02, n),
             "window_model": rng.uniform(0.3, 3.0, n), "mm_per_px": rng.uniform(5, 30, n)}
        s["err"] = s["mm_per_px"] * sigma_px(true_c, s) * rng.standard_normal(n)
        scenes.append(s)
    c, _ = fit_sigma(scenes, (0.3, 0.5, 0.01))
    np.testing.assert_allclose(c, true_c, rtol=0.1)
    mix = ((0.6, 0.0, 0.7), (0.3, 0.5, 1.5), (0.1, 1.5, 4.0))
    z = []
    for n in (20000, 40000):
        comp = rng.choice(3, n, p=[m[0] for m in mix])
        z.append(np.array([m[1] for m in mix])[comp]
                 + np.array([m[2] for m in mix])[comp] * rng.standard_normal(n))
    got = fit_mixture(z, ((0.5, 0.1, 0.5), (0.4, 0.3, 1.2), (0.1, 1.0, 3.0)))
    for (w, m, sd), (w0, m0, sd0) in zip(got, mix, strict=True):
        assert abs(w - w0) < 0.06 and abs(m - m0) < 0.15 and abs(sd - sd0) < 0.12 * sd0
