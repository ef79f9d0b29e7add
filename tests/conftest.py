"""Shared fixtures. Every file a test reads lies inside the repository: real data sets (each with
its README, licence and SHA256SUMS) are in ``tests/data/``; nothing here looks outside the repo."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = REPO / "tests" / "data"

os.environ.setdefault("LUNARVIZ_PROGRESS", "0")


@pytest.fixture(scope="session", autouse=True)
def _user_data_dir(tmp_path_factory):
    """The user's data folder (the demo's writable copy, outputs of read-only sessions) is a
    temporary one: the tests never write into the real one (lunarviz.userdata)."""
    old = os.environ.get("LUNARVIZ_DATA_DIR")
    os.environ["LUNARVIZ_DATA_DIR"] = str(tmp_path_factory.mktemp("user_data"))
    yield Path(os.environ["LUNARVIZ_DATA_DIR"])
    if old is None:
        os.environ.pop("LUNARVIZ_DATA_DIR", None)
    else:
        os.environ["LUNARVIZ_DATA_DIR"] = old


@pytest.fixture(scope="session")
def test_data() -> Path:
    """``tests/data``: the real data sets the tests use (each with a README saying what truth it
    carries, where it came from and what was changed)."""
    return TEST_DATA


@pytest.fixture(scope="session")
def reconstructed_demo(tmp_path_factory):
    """The bundled demo, copied with its output/ dropped and opened by the viewer's loader
    (``open_any`` reconstructs it): (session folder, ViewerData), once per test session.
    tests/test_viewer_browser.py shows it in the browser, tests/test_viewer_load.py serves a
    copy of it (a demo reconstruction costs ~15 s on 2 cores; each file made its own). Copy the
    folder before writing into it."""
    from lunarviz.scenes.demo import bundled_demo_path
    from lunarviz.viewer.data import open_any

    session = tmp_path_factory.mktemp("reconstructed_demo") / "demo"
    shutil.copytree(bundled_demo_path(), session, ignore=shutil.ignore_patterns("output"))
    assert not (session / "output").exists()
    data = open_any(session)  # reconstructs: output/ is missing
    return session, data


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
