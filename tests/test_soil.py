"""The soil model: judgment conditions a-j, the overlap rule, eqs. 4-8, flags, model files."""

from __future__ import annotations

import re

import numpy as np
import pytest

from lunarviz import soil
from lunarviz.errors import SoilModelError

M = soil.load_model()
LOOSE, RLOOSE, NAT, RCOMP, COMP = M.state_names


def judge(depth, **kw):
    r = soil.classify([depth], model=M, **kw)
    return r.condition[0], r.states_of(0), r


@pytest.mark.parametrize(
    "depth, letter, states",
    [
        # (e) compacted, 2 <= h < 5.5
        (2.0, "e", [COMP]),
        (3.0, "e", [COMP]),
        (5.4999, "e", [COMP]),
        # overlap 5.5 <= h <= 6, no neighbours: x = h, so (j)
        (5.5, "j", [RCOMP, COMP]),
        (6.0, "j", [RCOMP, COMP]),
        # (d) relatively compacted, 6 < h < 8
        (6.0001, "d", [RCOMP]),
        (7.9999, "d", [RCOMP]),
        # overlap 8 <= h <= 9.5: (i)
        (8.0, "i", [NAT, RCOMP]),
        (9.5, "i", [NAT, RCOMP]),
        # (c) natural, 9.5 < h < 12
        (9.5001, "c", [NAT]),
        (11.9999, "c", [NAT]),
        # (b) relatively loose, 12 <= h < 16 (touching ranges: the deeper state wins)
        (12.0, "b", [RLOOSE]),
        (15.9999, "b", [RLOOSE]),
        # (a) loose, 16 <= h <= 20
        (16.0, "a", [LOOSE]),
        (20.0, "a", [LOOSE]),
    ],
)
def test_conditions_a_to_e_and_band_edges(depth, letter, states):
    cond, got, r = judge(depth)
    assert cond == letter
    assert got == states
    assert not r.flags[0] & soil.FLAG_STATE_EXTRAPOLATED


@pytest.mark.parametrize(
    "depth, x, letter, states",
    [
        # point in the 8-9.5 band, judged on x
        (9.0, 9.5001, "f", [NAT]),
        (9.0, 11.9, "f", [NAT]),
        (8.5, 7.9, "g", [RCOMP]),
        (8.5, 6.1, "g", [RCOMP]),
        (8.0, 8.0, "i", [NAT, RCOMP]),
        (9.5, 9.5, "i", [NAT, RCOMP]),
        # point in the 5.5-6 band
        (5.8, 5.4999, "h", [COMP]),
        (5.8, 2.1, "h", [COMP]),
        (5.6, 6.0001, "g", [RCOMP]),
        (5.6, 7.9, "g", [RCOMP]),
        (5.8, 5.5, "j", [RCOMP, COMP]),
        (5.8, 6.0, "j", [RCOMP, COMP]),
    ],
)
def test_conditions_f_to_j(depth, x, letter, states):
    cond, got, r = judge(depth, mean_depth_mm=x)
    assert (cond, got) == (letter, states)
    assert r.flags[0] & soil.FLAG_OVERLAP_RULE
    assert not r.flags[0] & soil.FLAG_MEAN_OUTSIDE
    assert r.mean_depth_mm[0] == pytest.approx(x)


def test_mean_outside_both_candidates_takes_the_nearer_and_flags_it():
    cond, got, r = judge(9.0, mean_depth_mm=13.0)  # looser than both: natural
    assert (cond, got) == ("f", [NAT])
    assert r.flags[0] & soil.FLAG_MEAN_OUTSIDE
    cond, got, r = judge(8.5, mean_depth_mm=3.0)  # firmer than both: relatively compacted
    assert (cond, got) == ("g", [RCOMP])
    assert r.flags[0] & soil.FLAG_MEAN_OUTSIDE
    cond, got, r = judge(5.8, mean_depth_mm=1.0)  # below the table: compacted is a candidate
    assert (cond, got) == ("h", [COMP])
    assert not r.flags[0] & soil.FLAG_MEAN_OUTSIDE
    cond, got, _ = judge(5.8, mean_depth_mm=9.0)  # x in the other band: the shared state
    assert (cond, got) == ("g", [RCOMP])


def test_paper_sample_13():
    """Depth 5.8237 mm, one neighbour 5.3052 mm: x = 5.5644, condition (j), two hardness values."""
    xy = np.array([[0.0, 0.0], [150.0, 0.0], [900.0, 0.0]])  # the third is outside 200 mm
    r = soil.classify([5.8237, 5.3052, 5.0], xy_mm=xy, model=M)
    assert r.mean_depth_mm[0] == pytest.approx(5.5644, abs=1e-4)
    assert r.n_neighbours[0] == 1
    assert r.condition[0] == "j"
    assert r.states_of(0) == [RCOMP, COMP]
    h = r.hardness_kgcm2[0]
    assert np.isfinite(h[M.index(RCOMP)]) and np.isfinite(h[M.index(COMP)])
    x = 5.56445
    assert h[M.index(RCOMP)] == pytest.approx(
        -2.388e-2 + 8.345e-2 * x - 8.838e-3 * x**2 + 8.914e-4 * x**3 - 1.841e-5 * x**4, rel=1e-12
    )
    assert h[M.index(COMP)] == pytest.approx(
        -6.198e-2 + 1.028e-1 * x + 3.68e-3 * x**2 + 2.499e-5 * x**3, rel=1e-12
    )
    assert r.state_names_joined()[0] == "relatively_compacted+compacted"


def test_yutu_check_value():
    cond, states, r = judge(21.6339)
    assert states == [LOOSE] and cond == "a"
    assert round(float(r.hardness_kgcm2[0, M.index(LOOSE)]), 4) == 0.7124
    assert r.flags[0] & soil.FLAG_STATE_EXTRAPOLATED  # > 20 mm
    assert not r.flags[0] & soil.FLAG_HARDNESS_EXTRAPOLATED  # still within 27.5 mm


# Values computed by hand from eqs. 4-8 (e.g. loose at 10 mm:
# -0.006314 - 0.0221 + 0.47 - 0.2071 + 0.0303 = 0.264786).
HAND = {
    "loose": [(2.5, 0.014418), (10.0, 0.264786), (20.0, 0.657486)],
    "relatively_loose": [(2.5, 0.062959), (10.0, 0.309026), (20.0, 0.815899)],
    "natural": [(2.5, 0.039608), (10.0, 0.340350), (20.0, 0.991060)],
    "relatively_compacted": [(2.5, 0.142716), (10.0, 0.634120), (20.0, 2.295520)],
    "compacted": [(2.5, 0.218410), (10.0, 1.359010), (20.0, 3.665940)],
}


@pytest.mark.parametrize("state", list(HAND))
def test_polynomials_against_hand_values(state):
    for depth, value in HAND[state]:
        assert M.hardness_kgcm2(state, depth) == pytest.approx(value, abs=1e-6)


def test_kpa_and_json_point():
    r = soil.classify([10.0], model=M)
    p = r.point(0)
    assert p["states"] == [NAT]
    assert p["hardness_kpa"][NAT] == pytest.approx(0.340350 * 98.0665, abs=1e-4)


def test_flags_extrapolation_and_clamping():
    r = soil.classify([0.0, 1.0, 25.0, 30.0, np.nan], model=M)
    # 0 mm: compacted polynomial is -0.062 there -> clamped to 0, state extrapolated
    assert r.hardness_kgcm2[0, M.index(COMP)] == 0.0
    assert r.flags[0] & soil.FLAG_HARDNESS_CLAMPED
    assert r.flags[0] & soil.FLAG_STATE_EXTRAPOLATED
    assert r.flags[1] & soil.FLAG_STATE_EXTRAPOLATED and not r.flags[1] & soil.FLAG_HARDNESS_CLAMPED
    assert (
        r.flags[2] & soil.FLAG_STATE_EXTRAPOLATED
        and not r.flags[2] & soil.FLAG_HARDNESS_EXTRAPOLATED
    )
    assert r.flags[3] & soil.FLAG_HARDNESS_EXTRAPOLATED
    assert r.flags[4] & soil.FLAG_INVALID and r.state_code[4] == -1 and r.condition[4] == ""
    assert np.all(np.isnan(r.hardness_kgcm2[4]))
    assert soil.flag_names(r.flags[3]) == ["state_extrapolated", "hardness_extrapolated"]


def test_state_codes_name_every_answer():
    r = soil.classify([18.0, 14.0, 10.0, 7.0, 3.0, 9.0, 5.8], model=M)
    names = [M.code_names[c] for c in r.state_code]
    assert names == [
        "loose",
        "relatively_loose",
        "natural",
        "relatively_compacted",
        "compacted",
        "natural+relatively_compacted",
        "relatively_compacted+compacted",
    ]
    assert np.allclose(r.hardness_mean_kgcm2[5], np.nanmean(r.hardness_kgcm2[5]))
    assert r.hardness_lo_kgcm2[6] < r.hardness_hi_kgcm2[6]


def test_overlap_rule_uses_up_to_n_neighbours_within_the_radius():
    rng = np.random.default_rng(5)
    # A point at 9 mm with 40 rut points at 10.5 mm within 150 mm, and deep points far away.
    ang = rng.uniform(0, 2 * np.pi, 40)
    rad = 150 * np.sqrt(rng.uniform(0, 1, 40))
    near = np.c_[rad * np.cos(ang), rad * np.sin(ang)]
    far = rng.uniform(400, 600, (30, 2))
    xy = np.vstack([[[0.0, 0.0]], near, far])
    depth = np.r_[9.0, np.full(40, 10.5), np.full(30, 19.0)]
    r = soil.classify(depth, xy_mm=xy, model=M, rng=1)
    k = int(r.n_neighbours[0])
    assert 1 <= k <= 10
    assert r.mean_depth_mm[0] == pytest.approx((9.0 + 10.5 * k) / (1 + k))
    assert r.condition[0] == "f" and r.states_of(0) == [NAT]
    # seeded: the same answer twice; the count and radius are parameters
    r2 = soil.classify(depth, xy_mm=xy, model=M, rng=1)
    assert r2.mean_depth_mm[0] == r.mean_depth_mm[0]
    r3 = soil.classify(depth, xy_mm=xy, model=M, rng=1, n_neighbours=3)
    assert r3.n_neighbours[0] <= 3
    r4 = soil.classify(depth, xy_mm=xy, model=M, radius_mm=10.0)
    assert r4.n_neighbours[0] == np.sum(np.linalg.norm(near, axis=1) <= 10.0)


def test_overlap_neighbours_respect_the_mask_and_the_radius():
    xy = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 199.0], [0.0, 201.0]])
    depth = np.array([8.5, 0.1, 11.0, 11.0])
    mask = np.array([True, False, True, True])  # the ground point may not serve
    r = soil.classify(depth, xy_mm=xy, neighbour_mask=mask, model=M)
    assert r.n_neighbours[0] == 1  # only (0, 199); (0, 201) is outside 200 mm
    assert r.mean_depth_mm[0] == pytest.approx((8.5 + 11.0) / 2)
    assert r.condition[0] == "f"


def test_custom_model_file_loads_and_is_used(tmp_path):
    f = tmp_path / "two.toml"
    f.write_text(
        'name = "two"\n'
        "calibrated_depth_mm = [0.0, 30.0]\n"
        '[[states]]\nname = "soft"\ndepth_range_mm = [10.0, 30.0]\nletter = "a"\n'
        "coefficients = [0.0, 0.1]\n"
        '[[states]]\nname = "hard"\ndepth_range_mm = [0.0, 12.0]\nletter = "b"\n'
        'overlap_letter = "c"\ncoefficients = [0.0, 0.5]\n'
        '[[overlaps]]\nstates = ["soft", "hard"]\nletter = "d"\n'
    )
    m = soil.load_model(f)
    r = soil.classify([5.0, 11.0, 20.0], model=m)
    assert list(r.condition) == ["b", "d", "a"]
    assert r.hardness_kgcm2[0, 1] == pytest.approx(2.5)
    assert r.hardness_kgcm2[2, 0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    "text, message",
    [
        ("not toml = = =", "unreadable TOML"),
        ('name = "x"\n', "no [[states]]"),
        ('[[states]]\nname = "a"\ndepth_range_mm = [5, 1]\ncoefficients = [1.0]\n', "low < high"),
        ('[[states]]\nname = "a"\ndepth_range_mm = [1, 5]\ncoefficients = []\n', "coefficients"),
        ('[[states]]\nname = "a"\ndepth_range_mm = [1, 5]\ncoefficients = ["x"]\n', "coefficients"),
    ],
)
def test_malformed_model_files(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(SoilModelError, match=re.escape(message)) as e:
        soil.load_model(f)
    assert str(f) in str(e.value)


def test_vectorised_on_a_million_points():
    rng = np.random.default_rng(0)
    d = rng.uniform(-2, 25, 1_000_000)
    xy = rng.uniform(-1000, 1000, (len(d), 2))
    r = soil.classify(d, xy_mm=xy, neighbour_mask=d > 2, model=M)
    single = ~((d >= 5.5) & (d <= 6)) & ~((d >= 8) & (d <= 9.5))
    # outside the bands the answer is the table's, point by point
    ref = soil.classify(d[single][:1000], model=M)
    assert np.array_equal(r.state_code[single][:1000], ref.state_code)
    assert np.all(r.n_neighbours[~single] <= 10)
    assert np.all(r.state_code >= 0)


def test_implausible_depths_get_no_state_and_no_hardness():
    """Issue 11: a road pair wrote depths of -701 m and hardness 2e11 kg/cm^2."""
    r = soil.classify([701000.0, -800.0, 275.1, -50.1, 275.0, -50.0, 30.0], model=M)
    bad = [0, 1, 2, 3]  # beyond 10 x 27.5 mm, or more than 50 mm above the ground
    for i in bad:
        assert r.flags[i] & soil.FLAG_IMPLAUSIBLE and soil.flag_names(r.flags[i]) == [
            "depth_implausible"]
        assert r.state_code[i] == -1 and r.condition[i] == ""
        assert np.all(np.isnan(r.hardness_kgcm2[i])) and np.isnan(r.hardness_mean_kgcm2[i])
    for i in (4, 5, 6):  # just inside: judged (extrapolated)
        assert not r.flags[i] & soil.FLAG_IMPLAUSIBLE and r.state_code[i] >= 0
    # with a hardness where the fits may be stretched (<= 2 x 27.5 mm), withheld beyond
    assert np.isfinite(r.hardness_mean_kgcm2[5]) and np.isfinite(r.hardness_mean_kgcm2[6])
    assert np.isnan(r.hardness_mean_kgcm2[4]) and r.flags[4] & soil.FLAG_HARDNESS_WITHHELD
    assert np.array_equal(soil.implausible_depth(r.depth_mm, M),
                          [True, True, True, True, False, False, False])
    # the limits are parameters (None disables one)
    assert not soil.implausible_depth([-80.0], M, rough_limit_mm=100.0)[0]
    r2 = soil.classify([-80.0, 701000.0], model=M, rough_limit_mm=None, implausible_factor=None)
    assert not (r2.flags & soil.FLAG_IMPLAUSIBLE).any()
    assert soil.classify([-80.0], model=M, rough_limit_mm=100.0).state_code[0] >= 0
    assert soil.FLAG_IMPLAUSIBLE == 128 and soil.FLAG_NAMES[128] == "depth_implausible"


def test_hardness_is_not_stretched_beyond_twice_the_calibrated_range():
    # the loose fit (eq. 4) at 40 mm (a pothole) is a number a soil can have, flagged
    # extrapolated; at 100 mm it would be 143 kg/cm^2 and at 270 mm 1.3e4: withheld
    r = soil.classify([40.0, 55.0, 55.1, 100.0, 270.0], model=M)
    y40 = np.polynomial.polynomial.polyval(40.0, M.coefficients[0])
    assert r.hardness_mean_kgcm2[0] == pytest.approx(y40) and 1.5 < y40 < 2.5
    assert r.flags[0] & soil.FLAG_HARDNESS_EXTRAPOLATED
    assert np.isfinite(r.hardness_mean_kgcm2[1])
    for i in (2, 3, 4):
        assert np.isnan(r.hardness_mean_kgcm2[i]) and r.flags[i] & soil.FLAG_HARDNESS_WITHHELD
        assert r.state_code[i] == 0 and r.flags[i] & soil.FLAG_STATE_EXTRAPOLATED  # loose
    assert not (r.flags[:2] & soil.FLAG_HARDNESS_WITHHELD).any()
    off = soil.classify([100.0], model=M, hardness_max_factor=None)
    assert np.isfinite(off.hardness_mean_kgcm2[0]) and off.hardness_mean_kgcm2[0] > 100


def test_implausible_points_are_nobodys_neighbour_and_sample_13_is_unchanged():
    xy = np.array([[0.0, 0.0], [150.0, 0.0], [900.0, 0.0], [50.0, 0.0], [0.0, 60.0]])
    r = soil.classify([5.8237, 5.3052, 5.0, 701000.0, -800.0], xy_mm=xy, model=M)
    assert r.mean_depth_mm[0] == pytest.approx(5.5644, abs=1e-4)  # the paper's x
    assert r.n_neighbours[0] == 1 and r.condition[0] == "j"
    assert r.states_of(0) == [RCOMP, COMP]
    assert list(r.state_code[3:]) == [-1, -1]
