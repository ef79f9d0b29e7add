"""``python -m bench``: the benchmarks against peers, side by side in one run (bench/run.py)."""

import sys

from bench.run import main

sys.exit(main())
