"""Measuring, sections and annotations that last, in Debian's headless chromium (issue 23
parts 2-4), on the bundled demo (``reconstructed_demo``, served with its annotations in a
folder of the test's own):

* a section drawn with two clicks across a demo rut: its deepest point against the rut's
  floor depth from ``lunarviz profile`` at that station (within 0.3 mm), its panel and CSV;
* a measurement of two clicked points: the numbers of :func:`lunarviz.ground.distance.distance`
  for the points picked; the page reloaded, the measurement is there again (panel, scene);
* two tabs annotating at once: both items are in the file and in a third tab.
"""

from __future__ import annotations

import dataclasses
import importlib
import json

import numpy as np
import pytest
from viewer_browser import (
    NO_PIXELS_DPR,
    WAIT_S,
    browser_page,
    connect,
    free_port,
    new_page,
    project,
    require_chromium,
    set_camera,
    wait_drawn,
    wait_for,
)

from lunarviz.ground.distance import distance
from lunarviz.ground.profiles import rut_profiles
from lunarviz.output import read_output
from lunarviz.viewer import measure
from lunarviz.viewer.app import ViewerApp

an = importlib.import_module("lunarviz.annotations")  # not the package's __future__ feature
pytestmark = [pytest.mark.browser]


@pytest.fixture(scope="module")
def env(tmp_path_factory, reconstructed_demo):
    require_chromium()
    session, data = reconstructed_demo
    # the shared demo stays untouched: annotations and exports go to a folder of this test's
    here = tmp_path_factory.mktemp("measure") / "demo"
    here.mkdir()
    served = dataclasses.replace(data, source=str(here), exports_dir=here / "output" / "exports")
    app = ViewerApp(served, port=free_port()).start()
    try:
        with browser_page(accept_downloads=True) as (browser, page):
            known: set[int] = set()
            view = connect(app, page, known, dpr=NO_PIXELS_DPR)
            wait_drawn(page, view)
            yield dict(session=session, data=served, app=app, browser=browser, page=page,
                       view=view, known=known, here=here)
    finally:
        app.stop()


def _look_down_at(env, view, c_mm, dist_mm=1300.0):
    d, app = env["data"], env["app"]
    n = d.plane.normal
    back = np.cross(n, [1.0, 0.0, 0.0])
    set_camera(view, app.to_world(c_mm + dist_mm * n - 0.3 * dist_mm * back),
               app.to_world(c_mm), n)


def _click_world(page, view, p_world) -> None:
    u, v = project(page, view, p_world)[0]
    page.mouse.click(float(u), float(v))


def _body(page) -> str:
    return page.locator("body").inner_text()


def test_section_across_a_rut_then_a_measurement_found_again_after_reload(env, run_cli):
    session, d, app, page = env["session"], env["data"], env["app"], env["page"]
    view = env["view"]
    out = read_output(session / "output")
    prs = rut_profiles(out.points_mm, out.depth_mm, out.sigma_depth_mm, out.rut_id, out.plane,
                       out.rut_lines, out.step_mm)
    pr = next(p for p in prs if p.kind == "track")
    station = pr.sections[len(pr.sections) // 4].station_mm
    code, stdout, err = run_cli("profile", session, "--rut", pr.rut, "--at", station, "--json",
                                "--png", env["here"] / "profile.png")
    assert code == 0, err
    prof = json.loads(stdout)
    e1, e2 = d.plane.basis()
    c = np.array([np.dot(prof["centre_mm"], e1), np.dot(prof["centre_mm"], e2)])
    lf = np.array([np.dot(prof["left"], e1), np.dot(prof["left"], e2)])
    ends_xy = np.stack([c - 300 * lf, c + 300 * lf])
    ends = d.plane_point(ends_xy)

    # --- the section: two clicks on the ground across the rut
    _look_down_at(env, view, d.plane_point(c)[0])
    view.measure.gui_label.value = "across the track"
    view.gui_mode.value = measure.SECTION
    for p in ends:
        _click_world(page, view, app.to_world(p))
    wait_for(lambda: view.measure.sections.section is not None, what="the section")
    sec = view.measure.sections.section
    # the clicks met the ground where aimed (to a few mm at this distance)
    assert np.linalg.norm(sec.p0_mm - ends_xy[0]) < 8 and np.linalg.norm(
        sec.p1_mm - ends_xy[1]) < 8, (sec.p0_mm, sec.p1_mm, ends_xy)
    assert sec.deepest_method == "floor" and sec.deepest_rut == pr.rut
    assert abs(sec.deepest_depth_mm - prof["floor_depth_mm"]) <= 0.3, (
        sec.deepest_depth_mm, prof["floor_depth_mm"])
    want = f"{sec.deepest_depth_mm:.2f} ± {sec.deepest_sigma_mm:.3f} mm"
    wait_for(lambda: want in _body(page), what="the section's numbers in the panel")
    assert view.measure.sections.gui_plot.visible
    with page.expect_download(timeout=WAIT_S * 1e3) as info:
        page.get_by_role("button", name="Section CSV").click()
    rows = (env["here"] / "s.csv")
    info.value.save_as(rows)
    lines = rows.read_text().splitlines()
    assert lines[0].startswith("distance_mm,count,height_mm") and len(lines) == 1 + len(
        sec.bin_distance_mm)
    saved = an.live(an.read(env["here"] / "annotations.json"))
    (sid, s_item), = [(k, v) for k, v in saved.items() if v["kind"] == "section"]
    assert s_item["label"] == "across the track"
    assert s_item["deepest"]["depth_mm"] == pytest.approx(sec.deepest_depth_mm, abs=1e-3)

    # --- a measurement: two clicked points of the cloud, either side of the rut
    view.measure.gui_label.value = "rim to rim"
    view.gui_mode.value = measure.MEASURE
    targets = [int(np.argmin(np.linalg.norm(d.xy_mm - q, axis=1)
                             + 1e6 * ~np.isfinite(d.depth_mm))) for q in (c - 200 * lf,
                                                                          c + 200 * lf)]
    aim = distance(d.points_mm[targets[0]], d.points_mm[targets[1]], d.plane.normal)
    assert 380 < aim.horizontal_mm < 420, aim  # points of the cloud 400 mm apart
    for i in targets:
        _click_world(page, view, app.world[i])
    item = wait_for(lambda: (view.measure.last or {}).get("kind") == "measure"
                    and view.measure.last, what="the measurement")
    a, b = np.asarray(item["points_mm"], float)
    for q, i in zip((a, b), targets):  # the points picked are the ones clicked (to 6 px)
        assert np.linalg.norm(project(page, view, app.to_world(q))[0]
                              - project(page, view, app.world[i])[0]) <= 6.0
    truth = distance(a, b, d.plane.normal)
    assert item["distance_mm"] == pytest.approx(truth.distance_mm, abs=1e-3)
    assert item["height_mm"] == pytest.approx(truth.height_mm, abs=1e-3)
    assert item["horizontal_mm"] == pytest.approx(truth.horizontal_mm, abs=1e-3)
    # the points picked are those aimed at, or their neighbours a few mm away
    assert item["horizontal_mm"] == pytest.approx(aim.horizontal_mm, abs=15.0)
    assert item["height_mm"] == pytest.approx(aim.height_mm, abs=3.0)
    # listed in the panel (the scene's label is drawn on the canvas, not in the page's text)
    text = f"{item['distance_mm']:.1f} mm (height {item['height_mm']:.1f}"
    wait_for(lambda: text in (t := _body(page)) and "rim to rim" in t,
             what="the measurement in the panel's list")
    assert len(view.measure._nodes[item["id"]]) == 2  # drawn: its line and its label
    view.gui_mode.value = "pick point"

    # --- reload: the tab is rebuilt from annotations.json
    old = view.client.client_id
    view = connect(app, page, env["known"], dpr=NO_PIXELS_DPR)
    assert view.client.client_id != old
    env["view"] = view
    wait_drawn(page, view)
    mid = item["id"]
    assert mid in view.measure.items and sid in view.measure.items
    assert view.measure.items[mid]["distance_mm"] == item["distance_mm"]
    assert len(view.measure._nodes[mid]) == 2  # its line and its label
    body = wait_for(lambda: text in (t := _body(page)) and t, what="the measurement again")
    assert "rim to rim" in body and "across the track" in body
    assert f"deepest {sec.deepest_depth_mm:.2f} ±" in body


def test_two_tabs_annotating_at_once_keep_both_edits(env):
    d, app = env["data"], env["app"]
    page2 = new_page(env["browser"])
    try:
        pages, views = [env["page"], page2], [env["view"], connect(app, page2, env["known"],
                                                              dpr=NO_PIXELS_DPR)]
        i, j = np.flatnonzero(d.in_rut & np.isfinite(d.depth_mm))[[10, 2000]]
        for view, k, label in ((views[0], i, "left tab"), (views[1], j, "right tab")):
            view.select(int(k))
            view.measure.gui_label.value = label
        # both tabs press at once: neither waits for the other's save
        buttons = [p.get_by_role("button", name="Annotate the picked point") for p in pages]
        for b in buttons:
            b.scroll_into_view_if_needed()
        for b in buttons:
            b.click(no_wait_after=True)
        path = env["here"] / "annotations.json"
        labels = wait_for(lambda: {"left tab", "right tab"} <= (
            s := {v.get("label") for v in an.live(an.read(path)).values()}) and s,
            what="both tabs' annotations in the file")
        # and each tab edits its own item's note at once: both notes are kept
        for view, note in ((views[0], "soft"), (views[1], "firm")):
            wait_for(lambda v=view: (v.measure.last or {}).get("kind") == "pick",
                     what="the tab's pick annotation")
            view.measure.gui_note.value = note
        for p in pages:
            p.get_by_role("button", name="Save label and note to it").click(no_wait_after=True)
        notes = wait_for(lambda: {"soft", "firm"} <= (
            s := {v.get("note") for v in an.live(an.read(path)).values()}) and s,
            what="both notes")
        assert {"left tab", "right tab"} <= labels and {"soft", "firm"} <= notes
        # the first tab reloads its list: the other tab's pick is drawn and listed there too
        pages[0].get_by_role("button", name="Reload annotations").click()
        wait_for(lambda: {"left tab", "right tab"} <= {
            v.get("label") for v in views[0].measure.items.values()}, what="the first tab")
        rid = next(k for k, v in views[0].measure.items.items() if v["label"] == "right tab")
        assert views[0].measure._nodes.get(rid)  # drawn once listed
        body = wait_for(lambda: "right tab" in (t := _body(pages[0])) and "firm" in t and t,
                        what="the list in the first tab")
        assert "left tab" in body and "soft" in body
    finally:
        page2.close()
