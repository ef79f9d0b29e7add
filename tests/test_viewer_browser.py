"""End to end in Debian's headless chromium: load, click a rut point, read the panel, switch
overlays, export and parse the downloads, two tabs with their own selections."""

from __future__ import annotations

import re
import shutil
import time

import numpy as np
import pytest
from viewer_browser import (
    NO_PIXELS_DPR,
    WAIT_S,
    browser_page,
    connect,
    free_port,
    new_page,
    panel_text,
    project,
    require_chromium,
    screenshot,
    set_camera,
    wait_drawn,
    wait_for,
)

from lunarviz import cloud_io
from lunarviz.viewer import overlays
from lunarviz.viewer.app import ViewerApp
from lunarviz.viewer.synthetic import synthetic_rut

pytestmark = [pytest.mark.browser]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    require_chromium()
    out = tmp_path_factory.mktemp("viewer")
    scene = synthetic_rut(25_000, seed=2, exports_dir=out / "session" / "output" / "exports")
    app = ViewerApp(scene.data, port=free_port()).start()
    try:
        with browser_page(accept_downloads=True) as (browser, page):
            known: set[int] = set()
            t0 = time.time()
            # half resolution: the overlay test reads the colours of the points under its
            # clicks (each a few pixels wide); the other tests read no pixels
            view = connect(app, page, known, dpr=0.5)
            wait_drawn(page, view)
            print(f"first frame of the whole cloud after {time.time() - t0:.1f} s")
            yield dict(scene=scene, app=app, browser=browser, page=page, view=view, known=known,
                       out=out)
    finally:
        app.stop()


def look_at_segment(env, view, k: int, dist_mm: float = 900.0):
    scene, app = env["scene"], env["app"]
    n = scene.data.plane.normal
    back = np.cross(n, [1.0, 0.0, 0.0])
    c = scene.segment_centres_mm[k]
    set_camera(view, app.to_world(c + dist_mm * n - 0.45 * dist_mm * back), app.to_world(c), n)


def nearest_rut_point(scene, k: int, offset_mm=(0.0, 0.0)) -> int:
    d = scene.data
    m = np.flatnonzero(scene.segment == k)
    target = d.plane.to_plane_xy(scene.segment_centres_mm[k])[0] + np.asarray(offset_mm)
    return int(m[np.argmin(np.linalg.norm(d.xy_mm[m] - target, axis=1))])


def click_point(env, page, view, i: int) -> int:
    """Click point i's screen position; return the index the server picked."""
    view.selected = None
    u, v = project(page, view, env["app"].world[i])[0]
    page.mouse.click(float(u), float(v))
    return wait_for(lambda: view.selected, what="the pick")


@pytest.mark.parametrize("k, letter", [(3, "i"), (2, "d"), (1, None)])
def test_click_rut_point_panel_matches_core(env, k, letter):
    scene, page, view = env["scene"], env["page"], env["view"]
    d = scene.data
    look_at_segment(env, view, k)
    i = nearest_rut_point(scene, k)
    got = click_point(env, page, view, i)
    # the front-most point within a few pixels of the click, on the same rut segment
    uv_click, uv_got = project(page, view, env["app"].world[[i, got]])
    assert np.linalg.norm(uv_got - uv_click) <= 6.0
    assert scene.segment[got] == k
    if letter is not None:
        assert d.condition[got] == letter
    text = wait_for(lambda: (t := panel_text(page)) and f"Point {got}" in t and t,
                    what="the panel")
    assert f"condition: ({d.condition[got]})" in text
    assert f"depth: {d.depth_mm[got]:.3f} ± {d.sigma_depth_mm[got]:.3f} mm" in text
    for s in d.states_of(got):
        h = d.state_hardness_kgcm2[got, d.model.index(s)]
        assert f"{s.replace('_', ' ')}: {h:.4f} kg/cm² = {h * 98.0665:.2f} kPa" in text
    assert "flags:" in text
    # overlap band -> the 200 mm circle and the random neighbours are drawn
    if np.isclose(d.depth_mm[got], [5.8, 9.0], atol=1e-6).any():
        assert view.sample is not None and len(view.sample.neighbours) == 10
        loc = page.locator("xpath=//*[contains(., 'random rut points') and contains(., 'x = ')]")
        body = wait_for(lambda: loc.count() and loc.last.inner_text(), what="the overlap panel")
        assert f"{view.sample.x_mm:.4f} mm" in body
        if k == 3:
            time.sleep(0.5)
            shot = env["out"] / "viewer_pick_overlap.png"
            shot.write_bytes(page.screenshot())
            print(f"screenshot: {shot}")
    else:
        assert view.sample is None


def pixel_near(img, uv, r=2):
    u, v = int(round(uv[0])), int(round(uv[1]))
    return np.median(img[v - r: v + r + 1, u - r: u + r + 1].reshape(-1, 3), axis=0)


def screenshot_showing(page, uv, want, tol=12, timeout=WAIT_S):
    """Screenshots until the pixels at ``uv`` have the colour ``want`` (+-``tol``): the browser
    has drawn the new overlay (it arrives after the server switched; a fixed 0.8 s sleep was
    too short under load). Returns the last screenshot either way: the caller's assert says
    which colour was there."""
    t0 = time.time()
    while True:
        img = screenshot(page)
        if np.abs(pixel_near(img, uv) - want).max() <= tol or time.time() - t0 > timeout:
            return img
        time.sleep(0.1)


def test_overlays_switch_with_legend_and_screenshot(env):
    scene, page, view, app = env["scene"], env["page"], env["view"], env["app"]
    d = scene.data
    look_at_segment(env, view, 5, dist_mm=1300)  # the 14 mm segment: relatively loose
    i = nearest_rut_point(scene, 5)
    uv = project(page, view, app.world[i])[0]
    view.gui_show.value = False  # the translucent ground quad tints the rut below it
    view._set_extras_visible()
    for overlay in ("state", "depth", "hardness", "confidence", "image"):
        # choose it in the browser's dropdown, as a user does
        page.locator(f"input[value='{view.gui_overlay.value}']").first.click()
        page.get_by_role("option", name=overlays.OVERLAY_LABELS[overlay]).click()
        wait_for(lambda o=overlay: view.overlay == o, what=f"overlay {overlay}")
        want = overlays.colours(d, overlay)[i].astype(float)
        if overlay != "image":  # the image overlay is speckled by design
            img = screenshot_showing(page, uv, want)
            assert np.abs(pixel_near(img, uv) - want).max() <= 12, overlay
        else:
            time.sleep(0.8)
            img = screenshot(page)
        if overlay == "state":
            shot = env["out"] / "viewer_state_overlay.png"
            import cv2

            cv2.imwrite(str(shot), img[:, :, ::-1])
            print(f"screenshot: {shot}")
            assert page.get_by_text("relatively loose (b, 12-16 mm)").count() == 1
        if overlay in ("depth", "hardness"):
            assert view.gui_legend_img.visible
        if overlay == "confidence":  # its legend: the classes with their point counts
            assert page.get_by_text("sure (p >= 0.95)").count() == 1
            assert overlays.colours(d, overlay)[i].tolist() != [110, 110, 110]  # a state
    view.gui_show.value = True
    view._set_extras_visible()
    page.locator(f"input[value='{view.gui_overlay.value}']").first.click()
    page.get_by_role("option", name=overlays.OVERLAY_LABELS["state"]).click()
    wait_for(lambda: view.overlay == "state", what="overlay state")


def test_samples_and_exports_download(env):
    scene, page, view = env["scene"], env["page"], env["view"]
    d = scene.data
    look_at_segment(env, view, 3)
    got = click_point(env, page, view, nearest_rut_point(scene, 3))
    page.get_by_role("button", name="Add picked point").click()
    wait_for(lambda: len(view.samples) == 1, what="the sample")
    # a circle placed on the 14 mm segment
    view.gui_mode.value = "place circle"
    look_at_segment(env, view, 5)
    view.selected = None
    u, v = project(page, view, env["app"].world[nearest_rut_point(scene, 5)])[0]
    page.mouse.click(float(u), float(v))
    wait_for(lambda: view.circle is not None, what="the circle")
    assert view.circle.mean_mm == pytest.approx(14.0, abs=1e-6)
    assert view.circle.judgment.condition == "b"
    view.gui_mode.value = "pick point"
    page.get_by_role("button", name="Add circle").click()
    wait_for(lambda: len(view.samples) == 2, what="the circle sample")

    def download(button):
        with page.expect_download(timeout=WAIT_S * 1e3) as info:
            page.get_by_role("button", name=button).click()
        dst = env["out"] / "downloads" / info.value.suggested_filename
        dst.parent.mkdir(exist_ok=True)
        info.value.save_as(dst)
        return dst

    ply = cloud_io.read_ply(download("Cloud PLY (all attributes)"))
    assert len(ply["x"]) == len(d)
    np.testing.assert_allclose(ply["depth_mm"], d.depth_mm, atol=1e-4)
    assert (ply["state"] == d.state_code).all()
    np.testing.assert_allclose(ply["hardness_kgcm2"], d.hardness_kgcm2, rtol=1e-6)
    assert (d.exports_dir / "cloud.ply").is_file()  # also written in session/output/exports
    cc = download("Cloud PLY for CloudCompare")
    assert cc.name == "cloud_cloudcompare.ply"
    assert (cloud_io.read_ply(cc)["scalar_state"] == d.state_code).all()
    pts = download("Points CSV").read_text().splitlines()
    head = pts[0].split(",")
    row = dict(zip(head, pts[1 + got].split(",")))
    assert float(row["depth_mm"]) == pytest.approx(d.depth_mm[got], abs=1e-3)
    assert row["condition"] == d.condition[got]
    samples = download("Samples CSV").read_text().splitlines()
    assert len(samples) == 3
    rows = [dict(zip(samples[0].split(","), r.split(","))) for r in samples[1:]]
    assert rows[0]["kind"] == "point" and int(rows[0]["index"]) == got
    assert rows[1]["kind"] == "circle" and rows[1]["condition"] == "b"
    assert float(rows[1]["mean_depth_mm"]) == pytest.approx(14.0, abs=1e-3)
    # remove and clear
    view.gui_remove_id.value = "1"
    page.get_by_role("button", name="Remove sample").click()
    wait_for(lambda: [s["id"] for s in view.samples] == [2], what="removal")
    page.get_by_role("button", name="Clear samples").click()
    wait_for(lambda: view.samples == [], what="clear")


def test_two_tabs_have_their_own_selection(env):
    scene, app = env["scene"], env["app"]
    page2 = new_page(env["browser"])
    try:
        view2 = connect(app, page2, env["known"], dpr=NO_PIXELS_DPR)
        wait_drawn(page2, view2)
        view1 = env["view"]
        look_at_segment(env, view1, 2)
        look_at_segment(env, view2, 6)
        a = click_point(env, env["page"], view1, nearest_rut_point(scene, 2))
        b = click_point(env, page2, view2, nearest_rut_point(scene, 6))
        assert scene.segment[a] == 2 and scene.segment[b] == 6
        assert view1.selected == a and view2.selected == b
        wait_for(lambda: f"Point {a}" in panel_text(env["page"]), what="tab 1's panel")
        wait_for(lambda: f"Point {b}" in panel_text(page2), what="tab 2's panel")
        assert f"Point {b}" not in panel_text(env["page"])
    finally:
        page2.close()


def test_chromium_is_debians():
    assert shutil.which("chromium") is not None
    assert re.match(r"/usr/(bin|lib)/", shutil.which("chromium"))


def test_orbit_drag_is_not_a_pick(env):
    page, view = env["page"], env["view"]
    look_at_segment(env, view, 4)
    view.selected = None
    before = np.array(view.client.camera.position)
    page.mouse.move(400, 400)
    page.mouse.down()
    for x in range(400, 560, 16):
        page.mouse.move(x, 420)
    page.mouse.up()
    wait_for(lambda: not np.allclose(view.client.camera.position, before, atol=1e-4),
             what="the camera to orbit")
    time.sleep(0.3)
    assert view.selected is None


def test_demo_session_click_matches_core(env, reconstructed_demo):
    """The bundled demo, copied (output/ dropped) and reconstructed by the viewer's loader
    (the session's one such reconstruction: conftest.reconstructed_demo)."""
    from lunarviz.soil import classify

    session, data = reconstructed_demo
    assert (session / "output" / "cloud.ply").is_file()
    app = ViewerApp(data, port=free_port()).start()
    page = new_page(env["browser"])
    try:
        view = connect(app, page, set(), dpr=NO_PIXELS_DPR)
        wait_drawn(page, view)
        # a rut point judged by its depth alone (no overlap band, inside the state table)
        ok = data.in_rut & (data.state_code >= 0) & (data.state_code < data.model.n_states)
        ok &= data.flags == 0
        cand = np.flatnonzero(ok)
        i = int(cand[np.argmin(np.abs(data.depth_mm[cand] - np.median(data.depth_mm[cand])))])
        n = data.plane.normal
        p = data.points_mm[i]
        set_camera(view, app.to_world(p + 700 * n - 250 * np.cross(n, [1.0, 0, 0])),
                   app.to_world(p), n)
        view.selected = None
        u, v = project(page, view, app.world[i])[0]
        page.mouse.click(float(u), float(v))
        got = wait_for(lambda: view.selected, what="the pick")
        assert np.linalg.norm(project(page, view, app.world[got])[0] - (u, v)) <= 6.0
        text = wait_for(lambda: (t := panel_text(page)) and f"Point {got}" in t and t,
                        what="the panel")
        core = classify(np.array([data.depth_mm[got]]), model=data.model)
        if not core.flags[0]:  # judged by its depth alone: the core's answer is exact
            st = core.states_of(0)
            assert f"condition: ({core.condition[0]})" in text
            for s in st:
                h = core.hardness_kgcm2[0, data.model.index(s)]
                assert f"{s.replace('_', ' ')}: {h:.4f} kg/cm² = {h * 98.0665:.2f} kPa" in text
        assert f"condition: ({data.condition[got]})" in text
    finally:
        page.close()
        app.stop()


def test_verdict_banner_and_rut_list_in_the_browser(env):
    """A doubtful session: the amber banner with its reason tops the panel; choosing a rut
    in the list shows its numbers and draws its centreline."""
    import dataclasses

    from lunarviz.verdict import assess
    from lunarviz.viewer.data import RutRecord

    scene = env["scene"]
    d = scene.data
    v = assess({"metric": True, "ground_inlier_fraction": 0.41, "rut_points": 5000, "n_ruts": 1})
    rut = RutRecord(id=1, kind="track", outline_uv=(),
                    centreline_mm=scene.segment_centres_mm, width_mm=160.0, length_mm=1820.0,
                    area_mm2=291200.0, depth_median_mm=9.0, depth_p95_mm=18.0,
                    depth_max_mm=18.0, n_points=int(d.in_rut.sum()), slip=0.297,
                    slip_sigma=0.004)
    data = dataclasses.replace(d, verdict=v.as_dict(), ruts=(rut,),
                               rut_id=d.in_rut.astype(np.uint8))
    app = ViewerApp(data, port=free_port()).start()
    page = new_page(env["browser"])
    try:
        view = connect(app, page, set(), dpr=NO_PIXELS_DPR)
        banner = page.locator(".lunarviz-verdict")
        wait_for(lambda: banner.count() == 1, what="the verdict banner")
        text = banner.inner_text()
        assert "verdict: doubtful" in text
        assert "ground inlier fraction 0.41 < 0.60: the plane fit may not be on the ground" in text
        bg = banner.evaluate("e => getComputedStyle(e).backgroundColor")
        assert bg == "rgb(255, 179, 0)"
        # above everything else in the panel: the title line comes after it
        title = page.get_by_text("lunarviz —").first
        assert banner.bounding_box()["y"] < title.bounding_box()["y"]
        # the rut list, as a user chooses from it
        page.locator("input[value='-']").first.click()
        page.get_by_role("option", name="1: track, median 9.00 mm, slip +0.30").click()
        wait_for(lambda: view.selected_rut is not None, what="the rut choice")
        assert view._rut_node is not None
        wait_for(lambda: page.get_by_text("Rut 1").count() > 0, what="the rut's numbers")
        assert page.get_by_text("wheel slip: +0.297 ± 0.004").count() > 0  # issue 24
    finally:
        page.close()
        app.stop()
