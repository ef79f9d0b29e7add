"""Levels of detail (lunarviz.viewer.levels): the first view's budget, the coarse sample, the
switching while the camera moves; in chromium, the points the browser's own draw calls draw in
the first view and after "Full detail", and a pick of a point only the full level holds."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from viewer_browser import (
    NO_PIXELS_DPR,
    browser_page,
    connect,
    free_port,
    project,
    require_chromium,
    set_camera,
    wait_drawn,
    wait_for,
)

from lunarviz.viewer import levels
from lunarviz.viewer.levels import LevelledPoints, TabLevels, coarse_indices, size_factor
from lunarviz.viewer.synthetic import synthetic_rut


def test_split_budget():
    assert levels.split_budget(1000, 500, 2000) == (1000, 500)  # fits: everything
    assert levels.split_budget(1_000_000, 350_000, 150_000) == (112_500, 37_500)
    assert levels.split_budget(1_000_000, 0, 150_000) == (150_000, 0)
    assert levels.split_budget(20_000, 350_000, 150_000) == (20_000, 130_000)  # small cloud
    assert levels.split_budget(1_000_000, 10_000, 150_000) == (140_000, 10_000)
    # the bundled demo's measured cloud (35,085 points) is drawn whole beside its context
    assert levels.split_budget(35_085, 280_000)[0] == 35_085


def test_coarse_sample_is_uniform_fixed_and_sized():
    idx = coarse_indices(100_000, 10_000)
    assert len(idx) == 10_000 and len(np.unique(idx)) == 10_000 and (np.diff(idx) > 0).all()
    np.testing.assert_array_equal(idx, coarse_indices(100_000, 10_000))  # same in every tab
    # uniform: a tenth of every tenth of the points (binomial sd ~30)
    counts = np.bincount(idx // 10_000, minlength=10)
    assert np.abs(counts - 1000).max() < 150, counts
    np.testing.assert_array_equal(coarse_indices(50, 80), np.arange(50))
    assert size_factor(1_000_000, 250_000) == pytest.approx(2.0)
    assert size_factor(1_000_000, 1000) == levels.MAX_SIZE_FACTOR
    assert size_factor(100, 100) == 1.0


class _Handle:
    def __init__(self, name, points, colors, point_size, visible=True, **_):
        self.name, self.points, self.colors = name, points, colors
        self.point_size, self.visible = point_size, visible


class _Scene:
    def __init__(self):
        self.nodes = {}

    def add_point_cloud(self, name, points, **kw):
        self.nodes[name] = _Handle(name, points, **kw)
        return self.nodes[name]


def test_levels_switch_with_the_camera():
    rng = np.random.default_rng(0)
    world = rng.normal(size=(4000, 3)).astype(np.float32)
    rgb = rng.integers(0, 255, (4000, 3), dtype=np.uint8)
    sc, now = _Scene(), [0.0]
    tab = TabLevels(rest_s=0.05, clock=lambda: now[0])
    layer = tab.add("cloud", LevelledPoints(sc, "/cloud", world, rgb, 0.002, 1000))
    assert list(sc.nodes) == ["/cloud"] and len(sc.nodes["/cloud"].points) == 1000
    np.testing.assert_array_equal(layer.coarse.points, world[layer.idx])
    np.testing.assert_array_equal(layer.coarse.colors, rgb[layer.idx])
    assert layer.coarse.point_size == pytest.approx(0.004)  # sqrt(4000 / 1000) x
    tab.camera_moved()  # nothing to switch before the full level is asked for
    assert tab._timer is None
    tab.set_full(True)
    full = sc.nodes["/cloud_full"]
    assert full is layer.full and len(full.points) == 4000 and full.point_size == 0.002
    assert full.visible and not layer.coarse.visible
    tab.camera_moved()
    assert not full.visible and layer.coarse.visible  # moving: the coarse level
    now[0] = 1.0
    wait_for(lambda: full.visible, timeout=5, what="the full level at rest")
    assert not layer.coarse.visible
    layer.set_colours(rgb[::-1].copy())
    np.testing.assert_array_equal(full.colors, rgb[::-1])
    np.testing.assert_array_equal(layer.coarse.colors, rgb[::-1][layer.idx])
    layer.set_size(0.003)
    assert full.point_size == 0.003 and layer.coarse.point_size == pytest.approx(0.006)
    layer.set_visible(False)
    assert not full.visible and not layer.coarse.visible
    layer.set_visible(True)
    tab.set_full(False)
    assert not full.visible and layer.coarse.visible
    assert len(sc.nodes) == 2  # the full level was sent once
    small = LevelledPoints(sc, "/small", world[:500], rgb[:500], 0.002, 1000)
    small.set_full(True)
    assert not small.decimated and small.full is None and small.coarse.point_size == 0.002
    tab.close()


# Points the browser draws per frame: the sum of the POINTS draw calls of the last frame that
# drew any (WebGL calls wrapped before viser's client loads).
COUNT_POINTS_JS = """
(() => {
  const s = window.__lv = {frame: 0, last: 0};
  for (const P of [WebGL2RenderingContext.prototype, WebGLRenderingContext.prototype]) {
    const da = P.drawArrays;
    P.drawArrays = function (mode, first, count) {
      if (mode === this.POINTS) s.frame += count;
      return da.call(this, mode, first, count);
    };
  }
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((t) => {
    s.frame = 0;
    cb(t);
    if (s.frame > 0) s.last = s.frame;
  });
})();
"""


@pytest.mark.browser
def test_first_view_is_coarse_full_detail_arrives_and_picks_are_full(tmp_path):
    from bench.bench_viewer import synthetic_context
    from lunarviz.viewer.app import ViewerApp

    require_chromium()
    scene = synthetic_rut(12_000, seed=3, exports_dir=tmp_path / "exports")
    d = dataclasses.replace(scene.data, context=synthetic_context(scene.data, 8000))
    app = ViewerApp(d, port=free_port(), first_view_points=3000).start()
    try:
        with browser_page() as (_, page):
            page.add_init_script(COUNT_POINTS_JS)
            view = connect(app, page, set(), dpr=NO_PIXELS_DPR)
            wait_drawn(page, view)
            (k_cloud, n_cloud), (k_ctx, n_ctx) = (view.levels.counts()["cloud"],
                                                  view.levels.counts()["context"])
            assert (k_cloud, n_cloud, k_ctx) == (2250, 12_000, 750)
            assert n_ctx > 6000  # (the context under the cloud is left out)
            assert view.cloud_levels.full is None and view.context.layer.full is None
            drawn = page.evaluate("() => __lv.last")
            assert drawn == k_cloud + k_ctx  # the first view: the coarse levels only
            assert "First view: cloud 2,250 of 12,000" in page.inner_text("body")

            page.get_by_role("checkbox", name="Full detail").click()
            wait_for(lambda: view.cloud_levels.full is not None
                     and view.context.layer.full is not None, what="the full levels sent")
            wait_for(lambda: page.evaluate("() => __lv.last") == n_cloud + n_ctx,
                     what="the browser drawing the full levels")
            assert len(view.cloud_levels.full.points) == n_cloud

            # a point the first view did not have, picked at full resolution
            coarse = set(view.cloud_levels.idx.tolist())
            n = d.plane.normal
            k = 3
            c = scene.segment_centres_mm[k]
            back = np.cross(n, [1.0, 0.0, 0.0])
            set_camera(view, app.to_world(c + 700.0 * n - 0.3 * 700.0 * back), app.to_world(c),
                       n)
            time.sleep(2 * levels.REST_S)  # the camera's updates switched levels: back at rest
            wait_for(lambda: page.evaluate("() => __lv.last") == n_cloud + n_ctx,
                     what="the full levels at rest")
            m = np.flatnonzero(scene.segment == k)
            m = m[~np.isin(m, list(coarse))]
            i = int(m[np.argmin(np.linalg.norm(d.points_mm[m] - c, axis=1))])
            view.selected = None
            u, v = project(page, view, app.world[i])[0]
            page.mouse.click(float(u), float(v))
            got = wait_for(lambda: view.selected, what="the pick")
            assert got not in coarse
            uv_click, uv_got = project(page, view, app.world[[i, got]])
            assert np.linalg.norm(uv_got - uv_click) <= 6.0
            assert scene.segment[got] == k
            assert math.isclose(d.depth_mm[got], scene.depths_mm[k], abs_tol=0.2)
            want = f"depth: {d.depth_mm[got]:.3f} ± {d.sigma_depth_mm[got]:.3f} mm"
            wait_for(lambda: f"Point {got}" in (t := page.inner_text("body")) and want in t,
                     what="the panel naming the picked point")
    finally:
        app.stop()
