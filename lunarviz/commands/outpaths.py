"""Output paths a user names on the command line: a missing folder is an error, not made.

``lunarviz export-cloud S -o /nonexistdir/x.ply`` used to create ``/nonexistdir/`` at the
file-system root (the atomic writer makes its target's folder). Every command that writes a
path the user gave checks it here first, before any work: a file's folder must exist, and so
must the parent of a folder the command creates (``lunarviz demo OUT_DIR``, like ``mkdir``).
``--parents`` (:func:`add_parents_option`) asks for the missing folders to be made, as
``mkdir --parents`` does; the writers then make them when they write. Paths the tool chooses
itself (a session's ``output/exports/``) are not checked: those folders are the tool's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import OutputError

PARENTS_HELP = ("make the missing folders of the output path (default: a missing folder is an "
                "error)")


def add_parents_option(p: argparse.ArgumentParser) -> None:
    """Add ``--parents`` to a command that writes a path the user names."""
    p.add_argument("--parents", action="store_true", help=PARENTS_HELP)


def output_file(path: str | Path, parents: bool, option: str) -> Path:
    """Check the folder the output file ``path`` goes into.

    Args:
        path: the file the user named.
        parents: the user passed ``--parents``: missing folders will be made.
        option: how the user gave it (``-o``, ``--png``), for the message.

    Returns:
        ``path`` as a Path.

    Raises:
        OutputError: the folder is missing (without ``parents``) or a file is in its way.
    """
    path = Path(path)
    _folder_ready(path.parent, parents, f"{option} {path}")
    return path


def output_folder(path: str | Path, parents: bool, what: str) -> Path:
    """Check a folder the command creates (or writes into): its parent must exist.

    Args:
        path: the folder the user named (it may exist).
        parents: the user passed ``--parents``: missing parents will be made.
        what: how the user gave it (the metavar, ``OUT_DIR``, or an option, ``--report``).

    Returns:
        ``path`` as a Path.
    """
    path = Path(path)
    if path.is_dir():
        return path
    if path.exists():
        raise OutputError(f"{what} {path}: exists and is not a folder")
    _folder_ready(path.parent, parents, f"{what} {path}")
    return path


def _folder_ready(folder: Path, parents: bool, named: str) -> None:
    folder = folder if str(folder) else Path(".")
    if folder.is_dir():
        return
    existing = next((a for a in folder.parents if a.exists()), None) if not folder.exists() \
        else folder
    if existing is not None and not existing.is_dir():
        raise OutputError(f"{named}: {existing} is a file, not a folder")
    if not parents:
        raise OutputError(f"{named}: folder {folder} does not exist (make it, or pass "
                          "--parents to have it made)")
