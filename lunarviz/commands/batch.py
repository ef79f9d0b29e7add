"""``lunarviz batch TRAVERSE_DIR``: every session of a traverse on Dask, then the traverse table
and its pictures (:mod:`lunarviz.batch`)."""

from __future__ import annotations

import argparse
import importlib.util
import logging
import sys

from .argtypes import integer, number

EXIT_FAILED = 3  # --strict: a session failed


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "batch",
        help="reconstruct every session of a traverse on Dask; the traverse table and plots",
        description="Reconstruct every session folder under TRAVERSE_DIR (or listed in "
        "TRAVERSE_DIR/traverse.csv: columns session, optional x_m, y_m, heading_deg, time) as "
        "one Dask task each, on a LocalCluster of worker processes or an existing scheduler. "
        "Sessions whose outputs are fresh are skipped; a failing session is recorded with its "
        "reason and the rest go on; Ctrl-C stops cleanly and the next run resumes. Writes "
        "TRAVERSE_DIR/traverse.parquet and traverse_table.csv (one row per session and rut, "
        "rebuilt from the sessions' outputs), traverse_profile.png and traverse_map.png. "
        "Exit status: 0 done (failed sessions are rows of the table), 2 input error, 3 with "
        "--strict when a session failed, 130 interrupted.",
    )
    p.add_argument("traverse_dir", metavar="TRAVERSE_DIR",
                   help="folder of session folders (any depth)")
    p.add_argument("--workers", type=integer(1, 1024), default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--memory-limit", type=_memory, default=None, metavar="SIZE",
                   help="memory per worker, e.g. 4GB (default: the RAM shared by the workers); "
                   "a worker above it is restarted and its session rescheduled")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run on an existing Dask scheduler (default: $DASK_SCHEDULER_ADDRESS, "
                   "else a local cluster); its workers must see TRAVERSE_DIR at the same path")
    p.add_argument("--connect-timeout", type=number(0.1, 86400.0, "s"),
                   default=10.0, metavar="S",
                   help="seconds the scheduler may take to answer (default 10)")
    p.add_argument("--force", action="store_true",
                   help="reconstruct every session even when its outputs are fresh")
    p.add_argument("--retries", type=integer(0, 100), default=1, metavar="N",
                   help="times a session's task is retried after an unexpected error or a "
                   "worker that died under it (default 1)")
    p.add_argument("--no-plots", action="store_true",
                   help="write the table only, not traverse_profile.png / traverse_map.png")
    p.add_argument("--strict", action="store_true",
                   help=f"exit {EXIT_FAILED} when a session failed")
    p.set_defaults(func=run)
    return p


def _memory(text: str):
    """--memory-limit: "auto" or a size Dask reads (4GB, 1500MB, bytes) within its range
    (:func:`lunarviz.batch.runner.memory_limit_bytes`: Dask stays in the runner)."""
    from ..batch.runner import memory_limit_bytes
    from ..errors import InputError

    try:
        return memory_limit_bytes(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def run(args) -> int:
    from ..batch.runner import run_batch
    from ..batch.table import write_table

    if not args.verbose:  # Dask's scheduler and nannies log every start and stop at INFO
        import distributed  # noqa: F401 - it sets its loggers' levels when imported

        logging.getLogger("distributed").setLevel(logging.WARNING)
    res = run_batch(args.traverse_dir, workers=args.workers, memory_limit=args.memory_limit,
                    scheduler=args.scheduler, force=args.force, retries=args.retries,
                    connect_timeout_s=args.connect_timeout)
    for rel in res.failed:
        sys.stderr.write(f"{rel}: failed: {res.failures.get(rel, '')}\n")
    n = len(res.done) + len(res.skipped) + len(res.failed)
    sys.stdout.write(f"{args.traverse_dir}: {n} sessions: {len(res.done)} reconstructed, "
                     f"{len(res.skipped)} up to date, {len(res.failed)} failed "
                     f"in {res.elapsed_s:.1f} s\n")
    pq_path, csv_path = write_table(args.traverse_dir, res.rows)  # rows read by the workers
    sys.stdout.write(f"wrote {pq_path} and {csv_path}\n")
    if not args.no_plots and importlib.util.find_spec("lunarviz.batch.plots") is not None:
        import pyarrow.parquet

        from ..batch.plots import write_plots

        table = pyarrow.parquet.read_table(pq_path)  # the table just written, not rebuilt
        for path in write_plots(table, pq_path.parent):
            sys.stdout.write(f"wrote {path}\n")
    return EXIT_FAILED if args.strict and res.failed else 0
