"""Calibration on OpenCV's real stereo chessboard set, against its published numbers, and bad input.

Data: tests/data/opencv_stereo_chessboard (README.md, expected_results.json): 13 pairs,
640x480, 9x6 inner corners = a 10x7-square board in our --board convention, square 1.0.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.calibration import calibrate as C
from lunarviz.calibration import chessboard
from lunarviz.cli import main
from lunarviz.errors import CalibrationError, InputError
from lunarviz.calibration.rig import load_rig

DATA = Path(__file__).resolve().parent / "data" / "opencv_stereo_chessboard"
EXPECTED = json.loads((DATA / "expected_results.json").read_text())
BOARD = C.Board((10, 7), 1.0)
# the upstream test's exact procedure: cornerSubPix (5,5), (EPS+COUNT, 30, 0.1)
UPSTREAM = C.CornerParams(
    subpix_window=(5, 5),
    subpix_criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1),
    subpix_blur_px=0.0,
)

@pytest.fixture(scope="module")
def upstream_detections():
    pairs, warnings = C.pair_views(DATA)
    assert warnings == []
    return C.detect_pairs(pairs, BOARD, UPSTREAM)


def test_pairs_the_13_views_by_name():
    pairs, warnings = C.pair_views(DATA)
    assert [p.name for p in pairs] == [f"{i:02d}" for i in range(1, 15) if i != 10]
    assert all(p.left.name == f"left{p.name}.jpg" and p.right.name == f"right{p.name}.jpg"
               for p in pairs)


def test_left_camera_reproduces_opencv_test(upstream_detections):
    ref = EXPECTED["single_camera_left_opencv_python_test"]
    det = upstream_detections
    assert len(det.pairs) == 13 and det.image_size == (640, 480)
    obj = [BOARD.object_points() for _ in det.pairs]
    fit = C.fit_camera(obj, [p.left.reshape(-1, 1, 2) for p in det.pairs], det.image_size,
                       flags=0, criteria=None)
    assert abs(fit.rms_px - ref["expected_rms"]) < ref["rms_tolerance_abs"]
    assert abs(fit.rms_px - 0.1963) < 0.01
    assert np.abs(fit.K - np.array(ref["expected_camera_matrix"])).sum() < ref[
        "camera_matrix_tolerance_L1"]
    assert np.abs(fit.D - np.array(ref["expected_dist_coeffs_k1_k2_p1_p2_k3"])).sum() < ref[
        "dist_tolerance_L1"]
    assert fit.per_view_rms_px.shape == (13,)
    # standard deviations: present, positive, and small against the values
    assert np.all(fit.std[:4] > 0) and np.all(fit.std[:2] < 0.01 * fit.K[[0, 1], [0, 1]])


def test_stereo_pair_upstream_procedure(upstream_detections):
    cal = C.fit_stereo(upstream_detections, BOARD, reject_outliers=False, check=True)
    assert abs(cal.left.rms_px - 0.1963) < 0.01
    assert cal.stereo.rms_px < 0.7
    assert cal.rig.baseline_mm == pytest.approx(3.34, abs=0.03)  # squares
    assert cal.rig.T[0] < 0  # right camera to the right: X_right = R X_left + T
    # eq. 2 from the mono poses agrees with stereoCalibrate
    assert cal.structural.mean_rot_diff_deg < 0.1
    assert cal.structural.mean_t_diff_mm < 0.05
    assert cal.structural.R.shape == (13, 3, 3)
    # rectified matched corners sit on the same rows
    assert cal.rectification.vertical
    assert cal.rectification.rms_px < 0.3
    # system check: boards are flat and squares are one unit
    assert cal.check.mean_mm < 0.02
    assert cal.check.square_mean_mm == pytest.approx(1.0, rel=0.01)


def test_cli_default_procedure_writes_rig_and_report(tmp_path, capsys):
    out = tmp_path / "calibration.yaml"
    rep = tmp_path / "report"
    code = main(["calibrate", str(DATA), "-o", str(out), "--board", "10x7", "--square-mm", "1",
                 "--report", str(rep), "--check"])
    assert code == 0, capsys.readouterr().err
    rig = load_rig(out)
    assert rig.image_size == (640, 480)
    assert rig.baseline_mm == pytest.approx(3.34, abs=0.03)
    assert rig.meta["board"] == "10x7 squares" and rig.meta["rms_px"] < 0.7
    data = json.loads((rep / "report.json").read_text())
    assert data["stereo"]["rms_px"] < 0.7
    assert data["board"]["inner_corners"] == [9, 6]
    assert set(data["figures"]) == {"per_view_errors.png", "coverage_left.png",
                                    "coverage_right.png", "rectified_pair.png", "flatness.png"}
    for name in data["figures"]:
        img = cv2.imread(str(rep / name))
        assert img is not None and img.shape[0] > 100 and img.std() > 5
    assert len(data["left"]["per_view_rms_px"]) == len(data["views_used"])
    assert data["check"]["square_measured_mean"] == pytest.approx(1.0, rel=0.01)
    assert "stereo RMS" in capsys.readouterr().out
    assert not list(DATA.glob(".*tmp*"))  # nothing written into the input folder


def test_outlier_view_is_rejected_and_named(upstream_detections):
    det = upstream_detections
    rng = np.random.default_rng(0)
    bad = det.pairs[4]
    noisy = replace(bad, left=bad.left + rng.normal(0, 1.5, bad.left.shape).astype(np.float32))
    det2 = replace(det, pairs=det.pairs[:4] + (noisy,) + det.pairs[5:])
    cal = C.fit_stereo(det2, BOARD)
    assert [n for n, _ in cal.rejected] == [bad.name]
    assert bad.name in cal.rejected[0][1] and "outlier" in cal.rejected[0][1]
    assert bad.name not in cal.views and len(cal.views) == 12
    assert cal.initial["stereo_rms_px"] > 0.4 > cal.stereo.rms_px
    # the clean set rejects nothing
    assert C.fit_stereo(det, BOARD).rejected == ()


def test_outlier_rule_finds_injected_indices():
    rng = np.random.default_rng(1)
    v = rng.normal(0.2, 0.01, 20)
    v[[3, 11]] = [0.9, 0.6]
    assert np.flatnonzero(C.outlier_mask([v])).tolist() == [3, 11]
    w = v.copy()
    w[[0, 1, 2, 4, 5, 6]] = 5.0  # many bad views: at most a quarter is dropped, worst first
    assert C.outlier_mask([w]).sum() == 5
    assert not C.outlier_mask([rng.normal(0.2, 0.01, 20)]).any()


def test_reversed_corner_order_is_realigned(upstream_detections):
    p = upstream_detections.pairs[0]
    fixed = chessboard._same_order(p.left, p.right[::-1].copy())
    np.testing.assert_array_equal(fixed, p.right)


def test_board_parsing_counts_squares():
    assert C.parse_board("12x9") == (12, 9)
    # one owner: calibrate re-exports the chessboard module's names, it does not redefine them
    assert C.Board is chessboard.Board and C.detect_pairs is chessboard.detect_pairs
    assert C.Board((12, 9), 30).inner == (11, 8)
    assert C.Board((12, 9), 30).object_points()[12].tolist() == [30.0, 30.0, 0.0]
    for bad in ("12", "axb", "2x9"):
        with pytest.raises(InputError):
            C.parse_board(bad)


# ---------------------------------------------------------------- bad input


def _copy_pairs(dst: Path, names) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for n in names:
        for side in ("left", "right"):
            shutil.copy(DATA / f"{side}{n}.jpg", dst / f"{side}{n}.jpg")
    return dst


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_empty_folder_is_one_line_error(tmp_path, capsys):
    (tmp_path / "imgs").mkdir()
    code = main(["calibrate", str(tmp_path / "imgs"), "-o", str(tmp_path / "c.yaml")])
    assert code == 2
    line = _err_line(capsys)
    assert "imgs" in line and "no calibration images" in line
    assert not (tmp_path / "c.yaml").exists()


def test_fewer_than_three_pairs_is_fatal(tmp_path, capsys):
    d = _copy_pairs(tmp_path / "imgs", ["01", "02"])
    code = main(["calibrate", str(d), "-o", str(tmp_path / "c.yaml"), "--board", "10x7"])
    assert code == 2
    assert "need at least 3" in _err_line(capsys)


def test_views_without_board_are_skipped_with_warning(tmp_path, caplog):
    d = _copy_pairs(tmp_path / "imgs", ["01", "02", "03", "04"])
    cv2.imwrite(str(d / "left05.png"), np.full((480, 640), 128, np.uint8))
    cv2.imwrite(str(d / "right05.png"), np.full((480, 640), 128, np.uint8))
    code = main(["calibrate", str(d), "-o", str(tmp_path / "c.yaml"), "--board", "10x7",
                 "--square-mm", "25"])
    assert code == 0
    warn = [r.getMessage() for r in caplog.records if "left05.png" in r.getMessage()]
    assert len(warn) == 1 and "no 9x6 inner-corner board" in warn[0] and "skipped" in warn[0]
    assert load_rig(tmp_path / "c.yaml").meta["views"] == 4
    # a whole folder of boardless views leaves < 3 pairs: fatal, and the skipped ones are named
    with pytest.raises(CalibrationError, match="only 0 usable pair"):
        C.calibrate_folder(_blank_pairs(tmp_path / "blank", 3), BOARD)


def _blank_pairs(d: Path, n: int) -> Path:
    d.mkdir()
    for i in range(n):
        for side in ("left", "right"):
            cv2.imwrite(str(d / f"{side}{i}.png"), np.full((60, 80), 200, np.uint8))
    return d


def test_unpaired_view_is_named_and_skipped(tmp_path, caplog):
    d = _copy_pairs(tmp_path / "imgs", ["01", "02", "03"])
    shutil.copy(DATA / "left04.jpg", d / "left04.jpg")
    (d / "notes.txt").write_text("not an image")
    code = main(["calibrate", str(d), "-o", str(tmp_path / "c.json"), "--board", "10x7"])
    assert code == 0
    assert "left04.jpg: unpaired (no matching right view), skipped" in caplog.messages
    assert load_rig(tmp_path / "c.json").meta["views"] == 3


def test_only_left_views_is_fatal(tmp_path, capsys):
    d = tmp_path / "imgs"
    d.mkdir()
    for n in ("01", "02", "03"):
        shutil.copy(DATA / f"left{n}.jpg", d / f"left{n}.jpg")
    assert main(["calibrate", str(d), "-o", str(tmp_path / "c.yaml")]) == 2
    assert "no right view" in _err_line(capsys)


def test_views_of_different_sizes_are_fatal(tmp_path, capsys):
    d = _copy_pairs(tmp_path / "imgs", ["01", "02", "03"])
    img = cv2.imread(str(DATA / "right02.jpg"), cv2.IMREAD_GRAYSCALE)
    (d / "right02.jpg").unlink()
    cv2.imwrite(str(d / "right02.png"), cv2.resize(img, (800, 600)))
    code = main(["calibrate", str(d), "-o", str(tmp_path / "c.yaml"), "--board", "10x7"])
    assert code == 2
    line = _err_line(capsys)
    assert "right02.png" in line and "800x600" in line and "640x480" in line


def test_left_right_folders_layout(tmp_path):
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for n in ("01", "02", "03", "04"):
            shutil.copy(DATA / f"{side}{n}.jpg", tmp_path / side / f"view{n}.jpg")
    pairs, warnings = C.pair_views(tmp_path)
    assert [p.name for p in pairs] == ["view01", "view02", "view03", "view04"] and not warnings
    assert pairs[0].right == tmp_path / "right" / "view01.jpg"


def test_bad_output_suffix_and_board(tmp_path, capsys):
    assert main(["calibrate", str(DATA), "-o", str(tmp_path / "c.txt")]) == 2
    assert ".txt" in _err_line(capsys)
    assert main(["calibrate", str(DATA), "-o", str(tmp_path / "c.yaml"), "--board", "9"]) == 2
    assert "--board" in _err_line(capsys)


def test_unreadable_view_is_skipped_with_warning(tmp_path, caplog):
    d = _copy_pairs(tmp_path / "imgs", ["01", "02", "03"])
    (d / "left04.png").write_bytes(b"not a png")
    shutil.copy(DATA / "right04.jpg", d / "right04.jpg")
    cal = C.calibrate_folder(d, BOARD)
    assert cal.views == ("01", "02", "03")
    assert any("left04.png: calibration image is not an image file" in m and "pair 04 skipped" in m
               for m in caplog.messages)


def test_big_images_are_searched_downscaled_and_refined_at_full_size():
    img = cv2.imread(str(DATA / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    big = cv2.resize(img, None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC)  # 1920 x 1440
    small = C.detect_corners(img, BOARD, C.CornerParams(subpix_blur_px=0))
    full = C.detect_corners(big, BOARD, C.CornerParams(max_detect_side=1280, subpix_blur_px=0))
    assert full is not None
    # the same corners, in the big image's pixels (centres: x_big = 3 (x + 0.5) - 0.5)
    err = np.linalg.norm(full - (3 * (small + 0.5) - 0.5), axis=1)
    assert np.median(err) < 0.15 * 3, np.median(err)


def test_report_names_rejected_views(upstream_detections, tmp_path):
    from lunarviz.calibration.report import write_report

    det = upstream_detections
    bad = det.pairs[2]
    rng = np.random.default_rng(2)
    noisy = replace(bad, right=bad.right + rng.normal(0, 2.0, bad.right.shape).astype(np.float32))
    cal = C.fit_stereo(replace(det, pairs=det.pairs[:2] + (noisy,) + det.pairs[3:]), BOARD)
    written = write_report(cal, tmp_path / "rep")
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert [r["view"] for r in data["rejected"]] == [bad.name]
    assert bad.name not in data["views_used"] and "median" in data["rejection_rule"]
    assert data["initial_fit"]["views"] == 13 and "_names" not in data["initial_fit"]
    fig = cv2.imread(str(tmp_path / "rep" / "per_view_errors.png"))
    assert fig.shape[0] > 500  # two panels: first fit with the rejected view, final fit
    assert {p.name for p in written} >= {"report.json", "per_view_errors.png"}


def test_fix_intrinsics_keeps_the_mono_intrinsics(tmp_path, capsys):
    out, rep = tmp_path / "c.yaml", tmp_path / "rep"
    assert main(["calibrate", str(DATA), "-o", str(out), "--board", "10x7", "--square-mm", "1",
                 "--fix-intrinsics", "--report", str(rep)]) == 0
    rig = load_rig(out)
    data = json.loads((rep / "report.json").read_text())
    np.testing.assert_allclose(rig.K1, data["left"]["mono_K"], rtol=1e-12)
    np.testing.assert_allclose(rig.D2, data["right"]["mono_D"], rtol=1e-12)
    assert "fixed" in data["stereo"]["intrinsics"]
    assert data["stereo"]["rms_px"] < 0.7


def test_outlier_rule_has_an_absolute_floor():
    clean = np.full(9, 0.016)
    # 3x the median, but still sub-0.1 px corner noise: kept
    assert not C.outlier_mask([np.r_[clean, 0.05]]).any()
    # a real outlier is still found
    assert np.flatnonzero(C.outlier_mask([np.r_[clean, 0.5]])).tolist() == [9]
