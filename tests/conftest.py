"""Shared fixtures. Every file a test reads lies inside the repository: real data sets (each with
its README, licence and SHA256SUMS) are in ``tests/data/``; nothing here looks outside the repo."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from filelock import FileLock

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = REPO / "tests" / "data"

os.environ.setdefault("LUNARVIZ_PROGRESS", "0")

#: Test files by the time they take, longest first (docs/measured.md, 'Suite time'), run first
#: so that the two xdist workers (pyproject's addopts: ``-n 2 --dist loadfile``, one file per
#: worker, the next file to the first worker free) end together instead of one of them
#: finishing a long file alone at the end. test_viewer_traverse.py comes well after
#: test_traverse_demo.py: both use the run's one batched traverse (built by the first to ask;
#: the other waits for it).
LONG_FILES = (
    "test_rutfind.py", "test_viewer_load.py", "test_viewer_browser.py", "test_traverse_demo.py",
    "test_demo_scenes.py", "test_batch.py", "test_docs_examples.py", "test_wide_ruts.py",
    "test_rectify_weak.py", "test_rut.py", "test_reconstruct.py", "test_reconstruct_distort.py",
    "test_viewer_measure.py", "test_wheel.py", "test_rim.py", "test_robustness.py",
    "test_demo_chessboard.py", "test_profiles.py", "test_demo.py",
    "test_docs_examples_traverse.py", "test_rover_session.py", "test_dense.py",
    "test_calibrate_rendered.py", "test_inject.py", "test_surface_context.py", "test_rocks.py",
    "test_infill.py", "test_slip.py", "test_viewer_traverse.py", "test_terramechanics_soil.py",
    "test_demo_terrain.py", "test_viewer_levels.py", "test_viewer_profiles.py", "test_sigma.py",
    "test_rectify.py", "test_annotations.py",
)


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    """A run of one test file (``pytest tests/test_x.py -k y``) stays in this process: with
    ``--dist loadfile`` a second worker would get nothing and only cost its start. An explicit
    ``-n``/``--dist`` on the command line is obeyed."""
    if os.environ.get("PYTEST_XDIST_WORKER") or not config.pluginmanager.hasplugin("xdist"):
        return
    given = config.invocation_params.args
    if any(a.startswith(("-n", "--numprocesses", "--dist", "-d")) for a in given):
        return
    files = {str(a).split("::")[0] for a in config.args}
    if len(files) == 1 and files.pop().endswith(".py"):
        config.option.numprocesses, config.option.dist, config.option.tx = 0, "no", []


def pytest_collection_modifyitems(config, items):
    """Under xdist, the files of ``LONG_FILES`` first (in that order), the rest as collected;
    the order inside a file is kept. A plain run keeps pytest's order."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))  # stable


def pytest_runtest_logreport(report):
    """With ``LUNARVIZ_TEST_TIMES=FILE`` set, every setup/call/teardown appends one JSON line
    to FILE (the worker, the item, the phase, its seconds and when it ended): the per-file and
    per-worker sums that balance the run (docs/measured.md, 'Suite time'). Written where the
    item ran, not again by the xdist controller."""
    path = os.environ.get("LUNARVIZ_TEST_TIMES")
    if not path or hasattr(report, "node"):  # report.node: the controller's copy
        return
    row = dict(worker=os.environ.get("PYTEST_XDIST_WORKER", "-"), nodeid=report.nodeid,
               when=report.when, s=round(report.duration, 3), end=round(time.time(), 1))
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")


def shared_dir(tmp_path_factory, name: str, build) -> Path:
    """A folder made once per test run by ``build(folder)``, shared by the xdist workers.

    Under xdist every worker has its own base temp (``.../pytest-N/popen-gwK``) and its own
    session fixtures; the first worker to ask builds the folder under the run's common parent,
    holding a file lock, and the others wait and reuse it (pytest-xdist's documented pattern).
    Without xdist it is a fresh ``tmp_path_factory`` folder. Treat it as read-only: copy it
    before writing into it.
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        folder = tmp_path_factory.mktemp(name)
        build(folder)
        return folder
    folder = tmp_path_factory.getbasetemp().parent / f"shared-{name}"
    with FileLock(f"{folder}.lock"):
        done = folder / ".built"
        if not done.exists():
            if folder.exists():  # a worker that died half-way
                shutil.rmtree(folder)
            folder.mkdir()
            build(folder)
            done.touch()
    return folder


def shared_demo(tmp_path_factory, name: str, result: bool = False, **kw) -> Path:
    """``make_demo(folder / "s", **kw)`` in a folder made once per test run (:func:`shared_dir`):
    test files that need the same scene ask for it by the same ``name`` and ``kw`` and share
    one render (one per run, not one per file). With ``result`` its
    :class:`~lunarviz.scenes.demo.DemoResult` (scene and cameras too) is pickled beside the
    session as ``result.pickle`` for the other xdist worker (:func:`unpickle`). Returns the
    folder; the session is ``folder / "s"``. Read-only: copy it before writing into it."""
    import pickle

    def build(folder: Path) -> None:
        from lunarviz.scenes.demo import make_demo

        res = make_demo(folder / "s", **kw)
        if result:
            (folder / "result.pickle").write_bytes(pickle.dumps(res, protocol=5))

    return shared_dir(tmp_path_factory, name, build)


def unpickle(path: Path):
    """The object a :func:`shared_demo` build pickled (each test module its own copy, freed
    with the module's fixtures instead of held for the whole run)."""
    import pickle

    return pickle.loads(Path(path).read_bytes())


@pytest.fixture(scope="session")
def _demo_seed5_020(tmp_path_factory) -> Path:
    return shared_demo(tmp_path_factory, "demo_seed5_020", result=True, seed=5, scale=0.2)


@pytest.fixture(scope="module")
def demo_seed5_020(_demo_seed5_020):
    """The demo of seed 5 at scale 0.2 (its DemoResult; ``.root`` the session), rendered once
    per run: test_demo's plain scene (its files are checked byte for byte against the
    original scene's) and test_batch's stations."""
    res = unpickle(_demo_seed5_020 / "result.pickle")
    assert Path(res.root) == _demo_seed5_020 / "s", (res.root, _demo_seed5_020)
    return res


@pytest.fixture(scope="session")
def demo_seed5_025(tmp_path_factory) -> Path:
    """The demo of seed 5 at scale 0.25 (a seed the defaults were not tuned on; tuning used
    0-2 at 0.25), once per run: test_reconstruct's session and test_rut's walls-cue scene."""
    return shared_demo(tmp_path_factory, "demo_seed5_025", seed=5, scale=0.25) / "s"


@pytest.fixture(scope="session")
def _demo_seed17_035(tmp_path_factory) -> Path:
    def build(folder: Path) -> None:
        import pickle

        from lunarviz.reconstruct import ReconstructConfig, reconstruct
        from lunarviz.scenes.demo import make_demo

        make_demo(folder / "s", seed=17, scale=0.35)
        rec = reconstruct(folder / "s", ReconstructConfig(), write=False)
        (folder / "reconstruction.pickle").write_bytes(pickle.dumps(rec, protocol=5))

    return shared_dir(tmp_path_factory, "demo_seed17_035", build)


@pytest.fixture(scope="module")
def demo_seed17_035(_demo_seed17_035):
    """The demo of seed 17 at scale 0.35 (not among the sigma's calibration seeds 201-208, nor
    the scene test_profiles or the benches use) and its reconstruction with the default
    ReconstructConfig in memory (``write=False``): (session folder, Reconstruction), rendered
    and reconstructed once per run (the Reconstruction pickled beside the scene for the other
    xdist worker). test_sigma and test_rim read it. Copy the folder before writing into it."""
    return _demo_seed17_035 / "s", unpickle(_demo_seed17_035 / "reconstruction.pickle")


@pytest.fixture(scope="session", autouse=True)
def _user_data_dir(tmp_path_factory):
    """The user's data folder (the demo's writable copy, outputs of read-only sessions) is a
    temporary one: the tests never write into the real one (lunarviz.userdata)."""
    old = os.environ.get("LUNARVIZ_DATA_DIR")
    os.environ["LUNARVIZ_DATA_DIR"] = str(tmp_path_factory.mktemp("user_data"))
    yield Path(os.environ["LUNARVIZ_DATA_DIR"])
    if old is None:
        os.environ.pop("LUNARVIZ_DATA_DIR", None)
    else:
        os.environ["LUNARVIZ_DATA_DIR"] = old


@pytest.fixture(scope="session")
def test_data() -> Path:
    """``tests/data``: the real data sets the tests use (each with a README saying what truth it
    carries, where it came from and what was changed)."""
    return TEST_DATA


@pytest.fixture(scope="session")
def reconstructed_demo(tmp_path_factory):
    """The bundled demo, copied with its output/ dropped and opened by the viewer's loader
    (``open_any`` reconstructs it): (session folder, ViewerData), once per test session.
    tests/test_viewer_browser.py shows it in the browser, tests/test_viewer_load.py serves a
    copy of it (each file made its own before). One reconstruction per run: under xdist the
    workers share it (:func:`shared_dir`; the others read its output back). Copy the folder
    before writing into it."""
    from lunarviz.scenes.demo import bundled_demo_path
    from lunarviz.viewer.data import open_any

    def build(folder: Path) -> None:
        shutil.copytree(bundled_demo_path(), folder / "demo",
                        ignore=shutil.ignore_patterns("output"))
        assert not (folder / "demo" / "output").exists()
        open_any(folder / "demo")  # reconstructs: output/ is missing

    session = shared_dir(tmp_path_factory, "reconstructed_demo", build) / "demo"
    data = open_any(session)  # output/ is fresh: read back
    return session, data


@pytest.fixture
def run_cli(capsys):
    """Run ``lunarviz ARGS`` in-process; return (exit code, stdout, stderr)."""
    from lunarviz.cli import main

    def run(*args: str) -> tuple[int, str, str]:
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:  # argparse's --help/--version/usage errors
            code = e.code if isinstance(e.code, int) else 1
        out = capsys.readouterr()
        return code, out.out, out.err

    return run
