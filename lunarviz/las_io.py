"""LAS 1.4 / LAZ files of a lunarviz cloud, for surveying and GIS tools (laspy, lazrs for LAZ).

Layout written by :func:`write_las` (point data record format 7: x y z, RGB, classification)::

    X, Y, Z          metres, scale :data:`SCALE_M` (0.1 mm), offset the cloud's minimum
                     rounded down to whole metres; in the rover frame when the session knows
                     it (:func:`rover_pose`: the camera models' frame, e.g. Mars 2020's
                     ROVER_NAV_FRAME, x forward, y right, z down), else in the left-camera
                     frame (x right, y down, z forward). The frame is named in the header's system identifier, in a
                     WKT ``LOCAL_CS`` (the OGC coordinate system record LAS 1.4 asks for) and
                     in the lunarviz record (below).
    red green blue   16-bit: the image's 8-bit colour times 257
    classification   the ``in_rut`` class (:data:`CLASSIFICATION`): ground margin 2 (ASPRS
                     ground), rut 64, rut floor 65, rim 66, rock 67 (user-definable classes
                     64-255 of LAS 1.4), anything else 1 (unclassified); named in the file's
                     Classification Lookup record
    extra bytes      every other cloud.ply column (:data:`EXTRA_DIMS`) under its cloud.ply
                     name, values as stored (floats float32, NaN kept; codes in the smallest
                     integer type that holds them), each with a description

A variable-length record of user id ``lunarviz`` (record 1, :data:`VLR_USER_ID`) holds JSON:
the frame, the transform from the left-camera frame, the classification, the in_rut codes,
the state names, the flag bits and the source PLY's comments.

Written through laspy (header, extra-bytes and lookup records, scaling) and lazrs
(compression); only the mapping of lunarviz's columns onto LAS is done here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import __version__, atomic
from .errors import InputError
from .soil.model import FLAG_NAMES

LAS_FORMATS = ("las", "laz")
SCALE_M = 0.0001  # 0.1 mm: below the depth noise of every rig lunarviz has seen
POINT_FORMAT = 7  # LAS 1.4: RGB, 8-bit classification (user classes 64-255)
VLR_USER_ID = "lunarviz"
VLR_RECORD_ID = 1

IN_RUT_NAMES = {0: "ground margin", 1: "rut", 2: "rut floor", 3: "rim", 4: "rock"}
CLASSIFICATION = {0: 2, 1: 64, 2: 65, 3: 66, 4: 67}  # in_rut code -> LAS class
UNCLASSIFIED = 1
CLASS_NAMES = {1: "unclassified", 2: "ground", 64: "rut", 65: "rut floor", 66: "rim",
               67: "rock"}  # the Classification Lookup record (15 characters at most)

# cloud.ply column -> (LAS extra-bytes type, description of 32 characters at most)
EXTRA_DIMS: dict[str, tuple[str, str]] = {
    "u": ("f4", "left image column, px"),
    "v": ("f4", "left image row, px"),
    "depth_mm": ("f4", "depth below ground, mm"),
    "sigma_depth_mm": ("f4", "1-sigma depth uncertainty, mm"),
    "state": ("i2", "soil state code (lunarviz VLR)"),
    "condition": ("u1", "judgment letter, ASCII (0 none)"),
    "hardness_kgcm2": ("f4", "mean hardness, kgf/cm2"),
    "hardness_lo_kgcm2": ("f4", "lowest hardness, kgf/cm2"),
    "hardness_hi_kgcm2": ("f4", "highest hardness, kgf/cm2"),
    "flags": ("u2", "soil flag bits (lunarviz VLR)"),
    "in_rut": ("u1", "0 grd 1 rut 2 floor 3 rim 4 rock"),
    "rut_id": ("u1", "rut id of ruts.json (0 none)"),
    "state_most_probable": ("i2", "most probable state (-1 none)"),
    "state_probability": ("f4", "probability of that state"),
    "hardness_dlo_kgcm2": ("f4", "hardness at depth - 1 sigma"),
    "hardness_dhi_kgcm2": ("f4", "hardness at depth + 1 sigma"),
}
_POSITION = ("x", "y", "z", "red", "green", "blue")
_LAS_TYPES = ("u1", "i1", "u2", "i2", "u4", "i4", "u8", "i8", "f4", "f8")


def classification(in_rut: np.ndarray) -> np.ndarray:
    """(n,) uint8 LAS classes of the ``in_rut`` codes (:data:`CLASSIFICATION`)."""
    table = np.full(256, UNCLASSIFIED, np.uint8)
    for code, cls in CLASSIFICATION.items():
        table[code] = cls
    return table[np.asarray(in_rut).astype(np.uint8)]


def extra_dim(name: str, values: np.ndarray) -> tuple[str, str]:
    """(LAS type, description) of the extra dimension for column ``name``: :data:`EXTRA_DIMS`,
    ``p_<state>`` as float32, any other column in its own type (floats as float32)."""
    if name in EXTRA_DIMS:
        return EXTRA_DIMS[name]
    if name.startswith("p_"):
        return "f4", f"probability of {name[2:]}"[:32]
    t = np.asarray(values).dtype
    code = "f4" if t.kind == "f" else t.str[1:]
    if code not in _LAS_TYPES:
        raise ValueError(f"LAS extra dimension {name}: unsupported dtype {t}")
    return code, name[:32]


def _frame_wkt(frame: str) -> str:
    """An OGC WKT ``LOCAL_CS`` naming the frame (LAS 1.4 asks for a WKT record with format 7)."""
    if frame == "camera":
        name, axes = "lunarviz left camera (x right, y down, z forward)", \
            ("x right", "y down", "z forward")
    else:
        name, axes = f"lunarviz rover frame {frame} (the camera models' frame)", "xyz"
    ax = ",".join(f'AXIS["{a}",OTHER]' for a in axes)
    return f'LOCAL_CS["{name}",LOCAL_DATUM["{name}",0],UNIT["metre",1],{ax}]'


def write_las(path: str | Path, columns: dict[str, np.ndarray], *, compress: bool | None = None,
              frame: str = "camera", left_to_frame: tuple | None = None,
              state_names: dict[int, str] | None = None, comments: list[str] = (),
              software: str | None = None) -> Path:
    """Write a cloud (cloud.ply's columns, :data:`lunarviz.cloud_io.CLOUD_FIELDS`) as LAS/LAZ.

    Args:
        path: target file, written atomically.
        columns: x, y, z (mm, left-camera frame), red, green, blue (8-bit) and any per-point
            columns (each becomes an extra dimension, :func:`extra_dim`).
        compress: LAZ (lazrs); None: by the suffix (``.laz``).
        frame: ``camera``, or the rover frame's name (the camera models' frame).
        left_to_frame: (R, t): a left-camera point p (mm) is ``R @ p + t`` (mm) in ``frame``;
            None for the camera frame.
        state_names: {state code: name} for the lunarviz record.
        comments: the source's comments (kept in the lunarviz record).
        software: the header's generating software (32 characters).

    Returns:
        The path written.

    Raises:
        InputError: a coordinate is not finite, or the cloud has no points.
    """
    import laspy

    path = Path(path)
    compress = path.suffix.lower() == ".laz" if compress is None else compress
    p = np.column_stack([columns[k] for k in "xyz"]).astype(np.float64)
    if len(p) == 0:
        raise InputError(f"{path}: the cloud has no points")
    if not np.isfinite(p).all():
        bad = int((~np.isfinite(p).all(axis=1)).sum())
        raise InputError(f"{path}: {bad} points have no finite position; LAS cannot store them")
    transform = None
    if left_to_frame is not None:
        R, t = (np.asarray(a, np.float64) for a in left_to_frame)
        p = p @ R.T + t
        transform = {"R": R.tolist(), "t_mm": t.tolist()}
    m = p / 1000.0
    header = laspy.LasHeader(version="1.4", point_format=POINT_FORMAT)
    header.scales = np.full(3, SCALE_M)
    header.offsets = np.floor(m.min(axis=0))
    header.system_identifier = ("lunarviz left-camera frame" if frame == "camera"
                                else f"lunarviz rover {frame.split()[0]}")[:32]
    header.generating_software = (software or f"lunarviz {__version__}")[:32]
    extras = [k for k in columns if k not in _POSITION and k != "comments"]
    types = {k: extra_dim(k, columns[k]) for k in extras}
    header.add_extra_dims([laspy.ExtraBytesParams(k, t, description=d)
                           for k, (t, d) in types.items()])
    header.global_encoding.wkt = True
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(_frame_wkt(frame)))
    lookup = laspy.vlrs.known.ClassificationLookupVlr()
    for cls, name in CLASS_NAMES.items():
        lookup[cls] = name
    header.vlrs.append(lookup)
    record = {
        "frame": frame, "units": "m", "scale_m": SCALE_M,
        "axes": ("x right, y down, z forward" if frame == "camera" else
                 f"those of {frame}, the camera models' frame (Mars 2020's ROVER_NAV_FRAME: "
                 "x forward, y right, z down)"),
        "from_left_camera_mm": transform,
        "classification": {str(cls): name for cls, name in CLASS_NAMES.items()},
        "in_rut": {str(k): v for k, v in IN_RUT_NAMES.items()},
        "in_rut_to_class": {str(k): v for k, v in CLASSIFICATION.items()},
        "states": {str(k): v for k, v in sorted((state_names or {}).items())},
        "flags": {str(bit): name for bit, name in FLAG_NAMES.items()},
        "comments": list(comments),
    }
    header.vlrs.append(laspy.VLR(VLR_USER_ID, VLR_RECORD_ID, "lunarviz frame and classes",
                                 json.dumps(record, indent=1).encode("utf-8")))
    las = laspy.LasData(header)
    las.x, las.y, las.z = m[:, 0], m[:, 1], m[:, 2]
    for k in ("red", "green", "blue"):
        if k in columns:
            setattr(las, k, np.asarray(columns[k]).astype(np.uint16) * 257)
    if "in_rut" in columns:
        las.classification = classification(columns["in_rut"])
    else:
        las.classification = np.full(len(p), UNCLASSIFIED, np.uint8)
    for k, (t, _) in types.items():
        v = np.asarray(columns[k])
        if t[0] in "iu":
            info = np.iinfo(np.dtype(t))
            if len(v) and (v.min() < info.min or v.max() > info.max):
                raise ValueError(f"LAS extra dimension {k}: values outside {np.dtype(t)}")
        las[k] = v.astype(t)
    with atomic.atomic_path(path) as tmp:
        backend = laspy.LazBackend.Lazrs if compress else None
        las.write(str(tmp), do_compress=compress, laz_backend=backend)
    return path


def read_record(path: str | Path) -> dict:
    """The lunarviz record (JSON) of a LAS/LAZ file written by :func:`write_las`."""
    import laspy

    with laspy.open(str(path)) as f:
        for v in f.header.vlrs:
            if v.user_id == VLR_USER_ID and v.record_id == VLR_RECORD_ID:
                return json.loads(bytes(v.record_data).decode("utf-8"))
    raise InputError(f"{path}: no lunarviz record (not written by lunarviz export-cloud)")


def rover_pose(report: dict | None, rig) -> tuple[str, tuple[np.ndarray, np.ndarray]] | None:
    """The rover frame of a session, when known: (frame name, (R, t)) with a left-camera
    point p (mm) at ``R @ p + t`` (mm) in it; None when report.json has no ``rover_frame``
    (:func:`lunarviz.rover_frame.rover_figures`) or ``rig`` holds no camera models.

    Raises:
        SessionError: the rig's left camera is not where report.json put it (the calibration
            changed since the reconstruction).
    """
    from .errors import SessionError
    from .rover_frame import left_to_rover

    rf = (report or {}).get("rover_frame") or {}
    if not rf.get("frame") or rig is None or getattr(rig, "models", None) is None \
            or getattr(rig, "R_left", None) is None:
        return None
    R, t = left_to_rover(rig)
    C = rf.get("camera_centre_mm")
    if C is not None and np.abs(np.asarray(C, float) - t).max() > 0.5:
        raise SessionError(f"report.json: the left camera in the rover frame is at {C} mm, the "
                           f"calibration puts it at {np.round(t, 2).tolist()} mm (reconstruct "
                           f"the session again)")
    return str(rf["frame"]), (R, t)


def session_rover_pose(session, report: dict | None = None):
    """:func:`rover_pose` of a :class:`lunarviz.session.Session`: its report.json's
    ``rover_frame`` (``report``, or read from its output folder) and its rig (the calibration
    file's, else its rover products' label models); None when the session knows no rover
    frame. The rig is loaded only when report.json has a rover frame.

    Raises:
        SessionError, CalibrationError: as :func:`rover_pose`, or the rig cannot be loaded.
    """
    if report is None:
        from .output import read_output

        report = read_output(session, cloud=False).report
    if not ((report or {}).get("rover_frame") or {}).get("frame"):
        return None
    from .calibration.importer import load_calibration
    from .rover_frame import rig_from_products

    size = session.left_size()
    if session.calibration is not None:
        rig = load_calibration(session.calibration, size)
    else:
        rig = rig_from_products(session.left, session.right, size)[0]
    return rover_pose(report, rig)
