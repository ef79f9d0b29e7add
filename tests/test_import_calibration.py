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
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.cli import main
from lunarviz.errors import CalibrationError
from lunarviz.calibration.rig import load_rig, make_rig, save_rig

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
    with caplog.at_level(logging.WARNING, logger="lunarviz.calibration.rig"):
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


# ------------------------------------------------------------------- 3. ROS camera_info pair


def _flat(a) -> str:
    return "[" + ", ".join(repr(float(x)) for x in np.asarray(a).ravel()) + "]"


def _ros_yaml(name, K, D, R, P, size=(1280, 960), model="plumb_bob") -> str:
    """camera_calibration_parsers' writeCalibrationYml layout (P in metres)."""
    return (f"image_width: {size[0]}\nimage_height: {size[1]}\ncamera_name: {name}\n"
            f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {_flat(K)}\n"
            f"distortion_model: {model}\n"
            f"distortion_coefficients:\n  rows: 1\n  cols: {np.size(D)}\n  data: {_flat(D)}\n"
            f"rectification_matrix:\n  rows: 3\n  cols: 3\n  data: {_flat(R)}\n"
            f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {_flat(P)}\n")


def _ros_files(tmp_path, **right_edits):
    R1, R2, P1, P2, _, _, _ = _rectify()
    P2 = P2.copy()
    P2[:, 3] /= 1000.0  # ROS: metres
    left = tmp_path / "left.yaml"
    right = tmp_path / "right.yaml"
    left.write_text(_ros_yaml("left", RIG.K1, RIG.D1, R1, P1))
    kw = dict(name="right", K=RIG.K2, D=RIG.D2, R=R2, P=P2) | right_edits
    right.write_text(_ros_yaml(**kw))
    return left, right


def test_ros_camera_info_pair_gives_the_rig_back(tmp_path, capsys):
    left, right = _ros_files(tmp_path)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out)]) == 0
    assert_same_rig(load_rig(out))
    assert "ROS camera_info" in capsys.readouterr().out


def test_ros_message_dump_form_and_separate_extrinsics(tmp_path, capsys):
    """`rostopic echo` form (height, width, D, K, R, P flat lists) with R = I and P = K|0 on
    both cameras (an unrectified pair): the extrinsics come from a third file."""
    def dump(K, D):
        P = np.hstack([K, np.zeros((3, 1))])
        return (f"height: 960\nwidth: 1280\ndistortion_model: \"plumb_bob\"\nD: {_flat(D)}\n"
                f"K: {_flat(K)}\nR: {_flat(np.eye(3))}\nP: {_flat(P)}\n"
                f"binning_x: 0  # a comment\n")
    left, right = tmp_path / "l.yaml", tmp_path / "r.yaml"
    left.write_text(dump(RIG.K1, RIG.D1))
    right.write_text(dump(RIG.K2, RIG.D2))
    refused(capsys, [left, right], "Tx = 0", right)
    extr = _fs_write(tmp_path / "extrinsics.yml", {"R": RIG.R, "T": RIG.T.reshape(3, 1)})
    out = tmp_path / "calibration.json"
    assert main(["import-calibration", str(left), str(right), str(extr), "-o", str(out)]) == 0
    assert_same_rig(load_rig(out))


@pytest.mark.parametrize("edit,needle", [
    (dict(model="equidistant"), "distortion_model 'equidistant'"),
    (dict(K=RIG.K2 * [[0], [1], [1]]), "non-positive focal"),
    (dict(D=[0.1, float("nan"), 0, 0, 0]), "NaN"),
    (dict(R=np.eye(2)), "rectification_matrix has 4 values"),
    (dict(size=(640, 480)), "differs from the left"),
])
def test_ros_bad_input(tmp_path, capsys, edit, needle):
    left, right = _ros_files(tmp_path, **edit)
    refused(capsys, [left, right], needle, right)


def test_ros_missing_key_and_single_file(tmp_path, capsys):
    left, right = _ros_files(tmp_path)
    right.write_text(right.read_text().replace("projection_matrix", "projection"))
    refused(capsys, [left, right], "missing key projection_matrix", right)
    refused(capsys, [left], "needs its partner", left)


# ----------------------------------------------------------------------- 4. Kalibr camchain


def _camchain(cam0_model="pinhole", dist="radtan", T=None, fu=None) -> str:
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = RIG.R, RIG.T / 1000.0
    M = M if T is None else T
    rows = "\n".join(f"  - {_flat(r)}" for r in M)

    def cam(K, D, extra=""):
        return (f"  camera_model: {cam0_model}\n"
                f"  intrinsics: {_flat([fu or K[0, 0], K[1, 1], K[0, 2], K[1, 2]])}\n"
                f"  distortion_model: {dist}\n  distortion_coeffs: {_flat(D[:4])}\n"
                f"  resolution: [1280, 960]\n  rostopic: /stereo/left/image_raw\n{extra}")
    return ("# Kalibr camchain\ncam0:\n" + cam(RIG.K1, RIG.D1)
            + "  cam_overlaps: [1]\ncam1:\n  T_cn_cnm1:\n" + rows + "\n"
            + cam(RIG.K2, RIG.D2, "  cam_overlaps: [0]\n"))


def test_kalibr_camchain_gives_the_rig_back(tmp_path, capsys):
    rig0 = make_rig(RIG.K1, np.append(RIG.D1[:4], 0), RIG.K2, np.append(RIG.D2[:4], 0),
                    RIG.R, RIG.T, RIG.image_size)
    path = tmp_path / "camchain.yaml"
    path.write_text(_camchain())
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(path), "-o", str(out)]) == 0
    assert_same_rig(load_rig(out), rig0)
    assert "Kalibr camchain" in capsys.readouterr().out


@pytest.mark.parametrize("kw,needle", [
    (dict(dist="equidistant"), "equidistant (fisheye) is not supported"),
    (dict(cam0_model="omni"), "camera_model 'omni'"),
    (dict(fu=-5.0), "non-positive focal"),
    (dict(T=np.eye(3)), "T_cn_cnm1 has 9 values, expected 4x4"),
    (dict(T=np.full((4, 4), np.nan)), "NaN"),
])
def test_kalibr_bad_input(tmp_path, capsys, kw, needle):
    path = tmp_path / "camchain.yaml"
    path.write_text(_camchain(**kw))
    refused(capsys, [path], needle, path)


def test_kalibr_single_camera_and_unreadable_yaml(tmp_path, capsys):
    path = tmp_path / "camchain.yaml"
    path.write_text(_camchain().split("cam1:")[0])
    refused(capsys, [path], "without cam1", path)
    path.write_text("cam0:\n  intrinsics: [1, 2\n")
    refused(capsys, [path], "unreadable YAML", path)


# ------------------------------------------------------------------ 5. CAHV pairs (PDS3 labels)


def _label(C, A, H, V, extra=(), kind=None, frame="ROVER_FRAME") -> str:
    """A PDS3 GEOMETRIC_CAMERA_MODEL group like the MER labels' (full float precision)."""
    vecs = [C, A, H, V, *extra]
    kind = kind or {4: "CAHV", 6: "CAHVOR", 7: "CAHVORE"}[len(vecs)]
    comps = "".join(f"  MODEL_COMPONENT_{i + 1} = ({','.join(repr(float(x)) for x in v)})\n"
                    for i, v in enumerate(vecs))
    return (f"GROUP = GEOMETRIC_CAMERA_MODEL\n  MODEL_TYPE = {kind}\n{comps}"
            f"  REFERENCE_COORD_SYSTEM_NAME = {frame}\nEND_GROUP = GEOMETRIC_CAMERA_MODEL\n")


def _cahv_of(K, R_cam, C):
    """CAHV vectors of a pinhole K (no skew) at C (m) looking along R_cam's third row."""
    e1, e2, a = R_cam
    return C, a, K[0, 0] * e1 + K[0, 2] * a, K[1, 1] * e2 + K[1, 2] * a


R_LEFT = _rotation(1.2, -0.4, 0.3)  # rover frame -> left camera
C_LEFT = np.array([0.45, 0.14, -1.23])


def _cahv_pair(tmp_path, rig=RIG):
    R_right = rig.R @ R_LEFT
    C_right = C_LEFT - R_right.T @ rig.T / 1000.0
    left, right = tmp_path / "left.lbl", tmp_path / "right.lbl"
    left.write_text(_label(*_cahv_of(rig.K1, R_LEFT, C_LEFT)))
    right.write_text(_label(*_cahv_of(rig.K2, R_right, C_right)))
    return left, right


def test_cahv_pair_is_exactly_the_pinhole_rig(tmp_path, capsys):
    rig0 = make_rig(RIG.K1, np.zeros(5), RIG.K2, np.zeros(5), RIG.R, RIG.T, RIG.image_size)
    left, right = _cahv_pair(tmp_path, rig0)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out),
                 "--image-size", "1280x960"]) == 0
    assert_same_rig(load_rig(out), rig0)
    text = capsys.readouterr().out
    assert "CAHV camera models" in text and f"baseline {RIG.baseline_mm:.3f} mm" in text
    assert "fit residual" not in text


def _shifted_partner(path: Path, tmp_path: Path, baseline_m=0.2) -> Path:
    """A right camera for a real single model: the same vectors, C moved by baseline_m along
    the camera's x axis (the real pairs' partners are not in tests/data)."""
    from lunarviz.calibration.importer import _sniff, read_camera_model

    text = path.read_text(encoding="latin-1")
    m = read_camera_model(_sniff(path))
    _, R_cam, _ = m.pinhole()
    C2 = m.C + baseline_m * R_cam[0]
    if path.suffix == ".json":
        meta = json.loads(text)
        parts = meta["camera_model_component_list"].split(";")
        parts[0] = "(" + ",".join(repr(float(x)) for x in C2) + ")"
        meta["camera_model_component_list"] = ";".join(parts)
        new = json.dumps(meta)
    else:
        new = re.sub(r"MODEL_COMPONENT_1(\s*)= \([^)]*\)",
                     lambda mm: f"MODEL_COMPONENT_1{mm.group(1)}= ("
                     + ",".join(repr(float(x)) for x in C2) + ")", text)
    out = tmp_path / ("right_" + path.name)
    out.write_text(new, encoding="latin-1")
    return out


@pytest.mark.parametrize("name", ["2n295663162_camera_model.lbl", "2n295212876_camera_model.lbl"])
def test_real_spirit_cahv_converts_exactly(tmp_path, capsys, name):
    left = REAL / name
    right = _shifted_partner(left, tmp_path)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out),
                 "--image-size", "1024x1024"]) == 0
    rig = load_rig(out)
    np.testing.assert_allclose(rig.T, [-200.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rig.R, np.eye(3), atol=1e-12)
    assert rig.K1[0, 2] == pytest.approx(511.5, abs=0.01)  # A.H, cameras.json
    assert np.all(rig.D1 == 0)
    # exact up to the skew the vectors carry (1e-4 px), which OpenCV's K cannot hold (the
    # kept model does)
    text = capsys.readouterr().out
    figure = float(text.split("dropped from K (the model keeps it): ")[1].split(" px")[0])
    assert figure < 1e-4


@pytest.mark.parametrize("edit,needle", [
    (lambda t: t.replace("GROUP = GEOMETRIC_CAMERA_MODEL", "GROUP = OTHER"),
     "without a GEOMETRIC_CAMERA_MODEL"),
    (lambda t: t.replace("MODEL_TYPE = CAHV", "MODEL_TYPE = PSPH"), "type PSPH is not supported"),
    (lambda t: t.replace("MODEL_COMPONENT_3", "MODEL_COMPONENT_X"), "MODEL_COMPONENT_3"),
    (lambda t: t.replace("MODEL_COMPONENT_2 = (", "MODEL_COMPONENT_2 = (nan,"), "expected 3"),
    (lambda t: re.sub(r"(MODEL_COMPONENT_4 = \()[^,]*", r"\1nan", t), "NaN"),
])
def test_cahv_bad_labels(tmp_path, capsys, edit, needle):
    left, right = _cahv_pair(tmp_path)
    right.write_text(edit(right.read_text()))
    refused(capsys, [left, right], needle, right, ("--image-size", "1280x960"))


def test_cahv_mirrored_single_and_other_frame(tmp_path, capsys):
    left, right = _cahv_pair(tmp_path)
    C, A, H, V = _cahv_of(RIG.K2, RIG.R @ R_LEFT, C_LEFT)
    right.write_text(_label(C, A, -H + 2 * (A @ H) * A, V))
    refused(capsys, [left, right], "non-positive focal", right, ("--image-size", "1280x960"))
    refused(capsys, [left], "give two", left, ("--image-size", "1280x960"))
    refused(capsys, [left, left], "no image size", left)
    right.write_text(_label(C, A, H, V, frame="SITE_FRAME"))
    refused(capsys, [left, right], "share their reference frame", right,
            ("--image-size", "1280x960"))


# ------------------------------------------------- 6. CAHVOR / CAHVORE fitted to OpenCV's model

RADIAL = make_rig(RIG.K1, [-0.21, 0.08, 0, 0, 0], RIG.K2, [-0.19, 0.05, 0, 0, 0], RIG.R,
                  RIG.T, RIG.image_size)


def _cahvor_pair(tmp_path, kind="CAHVOR", rig=RADIAL, json_right=False):
    """A CAHVOR (or perspective CAHVORE, E = 0) pair with O = A and R = (0, k1, k2): exactly
    OpenCV's radial k1, k2, so the fit must give the rig back."""
    R_right = rig.R @ R_LEFT
    C_right = C_LEFT - R_right.T @ rig.T / 1000.0
    paths = []
    for name, K, D, Rc, C in (("left", rig.K1, rig.D1, R_LEFT, C_LEFT),
                              ("right", rig.K2, rig.D2, R_right, C_right)):
        C_, A, H, V = _cahv_of(K, Rc, C)
        extra = [A, [0.0, D[0], D[1]]] + ([[0.0, 0.0, 0.0]] if kind == "CAHVORE" else [])
        if json_right:
            p = tmp_path / f"{name}-metadata.json"
            vecs = [C_, A, H, V, *extra]
            p.write_text(json.dumps({
                "camera_model_type": kind, "dimension": "(1280,960)",
                "camera_model_component_list": ";".join(
                    "(" + ",".join(repr(float(x)) for x in v) + ")" for v in vecs) + ";1;0.0"}))
        else:
            p = tmp_path / f"{name}.lbl"
            p.write_text(_label(C_, A, H, V, extra, kind=kind))
        paths.append(p)
    return paths


@pytest.mark.parametrize("kind", ["CAHVOR", "CAHVORE"])
def test_cahvor_radial_pair_fits_back_to_the_rig(tmp_path, capsys, kind):
    left, right = _cahvor_pair(tmp_path, kind)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out),
                 "--image-size", "1280x960"]) == 0
    assert_same_rig(load_rig(out), RADIAL, d_atol=1e-7)
    text = capsys.readouterr().out
    figure = float(text.split("fit residual ")[1].split(" px")[0])
    assert figure < 1e-4


def test_cahvore_metadata_pair_takes_its_size_from_dimension(tmp_path, capsys):
    left, right = _cahvor_pair(tmp_path, "CAHVORE", json_right=True)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out)]) == 0
    assert_same_rig(load_rig(out), RADIAL, d_atol=1e-7)


def test_real_spirit_cahvor_is_kept_with_its_opencv_residual(tmp_path, capsys):
    """Spirit sol 1869 EDR (CAHVOR, 1024 x 1024): O is 7.5 deg off A (distortion centred
    away from the principal point: 0.91 px left by OpenCV's five terms) and the CAHV part has
    a 0.72 px skew, which OpenCV's K cannot hold. The model is kept as it is (lunarviz
    rectifies through it); the OpenCV approximation written as K, D is reported, not refused."""
    left = REAL / "2n292280938_camera_model.lbl"
    right = _shifted_partner(left, tmp_path)
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out),
                 "--image-size", "1024x1024"]) == 0
    text = capsys.readouterr().out
    figure = float(text.split("  fit residual ")[1].split(" px")[0])
    assert 0.8 < figure < 1.2
    assert "camera models kept: CAHVOR / CAHVOR" in text
    rig = load_rig(out)
    assert rig.baseline_mm == pytest.approx(200.0, abs=1e-6)
    assert abs(rig.T[0] + 200) < 1.0  # the fitted camera frame turns a little
    from lunarviz.calibration import camera_models as cm
    from lunarviz.calibration.importer import _sniff, read_camera_model

    m = read_camera_model(_sniff(left))
    assert isinstance(rig.models[0], cm.CAHVOR)
    g = np.array([[0.0, 0.0], [1023.0, 1023.0], [300.5, 700.25]])
    np.testing.assert_allclose(rig.models[0].rays(g)[1], m.rays(g)[1], atol=1e-12)


@pytest.mark.parametrize("name,size", [
    ("nrf_0731_metadata.json", None),  # model grid = the PNG's (cameras.json)
    ("nlf_0670_metadata.json", "5120x3840"),  # the full sensor
])
def test_real_perseverance_cahvore_fisheye_is_kept(tmp_path, capsys, name, size):
    """Perseverance Navcam CAHVORE, type 2 (fisheye, linearity 0) over 96 x 73 deg: not a
    pinhole + five terms (the OpenCV approximation is several px off), kept as it is."""
    left = REAL / name
    right = _shifted_partner(left, tmp_path, 0.424)
    extra = ("--image-size", size) if size else ()
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(left), str(right), "-o", str(out), *extra]) == 0
    text = capsys.readouterr().out
    assert float(text.split("  fit residual ")[1].split(" px")[0]) > 3
    assert "CAHVORE fisheye" in text
    rig = load_rig(out)
    assert rig.baseline_mm == pytest.approx(424.0, abs=1e-6)
    assert rig.models[0].kind == rig.models[1].kind == "CAHVORE"
    assert rig.models[0].linearity == 0.0 and rig.models[0].size == rig.image_size


@pytest.mark.parametrize("edit,needle", [
    (lambda m: m.pop("camera_model_component_list"), "no camera model"),
    (lambda m: m.update(camera_model_type="PSPH"), "type PSPH is not supported"),
    (lambda m: m.update(camera_model_component_list=";".join(
        m["camera_model_component_list"].split(";")[:3])), "3 components, expected 7"),
    (lambda m: m.update(camera_model_component_list=m["camera_model_component_list"]
                        .replace("(0.950849,", "(nan,")), "NaN"),
    (lambda m: m.update(camera_model_component_list=m["camera_model_component_list"]
                        .replace(";2;0.0", ";7;0.0")), "type 7"),
])
def test_m20_bad_metadata(tmp_path, capsys, edit, needle):
    meta = json.loads((REAL / "nlf_0670_metadata.json").read_text())
    edit(meta)
    bad = tmp_path / "bad-metadata.json"
    bad.write_text(json.dumps(meta))
    refused(capsys, [bad, bad], needle, bad)


# ------------------------------------------------- the same readers behind a session's file


def test_session_calibration_yaml_may_be_a_kalibr_camchain_or_opencv_keys(tmp_path):
    from lunarviz.calibration.importer import load_calibration
    from lunarviz.session import open_session

    sess = tmp_path / "sess"
    sess.mkdir()
    for name in ("left.png", "right.png"):
        cv2.imwrite(str(sess / name), np.zeros((960, 1280), np.uint8))
    (sess / "calibration.yaml").write_text(_camchain())
    session = open_session(sess)
    rig = load_calibration(session.calibration, session.left_size())
    np.testing.assert_allclose(rig.T, RIG.T, atol=1e-9)
    with pytest.raises(CalibrationError, match="Kalibr camchain, not lunarviz's"):
        load_rig(sess / "calibration.yaml")  # lunarviz's own file only
    # stereo_calib's keys in one file: the image size comes from the session's left image
    R1, R2, P1, P2, Q, _, _ = _rectify()
    _fs_write(sess / "calibration.yaml", {
        "M1": RIG.K1, "D1": RIG.D1.reshape(1, 5), "M2": RIG.K2, "D2": RIG.D2.reshape(1, 5),
        "R": RIG.R, "T": RIG.T.reshape(3, 1), "Q": Q})
    assert_same_rig(load_calibration(session.calibration, session.left_size()))
    with pytest.raises(CalibrationError, match="image size"):
        load_calibration(sess / "calibration.yaml")
    with pytest.raises(CalibrationError, match="size 1280x960 in the file, but"):
        save_rig(RIG, sess / "calibration.yaml")
        load_calibration(sess / "calibration.yaml", (640, 480))


def test_m20_pair_from_two_rover_positions_is_refused(tmp_path, capsys):
    left = REAL / "nrf_0731_metadata.json"
    right = _shifted_partner(left, tmp_path, 0.424)
    meta = json.loads(right.read_text())
    meta["drive"] += 2
    right.write_text(json.dumps(meta))
    refused(capsys, [left, right], "share their reference frame", right)


def test_t_unit_and_image_size_checks(tmp_path, capsys):
    left, right = _ros_files(tmp_path)
    out = tmp_path / "calibration.yaml"
    # the pair's P written in metres, read as if in mm: T comes out 1000 times smaller
    assert main(["import-calibration", str(left), str(right), "-o", str(out),
                 "--t-unit", "mm"]) == 0
    np.testing.assert_allclose(load_rig(out).T, RIG.T / 1000.0, atol=1e-9)
    refused(capsys, [left, right], "but --image-size 640x480", left,
            ("--image-size", "640x480"))
    refused(capsys, [left, right], "WIDTHxHEIGHT", "--image-size", ("--image-size", "0x480"))


# ------------------------------- MATLAB stereoParameters saved as a struct (Katwijk's form)


def _matlab(path: Path, rig=RIG, size=True, **cam1_edits) -> Path:
    from scipy.io import savemat

    def cam(K, D, edits=None):
        c = {"FocalLength": [K[0, 0], K[1, 1]], "PrincipalPoint": [K[0, 2] + 1, K[1, 2] + 1],
             "RadialDistortion": [D[0], D[1], D[4]], "TangentialDistortion": [D[2], D[3]],
             "Skew": 0.0, "ImageSize": [rig.image_size[1], rig.image_size[0]] if size else [],
             "WorldUnits": "mm"}
        for k, v in (edits or {}).items():
            if v is None:
                c.pop(k)
            else:
                c[k] = v
        return c
    savemat(str(path), {"stereoParams": {
        "CameraParameters1": cam(rig.K1, rig.D1, cam1_edits),
        "CameraParameters2": cam(rig.K2, rig.D2),
        "RotationOfCamera2": rig.R.T, "TranslationOfCamera2": rig.T, "WorldUnits": "mm",
        "MeanReprojectionError": 0.13}})
    return path


def test_matlab_stereo_parameters_struct_gives_the_rig_back(tmp_path, capsys):
    path = _matlab(tmp_path / "calib.mat")
    out = tmp_path / "calibration.yaml"
    assert main(["import-calibration", str(path), "-o", str(out)]) == 0
    assert_same_rig(load_rig(out))
    path = _matlab(tmp_path / "nosize.mat", size=False)
    refused(capsys, [path], "ImageSize is empty", path)
    assert main(["import-calibration", str(path), "-o", str(out), "--image-size", "1280x960"]) == 0
    assert_same_rig(load_rig(out))


@pytest.mark.parametrize("edit,needle", [
    (dict(Skew=0.5), "Skew"),
    (dict(FocalLength=None), "missing key CameraParameters1.FocalLength"),
    (dict(FocalLength=[-800.0, 800.0]), "non-positive focal"),
    (dict(RadialDistortion=[0.1]), "RadialDistortion has 1 values"),
    (dict(TangentialDistortion=[np.nan, 0.0]), "NaN"),
])
def test_matlab_bad_input(tmp_path, capsys, edit, needle):
    path = _matlab(tmp_path / "calib.mat", **edit)
    refused(capsys, [path], needle, path)


def test_matlab_not_a_stereo_struct(tmp_path, capsys):
    from scipy.io import savemat

    path = tmp_path / "x.mat"
    savemat(str(path), {"a": np.eye(3)})
    refused(capsys, [path], "without a stereoParameters struct", path)
    path.write_bytes(b"MATLAB 5.0 MAT-file garbage" + bytes(200))
    refused(capsys, [path], "unreadable MAT file", path)


# ------------------------------------- the real Mars 2020 pairs' models (tests/m20_models.py)


@pytest.mark.parametrize("pair,baseline_mm", [("mcz63", 240.7), ("mcz110", 244.0),
                                              ("navcam", 424.3)])
def test_real_m20_pair_into_a_session_keeps_models_and_rover_pose(tmp_path, capsys, pair,
                                                                  baseline_mm):
    """``import-calibration L R -o SESSION`` writes the two native models (CAHVOR, CAHVORE
    fisheye) and the left camera's pose in the rover frame; nothing is refused."""
    import m20_models as m20

    from lunarviz.calibration import camera_models as cm

    gl, gr, size = m20.PAIRS[pair]
    sess = tmp_path / "sess"
    sess.mkdir()
    for name in ("left.png", "right.png"):
        cv2.imwrite(str(sess / name), np.zeros((size[1], size[0]), np.uint8))
    paths = []
    for name, g in (("L.IMG", gl), ("R.IMG", gr)):
        (tmp_path / name).write_text(m20.label_text(g, size), encoding="latin-1")
        paths.append(str(tmp_path / name))
    assert main(["import-calibration", *paths, "-o", str(sess)]) == 0
    text = capsys.readouterr().out
    assert "camera models kept" in text and "ROVER_NAV_FRAME" in text
    rig = load_rig(sess / "calibration.yaml")
    ml, mr = cm.from_label(gl, size), cm.from_label(gr, size)
    assert rig.native and rig.image_size == size
    for got, want in zip(rig.models, (ml, mr)):
        assert got.kind == want.kind and got.frame == want.frame
        g = np.array([[0.0, 0.0], [size[0] - 1.0, size[1] - 1.0], [400.5, 300.25]])
        np.testing.assert_allclose(got.rays(g)[1], want.rays(g)[1], atol=1e-12)
    assert rig.baseline_mm == pytest.approx(1000 * np.linalg.norm(mr.C - ml.C), abs=1e-6)
    assert rig.baseline_mm == pytest.approx(baseline_mm, abs=1.0)
    # the left camera's pose in the rover frame: its centre maps to the origin, its axis
    # (within the OpenCV approximation's small turn of the frame) to +z
    M = rig.models_to_left()
    np.testing.assert_allclose(M[:3, :3] @ ml.C + M[:3, 3], 0, atol=1e-9)
    z = rig.R_left @ ml.A
    assert z[2] > np.cos(np.radians(1.0))
    # the rover frame's z points down: the camera is ~1.9-2.0 m above its origin
    assert 1.85 < -ml.C[2] < 2.0
