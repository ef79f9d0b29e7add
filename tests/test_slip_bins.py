"""The slip estimate's per-bin statistics (``terramechanics.slip._bin_stats``) against the
per-bin loop of np.median / mean they replace, bit for bit, on random input."""

import math
import warnings

import numpy as np
import pytest

from lunarviz.terramechanics.slip import _bin_medians, _bin_stats


def _loop(b, nb, elev, sg, gv, uvn):
    """The loop ``floor_line`` ran before (one np.median / mean per bin)."""
    order = np.argsort(b, kind="stable")
    bounds = np.searchsorted(b[order], np.arange(nb + 1))
    z, noise, g = np.full(nb, np.nan), np.full(nb, np.nan), np.full(nb, np.nan)
    u = np.full((nb, 2), np.nan)
    for j in range(nb):
        idx = order[bounds[j]:bounds[j + 1]]
        if len(idx) == 0:
            continue
        z[j] = np.median(elev[idx])
        sj = sg[idx][np.isfinite(sg[idx])]
        noise[j] = (np.median(sj) if sj.size else np.nan) * math.sqrt(math.pi / 2) / math.sqrt(
            len(idx))
        g[j] = gv[idx].mean()
        u[j] = uvn[idx].mean(axis=0)
    return z, noise, g, u


@pytest.mark.parametrize("seed", range(6))
def test_bin_stats_equal_the_loop(seed):
    rng = np.random.default_rng(seed)
    nb = int(rng.integers(1, 80))
    n = int(rng.integers(1, 4000))
    b = rng.integers(0, nb, n)
    if seed % 2:  # ties and few values per bin
        b = np.sort(b)
    elev = np.round(rng.normal(0, 5, n), 1 + seed % 3)
    sg = rng.uniform(0.1, 2, n)
    sg[rng.random(n) < 0.1] = np.nan
    sg[b == b[0]] = np.inf  # a bin without a finite sigma
    if seed >= 3:
        elev[rng.random(n) < 0.01] = np.nan  # np.median: NaN in a bin gives NaN
    gv = rng.uniform(0, 255, n)
    uvn = rng.uniform(0, 2592, (n, 2))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # np.median / mean of empty bins
        want = _loop(b, nb, elev, sg, gv, uvn)
    got = _bin_stats(b, nb, elev, sg, gv, uvn)
    for w, g in zip(want, got, strict=True):
        assert w.shape == g.shape
        np.testing.assert_array_equal(g, w)  # NaN where NaN, every other value identical


def test_bin_medians_empty_and_single():
    out = _bin_medians(np.array([2, 2, 0]), np.array([1.0, 4.0, -0.5]), 4)
    np.testing.assert_array_equal(out, [-0.5, np.nan, 2.5, np.nan])
    assert np.isnan(_bin_medians(np.array([], int), np.array([]), 3)).all()


@pytest.mark.parametrize("seed", range(3))
def test_highpass_equals_two_smoothings(seed):
    """_highpass smooths the values and the weights in one call: the same as two calls."""
    from scipy.ndimage import gaussian_filter1d

    from lunarviz.terramechanics.slip import _highpass

    rng = np.random.default_rng(seed)
    for _ in range(20):
        n = int(rng.integers(5, 600))
        sig = float(rng.uniform(0.5, 80))
        v = rng.normal(size=n) * 10 ** rng.uniform(-3, 3)
        v[rng.random(n) < 0.3] = np.nan
        ok = np.isfinite(v)
        num = gaussian_filter1d(np.where(ok, v, 0.0), sig, mode="nearest")
        den = gaussian_filter1d(ok.astype(np.float64), sig, mode="nearest")
        with np.errstate(invalid="ignore", divide="ignore"):
            want = np.where(ok, v - num / np.maximum(den, 1e-9), np.nan)
        np.testing.assert_array_equal(_highpass(v, sig), want)
