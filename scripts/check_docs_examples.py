"""Run every example the docs give and check its exit code and the files it says it writes.

    .venv/bin/python scripts/check_docs_examples.py [--keep DIR]

The examples are the ``lunarviz ...`` lines of the ``sh`` blocks of README.md and
docs/commands.md (README's ``.venv/bin/lunarviz`` and ``bash scripts/setup.sh && ...`` forms
included); a ``# writes FILE ...`` comment after a command names files it must write
(non-empty).
They run in document order, each once (a command repeated in another section is not run
again), as ``python -m lunarviz`` in one working folder prepared as docs/commands.md says:
``demo/`` the bundled demo session with its outputs, ``boards/`` OpenCV's chessboard pairs
(tests/data/opencv_stereo_chessboard), ``readings.csv`` readings of every state made from
the paper's polynomials; the user's data folder (``LUNARVIZ_DATA_DIR``) is a folder of its own
whose demo copy has the same outputs, so ``lunarviz serve`` (no argument) opens it at once.
``lunarviz serve`` examples get ``--port 0``; the check waits for the URL it prints, fetches
the page (HTTP 200) and stops the server. Every command of ``lunarviz --help`` must have an
example.

tests/test_docs_examples.py runs it with the test session's reconstructed demo (about a minute
on 2 cores); run alone, the script reconstructs a copy of the bundled demo first.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", ROOT / "docs" / "commands.md")
BOARDS = ROOT / "tests" / "data" / "opencv_stereo_chessboard"
TIMEOUT_S = 300
SERVE_WAIT_S = 120


@dataclass
class Example:
    """One documented command line, where it is, and the files it must write."""

    argv: list[str]  # after "lunarviz"
    source: str  # file:line
    writes: list[str] = field(default_factory=list)

    @property
    def command(self) -> str:
        return next((a for a in self.argv if not a.startswith("-")), "")

    @property
    def text(self) -> str:
        return "lunarviz " + " ".join(self.argv)


def examples(paths=DOCS) -> list[Example]:
    """The examples of the ``sh`` blocks of ``paths``, in order."""
    out: list[Example] = []
    for path in paths:
        inside = False
        for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
            if line.startswith("```"):
                inside = line.strip() == "```sh" if not inside else False
                continue
            if not inside:
                continue
            command, _, comment = line.partition(" #")
            writes = re.match(r"\s*writes (.+)$", comment)
            for part in command.split("&&"):
                m = re.match(r"\s*(?:\.venv/bin/)?lunarviz(?:\s+(.*))?$", part)
                if m:
                    out.append(Example(shlex.split(m.group(1) or ""),
                                       f"{Path(path).relative_to(ROOT)}:{n}"))
            if writes and out:
                out[-1].writes += writes.group(1).split()
    return out


def readings_csv(path: Path) -> Path:
    """Readings of every state at 2.5-27.5 mm from the paper's polynomials (exact)."""
    from lunarviz.soil.model import load_model

    m = load_model()
    rows = ["state,depth_mm,hardness_kgcm2"]
    for s in m.state_names:
        rows += [f"{s},{h:g},{float(m.hardness_kgcm2(s, h))!r}"
                 for h in (2.5, 5, 7.5, 10, 12.5, 15, 17.5, 20, 22.5, 25, 27.5)]
    path.write_text("\n".join(rows) + "\n")
    return path


def prepare(work: Path, demo: Path) -> dict:
    """The working folder and the environment the examples run in (module docstring)."""
    work.mkdir(parents=True, exist_ok=True)
    shutil.copytree(demo, work / "demo")
    data = work.parent / f"{work.name}_data"
    shutil.copytree(demo, data / "demo")
    shutil.copytree(BOARDS, work / "boards")
    readings_csv(work / "readings.csv")
    env = {k: v for k, v in os.environ.items() if k != "LUNARVIZ_PROGRESS"}
    env.update(LUNARVIZ_DATA_DIR=str(data), LUNARVIZ_PROGRESS="0", PYTHONPATH=str(ROOT))
    return env


def _serve(ex: Example, work: Path, env: dict) -> str:
    """Start ``lunarviz serve ... --port 0``, fetch its page, stop it; "" or what failed."""
    p = subprocess.Popen([sys.executable, "-m", "lunarviz", *ex.argv, "--port", "0"],
                         cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        deadline, url = time.monotonic() + SERVE_WAIT_S, None
        while url is None and time.monotonic() < deadline and p.poll() is None:
            line = p.stdout.readline()
            m = re.search(r" at (http://\S+)", line)
            url = m.group(1) if m else None
        if url is None:
            err = p.stderr.read()[-500:] if p.poll() is not None else ""
            return f"no URL printed (exit {p.poll()}): {err}"
        with urllib.request.urlopen(url, timeout=30) as r:
            return "" if r.status == 200 else f"{url}: HTTP {r.status}"
    except OSError as e:
        return f"{e}"
    finally:
        p.terminate()
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run(exs: list[Example], work: Path, env: dict, log=print,
        every_command: bool = True) -> list[str]:
    """Run the examples; the failures, one line each (with ``every_command``, also one if a
    command of ``lunarviz --help`` has no example among ``exs``)."""
    failures, seen = [], set()
    for ex in exs:
        t0 = time.monotonic()
        if ex.text in seen:
            why = ""
        elif ex.command == "serve":
            why = _serve(ex, work, env)
        else:
            r = subprocess.run([sys.executable, "-m", "lunarviz", *ex.argv], cwd=work, env=env,
                               capture_output=True, text=True, timeout=TIMEOUT_S)
            why = "" if r.returncode == 0 else (
                f"exit {r.returncode}: {(r.stderr.strip().splitlines() or [''])[-1]}")
        seen.add(ex.text)
        missing = [f for f in ex.writes if not (work / f).is_file() or not
                   (work / f).stat().st_size]
        if missing:
            why += ("; " if why else "") + f"did not write {', '.join(missing)}"
        log(f"{'FAIL' if why else 'ok  '} {time.monotonic() - t0:5.1f} s  {ex.source}: {ex.text}"
            + (f"  -- {why}" if why else ""))
        if why:
            failures.append(f"{ex.source}: {ex.text}: {why}")
    if not every_command:
        return failures
    from lunarviz.cli import build_parser, command_parsers

    missing = sorted(set(command_parsers(build_parser())) - {ex.command for ex in exs})
    if missing:
        failures.append(f"no documented example for: {', '.join(missing)}")
    return failures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR", help="work in DIR (kept) instead of a temp folder")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from lunarviz.reconstruct import reconstruct
    from lunarviz.userdata import bundled_demo_source

    base = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="docs_examples_"))
    demo = base / "reconstructed_demo"
    shutil.copytree(bundled_demo_source(), demo, ignore=shutil.ignore_patterns("output"))
    reconstruct(demo, write=True)
    env = prepare(base / "work", demo)
    failures = run(examples(), base / "work", env)
    for f in failures:
        print(f"FAILED {f}", file=sys.stderr)
    if not a.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
