"""The rut-profile panel in Debian's headless chromium (issue 14 part 3): click a rut point,
the transverse and longitudinal plots appear with the section through the clicked point (its
station matches the point's), and the per-rut exports (CSV, PNG) download and parse.

The scene is the viewer's synthetic rut (lunarviz.viewer.synthetic: a straight rut 160 mm
wide with vertical walls, flat floors at the stepped depths, no noise) with one rut record
along its segment centres, so the true section is known exactly.
"""

from __future__ import annotations

import csv
import dataclasses
import time

import cv2
import numpy as np
import pytest
from viewer_browser import (
    NO_PIXELS_DPR,
    WAIT_S,
    browser_page,
    connect,
    free_port,
    project,
    require_chromium,
    set_camera,
    wait_drawn,
    wait_for,
)

from lunarviz.ground.profiles import station_of
from lunarviz.viewer.app import ViewerApp
from lunarviz.viewer.data import RutRecord
from lunarviz.viewer.synthetic import SEGMENT_MM, synthetic_rut

pytestmark = [pytest.mark.browser]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    require_chromium()
    out = tmp_path_factory.mktemp("viewer_profiles")
    scene = synthetic_rut(15_000, seed=3, exports_dir=out / "exports")
    d = scene.data
    rut = RutRecord(id=1, kind="track", outline_uv=(), centreline_mm=scene.segment_centres_mm,
                    width_mm=160.0, length_mm=float(SEGMENT_MM * (len(scene.depths_mm) - 1)))
    data = dataclasses.replace(d, ruts=(rut,), rut_id=d.in_rut.astype(np.uint8))
    app = ViewerApp(data, port=free_port()).start()
    try:
        with browser_page(accept_downloads=True) as (_, page):
            view = connect(app, page, set(), dpr=NO_PIXELS_DPR)
            wait_drawn(page, view)
            yield dict(scene=scene, data=data, app=app, page=page, view=view, out=out)
    finally:
        app.stop()


def _click_segment(env, k: int) -> int:
    scene, app, page, view = env["scene"], env["app"], env["page"], env["view"]
    d = env["data"]
    n = d.plane.normal
    back = np.cross(n, [1.0, 0.0, 0.0])
    c = scene.segment_centres_mm[k]
    set_camera(view, app.to_world(c + 900.0 * n - 400.0 * back), app.to_world(c), n)
    m = np.flatnonzero(scene.segment == k)
    target = d.plane.to_plane_xy(c)[0] + np.array([20.0, 35.0])  # off the centre, in the rut
    i = int(m[np.argmin(np.linalg.norm(d.xy_mm[m] - target, axis=1))])
    view.selected = None
    view.profiles.section = None  # the previous click's
    u, v = project(page, view, app.world[i])[0]
    page.mouse.click(float(u), float(v))
    return wait_for(lambda: view.selected, what="the pick")


@pytest.mark.parametrize("k", [3, 1])
def test_click_shows_the_section_through_the_point(env, k):
    scene, page, view = env["scene"], env["page"], env["view"]
    d = env["data"]
    t0 = time.time()
    i = _click_segment(env, k)
    panel = view.profiles
    wait_for(lambda: panel.section is not None and view.selected == i
             and panel.gui_section.visible, what="the profile")
    pr, sec = panel.profile, panel.section
    # the section holds the clicked point: its station is the point's, to the section grid
    s_point, _ = station_of(pr, d.points_mm[i])
    assert abs(s_point - sec.station_mm) <= 0.5 * pr.step_mm + 1e-6
    assert panel.point_station_mm == pytest.approx(s_point)
    # the true section: the segment's depth (noise-free), 160 mm wide
    true_depth = scene.depths_mm[int((sec.station_mm + 0.5 * SEGMENT_MM) // SEGMENT_MM)]
    assert true_depth == scene.depths_mm[k]
    assert sec.floor_depth_mm == pytest.approx(true_depth, abs=0.05)
    assert sec.width_mm == pytest.approx(160.0, abs=5.0)
    assert sec.straightedge_depth_mm == pytest.approx(true_depth, abs=0.1)
    # the plots are drawn in the browser, titled with that station
    title = f"rut 1, station {sec.station_mm:.0f} mm"
    wait_for(lambda: page.get_by_text(title).count() > 0, what="the section plot title")
    assert page.locator(".uplot").count() >= 2
    assert np.allclose(panel.gui_section.data[1], sec.elevation_mm[np.isfinite(sec.elevation_mm)])
    x_long = panel.gui_long.data[0]
    assert len(x_long) == int(np.isfinite(pr.column("floor_depth_mm")).sum()) >= 20
    print(f"segment {k}: station {sec.station_mm:.0f} mm, shown after {time.time() - t0:.1f} s")


def test_profile_exports_download_and_parse(env):
    page, view = env["page"], env["view"]
    panel = view.profiles
    if panel.section is None:  # run alone: click first (otherwise the last click's section)
        _click_segment(env, 2)
    wait_for(lambda: panel.section is not None and not panel.gui_exp_csv.disabled,
             what="the profile")
    pr, sec = panel.profile, panel.section

    def download(button):
        with page.expect_download(timeout=WAIT_S * 1e3) as info:
            page.get_by_role("button", name=button).click()
        dst = env["out"] / "downloads" / info.value.suggested_filename
        dst.parent.mkdir(exist_ok=True)
        info.value.save_as(dst)
        return dst

    path = download("Rut profiles CSV")
    assert path.name == "profile_rut1.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    stations = sorted({float(r["station_mm"]) for r in rows})
    np.testing.assert_allclose(stations, pr.station_mm, atol=0.05)
    assert len(rows) == sum(len(s.offset_mm) for s in pr.sections)
    mine = [r for r in rows if float(r["station_mm"]) == pytest.approx(sec.station_mm)]
    assert float(mine[0]["floor_depth_mm"]) == pytest.approx(sec.floor_depth_mm, abs=1e-3)
    png = download("Rut profile plots PNG")
    assert png.name == f"profile_rut1_s{sec.station_mm:.0f}.png"
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] >= 600  # the section over the longitudinal plot
    assert (env["data"].exports_dir / png.name).is_file()
