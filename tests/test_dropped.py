"""The coarse ruts the fine pass drops are listed and judged, never a silent "no rut"
(lunarviz.rutfinding.dropped, lunarviz.verdict's dropped check, ruts.json's "dropped")."""

from __future__ import annotations

import numpy as np
import pytest

from lunarviz.output import ruts_json
from lunarviz.rutfinding.dropped import (
    UNMATCHED_SHARE,
    below_noise_records,
    dropped_records,
    joined,
    narrow_records,
    open_records,
)
from lunarviz.rutfinding.geometry import Rut
from lunarviz.verdict import assess, dropped_figures

H, W, STRIDE, MIN_POINTS = 120, 200, 2, 30


def _rut(i: int, kind: str, area: float, box) -> Rut:
    x0, y0, x1, y1 = box
    outline = [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)]
    return Rut(id=i, kind=kind, area_mm2=area, length_mm=100.0, width_mm=50.0,
               depth_mm={"median": 6.0, "p95": 9.0, "max": 11.0, "mean": 6.5}, n_px=400,
               centreline_mm=np.zeros((1, 3)), outline_uv=outline)


BOXES = {1: (10, 10, 50, 50), 2: (80, 20, 120, 60), 3: (140, 40, 180, 100)}


@pytest.fixture()
def case():
    """Three coarse ruts 40 x 40 / 40 x 40 / 40 x 60 px: 1 fully matched by the fine grid but
    only 5 of its points deep enough (refuted), 2 matched on 1 grid point in 9 (unmatched),
    3 fully matched and confirmed (kept)."""
    labels = np.zeros((H, W), np.int32)
    for i, (x0, y0, x1, y1) in BOXES.items():
        labels[y0:y1, x0:x1] = i
    ys, xs = np.mgrid[0:H:STRIDE, 0:W:STRIDE]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    lab = labels[xy[:, 1].astype(int), xy[:, 0].astype(int)]
    keep = (lab != 2) | ((xy[:, 0] % 6 == 0) & (xy[:, 1] % 6 == 0))  # rut 2: 1 point in 9
    xy = xy[keep]
    ruts = (_rut(1, "track", 3000.0, BOXES[1]), _rut(2, "depression", 2600.0, BOXES[2]),
            _rut(3, "track", 5000.0, BOXES[3]))
    counts = np.array([0, 5, 10, 600])  # confirming fine points per coarse id
    return ruts, labels, xy, counts


def test_each_dropped_rut_has_a_record_with_its_reason(case):
    ruts, labels, xy, counts = case
    rec = dropped_records(ruts, labels, xy, counts, STRIDE, MIN_POINTS)
    assert [(r["coarse_id"], r["was"], r["reason"]) for r in rec] == [
        (1, "track", "shallow"), (2, "depression", "unmatched")]
    assert [r["id"] for r in rec] == [1, 2] and all(r["kind"] == "dropped" for r in rec)
    # rut 1: its 20 x 20 grid points all matched; rut 2: 6 x 6 of its 20 x 20
    assert rec[0]["fine_points_inside"] == 400 and rec[0]["fine_matched_share"] == 1.0
    assert rec[1]["fine_points_inside"] == 36
    assert rec[1]["fine_matched_share"] == pytest.approx(36 / 400, abs=1e-3)
    assert rec[1]["fine_matched_share"] < UNMATCHED_SHARE
    assert rec[0]["fine_points_confirming"] == 5 and rec[1]["fine_points_confirming"] == 10
    assert rec[1]["area_mm2"] == 2600.0 and rec[1]["depth_mm_coarse"]["max"] == 11.0
    assert rec[1]["outline_uv"] == [[[80.0, 20.0], [120.0, 20.0], [120.0, 60.0], [80.0, 60.0]]]
    assert "9 % of it" in rec[1]["text"] and "need 30" in rec[0]["text"]
    # nothing dropped when every rut has its points
    assert dropped_records(ruts, labels, xy, np.array([0, 99, 99, 99]), STRIDE, MIN_POINTS) == []


def test_a_large_unmatched_drop_makes_the_verdict_doubtful(case):
    """A depression dropped unmatched makes the answer doubtful when no rut is kept (a silent
    "no rut" otherwise), a track always; refuted ones and small ones are only listed."""
    ruts, labels, xy, counts = case
    rec = dropped_records(ruts, labels, xy, counts, STRIDE, MIN_POINTS)
    fig = dropped_figures(rec, 0)  # nothing kept: "no rut" would be the answer
    assert fig["dropped_unmatched"] == 1 and fig["dropped_shallow"] == 1
    assert fig["dropped_unmatched_mm2"] == fig["dropped_judged_mm2"] == 2600.0
    assert fig["dropped_largest_uv"] == pytest.approx([100.0, 40.0])
    v = assess({"metric": True, **fig})
    assert v.status == "doubtful"
    assert any("1 rut the coarse pass found could not be matched by the fine pass, the "
               "largest 2600 mm^2 around pixel (100, 40)" in t for t in v.reason_texts), \
        v.reason_texts
    # beside a measured rut the far depression is listed, not judged
    beside = dropped_figures(rec, 1)
    assert beside["dropped_judged_mm2"] == 0.0 and beside["dropped_unmatched_mm2"] == 2600.0
    v = assess({"metric": True, **beside})
    assert v.status == "ok"
    c = {c.name: c for c in v.checks}["dropped_unmatched_mm2"]
    assert "1 coarse rut dropped unmatched, the largest 2600 mm^2" in c.text
    assert "1 more refuted by the fine points" in c.text
    # a track dropped unmatched is judged beside measured ruts too; a small one is not
    track = [dict(r, was="track") for r in rec]
    assert assess({"metric": True, **dropped_figures(track, 1)}).status == "doubtful"
    small = [dict(r, area_mm2=2400.0) for r in track]
    assert assess({"metric": True, **dropped_figures(small, 0)}).status == "ok"
    shallow = [r for r in rec if r["reason"] == "shallow"]
    assert assess({"metric": True, **dropped_figures(shallow, 0)}).status == "ok"
    # projective units: the area in mm^2 means nothing and is not judged
    c = {c.name: c for c in assess({"metric": False, **fig}).checks}["dropped_unmatched_mm2"]
    assert c.status == "not measured"


def test_ruts_json_lists_the_dropped_records(case):
    ruts, labels, xy, counts = case
    rec = dropped_records(ruts, labels, xy, counts, STRIDE, MIN_POINTS)

    class _Rec:
        report = {"rut": {"dropped": rec, "n_tracks": 0, "n_depressions": 0}}
        ruts = ()
        rut_id = np.zeros(0, np.uint8)
        depth_mm = np.zeros(0)
        soil = None

        def __len__(self):
            return 0

    out = ruts_json(_Rec())
    assert out["ruts"] == [] and [r["reason"] for r in out["dropped"]] == ["shallow",
                                                                          "unmatched"]


def _noise_track(depth: float, msig: float, box) -> dict:
    x0, y0, x1, y1 = box
    return {"area": 90000.0, "length": 1500.0, "width": 60.0, "n_px": 300, "msig": msig,
            "depth": {"median": depth, "p95": depth + 1, "max": depth + 2, "mean": depth},
            "range_mm": 5200.0,
            "outline_uv": [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)]}


def test_a_track_within_the_noise_is_listed_with_its_figures_and_not_judged(case):
    """The coarse finder's tracks shallower than ``min_track_snr`` x the matcher's sigma are
    dropped records of their own reason, numbered after the fine pass's, counted apart in the
    verdict's figures and never judged (the verdict stays what the kept ruts make it)."""
    ruts, labels, xy, counts = case
    fine = dropped_records(ruts, labels, xy, counts, STRIDE, MIN_POINTS)
    noise = below_noise_records([_noise_track(4.9, 2.2, (5, 100, 190, 118))], 3.0)
    assert len(noise) == 1
    r = noise[0]
    assert (r["kind"], r["was"], r["reason"], r["coarse_id"]) == ("dropped", "track",
                                                                  "below_noise", None)
    assert r["depth_over_sigma"] == pytest.approx(4.9 / 2.2, abs=0.01)
    assert r["matcher_sigma_mm"] == 2.2 and r["range_mm"] == 5200.0
    assert "4.90 mm deep (median) at 5.2 m, 2.2 x the matcher's depth sigma 2.20 mm" in r["text"]
    assert r["outline_uv"] == [[[5.0, 100.0], [190.0, 100.0], [190.0, 118.0], [5.0, 118.0]]]
    both = joined(fine, noise)
    assert [(x["id"], x["reason"]) for x in both] == [(1, "shallow"), (2, "unmatched"),
                                                      (3, "below_noise")]
    assert noise[0]["id"] == 1  # the inputs are left as they were
    fig = dropped_figures(both, 1)
    assert (fig["dropped_unmatched"], fig["dropped_shallow"], fig["dropped_below_noise"]) == (
        1, 1, 1)
    # 90 000 mm^2 but within the noise: listed, never judged
    assert fig["dropped_judged_mm2"] == 0.0 and fig["dropped_unmatched_mm2"] == 2600.0
    v = assess({"metric": True, **dropped_figures(noise, 0)})
    assert v.status == "ok"
    c = {c.name: c for c in v.checks}["dropped_unmatched_mm2"]
    assert "1 rut within the matcher's noise not reported" in c.text
    assert "ruts.json lists them as dropped" in c.text


def test_a_hollow_within_the_noise_is_listed_as_a_hollow_and_not_judged():
    """A compact hollow only a few times the matcher's sigma deep (a ripple's trough at the
    working range's far edge) is a ``below_noise`` record too, named for what it was."""
    hollow = {**_noise_track(3.39, 1.8, (5, 100, 60, 140)), "kind": "depression",
              "area": 75000.0, "length": 330.0, "width": 230.0, "range_mm": 3560.0}
    r = below_noise_records([hollow], 3.0)[0]
    assert (r["was"], r["reason"]) == ("depression", "below_noise")
    assert r["text"].startswith("a hollow 3.39 mm deep (median) at 3.6 m, 1.9 x")
    v = assess({"metric": True, **dropped_figures([r], 0)})
    assert v.status == "ok"  # listed, never judged
    c = {c.name: c for c in v.checks}["dropped_unmatched_mm2"]
    assert "1 rut within the matcher's noise not reported" in c.text


def test_a_track_narrower_than_the_wheel_is_listed_and_not_judged():
    """A coarse track narrower than the wheel's share is a dropped record of its own reason
    (``narrow``) naming its width and the wheel, counted apart and never judged."""
    c = {**_noise_track(16.0, 1.1, (5, 100, 190, 118)), "width": 151.0}
    r = narrow_records([c], 300.0, 0.6)[0]
    assert (r["kind"], r["was"], r["reason"], r["coarse_id"]) == ("dropped", "track",
                                                                  "narrow", None)
    assert r["width_mm"] == 151.0 and r["wheel_width_mm"] == 300.0
    assert "16.0 mm deep (median), 151 mm wide, at 5.2 m: narrower than 0.6 x the 300 mm wheel" \
        in r["text"]
    fig = dropped_figures([r], 0)
    assert (fig["dropped_narrow"], fig["dropped_below_noise"], fig["dropped_judged_mm2"]) == (
        1, 0, 0.0)
    v = assess({"metric": True, **fig})
    assert v.status == "ok"
    text = {c.name: c for c in v.checks}["dropped_unmatched_mm2"].text
    assert "1 track narrower than the wheel not reported" in text
    assert "ruts.json lists them as dropped" in text


def test_a_hollow_open_at_its_ends_is_listed_and_not_judged():
    """A compact hollow open along its axis (the sand between slabs) is a dropped record of
    its own reason (``open``) with its dip below the straightedge, counted, never judged."""
    c = {**_noise_track(6.4, 1.1, (5, 100, 190, 118)), "length": 109.0, "width": 55.0,
         "dip": 0.96}
    r = open_records([c], 0.5)[0]
    assert (r["was"], r["reason"], r["lengthwise_dip_mm"]) == ("depression", "open", 0.96)
    assert "6.4 mm deep (median below the ground model), 109 x 55 mm, at 5.2 m: only 1.0 mm " \
        "below a straightedge along it (need 0.5 x its depth)" in r["text"]
    fig = dropped_figures([r], 0)
    assert (fig["dropped_open"], fig["dropped_judged_mm2"]) == (1, 0.0)
    v = assess({"metric": True, **fig})
    assert v.status == "ok"
    assert "1 hollow open at the ends (valleys) not reported" in {
        c.name: c for c in v.checks}["dropped_unmatched_mm2"].text


def test_a_deep_rut_the_fine_points_refute_makes_the_verdict_doubtful(case):
    """A refuted ("shallow") candidate is trusted only while the two passes disagree within
    the noise: one the coarse pass read >= 3 x the detectable depth deep (median) is a
    disagreement, and "no rut" over it would be false (the carved real pair of
    docs/measured.md: 18.1 mm coarse, 3.0 mm detectable, refuted, verdict ok before)."""
    ruts, labels, xy, counts = case
    rec = dropped_records(ruts, labels, xy, counts, STRIDE, MIN_POINTS)
    shallow = [r for r in rec if r["reason"] == "shallow"]
    med = shallow[0]["depth_mm_coarse"]["median"]
    fig = dropped_figures(shallow, 0, detectable_mm=med / 3.5)
    assert fig["dropped_refuted_depth_mm"] == med
    assert fig["dropped_refuted_ratio"] == pytest.approx(3.5)
    v = assess({"metric": True, **fig})
    assert v.status == "doubtful"
    assert any(f"the coarse pass read a rut {med:.1f} mm deep (median; 3.5 x the detectable "
               "depth" in t for t in v.reason_texts), v.reason_texts
    # within the noise: a refutation, listed only
    assert assess({"metric": True, **dropped_figures(shallow, 0, med / 2.5)}).status == "ok"
    # beside kept ruts a refuted track is judged, a refuted depression is not
    assert shallow[0]["was"] == "track"
    assert assess({"metric": True, **dropped_figures(shallow, 1, med / 3.5)}).status == \
        "doubtful"
    dep = [dict(r, was="depression") for r in shallow]
    assert dropped_figures(dep, 1, med / 3.5)["dropped_refuted_ratio"] is None
    assert assess({"metric": True, **dropped_figures(dep, 1, med / 3.5)}).status == "ok"
    # without the detectable depth there is no ratio to judge
    assert assess({"metric": True, **dropped_figures(shallow, 0)}).status == "ok"
    # projective units: not judged
    c = {c.name: c for c in assess({"metric": False, **fig}).checks}["dropped_unmatched_mm2"]
    assert c.status == "not measured"
