"""What a session's outputs were made from and with: the fingerprint and the recorded flags.

:func:`fingerprint` hashes the inputs' contents, the resolved configuration and the lunarviz
version; report.json carries it (and ``made_with``, the settings beyond the session's own), so
a rerun skips fresh outputs and every reader (:func:`output_config`) checks freshness against
the configuration the outputs were made with.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

from . import __version__
from .config import ReconstructConfig, config_from_dict, wheel_prior
from .errors import SessionError
from .output import REPORT, read_output
from .output import is_fresh as _output_fresh
from .session import Session

log = logging.getLogger(__name__)


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fingerprint(session: Session, cfg: ReconstructConfig) -> str:
    """sha256 of the inputs' contents, the parameters and the lunarviz version."""
    h = hashlib.sha256()
    for p in (session.left, session.right, session.calibration, session.root / "session.toml"):
        if p is not None and Path(p).is_file():
            h.update(Path(p).name.encode())
            h.update(_file_digest(Path(p)).encode())
    h.update(json.dumps(cfg.as_dict(), sort_keys=True).encode())
    h.update(__version__.encode())
    return h.hexdigest()


def resolve_config(session: Session, cfg: ReconstructConfig) -> ReconstructConfig:
    """``cfg`` with its session-relative paths resolved (``soil_model``, inside the session
    folder), as :func:`reconstruct` runs and fingerprints it: whoever checks freshness with
    :func:`fingerprint` resolves it the same way first."""
    if not cfg.soil_model:
        return cfg
    return dataclasses.replace(
        cfg, soil_model=str(session.inside(str(cfg.soil_model), "soil_model")))


def is_fresh(session: Session, fp: str) -> bool:
    """Every output exists and report.json carries the same fingerprint."""
    return _output_fresh(session, fp)


def session_config(session: Session, overrides: dict | None = None) -> ReconstructConfig:
    """Defaults < session.toml ``[reconstruct]`` (its ground model set for the session's
    wheel: :func:`lunarviz.config.wheel_prior`) < ``overrides`` (flat field names)."""
    cfg = wheel_prior(config_from_dict(session.config.get("reconstruct", {}),
                                       source=str(session.root / "session.toml")),
                      session.config, str(session.root / "session.toml"))
    if overrides:
        cfg = config_from_dict({k: v for k, v in overrides.items() if v is not None}, cfg,
                               source="command line")
    return cfg


def made_with(session: Session, cfg: ReconstructConfig) -> dict:
    """The settings ``cfg`` (resolved) has that the session's own configuration (defaults <
    session.toml, resolved) has not: the flags a reconstruction was made with (``{"method":
    "sparse"}`` for ``--method sparse``), top-level keys with their JSON values. report.json
    records it beside the fingerprint (``made_with``), so that :func:`output_config` can give
    every reader the configuration the outputs were made with."""
    own = resolve_config(session, session_config(session)).as_dict()
    return {k: v for k, v in cfg.as_dict().items() if own.get(k) != v}


def output_config(session: Session) -> ReconstructConfig:
    """The configuration the session's outputs were made with: the session's own (resolved)
    overlaid with report.json's ``made_with``; the session's own when there is no readable
    report or it records nothing. Readers check freshness with it (``fingerprint(session,
    output_config(session))``), so outputs made with flags are fresh for them, and whoever
    redoes a stale reconstruction for a reader (``lunarviz serve``, ``lunarviz batch``) redoes
    it with the settings it was made with. After a change to session.toml the recorded flags
    still apply, on top of the new file."""
    cfg = resolve_config(session, session_config(session))
    made = (read_output(session, cloud=False).report or {}).get("made_with")
    if isinstance(made, dict) and made:
        try:
            cfg = config_from_dict(made, cfg, source=f"{session.output / REPORT} (made_with)")
        except SessionError as e:  # a key this version no longer has: the session's own
            log.warning("%s", e)
    return cfg


# the flags of ``lunarviz reconstruct`` that set a configuration key
RECONSTRUCT_FLAGS = {"method": "--method", "weak": "--weak", "baseline_mm": "--baseline-mm",
                     "seed": "--seed"}


def made_with_text(made: dict) -> str:
    """``made_with`` as the command line that makes it: ``--method sparse --weak``; other keys
    (set through the Python API) as ``key=value``. "" for none."""
    parts = []
    for k, v in made.items():
        flag = RECONSTRUCT_FLAGS.get(k)
        if flag is None:
            parts.append(f"{k}={json.dumps(v)}")
        elif isinstance(v, bool):
            parts.append(flag if v else f"{k}=false")
        else:
            parts.append(f"{flag} {v}")
    return " ".join(parts)
