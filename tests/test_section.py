"""Sections along any line (lunarviz.ground.section, ``lunarviz section``; issue 23 part 3).

* Synthetic clouds with exact truth: a flat-floored rut (8 mm floor 110 mm wide, cosine walls
  to 150 mm) on a ground model that rises along the line above a tilted reference plane: the
  deepest point's depth, place, width at half depth and straightedge depth, and the ground
  line above the plane, across the rut and at 45 deg to it; the rover frame gives the same
  section as the camera frame for the same line; a line over two ruts finds the deeper.
* The bundled demo (seed 0, scale 0.35, reconstructed once for the test session by
  ``reconstructed_demo``): lines across both tracks at every profile section nearer than
  2.5 m against the scene's analytic relief (bench/bench_section.py's truth), and against the
  rut's floor depth from the profiles; ``lunarviz section`` against ``lunarviz profile`` on
  the command line, its CSV, PNG, and its errors. At this scale one section's deepest point
  is within its noise of the truth (sigma 0.2-0.9 mm here), so the truth is checked on the
  median and on |error| / sigma; bench/bench_section.py measures scale 0.5 (docs/measured.md).
"""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest

from bench.bench_section import lines_across, true_floor
from lunarviz.errors import GeometryError
from lunarviz.ground.plane import Plane
from lunarviz.ground.profiles import rut_profiles
from lunarviz.ground.section import ground_frame, section
from lunarviz.output import read_output

FLOOR_MM, FLOOR_HALF_MM, RUT_HALF_MM = 8.0, 55.0, 75.0


def _rut_depth(x, x0=0.0, depth=FLOOR_MM):
    """Depth of a flat-floored rut centred at x0 (cosine walls from the floor to the ground)."""
    a = np.abs(x - x0)
    wall = 0.5 * (1 + np.cos(np.pi * (a - FLOOR_HALF_MM) / (RUT_HALF_MM - FLOOR_HALF_MM)))
    return np.where(a <= FLOOR_HALF_MM, depth, np.where(a < RUT_HALF_MM, depth * wall, 0.0))


def _synthetic(ruts=((0.0, FLOOR_MM),), slope=0.02):
    """A cloud on a tilted plane: points every 2 mm in the plane's (X, Y), the ground model
    rising by ``slope`` along X above the plane, ruts along Y at the given (X, depth)."""
    n = np.array([0.1, -0.95, -0.3])
    n /= np.linalg.norm(n)
    plane = Plane(n, 1500.0, None, 0.0, 0, 0.0)
    e1, e2 = plane.basis()
    X, Y = np.meshgrid(np.arange(-400.0, 400.0, 2.0), np.arange(1000.0, 1400.0, 2.0))
    X, Y = X.ravel(), Y.ravel()
    ground = slope * X  # the ground model's height above the plane
    depth = sum(_rut_depth(X, x0, d) for x0, d in ruts)  # below the model
    h = ground - depth  # above the plane
    P = -plane.offset_mm * n + X[:, None] * e1 + Y[:, None] * e2 + h[:, None] * n
    rec = type("Rec", (), {})()
    rec.points_mm, rec.depth_mm, rec.plane = P, depth, plane
    rec.sigma_depth_mm = np.full(len(X), 0.1)
    rec.rut_id, rec.report = None, {}
    return rec


def test_a_flat_floored_rut_across_and_at_45_degrees():
    rec = _synthetic()
    s = section(rec, (-300.0, 1200.0), (300.0, 1200.0), 50.0)
    assert s.deepest_method == "floor"
    assert s.deepest_depth_mm == pytest.approx(FLOOR_MM, abs=1e-9)
    assert s.deepest_distance_mm == pytest.approx(300.0, abs=2.5)
    assert s.deepest_xy_mm == pytest.approx([0.0, 1200.0], abs=2.5)
    assert s.width_at_half_depth_mm == pytest.approx(2 * 65.0, abs=1.0)  # half depth at |x| 65
    assert s.straightedge_depth_mm == pytest.approx(FLOOR_MM, abs=0.05)
    assert 0 < s.deepest_sigma_mm < 0.1
    assert s.n_points == pytest.approx(300 * 25, rel=0.02)  # 600 x 50 mm at one per 4 mm^2
    # the ground line: heights above the model are 0 on the ground; the model is 0.02 X
    # above the plane along the line
    ok = np.isfinite(s.ground_above_plane_mm)
    x = s.bin_distance_mm[ok] - 300.0
    np.testing.assert_allclose(s.ground_above_plane_mm[ok], 0.02 * x, atol=0.06)
    assert np.nanmax(np.abs(s.bin_height_mm[np.abs(s.bin_distance_mm - 300) > 80])) < 1e-9
    # at 45 deg the rut is crossed over sqrt(2) times its width, its floor the same
    d = 300.0 / math.sqrt(2)
    s45 = section(rec, (-d, 1200.0 - d), (d, 1200.0 + d), 50.0)
    assert s45.deepest_depth_mm == pytest.approx(FLOOR_MM, abs=1e-9)
    assert s45.width_at_half_depth_mm == pytest.approx(130.0 * math.sqrt(2), abs=2.0)
    assert s45.deepest_xy_mm == pytest.approx([0.0, 1200.0], abs=3.0)


def test_the_deeper_of_two_ruts_and_lines_ending_in_a_rut_or_on_the_ground():
    rec = _synthetic(ruts=((-150.0, 5.0), (150.0, 9.0)))
    s = section(rec, (-350.0, 1100.0), (350.0, 1100.0), 30.0)
    assert s.deepest_depth_mm == pytest.approx(9.0, abs=1e-9)
    assert s.deepest_xy_mm[0] == pytest.approx(150.0, abs=2.5)
    # the straightedge rests on the ground between and beside the ruts
    i = np.argmin(np.abs(s.bin_distance_mm - 200.0))  # over the 5 mm rut's floor
    assert s.straightedge_mm[i] == pytest.approx(0.0, abs=1e-9)
    assert s.bin_height_mm[i] == pytest.approx(-5.0, abs=1e-9)
    # a line that ends on the 9 mm floor reads it (beyond the line counts as ground, as in
    # the profiles); a line over the ground alone has no floor: its deepest bin
    e = section(rec, (-350.0, 1100.0), (160.0, 1100.0), 30.0)
    assert e.deepest_depth_mm == pytest.approx(9.0, abs=1e-9)
    g = section(rec, (-390.0, 1100.0), (-250.0, 1100.0), 30.0)
    assert g.deepest_method == "bin" and g.deepest_depth_mm == pytest.approx(0.0, abs=1e-9)


def test_the_rover_frame_gives_the_same_section():
    """A rover frame whose z is the ground's down, turned 30 deg about it and moved: the same
    line given in rover X, Y takes the same points and reads the same numbers."""
    rec = _synthetic()
    n = rec.plane.normal
    e1, e2 = rec.plane.basis()
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    x = c * e1 + s * e2
    R = np.stack([x, np.cross(-n, x), -n])  # rows: rover x, y, z (z down) in the left frame
    t = np.array([120.0, -40.0, 1700.0])

    def to_rover(X, Y):
        p = -rec.plane.offset_mm * n + X * e1 + Y * e2
        return (R @ p + t)[:2]

    # no grid point on the slab's border nor on a bin's (the grid: every 2 mm, even mm)
    cam = section(rec, (-300.5, 1200.0), (299.5, 1200.0), 51.0, "camera")
    rov = section(rec, to_rover(-300.5, 1200.0), to_rover(299.5, 1200.0), 51.0, "rover",
                  rover_pose=(R, t))
    assert rov.frame == "rover"
    np.testing.assert_array_equal(np.sort(cam.index), np.sort(rov.index))
    assert rov.deepest_depth_mm == pytest.approx(cam.deepest_depth_mm, abs=1e-9)
    assert rov.deepest_distance_mm == pytest.approx(cam.deepest_distance_mm, abs=1e-6)
    assert rov.deepest_xy_mm == pytest.approx(to_rover(*cam.deepest_xy_mm), abs=1e-6)
    with pytest.raises(GeometryError, match="no rover frame"):
        section(rec, (0.0, 1200.0), (100.0, 1200.0), frame="rover")
    with pytest.raises(GeometryError, match="expected one of camera, rover"):
        ground_frame("site", rec.plane)
    with pytest.raises(GeometryError, match="shorter than one bin"):
        section(rec, (0.0, 1200.0), (1.0, 1200.0))


# --------------------------------------------------------------------------- the demo


@pytest.fixture(scope="module")
def demo(reconstructed_demo):
    session, data = reconstructed_demo
    out = read_output(session / "output")
    prs = rut_profiles(out.points_mm, out.depth_mm, out.sigma_depth_mm, out.rut_id, out.plane,
                       out.rut_lines, out.step_mm)
    from lunarviz.scenes.evaluate import scene_relief

    return session, data, out, prs, scene_relief(session)


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_lines_across_the_demo_ruts_against_the_truth_and_the_profiles(demo, angle):
    session, data, out, prs, relief = demo
    rows = []
    for s, p0, p1 in lines_across(prs, out.plane, angle, zmax_mm=2500.0):
        sec = section(out, p0, p1, 50.0)
        err = sec.deepest_depth_mm - true_floor(relief, out.plane, sec)
        rows.append((err, err / sec.deepest_sigma_mm, sec.deepest_depth_mm - s.floor_depth_mm))
    E = np.array(rows)
    assert len(E) >= 40
    assert abs(np.median(E[:, 0])) <= 0.2, f"median error {np.median(E[:, 0]):+.3f} mm"
    assert np.median(np.abs(E[:, 0])) <= 0.4, f"median |error| {np.median(np.abs(E[:, 0])):.3f}"
    z = np.median(np.abs(E[:, 1]))
    assert 0.35 < z < 1.1, f"median |error| / sigma {z:.2f} (a Gaussian's: 0.674)"
    # the rut's profile section reads the same floor: across it to the bin, at 30 deg mostly
    d = np.abs(E[:, 2])
    assert np.percentile(d, 90) <= (0.3 if angle == 0 else 0.6), f"p90 |diff| {d}"
    assert np.median(d) <= (0.01 if angle == 0 else 0.1)


def test_the_viewer_data_gives_the_same_section(demo):
    """The viewer's loaded data (lunarviz.viewer.data.ViewerData) and the output folder's
    record give one section: the viewer calls the same function."""
    session, data, out, prs, relief = demo
    s, p0, p1 = lines_across(prs, out.plane, 0.0, 2500.0)[3]
    a, b = section(out, p0, p1, 50.0), section(data, p0, p1, 50.0)
    assert b.n_points == a.n_points and b.n_points > 100
    assert b.deepest_depth_mm == pytest.approx(a.deepest_depth_mm, abs=1e-3)
    assert b.deepest_sigma_mm == pytest.approx(a.deepest_sigma_mm, abs=1e-3)


def test_section_command_against_profile_command(demo, run_cli, tmp_path):
    session, data, out, prs, relief = demo
    pr = next(p for p in prs if p.kind == "track")
    station = pr.sections[len(pr.sections) // 4].station_mm
    code, stdout, err = run_cli("profile", session, "--rut", pr.rut, "--at", station, "--json",
                                "--png", tmp_path / "profile.png")
    assert code == 0, err
    prof = json.loads(stdout)
    e1, e2 = out.plane.basis()
    c = np.array([np.dot(prof["centre_mm"], e1), np.dot(prof["centre_mm"], e2)])
    lf = np.array([np.dot(prof["left"], e1), np.dot(prof["left"], e2)])
    p0, p1 = c - 300 * lf, c + 300 * lf
    csv_path, png_path = tmp_path / "s.csv", tmp_path / "s.png"
    code, stdout, err = run_cli("section", session, "--from", f"{p0[0]:.2f},{p0[1]:.2f}",
                                "--to", f"{p1[0]:.2f},{p1[1]:.2f}", "--width", "50", "--json",
                                "--csv", csv_path, "--png", png_path)
    assert code == 0, err
    d = json.loads(stdout)
    deep = d["deepest"]
    assert deep["method"] == "floor" and deep["rut"] == pr.rut
    assert abs(deep["depth_mm"] - prof["floor_depth_mm"]) <= 0.3, (deep, prof["floor_depth_mm"])
    head = section(out, np.round(p0, 2), np.round(p1, 2), 50.0)
    truth = true_floor(relief, out.plane, head)
    assert abs(deep["depth_mm"] - truth) <= max(0.3, 3 * deep["sigma_mm"]), (deep, truth)
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(d["bins"]["distance_mm"]) == 120  # 600 mm in 5 mm bins
    h = np.array([float(r["height_mm"]) for r in rows])
    assert np.nanmin(h) == pytest.approx(min(v for v in d["bins"]["height_mm"] if v is not None),
                                         abs=1e-3)
    assert {"distance_mm", "straightedge_mm", "ground_mm"} <= set(rows[0])
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the text form names the deepest point; negative coordinates need no '='
    code, stdout, err = run_cli("section", session, "--from", f"{p0[0]:.2f},{p0[1]:.2f}",
                                "--to", f"{p1[0]:.2f},{p1[1]:.2f}")
    assert code == 0 and f"deepest {deep['depth_mm']:.2f} +- " in stdout, (stdout, err)


def test_section_command_errors(demo, run_cli, tmp_path):
    session = demo[0]
    ends = ("--from", "-700,1400", "--to", "-100,1400")
    code, _, err = run_cli("section", session, *ends, "--png", tmp_path / "no" / "s.png")
    assert code == 2 and "does not exist" in err and "--parents" in err
    assert not (tmp_path / "no").exists()
    code, _, err = run_cli("section", session, *ends, "--csv", tmp_path / "a" / "b.csv",
                           "--parents")
    assert code == 0, err
    assert (tmp_path / "a" / "b.csv").is_file()
    code, _, err = run_cli("section", session, *ends, "--frame", "rover")
    assert code == 2 and "no rover frame" in err and "--frame camera" in err
    assert len(err.strip().splitlines()) == 1
    code, _, err = run_cli("section", session, "--from", "1,2,3", "--to", "0,0")
    assert code == 2 and "expected X,Y in mm" in err
    code, _, err = run_cli("section", session, "--from", "0,90000", "--to", "100,90000")
    assert code == 2 and "no measured point within the slab" in err
    stale = tmp_path / "stale"
    shutil.copytree(session, stale, ignore=shutil.ignore_patterns("ground_truth", "debug"))
    (stale / "session.toml").write_text("[reconstruct]\nprofile_step_mm = 40.0\n")
    code, _, err = run_cli("section", stale, *ends)
    assert code == 2 and "outputs missing or stale" in err


def test_section_command_in_the_rover_frame(demo, run_cli, monkeypatch):
    """--frame rover takes the session's rover pose (lunarviz.las_io.session_rover_pose, as
    export-cloud does; here a pose whose z is the ground's down): the same line given in rover
    X, Y reads the same deepest point as in the camera frame."""
    from lunarviz import las_io

    session, data, out, prs, relief = demo
    n = out.plane.normal
    e1, e2 = out.plane.basis()
    x = (e1 - e2) / math.sqrt(2)
    R = np.stack([x, np.cross(-n, x), -n])
    t = np.array([500.0, 20.0, -1500.0])
    monkeypatch.setattr(las_io, "session_rover_pose", lambda s, rep: ("ROVER_NAV_FRAME", (R, t)))
    s, p0, p1 = lines_across(prs, out.plane, 0.0, 2500.0)[5]

    def rover(q):
        return (R @ (-out.plane.offset_mm * n + q[0] * e1 + q[1] * e2) + t)[:2]

    runs = []
    for frame, a, b in (("camera", p0, p1), ("rover", rover(p0), rover(p1))):
        code, stdout, err = run_cli("section", session, "--frame", frame, "--json",
                                    "--from", f"{a[0]:.4f},{a[1]:.4f}",
                                    "--to", f"{b[0]:.4f},{b[1]:.4f}")
        assert code == 0, err
        runs.append(json.loads(stdout))
    cam, rov = runs
    assert rov["frame"] == "rover" and rov["n_points"] == cam["n_points"] > 100
    assert rov["deepest"]["depth_mm"] == pytest.approx(cam["deepest"]["depth_mm"], abs=2e-3)
    assert rov["deepest"]["xy_mm"] == pytest.approx(list(rover(cam["deepest"]["xy_mm"])),
                                                    abs=0.05)


def test_two_picked_points():
    """Issue 23 part 2's two-click measurement: on a tilted ground, a point 300 mm along the
    ground and 12 mm above it: distance sqrt(300^2 + 12^2), height 12, horizontal 300."""
    from lunarviz.ground.distance import distance

    rec = _synthetic()
    n = rec.plane.normal
    e1, e2 = rec.plane.basis()
    a = -rec.plane.offset_mm * n + 10 * e1 + 1200 * e2
    b = a + 300 * (0.6 * e1 + 0.8 * e2) + 12 * n
    d = distance(a, b, 3 * n)
    assert d.distance_mm == pytest.approx(math.hypot(300, 12), abs=1e-9)
    assert d.height_mm == pytest.approx(12.0, abs=1e-9)
    assert d.horizontal_mm == pytest.approx(300.0, abs=1e-9)
    assert distance(b, a, n).height_mm == pytest.approx(-12.0, abs=1e-9)
    with pytest.raises(GeometryError):
        distance(a, [np.nan, 0, 0], n)
