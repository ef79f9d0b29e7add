"""Progress bars on stderr (tqdm), quiet when stderr is not a terminal unless forced."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def _enabled() -> bool:
    env = os.environ.get("LUNARVIZ_PROGRESS")
    if env is not None:
        return env not in ("0", "", "false", "no")
    return sys.stderr.isatty()


def progress(iterable: Iterable[T], desc: str, total: int | None = None, unit: str = "it"):
    """Wrap ``iterable`` in a progress bar labelled ``desc``.

    Set ``LUNARVIZ_PROGRESS=1`` to force bars in a non-terminal, ``=0`` to silence them.
    """
    return tqdm(
        iterable,
        desc=desc,
        total=total,
        unit=unit,
        file=sys.stderr,
        disable=not _enabled(),
        dynamic_ncols=True,
        leave=False,
    )


def bar(total: int, desc: str, unit: str = "it") -> tqdm:
    """A manual progress bar (call ``.update(n)``; use as a context manager)."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=not _enabled(),
        dynamic_ncols=True,
        leave=False,
    )
