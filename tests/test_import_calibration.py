"""Calibration files users already have (issue 12 part 3): each format, written from a known
rig, gives that rig back; the real rover camera models in tests/data convert; bad input is one
line and exit 2, nothing written.

Data: tests/data/opencv_stereo_chessboard/intrinsics.yml (OpenCV's stereo_calib sample) and
tests/data/real_frames/*camera_model.lbl, *_metadata.json (Spirit CAHV/CAHVOR PDS3 labels,
Perseverance CAHVORE metadata; README and SHA256SUMS there).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.cli import main
from lunarviz.errors import CalibrationError
from lunarviz.rig import load_rig, make_rig

DATA = Path(__file__).resolve().parent / "data"
REAL = DATA / "real_frames"
CHESS = DATA / "opencv_stereo_chessboard"


def _rotation(rx, ry, rz):
    return cv2.Rodrigues(np.array([rx, ry, rz], float))[0]


RIG = make_rig(
    K1=[[1210.5, 0.0, 652.25], [0.0, 1208.75, 481.5], [0.0, 0.0, 1.0]],
    D1=[-0.21, 0.08, 0.0011, -0.0007, -0.012],
    K2=[[1205.0, 0.0, 640.75], [0.0, 1204.0, 470.0], [0.0, 0.0, 1.0]],
    D2=[-0.19, 0.05, -0.0004, 0.0009, 0.004],
    R=_rotation(0.011, -0.023, 0.004),
    T=[-120.25, 0.875, -1.5],
    image_size=(1280, 960),
)


def assert_same_rig(rig, ref=RIG, d_atol=1e-9):
    np.testing.assert_allclose(rig.K1, ref.K1, rtol=1e-6, atol=0)
    np.testing.assert_allclose(rig.K2, ref.K2, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(rig.D1, ref.D1, rtol=0, atol=d_atol)
    np.testing.assert_allclose(rig.D2, ref.D2, rtol=0, atol=d_atol)
    np.testing.assert_allclose(rig.R, ref.R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rig.T, ref.T, rtol=0, atol=1e-3)
    assert rig.image_size == ref.image_size


def _fs_write(path: Path, items: dict) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in items.items():
        fs.write(k, v if isinstance(v, (int, float, str)) else np.asarray(v, np.float64))
    fs.release()
    return path


def _rectify(rig=RIG):
    return cv2.stereoRectify(rig.K1, rig.D1, rig.K2, rig.D2, rig.image_size, rig.R,
                             rig.T.reshape(3, 1),
                             alpha=0)


# ------------------------------------------------------------ 1. our own format + extra keys


def _own_with_extras(path: Path) -> Path:
    R1, R2, P1, P2, Q, _, _ = _rectify()
    tx = np.array([[0, -RIG.T[2], RIG.T[1]], [RIG.T[2], 0, -RIG.T[0]], [-RIG.T[1], RIG.T[0], 0]])
    E = tx @ RIG.R
    F = np.linalg.inv(RIG.K2).T @ E @ np.linalg.inv(RIG.K1)
    return _fs_write(path, {
        "K1": RIG.K1, "D1": RIG.D1.reshape(1, 5), "K2": RIG.K2, "D2": RIG.D2.reshape(1, 5),
        "R": RIG.R, "T": RIG.T.reshape(3, 1), "image_size": np.array([[1280, 960]]),
        "E": E, "F": F, "R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q, "rms": 0.21,
    })


def test_own_format_with_stereo_calibrate_extras_is_read_and_extras_listed_once(
        tmp_path, caplog):
    path = _own_with_extras(tmp_path / "calibration.yaml")
    with caplog.at_level(logging.WARNING, logger="lunarviz.rig"):
        rig = load_rig(path)
        load_rig(path)
    assert_same_rig(rig)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, warnings
    assert str(path) in warnings[0]
    for key in ("E", "F", "R1", "R2", "P1", "P2", "Q", "rms"):
        assert key in warnings[0].split(": ", 2)[-1].split(", ")


def test_own_json_with_extras(tmp_path):
    d = RIG.as_dict() | {"E": np.eye(3).tolist(), "rms": 0.3, "Q": np.eye(4).tolist()}
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(d))
    assert_same_rig(load_rig(path))


def test_own_format_distortion_of_4_or_8_values(tmp_path):
    d = RIG.as_dict()
    d["D1"] = RIG.D1[:4].tolist()
    d["D2"] = RIG.D2.tolist() + [0.0, 0.0, 0.0]
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(d))
    rig = load_rig(path)
    assert rig.D1[4] == 0 and np.allclose(rig.D1[:4], RIG.D1[:4])
    np.testing.assert_array_equal(rig.D2, RIG.D2)
    d["D2"] = RIG.D2.tolist() + [0.1, 0.0, 0.0]
    path.write_text(json.dumps(d))
    with pytest.raises(CalibrationError, match="k4"):
        load_rig(path)


@pytest.mark.parametrize("key,value,needle", [
    ("K1", np.eye(4).tolist(), "K1 has shape"),
    ("D2", [0.1, 0.2, 0.3], "D2 has 3 values"),
    ("T", [1.0, float("nan"), 0.0], "NaN"),
    ("R", (2 * np.eye(3)).tolist(), "rotation"),
])
def test_own_format_known_keys_still_checked(tmp_path, key, value, needle):
    d = RIG.as_dict() | {"E": np.eye(3).tolist()}
    d[key] = value
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(d).replace("NaN", "NaN"))
    with pytest.raises(CalibrationError, match=needle) as e:
        load_rig(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


# ------------------------------------------------------------------- 2. OpenCV stereo_calib


def _stereo_calib_files(tmp_path: Path) -> tuple[Path, Path]:
    """intrinsics.yml / extrinsics.yml as samples/cpp/stereo_calib.cpp writes them."""
    R1, R2, P1, P2, Q, _, _ = _rectify()
    intr = _fs_write(tmp_path / "intrinsics.yml", {
        "M1": RIG.K1, "D1": RIG.D1.reshape(1, 5), "M2": RIG.K2, "D2": RIG.D2.reshape(1, 5)})
    extr = _fs_write(tmp_path / "extrinsics.yml", {
        "R": RIG.R, "T": RIG.T.reshape(3, 1), "R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q})
    return intr, extr


def test_opencv_stereo_calib_pair_with_image_size(tmp_path, capsys):
    intr, extr = _stereo_calib_files(tmp_path)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(intr), str(extr), "-o", str(out),
                 "--image-size", "1280x960"]) == 0
    assert_same_rig(load_rig(out))
    text = capsys.readouterr().out
    assert "OpenCV stereo_calib" in text and f"baseline {RIG.baseline_mm:.3f} mm" in text
    # either order
    out2 = tmp_path / "c2.json"
    assert main(["import-calibration", str(extr), str(intr), "-o", str(out2),
                 "--image-size", "1280x960"]) == 0
    assert_same_rig(load_rig(out2))


def test_opencv_stereo_calib_image_size_from_the_session(tmp_path, capsys):
    intr, extr = _stereo_calib_files(tmp_path)
    sess = tmp_path / "sess"
    sess.mkdir()
    for name in ("left.png", "right.png"):
        cv2.imwrite(str(sess / name), np.zeros((960, 1280), np.uint8))
    assert main(["import-calibration", str(intr), str(extr), "-o", str(sess)]) == 0
    assert_same_rig(load_rig(sess / "calibration.yaml"))


def test_opencv_stereo_calib_real_intrinsics_need_a_size(tmp_path, capsys):
    """OpenCV's own sample intrinsics.yml (M1 D1 M2 D2; no extrinsics shipped) with an
    extrinsics.yml written here: without --image-size it is refused in one line."""
    extr = _fs_write(tmp_path / "extrinsics.yml", {"R": np.eye(3), "T": [[-3.3], [0.04], [0.0]]})
    out = tmp_path / "calibration.yaml"
    args = ["import-calibration", str(CHESS / "intrinsics.yml"), str(extr), "-o", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--image-size" in err[0] and not out.exists()
    assert main(args + ["--image-size", "640x480"]) == 0
    rig = load_rig(out)
    assert rig.K1[0, 0] == pytest.approx(534.80326845051309, rel=1e-12)
    assert rig.D2[1] == pytest.approx(-0.11214173641213163, rel=1e-12)
    assert rig.image_size == (640, 480)


def refused(capsys, sources, needle, names, extra=()):
    """exit 2, one line on stderr naming ``names`` and saying ``needle``; nothing written."""
    out = Path(sources[0]).parent / "out_calibration.yaml"
    code = main(["import-calibration", *map(str, sources), "-o", str(out), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    assert needle in err[0] and str(names) in err[0], err[0]
    assert not out.exists()
    assert not any(p.name.startswith(".out_calibration") for p in out.parent.iterdir())


@pytest.mark.parametrize("edit,needle", [
    (lambda i, e: i.pop("M2"), "missing key M2"),
    (lambda i, e: i.update(M1=np.array([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]])), "NaN"),
    (lambda i, e: i.update(M1=RIG.K1 * [[-1], [1], [1]]), "non-positive focal"),
    (lambda i, e: i.update(D1=np.zeros((1, 3))), "D1 has 3 values"),
    (lambda i, e: e.update(T=np.zeros((2, 1))), "T has 2 values"),
])
def test_opencv_stereo_calib_bad_input(tmp_path, capsys, edit, needle):
    intr = {"M1": RIG.K1, "D1": RIG.D1.reshape(1, 5), "M2": RIG.K2, "D2": RIG.D2.reshape(1, 5)}
    extr = {"R": RIG.R, "T": RIG.T.reshape(3, 1)}
    edit(intr, extr)
    i = _fs_write(tmp_path / "intrinsics.yml", intr)
    e = _fs_write(tmp_path / "extrinsics.yml", extr)
    refused(capsys, [i, e], needle, tmp_path, ("--image-size", "1280x960"))
