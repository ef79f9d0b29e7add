"""State probabilities (lunarviz.soil.state_probability): sigma -> 0 is classify's judgment; with a
sigma, the probabilities are the frequencies of classify's answers on depths drawn from it."""

import numpy as np
import pytest

from lunarviz.soil import classify, load_model
from lunarviz.soil.state_probability import (
    ERROR_MODEL,
    GAUSSIAN,
    error_mixture,
    hardness_interval,
    overlap_neighbours,
    state_probabilities,
)

MODEL = load_model()


def _expected_from_classify(res):
    """p of classify's answer: 1 for one state, 1/2 each for two (conditions i, j)."""
    sm = res.state_mask.astype(float)
    cnt = sm.sum(axis=1, keepdims=True)
    return np.divide(sm, cnt, out=np.full(sm.shape, np.nan), where=cnt > 0)


def test_sigma_zero_is_classify_with_neighbours():
    rng = np.random.default_rng(3)
    n = 4000
    xy = rng.uniform(0, 600, (n, 2))
    depth = rng.uniform(-3, 24, n)
    depth[::7] = rng.uniform(5.4, 6.1, len(depth[::7]))  # many in the overlap bands
    depth[1::7] = rng.uniform(7.9, 9.6, len(depth[1::7]))
    depth[5] = np.nan
    res = classify(depth, xy, model=MODEL, rng=1)
    sigma = np.full(n, 0.8)
    nb_m, nb_n, nb_s = overlap_neighbours(depth, sigma, xy, None, MODEL, soil=res, rng=1)
    for s in (0.0, 1e-9):
        # every sigma -> 0, the neighbours' too
        sp = state_probabilities(depth, s, MODEL, nb_m, nb_n, nb_s * s / 0.8)
        want = _expected_from_classify(res)
        ok = np.isfinite(depth)
        np.testing.assert_allclose(sp.p[ok], want[ok], atol=1e-6)
        assert sp.most_probable[5] == -1 and np.isnan(sp.p_most[5])
        # the most probable state is always one classify assigns
        assert res.state_mask[ok][np.arange(ok.sum()), sp.most_probable[ok]].all()


def test_paper_sample_13_two_states_half_each():
    sp = state_probabilities(5.8237, 0.0, MODEL, neighbour_mean_mm=5.3052, n_neighbours=1)
    i, j = MODEL.index("relatively_compacted"), MODEL.index("compacted")
    assert sp.p[0, i] == pytest.approx(0.5) and sp.p[0, j] == pytest.approx(0.5)
    assert classify([5.8237], mean_depth_mm=[5.5644], model=MODEL).state_mask[0, [i, j]].all()


@pytest.mark.parametrize("error_model", ["gaussian", "measured"])
@pytest.mark.parametrize("depth,sigma,nb,n_nb,sig_nb", [
    (8.7, 0.6, 9.9, 10, 0.3),   # band 8-9.5, neighbours natural
    (5.8, 0.9, 5.7, 4, 0.5),    # band 5.5-6, neighbours in the band too
    (10.2, 1.5, 7.2, 10, 0.4),  # near a band, neighbours relatively compacted
    (4.0, 2.0, np.nan, 0, 0.0),  # no neighbours: x is the point's own depth
    (14.0, 3.0, np.nan, 0, 0.0),
])
def test_probabilities_are_frequencies_of_the_judgment(depth, sigma, nb, n_nb, sig_nb,
                                                      error_model):
    """Monte Carlo truth: draw the true depth and the neighbours' mean (their errors from the
    same mixture component, as the model assumes), judge with classify (x given), count the
    states (a two-state answer counts half each)."""
    rng = np.random.default_rng(7)
    m = 200_000
    # the measured model (the mixture of this sigma's class, were it one per class)
    em = GAUSSIAN if error_model == "gaussian" else error_mixture(sigma)
    w = np.array([c[0] for c in em])
    comp = rng.choice(len(em), m, p=w / w.sum())
    mu = np.array([c[1] for c in em])[comp]
    sd = np.array([c[2] for c in em])[comp]
    D = depth + sigma * (mu + sd * rng.standard_normal(m))
    if n_nb:
        M = nb + mu * sig_nb * np.sqrt(n_nb) + sd * sig_nb * rng.standard_normal(m)
        x = (D + n_nb * M) / (1 + n_nb)
    else:
        x = D
    res = classify(D, mean_depth_mm=x, model=MODEL, rough_limit_mm=None,
                   implausible_factor=None)
    freq = np.nanmean(_expected_from_classify(res), axis=0)
    sp = state_probabilities(depth, sigma, MODEL, nb, n_nb, sig_nb,
                             error_model=None if error_model == "measured" else em)
    # the rule's x is taken as normal given D in the band: a small approximation
    np.testing.assert_allclose(sp.p[0], freq, atol=0.01)
    assert sp.p[0].sum() == pytest.approx(1.0)
    assert sp.most_probable[0] == int(np.argmax(freq))


def test_error_model_by_sigma_class():
    """An error model of one mixture per class of sigma: each point is judged with its class's
    mixture (the same p as that mixture alone)."""
    by_class = ((1.0, GAUSSIAN), (2.5, ((0.7, 0.1, 0.8), (0.3, 0.5, 2.0))),
                (np.inf, ERROR_MODEL))
    d = np.array([3.0, 5.8, 7.0, 8.7, 9.0, 12.0, 15.0, np.nan, 10.0])
    s = np.array([0.3, 0.99, 1.0, 1.7, 2.49, 2.5, 6.0, 1.0, np.nan])
    nb_m = np.array([3.1, 5.7, 7.2, 9.9, 8.8, 12.2, 15.1, np.nan, np.nan])
    nb_n = np.array([10, 4, 10, 10, 3, 10, 10, 0, 0])
    sp = state_probabilities(d, s, MODEL, nb_m, nb_n, error_model=by_class)
    want = [0, 0, 1, 1, 1, 2, 2]
    for k in range(len(d) - 2):
        em = error_mixture(s[k], by_class)
        assert em is by_class[want[k]][1]
        one = state_probabilities(d[k], s[k], MODEL, nb_m[k], nb_n[k], error_model=em)
        np.testing.assert_allclose(sp.p[k], one.p[0], atol=1e-12)
        assert sp.most_probable[k] == one.most_probable[0]
        assert sp.p[k].sum() == pytest.approx(1.0)
    assert (sp.most_probable[-2:] == -1).all() and np.isnan(sp.p[-2:]).all()
    # one mixture is its own class for every sigma; the classes do differ
    assert error_mixture(1.0) is ERROR_MODEL and error_mixture(9.0, GAUSSIAN) is GAUSSIAN
    assert not np.allclose(sp.p[3], state_probabilities(d[3], s[3], MODEL, nb_m[3], nb_n[3],
                                                        error_model=GAUSSIAN).p[0])


def test_invalid_and_impossible_depths_have_no_state():
    sp = state_probabilities([np.nan, 400.0, -80.0, 10.0], [1.0, 1.0, 1.0, np.nan], MODEL)
    assert (sp.most_probable == -1).all() and np.isnan(sp.p).all()


def test_hardness_interval_is_the_fit_at_depth_pm_sigma():
    k = MODEL.index("natural")
    lo, hi = hardness_interval(10.0, 1.0, "natural", MODEL)
    assert lo == pytest.approx(MODEL.hardness_kgcm2(k, 9.0))
    assert hi == pytest.approx(MODEL.hardness_kgcm2(k, 11.0))
    d = np.array([3.0, 10.0, 17.0, 0.2, 80.0, 10.0])
    st = np.array([4, 2, 0, 4, 0, -1])
    lo, hi = hardness_interval(d, 0.5, st, MODEL)
    for q in range(3):
        assert lo[q] == pytest.approx(MODEL.hardness_kgcm2(int(st[q]), d[q] - 0.5))
        assert hi[q] == pytest.approx(MODEL.hardness_kgcm2(int(st[q]), d[q] + 0.5))
    assert lo[3] == 0.0  # the compacted fit is negative near the surface: clamped
    assert np.isnan(lo[4]) and np.isnan(hi[5])  # beyond the fits' stretch; no state


def test_viewer_confidence_colouring_and_rut_list():
    """The viewer's state-confidence classes partition the points by the probability of the
    most probable state; the rut list shows a rut's state from ruts.json."""
    import dataclasses

    from lunarviz.viewer import confidence, overlays, panels
    from lunarviz.viewer.data import RutRecord
    from lunarviz.viewer.synthetic import synthetic_rut

    d = synthetic_rut(3000, seed=4).data
    cols = confidence.state_columns(d)
    sp = state_probabilities(d.depth_mm, d.sigma_depth_mm, d.model)  # no neighbours drawn
    far = np.abs(d.depth_mm[:, None] - np.array([5.75, 8.75])).min(axis=1) > 3
    np.testing.assert_allclose(cols["state_probability"][far], sp.p_most[far], atol=1e-5)
    classes = confidence.classes(d)
    masks = np.array([m for _, _, m in classes])
    assert (masks.sum(axis=0) == 1).all()  # every point in exactly one class
    rgb = overlays.colours(d, "confidence")
    for (_, colour, m), (lo, _, _) in zip(classes[:-1], confidence.CLASSES, strict=True):
        assert (rgb[m] == colour).all() and (cols["state_probability"][m] >= lo).all()
    assert "state confidence" in overlays.legend_html(d, "confidence")
    assert "confidence" in overlays.available(d)
    rut = RutRecord(id=1, kind="track", outline_uv=(), centreline_mm=np.zeros((2, 3)),
                    depth_median_mm=9.0, state="natural", state_probability=0.734)
    d2 = dataclasses.replace(d, ruts=(rut,))
    assert panels.rut_options(d2)[1] == "1: track, median 9.00 mm, natural 0.73"
    assert "most probable state: **natural** (probability 0.73" in panels.rut_markdown(rut, d2)
