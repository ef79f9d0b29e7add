"""The one-command benchmark runner (``python -m bench``): its plane part at a tiny size."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the bench package lives at the repo root

from bench import run  # noqa: E402
from bench.peers_plane import make_cloud, parse_pcl_output, plane_errors  # noqa: E402

HAVE_PCL = shutil.which("pcl_sac_segmentation_plane") is not None
ROWS = ["truth (exact plane)", "lunarviz fit_plane",
        "Open3D segment_plane, early stop (default p)", "Open3D segment_plane, 1000 it. (p=1)"]
PCL_ROWS = ["PCL sac_segmentation_plane (own timer)", "PCL process (start+read+fit+write)"]


def test_plane_part_table(tmp_path, capsys):
    code = run.main(["--parts", "plane", "--plane-sizes", "20000", "--repeat", "1",
                     "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    res = json.loads((tmp_path / "peers.json").read_text())
    rows = {r["method"]: r for r in res["plane"]["result"]["rows"]}
    expected = ROWS + (PCL_ROWS if HAVE_PCL else [])
    assert sorted(rows) == sorted(expected)
    for name in expected:
        assert name in out  # printed in the table
    assert (tmp_path / "peers.md").read_text().strip() == out.strip()
    ours = rows["lunarviz fit_plane"]
    assert ours["normal_error_deg"] < 0.05
    assert ours["offset_error_mm"] < 0.05
    truth = rows["truth (exact plane)"]["inliers"]
    assert abs(ours["inliers"] - truth) <= 0.001 * truth
    for name in expected[1:]:  # every peer finds the same plane on this easy cloud
        assert rows[name]["normal_error_deg"] < 0.05, name
        assert rows[name]["time_s"] > 0
    if not HAVE_PCL:
        assert "pcl_sac_segmentation_plane not found" in out
    assert "Machine:" in out and "cores" in out


def test_missing_pcl_is_a_note_not_a_crash(tmp_path, capsys):
    code = run.main(["--parts", "plane", "--plane-sizes", "5000", "--repeat", "1",
                     "--pcl-tool", "no_such_pcl_tool_here", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    assert "no_such_pcl_tool_here not found" in out and "PCL rows skipped" in out
    assert "PCL sac_segmentation_plane" not in out and "PCL process (" not in out


def test_errors_against_the_exact_plane():
    c = make_cloud(2000, seed=1)
    exact = plane_errors(c.normal, c.offset_mm, c, 1.0)
    assert exact["normal_error_deg"] == 0 and exact["offset_error_mm"] == 0
    flipped = plane_errors(-2 * c.normal, -2 * (c.offset_mm + 0.5), c, 1.0)
    assert flipped["offset_error_mm"] == pytest.approx(0.5)
    assert (c.kind == 2).mean() == pytest.approx(0.3, abs=0.05)


def test_parse_pcl_output():
    text = ("> Loading a.pcd [done, 12.5 ms : 100 points]\n"
            "[done, 80.25 ms, plane has : 55191 points]\n"
            "Model coefficients: [0.0496 -0.7151 -0.6972 1483.22]\n"
            "> Saving b.pcd [done, 3 ms : 55191 points]\n")
    p = parse_pcl_output(text)
    assert p == {"load_ms": 12.5, "compute_ms": 80.25, "inliers_own": 55191,
                 "coefficients": [0.0496, -0.7151, -0.6972, 1483.22], "save_ms": 3.0}
