"""``python -m bench``: the benchmarks against peers, side by side in one run (bench/run.py)."""

import sys

from bench import run
from bench.docs_sections import run_bench

sys.exit(run_bench(run.main, run.__file__))
