"""The verdict on a result (issue 11, part 3): every check trips just past its limit and not
just inside it; zero ruts is ok; a missing figure is "not measured"; the CLI prints the verdict
last and ``--strict`` exits 3."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from lunarviz import verdict as V
from lunarviz.verdict import VerdictLimits, assess

L = VerdictLimits()

# A good result: every figure well within its limits.
GOOD = {
    "metric": True,
    "ground_points": 40_000,
    "ground_inlier_fraction": 0.95,
    "ground_rms_mm": 0.6,
    "ground_sigma_mm": 0.4,
    "rut_points": 60_000,
    "rut_no_surface_fraction": 0.0,
    "disparity_range_px": [96.0, 176.0],
    "rig_disparity_range_px": [90.0, 190.0],
    "depth_outside_calibrated_fraction": 0.03,
    "implausible_depth_fraction": 0.0,
    "plane_tilt_deg": 1.5,
    "camera_height_mm": 1480.0,
    "usable_fraction": 0.9,
    "n_ruts": 2,
    "detectable_fraction": 0.9,
    "min_detectable_depth_mm": 1.5,
    "unmeasured_regions": 0,
    "dropped_unmatched_mm2": 0.0,  # no coarse rut the fine pass dropped unmatched
    "epipolar_native": True,  # a pair rectified through its models, aligned after the check
    "epipolar_matches": 2000,
    "epipolar_median_px": 0.06,
    "epipolar_p95_px": 0.2,
}
EPS = 1e-6


def check(figures: dict, name: str) -> V.Check:
    v = assess(figures)
    return {c.name: c for c in v.checks}[name]


def test_a_good_result_is_ok_with_every_check_measured():
    v = assess(GOOD)
    assert v.status == "ok" and v.reasons == ()
    assert {c.status for c in v.checks} == {"ok"}
    d = v.as_dict()
    assert d["verdict"] == "ok" and d["verdict_reasons"] == []
    assert set(d["checks"]) == {c.name for c in v.checks}
    for c in d["checks"].values():
        assert set(c) == {"name", "value", "limit", "status", "text"}
    json.dumps(d)  # report.json material


# (name, figure key, value just inside, just past doubtful, just past failed or None)
LOW = [
    ("ground_points", "ground_points", L.ground_points_doubtful,
     L.ground_points_doubtful - 1, L.ground_points_failed - 1),
    ("ground_inlier_fraction", "ground_inlier_fraction", L.ground_inlier_doubtful,
     L.ground_inlier_doubtful - EPS, L.ground_inlier_failed - EPS),
    ("usable_fraction", "usable_fraction", L.usable_doubtful, L.usable_doubtful - EPS,
     L.usable_failed - EPS),
    ("rut_points", "rut_points", L.rut_points_doubtful, L.rut_points_doubtful - 1,
     L.rut_points_failed - 1),
    ("detectable_fraction", "detectable_fraction", L.detectable_doubtful,
     L.detectable_doubtful - EPS, None),
]
HIGH = [
    ("rut_no_surface_fraction", "rut_no_surface_fraction", L.no_surface_doubtful,
     L.no_surface_doubtful + EPS, L.no_surface_failed + EPS),
    ("depth_outside_calibrated_fraction", "depth_outside_calibrated_fraction",
     L.outside_calibrated_doubtful, L.outside_calibrated_doubtful + EPS, None),
    ("implausible_depth_fraction", "implausible_depth_fraction", L.implausible_doubtful,
     L.implausible_doubtful + EPS, L.implausible_failed + EPS),
    ("plane_tilt_deg", "plane_tilt_deg", L.tilt_doubtful_deg, L.tilt_doubtful_deg + EPS,
     L.tilt_failed_deg + EPS),
]


@pytest.mark.parametrize("name, key, inside, doubtful, failed", LOW + HIGH)
def test_each_check_trips_just_past_its_limit(name, key, inside, doubtful, failed):
    c = check({**GOOD, key: inside}, name)
    assert c.status == "ok", c.text
    c = check({**GOOD, key: doubtful}, name)
    assert c.status == "doubtful", c.text
    v = assess({**GOOD, key: doubtful})
    assert v.status == "doubtful" and [r.name for r in v.reasons] == [name]
    assert v.as_dict()["verdict_reasons"] == [c.text]
    if failed is not None:
        c = check({**GOOD, key: failed}, name)
        assert c.status == "failed", c.text
        assert assess({**GOOD, key: failed}).status == "failed"
    else:  # doubtful only: even an extreme figure does not fail on its own
        extreme = 0.0 if any(row[0] == name for row in LOW) else 1.0
        assert check({**GOOD, key: extreme}, name).status == "doubtful"


def test_texts_are_the_figure_against_its_limit():
    c = check({**GOOD, "ground_inlier_fraction": 0.41}, "ground_inlier_fraction")
    assert c.text == "ground inlier fraction 0.41 < 0.60: the plane fit may not be on the ground"
    assert (c.value, c.limit) == (0.41, 0.60)
    c = check({**GOOD, "plane_tilt_deg": -12.0}, "plane_tilt_deg")  # the sign does not matter
    assert c.status == "doubtful" and "12.0 deg > 10.0 deg" in c.text
    c = check({**GOOD, "rut_no_surface_fraction": 0.33}, "rut_no_surface_fraction")
    assert c.status == "failed" and "33 % > 25 %" in c.text


def test_ground_rms_against_the_predicted_sigma():
    sigma = 0.4
    limit = L.ground_rms_sigma_factor * sigma + L.ground_rms_floor_mm  # 1.7 mm
    c = check({**GOOD, "ground_sigma_mm": sigma, "ground_rms_mm": limit}, "ground_rms")
    assert c.status == "ok" and c.limit == pytest.approx(limit)
    c = check({**GOOD, "ground_sigma_mm": sigma, "ground_rms_mm": limit + EPS}, "ground_rms")
    assert c.status == "doubtful" and "1.70 mm" in c.text
    assert "3 x the matcher's sigma 0.40 mm" in c.text and "not a plane" in c.text
    # about a surface model the ground is judged against the noise all the same
    c = check({**GOOD, "ground_sigma_mm": sigma, "ground_rms_mm": limit + EPS,
               "ground_model": "surface"}, "ground_rms")
    assert c.status == "doubtful" and "about the surface" in c.text
    assert "not a plane" not in c.text
    c = check({**GOOD, "ground_sigma_mm": sigma, "ground_rms_mm": 50.0}, "ground_rms")
    assert c.status == "doubtful"  # doubtful only
    assert check({**GOOD, "ground_sigma_mm": None}, "ground_rms").status == "not measured"


def test_disparity_range_against_the_rig():
    rig = [90.0, 190.0]
    slack = L.disparity_slack_px
    f = {**GOOD, "rig_disparity_range_px": rig}
    assert check({**f, "disparity_range_px": [90.0 - slack, 190.0]},
                 "disparity_range").status == "ok"
    c = check({**f, "disparity_range_px": [90.0 - slack - 0.5, 190.0]}, "disparity_range")
    assert c.status == "doubtful" and c.value == pytest.approx(slack + 0.5)
    # an overhang larger than the rig's own width (100 px): failed
    c = check({**f, "disparity_range_px": [0.0, 200.0]}, "disparity_range")
    assert c.status == "doubtful" and c.value == pytest.approx(100.0)  # = the width: not yet
    c = check({**f, "disparity_range_px": [0.0, 200.5]}, "disparity_range")
    assert c.status == "failed" and "100.50 px outside > 100 px" in c.text
    # issue 11's sky run: 0-1151 px
    c = check({**f, "disparity_range_px": [0, 1151]}, "disparity_range")
    assert c.status == "failed" and "0 to 1151 px" in c.text and "90 to 190 px" in c.text
    # a narrow search beside the rig's range: nowhere near what the rig can see
    c = check({**f, "disparity_range_px": [300, 310]}, "disparity_range")
    assert c.status == "failed"
    # a narrower search inside the rig's range (the surface only) is fine
    assert check({**f, "disparity_range_px": [120, 150]}, "disparity_range").status == "ok"


def test_camera_height_plausibility():
    (d_lo, d_hi), (f_lo, f_hi) = L.camera_height_doubtful_mm, L.camera_height_failed_mm
    for v, want in [(d_lo, "ok"), (d_hi, "ok"), (d_lo - 1, "doubtful"), (d_hi + 1, "doubtful"),
                    (f_lo - 1, "failed"), (f_hi + 1, "failed"), (f_lo, "doubtful")]:
        c = check({**GOOD, "camera_height_mm": v}, "camera_height_mm")
        assert c.status == want, (v, c.text)


def test_no_rut_in_this_pair_is_ok():
    f = {**GOOD, "n_ruts": 0, "rut_points": 0, "depth_outside_calibrated_fraction": None,
         "implausible_depth_fraction": None, "rut_no_surface_fraction": None}
    v = assess(f)
    assert v.status == "ok", v.reason_texts
    c = {c.name: c for c in v.checks}["rut_points"]
    assert c.status == "ok" and c.text == "no rut in this pair"
    # ruts found but too few points: doubtful, not ok
    assert assess({**GOOD, "n_ruts": 1, "rut_points": 50}).status == "doubtful"
    assert assess({**GOOD, "n_ruts": 1, "rut_points": 0}).status == "failed"


def test_missing_figures_are_not_measured():
    for key in GOOD:
        f = dict(GOOD)
        del f[key]
        v = assess(f)
        assert v.status == "ok", (key, v.reason_texts)
        assert assess({**GOOD, key: None}).status == "ok"
    f = {k: v for k, v in GOOD.items() if k != "plane_tilt_deg"}
    c = check(f, "plane_tilt_deg")
    assert c.status == "not measured" and c.value is None and "not measured" in c.text
    assert check({**GOOD, "ground_inlier_fraction": float("nan")},
                 "ground_inlier_fraction").status == "not measured"
    # nothing measured at all is not an ok
    v = assess({})
    assert v.status == "doubtful" and "not assessed" in v.reason_texts[0]


def test_projective_is_failed_and_mm_figures_are_ignored():
    v = assess({**GOOD, "metric": False, "camera_height_mm": 1e9})
    assert v.status == "failed"
    assert [r.name for r in v.reasons] == ["metric"]
    assert "projective" in v.reason_texts[0]
    assert {c.name: c for c in v.checks}["camera_height_mm"].status == "not measured"


def test_failed_reasons_come_first():
    v = assess({**GOOD, "ground_inlier_fraction": 0.5, "rut_no_surface_fraction": 0.9})
    assert v.status == "failed"
    assert [r.status for r in v.reasons] == ["failed", "doubtful"]


def test_limits_are_a_session_toml_table():
    """``[reconstruct.verdict]``: every field has a default and a docstring entry."""
    doc = VerdictLimits.__doc__
    for f in dataclasses.fields(VerdictLimits):
        assert f.name in doc, f.name
    strict = dataclasses.replace(L, ground_inlier_doubtful=0.99)
    assert assess(GOOD, strict).status == "doubtful"
    assert np.isfinite(L.rough_ground_mm) and L.implausible_depth_factor == 10.0


# --------------------------------------------------------------------------- the CLI


@pytest.fixture
def fake_session(tmp_path, monkeypatch):
    """A session folder whose reconstruction returns a crafted report (no pipeline run)."""
    import types

    import cv2

    import lunarviz.reconstruct as rc

    img = np.full((8, 8, 3), 128, np.uint8)
    for name in ("left.png", "right.png"):
        cv2.imwrite(str(tmp_path / name), img)
    holder = {}

    def fake(session, cfg=None, write=True, force=False):
        return types.SimpleNamespace(report=holder["report"], metric=holder.get("metric", True))

    monkeypatch.setattr(rc, "reconstruct", fake)

    def use(report: dict, metric: bool = True):
        holder["report"], holder["metric"] = report, metric
        return tmp_path

    return use


def report_of(v: V.Verdict, **extra) -> dict:
    return {"counts": {"points": 1000, "rut_points": 400, "ground_points": 600,
                       "dropped_reprojection": 3},
            "depth_mm_rut": {"n": 400, "median": 9.5, "p95": 14.0}, **v.as_dict(), **extra}


def test_cli_prints_an_ok_verdict_last_on_stdout(run_cli, fake_session):
    s = fake_session(report_of(assess(GOOD)))
    code, out, err = run_cli("reconstruct", s, "--strict")
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    assert lines[-1] == "verdict: ok"
    assert "rut depth median 9.50 mm" in lines[0]


def test_cli_doubtful_goes_to_stderr_and_strict_exits_3(run_cli, fake_session):
    v = assess({**GOOD, "ground_inlier_fraction": 0.41, "plane_tilt_deg": 12.0})
    s = fake_session(report_of(v))
    code, out, err = run_cli("reconstruct", s)
    assert code == 0  # without --strict a doubtful result is still a result
    assert "verdict" not in out
    last = err.strip().splitlines()[-1]
    assert last == "verdict: doubtful — " + "; ".join(v.reason_texts)
    assert "ground inlier fraction 0.41 < 0.60: the plane fit may not be on the ground" in last
    code, out, err = run_cli("reconstruct", s, "--strict")
    assert code == 3 and err.strip().splitlines()[-1].startswith("verdict: doubtful — ")


def test_cli_failed_and_strict(run_cli, fake_session):
    v = assess({**GOOD, "metric": False})
    s = fake_session(report_of(v), metric=False)
    code, out, err = run_cli("reconstruct", s, "--strict")
    assert code == 3
    assert "projective reconstruction: no millimetres" in out
    assert err.strip().splitlines()[-1].startswith("verdict: failed — projective")


def test_cli_no_rut_in_this_pair(run_cli, fake_session):
    v = assess({**GOOD, "n_ruts": 0, "rut_points": 0})
    rep = report_of(v, ruts={"n_tracks": 0, "n_depressions": 0})
    rep["depth_mm_rut"] = {"n": 0}
    code, out, err = run_cli("reconstruct", fake_session(rep), "--strict")
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    assert lines[-2:] == ["no rut in this pair", "verdict: ok; no rut in this pair"]
    # with the finder's noise figures the last stdout line says how deep one had to be
    rep["rut"] = {"noise": {"min_detectable_depth_mm": 2.92,
                            "relief_min_detectable_depth_mm": 11.87}}
    code, out, err = run_cli("reconstruct", fake_session(rep), "--strict")
    assert code == 0 and err == ""
    assert out.strip().splitlines()[-1] == (
        "verdict: ok; no rut in this pair (one 2.9 mm deep or more would have been seen; "
        "against this ground's roughness one 11.9 mm deep or more, pixel by pixel)")
    # doubtful: the verdict goes to stderr, the last stdout line still says it
    bad = report_of(assess({**GOOD, "n_ruts": 0, "rut_points": 0, "plane_tilt_deg": 12.0}),
                    ruts={"n_tracks": 0, "n_depressions": 0},
                    rut={"noise": {"min_detectable_depth_mm": 1.04}})
    code, out, err = run_cli("reconstruct", fake_session(bad))
    assert out.strip().splitlines()[-1] == ("no rut in this pair (one 1.0 mm deep or more "
                                            "would have been seen)")
    assert err.strip().splitlines()[-1].startswith("verdict: doubtful")
    # candidates the fine pass did not confirm are outside the claim, and the line says so
    # (the tracks within the matcher's noise are below the claimed depth: not counted)
    bad["rut"]["dropped"] = [{"reason": "shallow"}, {"reason": "unmatched"},
                             {"reason": "below_noise"}]
    code, out, err = run_cli("reconstruct", fake_session(bad))
    assert out.strip().splitlines()[-1] == (
        "no rut in this pair (one 1.0 mm deep or more would have been seen; 2 candidates the "
        "coarse pass found were not confirmed by the fine pass: ruts.json 'dropped')")
    bad["rut"] = {"dropped": [{"reason": "shallow"}]}
    code, out, err = run_cli("reconstruct", fake_session(bad))
    assert out.strip().splitlines()[-1] == (
        "no rut in this pair (1 candidate the coarse pass found was not confirmed by the fine "
        "pass: ruts.json 'dropped')")
    assert "projective" not in lines[0]  # millimetres, just no rut
    # one track found: no such line
    rep["ruts"] = {"n_tracks": 1, "n_depressions": 0}
    _, out, _ = run_cli("reconstruct", fake_session(rep))
    assert "no rut in this pair" not in out


def test_cli_old_report_without_a_verdict_is_not_assessed(run_cli, fake_session):
    rep = report_of(assess(GOOD), skipped=True)
    del rep["verdict"], rep["verdict_reasons"]
    s = fake_session(rep)
    code, out, err = run_cli("reconstruct", s)
    assert code == 0 and "up to date" in out
    assert err.strip().splitlines()[-1] == "verdict: not assessed (report.json has no verdict)"
    code, _, _ = run_cli("reconstruct", s, "--strict")
    assert code == 3


def test_cli_input_errors_stay_exit_2(run_cli, tmp_path):
    code, _, err = run_cli("reconstruct", tmp_path / "nowhere", "--strict")
    assert code == 2 and "not a folder" in err


def test_figure_helpers():
    from lunarviz import soil

    m = soil.load_model()
    f = V.depth_figures([5.0, 10.0, 30.0, -1.0, 701000.0, -800.0, np.nan, 20.0], m)
    assert f["depth_outside_calibrated_fraction"] == pytest.approx(4 / 7)  # 30, -1, 701000, -800
    assert f["implausible_depth_fraction"] == pytest.approx(2 / 7)
    assert V.depth_figures([np.nan], m)["implausible_depth_fraction"] is None
    strict = dataclasses.replace(L, rough_ground_mm=0.5)
    assert V.depth_figures([-1.0, 5.0], m, strict)["implausible_depth_fraction"] == 0.5
    n = np.array([0.0, -np.sqrt(0.5), -np.sqrt(0.5)])
    p = V.plane_figures(2 * n, 2 * 1480.0, expected_normal=-n)
    assert p["camera_height_mm"] == pytest.approx(1480.0)
    assert p["plane_tilt_deg"] == pytest.approx(0.0, abs=1e-6)
    tilted = np.array([0.0, -np.sin(np.radians(57)), -np.cos(np.radians(57))])
    assert V.plane_figures(tilted, 1000.0, n)["plane_tilt_deg"] == pytest.approx(12.0)
    assert V.plane_figures(n, 1000.0)["plane_tilt_deg"] is None


def test_a_rig_that_cannot_see_ruts_is_doubtful_not_ok():
    # "no rut" from a rig whose depth noise hides ruts on most of the surface is no answer
    blind = V.assess({"metric": True, "n_ruts": 0, "rut_points": 0,
                      "detectable_fraction": 0.12, "min_detectable_depth_mm": 7.5})
    assert blind.status == "doubtful"
    (r,) = blind.reasons
    assert r.name == "detectable_fraction" and "12 %" in r.text and "7.5 mm" in r.text
    sees = V.assess({"metric": True, "n_ruts": 0, "rut_points": 0,
                     "detectable_fraction": 0.31})
    assert sees.status == "ok"
    assert next(c for c in sees.checks if c.name == "detectable_fraction").status == "ok"
