"""The README and docs/cli.md tell the truth about the code they describe."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lunarviz.cli import build_parser, command_parsers

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _commands() -> dict[str, argparse.ArgumentParser]:
    commands = command_parsers(build_parser())
    assert commands, "lunarviz has no subcommands"
    return commands


def _section(name: str) -> str:
    """The README's ``### `lunarviz NAME ...`` section, up to the next heading."""
    m = re.search(rf"^### `lunarviz {re.escape(name)}\b.*?(?=^##)", README, re.M | re.S)
    assert m, f"README has no section for `lunarviz {name}`"
    return m.group(0)


def test_cli_reference_is_current():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "cli_reference.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("name", list(_commands()))
def test_every_option_is_explained_in_its_readme_section(name):
    section = _section(name)
    options = {o for a in _commands()[name]._actions for o in a.option_strings
               if o.startswith("--") and o not in ("--help", "--version")}
    missing = sorted(o for o in options if not re.search(rf"{re.escape(o)}(?![\w-])", section))
    assert not missing, f"README section of `lunarviz {name}` does not mention {missing}"


def test_quick_start_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    command = "bash scripts/setup.sh --test && .venv/bin/python -m pytest -q"
    assert command in ci
    assert f"```sh\n{command}\n```" in README


def test_files_the_readme_names_exist():
    names = set(re.findall(r"`((?:bench|tests|scripts|lunarviz|assets|docs)/[\w./-]+)`", README))
    names |= set(re.findall(r"\]\(((?:docs|assets)/[\w./-]+)\)", README))
    assert len(names) > 10  # the pattern still finds the README's references
    outputs = ("bench/out/",)  # what the benchmarks write (git-ignored), not repository files
    missing = sorted(n for n in names if not n.startswith(outputs) and not (ROOT / n).exists())
    assert not missing, f"README names files that do not exist: {missing}"


FLAT = re.sub(r"\s+", " ", README)  # line breaks in the README do not matter


def test_flag_bits_in_readme_match_the_code():
    from lunarviz.soil import FLAG_NAMES

    for bit, name in FLAG_NAMES.items():
        assert f"{bit} `{name}`" in FLAT, f"README's flag list lacks {bit} `{name}`"


def test_csv_columns_in_readme_match_the_writers():
    from lunarviz.reconstruct import CSV_FORMATS
    from lunarviz.viewer.exports import SAMPLE_COLUMNS

    squeezed = re.sub(r"\s+", "", README)
    assert ",".join(CSV_FORMATS) in squeezed, "README's points.csv header differs from the writer"
    samples = re.sub(r"\s*\([^)]*\)", "", FLAT)  # drop the "(point or circle)" remark
    assert ", ".join(SAMPLE_COLUMNS) in samples.replace("`", ""), \
        "README's samples.csv columns differ from the writer"
