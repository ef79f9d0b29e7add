"""Point-cloud files: binary little-endian PLY with named per-vertex properties, and points.csv.

PLY layout written by :func:`write_ply` (one ``vertex`` element, properties in this order)::

    x, y, z              float   mm, left-camera frame (OpenCV: x right, y down, z forward)
    red, green, blue     uchar   colour of the left image
    u, v                 float   pixel in the original (unrectified) left image
    depth_mm             float   signed depth below the ground plane (positive in the rut)
    sigma_depth_mm       float   one-sigma depth uncertainty along the plane normal
    state                int     SoilResult.state_code (see the header's "comment state" lines)
    condition            uchar   ASCII code of the judgment-condition letter (0 = none)
    hardness_kgcm2       float   mean hardness over the assigned state(s)
    hardness_lo_kgcm2    float   lowest / highest hardness when two states are assigned
    hardness_hi_kgcm2    float
    flags                int     soil.FLAG_NAMES bitmask
    in_rut               uchar   0 ground margin, 1 on the rut mask, 2 on the rut floor (the
                                 overlap rule's neighbour candidates), 3 rim (matched in
                                 the gap between rut and ring: neither rut nor ground)
    rut_id               uchar   the rut the point lies in (output/ruts.json ids; 0 none)
    p_<state>            float   probability of each state, model order (the paper's five;
                                 lunarviz.soil.state_probability)
    state_most_probable  int     index of the most probable state (-1 none)
    state_probability    float   its probability
    hardness_dlo_kgcm2   float   its hardness at depth - 1 sigma / + 1 sigma
    hardness_dhi_kgcm2   float

Only ``uchar``, ``int`` (int32), ``float`` and ``double`` are used: those are the PLY types every
common reader keeps. Read back with Open3D 0.20, trimesh 4-5, plyfile 1.1 and CloudCompare 2.11:
Open3D's tensor reader (``open3d.t.io.read_point_cloud``) skips ``char``, ``short``, ``ushort``
and ``uint`` properties ("unsupported datatype"), so ``state`` and ``flags`` (written as ``short``
and ``ushort`` by earlier builds) are ``int``; Open3D's legacy reader keeps x, y, z and the
colours of any file; trimesh (``metadata["_ply_raw"]``) and plyfile keep every type;
CloudCompare keeps every type but only under a ``scalar_`` name (below). Older files still
load: :func:`read_ply` reads any scalar type and :func:`cloud_layout` casts to today's.

Flavours (:data:`FLAVOURS`, :func:`flavour_columns`): ``lunarviz`` is the layout above (the
session contract, ``output/cloud.ply``); ``cloudcompare`` is the same file with every property
but x, y, z, red, green, blue renamed ``scalar_<name>`` (``scalar_depth_mm``, ``scalar_state``,
...): CloudCompare loads a PLY property as a scalar field only when its name starts with
``scalar_`` (and shows it without the prefix), otherwise it keeps X Y Z R G B alone.

The header is written by hand (the format is a few lines of text) and the body with a numpy
structured array (one vectorised write, no per-point loop). :func:`read_ply` reads any
binary PLY with one vertex element of scalar properties back into a dict of arrays.
"""

from __future__ import annotations

import re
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
    ("state", "i4"), ("condition", "u1"),
    ("hardness_kgcm2", "f4"), ("hardness_lo_kgcm2", "f4"), ("hardness_hi_kgcm2", "f4"),
    ("flags", "i4"), ("in_rut", "u1"), ("rut_id", "u1"),
    # state probabilities (lunarviz.soil.state_probability.probability_columns): p_<state> of the
    # paper's model (another model's p_<state> columns follow the layout, float too)
    ("p_loose", "f4"), ("p_relatively_loose", "f4"), ("p_natural", "f4"),
    ("p_relatively_compacted", "f4"), ("p_compacted", "f4"),
    ("state_most_probable", "i4"), ("state_probability", "f4"),
    ("hardness_dlo_kgcm2", "f4"), ("hardness_dhi_kgcm2", "f4"),
)
CLOUD_DTYPES: dict[str, np.dtype] = {name: np.dtype(t) for name, t in CLOUD_FIELDS}

FLAVOURS = ("lunarviz", "cloudcompare")
CLOUDCOMPARE_PREFIX = "scalar_"
_CLOUDCOMPARE_KEEP = ("x", "y", "z", "red", "green", "blue")  # read as coordinates / colours


class Labels:
    """A text column given as codes into a table of labels (``labels[codes[i]]`` is row i's
    text; a negative code counts from the end): :func:`write_csv` formats the table once
    instead of every cell. For columns with few distinct values (state names, letters)."""

    __slots__ = ("codes", "labels")

    def __init__(self, codes, labels):
        self.codes = np.asarray(codes, np.int64)
        self.labels = tuple(str(x) for x in labels)

    def __len__(self) -> int:
        return len(self.codes)

    def __getitem__(self, index) -> Labels:
        return Labels(self.codes[index], self.labels)

    def values(self) -> np.ndarray:
        """(n,) object array of the cells' text."""
        return np.array(self.labels, dtype=object)[self.codes]


def cloud_layout(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``columns`` in the :data:`CLOUD_FIELDS` order and types (a ``short`` state of an old
    file becomes ``int``); names not in the layout follow, unchanged."""
    out = {name: np.asarray(columns[name]).astype(t, copy=False)
           for name, t in CLOUD_DTYPES.items() if name in columns}
    out.update((k, v) for k, v in columns.items() if k not in out and k != "comments")
    return out


def flavour_columns(columns: dict[str, np.ndarray], flavour: str) -> dict[str, np.ndarray]:
    """``columns`` named for ``flavour`` (one of :data:`FLAVOURS`): ``lunarviz`` unchanged,
    ``cloudcompare`` with ``scalar_`` before every name but x, y, z, red, green, blue."""
    if flavour == "lunarviz":
        return dict(columns)
    if flavour == "cloudcompare":
        return {(k if k in _CLOUDCOMPARE_KEEP or k.startswith(CLOUDCOMPARE_PREFIX)
                 else CLOUDCOMPARE_PREFIX + k): v for k, v in columns.items()}
    raise ValueError(f"unknown PLY flavour {flavour!r} (expected {', '.join(FLAVOURS)})")


def write_cloud(path: str | Path, columns: dict[str, np.ndarray], comments: list[str] = (),
                flavour: str = "lunarviz") -> Path:
    """Write a cloud in the :data:`CLOUD_FIELDS` layout (types cast) named for ``flavour``.

    Each column is cast once, into the file's record array (:func:`write_ply` with
    ``types``), whatever its dtype."""
    order = [name for name in CLOUD_DTYPES if name in columns]
    order += [k for k in columns if k not in CLOUD_DTYPES and k != "comments"]
    types = {name: CLOUD_DTYPES.get(name, np.asarray(columns[name]).dtype) for name in order}
    named = flavour_columns({name: columns[name] for name in order}, flavour)
    return write_ply(path, named, comments,
                     types=dict(zip(named, (types[k] for k in order), strict=True)))


def export_cloud(src: str | Path, dst: str | Path, flavour: str = "lunarviz",
                 comment: str | None = None) -> Path:
    """Rewrite the cloud PLY ``src`` (any lunarviz version, either flavour) as ``dst`` in the
    current layout, named for ``flavour``; its comments are kept, ``comment`` appended."""
    check_ply(src)
    cols = read_ply(src)
    comments = list(cols.pop("comments"))
    cols = {(k[len(CLOUDCOMPARE_PREFIX):] if k.startswith(CLOUDCOMPARE_PREFIX) else k): v
            for k, v in cols.items()}
    return write_cloud(dst, cols, comments + ([comment] if comment else []), flavour)


def write_ply(path: str | Path, columns: dict[str, np.ndarray], comments: list[str] = (),
              types: dict[str, np.dtype] | None = None) -> Path:
    """Write a binary little-endian PLY atomically.

    Args:
        path: target file.
        columns: property name -> (n,) array; the dtype of each array picks the PLY type
            (cast to little-endian). Order of the dict is the order in the file.
        comments: header comment lines (no newlines).
        types: property name -> the dtype to store instead of the array's (cast as the
            record array is filled: no copy per column).

    Returns:
        The path written.
    """
    names = list(columns)
    n = len(next(iter(columns.values()))) if names else 0
    dt = []
    for name in names:
        a = columns[name]
        shape = getattr(a, "shape", None) or np.shape(a)
        if shape != (n,):
            raise ValueError(f"PLY property {name}: shape {shape}, expected ({n},)")
        t = np.dtype(types[name]) if types and name in types else np.asarray(a).dtype
        code = t.str[1:]
        if code not in _NAME_OF:
            raise ValueError(f"PLY property {name}: unsupported dtype {t}")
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
            f.write(memoryview(rec).cast("B"))  # the records as they are, no copy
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
        chunk: rows formatted per step.

    Every cell is exactly ``format % value``. With only ``%.Nf``, ``%d`` and ``%s`` formats
    the rows are built by :func:`_format_rows` (vectorised, per column instead of one ``%``
    per row); other formats, or values it does not handle, go through one ``%`` of a
    repeated row template per chunk.
    """
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    fmts = [formats.get(k, "%s") for k in names]
    row = ",".join(fmts) + "\n"
    cols = []
    for k, fmt in zip(names, fmts, strict=True):
        if isinstance(columns[k], Labels):
            cols.append(columns[k] if fmt == "%s" else columns[k].values())
            continue
        a = np.asarray(columns[k])
        if fmt.endswith("d"):
            a = a.astype(np.int64)
        elif fmt == "%s":
            a = a.astype(object)
        else:
            a = a.astype(np.float64)
        cols.append(a)
    fast = all(f in ("%d", "%s") or _FIXED.fullmatch(f) for f in fmts)
    with atomic.atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write((",".join(names) + "\n").encode("utf-8"))
            for s0 in range(0, n, chunk):
                part = [c[s0:s0 + chunk] for c in cols]
                data = _format_rows(part, fmts) if fast else None
                if data is None:
                    flat = [v for tup in zip(*((c.values() if isinstance(c, Labels) else c)
                                               .tolist() for c in part), strict=True)
                            for v in tup]
                    data = ((row * len(part[0])) % tuple(flat)).encode("utf-8")
                f.write(data)
    return Path(path)


_FIXED = re.compile(r"%\.(\d)f")
_QUADS = np.array([[ord(ch) for ch in f"{i:04d}"] for i in range(10000)], np.uint8).T.copy()
_WORDS = np.array([list(b"nan"), list(b"inf")], np.uint8).T.copy()  # (3, 2)


def _format_rows(cols: list[np.ndarray], fmts: list[str]) -> bytes | None:
    """The CSV rows ``",".join(fmt % value) + "\n"`` of ``cols``, or None when a value is
    outside what is handled here (|value| * 10**N >= 1e15, a NUL in a string).

    Written by hand: numpy's ``savetxt`` formats row by row with ``%`` (slower) and no
    library offers printf-exact fixed-point formatting of arrays at C speed. The rows are a
    character matrix, one row of it per character position (contiguous), NUL where a cell is
    shorter than its column's width; transposed, and the NULs deleted by ``bytes.translate``.
    Digits come four at a time from a lookup table, using int64 arithmetic on the integers
    below 2**53 that the floats round to. Exactness: a float goes through ``rint(v * 10**N)``, equal to the
    correctly rounded decimal ``%.Nf`` prints unless ``v * 10**N`` lies within rounding error
    of a half-integer; those few cells are formatted by ``%`` and their digits taken from it.
    """
    n = len(cols[0])
    blocks = []
    for a, fmt in zip(cols, fmts, strict=True):
        if isinstance(a, Labels):
            b = _labels_block(a)
        elif fmt == "%s":
            b = _str_block(a)
        elif fmt == "%d":
            if len(a) and int(np.abs(a).max()) >= 2**53:
                return None
            b = _number_block(a < 0, np.abs(a).astype(np.float64), 0)
        else:
            b = _fixed_block(a, int(_FIXED.fullmatch(fmt).group(1)), fmt)
        if b is None:
            return None
        blocks.append(b)
    width = sum(len(b) for b in blocks) + len(blocks)
    C = np.empty((width, n), np.uint8)
    j = 0
    for b in blocks:
        C[j:j + len(b)] = b
        j += len(b)
        C[j] = ord(",")
        j += 1
    C[-1] = ord("\n")
    return np.ascontiguousarray(C.T).tobytes().translate(None, b"\x00")


def _str_block(a: np.ndarray) -> np.ndarray | None:
    uniq, inv = np.unique(a.astype(str), return_inverse=True)  # str() of each cell, as %s
    return _table_block(uniq.tolist(), inv.reshape(-1))


def _labels_block(a: Labels) -> np.ndarray | None:
    return _table_block(a.labels, a.codes)


def _table_block(labels, codes: np.ndarray) -> np.ndarray | None:
    """(w, n) characters of ``labels[codes]``, NUL-padded; None when a label holds a NUL."""
    enc = [u.encode("utf-8") for u in labels]
    if any(b"\x00" in e for e in enc):
        return None
    w = max([1] + [len(e) for e in enc])
    table = np.zeros((w, len(enc)), np.uint8)
    for j, e in enumerate(enc):
        table[:len(e), j] = np.frombuffer(e, np.uint8)
    return table[:, codes]


def _fixed_block(v: np.ndarray, nd: int, fmt: str) -> np.ndarray | None:
    finite = np.isfinite(v)
    x = np.where(finite, v, 0.0) * 10.0**nd
    if np.abs(x).max(initial=0.0) >= 1e15:
        return None
    q = np.abs(np.rint(x))
    # the exact v * 10**nd may lie on the other side of a half-integer than x: let % decide
    amb = np.abs(np.abs(x - np.floor(x)) - 0.5) <= np.abs(x) * 1e-14 + 1e-300
    for j in np.flatnonzero(amb & finite):
        q[j] = float(int((fmt % float(v[j])).lstrip("-").replace(".", "")))
    b = _number_block(np.signbit(v), q, nd)
    if not finite.all():  # nan / inf / -inf as % prints them, in the last 3 integer places
        bad = np.flatnonzero(~finite)
        vb = v[bad]
        nint = len(b) - 1 - (nd + 1 if nd else 0)
        b[:, bad] = 0
        b[0, bad] = np.where(np.isinf(vb) & (vb < 0), ord("-"), 0)
        b[nint - 2:nint + 1, bad] = _WORDS[:, np.isinf(vb).astype(np.int64)]
    return b


def _number_block(neg: np.ndarray, q: np.ndarray, nd: int) -> np.ndarray:
    """(w, n) uint8 characters of [-]digits[.decimals] for sign ``neg`` and the float64
    integers ``q`` = |value| * 10**nd (< 2**53), NUL in place of leading zeros."""
    n = len(q)
    qi = q.astype(np.int64)  # exact: q < 2**53
    ip = qi // 10**nd
    nint = max(3, len(str(int(ip.max(initial=0)))))  # >= 3: room for nan / inf
    b = np.empty((1 + nint + (1 + nd if nd else 0), n), np.uint8)
    b[0] = np.where(neg, ord("-"), 0)
    _digits_into(b[1:1 + nint], ip)
    # no leading zeros: integer position k (0 = units) is blank when 10**k > ip, k >= 1
    for k in range(1, nint):
        np.copyto(b[nint - k], 0, where=ip < 10**k)
    if nd:
        b[1 + nint] = ord(".")
        _digits_into(b[2 + nint:], qi - ip * 10**nd)
    return b


def _digits_into(out: np.ndarray, x: np.ndarray) -> None:
    """The k = len(out) decimal digits of the int64 ``x`` (0 <= x < 10**k), zero-padded, as
    characters into the rows of ``out``: four at a time from :data:`_QUADS`."""
    pos, rest = len(out), x
    while pos > 0:
        w = min(4, pos)
        if pos > 4:
            hi = rest // 10000
            quad = rest - hi * 10000
            rest = hi
        else:
            quad = rest
        np.take(_QUADS[4 - w:], quad, axis=1, out=out[pos - w:pos], mode="clip")
        pos -= w
