"""The tests read only files inside the repository (a user's clone has nothing beside it).

Issue 12: a fresh clone without the team's data folder beside it gave 8 failed, 1 error. These
checks keep it from coming back: no file under tests/ may point at that folder, and every data
set in tests/data carries its README, a licence text and checksums that match the files.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
DATA = TESTS / "data"
REPO = TESTS.parent

# Ways a test has reached outside the repository. The folder's name is spelt in two halves so
# that this file names it nowhere whole (it would match itself, and a search for it would too).
_B = "sha" + "red"
FORBIDDEN = [
    re.compile(r"\.\.[/\\]" + _B),  # a relative path to the folder beside the repo
    re.compile(r"[/\\]" + _B + r"[/\\]data"),  # .../<folder>/data/...
    re.compile(r"""["']""" + _B + r"[/\\]?" + r"""["']"""),  # Path(...) / "<folder>"
    re.compile(r"\b" + _B + "_data" + r"\b"),  # the old conftest fixture
    re.compile(r"\b" + _B.upper() + r"\b"),  # the old conftest constant
    re.compile(r"/" + r"work/"),  # an absolute path of the development machine
]


def _text_files():
    for p in sorted(TESTS.rglob("*")):
        if not p.is_file() or "__pycache__" in p.parts or ".pytest_cache" in p.parts:
            continue
        if p == Path(__file__).resolve():
            continue
        raw = p.read_bytes()
        if b"\0" in raw[:4096]:
            continue  # binary (images, npz)
        try:
            yield p, raw.decode("utf-8")
        except UnicodeDecodeError:
            continue


def test_nothing_under_tests_refers_to_the_folder_beside_the_repo():
    files = list(_text_files())
    assert len(files) > 30  # the scan sees the test sources and the data READMEs
    hits = []
    for path, text in files:
        for n, line in enumerate(text.splitlines(), 1):
            if any(rx.search(line) for rx in FORBIDDEN):
                hits.append(f"{path.relative_to(REPO)}:{n}: {line.strip()[:100]}")
    assert not hits, "tests must read only files inside the repository:\n" + "\n".join(hits)


def test_the_forbidden_patterns_catch_the_old_spellings():
    beside = _B
    old = [
        f'DATA = Path(__file__).parents[1].parent / "{beside}" / "data"',
        f"Data: ../{beside}/data/opencv_stereo_chessboard",
        f"def test_x({beside}_data):",
        f'{beside.upper()} = REPO.parent / "{beside}"',
    ]
    for line in old:
        assert any(rx.search(line) for rx in FORBIDDEN), line
    for fine in ("the shared state", "lunarviz's shared data folders `x/`", "tests/data/x"):
        assert not any(rx.search(fine) for rx in FORBIDDEN), fine


def _sets():
    return sorted(p for p in DATA.iterdir() if p.is_dir())


@pytest.mark.parametrize("folder", _sets(), ids=lambda p: p.name)
def test_each_data_set_has_readme_licence_and_matching_checksums(folder):
    assert (folder / "README.md").is_file()
    assert list(folder.glob("LICENSE*")), f"{folder.name}: no licence text"
    listed = {}
    for line in (folder / "SHA256SUMS").read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        listed[name.removeprefix("./").lstrip("*")] = digest
    for name, digest in listed.items():
        got = hashlib.sha256((folder / name).read_bytes()).hexdigest()
        assert got == digest, f"{folder.name}/{name}: checksum differs from SHA256SUMS"
    docs = {"README.md", "SHA256SUMS"} | {p.name for p in folder.glob("LICENSE*")}
    unlisted = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name not in docs
                      and p.name not in listed)
    assert not unlisted, f"{folder.name}: files missing from SHA256SUMS: {unlisted}"


def test_test_data_stays_small():
    total = sum(p.stat().st_size for p in DATA.rglob("*") if p.is_file())
    assert total < 25e6, f"tests/data holds {total / 1e6:.1f} MB (issue 12 allows 25 MB)"
