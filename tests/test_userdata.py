"""The user's data folder: the bundled demo is served from a writable copy there, and a
read-only session's outputs go there (issue 12, part 2). The wheel test is in test_wheel.py."""

from __future__ import annotations

import json

import pytest

from lunarviz import session as S
from lunarviz import userdata as U


@pytest.fixture
def data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(U.ENV, str(tmp_path / "user"))
    return tmp_path / "user"


def test_data_dir_follows_env_and_xdg(tmp_path, monkeypatch):
    monkeypatch.setenv(U.ENV, str(tmp_path / "x"))
    assert U.data_dir() == tmp_path / "x"
    monkeypatch.delenv(U.ENV)
    monkeypatch.setattr(U.sys, "platform", "linux")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert U.data_dir() == tmp_path / "xdg" / "lunarviz"
    monkeypatch.delenv("XDG_DATA_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert U.data_dir() == tmp_path / "home" / ".local" / "share" / "lunarviz"


def test_demo_copy_is_made_kept_and_brought_up_to_date(data_dir):
    src = U.bundled_demo_source()
    names = {n for n, _ in U._files(src)}
    assert {"left.png", "right.png", "calibration.yaml", "ground_truth/scene.json"} <= names
    assert not any(n.startswith("output/") for n in names)
    dst = U.demo_session()
    assert dst == data_dir / "demo"
    assert (dst / "left.png").read_bytes() == (src / "left.png").read_bytes()
    assert S.open_session(dst).calibration == dst / "calibration.yaml"
    # outputs, the user's own files and unchanged inputs survive a second call
    (dst / "output").mkdir()
    (dst / "output" / "cloud.ply").write_text("kept")
    (dst / "notes.txt").write_text("mine")
    mtime = (dst / "right.png").stat().st_mtime_ns
    (dst / "left.png").write_bytes(b"damaged")  # a changed input is restored
    manifest = json.loads((dst / U.MANIFEST).read_text())
    manifest["ground_truth/old.json"] = "0" * 64  # shipped by an older version: removed
    (dst / "ground_truth" / "old.json").write_text("{}")
    (dst / U.MANIFEST).write_text(json.dumps(manifest))
    assert U.demo_session() == dst
    assert (dst / "left.png").read_bytes() == (src / "left.png").read_bytes()
    assert (dst / "right.png").stat().st_mtime_ns == mtime
    assert (dst / "output" / "cloud.ply").read_text() == "kept"
    assert (dst / "notes.txt").read_text() == "mine"
    assert not (dst / "ground_truth" / "old.json").exists()


def test_demo_copy_in_an_unwritable_place_is_one_line_error(tmp_path, monkeypatch):
    from lunarviz.errors import LunarvizError

    (tmp_path / "file").write_text("")
    monkeypatch.setenv(U.ENV, str(tmp_path / "file" / "sub"))  # a file where a folder must be
    with pytest.raises(LunarvizError, match="cannot write here"):
        U.demo_session()


def test_read_only_session_writes_to_the_data_folder(data_dir, monkeypatch):
    src = U.demo_session()
    assert S.open_session(src).output == src / "output"  # writable: the usual place
    monkeypatch.setattr(S, "_writable", lambda out: False)  # as root, chmod cannot show it
    s = S.open_session(src)
    assert s.output == U.session_output(src)
    assert s.output.is_relative_to(data_dir / "sessions") and s.output.name == "output"
    assert s.exports == s.output / "exports" and s.debug == s.output / "debug"
    assert U.session_output(src) != U.session_output(data_dir)  # folders kept apart


def test_writable_check(tmp_path):
    assert S._writable(tmp_path / "output")  # can be created
    (tmp_path / "output").mkdir()
    assert S._writable(tmp_path / "output")
