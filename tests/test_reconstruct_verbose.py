"""``lunarviz reconstruct --verbose`` prints report.json's stage times (issue 19 part 8)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from lunarviz.commands.reconstruct import stage_times_lines

WALL = {"load": 0.5, "rectify": 0.25, "rut": 1.25, "match": 2.0, "triangulate": 0.75,
        "measure": 0.5, "write": 1.5}
CPU = {"load": 0.5, "rectify": 0.5, "rut": 2.25, "match": 3.75, "triangulate": 0.75,
       "measure": 0.5, "write": 1.25}
REPORT = {"counts": {"points": 1000, "rut_points": 400, "ground_points": 600,
                     "dropped_reprojection": 0},
          "depth_mm_rut": {"n": 400, "median": 9.5, "p95": 14.0},
          "verdict": "ok", "verdict_reasons": [],
          "timings_s": WALL, "timings_cpu_s": CPU}


@pytest.fixture
def session(tmp_path, monkeypatch):
    """A session folder whose reconstruction returns REPORT (no pipeline run)."""
    import cv2

    import lunarviz.commands.reconstruct as cmd
    import lunarviz.reconstruct as rc

    img = np.full((8, 8, 3), 128, np.uint8)
    for name in ("left.png", "right.png"):
        cv2.imwrite(str(tmp_path / name), img)
    monkeypatch.setattr(rc, "reconstruct", lambda *a, **k: types.SimpleNamespace(
        report=REPORT, metric=True))
    # what the command says about replacing older outputs is not this test's subject
    monkeypatch.setattr(cmd, "_say_if_replacing", lambda *a: None, raising=False)
    return tmp_path


def _table(err: str) -> dict[str, tuple[float, float]]:
    rows = {}
    for line in err.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] != "stage":
            rows[parts[0]] = (float(parts[1]), float(parts[2]))
    return rows


def test_stage_times_in_pipeline_order_with_their_total():
    lines = stage_times_lines(REPORT)
    assert lines[0].split() == ["stage", "wall", "s", "CPU", "s"]
    rows = _table("\n".join(lines))
    assert list(rows) == list(WALL) + ["total"]
    for k in WALL:
        assert rows[k] == (WALL[k], CPU[k])
    assert rows["total"] == (6.75, 9.5)  # the sums of the two columns
    assert stage_times_lines({}) == []


@pytest.mark.parametrize("args", [("reconstruct", "S", "--verbose"), ("-v", "reconstruct", "S"),
                                  ("reconstruct", "S", "-v")])
def test_verbose_prints_them_before_the_verdict(run_cli, session, args):
    code, out, err = run_cli(*[str(session) if a == "S" else a for a in args])
    assert code == 0
    assert out.strip().splitlines()[-1] == "verdict: ok"
    rows = _table(err)
    assert rows["match"] == (2.0, 3.75) and rows["total"] == (6.75, 9.5)


def test_without_verbose_no_times(run_cli, session):
    code, out, err = run_cli("reconstruct", session)
    assert code == 0 and "total" not in err and "total" not in out
