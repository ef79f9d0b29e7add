"""The README and docs/ tell the truth about the code they describe."""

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
COMMANDS = (ROOT / "docs" / "commands.md").read_text(encoding="utf-8")
FORMATS = (ROOT / "docs" / "formats.md").read_text(encoding="utf-8")
DOCS = {p.name: p.read_text(encoding="utf-8") for p in (ROOT / "docs").glob("*.md")}


def _commands() -> dict[str, argparse.ArgumentParser]:
    commands = command_parsers(build_parser())
    assert commands, "lunarviz has no subcommands"
    return commands


def _section(name: str) -> str:
    """docs/commands.md's ``## `lunarviz NAME ...`` section, up to the next heading."""
    m = re.search(rf"^## `lunarviz {re.escape(name)}\b.*?(?=^#|\Z)", COMMANDS, re.M | re.S)
    assert m, f"docs/commands.md has no section for `lunarviz {name}`"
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
    assert not missing, f"docs/commands.md's `lunarviz {name}` does not mention {missing}"


def test_quick_start_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    command = "bash scripts/setup.sh --test && .venv/bin/python -m pytest -q"
    assert command in ci
    assert f"```sh\n{command}\n```" in README


def test_files_the_readme_and_docs_name_exist():
    names = set()
    for text in (README, *DOCS.values()):
        names |= set(re.findall(r"`((?:bench|tests|scripts|lunarviz|assets|docs)/[\w./-]+)`", text))
    names |= set(re.findall(r"\]\(((?:docs|assets)/[\w./-]+)\)", README))
    for name, text in DOCS.items():  # links in docs/ are relative to docs/
        names |= {"docs/" + n for n in re.findall(r"\]\(([\w.-]+\.md)(?:#[\w-]*)?\)", text)}
    assert len(names) > 10  # the pattern still finds the references
    outputs = ("bench/out/",)  # what the benchmarks write (git-ignored), not repository files
    missing = sorted(n for n in names if not n.startswith(outputs) and not (ROOT / n).exists())
    assert not missing, f"README or docs/ name files that do not exist: {missing}"


def test_readme_is_short():
    assert len(README.splitlines()) <= 350, "README over 350 lines: move detail to docs/"


FLAT = re.sub(r"\s+", " ", FORMATS)  # line breaks in docs/formats.md do not matter


def test_flag_bits_in_readme_match_the_code():
    from lunarviz.soil import FLAG_NAMES

    for bit, name in FLAG_NAMES.items():
        assert f"{bit} `{name}`" in FLAT, f"docs/formats.md's flag list lacks {bit} `{name}`"


def test_csv_columns_in_readme_match_the_writers():
    from lunarviz.reconstruct import CSV_FORMATS
    from lunarviz.viewer.exports import SAMPLE_COLUMNS

    squeezed = re.sub(r"\s+", "", FORMATS)
    assert ",".join(CSV_FORMATS) in squeezed, "docs/formats.md's points.csv header differs"
    samples = re.sub(r"\s*\([^)]*\)", "", FLAT)  # drop the "(point or circle)" remark
    assert ", ".join(SAMPLE_COLUMNS) in samples.replace("`", ""), \
        "docs/formats.md's samples.csv columns differ from the writer"
