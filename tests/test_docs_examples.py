"""Every example of README.md and docs/commands.md runs: its exit code is 0 and it writes the
files its ``# writes`` line names (scripts/check_docs_examples.py; issue 22's target: the docs
and the tool cannot drift apart). Tiny scales (``--scale 0.1``) and the test session's
reconstructed bundled demo (conftest.reconstructed_demo) keep it near a minute.

The examples on the demo traverse (:func:`part` ``"traverse"``: ``demo-traverse`` and its
``batch``, a third of the time) run in tests/test_docs_examples_traverse.py, a file of its own
so that xdist (``--dist loadfile``) can run them beside the others; this file runs the rest."""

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


#: The folder the demo traverse examples make and read (docs/commands.md).
TRAVERSE = "trav"


def part(ex) -> str:
    """``"traverse"`` for an example on the demo traverse (the first argument after its
    command is the traverse's folder), ``"rest"`` for the others: each part runs in a
    working folder of its own."""
    args = [a for a in ex.argv[1:] if not a.startswith("-")]
    return "traverse" if args[:1] == [TRAVERSE] else "rest"


def run_part(name: str, reconstructed_demo, tmp_path) -> None:
    """Run the examples of part ``name`` in document order (the module docstring's check)."""
    chk = _checker()
    session, _ = reconstructed_demo
    env = chk.prepare(tmp_path / "work", session)
    exs = [ex for ex in chk.examples() if part(ex) == name]
    assert exs, f"no documented example in part {name!r}"
    lines: list[str] = []
    # every command's example: test_examples_are_found_for_every_command, on all the parts
    failures = chk.run(exs, tmp_path / "work", env, log=lines.append, every_command=False)
    print("\n" + "\n".join(lines))  # each example's seconds (pytest -s)
    assert not failures, "\n".join(failures) + "\n\n" + "\n".join(lines)


def test_examples_are_found_for_every_command():
    chk = _checker()
    exs = chk.examples()
    from lunarviz.cli import build_parser, command_parsers

    assert set(command_parsers(build_parser())) <= {ex.command for ex in exs}
    hard = next(ex for ex in exs if ex.command == "hardness")
    assert hard.argv == ["hardness", "5.8237", "--neighbours", "5.3052"]  # README's first look
    assert any(ex.argv == ["serve"] for ex in exs)  # the quick start's, after 'setup.sh &&'
    assert all(ex.writes for ex in exs if ex.command in ("fit-soil", "calibrate", "profile"))
    # the two parts: the traverse's examples (both of its commands), and all the others
    trav = [ex.command for ex in exs if part(ex) == "traverse"]
    assert set(trav) == {"demo-traverse", "batch"}
    assert {"demo-traverse", "batch"}.isdisjoint(ex.command for ex in exs if part(ex) == "rest")


def test_every_documented_example_runs(reconstructed_demo, tmp_path):
    """The examples of part "rest" (tests/test_docs_examples_traverse.py runs the others)."""
    run_part("rest", reconstructed_demo, tmp_path)
