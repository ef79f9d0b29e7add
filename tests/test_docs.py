"""The README and docs/ tell the truth about the code they describe."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lunarviz.cli import build_parser, command_parsers

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
COMMANDS = (ROOT / "docs" / "commands.md").read_text(encoding="utf-8")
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


# --------------------------------------------------------------------- the design document

DESIGN = ROOT / "docs" / "design.md"
# the name of the design notes a clone never had (spelt in two halves so that this file does
# not match its own search)
_OLD_NOTES = re.compile(r"\b" + "DESIGN" + r"\.md\b")
_SKIP_DIRS = {".git", ".venv", "__pycache__", ".pytest_cache", "node_modules", "out"}


def _slug(heading: str) -> str:
    """The anchor GitHub gives a markdown heading: lower case, punctuation dropped, spaces to
    hyphens."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def _headings(text: str) -> list[str]:
    """The markdown headings of ``text`` (lines opening with #, outside fenced code)."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"#{1,6} (.+)", line)):
            out.append(m.group(1).strip())
    return out


def _repository_text_files():
    """Every text file of the working tree (the package, tests, bench, scripts, docs, CI),
    without git's folder, the virtual environment, caches and benchmark outputs."""
    for top, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in _SKIP_DIRS and not d.endswith(".egg-info")]
        for name in files:
            p = Path(top) / name
            if p.is_symlink() or p.stat().st_size > 2_000_000:
                continue
            raw = p.read_bytes()
            if b"\0" in raw[:4096]:
                continue  # binary
            try:
                yield p, raw.decode("utf-8")
            except UnicodeDecodeError:
                continue


def test_design_document_links_resolve():
    text = DESIGN.read_text(encoding="utf-8")
    anchors = {_slug(h) for h in _headings(text)}
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert len(links) > 10 and len(anchors) > 20  # the patterns still find them
    bad = []
    for link in links:
        if re.match(r"[a-z]+://", link):
            continue
        path, _, frag = link.partition("#")
        target = (DESIGN.parent / path).resolve() if path else DESIGN
        if not target.is_relative_to(ROOT) or not target.exists():
            bad.append(f"{link}: no such file in the repository")
        elif frag and target.suffix == ".md" and frag not in {
                _slug(h) for h in _headings(target.read_text(encoding="utf-8"))}:
            bad.append(f"{link}: no such heading")
    assert not bad, "docs/design.md has broken links:\n" + "\n".join(bad)


def test_citations_of_the_design_document_name_its_sections():
    """A comment citing a section of docs/design.md by its quoted heading names a heading
    the document has."""
    headings = set(_headings(DESIGN.read_text(encoding="utf-8")))
    cited, bad = 0, []
    for path, text in _repository_text_files():
        # the quoted heading may follow on the next line, after a comment's '#'
        for m in re.finditer(r'docs/design\.md[,:]?\s*(?:#\s*)?"([^"]+)"', text):
            cited += 1
            if re.sub(r"\s+", " ", m.group(1)) not in headings:
                n = text.count("\n", 0, m.start()) + 1
                bad.append(f"{path.relative_to(ROOT)}:{n}: {m.group(1)!r}")
    assert cited >= 5  # session.py, soil/model.py, dense.py, paper.toml, ... at least
    assert not bad, "cited sections docs/design.md does not have:\n" + "\n".join(bad)


def test_nothing_points_outside_the_repository():
    """No file cites the design notes a clone does not have, or a path beside the repository
    (the patterns of tests/test_self_contained.py, over the whole tree, not only tests/)."""
    from test_self_contained import FORBIDDEN

    files = list(_repository_text_files())
    assert len(files) > 150
    hits = []
    for path, text in files:
        if path == Path(__file__).resolve() or path.name == "test_self_contained.py":
            continue  # they spell the patterns (in halves)
        for n, line in enumerate(text.splitlines(), 1):
            if _OLD_NOTES.search(line) or any(rx.search(line) for rx in FORBIDDEN):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not hits, "files pointing outside the repository:\n" + "\n".join(hits)


def _section_text(text: str, heading: str) -> str:
    m = re.search(rf"^#+ {re.escape(heading)}\n(.*?)(?=^#+ |\Z)", text, re.M | re.S)
    assert m, f"docs/design.md has no section {heading!r}"
    return m.group(1)


def test_design_document_contracts_match_the_code():
    """The column and key lists of docs/design.md's contracts are the writers' and readers'."""
    from lunarviz.calibration.rig import OPTIONAL_KEYS, REQUIRED_KEYS
    from lunarviz.cloud_io import CLOUD_FIELDS
    from lunarviz.ground.plane import Plane
    from lunarviz.ground.profiles import SECTION_COLUMNS
    from lunarviz.reconstruct import CSV_FORMATS
    from lunarviz.session import CALIBRATION_NAMES, IMAGE_SUFFIXES, POSE_KEYS, TABLES
    from lunarviz.soil import FLAG_NAMES
    from lunarviz.viewer.exports import SAMPLE_COLUMNS

    text = DESIGN.read_text(encoding="utf-8")

    def named(section: str, names, why: str) -> None:
        """Each of ``names`` in the section, in backticks (or as it is, when it has some)."""
        body = re.sub(r"\s+", " ", _section_text(text, section))
        missing = [n for n in names if (n if "`" in n else f"`{n}`") not in body]
        assert not missing, f"docs/design.md, {section!r}: {why} lacks {missing}"

    cloud = _section_text(text, "cloud.ply")
    cells = re.findall(r"^\| (`[^|]+?) \|", cloud, re.M)  # the table's first column
    listed = [n for cell in cells for n in re.findall(r"`([^`]+)`", cell)]
    assert listed == [n for n, _ in CLOUD_FIELDS], "cloud.ply properties differ from the layout"
    assert ",".join(CSV_FORMATS) in _section_text(text, "points.csv"), "points.csv header"
    named("profiles.csv", SECTION_COLUMNS, "the profiles.csv columns")
    named("debug/ and exports/", SAMPLE_COLUMNS, "samples.csv")
    samples = _section_text(text, "debug/ and exports/").split("`samples.csv`", 1)[1]
    listed = re.findall(r"`([^`]+)`", samples)
    assert any(listed[i:i + len(SAMPLE_COLUMNS)] == list(SAMPLE_COLUMNS)
               for i in range(len(listed))), "samples.csv columns not in the writer's order"
    named("Calibration file", REQUIRED_KEYS + OPTIONAL_KEYS, "the calibration keys")
    plane = Plane(normal=np.array([0.0, 0.0, -1.0]), offset_mm=1.0, inliers=np.ones(3, bool),
                  rms_mm=0.1, n_inliers=3, threshold_mm=1.0)
    named("ground.json", ["metric", *plane.as_dict()], "ground.json's keys")
    named("cloud.ply", [f"{bit} `{name}`" for bit, name in FLAG_NAMES.items()], "the flags")
    session = _section_text(text, "Session folder")
    named("Session folder", [f"`[{t}]`" for t in TABLES] + list(POSE_KEYS), "session.toml")
    assert all(s in session for s in IMAGE_SUFFIXES + CALIBRATION_NAMES), "session file names"


def test_one_document_owns_each_contract():
    """The file formats and the soil model are spelled out once, in docs/design.md: the
    points.csv header, the flag list and the judgment table appear in no other document."""
    from lunarviz.reconstruct import CSV_FORMATS
    from lunarviz.soil import FLAG_NAMES

    needles = {"the points.csv header": ",".join(CSV_FORMATS),
               "the flag list": f"{max(FLAG_NAMES)}`{FLAG_NAMES[max(FLAG_NAMES)]}`",
               "the judgment table": "|8<=h<=9.5|overlap"}
    for name, body in {"README.md": README, **DOCS}.items():
        squeezed = re.sub(r"\s+", "", body)  # line breaks and spacing do not matter
        for what, needle in needles.items():
            owner = name == "design.md"
            assert (needle in squeezed) == owner, (
                f"{name} {'lacks' if owner else 'repeats'} {what}: docs/design.md owns it")
