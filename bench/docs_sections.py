"""The benchmarks' sections of docs/measured.md: how a bench script writes its figures.

A section is the text between two markers on lines of their own::

    <!-- bench:bench_rutfind -->
    ...
    <!-- /bench:bench_rutfind -->

named by the script (``bench/bench_rutfind.py``), optionally with a label after a slash for a
script that owns several sections (``bench_pipeline_peer/horizon``: one per session it is run
on). Headings and prose that carry no figures stay outside the markers, written by hand.

A bench script runs its ``main`` through :func:`run_bench`, which adds ``--write-docs
[LABEL]``: what ``main`` prints is shown as always and, when ``main`` returns 0, becomes the
section's new text (under a line naming the date, the machine, its load, the commit and the
command). :func:`replace_section` swaps one section and keeps every other byte of the file;
the file is replaced atomically. Hand-written code: no library edits marked regions.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MEASURED = REPO / "docs" / "measured.md"

_NAME = r"[A-Za-z_][\w]*(?:/[\w.-]+)?"
#: one marked section: group 1 the name, group 2 the text between the marker lines
SECTION = re.compile(rf"^<!-- bench:({_NAME}) -->\n(.*?)^<!-- /bench:\1 -->$", re.M | re.S)
_OPEN = re.compile(rf"^<!-- bench:({_NAME}) -->$", re.M)
_CLOSE = re.compile(rf"^<!-- /bench:({_NAME}) -->$", re.M)


def script_of(name: str) -> str:
    """The bench script a section name belongs to: ``bench_x/label`` -> ``bench_x``."""
    return name.split("/", 1)[0]


def sections(text: str) -> dict[str, str]:
    """Every marked section of ``text``: {name: the text between its marker lines}.

    Raises:
        ValueError: a marker without its partner, or a name marked twice.
    """
    found: dict[str, str] = {}
    for m in SECTION.finditer(text):
        if m.group(1) in found:
            raise ValueError(f"section {m.group(1)!r} is marked twice")
        found[m.group(1)] = m.group(2)
    opened = [m.group(1) for m in _OPEN.finditer(text)]
    closed = [m.group(1) for m in _CLOSE.finditer(text)]
    if sorted(opened) != sorted(found) or sorted(closed) != sorted(found):
        odd = sorted(set(opened) ^ set(closed) | set(opened) - set(found))
        raise ValueError(f"markers without their partner: {odd}")
    return found


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with section ``name``'s content replaced by ``body`` (a final newline is added
    when missing); every byte outside that section is kept. A section the text does not have
    is appended at the end, under a heading naming its script.

    Raises:
        ValueError: ``name`` is not a section name, ``body`` holds a marker, or ``text``'s
            markers do not pair up.
    """
    if not re.fullmatch(_NAME, name):
        raise ValueError(f"{name!r} is not a section name (script[/label])")
    if _OPEN.search(body) or _CLOSE.search(body):
        raise ValueError(f"the new text of section {name!r} holds a section marker")
    if body and not body.endswith("\n"):
        body += "\n"
    have = sections(text)
    if name not in have:
        sep = "" if not text or text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        return (f"{text}{sep}## `bench/{script_of(name)}.py`"
                f"{' (' + name.split('/', 1)[1] + ')' if '/' in name else ''}\n\n"
                f"<!-- bench:{name} -->\n{body}<!-- /bench:{name} -->\n")
    m = next(m for m in SECTION.finditer(text) if m.group(1) == name)
    return text[:m.start(2)] + body + text[m.end(2):]


def write_section(name: str, body: str, path: Path = MEASURED) -> None:
    """Replace section ``name`` of the markdown file ``path`` (read and written as bytes of
    UTF-8, line endings untouched) atomically: a reader sees the old file or the new one."""
    from lunarviz import atomic  # the repository's atomic writer

    text = path.read_bytes().decode("utf-8")
    atomic.write_bytes(path, replace_section(text, name, body).encode("utf-8"))


def header(command: list[str]) -> str:
    """One line: when, on what machine, at which commit, by which command."""
    from bench.run import machine

    m = machine()
    code = ""
    if m.get("git", {}).get("head"):
        code = f", commit {m['git']['head']}"
        if m["git"]["modified"]:
            code += " + uncommitted changes"
    load = m["load_average"][0]
    return (f"Measured {m['date_utc']} on {m.get('cpu', m['platform'])}, {m.get('cores')} cores "
            f"(load {load} at the start){code}: `{shlex.join(command)}`")


class _Tee(io.TextIOBase):
    """Writes to the real stream and keeps a copy."""

    def __init__(self, stream):
        self.stream, self.copy = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.copy.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


def run_bench(main: Callable[[], int | None], script: str | Path, argv: list[str] | None = None,
              markdown: bool = False, path: Path = MEASURED) -> int:
    """Run a bench script's ``main`` with ``--write-docs [LABEL]`` understood.

    ``main`` takes no argument and parses ``sys.argv`` (set here to the script and the
    arguments left). With ``--write-docs``, what it printed becomes the section
    ``<script>[/LABEL]`` of ``path`` (``--docs-file``) when it returns 0 (or None): a fenced
    block, or as it is when ``markdown`` (the script prints markdown tables). A bench that
    fails writes nothing.
    """
    name = Path(script).stem
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--write-docs", nargs="?", const="", default=None, metavar="LABEL")
    ap.add_argument("--docs-file", type=Path, default=path)
    ours, rest = ap.parse_known_args(argv)
    path = ours.docs_file
    if "-h" in rest or "--help" in rest:
        try:
            sys.argv = [str(script), *rest]
            return main() or 0
        finally:
            print(f"\n  --write-docs [LABEL]  also write what this prints into its section of "
                  f"docs/measured.md ({name}[/LABEL])\n  --docs-file PATH      "
                  f"that file instead of docs/measured.md")
    section = name if not ours.write_docs else f"{name}/{ours.write_docs}"
    command = [".venv/bin/python", f"bench/{name}.py", *rest]
    top = header(command) if ours.write_docs is not None else ""
    sys.argv = [str(script), *rest]
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        code = main()
    code = 0 if code is None else code
    if ours.write_docs is not None and code == 0:
        out = tee.copy.getvalue().strip("\n")
        body = out if markdown else f"```text\n{out}\n```"
        write_section(section, f"{top}\n\n{body}\n", path)
        print(f"wrote section {section} of {path}", file=sys.stderr)
    return code
