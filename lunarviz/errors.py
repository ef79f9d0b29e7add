"""The exception hierarchy. Messages name the file, value or shape and what was expected.

The CLI turns any :class:`LunarvizError` into one line on stderr and exit code 2.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable


class LunarvizError(Exception):
    """Base class of every error lunarviz raises on purpose (bad input, not a bug)."""


class InputError(LunarvizError):
    """A command-line value or argument is invalid (NaN depth, unknown state, ...)."""


class SoilModelError(LunarvizError):
    """A soil-model file is missing, malformed or inconsistent."""


class ReadingsError(LunarvizError):
    """A penetrometer-readings CSV is unreadable or lacks a column."""


class CalibrationError(LunarvizError):
    """A calibration file or a set of calibration images cannot be used."""


class SessionError(LunarvizError):
    """A session folder or one of its files cannot be used."""


class GeometryError(LunarvizError):
    """A geometric fit is impossible (too few points, degenerate configuration)."""


class OutputError(LunarvizError):
    """An output file cannot be written (its folder is a file, no permission, disk full)."""


class ClusterError(LunarvizError):
    """The local Dask cluster of ``lunarviz batch`` could not start."""


def finite_number(text: str, what: str) -> float:
    """``float(text)``, or an :class:`InputError` naming ``what`` and the text when it is not
    a number or not finite (NaN, inf)."""
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{what} {text!r} is not a finite number")
    return v


def nearest(name: str, known: Iterable[str]) -> str:
    """The known name closest to a misspelt ``name`` (``difflib.get_close_matches``, case
    ignored), or ``""`` when none is close."""
    known = list(known)
    lower = {k.lower(): k for k in known}
    hit = difflib.get_close_matches(str(name).lower(), list(lower), n=1)
    return lower[hit[0]] if hit else ""


def did_you_mean(name: str, known: Iterable[str], form: str = "{!r}") -> str:
    """``" (did you mean 'x'?)"`` for the nearest known name, else ``" (known: 'a', 'b')"``;
    ``form`` formats each name (``"[{}]"`` for tables). Append it to an "unknown ..." message."""
    known = sorted(known)
    near = nearest(name, known)
    if near:
        return f" (did you mean {form.format(near)}?)"
    return f" (known: {', '.join(form.format(k) for k in known)})"
