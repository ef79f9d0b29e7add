"""argparse types for numeric flags: a number outside its sensible range is a usage error.

A huge or tiny number (``--views 10**30``, ``--seed -1``, ``--square-mm 1e308``) used to run
for ever, reach numpy or OpenCV as a traceback, or be written into an output. Each flag's
type names its range, so the message is argparse's one line (``lunarviz demo: error:
argument --views: ...``) before any work.
"""

from __future__ import annotations

import argparse
import math

SEED_MAX = 2**32 - 1  # numpy's and OpenCV's seeds are 32-bit words


def seed(text: str) -> int:
    """A seed: an integer 0 to 2**32 - 1."""
    return integer(0, SEED_MAX)(text)


def integer(lo: int, hi: int):
    """An argparse type: an integer within [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{_short(text)}: expected {lo}-{hi}")
        return v

    parse.__name__ = "integer"  # argparse names the type in its own messages
    return parse


def number(lo: float, hi: float, unit: str = "", open_low: bool = False):
    """An argparse type: a finite number within [lo, hi] (or (lo, hi] with ``open_low``)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        ok = math.isfinite(v) and (lo < v if open_low else lo <= v) and v <= hi
        if not ok:
            low = f"above {lo:g}" if open_low else f"{lo:g}"
            raise argparse.ArgumentTypeError(
                f"{_short(text)}: expected {low} to {hi:g}{' ' + unit if unit else ''}")
        return v

    parse.__name__ = "number"
    return parse


def _short(text: str) -> str:
    """The number as typed, cut when it is long (10**30 written out)."""
    return text if len(text) <= 24 else f"{text[:12]}...({len(text)} characters)"
