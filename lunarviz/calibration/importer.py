"""Calibration from the files users already have, turned into a
:class:`~lunarviz.calibration.rig.StereoRig`.

Readers (each file's format is recognised from its content, not its name):

* lunarviz's own calibration file (``rig.load_rig``; extra keys are ignored and listed once);
* OpenCV stereo_calib's ``intrinsics.yml`` (M1 D1 M2 D2) + ``extrinsics.yml`` (R T, and
  R1 R2 P1 P2 Q, which are not needed). They carry no image size: it is given
  (``--image-size``) or taken from the session's left image;
* two ROS ``camera_info`` YAMLs (camera_calibration_parsers' form: image_width, camera_matrix,
  distortion_model plumb_bob, distortion_coefficients, rectification_matrix,
  projection_matrix; or a message dump: width, K, D, R, P). The extrinsics come from the
  rectification rotations R and the right projection matrix P (``Tx = -fx' B``), or from a
  third file holding R and T;
* Kalibr's ``camchain.yaml`` (cam0, cam1: pinhole-radtan; ``T_cn_cnm1`` of cam1 is the rig);
* MATLAB's stereoParameters saved as a struct (``.mat``; Katwijk's LocCam/PanCam form):
  R = RotationOfCamera2', T = TranslationOfCamera2, principal points made 0-based;
* CAHV / CAHVOR / CAHVORE camera models (PDS3 labels, ``.img`` / ``.lbl``; Mars 2020 raw-feed
  ``*-metadata.json``), a pair for the rig: kept as they are
  (:mod:`lunarviz.calibration.camera_models`, in the rover frame) for lunarviz to rectify
  with. The rig's K, D, R, T are then OpenCV's approximation of the models, for the files
  other tools read: exact for CAHV (K, R, t from the vectors); CAHVOR / CAHVORE fitted to
  OpenCV's model (k1 k2 p1 p2 k3, K and a small rotation of the camera frame) over the image,
  the fit's residual reported (grid rays projected both ways), never a reason to refuse.

Units: T in mm. ROS, Kalibr and the rover models are in metres (converted; the models keep
their metres); OpenCV's stereo_calib writes T in the unit of its square size, taken as mm
unless ``t_unit`` says.

Conventions of the sources: ROS's R rotates the camera frame into the rectified one (OpenCV's
R1/R2), its P is the rectified projection (OpenCV's P1/P2); Kalibr's ``T_cn_cnm1`` maps cam0
points into cam1 (X_1 = T X_0, metres). CAHV: a point P images at ``x = (P-C).H / (P-C).A``,
``y = (P-C).V / (P-C).A``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, InputError
from . import camera_models as cm
from .rig import StereoRig, _read_filestorage, load_rig, make_rig, note_ignored_keys

T_UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@dataclass(frozen=True)
class Imported:
    """What :func:`import_calibration` read.

    Attributes:
        rig: the stereo rig (T in mm, X_right = R X_left + T).
        kind: the source format, e.g. ``"Kalibr camchain"``.
        read: one line per source file: what was read from it.
        residual_px: for CAHVOR / CAHVORE models, the largest grid residual (px, both
            cameras, both ways) of the OpenCV approximation written as K, D for other tools;
            None when that is exact. lunarviz itself uses the models.
        notes: remarks (a principal point outside the image, dropped skew, ...).
    """

    rig: StereoRig
    kind: str
    read: tuple[str, ...]
    residual_px: float | None = None
    notes: tuple[str, ...] = field(default=())


# ------------------------------------------------------------------------------ file sniffing


@dataclass
class _Src:
    path: Path
    kind: str  # own | opencv | ros | kalibr | pds | m20
    data: object


def _sniff(path: Path) -> _Src:
    if not path.is_file():
        raise CalibrationError(f"{path}: file not found")
    raw = path.read_bytes()
    head = raw[:262144]
    if head.startswith(b"MATLAB 5.0 MAT-file") or path.suffix.lower() == ".mat":
        return _Src(path, "matlab", _read_mat(path))
    if (b"GEOMETRIC_CAMERA_MODEL" in head or path.suffix.lower() in (".img", ".lbl")
            or re.search(rb"^\s*(PDS_VERSION_ID|GROUP|OBJECT)\s*=", head, re.M)):
        return _Src(path, "pds", head.replace(b"\0", b"").decode("latin-1"))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        if path.suffix.lower() == ".json":  # a session's calibration.json in UTF-16, say
            raise CalibrationError(f"{path}: not valid JSON (not UTF-8 text)") from None
        raise CalibrationError(
            f"{path}: not a text file, and no PDS label with a GEOMETRIC_CAMERA_MODEL"
        ) from None
    stripped = text.lstrip()
    if path.suffix.lower() == ".json" or stripped.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibrationError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(data, dict):
            raise CalibrationError(f"{path}: expected a JSON object")
        if "camera_model_component_list" in data or "camera_model_type" in data:
            return _Src(path, "m20", data)
        if "K1" in data:
            return _Src(path, "own", data)
        raise CalibrationError(
            f"{path}: JSON with neither lunarviz's keys (K1, D1, ...) nor a Mars 2020 "
            f"camera_model_component_list"
        )
    if stripped.startswith("%YAML") or stripped.startswith("<?xml"):
        data = _read_filestorage(path)
        if "K1" in data or "K2" in data:
            return _Src(path, "own", data)
        if any(k in data for k in ("M1", "M2", "R", "T")):
            return _Src(path, "opencv", data)
        raise CalibrationError(
            f"{path}: OpenCV file without K1/K2, M1/M2 or R/T (keys: {', '.join(data) or 'none'})"
        )
    data = parse_yaml(text, path)
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: expected a YAML mapping")
    if "cam0" in data:
        return _Src(path, "kalibr", data)
    if any(k in data for k in ("camera_matrix", "K", "k", "projection_matrix")):
        return _Src(path, "ros", data)
    if "K1" in data:
        return _Src(path, "own", data)
    if "R" in data and "T" in data:
        return _Src(path, "opencv", data)
    raise CalibrationError(
        f"{path}: not a calibration format lunarviz knows (keys: {', '.join(map(str, data))}); "
        f"expected lunarviz/OpenCV (K1 or M1, R, T), ROS camera_info (camera_matrix), Kalibr "
        f"(cam0, cam1), a PDS label or Mars 2020 metadata"
    )


# ------------------------------------------------------------------------ a small YAML reader


def parse_yaml(text: str, path: Path):
    """The YAML subset ROS and Kalibr write: block mappings and sequences, flow lists
    ``[a, b]`` (also over several lines), plain and quoted scalars, comments. PyYAML is not
    a dependency of lunarviz, and OpenCV's FileStorage refuses these files."""
    lines: list[tuple[int, int, str]] = []  # (line number, indent, content)
    pending = None
    for no, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw).rstrip()
        if pending is not None:
            pending = (pending[0], pending[1], pending[2] + " " + line.strip())
            if _balanced(pending[2]):
                lines.append(pending)
                pending = None
            continue
        if not line.strip() or line.strip() in ("---", "...") or line.startswith("%"):
            continue
        entry = (no, len(line) - len(line.lstrip(" ")), line.strip())
        if _balanced(entry[2]):
            lines.append(entry)
        else:
            pending = entry
    if pending is not None:
        raise CalibrationError(f"{path}: unreadable YAML (line {pending[0]}: unclosed '[')")
    if not lines:
        raise CalibrationError(f"{path}: empty YAML file")
    value, i = _block(lines, 0, lines[0][1], path)
    if i != len(lines):
        raise CalibrationError(f"{path}: unreadable YAML (line {lines[i][0]}: bad indentation)")
    return value


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if ch in "\"'":
            quote = None if quote == ch else (ch if quote is None else quote)
        elif ch == "#" and quote is None and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _balanced(s: str) -> bool:
    return s.count("[") <= s.count("]") and s.count("{") <= s.count("}")


def _block(lines, i, indent, path):
    no, ind, content = lines[i]
    if content.startswith("- ") or content == "-":
        out = []
        while i < len(lines) and lines[i][1] == indent and (
                lines[i][2].startswith("- ") or lines[i][2] == "-"):
            item = lines[i][2][1:].strip()
            if not item:
                if i + 1 < len(lines) and lines[i + 1][1] > indent:
                    v, i = _block(lines, i + 1, lines[i + 1][1], path)
                else:
                    v, i = None, i + 1
                out.append(v)
            elif re.match(r"^[^\[\]{}\"']+:(\s|$)", item):  # "- key: value" starts a mapping
                sub = [(lines[i][0], indent + 2, item)]
                j = i + 1
                while j < len(lines) and lines[j][1] > indent:
                    sub.append(lines[j])
                    j += 1
                v, _ = _block(sub, 0, indent + 2, path)
                out.append(v)
                i = j
            else:
                out.append(_scalar(item, no, path))
                i += 1
        return out, i
    out: dict = {}
    while i < len(lines) and lines[i][1] == indent:
        no, _, content = lines[i]
        m = re.match(r"^(\"[^\"]*\"|'[^']*'|[^:]+?)\s*:(?:\s+(.*))?$", content)
        if m is None:
            raise CalibrationError(f"{path}: unreadable YAML (line {no}: expected 'key: value')")
        key = m.group(1).strip("\"'")
        rest = (m.group(2) or "").strip()
        if rest.startswith("!!"):  # a tag (!!opencv-matrix in a file without the %YAML line)
            rest = rest.split(None, 1)[1] if " " in rest else ""
        if rest:
            out[key] = _scalar(rest, no, path)
            i += 1
        elif i + 1 < len(lines) and (lines[i + 1][1] > indent or (
                lines[i + 1][1] == indent and lines[i + 1][2].startswith("-"))):
            out[key], i = _block(lines, i + 1, lines[i + 1][1], path)
        else:
            out[key] = None
            i += 1
    if i < len(lines) and lines[i][1] > indent:
        raise CalibrationError(f"{path}: unreadable YAML (line {lines[i][0]}: bad indentation)")
    return out, i


def _scalar(s: str, no: int, path: Path):
    s = s.strip()
    if s.startswith("["):
        if not s.endswith("]"):
            raise CalibrationError(f"{path}: unreadable YAML (line {no}: bad list {s[:40]!r})")
        inner = s[1:-1].strip()
        if not inner:
            return []
        items, depth, cur = [], 0, ""
        for ch in inner:
            if ch == "[":
                depth += 1
            elif ch == "]":
                depth -= 1
            if ch == "," and depth == 0:
                items.append(cur)
                cur = ""
            else:
                cur += ch
        items.append(cur)
        return [_scalar(x, no, path) for x in items]
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
        return s[1:-1]
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("null", "~"):
        return None
    if low in (".nan", "nan"):
        return math.nan
    if low in (".inf", "inf", "+.inf"):
        return math.inf
    if low in ("-.inf", "-inf"):
        return -math.inf
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return s


# ---------------------------------------------------------------------------------- helpers


def _matrix(src: _Src, name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """A numeric array of ``shape`` from a list, a nested list, an OpenCV matrix or a ROS
    ``{rows, cols, data}`` mapping."""
    if isinstance(value, dict) and "data" in value:
        value = value["data"]
    if value is None:
        raise CalibrationError(f"{src.path}: {name} is empty")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{src.path}: {name} is not numeric") from None
    if a.size != int(np.prod(shape)):
        want = "x".join(map(str, shape)) if len(shape) > 1 else f"{shape[0]} values"
        raise CalibrationError(f"{src.path}: {name} has {a.size} values, expected {want}")
    a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{src.path}: {name} contains NaN or infinity")
    return a


def _need(src: _Src, data: dict, *keys: str):
    for k in keys:
        if k in data:
            return data[k]
    raise CalibrationError(f"{src.path}: missing key {' or '.join(keys)}")


def _focal_ok(src: _Src, name: str, K: np.ndarray) -> None:
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(
            f"{src.path}: {name} has a non-positive focal length "
            f"(fx {K[0, 0]:g}, fy {K[1, 1]:g})"
        )


def parse_image_size(text: str) -> tuple[int, int]:
    """``"1280x960"`` -> (1280, 960); raises CalibrationError."""
    from ..imageio import MAX_PIXELS

    m = re.fullmatch(r"\s*(\d+)\s*[xX,]\s*(\d+)\s*", str(text))
    if m is None or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise CalibrationError(f"--image-size {text}: expected WIDTHxHEIGHT, e.g. 1280x960")
    w, h = int(m.group(1)), int(m.group(2))
    if w * h > MAX_PIXELS:  # no image this large is read (lunarviz.imageio), so none fits
        raise CalibrationError(f"--image-size {text}: larger than the "
                               f"{MAX_PIXELS // 1_000_000} Mpx images lunarviz reads")
    return w, h


def _unit(t_unit: str | None, default: str) -> float:
    u = t_unit or default
    if u not in T_UNITS_MM:
        raise CalibrationError(f"--t-unit {u}: expected one of {', '.join(T_UNITS_MM)}")
    return T_UNITS_MM[u]


# ---------------------------------------------------------------------------------- readers


def import_calibration(
    paths, image_size: tuple[int, int] | None = None, t_unit: str | None = None,
) -> Imported:
    """Read a calibration from ``paths`` (one file, or the files of a pair in the order left,
    right[, extrinsics]); ``image_size`` (w, h) where the files carry none (or to check it);
    ``t_unit`` overrides the unit of the source's translation. Raises CalibrationError."""
    srcs = [_sniff(Path(p)) for p in paths]
    if not srcs:
        raise CalibrationError("no calibration file given")
    kinds = sorted({s.kind for s in srcs})
    if kinds == ["own"] and len(srcs) == 1:
        return _read_own(srcs[0], image_size, t_unit)
    if kinds == ["opencv"]:
        return _read_opencv(srcs, image_size, t_unit)
    if srcs[0].kind == "ros":
        return _read_ros(srcs, image_size, t_unit)
    if kinds == ["kalibr"] and len(srcs) == 1:
        return _read_kalibr(srcs[0], image_size, t_unit)
    if kinds == ["matlab"] and len(srcs) == 1:
        return _read_matlab(srcs[0], image_size, t_unit)
    if set(kinds) <= {"pds", "m20"}:
        return _read_cmod_pair(srcs, image_size, t_unit)
    names = ", ".join(f"{s.path} ({KIND_NAMES[s.kind]})" for s in srcs)
    raise CalibrationError(
        f"cannot make a stereo rig of {names}: give one lunarviz or Kalibr file, OpenCV "
        f"intrinsics + extrinsics, two ROS camera_info files (+ extrinsics), or two camera "
        f"models (left, right)"
    )


KIND_NAMES = {"own": "lunarviz calibration", "opencv": "OpenCV FileStorage", "ros":
              "ROS camera_info", "kalibr": "Kalibr camchain", "pds": "PDS label",
              "m20": "Mars 2020 metadata", "matlab": "MATLAB stereoParameters"}


def _read_own(src: _Src, image_size, t_unit) -> Imported:
    from .rig import OPTIONAL_KEYS, REQUIRED_KEYS, is_model_key

    rig = load_rig(src.path)
    if t_unit and t_unit != "mm" and rig.models is not None:
        raise CalibrationError(f"{src.path}: --t-unit {t_unit}: the file's camera models fix "
                               f"the baseline (metres), T is in mm")
    if t_unit and t_unit != "mm":
        rig = make_rig(rig.K1, rig.D1, rig.K2, rig.D2, rig.R, rig.T * _unit(t_unit, "mm"),
                       rig.image_size, rig.meta, str(src.path), rig.models, rig.R_left)
    _check_size(src, rig.image_size, image_size)
    extra = [k for k in src.data if k not in REQUIRED_KEYS + OPTIONAL_KEYS
             and not is_model_key(k)]
    return Imported(rig, "lunarviz calibration", (
        f"{src.path}: lunarviz calibration (K1 D1 K2 D2 R T image_size"
        + (f", {rig.models[0].kind}/{rig.models[1].kind} models" if rig.models else "")
        + (f"; ignored {', '.join(extra)}" if extra else "") + ")",))


def _check_size(src: _Src, have, given) -> None:
    if given is not None and tuple(given) != tuple(have):
        raise CalibrationError(
            f"{src.path}: image size {have[0]}x{have[1]} in the file, but --image-size "
            f"{given[0]}x{given[1]}"
        )


def _read_opencv(srcs: list[_Src], image_size, t_unit) -> Imported:
    merged: dict = {}
    origin: dict = {}
    for s in srcs:
        for k, v in s.data.items():
            merged.setdefault(k, v)
            origin.setdefault(k, s)
    for k in ("M1", "D1", "M2", "D2", "R", "T"):
        if k not in merged:
            have = " + ".join(str(s.path) for s in srcs)
            raise CalibrationError(
                f"{have}: missing key {k} (intrinsics.yml: M1 D1 M2 D2; extrinsics.yml: R T)")
    if image_size is None:
        raise CalibrationError(
            f"{' + '.join(str(s.path) for s in srcs)}: OpenCV stereo_calib files carry no "
            f"image size: give --image-size WxH (or a session folder as the target)"
        )
    K1 = _matrix(origin["M1"], "M1", merged["M1"], (3, 3))
    K2 = _matrix(origin["M2"], "M2", merged["M2"], (3, 3))
    _focal_ok(origin["M1"], "M1", K1)
    _focal_ok(origin["M2"], "M2", K2)
    D1, D2 = merged["D1"], merged["D2"]
    R = _matrix(origin["R"], "R", merged["R"], (3, 3))
    T = _matrix(origin["T"], "T", merged["T"], (3,)) * _unit(t_unit, "mm")
    src = " + ".join(str(s.path) for s in srcs)
    rig = make_rig(K1, D1, K2, D2, R, T, image_size, source=src)
    used = {"M1", "D1", "M2", "D2", "R", "T"}
    read = []
    for s in srcs:
        keys = [k for k in s.data if k in used]
        extra = [k for k in s.data if k not in used]
        note_ignored_keys(s.path, extra)
        read.append(f"{s.path}: OpenCV stereo_calib ({' '.join(keys)}"
                    + (f"; ignored {', '.join(extra)}" if extra else "") + ")")
    return Imported(rig, "OpenCV stereo_calib", tuple(read))


def _size_of(src: _Src, data: dict, wkeys, hkeys) -> tuple[int, int]:
    w, h = _need(src, data, *wkeys), _need(src, data, *hkeys)
    try:
        size = (int(w), int(h))
    except (TypeError, ValueError):
        raise CalibrationError(f"{src.path}: image size {w!r} x {h!r} is not two integers") \
            from None
    if size[0] < 1 or size[1] < 1 or (w, h) != size:
        raise CalibrationError(f"{src.path}: image size {w!r} x {h!r} is not two positive integers")
    return size


def _read_ros(srcs: list[_Src], image_size, t_unit) -> Imported:
    """Two ROS camera_info files (left, right), optionally a third with R and T."""
    if len(srcs) not in (2, 3) or srcs[1].kind != "ros":
        raise CalibrationError(
            f"{srcs[0].path}: a ROS camera_info file needs its partner: give left.yaml "
            f"right.yaml [extrinsics.yml]"
        )
    cams = []
    for s in srcs[:2]:
        d = s.data
        model = str(d.get("distortion_model", "plumb_bob")).strip()
        if model not in ("plumb_bob", "rational_polynomial"):
            raise CalibrationError(
                f"{s.path}: distortion_model {model!r} is not supported (lunarviz uses OpenCV's "
                f"plumb_bob: k1, k2, p1, p2, k3)"
            )
        K = _matrix(s, "camera_matrix", _need(s, d, "camera_matrix", "K", "k"), (3, 3))
        _focal_ok(s, "camera_matrix", K)
        Dv = _need(s, d, "distortion_coefficients", "D", "d")
        Dv = Dv["data"] if isinstance(Dv, dict) and "data" in Dv else Dv
        D = _matrix(s, "distortion_coefficients", Dv, (len(Dv) if isinstance(Dv, list) else 5,))
        Rr = _matrix(s, "rectification_matrix", _need(s, d, "rectification_matrix", "R", "r"),
                     (3, 3))
        P = _matrix(s, "projection_matrix", _need(s, d, "projection_matrix", "P", "p"), (3, 4))
        if P[0, 0] <= 0 or P[1, 1] <= 0:
            raise CalibrationError(f"{s.path}: projection_matrix has a non-positive focal length")
        size = _size_of(s, d, ("image_width", "width"), ("image_height", "height"))
        cams.append((s, K, D, Rr, P, size))
    (s1, K1, D1, R1, P1, size1), (s2, K2, D2, R2, P2, size2) = cams
    if size1 != size2:
        raise CalibrationError(
            f"{s2.path}: image size {size2[0]}x{size2[1]} differs from the left camera's "
            f"{size1[0]}x{size1[1]} ({s1.path})"
        )
    _check_size(s1, size1, image_size)
    read = [f"{s1.path}: ROS camera_info (left: K D R P, {size1[0]}x{size1[1]})",
            f"{s2.path}: ROS camera_info (right: K D R P)"]
    if len(srcs) == 3:
        e = srcs[2]
        if e.kind not in ("opencv", "own") or "R" not in e.data or "T" not in e.data:
            raise CalibrationError(f"{e.path}: expected the extrinsics R and T (OpenCV YAML)")
        R = _matrix(e, "R", e.data["R"], (3, 3))
        T = _matrix(e, "T", e.data["T"], (3,)) * _unit(t_unit, "mm")
        read.append(f"{e.path}: extrinsics (R T)")
    else:
        for s, Rr in ((s1, R1), (s2, R2)):
            if not np.allclose(Rr @ Rr.T, np.eye(3), atol=1e-5) or np.linalg.det(Rr) < 0:
                raise CalibrationError(f"{s.path}: rectification_matrix is not a rotation")
        # P_i = K' [I | t_i] on the rectified frame: X_rect_i = R_i X_i = X_rect + t_i
        t1 = np.linalg.solve(P1[:, :3], P1[:, 3])
        t2 = np.linalg.solve(P2[:, :3], P2[:, 3])
        if np.linalg.norm(t2 - t1) <= 1e-12:
            raise CalibrationError(
                f"{s2.path}: projection_matrix has Tx = 0 (no baseline in these files): give "
                f"the extrinsics R, T as a third file"
            )
        R = R2.T @ R1
        T = R2.T @ (t2 - t1) * _unit(t_unit, "m")
        read[1] = read[1][:-1] + f", Tx {P2[0, 3]:g} -> baseline {np.linalg.norm(T):.3f} mm)"
    src = f"{s1.path} + {s2.path}"
    rig = make_rig(K1, D1, K2, D2, R, T, size1, source=src)
    return Imported(rig, "ROS camera_info pair", tuple(read))


def _read_kalibr(src: _Src, image_size, t_unit) -> Imported:
    d = src.data
    if "cam1" not in d:
        raise CalibrationError(f"{src.path}: Kalibr camchain without cam1 (a stereo rig needs two)")
    cams = []
    for name in ("cam0", "cam1"):
        c = d[name]
        if not isinstance(c, dict):
            raise CalibrationError(f"{src.path}: {name} is not a mapping")
        model = str(c.get("camera_model", "pinhole"))
        dist = str(c.get("distortion_model", "radtan"))
        if model != "pinhole":
            raise CalibrationError(
                f"{src.path}: {name} camera_model {model!r} is not supported (pinhole only)"
            )
        if dist == "equidistant":
            raise CalibrationError(
                f"{src.path}: {name} distortion_model equidistant (fisheye) is not supported: "
                f"lunarviz rectifies with OpenCV's pinhole model (k1, k2, p1, p2, k3) only; "
                f"recalibrate with pinhole-radtan"
            )
        if dist not in ("radtan", "none"):
            raise CalibrationError(
                f"{src.path}: {name} distortion_model {dist!r} is not supported (radtan only)"
            )
        fu, fv, pu, pv = _matrix(src, f"{name} intrinsics", _need(src, c, "intrinsics"), (4,))
        K = np.array([[fu, 0, pu], [0, fv, pv], [0, 0, 1]], float)
        _focal_ok(src, f"{name} intrinsics", K)
        D = (np.zeros(4) if dist == "none" else
             _matrix(src, f"{name} distortion_coeffs", _need(src, c, "distortion_coeffs"), (4,)))
        res = _matrix(src, f"{name} resolution", _need(src, c, "resolution"), (2,))
        if np.any(res < 1) or np.any(res != np.round(res)):
            raise CalibrationError(
                f"{src.path}: {name} resolution {res.tolist()} is not two positive integers")
        cams.append((K, D, (int(res[0]), int(res[1]))))
    (K1, D1, size1), (K2, D2, size2) = cams
    if size1 != size2:
        raise CalibrationError(
            f"{src.path}: cam1 resolution {size2[0]}x{size2[1]} differs from cam0's "
            f"{size1[0]}x{size1[1]}"
        )
    _check_size(src, size1, image_size)
    M = _matrix(src, "cam1 T_cn_cnm1", _need(src, d["cam1"], "T_cn_cnm1"), (4, 4))
    if not np.allclose(M[3], [0, 0, 0, 1], atol=1e-9):
        raise CalibrationError(f"{src.path}: cam1 T_cn_cnm1 last row is {M[3].tolist()}, "
                               f"expected [0, 0, 0, 1]")
    rig = make_rig(K1, np.append(D1, 0.0), K2, np.append(D2, 0.0), M[:3, :3],
                   M[:3, 3] * _unit(t_unit, "m"), size1, source=str(src.path))
    more = [k for k in d if k not in ("cam0", "cam1")]
    read = (f"{src.path}: Kalibr camchain (cam0, cam1 pinhole-radtan, T_cn_cnm1"
            + (f"; ignored {', '.join(more)}" if more else "") + ")",)
    return Imported(rig, "Kalibr camchain", read)


# ------------------------------------------------------- MATLAB stereoParameters (as a struct)


def _read_mat(path: Path):
    from scipy.io import loadmat

    try:
        m = loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except Exception as e:  # scipy raises ValueError, TypeError, MatReadError, ...
        raise CalibrationError(f"{path}: unreadable MAT file ({str(e).splitlines()[0]})") \
            from None
    found = [v for k, v in m.items() if not k.startswith("__") and hasattr(v, "_fieldnames")
             and "RotationOfCamera2" in v._fieldnames]
    found.sort(key=lambda v: not hasattr(getattr(v, "CameraParameters1", None), "_fieldnames"))
    if found:  # the first whose cameras are structs too (MATLAB's 'ans' may hold objects)
        return found[0]
    raise CalibrationError(
        f"{path}: MAT file without a stereoParameters struct (RotationOfCamera2, ...); save it "
        f"with stereoParams = struct(stereoParams) and the cameras likewise"
    )


def _read_matlab(src: _Src, image_size, t_unit) -> Imported:
    """MATLAB's stereoParameters saved as a struct (``struct(stereoParams)``, and
    CameraParameters1/2 likewise; scipy cannot read the objects themselves). MATLAB's
    conventions: row vectors, ``xyz2 = xyz1 * RotationOfCamera2 + TranslationOfCamera2``, so
    R = RotationOfCamera2', T = TranslationOfCamera2 (WorldUnits); principal point 1-based."""
    sp = src.data
    cams = []
    for name in ("CameraParameters1", "CameraParameters2"):
        c = getattr(sp, name, None)
        if c is None or not hasattr(c, "_fieldnames"):
            raise CalibrationError(
                f"{src.path}: {name} missing or still a MATLAB object (save it as a struct)")

        def field(f, shape=None, c=c, name=name):
            if f not in c._fieldnames:
                raise CalibrationError(f"{src.path}: missing key {name}.{f}")
            v = getattr(c, f)
            return v if shape is None else _matrix(src, f"{name}.{f}", v, shape)

        fx, fy = field("FocalLength", (2,))
        cx, cy = field("PrincipalPoint", (2,)) - 1.0
        skew = float(np.asarray(getattr(c, "Skew", 0.0) if "Skew" in c._fieldnames else 0.0))
        if abs(skew) > 1e-9:
            raise CalibrationError(f"{src.path}: {name}.Skew {skew:g}: lunarviz's K has no skew")
        radial = np.atleast_1d(np.asarray(field("RadialDistortion"), float))
        if radial.size not in (2, 3):
            raise CalibrationError(f"{src.path}: {name}.RadialDistortion has {radial.size} "
                                   f"values, expected 2 or 3")
        tang = _matrix(src, f"{name}.TangentialDistortion", field("TangentialDistortion"), (2,))
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        _focal_ok(src, f"{name}.FocalLength", K)
        D = [radial[0], radial[1], tang[0], tang[1], radial[2] if radial.size == 3 else 0.0]
        size = np.atleast_1d(np.asarray(getattr(c, "ImageSize", []), float)).ravel()
        cams.append((K, D, (int(size[1]), int(size[0])) if size.size == 2 else None))
    sizes = {cm[2] for cm in cams if cm[2] is not None}
    if len(sizes) > 1:
        raise CalibrationError(f"{src.path}: the two cameras' ImageSize differ")
    size = sizes.pop() if sizes else None
    if size is not None:
        _check_size(src, size, image_size)
    elif image_size is None:
        raise CalibrationError(f"{src.path}: ImageSize is empty: give --image-size WxH")
    size = size or image_size
    units = str(getattr(sp, "WorldUnits", "mm") or "mm").strip().lower()
    unit = {"mm": "mm", "millimeters": "mm", "cm": "cm", "centimeters": "cm", "m": "m",
            "meters": "m"}.get(units)
    if unit is None and t_unit is None:
        raise CalibrationError(f"{src.path}: WorldUnits {units!r}: give --t-unit mm|cm|m")
    R = _matrix(src, "RotationOfCamera2", sp.RotationOfCamera2, (3, 3)).T
    T = _matrix(src, "TranslationOfCamera2", sp.TranslationOfCamera2, (3,)) * _unit(t_unit, unit)
    rig = make_rig(cams[0][0], cams[0][1], cams[1][0], cams[1][1], R, T, size,
                   source=str(src.path))
    return Imported(rig, "MATLAB stereoParameters", (
        f"{src.path}: MATLAB stereoParameters struct (CameraParameters1/2, RotationOfCamera2', "
        f"TranslationOfCamera2 in {units}; principal points made 0-based)",))


# ---------------------------------------------------------- CAHV, CAHVOR, CAHVORE camera models

CMOD_TYPES = ("CAHV", "CAHVOR", "CAHVORE")
GRID = (33, 25)  # residual grid over the image (columns, rows), corners included
FIT_GRID = (25, 19)
RANGE_M = 2.0  # points along the model's rays (matters only for a non-central CAHVORE)


def read_camera_model(src: _Src) -> cm.CameraModel:
    """The camera model of a PDS3 label or Mars 2020 metadata file
    (:mod:`lunarviz.calibration.camera_models`), with the image size the file gives (the
    label's IMAGE object, the metadata's ``dimension``) or None."""
    if src.kind == "pds":
        label = src.data
        group = cm.label_group(label)
        if group is None:
            raise CalibrationError(f"{src.path}: PDS label without a GEOMETRIC_CAMERA_MODEL group")
        size = None
        im = re.search(r"OBJECT\s*=\s*IMAGE\s(.*?)END_OBJECT\s*=\s*IMAGE", label, re.S)
        if im:
            ls = re.search(r"\bLINE_SAMPLES\s*=\s*(\d+)", im.group(1))
            ln = re.search(r"\bLINES\s*=\s*(\d+)", im.group(1))
            if ls and ln:
                size = (int(ls.group(1)), int(ln.group(1)))
        return cm.from_label(group, size, where=str(src.path))
    return cm.from_m20_metadata(src.data, where=str(src.path))


def _grid(size, n) -> np.ndarray:
    xs = np.linspace(0, size[0] - 1, n[0])
    ys = np.linspace(0, size[1] - 1, n[1])
    return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)


def grid_residual(m: cm.CameraModel, K, D, R_cam, size, n=GRID) -> float:
    """Largest pixel distance, over a grid of the image, between the model and the OpenCV
    camera (K, D, R_cam at the model's centre), rays projected both ways: the model's rays by
    OpenCV, and OpenCV's rays by the model."""
    import cv2

    g = _grid(size, n)
    o, d = m.rays(g)
    X = (o + RANGE_M * d - m.center) @ R_cam.T
    p1, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    e1 = np.linalg.norm(p1.reshape(-1, 2) - g, axis=1)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    xn = cv2.undistortPoints(g.reshape(-1, 1, 2), K, D, criteria=crit).reshape(-1, 2)
    rays = np.hstack([xn, np.ones((len(xn), 1))]) @ R_cam
    P = m.center + RANGE_M * rays / np.linalg.norm(rays, axis=1)[:, None]
    e2 = np.linalg.norm(m.project(P) - g, axis=1)
    return float(max(np.nanmax(e1), np.nanmax(e2)))


def fit_opencv(m: cm.CameraModel, size, where) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K, D (5,), R_cam of OpenCV's pinhole + k1 k2 p1 p2 k3 fitted to ``m`` over the image
    (least squares over a grid of the model's rays; the camera frame may turn a little).
    Only for files other tools read (OpenCV's K and D): lunarviz uses the model itself."""
    import cv2
    from scipy.optimize import least_squares

    try:
        K0, R0, _ = m.pinhole()
    except CalibrationError as e:
        raise CalibrationError(f"{where}: {str(e)}") from None
    g = _grid(size, FIT_GRID)
    o, d = m.rays(g)
    ok = np.all(np.isfinite(d), axis=1)
    g, obj = g[ok], ((o + RANGE_M * d - m.center)[ok] @ R0.T).reshape(-1, 1, 3)

    def unpack(p):
        K = np.array([[p[3], 0, p[5]], [0, p[4], p[6]], [0, 0, 1.0]])
        return p[:3], K, p[7:12]

    def res(p):
        r, K, D = unpack(p)
        proj, _ = cv2.projectPoints(obj, r, np.zeros(3), K, D)
        return (proj.reshape(-1, 2) - g).ravel()

    def jac(p):
        r, K, D = unpack(p)
        _, J = cv2.projectPoints(obj, r, np.zeros(3), K, D)
        return np.hstack([J[:, 0:3], J[:, 6:10], J[:, 10:15]])

    p0 = np.concatenate([np.zeros(3), [K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2]], np.zeros(5)])
    sol = least_squares(res, p0, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                        max_nfev=400)
    r, K, D = unpack(sol.x)
    return K, D, cv2.Rodrigues(r)[0] @ R0


def rig_from_models(left: cm.CameraModel, right: cm.CameraModel,
                    size: tuple[int, int] | None = None, source: str = "camera models",
                    t_unit: str | None = None) -> tuple[StereoRig, list[float], list[str]]:
    """A :class:`StereoRig` holding two native camera models (C in metres, one frame).

    The rig's K1 D1 K2 D2 R T are OpenCV's approximation of the models (exact for CAHV
    without skew; CAHVOR and CAHVORE fitted by :func:`fit_opencv`): what other tools read from
    lunarviz's file. lunarviz rectifies with the models themselves
    (:mod:`lunarviz.stereo.epipolar`). The left-camera frame (of every point lunarviz
    reconstructs, and of R, T) is the approximation's left camera at the left model's centre;
    ``rig.R_left`` turns the models' frame into it.

    Returns:
        (rig, [left, right] approximation residuals in px (grid rays projected both ways;
        0 for an exact CAHV), notes).
    """
    from dataclasses import replace

    size = size or left.size or right.size
    if size is None:
        raise CalibrationError(f"{source}: the models give no image size: give --image-size WxH")
    size = (int(size[0]), int(size[1]))
    if left.frame and right.frame and left.frame != right.frame:
        raise CalibrationError(
            f"{source}: right model in frame {right.frame}, the left one in {left.frame}: "
            f"a pair's models must share their reference frame")
    cams, residuals, notes = [], [], []
    for m, side in ((left, "left"), (right, "right")):
        if m.kind == "CAHV":  # exactly a pinhole (a skew, if any, is dropped from K)
            try:
                K, Rc, skew = m.pinhole()
            except CalibrationError as e:
                raise CalibrationError(f"{source} ({side}): {str(e)}") from None
            D = np.zeros(5)
            r = grid_residual(m, K, D, Rc, size)
            if abs(skew) > 0:
                notes.append(f"{side}: CAHV skew {skew:.3g} px dropped from K (the model keeps "
                             f"it): {r:.2g} px at most")
        else:
            K, D, Rc = fit_opencv(m, size, f"{source} ({side})")
            r = grid_residual(m, K, D, Rc, size)
        residuals.append(r)
        cx, cy = K[0, 2], K[1, 2]
        if not (0 <= cx < size[0] and 0 <= cy < size[1]):
            notes.append(f"{side}: principal point ({cx:.1f}, {cy:.1f}) lies outside the "
                         f"{size[0]}x{size[1]} image: check --image-size (the model's pixel grid)")
        cams.append((K, D, Rc))
    (K1, D1, R1), (K2, D2, R2) = cams
    R = R2 @ R1.T
    T = R2 @ (left.center - right.center) * _unit(t_unit, "m")
    rig = make_rig(K1, D1, K2, D2, R, T, size, source=source,
                   models=(replace(left, size=size), replace(right, size=size)), R_left=R1)
    return rig, residuals, notes


def _read_cmod_pair(srcs, image_size, t_unit) -> Imported:
    if len(srcs) != 2:
        raise CalibrationError(
            f"{srcs[0].path}: a camera model gives one camera: give two (left, right)"
            if len(srcs) == 1 else
            f"{len(srcs)} camera models given: give two (left, right)"
        )
    models = [read_camera_model(s) for s in srcs]
    (s1, m1), (s2, m2) = zip(srcs, models)
    if m1.frame and m2.frame and m1.frame != m2.frame:
        raise CalibrationError(
            f"{s2.path}: model in frame {m2.frame}, the left one ({s1.path}) in {m1.frame}: "
            f"a pair's models must share their reference frame"
        )
    sizes = []
    for s, m in zip(srcs, models):
        # a product's model is for its own pixels (the raw feed's metadata gives the browse
        # image's size, not necessarily the model's grid)
        if (s.kind == "pds" and image_size is not None and m.size is not None
                and tuple(image_size) != m.size):
            raise CalibrationError(
                f"{s.path}: the model is for the label's {m.size[0]}x{m.size[1]} image, the "
                f"images are {image_size[0]}x{image_size[1]}")
        size = image_size or m.size
        if size is None:
            raise CalibrationError(
                f"{s.path}: the label gives no image size: give --image-size WxH")
        sizes.append(tuple(size))
    if sizes[0] != sizes[1]:
        raise CalibrationError(
            f"{s2.path}: image {sizes[1][0]}x{sizes[1][1]} differs from the left's "
            f"{sizes[0][0]}x{sizes[0][1]} ({s1.path}); give --image-size WxH"
        )
    for s, m in zip(srcs, models):
        if m.kind == "CAHV":
            try:
                m.pinhole()
            except CalibrationError as e:
                raise CalibrationError(f"{s.path}: {str(e)}") from None
    rig, residuals, notes = rig_from_models(m1, m2, sizes[0], f"{s1.path} + {s2.path}", t_unit)
    notes = [n.replace("left:", f"{s1.path}:", 1).replace("right:", f"{s2.path}:", 1)
             for n in notes]
    read = []
    for s, m, side, r in ((s1, m1, "left", residuals[0]), (s2, m2, "right", residuals[1])):
        kind = m.kind + (f" {cm.LINEARITY_TYPES[m.mtype]}" if m.kind == "CAHVORE" else "")
        read.append(f"{s.path}: {kind} ({side}" + (f", frame {m.frame}" if m.frame else "")
                    + (f", OpenCV approximation {r:.4f} px" if m.kind != "CAHV" else "") + ")")
    fitted = any(m.kind != "CAHV" for m in models)
    kind = "+".join(sorted({m1.kind, m2.kind}, key=CMOD_TYPES.index)) + " camera models"
    return Imported(rig, kind, tuple(read), max(residuals) if fitted else None, tuple(notes))


def load_calibration(path, image_size: tuple[int, int] | None = None) -> StereoRig:
    """A session's calibration file, in any one-file format :func:`import_calibration` reads:
    lunarviz's own (also with its camera models), a Kalibr ``camchain.yaml``, or OpenCV
    stereo_calib's keys (M1 D1 M2 D2 R T) in one file, whose image size is ``image_size``
    (the session's left image's). Raises CalibrationError."""
    path = Path(path)
    src = _sniff(path)
    if src.kind == "own":
        rig = load_rig(path)
        if image_size is not None:
            _check_size(src, rig.image_size, image_size)
        return rig
    if src.kind in ("opencv", "kalibr"):
        try:
            return import_calibration([path], image_size).rig
        except CalibrationError as e:
            if image_size is None and "image size" in str(e):
                raise CalibrationError(
                    f"{path}: OpenCV stereo_calib keys carry no image size, and no left image "
                    f"was given to take it from") from None
            raise
    raise CalibrationError(
        f"{path}: a {KIND_NAMES[src.kind]} is not a calibration file by itself: convert it "
        f"with lunarviz import-calibration")


__all__ = ["Imported", "fit_opencv", "import_calibration", "load_calibration",
           "parse_image_size", "parse_yaml", "read_camera_model", "rig_from_models"]
