"""The user's data folder, and in it a writable copy of the bundled demo session.

The demo session ships as package data (``lunarviz/data/demo``; in a checkout that is a link to
``assets/demo``), read through :mod:`importlib.resources`, so an installed wheel has it. Package
data may be read-only and must not collect results, so ``lunarviz serve`` opens a copy in the
user's data folder (its ``output/`` and exports go there; issue 12). Sessions in a read-only
folder get their ``output/`` there too (:func:`session_output`).

The folder: ``$LUNARVIZ_DATA_DIR`` if set, else ``$XDG_DATA_HOME/lunarviz``
(``~/.local/share/lunarviz``); ``~/Library/Application Support/lunarviz`` on macOS,
``%LOCALAPPDATA%\\lunarviz`` on Windows.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from . import atomic
from .errors import SessionError

log = logging.getLogger(__name__)

ENV = "LUNARVIZ_DATA_DIR"
MANIFEST = ".bundled.json"  # in the copy: the files copied from the package, with digests
SKIP = {"output", "__pycache__", ".gitignore"}  # never copied out of the bundled session


def data_dir() -> Path:
    """The user's lunarviz data folder (not created here)."""
    env = os.environ.get(ENV)
    if env:
        return Path(env).expanduser()
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Application Support"
    else:
        base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "lunarviz"


def bundled_demo_source() -> Traversable:
    """The shipped demo session (read-only package data). Falls back to the source tree's
    ``assets/demo`` where the package link is not a folder (a checkout without symlinks)."""
    res = resources.files("lunarviz") / "data" / "demo"
    if res.is_dir():
        return res
    return Path(__file__).resolve().parents[1] / "assets" / "demo"


def _files(root: Traversable, prefix: str = ""):
    """(relative name, Traversable) of every file of the bundled session, outputs skipped."""
    for entry in sorted(root.iterdir(), key=lambda e: e.name):
        if entry.name in SKIP:
            continue
        name = f"{prefix}{entry.name}"
        if entry.is_dir():
            yield from _files(entry, name + "/")
        elif entry.is_file():
            yield name, entry


def demo_session() -> Path:
    """A writable copy of the bundled demo session, made or brought up to date: a shipped file
    that is missing or differs is (re)written atomically, one shipped before but not any more is
    removed (the manifest says which), ``output/`` and files the user added are kept."""
    src = bundled_demo_source()
    if not src.is_dir():
        raise SessionError(f"{src}: the bundled demo session is missing (make one with "
                           "'lunarviz demo OUT_DIR' and serve OUT_DIR)")
    dst = data_dir() / "demo"
    old = {}
    if (dst / MANIFEST).is_file():
        try:
            old = json.loads((dst / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = {}
    new = {}
    for name, entry in _files(src):
        data = entry.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        new[name] = digest
        target = dst / name
        if not target.is_file() or target.read_bytes() != data:  # missing, changed or damaged
            atomic.write_bytes(target, data)  # makes the folders; OutputError names the file
    for name in set(old) - set(new):  # shipped before, not any more
        (dst / name).unlink(missing_ok=True)
    if new != old:
        atomic.write_text(dst / MANIFEST, json.dumps(new, indent=1, sort_keys=True))
        log.info("bundled demo copied to %s", dst)
    return dst


def session_output(root: Path) -> Path:
    """Where a read-only session folder's outputs go: ``sessions/<name>-<hash>/output`` in the
    data folder (the hash of the folder's absolute path keeps two ``demo`` folders apart)."""
    root = Path(root).resolve()
    tag = hashlib.sha256(str(root).encode()).hexdigest()[:10]
    return data_dir() / "sessions" / f"{root.name or 'session'}-{tag}" / "output"
