"""A whole traverse: every session folder under TRAVERSE_DIR reconstructed on Dask (issue 13).

    TRAVERSE_DIR/
      traverse.csv              optional: session (path relative to TRAVERSE_DIR), x_m, y_m,
                                heading_deg, time; else every session folder, by relative path
      <any depth>/<session>/    session folders (lunarviz.session); pose in [pose] of
                                session.toml (traverse.csv wins)
      .lunarviz-batch.json      written by the runner: the last status of every session
      traverse.parquet          the traverse table (lunarviz.batch.table), and its CSV twin
      traverse_table.csv        (not traverse.csv: that name is the input listing above)
      traverse_profile.png, traverse_map.png   the pictures (lunarviz.batch.plots)

Modules: :mod:`.runner` (``run_batch``, ``find_sessions``: Dask distributed, imported only
when it runs), :mod:`.table` (``build_table``, ``write_table``: pyarrow), :mod:`.plots`
(``write_plots``). This package imports nothing heavy itself.
"""

from __future__ import annotations

STATUS_FILE = ".lunarviz-batch.json"
TRAVERSE_CSV = "traverse.csv"
TABLE_PARQUET = "traverse.parquet"
TABLE_CSV = "traverse_table.csv"
