"""Chessboard renders calibrate, with plain OpenCV, to the true rig they were rendered with."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from lunarviz import cli
from lunarviz.calibration.rig import load_rig

SCALE = 0.4
VIEWS = 14


@pytest.fixture(scope="module", params=["plain", "distort"])
def boards(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"boards_{request.param}")
    extra = ["--distort"] if request.param == "distort" else []
    code = cli.main(["demo", str(out), "--chessboard", "--views", str(VIEWS),
                     "--scale", str(SCALE), "--seed", "3", *extra])
    assert code == 0
    return out


def _corners(path, pattern=(11, 8)):
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(img, pattern)
    assert ok, f"{path}: no board found"
    c = cv2.cornerSubPix(img, c, (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4))
    return img.shape[::-1], c


def test_chessboards_calibrate_to_the_true_rig(boards):
    truth = load_rig(boards / "calibration.yaml")
    meta = json.loads((boards / "boards.json").read_text())
    assert meta["inner_corners"] == [11, 8] and len(meta["views"]) == VIEWS
    objp = np.zeros((88, 3), np.float32)
    objp[:, :2] = np.mgrid[0:11, 0:8].T.reshape(-1, 2) * 30.0
    obj, pl, pr = [], [], []
    for i in range(1, VIEWS + 1):
        size, cl = _corners(boards / f"left_{i:02d}.png")
        _, cr = _corners(boards / f"right_{i:02d}.png")
        obj.append(objp)
        pl.append(cl)
        pr.append(cr)
    assert tuple(size) == truth.image_size
    distorted = np.any(truth.D1 != 0)
    flags = 0 if distorted else cv2.CALIB_FIX_K3
    rms1, K1, D1, _, _ = cv2.calibrateCamera(obj, pl, size, None, None, flags=flags)
    rms2, K2, D2, _, _ = cv2.calibrateCamera(obj, pr, size, None, None, flags=flags)
    rms, K1, D1, K2, D2, R, T, _, _ = cv2.stereoCalibrate(
        obj, pl, pr, K1, D1, K2, D2, size, flags=cv2.CALIB_FIX_INTRINSIC)
    assert rms < 0.2
    for K, Kt in ((K1, truth.K1), (K2, truth.K2)):
        assert abs(K[0, 0] / Kt[0, 0] - 1) < 0.002
        assert abs(K[1, 1] / Kt[1, 1] - 1) < 0.002
    assert abs(np.linalg.norm(T) - truth.baseline_mm) < 0.5
    assert np.linalg.norm(T.ravel() - truth.T) < 1.5
    if distorted:  # the distortion is recovered where it matters: at the image corners
        w, h = size
        corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
        a = cv2.undistortPoints(corners.reshape(-1, 1, 2), truth.K1, truth.D1, P=truth.K1)
        b = cv2.undistortPoints(corners.reshape(-1, 1, 2), K1, D1, P=truth.K1)
        assert np.abs(a - b).max() < 1.5  # no distortion model: ~10 px
    dR = cv2.Rodrigues(R @ truth.R.T)[0]
    assert np.degrees(np.linalg.norm(dR)) < 0.1
