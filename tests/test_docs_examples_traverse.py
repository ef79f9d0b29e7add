"""The documented examples on the demo traverse (``demo-traverse`` and its ``batch``) run: exit
code 0 and the files their ``# writes`` lines name. A file of its own beside
tests/test_docs_examples.py (which runs all the other examples) so that xdist can run the two
at once; the check is that file's :func:`test_docs_examples.run_part`."""

from __future__ import annotations

from test_docs_examples import run_part


def test_every_documented_traverse_example_runs(reconstructed_demo, tmp_path):
    run_part("traverse", reconstructed_demo, tmp_path)
