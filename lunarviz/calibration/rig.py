"""The stereo rig: intrinsics, distortion and extrinsics, and the calibration-file contract.

Conventions: ``X_right = R @ X_left + T``, T in millimetres, as ``cv2.stereoCalibrate``
returns them; K 3x3, D 1x5 (k1, k2, p1, p2, k3); image_size [w, h]. Files are YAML in OpenCV
FileStorage form or JSON with the same keys.

A rig may also hold the two cameras' native models (:mod:`lunarviz.calibration.camera_models`:
CAHV, CAHVOR, CAHVORE, in their own frame, e.g. the rover's, metres), written as the keys
``cmod_left_*`` / ``cmod_right_*`` (type, C, A, H, V, O, R, E, mtype, mparm, frame) and
``R_left`` (models' frame -> left-camera frame). K, D, R, T are then OpenCV's approximation
of the models (for other tools); lunarviz rectifies with the models.

This module reads lunarviz's own file only; :func:`lunarviz.calibration.importer.load_calibration`
reads every one-file format a session's calibration file may be.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import CalibrationError
from . import camera_models as cm

REQUIRED_KEYS = ("K1", "D1", "K2", "D2", "R", "T", "image_size")
OPTIONAL_KEYS = ("rms_px", "board", "square_mm", "views", "created_by")

log = logging.getLogger(__name__)
_warned_extras: set[tuple[str, tuple[str, ...]]] = set()  # (file, keys) already logged


@dataclass(frozen=True)
class StereoRig:
    """A calibrated stereo pair.

    Attributes:
        K1, K2: (3, 3) float camera matrices of the left and right camera (pixels).
        D1, D2: (5,) float OpenCV distortion (k1, k2, p1, p2, k3).
        R: (3, 3) rotation, left-camera frame to right-camera frame.
        T: (3,) translation in mm, ``X_right = R @ X_left + T``.
        image_size: (width, height) in pixels.
        meta: optional extra keys (rms_px, board, ...), passed through to the file.
        models: None, or the (left, right) native camera models
            (:class:`lunarviz.calibration.camera_models.CameraModel`, one frame, metres); K, D,
            R, T are then their OpenCV approximation.
        R_left: with ``models``: (3, 3) rotation from the models' frame into the left-camera
            frame (whose origin is the left model's centre).
    """

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int]
    meta: dict = field(default_factory=dict, compare=False)
    models: tuple | None = field(default=None, compare=False)
    R_left: np.ndarray | None = field(default=None, compare=False)

    @property
    def native(self) -> bool:
        """True when the rig holds the cameras' own models (rectified through them)."""
        return self.models is not None

    def models_to_left(self) -> np.ndarray:
        """(4, 4) homogeneous map of the models' frame (metres) into the left-camera frame
        (mm). Raises CalibrationError when the rig holds no models."""
        if self.models is None or self.R_left is None:
            raise CalibrationError("this calibration holds no camera models (no rover frame)")
        M = np.eye(4)
        M[:3, :3] = 1000.0 * self.R_left
        M[:3, 3] = -1000.0 * self.R_left @ self.models[0].center
        return M

    @property
    def baseline_mm(self) -> float:
        """Distance between the two optical centres, mm."""
        return float(np.linalg.norm(self.T))

    @property
    def T_left_right(self) -> np.ndarray:
        """(4, 4) pose of the right camera in the left-camera frame."""
        M = np.eye(4)
        M[:3, :3] = self.R.T
        M[:3, 3] = -self.R.T @ self.T
        return M

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(3, 4) projection matrices of the left and right camera, left-camera frame, no
        distortion."""
        P1 = self.K1 @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = self.K2 @ np.hstack([self.R, self.T.reshape(3, 1)])
        return P1, P2

    def as_dict(self) -> dict:
        d = {
            "K1": self.K1.tolist(),
            "D1": self.D1.tolist(),
            "K2": self.K2.tolist(),
            "D2": self.D2.tolist(),
            "R": self.R.tolist(),
            "T": self.T.tolist(),
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
        }
        d.update(self.meta)
        if self.models is not None:
            d.update(_model_keys(self.models, self.R_left))
        return d


MODEL_SIDES = ("left", "right")


def is_model_key(key: str) -> bool:
    """Whether ``key`` of a calibration file belongs to its camera models."""
    return key == "R_left" or any(key.startswith(f"cmod_{s}_") for s in MODEL_SIDES)


def _model_keys(models, R_left) -> dict:
    out: dict = {}
    for side, m in zip(MODEL_SIDES, models):
        for k, v in m.as_dict().items():
            if v is not None:
                out[f"cmod_{side}_{k}"] = v
    out["R_left"] = np.asarray(R_left, np.float64).tolist()
    return out


def _models_of(data: dict, source: str, size=None):
    """(models, R_left) from a file's ``cmod_*`` and ``R_left`` keys, or (None, None); the
    models' image size is the file's ``size``."""
    if not any(is_model_key(k) for k in data):
        return None, None
    models = []
    for side in MODEL_SIDES:
        pre = f"cmod_{side}_"
        d = {k[len(pre):]: data[k] for k in data if k.startswith(pre)}
        if "type" not in d:
            raise CalibrationError(f"{source}: {pre}type missing (the {side} camera model)")
        for k in ("type", "frame"):
            if k in d and not isinstance(d[k], str):
                raise CalibrationError(f"{source}: {pre}{k} is not a string")
        for k in ("mtype", "mparm"):
            if k in d:
                d[k] = float(np.asarray(d[k], np.float64).reshape(-1)[0])
        if size is not None:
            d["size"] = [int(v) for v in np.asarray(size, np.float64).reshape(-1)[:2]]
        models.append(cm.from_dict(d, where=f"{source} ({side} camera model)"))
    if "R_left" not in data:
        raise CalibrationError(f"{source}: camera models without R_left")
    return tuple(models), data["R_left"]


def make_rig(
    K1, D1, K2, D2, R, T, image_size, meta: dict | None = None, source: str = "<memory>",
    models=None, R_left=None,
) -> StereoRig:
    """Validate arrays and build a :class:`StereoRig`; raises CalibrationError naming ``source``."""

    def arr(name, value, shape):
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{source}: {name} is not numeric ({e})") from None
        if a.size != int(np.prod(shape)):
            raise CalibrationError(
                f"{source}: {name} has shape {a.shape}, expected {shape[0]}x{shape[1]}"
                if len(shape) == 2
                else f"{source}: {name} has {a.size} values, expected {shape[0]}"
            )
        a = a.reshape(shape)
        if not np.all(np.isfinite(a)):
            raise CalibrationError(f"{source}: {name} contains NaN or infinity")
        return a

    K1a, K2a = arr("K1", K1, (3, 3)), arr("K2", K2, (3, 3))
    for name, K in (("K1", K1a), ("K2", K2a)):
        if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(
                f"{source}: {name} is singular or has a non-positive focal length"
            )
        if not np.allclose(K[2], [0, 0, 1], atol=1e-9):
            raise CalibrationError(
                f"{source}: {name} last row is {K[2].tolist()}, expected [0, 0, 1]"
            )
    D1a, D2a = arr("D1", _dist5("D1", D1, source), (5,)), arr("D2", _dist5("D2", D2, source), (5,))
    Ra = arr("R", R, (3, 3))
    if not np.allclose(Ra @ Ra.T, np.eye(3), atol=1e-5) or np.linalg.det(Ra) < 0:
        raise CalibrationError(f"{source}: R is not a rotation matrix (R R^T != I or det < 0)")
    Ta = arr("T", T, (3,))
    if np.linalg.norm(Ta) <= 0:
        raise CalibrationError(f"{source}: T is zero: the two cameras are at the same place")
    size = arr("image_size", image_size, (2,))
    if np.any(size < 1) or np.any(size != np.round(size)):
        raise CalibrationError(f"{source}: image_size {size.tolist()} is not two positive integers")
    RL = None
    if models is not None:
        models = tuple(models)
        if len(models) != 2 or not all(isinstance(m, cm.CameraModel) for m in models):
            raise CalibrationError(f"{source}: expected two camera models (left, right)")
        if R_left is None:
            raise CalibrationError(f"{source}: camera models without R_left")
        RL = arr("R_left", R_left, (3, 3))
        if not np.allclose(RL @ RL.T, np.eye(3), atol=1e-6) or np.linalg.det(RL) < 0:
            raise CalibrationError(f"{source}: R_left is not a rotation matrix")
        b = float(np.linalg.norm(models[1].center - models[0].center)) * 1000.0
        if abs(b - float(np.linalg.norm(Ta))) > 1e-3 * max(b, 1.0):
            raise CalibrationError(f"{source}: T ({np.linalg.norm(Ta):.3f} mm) disagrees with "
                                   f"the camera models' baseline ({b:.3f} mm)")
    return StereoRig(K1a, D1a, K2a, D2a, Ra, Ta, (int(size[0]), int(size[1])), dict(meta or {}),
                     models, RL)


def _dist5(name: str, D, source: str):
    """OpenCV distortion of 4 (k1 k2 p1 p2), 8, 12 or 14 values as the 5 lunarviz uses, when
    the terms beyond k3 are zero (they are, unless CALIB_RATIONAL_MODEL & co were set);
    anything else is returned unchanged for :func:`make_rig` to refuse by its shape."""
    try:
        a = np.asarray(D, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return D
    if a.size == 4:
        return np.append(a, 0.0)
    if a.size in (8, 12, 14):
        if np.any(a[5:] != 0):
            raise CalibrationError(
                f"{source}: {name} has {a.size} values with non-zero k4.. terms "
                f"{a[5:].tolist()}: lunarviz uses k1, k2, p1, p2, k3 only"
            )
        return a[:5]
    return D


def load_rig(path: str | Path) -> StereoRig:
    """Read lunarviz's calibration file (.yaml/.yml in OpenCV FileStorage form, or .json),
    with its camera models when it holds them. Other formats (Kalibr, OpenCV's stereo_calib
    keys) are read by :func:`lunarviz.calibration.importer.load_calibration`."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CalibrationError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(data, dict):
            raise CalibrationError(f"{path}: expected a JSON object with keys {REQUIRED_KEYS}")
    elif suffix in (".yaml", ".yml", ".xml"):
        try:
            data = _read_filestorage(path)
        except CalibrationError:
            head = path.read_bytes()[:65536].decode("utf-8", "replace")
            if re.search(r"^cam0\s*:", head, re.M):
                data = {"cam0": None}  # a Kalibr camchain: named below
            else:
                raise
    else:
        raise CalibrationError(
            f"{path}: unknown calibration format {suffix!r} (use .yaml or .json)"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing and ("cam0" in data or "M1" in data):
        raise CalibrationError(
            f"{path}: a {'Kalibr camchain' if 'cam0' in data else 'OpenCV stereo_calib file'}, "
            f"not lunarviz's calibration file: read it with importer.load_calibration, or "
            f"convert it with lunarviz import-calibration")
    if missing:
        raise CalibrationError(f"{path}: missing key(s) {', '.join(missing)}")
    meta = {k: data[k] for k in OPTIONAL_KEYS if k in data}
    models, R_left = _models_of(data, str(path), data["image_size"])
    rig = make_rig(*(data[k] for k in REQUIRED_KEYS), meta=meta, source=str(path),
                   models=models, R_left=R_left)
    note_ignored_keys(path, [k for k in data if k not in REQUIRED_KEYS + OPTIONAL_KEYS
                             and not is_model_key(k)])
    return rig


def note_ignored_keys(path: str | Path, keys) -> None:
    """Log (once per file and key set) the keys of a calibration file that lunarviz does not
    use: what cv2.stereoCalibrate / stereoRectify also return (E, F, R1, R2, P1, P2, Q, rms,
    ...), comments of other tools. They are ignored, not refused; the keys lunarviz uses are
    still checked (shape, NaN, focal, rotation) by :func:`make_rig`."""
    keys = tuple(str(k) for k in keys)
    if not keys or (str(path), keys) in _warned_extras:
        return
    _warned_extras.add((str(path), keys))
    log.warning("%s: ignored key(s) not used by lunarviz: %s", path, ", ".join(keys))


def _read_filestorage(path: Path) -> dict:
    import cv2

    try:
        head = path.read_bytes()[:4096]
        head.decode("utf-8")
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: not a text file (bad encoding)") from None
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # the binding may wrap cv2.error in SystemError
        e = e.__cause__ or e.__context__ or e if isinstance(e, SystemError) else e
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "parse error"
        # "OpenCV(5.1) .../persistence_yml.cpp:684: error: (-212:Parsing error) parseValue in
        # function 'FILE(4): Missing , between the elements'" -> "line 4: Missing , ..."
        m = re.search(r"in function '.*\((\d+)\): (.*?)'?$", msg)
        if m:
            msg = f"line {m.group(1)}: {m.group(2)}"
        raise CalibrationError(f"{path}: unreadable YAML ({msg})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: unreadable YAML/FileStorage file")
    try:
        root = fs.root()
        out: dict = {}
        for key in root.keys():
            node = fs.getNode(key)
            if node.isMap() and not node.isSeq():
                mat = node.mat()
                if mat is None:
                    raise CalibrationError(f"{path}: key {key} is a map, expected a matrix")
                out[key] = mat
            elif node.isSeq():
                out[key] = [node.at(i).real() for i in range(node.size())]
            elif node.isReal() or node.isInt():
                out[key] = node.real()
            elif node.isString():
                out[key] = node.string()
            else:
                mat = node.mat()
                out[key] = mat if mat is not None else None
        return out
    finally:
        fs.release()


def save_rig(rig: StereoRig, path: str | Path) -> Path:
    """Write ``rig`` atomically; the format follows the suffix (.yaml/.yml or .json)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        return atomic.write_text(path, json.dumps(rig.as_dict(), indent=2) + "\n")
    if suffix not in (".yaml", ".yml"):
        raise CalibrationError(
            f"{path}: unknown calibration format {suffix!r} (use .yaml or .json)"
        )
    import cv2

    with atomic.atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        for key in ("K1", "D1", "K2", "D2", "R"):
            fs.write(
                key,
                np.asarray(getattr(rig, key), dtype=np.float64).reshape(
                    (1, 5) if key.startswith("D") else (3, 3)
                ),
            )
        fs.write("T", rig.T.reshape(3, 1).astype(np.float64))
        fs.write("image_size", np.array(rig.image_size, dtype=np.float64).reshape(1, 2))
        for key, value in rig.meta.items():
            if (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
            ):
                fs.write(key, float(value))
            elif isinstance(value, str):
                fs.write(key, value)
        if rig.models is not None:
            for key, value in _model_keys(rig.models, rig.R_left).items():
                if isinstance(value, str):
                    fs.write(key, value)
                elif isinstance(value, (int, float)):
                    fs.write(key, float(value))
                else:
                    a = np.asarray(value, np.float64)
                    fs.write(key, a if a.ndim == 2 else a.reshape(1, -1))
        fs.release()
    return path
