"""A wheel that works (issue 12, part 2): ``pip install .`` (not editable) into a fresh venv gives
a ``lunarviz serve`` that opens the bundled demo from package data, and writes its outputs into
the user's data folder, not into the package.

The wheel is built from a copy of the work tree (pip's build isolation fetches setuptools and
wheel from PyPI, or its cache). The fresh venv gets the dependencies from the test's own
environment through a ``.pth`` line (no download of numpy/open3d/viser): its own site-packages
comes first, so ``import lunarviz`` is the wheel's, and the run is outside the repository with
no PYTHONPATH.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import urllib.request
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SKIP_DIRS = {".venv", ".git", "build", "__pycache__", ".pytest_cache", ".ruff_cache"}

# builds a wheel and a venv: ~10 s here with pip's cache warm, more when PyPI is fetched
pytestmark = pytest.mark.slow


def _copy_tree(dst: Path) -> Path:
    def ignore(d, names):
        rel = Path(d).relative_to(REPO)
        return [n for n in names if n in SKIP_DIRS or n.endswith(".egg-info")
                or (rel == Path("bench") and n == "out")]

    shutil.copytree(REPO, dst, symlinks=True, ignore=ignore)
    return dst


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, environment, user data folder, site-packages) of a fresh venv holding
    only the wheel built from this tree."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = _copy_tree(tmp / "src")
    # a stale output/ in the source tree (a checkout's old demo runs) must not be shipped
    (src / "assets" / "demo" / "output").mkdir(exist_ok=True)
    (src / "assets" / "demo" / "output" / "cloud.ply").write_text("stale")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--disable-pip-version-check",
          "-q", "-w", tmp / "dist", src], cwd=tmp, env=env)
    wheels = list((tmp / "dist").glob("lunarviz-*.whl"))
    assert len(wheels) == 1, wheels
    names = zipfile.ZipFile(wheels[0]).namelist()
    for f in ("left.png", "right.png", "calibration.yaml", "ground_truth/scene.json"):
        assert f"lunarviz/data/demo/{f}" in names, f
    assert not [n for n in names if "/output/" in n], "the wheel ships a demo output/"

    # a venv without its own pip (ensurepip's copy of pip into it was ~7 of the fixture's 16 s):
    # the test environment's pip installs the wheel into it (``pip --python``: pip runs under
    # the venv's interpreter and installs into its site-packages, as the venv's own pip would)
    _run([sys.executable, "-m", "venv", "--without-pip", tmp / "venv"])
    py = tmp / "venv" / ("Scripts" if os.name == "nt" else "bin") / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
                .stdout.strip())
    (site / "_lunarviz_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps",
          "--no-index", "--disable-pip-version-check", wheels[0]])
    env["LUNARVIZ_DATA_DIR"] = str(tmp / "user data")
    env["LUNARVIZ_PROGRESS"] = "0"
    return py, env, tmp / "user data", site


def test_installed_package_is_the_wheel_and_finds_its_demo(installed):
    py, env, user, site = installed
    code = (
        "import json, lunarviz; from lunarviz.userdata import bundled_demo_source;"
        "from lunarviz.viewer.data import open_any;"
        "d = open_any(None);"
        "print(json.dumps({'module': lunarviz.__file__, 'source': str(bundled_demo_source()),"
        " 'session': d.source, 'exports': str(d.exports_dir), 'points': len(d)}))"
    )
    r = _run([py, "-c", code], env=env, cwd=user.parent)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(got["module"]).is_relative_to(site), got  # not the source tree
    assert Path(got["source"]) == site / "lunarviz" / "data" / "demo"
    assert Path(got["session"]) == user / "demo" and got["points"] > 1000
    assert Path(got["exports"]) == user / "demo" / "output" / "exports"
    assert (user / "demo" / "output" / "cloud.ply").is_file()
    assert not (site / "lunarviz" / "data" / "demo" / "output").exists()  # package untouched


def test_installed_serve_help_and_serves_the_demo(installed):
    py, env, user, site = installed
    exe = py.parent / "lunarviz"
    r = _run([exe, "serve", "--help"], env=env, cwd=user.parent)
    assert "usage: lunarviz serve" in r.stdout
    p = subprocess.Popen([exe, "serve", "--port", "0"], env=env, cwd=user.parent,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        for line in p.stdout:  # viser's banner first, then ours
            if line.startswith("lunarviz serve:"):
                break
        assert line.startswith("lunarviz serve:"), (line, p.stderr.read() if p.poll() else "")
        assert f"{user / 'demo'} (" in line
        url = line.split(" at ")[1].split()[0]
        page = urllib.request.urlopen(url, timeout=30).read()
        assert b"<html" in page.lower()
    finally:
        p.terminate()
        p.communicate(timeout=30)
