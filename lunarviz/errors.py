"""The exception hierarchy. Messages name the file, value or shape and what was expected.

The CLI turns any :class:`LunarvizError` into one line on stderr and exit code 2.
"""

from __future__ import annotations

import math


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
