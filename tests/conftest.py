"""Shared fixtures. ``shared/`` (real data nobody on the team made) lies beside the repo."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
DATA = SHARED / "data"

os.environ.setdefault("LUNARVIZ_PROGRESS", "0")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real data sets (each with a README saying what truth it carries)."""
    if not DATA.is_dir():
        pytest.fail(f"{DATA} is missing: shared/ must lie beside the repository")
    return DATA


@pytest.fixture
def run_cli(capsys):
    """Run ``lunarviz ARGS`` in-process; return (exit code, stdout, stderr)."""
    from lunarviz.cli import main

    def run(*args: str) -> tuple[int, str, str]:
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:  # argparse's --help/--version/usage errors
            code = e.code if isinstance(e.code, int) else 1
        out = capsys.readouterr()
        return code, out.out, out.err

    return run
