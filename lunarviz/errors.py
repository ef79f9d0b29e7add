"""The exception hierarchy. Messages name the file, value or shape and what was expected.

The CLI turns any :class:`LunarvizError` into one line on stderr and exit code 2.
"""

from __future__ import annotations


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
