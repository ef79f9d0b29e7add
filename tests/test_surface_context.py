"""The whole surface as context (``output/surface.ply``, lunarviz.ground.context; issue 23
parts 1, 5 and 7), against the bundled demo's truth.

* The bundled demo (seed 0, scale 0.35: 907 x 680, a coarse pass at 0.75 of it),
  reconstructed once for the test session by ``reconstructed_demo``: surface.ply exists,
  holds at most 2 million points and many more than cloud.ply; its depths on the rut floors
  match ``ground_truth/depth_mm.npy`` (the depth below the true ground plane, at each left
  pixel's centre) in the median and within the coarse pass's noise; its rut class matches
  ``ground_truth/rut_mask.png``; each rut's points in cloud.ply and surface.ply give the same
  floor depth; the header names the classes; the layout is the one docs/design.md lists.
* Headless viewer parts: the relief mesh of a synthetic tilted wave has its vertices on the
  surface and its heights exaggerated by the asked factor; the legend strip and the figure.
* One browser test (headless chromium, one page load): the context is drawn, toggling it off
  and on changes the picture, "Save view" writes exports/view.png with the view and its
  legend (non-trivial content); with the relief on, the next figure shows the lit grey mesh.
"""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz import output
from lunarviz.ground.context import MAX_POINTS
from lunarviz.ground.plane import Plane
from lunarviz.output import SURFACE, SURFACE_FIELDS, read_output
from lunarviz.viewer import context as vctx

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo(reconstructed_demo):
    session, data = reconstructed_demo
    out = read_output(session / "output", surface=True)
    gt = session / "ground_truth"
    truth_depth = np.load(gt / "depth_mm.npy")
    rut = cv2.imread(str(gt / "rut_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    return session, data, out, truth_depth, rut


def _at(img, u, v):
    h, w = img.shape[:2]
    return img[np.clip(np.round(v).astype(int), 0, h - 1), np.clip(np.round(u).astype(int), 0,
                                                                    w - 1)]


def test_surface_ply_is_written_and_bounded(demo):
    session, data, out, _, _ = demo
    s = out.surface
    assert (session / "output" / SURFACE).is_file()
    assert [k for k, _ in SURFACE_FIELDS] == list(s)
    n = len(s["x"])
    assert 5 * len(out) < n <= MAX_POINTS, (n, len(out))
    rep = out.report["surface"]
    assert rep["points"] == n and rep["stride"] == 1 and 0.7 < rep["coarse_scale"] < 0.8
    assert sum(rep[f"{c}_points"] for c in ("ground", "rut", "rim", "rock", "unmeasured",
                                            "no_ground")) == n
    head = (session / "output" / SURFACE).read_bytes()[:2000].decode("ascii", "replace")
    for k, name in output.SURFACE_CLASSES.items():
        assert f"comment class {k} {name}" in head
    # classes 5 and 6 carry no depth; the others do (a few far invalid points aside)
    cls, d = s["class"], s["depth_mm"]
    assert np.isnan(d[cls >= 5]).all()
    assert np.isfinite(d[cls < 5]).mean() > 0.999
    # the viewer's record carries it (read_output(..., surface=True))
    assert data.context is not None and len(data.context["x"]) == n


def test_depth_on_the_rut_floor_against_truth(demo):
    _, _, out, truth_depth, rut = demo
    s = out.surface
    cls, d = s["class"], s["depth_mm"].astype(float)
    t = _at(truth_depth, s["u"], s["v"]).astype(float)
    on_rut = _at(rut, s["u"], s["v"])
    floor = (cls == 1) & on_rut & (t > 2.5) & np.isfinite(d)
    assert floor.sum() > 2000
    err = d[floor] - t[floor]
    sig = s["sigma_depth_mm"][floor]
    assert abs(np.median(err)) <= 0.4, f"median error {np.median(err):+.3f} mm"
    assert np.median(np.abs(err)) <= 1.2, f"median |error| {np.median(np.abs(err)):.2f} mm"
    # the coarse matcher's own sigma is optimistic by ~2x here (the roughness and the
    # texture it does not model): the errors are of its order, not of a tenth of it
    z = np.median(np.abs(err) / sig)
    assert 0.5 < z < 2.5, f"median |error| / sigma {z:.2f} (a Gaussian's: 0.674)"
    # the ground beside: depth zero within its noise
    ground = (cls == 0) & ~on_rut & np.isfinite(d)
    assert abs(np.median(d[ground] - t[ground])) <= 0.2


def test_classes_against_truth(demo):
    _, _, out, _, rut = demo
    s = out.surface
    cls = s["class"]
    on_rut = _at(rut, s["u"], s["v"])
    measured = cls < 5
    said_rut = cls == 1
    precision = on_rut[said_rut].mean()
    recall = said_rut[on_rut & measured].mean()
    assert precision > 0.9 and recall > 0.85, (precision, recall)
    assert (s["rut_id"][said_rut] > 0).all() and (s["rut_id"][~said_rut] == 0).all()
    # the ground class lies off the truth's ruts
    assert on_rut[cls == 0].mean() < 0.02


def test_each_rut_agrees_in_cloud_and_surface(demo):
    """A rut's surface points and the measured cloud's nearest point (within 10 mm) give the
    same depth: the same ground model below both, the coarse pass's noise only."""
    from scipy.spatial import cKDTree

    _, _, out, _, _ = demo
    s = out.surface
    code = out.in_rut_code
    P = np.column_stack([s["x"], s["y"], s["z"]]).astype(float)
    ids = np.unique(out.rut_id[out.rut_id > 0])
    checked = 0
    for rid in ids:
        fine = (out.rut_id == rid) & np.isin(code, (1, 2))
        coarse = (s["rut_id"] == rid) & (s["class"] == 1)
        dist, idx = cKDTree(out.points_mm[fine]).query(P[coarse], distance_upper_bound=10.0)
        ok = np.isfinite(dist)
        if ok.sum() < 1000:  # a small depression: too few points for a median to the mm
            continue
        checked += 1
        diff = s["depth_mm"][coarse][ok] - out.depth_mm[fine][idx[ok]]
        assert abs(np.median(diff)) <= 0.5, f"rut {rid}: median {np.median(diff):+.2f} mm"
        assert np.median(np.abs(diff)) <= 1.2, f"rut {rid}: {np.median(np.abs(diff)):.2f} mm"
    assert checked >= 2  # both tracks


def test_surface_layout_is_the_documented_one():
    """docs/design.md's surface.ply table lists SURFACE_FIELDS in order (the file's name has
    one owner, lunarviz/output.py: tests/test_output checks it with the other output names)."""
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    body = re.search(r"^#### surface\.ply\n(.*?)(?=^#+ |\Z)", text, re.M | re.S).group(1)
    cells = re.findall(r"^\| (`[^|]+?) \|", body, re.M)
    listed = [n for cell in cells for n in re.findall(r"`([^`]+)`", cell)]
    assert listed == [k for k, _ in SURFACE_FIELDS]


# ------------------------------------------------------------------ headless viewer parts


def test_relief_mesh_follows_the_surface_and_exaggerates_it():
    """A tilted plane with a 2 mm wave: the mesh's vertices lie on it (mean of the points of
    a cell), and with exaggeration 5 their height about the ground model is 5 x the wave."""
    rng = np.random.default_rng(0)
    n = np.array([0.0, -0.8, -0.6])  # "up" toward a camera looking down and forward
    plane = Plane(n, 1500.0, None, 0.3, 0, 1.0)
    e1, e2 = plane.basis()
    xy = rng.uniform([-1000, -1000], [1000, 1000], (200_000, 2))
    wave = 2.0 * np.sin(xy[:, 0] / 80.0)  # mm above the ground model
    origin = -plane.offset_mm * n
    P = origin + xy[:, :1] * e1 + xy[:, 1:] * e2 + wave[:, None] * n
    depth = plane.depth_mm(P)
    assert np.allclose(depth, -wave, atol=1e-6)
    for k in (1.0, 5.0):
        V, F = vctx.relief_mesh(P, depth, plane, exaggeration=k, max_cells=40_000)
        assert 30_000 < len(V) <= 42_000  # about max_cells (the filled gaps come on top)
        assert len(F) > 1.6 * len(V)
        assert F.max() < len(V)
        h = -plane.depth_mm(V)  # height above the ground model
        vxy = plane.to_plane_xy(V)
        ok = (np.abs(vxy) < 900).all(axis=1)
        # a cell's mean of the wave: the cell (10 mm) smooths a 500 mm wave by < 1 %
        want = k * 2.0 * np.sin(vxy[ok, 0] / 80.0)
        assert np.median(np.abs(h[ok] - want)) < 0.05 * k
        assert np.abs(h[ok] - want).max() < 0.25 * k


def test_sun_direction_and_legend():
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0, None, 0.0, 0, 1.0)
    for az, el in ((0, 30), (90, 10), (225, 60)):
        v = vctx.sun_direction(plane, az, el)
        assert abs(np.linalg.norm(v) - 1) < 1e-12
        assert abs(np.degrees(np.arcsin(v @ plane.normal)) - el) < 1e-9
    render = np.zeros((300, 400, 4), np.uint8)
    render[50:250, 100:300] = (200, 40, 40, 255)  # alpha 0 elsewhere: white
    legend = np.full((60, 400, 3), 128, np.uint8)
    fig = vctx.compose_figure(render, legend, "title")
    assert fig.shape == (26 + 300 + 60, 400, 3)
    assert (fig[26 + 10, 10] == 255).all() and (fig[26 + 100, 200] == (200, 40, 40)).all()


# ------------------------------------------------------------------ in the browser


@pytest.mark.browser
def test_context_toggle_and_save_view_in_the_browser(reconstructed_demo, tmp_path):
    """One page load of the reconstructed demo: the context is drawn beneath the cloud (more
    of the page covered than by the cloud alone), its toggle takes it away and back, and
    "Save view" writes exports/view.png: the view (the same coverage) over its legend."""
    from viewer_browser import (
        WAIT_S,
        browser_page,
        cloud_pixels,
        connect,
        free_port,
        require_chromium,
        wait_drawn,
        wait_for,
        wait_rendered,
    )

    from lunarviz.viewer.app import ViewerApp
    from lunarviz.viewer.data import open_any

    require_chromium()
    src, _ = reconstructed_demo
    session = tmp_path / "demo"
    shutil.copytree(src, session)
    data = open_any(session)  # fresh: read back, with surface.ply
    assert data.context is not None
    app = ViewerApp(data, port=free_port()).start()
    try:
        with browser_page() as (_, page):
            # the canvas at half resolution (a quarter of the pixels to draw): the coverage
            # compared below is counted in the screenshots' CSS pixels, as before
            view = connect(app, page, set(), dpr=0.5)
            # the tab's scene is built after its connection: on a busy machine a screenshot
            # taken at once shows none of it (and the view has no context layer yet)
            wait_drawn(page, view)
            with_ctx = wait_rendered(page)
            layer = view.context
            assert layer.points is not None
            layer.gui_show.value = False
            layer._set_visible()  # what the checkbox's callback does
            wait_for(lambda: not layer.points.visible, what="the context hidden")
            time.sleep(0.5)
            without = wait_rendered(page)
            layer.gui_show.value = True
            layer._set_visible()
            wait_for(lambda: layer.points.visible, what="the context shown")
            again = wait_rendered(page)
            n_with, n_without = cloud_pixels(with_ctx), cloud_pixels(without)
            assert n_with > 1.2 * n_without, (n_with, n_without)
            assert abs(cloud_pixels(again) - n_with) < 0.05 * n_with
            path = layer.save_view(timeout=WAIT_S)
            assert path is not None, layer.gui_saved.content
            assert path == Path(data.exports_dir) / vctx.VIEW_EXPORT and path.is_file()
            fig = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1]
            # the relief: the lit mesh instead of the context's points, in the next figure
            layer.gui_relief.value = True
            layer._set_visible()
            assert layer.relief is not None and not layer.points.visible
            path = layer.save_view(timeout=WAIT_S)
            assert path is not None, layer.gui_saved.content
            lit = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1]
    finally:
        app.stop()
    h, w = fig.shape[:2]
    assert w >= 300 and h > 300
    body = fig[26: 26 + int(0.6 * h)]  # the top of the view, under the title line
    drawn = (body.min(axis=2) < 235).mean()
    assert drawn > 0.2, f"only {drawn:.0%} of the saved view is drawn"
    assert body.std() > 20  # a picture, not a flat fill
    legend = fig[-40:]
    assert (legend.min(axis=2) < 128).mean() > 0.002  # the legend's text and swatches
    assert lit.shape[1] == w
    grey = lit[26: 26 + int(0.6 * h)].astype(int)
    assert np.abs(grey - body.astype(int)).mean() > 5  # another picture: the lit relief
