"""A session holding just two rover products runs end to end, in the rover's frame, and says
how well the pair is aligned (issue 21 parts 3-5), on the cropped Mars 2020 products of
tests/data/m20_stereo_pds_sol709_711 (README there).

Truth: the labels' camera models (each camera's pose in ``ROVER_NAV_FRAME``, whose origin lies
on the ground under the rover: the left camera's height is ``-C_z``), the pixel each point was
measured at (its ray through the label's own model), and the pixels of the products."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pds_inputs as P
import pytest

from lunarviz import verdict as V
from lunarviz.batch.traverse import find_sessions
from lunarviz.calibration import camera_models as cm
from lunarviz.cli import main
from lunarviz.errors import CalibrationError
from lunarviz.imageio import pair_to_u8, to_gray_u8
from lunarviz.output import read_output
from lunarviz.products import read_product
from lunarviz.reconstruct import _load_inputs
from lunarviz.rover_frame import left_to_rover, rig_from_products
from lunarviz.session import open_session


def _session(dst, *products):
    dst.mkdir(parents=True)
    for p in products:
        shutil.copy(p, dst / p.name)
    return dst


def _label_model(product):
    prod = read_product(product)
    return cm.from_label(prod.camera_model, prod.size, where=str(product))


@pytest.fixture(scope="module")
def navcam(tmp_path_factory):
    """The Navcam crop pair as a session of its two .IMG files, reconstructed by the command."""
    s = _session(tmp_path_factory.mktemp("rover") / "navcam", P.NL, P.NR)
    assert main(["reconstruct", str(s)]) == 0
    out = read_output(s / "output")
    return s, out, json.loads((s / "output" / "ruts.json").read_text())


def test_navcam_products_run_in_the_rover_frame(navcam):
    s, out, ruts = navcam
    r = out.report
    assert r["calibration"] == {"source": "labels", "note": None}
    assert r["metric"] and r["rectification"]["stats"]["native"] == "CAHVORE/CAHVORE"
    # the pair as aligned as the target asks, and the verdict says so
    e = r["epipolar"]
    assert e["after_median_px"] <= 0.2 and e["after_p95_px"] <= 0.6 and e["n"] > 300
    assert r["checks"]["epipolar_alignment"]["status"] == "ok"
    # the left camera where its label puts it (mm), and the camera height above the fitted
    # ground against -C_z, the camera's height over the frame's origin on the ground
    C = _label_model(P.NL).center
    rf = r["rover_frame"]
    assert rf["frame"].startswith("ROVER_NAV_FRAME")
    np.testing.assert_allclose(rf["camera_centre_mm"], 1000 * C, atol=0.01)
    assert rf["camera_height_frame_mm"] == pytest.approx(-1000 * C[2], abs=0.01)
    assert abs(rf["camera_height_mm"] / (-1000 * C[2]) - 1) <= 0.05
    assert rf["plane_tilt_deg"] < 10.0  # the rover stands on the ground it looks at
    # ruts.json carries the same frame (its ruts' centrelines: none in this view)
    assert ruts["rover_frame"] == {k: v for k, v in rf.items() if k != "ruts"}


def test_navcam_points_project_to_their_pixels_through_the_label_model(navcam):
    """Every point, taken into the rover frame, projects through the label's CAHVORE model to
    the left pixel it was measured at; and plane_rover gives it the depth ground.json does."""
    s, out, _ = navcam
    rig, note = rig_from_products(s / P.NL.name, s / P.NR.name, (1024, 480))
    assert note is None and rig.native
    R, t = left_to_rover(rig)
    pts = np.asarray(out.points_mm, float)
    rover = pts @ R.T + t
    uv = _label_model(P.NL).project(rover / 1000.0)
    err = np.linalg.norm(uv - np.asarray(out.uv, float), axis=1)
    # enough points for a p99 (the ground model fitted once keeps ~600 on this crop)
    assert len(err) > 300 and np.percentile(err, 99) < 0.05
    plane = out.report["plane"]
    pr = out.report["rover_frame"]["plane_rover"]
    d_left = pts @ np.asarray(plane["normal"]) + plane["offset_mm"]
    d_rover = rover @ np.asarray(pr["normal"]) + pr["offset_mm"]
    assert np.linalg.norm(pr["normal"]) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(d_rover, d_left, atol=0.05)


def test_mastcamz_toed_in_crop_is_refined_and_searched_where_its_scene_is(tmp_path):
    """The Mastcam-Z crop: its models leave ~4.4 px of vertical offset, the check refines the
    right camera's pose below the targets, and the search covers the scene (the toed-in pair's
    points at infinity sit ~770 px left of it)."""
    s = _session(tmp_path / "mcz", P.ZL, P.ZR)
    assert main(["reconstruct", str(s)]) == 0  # end to end, no refusal
    rep = json.loads((s / "output" / "report.json").read_text())
    e = rep["epipolar"]
    assert rep["calibration"]["source"] == "labels" and e["refined"] and e["median_px"] > 2.0
    assert e["after_median_px"] <= 0.2 and e["after_p95_px"] <= 0.6
    chk = rep["checks"]["epipolar_alignment"]
    assert chk["status"] == "ok" and "refined from" in chk["text"]
    lo, hi = rep["verdict_figures"]["rig_disparity_range_px"]
    assert rep["rectification"]["stats"]["d_inf_px"] < -700
    assert lo <= e["disparity_px"][0] and e["disparity_px"][1] <= hi and -1024 < lo < hi < 1024
    coarse = rep["rut"]["coarse"]  # what the coarse pass found lies inside the rig's range
    c_lo, c_hi = (v / coarse["scale"] for v in coarse["disparity_range_px"])
    assert lo - 1 <= c_lo < c_hi <= hi + 1 and coarse["matched_px"] > 10000
    # the shallowest rut the rig tells there (issue 20: <= 3 mm; the coarse scale chosen for
    # it, lunarviz.rutfinding.coarse_scale), from the matcher's noise, not the relief
    noise = rep["rut"]["noise"]
    assert coarse["scale_choice"]["target_mm"] == 3.0
    assert noise["min_detectable_depth_mm"] <= 3.0, (noise, coarse["scale_choice"])
    assert noise["min_detectable_depth_mm"] < noise["relief_min_detectable_depth_mm"]
    assert rep["rover_frame"]["camera_centre_mm"] == pytest.approx(
        list(1000 * _label_model(P.ZL).center), abs=0.01)


def test_products_without_a_model_fall_back_and_say_so(tmp_path):
    s = _session(tmp_path / "nomodel", P.NR)
    P.without_camera_model(P.NL, s / P.NL.name)
    left, right, rig, note = _load_inputs(open_session(s))
    assert rig is None
    assert P.NL.name in note and P.NR.name not in note and "GEOMETRIC_CAMERA_MODEL" in note
    v = V.assess({"metric": False, "uncalibrated_reason": note})
    assert v.status == V.FAILED and note in v.reason_texts[0]


def test_an_unreadable_model_is_refused_in_one_line(tmp_path):
    s = _session(tmp_path / "lin7", P.NR)
    P.with_label_value(P.NL, s / P.NL.name, "MODEL_COMPONENT_8", "7.0")
    with pytest.raises(CalibrationError) as e:
        _load_inputs(open_session(s))
    assert P.NL.name in str(e.value) and "\n" not in str(e.value)


def test_a_deep_pair_gets_one_gain_for_both_images():
    rng = np.random.default_rng(3)
    left = rng.integers(12000, 16000, (60, 80)).astype(np.uint16)  # 14 bits, 4000 levels
    right = left + np.uint16(400)  # the same scene, brighter by 400 DN
    a, b = pair_to_u8(left, right)
    assert a.dtype == b.dtype == np.uint8 and a.min() == 0 and b.max() == 255
    both = (a > 0) & (a < 255) & (b > 0) & (b < 255)
    diff = b[both].astype(int) - a[both].astype(int)
    assert both.sum() > 2000 and diff.max() - diff.min() <= 1  # one gain: a constant shift
    assert len(np.unique(a)) > 200  # the highest-bit shift keeps 63 of them (>> 6)
    assert len(np.unique(to_gray_u8(left))) <= 64
    eight = rng.integers(0, 256, (8, 8, 3)).astype(np.uint8)
    same = pair_to_u8(eight, eight[::-1])
    assert same[0] is eight and np.array_equal(same[1], eight[::-1])  # 8-bit: untouched


def test_the_joint_stretch_lets_the_navcam_pair_match():
    """The Navcam RAD crops fill few of their 15 bits: SIFT finds several times as many matches
    on the jointly stretched pair as on the highest-bit shift."""
    lg, rg = (read_product(p).image() for p in (P.NL, P.NR))
    sift = cv2.SIFT_create(2000)

    def matches(a, b):
        ka, da = sift.detectAndCompute(a, None)
        kb, db = sift.detectAndCompute(b, None)
        if da is None or db is None:
            return 0
        pairs = cv2.BFMatcher().knnMatch(da, db, k=2)
        return sum(1 for m in pairs if len(m) == 2 and m[0].distance < 0.7 * m[1].distance)

    shifted = matches(to_gray_u8(lg), to_gray_u8(rg))
    stretched = matches(*pair_to_u8(lg, rg))
    assert stretched > 2.5 * shifted and stretched > 300


def test_batch_takes_a_folder_of_two_products_as_a_session(tmp_path):
    _session(tmp_path / "trav" / "a", P.NL, P.NR)
    _session(tmp_path / "trav" / "b", P.ZL)  # one product: no session
    assert [st.session for st in find_sessions(tmp_path / "trav")] == ["a"]


@pytest.mark.parametrize("after, status", [((0.06, 0.2), V.OK), ((0.3, 0.5), V.DOUBTFUL),
                                           ((0.1, 0.7), V.DOUBTFUL), ((1.5, 2.5), V.FAILED)])
def test_the_verdict_judges_the_alignment_after_the_check(after, status):
    check = {"n": 2238, "median_px": 4.35, "p95_px": 4.78, "refined": True,
             "after_median_px": after[0], "after_p95_px": after[1], "rotation_deg": 0.0468,
             "baseline_deg": 0.0233, "right_scale": 1.0}
    c = V._check_epipolar(V.epipolar_figures(check, True), V.VerdictLimits())
    assert c.status == status and c.value == list(after)
    assert "refined from 4.35 / 4.78 px" in c.text and f"median {after[0]:.2f} px" in c.text
    assert V._check_epipolar(V.epipolar_figures(None, False), V.VerdictLimits()).status == \
        V.NOT_MEASURED
    few = V._check_epipolar(V.epipolar_figures(None, True, 9), V.VerdictLimits())
    assert few.status == V.DOUBTFUL and "only 9 feature matches" in few.text


def test_the_sand_gap_between_plates_is_an_open_valley_not_a_hollow(navcam):
    """Real plated ground (no wheel track in view): the smooth ground model dips over the
    sand between two slabs, and the gap (~160 x 55 mm, ~3 mm below the model) reads as a
    compact hollow. Along its long axis the sand goes on at the floor's level, so it is an
    `open` dropped record, not a depression (before the straightedge rule it was a coarse
    depression the fine pass dropped unmatched, which made the verdict doubtful)."""
    _, _, ruts = navcam
    assert ruts["ruts"] == []
    gaps = [d for d in ruts["dropped"] if d["reason"] == "open"]
    assert len(gaps) == 1 and gaps[0]["was"] == "depression" and gaps[0]["outline_uv"]
    g = gaps[0]
    assert 100.0 < g["length_mm"] < 250.0 and g["width_mm"] < 100.0
    # the floor lies less than half its depth below the straightedge along it
    assert g["lengthwise_dip_mm"] < 0.5 * g["depth_mm_coarse"]["median"]
    assert "open at its ends" in g["text"]
    assert not [d for d in ruts["dropped"] if d["reason"] == "unmatched"]
