"""What a newcomer tripped over (issue 22): each item's failure, reproduced against truth.

Item 2: absurd depths are refused like negative ones, no numpy warning reaches a user, and the
flags of a judged depth never contradict each other (over a grid of depths and mean depths,
huge and tiny ones included).
"""

from __future__ import annotations

import itertools
import json
import warnings

import numpy as np
import pytest

from lunarviz.soil import model as sm

# ------------------------------------------------------------------ item 2: absurd inputs

ABSURD = ["1e308", "600", "275.5", "1e30"]  # beyond 10 x 27.5 mm: not a rut depth


@pytest.mark.parametrize("depth", ABSURD)
def test_hardness_refuses_implausible_depth(run_cli, depth):
    for args in (["hardness", depth], ["hardness", depth, "--json"],
                 ["hardness", depth, "--state", "loose"]):
        code, out, err = run_cli(*args)
        assert code == 2 and out == "", (args, out)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("lunarviz hardness: error: depth ")
        assert "implausible" in lines[0] and "275 mm" in lines[0], lines[0]
        assert len(lines[0]) < 200, lines[0]  # no 310-digit number echoed back


@pytest.mark.parametrize("nb", ["1e308", "600", "5,1e30"])
def test_hardness_refuses_implausible_neighbour(run_cli, nb):
    code, out, err = run_cli("hardness", "5.8", "--neighbours", nb)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "neighbour depth" in lines[0] and "implausible" in lines[0]


def test_hardness_at_the_limits_is_judged(run_cli):
    # 275 mm is the last plausible depth (10 x 27.5): loose, extrapolated, hardness withheld
    code, out, err = run_cli("hardness", "275", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["states"] == ["loose"] and d["hardness_kgcm2"] == {"loose": None}
    assert set(d["flags"]) == {"state_extrapolated", "hardness_extrapolated",
                               "hardness_withheld"}
    # a tiny depth is a depth of 0 mm: compacted, the fit's negative value clamped to 0
    code, out, err = run_cli("hardness", "1e-300", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["states"] == ["compacted"] and d["hardness_kgcm2"] == {"compacted": 0.0}
    assert "hardness_clamped_to_zero" in d["flags"]


def test_hardness_neighbours_far_below_band_no_contradiction(run_cli):
    # 5.8 mm with a 100 mm neighbour: x = 52.9 mm, outside both candidates; the firmer side's
    # polynomial is negative there but hardness is not withheld below 55 mm
    code, out, err = run_cli("hardness", "5.8", "--neighbours", "100", "--json")
    assert code == 0 and err == ""
    d = json.loads(out)
    assert d["mean_depth_mm"] == pytest.approx(52.9)
    assert "mean_outside_candidates" in d["flags"]
    assert not {"hardness_clamped_to_zero", "hardness_withheld"} <= set(d["flags"])
    # 5.8 mm with 250 mm: x = 127.9 mm, withheld, and so NOT clamped (the 600 case)
    code, out, err = run_cli("hardness", "5.8", "--neighbours", "250", "--json")
    assert code == 0 and err == ""
    d = json.loads(out)
    assert d["hardness_kgcm2"] == {"relatively_compacted": None}
    assert "hardness_withheld" in d["flags"] and "hardness_clamped_to_zero" not in d["flags"]


def test_hardness_given_state_withheld_not_clamped(run_cli):
    # relatively compacted's polynomial is negative far out; at 100 mm withheld, not 0
    assert sm.load_model().hardness_kgcm2("relatively_compacted", 100.0) < 0
    code, out, err = run_cli("hardness", "100", "--state", "relatively_compacted", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["hardness_kgcm2"] == {"relatively_compacted": None}
    assert set(d["flags"]) == {"hardness_extrapolated", "hardness_withheld", "state_given"}
    code, out, _ = run_cli("hardness", "100", "--state", "relatively_compacted")
    assert "withheld" in out and "0.0000 kg/cm^2" not in out


DEPTHS = [-1e308, -60.0, -50.0, -1e-300, 0.0, 1e-300, 1.0, 2.0, 5.5, 5.8, 6.0, 7.0, 8.0, 9.0,
          9.5, 12.0, 20.0, 27.5, 30.0, 55.0, 56.0, 100.0, 275.0, 276.0, 1e30, 1e308,
          np.nan, np.inf, -np.inf]


def _contradictions(flags: set[str], states: list[str], condition: str,
                    hardness: np.ndarray) -> list[str]:
    bad = []
    nothing = {"invalid_depth", "depth_implausible"}
    if flags & nothing and (flags - (flags & nothing) or len(flags & nothing) > 1):
        bad.append("nothing judged, yet other flags")
    if flags & nothing and (states or condition):
        bad.append("nothing judged, yet a state")
    if not flags & nothing and not states:
        bad.append("no state and no reason")
    if {"hardness_clamped_to_zero", "hardness_withheld"} <= flags:
        bad.append("clamped and withheld")
    for f in ("no_neighbours", "mean_outside_candidates"):
        if f in flags and "overlap_rule" not in flags:
            bad.append(f"{f} without overlap_rule")
    if {"no_neighbours", "mean_outside_candidates"} <= flags:
        bad.append("no neighbours, yet a mean outside the candidates")
    if "hardness_withheld" in flags and ("hardness_extrapolated" not in flags
                                         or np.isfinite(hardness).any()):
        bad.append("withheld, yet a hardness or not extrapolated")
    if states and "hardness_withheld" not in flags and not np.isfinite(hardness).all():
        bad.append("a state without hardness and no reason")
    if "hardness_clamped_to_zero" in flags and not (hardness == 0).any():
        bad.append("clamped, yet no hardness of 0")
    return bad


def test_flags_never_contradict():
    model = sm.load_model()
    d = np.array([a for a, _ in itertools.product(DEPTHS, [None] + DEPTHS)])
    x = np.array([np.nan if b is None else b for _, b in itertools.product(DEPTHS,
                                                                             [None] + DEPTHS)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning would reach a user
        with np.errstate(all="raise"):
            given = sm.classify(d, model=model, mean_depth_mm=x)
            alone = sm.classify(d, model=model)
    bad = []
    for res in (given, alone):
        for i in range(len(res)):
            p = res.point(i)
            states = p["states"]
            hard = np.array([p["hardness_kgcm2"][s] for s in states], float)
            for why in _contradictions(set(p["flags"]), states, p["condition"], hard):
                bad.append(f"depth {d[i]!r} x {x[i]!r}: {why}: {p['flags']}")
    assert not bad, "\n".join(bad[:20]) + f"\n({len(bad)} in all)"
    # the grid reaches every flag, so the rules above were exercised
    seen = set().union(*(sm.flag_names(f) for f in np.concatenate([given.flags, alone.flags])))
    assert seen == set(sm.FLAG_NAMES.values())


def test_hardness_reported_no_overflow():
    model = sm.load_model()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        y, clamped, withheld = model.hardness_reported(
            np.arange(5).repeat(3), np.tile([1e308, -1e308, 100.0], 5))
    assert np.isnan(y[0::3]).all() and withheld[0::3].all() and not clamped[0::3].any()
    assert not clamped[withheld].any()


# ------------------------------------------------- item 6: documentation against the output


def test_demo_traverse_goes_loose_compacted_loose_as_documented():
    """docs/commands.md and demo-traverse --help promise "loose -> compacted -> loose"; with
    an even number of stations the triangle's top fell between two stations and compacted was
    never rendered (6 stations: loose -> natural -> relatively compacted -> natural -> loose)."""
    import itertools
    from pathlib import Path

    from lunarviz.batch.demo_traverse import state_sequence
    from lunarviz.commands.demo_traverse import DESCRIPTION

    docs = (Path(__file__).resolve().parents[1] / "docs" / "commands.md").read_text()
    promise = "loose -> compacted -> loose"
    assert promise in docs and promise in DESCRIPTION
    names = sm.load_model().state_names
    for n in range(3, 41):
        seq = state_sequence(n, len(names))
        runs = [k for k, _ in itertools.groupby(seq)]
        top = runs.index(max(runs))
        assert seq[0] == seq[-1] == 0 and max(seq) == len(names) - 1, (n, seq)
        assert seq == seq[::-1], (n, seq)
        assert runs[:top + 1] == sorted(runs[:top + 1]) and runs[top:] == sorted(
            runs[top:], reverse=True), (n, seq)  # up to compacted, then back


def test_state_legend_and_docs_table_say_the_same_depths():
    """The viewer's legend gave relatively compacted (d) as 5.5-9.5 mm and compacted (e) as
    2-6 mm, overlap bands included, while the docs' table of how depths are judged gives 6-8
    and 2-5.5 mm. Both now give the single-state zone and the overlap bands, from one function;
    this reads the docs' table and the legend and checks them against the model's ranges."""
    import re
    from pathlib import Path

    from lunarviz.viewer.overlays import state_classes
    from lunarviz.viewer.synthetic import synthetic_rut

    model = sm.load_model()
    zones = sm.state_zones(model)
    # truth from the paper's ranges: d alone 6-8, bands 5.5-6 and 8-9.5; e alone 2-5.5
    assert zones[model.index("relatively_compacted")] == ([(6.0, 8.0)], [(5.5, 6.0), (8.0, 9.5)])
    assert zones[model.index("compacted")] == ([(2.0, 5.5)], [(5.5, 6.0)])
    assert zones[model.index("relatively_loose")] == ([(12.0, 16.0)], [])
    design = (Path(__file__).resolve().parents[1] / "docs" / "design.md").read_text()
    rows = {m.group(1): (m.group(2), m.group(3)) for m in re.finditer(
        r"^\| ([a-z ]+) \| [\d.]+-[\d.]+ \| ([\d.-]+) \|\s*([\d. and-]*?)\s*\| [a-e] \|$", design,
        re.M)}
    assert len(rows) == model.n_states, rows
    legend = [label for label, _, _ in state_classes(synthetic_rut(500, seed=1).data)]
    for s, label in enumerate(model.labels):
        alone, shared = rows[label]
        assert alone == sm.zone_text(zones[s][0]) and shared.strip() == sm.zone_text(zones[s][1])
        want = f"{label} ({model.letters[s]}, {alone} mm" + (
            f"; overlap band{'s' * (' and ' in shared)} {shared.strip()} mm)" if shared.strip()
            else ")")
        assert want in legend, (want, legend)


def test_demo_summary_names_the_depression(run_cli, tmp_path, monkeypatch):
    """'demo --depression pothole' reported '2 tracks, 14 rut segments' and left the pothole
    out. The render is stubbed (15 s): the line is built from the scene's configuration."""
    from dataclasses import replace
    from types import SimpleNamespace

    from lunarviz.scenes import demo
    from lunarviz.scenes.config import SceneConfig

    cfg = replace(SceneConfig(), depression="pothole", depression_size_mm=(412.0, 377.0),
                  depression_depth_mm=40.0)
    seen = {}

    def fake_make_demo(out_dir, **kw):
        seen.update(kw)
        return SimpleNamespace(rig=SimpleNamespace(image_size=(259, 194)), timings_s={"x": 1.0},
                               scene=SimpleNamespace(tracks=[0, 1], segments=[0] * 14,
                                                     config=cfg))

    monkeypatch.setattr(demo, "make_demo", fake_make_demo)
    code, out, err = run_cli("demo", tmp_path / "d", "--depression", "pothole", "--scale", "0.1")
    assert code == 0, err
    assert seen["depression"] == "pothole"
    assert "2 tracks, 14 rut segments, a pothole 412 x 377 mm, 40 mm deep)" in out, out
    monkeypatch.setattr(demo, "make_demo", lambda out_dir, **kw: SimpleNamespace(
        rig=SimpleNamespace(image_size=(259, 194)), timings_s={"x": 1.0},
        scene=SimpleNamespace(tracks=[0, 1], segments=[0] * 14, config=SceneConfig())))
    code, out, _ = run_cli("demo", tmp_path / "e", "--scale", "0.1")
    assert "(259x194, 2 tracks, 14 rut segments) in" in out, out  # no depression: as before


@pytest.mark.parametrize("argv", [["demo-traverse", "out", "--stations", "abc"],
                                  ["demo", "out", "--views", "x"],
                                  ["hardness", "5", "--bogus"]])
def test_usage_errors_name_the_subcommand(run_cli, argv):
    """demo-traverse --stations abc said plain 'lunarviz: error:'; the errors raised in a
    command's run say 'lunarviz demo-traverse: error:'. argparse's now do too."""
    code, out, err = run_cli(*argv)
    assert code == 2 and out == ""
    assert err.strip().splitlines()[-1].startswith(f"lunarviz {argv[0]}: error: "), err


# ------------------------------------------------------- item 5: fit-soil for one state


def _one_state_readings(path):
    """Readings for the loose state only, on the paper's eq. 4 at 2.5-15 mm (exact)."""
    paper = sm.load_model()
    rows = ["state,depth_mm,hardness_kgcm2"]
    rows += [f"loose,{h},{float(paper.hardness_kgcm2('loose', h))!r}"
             for h in (2.5, 5.0, 7.5, 10.0, 12.5, 15.0)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_fit_soil_one_state_says_what_is_kept_and_ranges_are_per_state(run_cli, tmp_path):
    import lunarviz.verdict as V

    paper = sm.load_model()
    out = tmp_path / "one.toml"
    code, stdout, err = run_cli("fit-soil", _one_state_readings(tmp_path / "r.csv"), "-o", out,
                                "--degree", "4")
    assert code == 0, err
    assert "fitted: loose (calibrated 0-15 mm)" in stdout
    kept = [s for s in paper.state_names if s != "loose"]
    assert ("kept from paper: " + ", ".join(f"{s} (calibrated 0-27.5 mm)" for s in kept)
            in stdout), stdout
    m = sm.load_model(out)
    assert m.calibrated_mm("loose") == (0.0, 15.0)
    assert all(m.calibrated_mm(s) == (0.0, 27.5) for s in kept)
    assert tuple(m.calibrated_depth_mm) == (0.0, 27.5)  # the span of the states' ranges
    # kept fits are the paper's, and judged against the paper's range: relatively loose at
    # 15.5 mm is inside it (the whole model was 0-15 mm before: flagged extrapolated)
    r = sm.classify([15.5, 20.0, 31.0], model=m)
    got = [sm.flag_names(f) for f in r.flags]
    assert "hardness_extrapolated" not in got[0]
    assert r.hardness_kgcm2[0, m.index("relatively_loose")] == pytest.approx(
        float(paper.hardness_kgcm2("relatively_loose", 15.5)))
    assert "hardness_extrapolated" in got[1]  # loose beyond its own 15 mm
    assert "hardness_withheld" in got[2]  # loose beyond 2 x 15 mm
    # a kept state is not withheld at 40 mm (2 x 27.5 = 55 mm is its limit; was 2 x 15)
    code, stdout, _ = run_cli("hardness", "40", "--state", "natural", "--model", out, "--json")
    d = json.loads(stdout)
    assert d["hardness_kgcm2"]["natural"] == pytest.approx(
        float(paper.hardness_kgcm2("natural", 40.0)))
    assert "hardness_withheld" not in d["flags"]
    # the verdict's figure reads each point's state's range: 20 mm loose is outside 0-15
    codes = r.state_code[:2]
    f = V.depth_figures([15.5, 20.0], m, state_code=codes)
    assert f["depth_outside_calibrated_fraction"] == 0.5
    assert V.depth_figures([15.5, 20.0], m)["depth_outside_calibrated_fraction"] == 0.0


def test_paper_model_unchanged_by_per_state_ranges():
    paper = sm.load_model()
    assert paper.state_calibrated_mm is None
    assert all(paper.calibrated_mm(s) == (0.0, 27.5) for s in paper.state_names)
    from lunarviz.soil import fit

    again = sm.model_from_dict(fit.model_to_dict(paper))
    assert again.state_calibrated_mm is None and tuple(again.calibrated_depth_mm) == (0.0, 27.5)


# ------------------------------------------------------- item 7: a killed batch worker

KILLED_WORKER_SCRIPT = '''
import os, signal, time
from lunarviz.batch import runner
from lunarviz.progress import bar

def task():
    runner.session_task("/nonexistent-traverse", "s")  # a batch's task (refused: no session)
    with bar(1, "x"):  # the bar reconstruct opens in every task
        pass
    return os.getpid()

if __name__ == "__main__":
    client, cluster = runner._connect(None, 1, None, 1, 10.0)  # lunarviz batch's cluster
    try:
        pid = client.submit(task, pure=False).result()
        os.kill(pid, signal.SIGKILL)
        new, deadline = pid, time.monotonic() + 90
        while new == pid and time.monotonic() < deadline:  # the nanny starts another
            try:
                new = client.submit(os.getpid, pure=False).result(timeout=5)
            except Exception:
                time.sleep(0.2)
        print("restarted" if new != pid else "not restarted", flush=True)
    finally:
        client.close()
        cluster.close()
'''


def test_killed_batch_worker_leaks_nothing(tmp_path):
    """A batch whose worker was SIGKILLed ended with Python's 'resource_tracker: There appear to
    be 1 leaked semaphore objects' (tqdm's multiprocessing lock, made by the first progress
    bar of the killed worker). The real cluster of lunarviz batch, in a process of its own:
    the tracker speaks when that process ends."""
    import os
    import subprocess
    import sys

    script = tmp_path / "killed_worker.py"
    script.write_text(KILLED_WORKER_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "LUNARVIZ_PROGRESS"}
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=180, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "restarted", r.stdout + r.stderr
    assert "leaked" not in r.stderr and "resource_tracker" not in r.stderr, r.stderr
    assert r.stderr.strip() == "", r.stderr  # nothing printed at all


# ------------------------------------------------------------- item 1: flags forgotten


class _NoServe:
    """Stands in for the viewer app: serve reaches it, nothing listens."""

    served: list = []

    def __init__(self, data, host="127.0.0.1", port=8080, **kw):
        self.data, self.url = data, f"http://{host}:{port}"

    def start(self):
        _NoServe.served.append(self.data)
        return self

    def serve_forever(self):
        return None


def _report(session_dir):
    return json.loads((session_dir / "output" / "report.json").read_text())


def test_outputs_made_with_flags_are_kept_by_every_reader(run_cli, tmp_path, monkeypatch):
    """After 'reconstruct S --method sparse', profile said 'outputs missing or stale' and
    serve silently redid a dense reconstruction over the sparse one. report.json now records
    made_with; profile, serve and batch read the outputs with it; serve says when it must
    redo a stale result and redoes it as it was made; reconstruct without the flag says it
    replaces the result."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent / "robustness"))
    import inputs  # noqa: E402  (tests/robustness/inputs.py: the tiny calibrated session)

    from lunarviz.batch.runner import session_task
    from lunarviz.reconstruct import fingerprint, is_fresh, made_with_text, output_config
    from lunarviz.session import open_session
    from lunarviz.viewer import app as viewer_app

    s = inputs.tiny_session(tmp_path / "trav" / "s")
    code, out, err = run_cli("reconstruct", s, "--method", "sparse")
    assert code == 0, err
    rep = _report(s)
    assert rep["method"] == "sparse" and rep["made_with"] == {"method": "sparse"}
    assert made_with_text(rep["made_with"]) == "--method sparse"
    cfg = output_config(open_session(s))
    assert cfg.method == "sparse" and is_fresh(open_session(s), fingerprint(open_session(s), cfg))
    mtime = (s / "output" / "report.json").stat().st_mtime_ns
    # profile reads them (the tiny session has no rut: the error is about the rut, not 'stale')
    code, _, err = run_cli("profile", s, "--rut", "1", "--at", "0")
    assert code == 2 and "stale" not in err and "no such rut" in err, err
    # batch skips them as fresh (in-process: the task a worker runs); not redone
    res = session_task(str(tmp_path / "trav"), "s")
    assert res["status"] != "done" and res["fingerprint"] == rep["fingerprint"], res
    assert (s / "output" / "report.json").stat().st_mtime_ns == mtime
    # serve opens them as they are: nothing said, nothing redone
    monkeypatch.setattr(viewer_app, "ViewerApp", _NoServe)
    code, out, err = run_cli("serve", s, "--port", "0")
    assert code == 0 and "reconstructing" not in err, err
    assert (s / "output" / "report.json").stat().st_mtime_ns == mtime
    # session.toml edited: stale; serve says so and redoes it sparse, as it was made
    (s / "session.toml").write_text("# a comment changes the file's digest\n")
    code, out, err = run_cli("serve", s, "--port", "0")
    assert code == 0, err
    assert "out of date" in err and "reconstructing it with --method sparse, as it was made" \
        in err, err
    rep2 = _report(s)
    assert rep2["method"] == "sparse" and rep2["made_with"] == {"method": "sparse"}
    assert rep2["fingerprint"] != rep["fingerprint"]
    # a plain reconstruct replaces it with the session's own settings, and says so
    code, out, err = run_cli("reconstruct", s)
    assert code == 0
    assert "was made with --method sparse: replacing it with the session's own settings" in err
    assert _report(s)["method"] == "dense" and _report(s)["made_with"] == {}


# ------------------------------------------------- item 3: a profile with no numbers


def _ground(n=20000, seed=0, half=400.0, length=1000.0, depth_at=None):
    """Points on the plane z = 0 (normal +z, travel along +y), depth below it from
    ``depth_at(x, y)`` (mm), exact (no noise)."""
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-half, half, n), rng.uniform(-100.0, length + 100.0, n)
    d = np.zeros(n) if depth_at is None else depth_at(x, y)
    return np.column_stack([x, y, -d]), d


def test_profile_sections_say_why_they_have_no_floor():
    """'profile S --rut 3 --at 0' on a reported crater printed 'floor depth - +- - mm' and a
    JSON of nulls. A section without a floor depth now says why; one with a floor has the
    truth's depth and no reason."""
    from lunarviz.ground.plane import Plane
    from lunarviz.ground.profiles import RutLine, rut_profiles, section_text

    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0, None, 0.0, 0, 0.0)
    line = np.array([[0.0, 0.0, 0.0], [0.0, 1000.0, 0.0]])

    def one(pts, depth, rut, ids=None):
        ids = np.full(len(pts), rut.id) if ids is None else ids
        (pr,) = rut_profiles(pts, depth, np.full(len(pts), 0.1), ids, plane, [rut], 50.0,
                             states=False)
        return pr.sections[len(pr.sections) // 2]

    # a track 150 mm wide and 8 mm deep: its floor, no reason
    pts, d = _ground(depth_at=lambda x, y: np.where(np.abs(x) < 75, 8.0, 0.0))
    sec = one(pts, d, RutLine(1, "track", line, 150.0))
    assert sec.floor_depth_mm == pytest.approx(8.0, abs=1e-6) and sec.no_floor == ""
    assert sec.as_dict()["no_floor"] is None
    # a crater 1.2 m across, 20 mm deep: no half-depth crossing within the section
    pts, d = _ground(depth_at=lambda x, y: np.clip(20.0 * (1 - (x**2 + (y - 500) ** 2)
                                                           / 600.0**2), 0, None))
    crater = RutLine(3, "depression", np.array([[0.0, 500.0, 0.0]]), float("nan"))
    sec = one(pts, d, crater)
    assert not np.isfinite(sec.floor_depth_mm)
    assert sec.no_floor.startswith("rut 3 is a depression, not a track") \
        and "does not rise back to half its depth" in sec.no_floor, sec.no_floor
    text = section_text(sec)
    assert "floor depth - +- - mm" in text and f"no floor depth: {sec.no_floor}" in text
    assert sec.as_dict()["no_floor"] == sec.no_floor
    # flat ground: nothing below the plane
    pts, d = _ground()
    sec = one(pts, d, RutLine(2, "track", line, 150.0))
    assert "nothing below the ground" in sec.no_floor, sec.no_floor
    # a rut of 5 points: too few
    pts, d = _ground(n=5)
    (pr,) = rut_profiles(pts, d, np.full(5, 0.1), np.ones(5, int), plane,
                         [RutLine(4, "track", line, 150.0)], 50.0, states=False)
    assert all(s.no_floor.startswith("only") and "points in the section (10 needed)"
               in s.no_floor for s in pr.sections)


def test_viewer_profile_panel_says_why():
    from lunarviz.ground.profiles import RutProfile, Section
    from lunarviz.viewer.profiles_panel import _section_markdown
    from lunarviz.viewer.synthetic import synthetic_rut

    nan3 = np.full(3, np.nan)
    sec = Section(3, 25.0, np.zeros(3), np.array([0, 1.0, 0]), np.array([1.0, 0, 0]), 0.0,
                  nan3, np.zeros(3, int), nan3, nan3, 4, no_floor="only 4 points in the "
                  "section (10 needed)")
    md = _section_markdown(RutProfile(3, "depression", 50.0, 50.0, (sec,)), sec, 25.0,
                           synthetic_rut(200, seed=1).data)
    assert "floor depth: **n/a ± n/a mm**" in md
    assert "no floor depth: only 4 points in the section (10 needed)" in md
