"""Every example of README.md and docs/commands.md runs: its exit code is 0 and it writes the
files its ``# writes`` line names (scripts/check_docs_examples.py; issue 22's target: the docs
and the tool cannot drift apart). Tiny scales (``--scale 0.1``) and the test session's
reconstructed bundled demo (conftest.reconstructed_demo) keep it near a minute."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _checker():
    spec = importlib.util.spec_from_file_location(
        "check_docs_examples", ROOT / "scripts" / "check_docs_examples.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_examples_are_found_for_every_command():
    chk = _checker()
    exs = chk.examples()
    from lunarviz.cli import build_parser, command_parsers

    assert set(command_parsers(build_parser())) <= {ex.command for ex in exs}
    hard = next(ex for ex in exs if ex.command == "hardness")
    assert hard.argv == ["hardness", "5.8237", "--neighbours", "5.3052"]  # README's first look
    assert any(ex.argv == ["serve"] for ex in exs)  # the quick start's, after 'setup.sh &&'
    assert all(ex.writes for ex in exs if ex.command in ("fit-soil", "calibrate", "profile"))


def test_every_documented_example_runs(reconstructed_demo, tmp_path):
    chk = _checker()
    session, _ = reconstructed_demo
    env = chk.prepare(tmp_path / "work", session)
    lines: list[str] = []
    failures = chk.run(chk.examples(), tmp_path / "work", env, log=lines.append)
    print("\n" + "\n".join(lines))  # each example's seconds (pytest -s)
    assert not failures, "\n".join(failures) + "\n\n" + "\n".join(lines)
