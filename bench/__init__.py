"""lunarviz benchmarks: standalone scripts (``bench/bench_*.py``) and the one-command runner
against peer tools (``python -m bench``, see :mod:`bench.run`). Not part of the library."""
