"""``lunarviz batch`` on a real ``distributed.LocalCluster`` of 2 worker processes (issue 13):
the traverse table equals the sessions' own outputs (recomputed here from cloud.ply and
ruts.json), a second run skips every session without touching a file, a worker killed (SIGKILL,
by pid) during the run leaves every session complete and the run completes, a corrupt session is
one row with its reason, and bad input exits 2 with one line and writes nothing.

Two small demo scenes (``--scale 0.2``, 518 x 389) are rendered once per test session and copied
into each traverse."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import threading
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from lunarviz.batch import STATUS_FILE, TABLE_CSV, TABLE_PARQUET
from lunarviz.batch.runner import find_sessions, run_batch
from lunarviz.batch.table import COLUMNS, write_table
from lunarviz.cloud_io import read_ply
from lunarviz.reconstruct import fingerprint, is_fresh, resolve_config, session_config
from lunarviz.session import open_session

CONTRACT = (  # issue 13's table, in this order
    "session", "station", "x_m", "y_m", "heading_deg", "time", "distance_m", "status", "error",
    "verdict", "verdict_reasons", "rut_id", "rut_kind", "n_points", "depth_median_mm",
    "depth_p95_mm", "depth_sigma_mm", "share_loose", "share_relatively_loose", "share_natural",
    "share_relatively_compacted", "share_compacted", "share_none", "hardness_median_kgcm2",
    "hardness_lo_kgcm2", "hardness_hi_kgcm2", "n_points_total", "reconstruct_s",
    "slip", "slip_sigma", "imprint_spacing_mm",  # issue 24: the track's wheel slip
    "k_eq", "k_eq_lo", "k_eq_hi", "k_eq_n")  # ... and its Bekker soil stiffness
GOOD = ("st00", "st01", "sub/st02")


@pytest.fixture(scope="module")
def scenes(demo_seed5_020):
    """The one demo scene every station copies (the stations differ by pose and path): seed 5
    at scale 0.2, the run's one render of it (conftest.demo_seed5_020, shared with test_demo;
    seed 0 before: both give verdict ok and the two tracks). Read-only: the tests copy it."""
    return demo_seed5_020.root


def _traverse(scenes, dest, corrupt: bool = True, good=GOOD):
    """st00, st01 (with a [pose]), sub/st02 (one level down), copies of one demo scene, and
    bad (a truncated left.png)."""
    dest.mkdir()
    for rel in good:
        shutil.copytree(scenes, dest / rel)
    (dest / "st01" / "session.toml").write_text("[pose]\nx_m = 1.5\ny_m = 2.0\n"
                                                "heading_deg = 45\ntime = \"2026-12-16T20:00Z\"\n")
    if corrupt:
        shutil.copytree(scenes, dest / "bad")
        data = (dest / "bad" / "left.png").read_bytes()
        (dest / "bad" / "left.png").write_bytes(data[: len(data) // 3])
    return dest


@pytest.fixture(scope="module")
def cluster():
    """A second LocalCluster (2 worker processes), reached by address as --scheduler would."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                      env={"OMP_NUM_THREADS": "1", "LUNARVIZ_PROGRESS": "0"}) as c, \
            Client(c, set_as_default=False) as client:
        yield c, client


def _snapshot(root):
    """{relative path: (size, mtime_ns)} of every file under root."""
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob("*") if p.is_file()}


def _complete_or_untouched(root, rel) -> str:
    s = open_session(root / rel)
    if is_fresh(s, fingerprint(s, resolve_config(s, session_config(s)))):
        return "complete"
    return "untouched" if not s.output.exists() else "partial"


def test_killed_worker_loses_nothing_and_the_run_completes(scenes, tmp_path, cluster):
    c, client = cluster
    trav = _traverse(scenes, tmp_path / "trav", corrupt=False)
    box: dict = {}
    t = threading.Thread(target=lambda: box.update(res=run_batch(
        trav, scheduler=c.scheduler_address, progress=False)))
    t.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and t.is_alive() and time.monotonic() < deadline:
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            time.sleep(0.3)  # inside reconstruct, not between tasks
            pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed = pid
        time.sleep(0.05)
    t.join(180)
    assert killed is not None and not t.is_alive()
    res = box["res"]
    assert sorted(res.done) == sorted(GOOD) and not res.failed, res
    assert {rel: _complete_or_untouched(trav, rel) for rel in GOOD} == dict.fromkeys(GOOD,
                                                                                    "complete")
    pids = {e["worker_pid"] for e in json.loads((trav / STATUS_FILE).read_text())[
        "sessions"].values()}
    assert killed not in pids  # every session was finished by a live worker


def test_ctrl_c_stops_cleanly_and_the_next_run_resumes(scenes, tmp_path, cluster):
    c, client = cluster
    trav = _traverse(scenes, tmp_path / "trav", corrupt=False, good=GOOD[:2])

    def interrupt():  # Ctrl-C once a session is being reconstructed
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if any(client.processing().values()):
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.05)

    # Python's Ctrl-C handler, as in a terminal: a run started in the background of a
    # non-interactive shell (``pytest &``) inherits SIGINT ignored, and the SIGINT did nothing
    # ("DID NOT RAISE KeyboardInterrupt", the batch ran to its end)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        t = threading.Thread(target=interrupt, daemon=True)
        t.start()
        with pytest.raises(KeyboardInterrupt):
            run_batch(trav, scheduler=c.scheduler_address, progress=False)
        t.join()
    finally:
        signal.signal(signal.SIGINT, old)
    status = json.loads((trav / STATUS_FILE).read_text())
    assert status["run"]["interrupted"] is True
    assert all(e["status"] == "done" for e in status["sessions"].values())  # only finished ones
    deadline = time.monotonic() + 10  # the futures were cancelled: the scheduler forgets them
    while any(client.processing().values()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(client.processing().values())
    res = run_batch(trav, scheduler=c.scheduler_address, progress=False)
    assert sorted(res.done + res.skipped) == sorted(GOOD[:2]) and not res.failed
    assert set(res.skipped) >= set(status["sessions"])  # what the first run finished is reused


def _expected_rows(root, rel):
    """The rows of one session recomputed here from its cloud.ply and ruts.json."""
    out = root / rel / "output"
    ply = read_ply(out / "cloud.ply")
    ruts = json.loads((out / "ruts.json").read_text())["ruts"]
    names = {int(c.split()[1]): c.split()[2].split("+") for c in ply["comments"]
             if c.startswith("state ") and int(c.split()[1]) >= 0}
    rows = []
    h4 = np.stack([ply[f"hardness_{k}_kgcm2"].astype(float) for k in ("lo", "hi", "dlo", "dhi")])
    for r in ruts:
        sel = ply["rut_id"] == r["id"]
        d = ply["depth_mm"][sel].astype(float)
        share = dict.fromkeys(("loose", "relatively_loose", "natural", "relatively_compacted",
                               "compacted", "none"), 0.0)
        for code in ply["state"][sel]:
            for name in names.get(int(code), ["none"]):
                share[name] += 1 / len(names.get(int(code), ["none"])) / sel.sum()
        rows.append({"rut_id": r["id"], "rut_kind": r["kind"], "n_points": int(sel.sum()),
                     "depth_median_mm": np.median(d), "depth_p95_mm": np.percentile(d, 95),
                     "depth_sigma_mm": np.median(ply["sigma_depth_mm"][sel]),
                     "hardness_median_kgcm2": np.nanmedian(ply["hardness_kgcm2"][sel]),
                     # the interval spans both states' hardness and depth -1 / +1 sigma
                     "hardness_lo_kgcm2": np.nanmedian(np.fmin.reduce(h4[:, sel])),
                     "hardness_hi_kgcm2": np.nanmedian(np.fmax.reduce(h4[:, sel])),
                     "n_points_total": len(ply["x"]),
                     **{f"share_{k}": v for k, v in share.items()}})
    return rows


def test_batch_table_equals_the_outputs_and_a_second_run_skips(scenes, tmp_path, cluster):
    trav = _traverse(scenes, tmp_path / "trav")
    res = run_batch(trav, workers=2, progress=False)  # its own LocalCluster
    assert sorted(res.done) == sorted(GOOD)
    assert res.failed == ["bad"] and "left.png" in res.failures["bad"] \
        and "truncated" in res.failures["bad"], res.failures
    entries = json.loads((trav / STATUS_FILE).read_text())["sessions"]
    assert len({entries[r]["worker_pid"] for r in GOOD} - {os.getpid()}) in (1, 2)
    assert os.getpid() not in {entries[r]["worker_pid"] for r in GOOD}

    assert sorted(res.rows) == sorted(GOOD)  # the workers' reading of their outputs
    pq_path, csv_path = write_table(trav, res.rows)
    assert (pq_path, csv_path) == (trav / TABLE_PARQUET, trav / TABLE_CSV)
    text = csv_path.read_bytes()
    write_table(trav)  # every cloud read again here: the same table
    assert csv_path.read_bytes() == text
    table = pq.read_table(pq_path)
    assert tuple(table.column_names) == CONTRACT == COLUMNS
    rows = table.to_pylist()
    assert [r["session"] for r in rows if r["rut_id"] == 0] == ["bad"]
    bad = next(r for r in rows if r["session"] == "bad")
    assert bad["status"] == "failed" and bad["error"] == res.failures["bad"]
    assert bad["n_points"] == 0 and math.isnan(bad["depth_median_mm"])
    assert [r["station"] for r in rows] == sorted(r["station"] for r in rows)
    for rel in GOOD:
        got = [r for r in rows if r["session"] == rel]
        want = _expected_rows(trav, rel)
        assert len(got) == len(want) >= 2  # the demo's two tracks
        for g, w in zip(got, want, strict=True):
            assert g["status"] == "done" and g["verdict"] == "ok"
            assert g.pop("rut_kind") == w.pop("rut_kind") == "track"
            for k, v in w.items():
                assert g[k] == pytest.approx(v, rel=1e-9, abs=1e-12), (rel, k)
            assert sum(g[c] for c in CONTRACT if c.startswith("share_")) == pytest.approx(1)
            # a hardness with an interval: the depth's sigma widens it even for one state
            assert g["hardness_lo_kgcm2"] < g["hardness_median_kgcm2"] < g["hardness_hi_kgcm2"]
    st01 = next(r for r in rows if r["session"] == "st01")
    assert (st01["x_m"], st01["y_m"], st01["heading_deg"], st01["time"], st01["distance_m"]) == \
        (1.5, 2.0, 45.0, "2026-12-16T20:00Z", 0.0)
    assert math.isnan(next(r for r in rows if r["session"] == "st00")["distance_m"])

    before = _snapshot(trav)
    again = run_batch(trav, scheduler=cluster[0].scheduler_address, progress=False)
    assert sorted(again.skipped) == sorted(GOOD) and not again.done
    assert again.failed == ["bad"] and again.failures["bad"] == res.failures["bad"]
    after = _snapshot(trav)
    assert {k: v for k, v in after.items() if k != STATUS_FILE} == \
        {k: v for k, v in before.items() if k != STATUS_FILE}  # no session output rewritten
    second = pq.read_table(write_table(trav)[0]).to_pylist()
    assert [r["status"] for r in second if r["session"] in GOOD] == ["skipped"] * len(
        [r for r in rows if r["session"] in GOOD])


def test_find_sessions_reads_traverse_csv_over_pose(scenes, tmp_path):
    trav = _traverse(scenes, tmp_path / "trav", corrupt=False)
    (trav / "traverse.csv").write_text("session,x_m,y_m,time\nst01,3,4,t1\nsub/st02,,,\n"
                                       "st00,6,8,\n")
    got = [(s.session, s.station, s.x_m, s.y_m, s.heading_deg, s.time)
           for s in find_sessions(trav)]
    assert got[0] == ("st01", 0, 3.0, 4.0, 45.0, "t1")  # heading from [pose], the rest CSV
    assert got[1][:2] == ("sub/st02", 1) and math.isnan(got[1][2])
    assert got[2] == ("st00", 2, 6.0, 8.0, pytest.approx(math.nan, nan_ok=True), "")
    (trav / "traverse.csv").unlink()
    assert [s.session for s in find_sessions(trav)] == ["st00", "st01", "sub/st02"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("case", ["no session", "binary csv", "csv without session",
                                  "csv not a number", "csv leaves the folder",
                                  "dead scheduler", "workers 0",
                                  "memory limit"])
def test_bad_input_exits_2_in_one_line_and_writes_nothing(case, scenes, tmp_path, run_cli):
    trav = tmp_path / "trav"
    trav.mkdir()
    args = []
    if case == "no session":
        (trav / "notes").mkdir()
        (trav / "notes" / "left.txt").write_text("not an image")
    elif case == "binary csv":
        (trav / "traverse.csv").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    elif case == "csv without session":
        (trav / "traverse.csv").write_text("folder,x_m\nst00,1\n")
    elif case == "csv leaves the folder":
        (trav / "traverse.csv").write_text("session\n../elsewhere\n")
    elif case == "csv not a number":
        shutil.copytree(scenes, trav / "st00")
        (trav / "traverse.csv").write_text("session,x_m\nst00,east\n")
    else:
        shutil.copytree(scenes, trav / "st00")
        args = {"dead scheduler": ["--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                                   "--connect-timeout", "1"],
                "workers 0": ["--workers", "0"],
                "memory limit": ["--memory-limit", "lots"]}[case]
    before = _snapshot(trav)
    t0 = time.monotonic()
    code, out, err = run_cli("batch", trav, *args)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("lunarviz batch: error: "), err
    assert _snapshot(trav) == before
    assert time.monotonic() - t0 < 30
