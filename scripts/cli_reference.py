"""Write docs/cli.md: the full ``--help`` of every lunarviz command, generated from the parser.

    .venv/bin/python scripts/cli_reference.py          # rewrite docs/cli.md
    .venv/bin/python scripts/cli_reference.py --check  # exit 1 when docs/cli.md is stale

tests/test_docs.py runs the check, so an option added to a command without regenerating the
reference fails the suite.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "docs" / "cli.md"
# argparse wraps help at $COLUMNS; fixed, so the output does not depend on the terminal
WIDTH = "100"


def render() -> str:
    """The reference as Markdown."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        from lunarviz.cli import build_parser, command_parsers

        parser = build_parser()
        parts = [
            "# lunarviz command reference",
            "",
            "Generated from the parsers by `scripts/cli_reference.py`; do not edit by hand.",
            "The README's *Commands* section explains each command; this is every option.",
            "",
            "## lunarviz",
            "",
            "```text",
            parser.format_help().rstrip(),
            "```",
        ]
        for name, sub in command_parsers(parser).items():
            parts += ["", f"## lunarviz {name}", "", "```text", sub.format_help().rstrip(), "```"]
        return "\n".join(parts) + "\n"
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/cli.md is stale")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = TARGET.read_text(encoding="utf-8") if TARGET.is_file() else ""
        if current != text:
            print(f"{TARGET}: stale; run python scripts/cli_reference.py", file=sys.stderr)  # noqa: T201 (a script)
            return 1
        return 0
    sys.path.insert(0, str(ROOT))
    from lunarviz.atomic import write_text

    write_text(TARGET, text)
    print(f"wrote {TARGET}")  # noqa: T201 (a script)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
