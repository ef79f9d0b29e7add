"""Wide ruts (a Curiosity wheel, 400 mm): the ground model is set for the session's wheel
(:func:`lunarviz.config.wheel_prior`: the envelope's closing, the cut-off below the model),
and the lab wheel's results stay exactly as they were.

Truth: the demo's rendered scenes (``ground_truth/``: the rut ids per pixel and the depth below
the undisturbed surface). The msl scene at scale 0.25 (seed 7, JSC-1A: two 440 mm wide,
7.2 mm deep tracks at x = +-400 mm) measured 2 tracks, IoU 0.94, rut-floor depth error median
0.44 mm, bias -0.01 mm with the prior; without it no track and a bias of -7.1 mm (the ground
model follows the ruts). docs/measured.md, "Wide ruts (Curiosity / Perseverance wheels)".
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from bench.bench_terrain import depth_error, score
from lunarviz.config import config_from_dict, wheel_prior
from lunarviz.provenance import session_config
from lunarviz.reconstruct import reconstruct
from lunarviz.scenes import demo
from lunarviz.session import open_session

SCALE = 0.25
DEPTH_BOUND_MM = 1.0  # median |error| of the rut floor's depth (measured 0.44 mm)
BIAS_BOUND_MM = 0.5  # |median error| (measured -0.01 mm; -7.1 mm without the scaling)


@pytest.fixture(scope="module")
def msl(tmp_path_factory):
    root = tmp_path_factory.mktemp("wide") / "msl"
    demo.make_demo(root, seed=7, scale=SCALE, soil="JSC-1A", wheel_preset="msl")
    return root


def _measure(root, cfg) -> dict:
    rec = reconstruct(root, cfg, write=False, force=True)
    ruts = tuple(r for r in rec.ruts if r.kind in ("track", "depression"))
    out = score(root, dataclasses.replace(rec, ruts=ruts))
    out.update(depth_error(root, rec))
    out["terrain"] = rec.report["rut"]["terrain"]
    return out


def test_msl_wheel_ruts_are_found_and_measured(msl):
    ses = open_session(msl)
    cfg = session_config(ses)
    ter = cfg.rutfind.terrain
    assert (ter.wheel_width_mm, ter.wheel_from) == (400.0, "[rover] wheel_width_mm")
    assert (ter.close_mm, ter.k_below, ter.smooth_mm) == (600.0, 2.5, 450.0)
    got = _measure(msl, cfg)
    assert got["terrain"]["wheel"]["width_mm"] == 400.0
    assert got["features_found"] == 2 and got["tracks_reported"] == 2, got
    assert not got["phantoms"]
    assert got["iou"] >= 0.85
    assert got["median_abs_mm"] <= DEPTH_BOUND_MM
    assert abs(got["bias_mm"]) <= BIAS_BOUND_MM
    # the same scene with the lab wheel's scales: the ground model follows the ruts
    off = _measure(msl, config_from_dict(ses.config.get("reconstruct", {})))
    assert not (off["median_abs_mm"] <= DEPTH_BOUND_MM and abs(off["bias_mm"]) <= BIAS_BOUND_MM
                and off["features_found"] == 2), off


def test_user_settings_are_not_scaled():
    table = {"rover": {"preset": "perseverance"},
             "reconstruct": {"rutfind": {"terrain": {"k_below": 4.0}}}}
    cfg = wheel_prior(config_from_dict(table["reconstruct"]), table)
    ter = cfg.rutfind.terrain
    assert ter.wheel_width_mm == 300.0 and ter.wheel_from == "[rover] preset 'perseverance'"
    assert ter.k_below == 4.0  # set by the user
    assert ter.close_mm == pytest.approx(450.0)
    # [reconstruct.rutfind] wheel_width_mm comes first
    table["reconstruct"]["rutfind"]["wheel_width_mm"] = 150.0
    cfg = wheel_prior(config_from_dict(table["reconstruct"]), table)
    assert cfg.rutfind.terrain.wheel_from == "[reconstruct.rutfind] wheel_width_mm"
    assert cfg.rutfind.terrain.close_mm == 0.0


@pytest.mark.parametrize("width", [110.0, 150.0])
def test_lab_wheel_configuration_is_unchanged(width):
    table = {"rover": {"wheel_radius_mm": 100.0, "wheel_width_mm": width}}
    base = config_from_dict({})
    cfg = wheel_prior(base, table)
    assert cfg.rutfind.terrain.wheel_width_mm == width
    assert dataclasses.replace(cfg.rutfind.terrain, wheel_width_mm=None, wheel_from="") \
        == base.rutfind.terrain
    assert dataclasses.replace(cfg, rutfind=base.rutfind) == base
    assert wheel_prior(base, {}) is base


def _without_k_eq(path) -> tuple[dict, list]:
    """ruts.json's records without their k_eq fields (the stiffness reads the [rover] table:
    "no [rover] table" / "[rover] has no wheel_load_n"), and those fields."""
    data = json.loads(path.read_text(encoding="utf-8"))
    dropped = []
    for r in data["ruts"]:
        dropped += [k for k in list(r) if k.startswith("k_eq") and r.pop(k) is not None]
    return data, dropped


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A lab-wheel demo scene (seed 3, scale 0.2: two tracks 106-122 mm wide as measured)
    reconstructed with no wheel known. Read-only: copy it before writing into it."""
    a = tmp_path_factory.mktemp("lab") / "a"
    demo.make_demo(a, seed=3, scale=0.2)
    (a / "session.toml").write_text("", encoding="utf-8")
    reconstruct(a, None, write=True, force=True)
    return a


def test_lab_wheel_ruts_are_bit_identical(lab, tmp_path):
    """A lab-wheel demo scene without and with a [rover] table of 150 mm (the gate's scale 1):
    the same ruts.json but for the k_eq fields that read the table; the same bytes with the
    wheel prior left out of the same session."""
    a = lab
    b = tmp_path / "b"
    shutil.copytree(a, b, ignore=shutil.ignore_patterns("output"))
    (b / "session.toml").write_text("[rover]\nwheel_radius_mm = 100.0\nwheel_width_mm = 150.0\n",
                                    encoding="utf-8")
    reconstruct(b, None, write=True, force=True)
    assert session_config(open_session(b)).rutfind.terrain.wheel_width_mm == 150.0
    got_a, _ = _without_k_eq(a / "output" / "ruts.json")
    got_b, dropped = _without_k_eq(b / "output" / "ruts.json")
    assert got_a == got_b and set(dropped) <= {"k_eq_why_none"}
    assert sum(r["kind"] == "track" for r in got_a["ruts"]) == 2
    ruts_b = (b / "output" / "ruts.json").read_bytes()
    ses = open_session(b)
    reconstruct(b, config_from_dict(ses.config.get("reconstruct", {})), write=True, force=True)
    assert (b / "output" / "ruts.json").read_bytes() == ruts_b


def test_a_track_far_narrower_than_the_wheel_is_not_its_rut(lab, tmp_path):
    """The same lab scene with a 300 mm wheel declared (its ground start left as the lab
    wheel's): its tracks, 106-122 mm wide, are narrower than 0.6 x 300 mm, so neither is
    reported; each is a `narrow` dropped record with the width the scene without a wheel
    measured. (On the real Mastcam-Z pair with Perseverance's wheel this is the sand strip
    between slabs: docs/measured.md, "A track narrower than the wheel".)"""
    seen = json.loads((lab / "output" / "ruts.json").read_text(encoding="utf-8"))
    widths = sorted(r["width_mm"] for r in seen["ruts"] if r["kind"] == "track")
    assert len(widths) == 2 and max(widths) < 0.6 * 300.0
    c = tmp_path / "c"
    shutil.copytree(lab, c, ignore=shutil.ignore_patterns("output"))
    (c / "session.toml").write_text(
        "[reconstruct.rutfind]\nwheel_width_mm = 300.0\n"
        "[reconstruct.rutfind.terrain]\nclose_mm = 0.0\nk_below = 4.685\n", encoding="utf-8")
    reconstruct(c, None, write=True, force=True)
    out = json.loads((c / "output" / "ruts.json").read_text(encoding="utf-8"))
    assert [r for r in out["ruts"] if r["kind"] == "track"] == []
    narrow = [r for r in out["dropped"] if r["reason"] == "narrow"]
    assert len(narrow) == 2 and all(r["was"] == "track" and r["outline_uv"] for r in narrow)
    assert all(r["wheel_width_mm"] == 300.0 and "300 mm wheel" in r["text"] for r in narrow)
    # the coarse widths: within 15 % of the fine outlines the scene without a wheel reported
    np.testing.assert_allclose(sorted(r["width_mm"] for r in narrow), widths, rtol=0.15)


#: the cropped real Mars 2020 Navcam pair (tests/data, its README): flat plates with sand
#: between them, no wheel track in view
NAVCAM = ("NLMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG",
          "NRMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG")


def test_sand_between_slabs_is_no_hollow_under_the_wide_start(tmp_path):
    """Real plated ground with Perseverance's wheel: the closed envelope bridges the sand
    between the slabs, and those gaps are not claimed as depressions (each a `bridged`
    record instead); without the wheel the same pair reports nothing either."""
    from pathlib import Path

    src = Path(__file__).parent / "data" / "m20_stereo_pds_sol709_711"
    for n in NAVCAM:
        shutil.copyfile(src / n, tmp_path / n)
    (tmp_path / "session.toml").write_text(
        "[reconstruct.rutfind]\nwheel_width_mm = 400.0\ntrack_width_mm = 2300.0\n",
        encoding="utf-8")
    reconstruct(tmp_path, None, write=True, force=True)
    out = json.loads((tmp_path / "output" / "ruts.json").read_text(encoding="utf-8"))
    report = json.loads((tmp_path / "output" / "report.json").read_text(encoding="utf-8"))
    assert report["rut"]["terrain"]["wheel"]["close_mm"] == 600.0
    assert out["ruts"] == [], [(r["kind"], r["width_mm"]) for r in out["ruts"]]
    bridged = [r for r in out["dropped"] if r["reason"] == "bridged"]
    assert bridged and all(r["width_mm"] < 600.0 and r["outline_uv"] for r in bridged)
    assert all("not reported" in r["text"] for r in bridged)


def test_a_pothole_beside_wide_ruts_is_still_a_hollow(tmp_path):
    """A rendered pothole (exact truth) in a Curiosity-wheel scene: narrower than the closing,
    but a hollow against the ground fitted without it too, so it is reported."""
    root = tmp_path / "msl_pothole"
    demo.make_demo(root, seed=7, scale=SCALE, soil="JSC-1A", wheel_preset="msl",
                   depression="pothole")
    got = _measure(root, session_config(open_session(root)))
    assert got["features_found"] == got["features_required"] == 3, got
    assert got["tracks_reported"] == 2 and got["depressions_reported"] == 1
    assert not got["phantoms"]
