"""The traverse folder: its stations (traverse.csv's rows, else the session folders under it)
and the runner's last word on each (``.lunarviz-batch.json``).

Read by the runner (:mod:`.runner`, which writes the status file) and the traverse table
(:mod:`.table`) alike; neither imports the other for it.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError, LunarvizError, SessionError, finite_number
from ..output import DEBUG_DIR, EXPORTS_DIR, OUTPUT_DIR
from . import STATUS_FILE, TRAVERSE_CSV

POSE_COLUMNS = ("x_m", "y_m", "heading_deg")
# folders never searched for sessions: lunarviz's own outputs and the demo's truth
SKIP_DIRS = (OUTPUT_DIR, "ground_truth", DEBUG_DIR, EXPORTS_DIR, "__pycache__")


@dataclass(frozen=True)
class Station:
    """One session of the traverse.

    Attributes:
        session: path of the session folder relative to TRAVERSE_DIR (POSIX form).
        station: 0-based order along the traverse (traverse.csv's rows, else sorted paths).
        x_m, y_m: position (m; NaN unknown), heading_deg (deg; NaN unknown).
        time: ISO-8601 time ("" unknown).
    """

    session: str
    station: int
    x_m: float = math.nan
    y_m: float = math.nan
    heading_deg: float = math.nan
    time: str = ""


# --------------------------------------------------------------------------- stations


def _is_session_dir(d: Path) -> bool:
    """left.* and right.* images, a session.toml, or two rover products whose labels say which
    is LEFT and which RIGHT (:func:`lunarviz.session.find_products`)."""
    from ..session import _find_image, find_products

    if ((_find_image(d, "left") is not None and _find_image(d, "right") is not None)
            or (d / "session.toml").is_file()):
        return True
    try:
        return bool(find_products(d))
    except SessionError:  # one product, three, or two the labels do not tell apart
        return False


def _walk_sessions(root: Path) -> list[str]:
    """Relative paths of every session folder under ``root`` (a session's own folders are not
    searched: sessions do not nest)."""
    found = []
    for dirpath, dirnames, _ in os.walk(root):
        d = Path(dirpath)
        if _is_session_dir(d):
            found.append(d.relative_to(root).as_posix())
            dirnames[:] = []
            continue
        dirnames[:] = sorted(n for n in dirnames if not n.startswith(".") and n not in SKIP_DIRS)
    return sorted(found)


def _number(text: str, where: str, column: str) -> float:
    if text is None or not text.strip():
        return math.nan
    return finite_number(text, f"{where}: {column}")


def _read_listing(root: Path) -> list[dict]:
    """traverse.csv's rows as {session, x_m, y_m, heading_deg, time} (NaN / "" when blank)."""
    path = root / TRAVERSE_CSV
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: unreadable (not UTF-8 text)") from None
    except OSError as e:
        raise InputError(f"{path}: unreadable ({e.strerror or e})") from None
    try:
        rows = list(csv.DictReader(text.splitlines()))
        header = csv.DictReader(text.splitlines()).fieldnames or []
    except csv.Error as e:
        raise InputError(f"{path}: unreadable CSV ({e})") from None
    header = [h.strip() for h in header if h is not None]
    if "session" not in header:
        raise InputError(f"{path}: no 'session' column (columns: session, optional x_m, y_m, "
                         f"heading_deg, time; found: {', '.join(header) or 'none'})")
    out, seen = [], {}
    for i, row in enumerate(rows, start=2):
        row = {(k or "").strip(): (v or "").strip() if isinstance(v, str) else ""
               for k, v in row.items()}
        where = f"{path} line {i}"
        rel = row.get("session", "")
        if not rel:
            raise InputError(f"{where}: empty session")
        # lexically (a session may be a symbolic link into an archive), not resolve()d
        p, top = Path(os.path.normpath(root / rel)), Path(os.path.normpath(root))
        if Path(rel).is_absolute() or not p.is_relative_to(top):
            raise InputError(f"{where}: session {rel!r} is not a folder inside {root}")
        rel = p.relative_to(top).as_posix()
        if rel in seen:
            raise InputError(f"{where}: session {rel!r} listed twice (first on line "
                             f"{seen[rel]})")
        seen[rel] = i
        rec = {"session": rel, "time": row.get("time", "")}
        for col in POSE_COLUMNS:
            rec[col] = _number(row.get(col, ""), where, col)
        out.append(rec)
    if not out:
        raise InputError(f"{path}: lists no session")
    return out


def _toml_pose(root: Path, rel: str) -> dict:
    """``[pose]`` of a session (empty when the session cannot be opened: its task says why)."""
    from ..session import open_session

    try:
        return open_session(root / rel).pose
    except LunarvizError:
        return {}


def find_sessions(traverse_dir: str | Path) -> list[Station]:
    """The stations of a traverse, in order: traverse.csv's rows, else every session folder under
    ``traverse_dir`` sorted by relative path; poses from traverse.csv (a blank cell: unknown),
    else from ``[pose]`` of each session.toml.

    Raises:
        SessionError: ``traverse_dir`` is not a folder or holds no session.
        InputError: traverse.csv is unreadable (not UTF-8, no session column, a non-number,
            a path outside ``traverse_dir``, a session listed twice, no row).
    """
    root = Path(traverse_dir)
    if not root.is_dir():
        raise SessionError(f"{root}: not a folder")
    if (root / TRAVERSE_CSV).exists():
        listing = _read_listing(root)
    else:
        listing = [{"session": rel} for rel in _walk_sessions(root)]
        if not listing:
            raise SessionError(f"{root}: no session folder under it (a folder with left.* and "
                               f"right.* images), and no {TRAVERSE_CSV} listing them")
    stations = []
    for i, row in enumerate(listing):
        pose = _toml_pose(root, row["session"])
        vals = {}
        for col in POSE_COLUMNS:
            v = row.get(col, math.nan)
            vals[col] = float(pose.get(col, math.nan)) if math.isnan(v) else v
        stations.append(Station(session=row["session"], station=i, time=row.get("time") or
                                str(pose.get("time", "")), **vals))
    return stations


# --------------------------------------------------------------------------- status file


def read_status(traverse_dir: str | Path) -> dict[str, dict]:
    """The runner's last word on every session ({} when there is none or it is unreadable:
    it is only a record, the outputs are the truth)."""
    path = Path(traverse_dir) / STATUS_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    sessions = data.get("sessions") if isinstance(data, dict) else None
    return sessions if isinstance(sessions, dict) else {}
