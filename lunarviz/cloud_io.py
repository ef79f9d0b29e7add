"""Point-cloud files: binary little-endian PLY with named per-vertex properties, and points.csv.

PLY layout written by :func:`write_ply` (one ``vertex`` element, properties in this order)::

    x, y, z              float   mm, left-camera frame (OpenCV: x right, y down, z forward)
    red, green, blue     uchar   colour of the left image
    u, v                 float   pixel in the original (unrectified) left image
    depth_mm             float   signed depth below the ground plane (positive in the rut)
    sigma_depth_mm       float   one-sigma depth uncertainty along the plane normal
    state                short   SoilResult.state_code (see the header's "comment state" lines)
    condition            uchar   ASCII code of the judgment-condition letter (0 = none)
    hardness_kgcm2       float   mean hardness over the assigned state(s)
    hardness_lo_kgcm2    float   lowest / highest hardness when two states are assigned
    hardness_hi_kgcm2    float
    flags                ushort  soil.FLAG_NAMES bitmask
    in_rut               uchar   0 ground margin, 1 on the rut mask, 2 on the rut floor (the
                                 overlap rule's neighbour candidates)

The header is written by hand (the format is a few lines of text) and the body with a numpy
structured array, so millions of points take well under a second; Open3D and trimesh read the
x/y/z/colour part of the file. :func:`read_ply` reads any binary PLY with one vertex element
of scalar properties back into a dict of arrays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import atomic
from .errors import InputError

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NAME_OF = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
            "u4": "uint", "f4": "float", "f8": "double"}

CLOUD_FIELDS: tuple[tuple[str, str], ...] = (
    ("x", "f4"), ("y", "f4"), ("z", "f4"),
    ("red", "u1"), ("green", "u1"), ("blue", "u1"),
    ("u", "f4"), ("v", "f4"),
    ("depth_mm", "f4"), ("sigma_depth_mm", "f4"),
    ("state", "i2"), ("condition", "u1"),
    ("hardness_kgcm2", "f4"), ("hardness_lo_kgcm2", "f4"), ("hardness_hi_kgcm2", "f4"),
    ("flags", "u2"), ("in_rut", "u1"),
)


def write_ply(path: str | Path, columns: dict[str, np.ndarray], comments: list[str] = ()) -> Path:
    """Write a binary little-endian PLY atomically.

    Args:
        path: target file.
        columns: property name -> (n,) array; the dtype of each array picks the PLY type
            (cast to little-endian). Order of the dict is the order in the file.
        comments: header comment lines (no newlines).

    Returns:
        The path written.
    """
    names = list(columns)
    n = len(next(iter(columns.values()))) if names else 0
    dt = []
    for name in names:
        a = np.asarray(columns[name])
        if a.shape != (n,):
            raise ValueError(f"PLY property {name}: shape {a.shape}, expected ({n},)")
        code = a.dtype.str[1:]
        if code not in _NAME_OF:
            raise ValueError(f"PLY property {name}: unsupported dtype {a.dtype}")
        dt.append((name, "<" + code))
    rec = np.empty(n, dtype=dt)
    for name in names:
        rec[name] = columns[name]
    head = ["ply", "format binary_little_endian 1.0"]
    head += [f"comment {c}" for c in comments]
    head.append(f"element vertex {n}")
    head += [f"property {_NAME_OF[t[1:]]} {name}" for name, t in dt]
    head.append("end_header")
    with atomic.atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(("\n".join(head) + "\n").encode("ascii"))
            f.write(rec.tobytes())
    return Path(path)


def check_ply(path: str | Path) -> int:
    """Check a PLY file's header and body length before a reader that prints to the terminal
    (Open3D's RPly) sees it; return the vertex count.

    Raises:
        InputError: empty file, not a PLY file, bad header, no vertices, truncated body.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    if size == 0:
        raise InputError(f"{path}: empty file (0 bytes), not a point cloud")
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    nl = head.find(b"\n", end)
    body = size - (nl + 1 if nl >= 0 else len(head))
    fmt, elements = None, []  # [name, count, itemsize or None (list properties)]
    for line in head[:end].decode("ascii", "replace").splitlines()[1:]:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format" and len(parts) >= 2:
            fmt = parts[1]
        elif parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise InputError(f"{path}: bad element line {line.strip()!r}")
            elements.append([parts[1], int(parts[2]), 0])
        elif parts[0] == "property" and elements:
            if len(parts) >= 3 and parts[1] == "list":
                elements[-1][2] = None
            elif len(parts) >= 3 and parts[1] in PLY_TYPES and elements[-1][2] is not None:
                elements[-1][2] += np.dtype(PLY_TYPES[parts[1]]).itemsize
            elif elements[-1][2] is not None:
                raise InputError(f"{path}: bad property line {line.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unknown PLY format {fmt!r}")
    n = next((c for name, c, _ in elements if name == "vertex"), 0)
    if n == 0:
        raise InputError(f"{path}: empty point cloud (the PLY has no vertices)")
    if fmt != "ascii" and all(s is not None for _, _, s in elements):
        need = sum(c * s for _, c, s in elements)
        if body < need:
            raise InputError(f"{path}: truncated PLY body ({body} of {need} bytes)")
    return n


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read a binary PLY (one ``vertex`` element of scalar properties) into a dict of arrays.

    The header's comment lines come back under the key ``"comments"`` (a list of str).

    Raises:
        InputError: not a PLY file, ASCII PLY, list properties, or a truncated body.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file")
    nl = data.find(b"\n", end)
    header = data[:nl].decode("ascii", "replace").splitlines()
    body = data[nl + 1:]
    fmt = None
    comments: list[str] = []
    elements: list[list] = []  # [name, count, [(prop, dtype)]]
    for line in header[1:]:
        parts = line.strip().split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "comment":
            comments.append(line.strip()[len("comment "):])
        elif parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise InputError(f"{path}: bad PLY element line {line.strip()!r} "
                                 f"(expected 'element NAME COUNT')")
            elements.append([parts[1], int(parts[2]), []])
        elif parts[0] == "property":
            if parts[1] == "list":
                raise InputError(f"{path}: list properties are not supported")
            if not elements or len(parts) != 3 or parts[1] not in PLY_TYPES:
                raise InputError(f"{path}: bad property line {line.strip()!r}")
            elements[-1][2].append((parts[2], PLY_TYPES[parts[1]]))
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: PLY format {fmt!r} not supported (binary only)")
    order = "<" if fmt == "binary_little_endian" else ">"
    out: dict = {"comments": comments}
    offset = 0
    for name, count, props in elements:
        dt = np.dtype([(p, order + t) for p, t in props])
        size = dt.itemsize * count
        if offset + size > len(body):
            raise InputError(f"{path}: truncated PLY body (element {name})")
        rec = np.frombuffer(body, dtype=dt, count=count, offset=offset)
        offset += size
        if name == "vertex":
            for p, _ in props:
                out[p] = rec[p].astype(rec[p].dtype.newbyteorder("="))
    return out


def ply_complete(path: str | Path) -> bool:
    """True when ``path`` is a binary PLY whose body holds every vertex its header announces
    (a cheap check: header parsed, sizes compared, body not read)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
        size = path.stat().st_size
    except OSError:
        return False
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return False
    nl = head.find(b"\n", end)
    try:
        body = _body_size(head[:nl].decode("ascii"))
    except (KeyError, ValueError, IndexError, UnicodeDecodeError):
        return False
    return size >= nl + 1 + body


def _body_size(header: str) -> int:
    total, count, row = 0, 0, 0
    for line in header.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "element":
            total += count * row
            count, row = int(parts[2]), 0
        elif parts[0] == "property":
            row += np.dtype(PLY_TYPES[parts[1]]).itemsize
    return total + count * row


def write_csv(path: str | Path, columns: dict[str, np.ndarray], formats: dict[str, str],
              chunk: int = 100_000) -> Path:
    """Write a CSV with a header row atomically.

    Args:
        path: target file.
        columns: name -> (n,) array (numbers or str; str values must not contain commas).
        formats: name -> printf format (e.g. ``"%.4f"``, ``"%d"``, ``"%s"``).
        chunk: rows formatted per step (one ``%`` of a repeated row template: C speed).
    """
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    row = ",".join(formats.get(k, "%s") for k in names) + "\n"
    cols = []
    for k in names:
        a = np.asarray(columns[k])
        fmt = formats.get(k, "%s")
        if fmt.endswith("d"):
            a = a.astype(np.int64)
        elif fmt == "%s":
            a = a.astype(object)
        else:
            a = a.astype(np.float64)
        cols.append(a)
    with atomic.atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(",".join(names) + "\n")
            for s0 in range(0, n, chunk):
                part = [c[s0:s0 + chunk].tolist() for c in cols]
                m = len(part[0])
                flat = [v for tup in zip(*part, strict=True) for v in tup]
                f.write((row * m) % tuple(flat))
    return Path(path)
