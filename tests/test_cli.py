"""The command line, in-process: --version/--help everywhere, hardness, bad input -> exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from lunarviz.cli import build_parser


def subcommands():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_version_and_help(run_cli):
    code, out, _ = run_cli("--version")
    assert code == 0 and out.startswith("lunarviz ")
    for name in subcommands():
        code, out, _ = run_cli(name, "--help")
        assert code == 0 and "usage: lunarviz" in out, name
        code, out, _ = run_cli(name, "--version")
        assert code == 0 and "lunarviz" in out, name
    assert {"hardness", "fit-soil"} <= set(subcommands())


def test_hardness_json_sample_13(run_cli):
    code, out, err = run_cli("hardness", "5.8237", "--neighbours", "5.3052", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["mean_depth_mm"] == pytest.approx(5.5644, abs=1e-4)
    assert d["condition"] == "j"
    assert d["states"] == ["relatively_compacted", "compacted"]
    assert set(d["hardness_kgcm2"]) == set(d["states"]) == set(d["hardness_kpa"])
    for s in d["states"]:
        assert d["hardness_kpa"][s] == pytest.approx(d["hardness_kgcm2"][s] * 98.0665)
    assert "overlap_rule" in d["flags"]


def test_hardness_plain_and_given_state(run_cli):
    code, out, _ = run_cli("hardness", "21.6339")
    assert code == 0 and "0.7124 kg/cm^2" in out and "loose" in out
    code, out, _ = run_cli("hardness", "10", "--state", "compacted", "--json")
    d = json.loads(out)
    assert d["states"] == ["compacted"] and d["hardness_kgcm2"]["compacted"] == pytest.approx(
        1.35901
    )
    code, out, _ = run_cli("hardness", "30", "--json")
    assert "hardness_extrapolated" in json.loads(out)["flags"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["hardness", "nan"], "not a finite number"),
        (["hardness", "--", "-1"], "negative"),
        (["hardness", "abc"], "not a number"),
        (["hardness", "5", "--state", "muddy"], "unknown state 'muddy'"),
        (["hardness", "5", "--neighbours", "5,x"], "not a number"),
        (["hardness", "5", "--model", "/nonexistent/model.toml"], "not found"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(run_cli, args, needle):
    code, out, err = run_cli(*args)
    assert code == 2
    assert needle in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_malformed_model_file(run_cli, tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("[[states]\nname=")
    code, _, err = run_cli("hardness", "5", "--model", f)
    assert code == 2 and str(f) in err and "TOML" in err
    assert len(err.strip().splitlines()) == 1


def test_console_script_runs_as_a_process():
    p = subprocess.run(
        [sys.executable, "-m", "lunarviz", "hardness", "9", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["condition"] == "i"
    p = subprocess.run(
        [sys.executable, "-m", "lunarviz", "hardness", "inf"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and p.stderr.count("\n") == 1
