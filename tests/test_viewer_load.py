"""The viewer under load: 10 concurrent headless clients x 100 clicks against ``lunarviz serve``
of the bundled demo, every click answered with the right point, only to the client that
clicked, within a timeout, memory flat; clients that leave free their state; and a real-browser
variant (3 chromium tabs clicking at once).

The load clients speak viser's own websocket protocol (``viser_client.ProtocolClient``): each
receives the scene and GUI and sends the ``ScenePointerMessage`` a browser sends for a click.
Every click is aimed at a known point along a known ray, so its answer (the point panel's
markdown update) is known: the index the core's picker (``ViewerApp.pick_ray`` ->
``RayPicker``, built here in the test process on the same session) returns for that ray, and
that point's depth and condition as the core measured them.

Full-scale numbers (1M points, latency percentiles, RSS curve): ``bench/bench_viewer_load.py``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import shutil
import time
import weakref

import numpy as np
import pytest
from viewer_browser import free_port, panel_text, wait_for
from viser_client import (
    CONDITION_RE,
    DEPTH_RE,
    PANEL_PLACEHOLDER,
    ProtocolClient,
    ServeProcess,
    churn,
    click_message,
    plan_clicks,
    run_load,
)

from lunarviz.viewer.app import ViewerApp, _fmt
from lunarviz.viewer.data import open_any

# 100 clicks per client (1000 at once): every answer is checked (right point, right client,
# once, in order), so crosstalk or a lost answer fails on any click; 200 per client took half
# the file's time for no other check (the full-scale load is bench/bench_viewer_load.py's)
N_CLIENTS, N_CLICKS, N_WARM = 10, 100, 20
# How long a click may go unanswered before the test calls it lost: a ceiling on a condition
# wait, not a speed target (a loaded machine, load ~10 on 2 cores, stretches the answers;
# latency is bench/bench_viewer_load.py's)
CLICK_TIMEOUT_S = 60.0
# RSS growth allowed between the warm-up (20 clicks per client) and the end (100 per client).
# Measured on the demo (~25k points; the server idles at ~114 MB, ~152 MB with 10 clients):
# +1.3 to +2.5 MB over the 1800 clicks after warm-up of 10 x 200, levelling off (10 x 1000
# clicks: +1.8 MB, flat from ~600 clicks per client; bench/bench_viewer_load.py prints the
# curve). The bound is tied to the clicks: 5/6 of what a per-click leak of 10 kB (one retained
# histogram image is ~16 kB) adds over the clicks after warm-up (15 MB of 18 MB at 10 x 200;
# 6.7 MB of 8 MB at 10 x 100).
LEAK_KB_PER_CLICK = 10.0
RSS_GROWTH_MB = 5 / 6 * N_CLIENTS * (N_CLICKS - N_WARM) * LEAK_KB_PER_CLICK / 1000
# Churn after the load: 4 rounds of 10 clients that connect, click and leave. Before the viewer
# collected and trimmed on disconnect (app._trim_heap, app.mmap_large_buffers) RSS rose +65 MB
# over 8 rounds (freed memory kept in malloc's arenas, no live objects left); now +1 to +4 MB.
# Measured again with those two switched off (10 x 200 clicks first): +12, +17, +26,
# +38, +51, +63, +76, +87 MB after rounds 1-8, about linear, so 4 rounds (+38 MB) still fail
# that state against the 25 MB bound; 8 rounds cost ~9 s more of the suite for nothing.
CHURN_ROUNDS, CHURN_GROWTH_MB = 4, 25.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory, reconstructed_demo):
    """The bundled demo with a fresh output/ (the session's reconstruction of it, copied: the
    server writes into its session), read back here as the server reads it."""
    root = tmp_path_factory.mktemp("load")
    session = root / "demo"
    shutil.copytree(reconstructed_demo[0], session)
    data = open_any(session)  # fresh: read back (it would reconstruct a stale output/)
    ref = ViewerApp(data, port=0)  # not started: the scene frame and picker, as the server's
    return dict(root=root, session=session, data=data, ref=ref)


@pytest.fixture(scope="module")
def server(demo):
    """``lunarviz serve`` of the demo copy in a subprocess, shared by the protocol tests (one
    server start, ~5 s on 2 cores, instead of one per test): the load test first (its RSS
    figures are differences within the test), then the back-to-back pairs."""
    with ServeProcess(demo["session"], demo["root"] / "serve") as srv:
        yield srv


def check_answer(data, expect: int, content: str) -> None:
    """The panel names the expected point with the core's depth and condition."""
    m = DEPTH_RE.search(content)
    assert m, content
    assert m.group(1) == _fmt(data.depth_mm[expect], 3), (expect, content)
    assert m.group(2) == _fmt(data.sigma_depth_mm[expect], 3), (expect, content)
    c = CONDITION_RE.search(content)
    assert c and c.group(1) == (data.condition[expect] or "-"), (expect, content)


def test_ten_clients_100_clicks_each(demo, server):
    data, ref, srv = demo["data"], demo["ref"], server
    rng = np.random.default_rng(6)
    plans = [plan_clicks(ref, k, N_CLIENTS, N_CLICKS, rng) for k in range(N_CLIENTS)]
    aimed = np.array([r[1] == r[2] for p in plans for r in p["rays"]])
    assert aimed.mean() > 0.8  # the rays hit the points they aim at (the rest: a point in front)
    t0, c0 = time.time(), os.times()
    rss0 = srv.rss_mb()
    res = asyncio.run(run_load(srv.url, plans, srv.rss_mb, marks=(N_WARM,),
                               timeout=CLICK_TIMEOUT_S))
    rss_end, cpu = srv.rss_mb(), srv.cpu_s()
    rss_churn = asyncio.run(churn(srv.url, plans, CHURN_ROUNDS, srv.rss_mb,
                                  timeout=3 * CLICK_TIMEOUT_S))
    assert srv.proc.poll() is None, "the server died"
    err = srv.stderr()
    wall = time.time() - t0
    lat = np.concatenate([np.asarray(x) for x in res["latencies"]]) * 1e3
    print(f"\n{N_CLIENTS} clients x {N_CLICKS} clicks on the demo ({len(data)} points): connect "
          f"{res['t_connect']:.1f} s, clicks {res['t_clicks']:.1f} s; latency median "
          f"{np.median(lat):.0f} ms, p95 {np.percentile(lat, 95):.0f} ms, max {lat.max():.0f} ms; "
          f"server RSS {rss0:.1f} MB before, {res['rss'][N_WARM]:.1f} MB after warm-up, "
          f"{res['rss'][-1]:.1f} MB after the clicks, {rss_end:.1f} MB once the clients left, "
          f"{rss_churn} MB after each churn round; server CPU {cpu:.1f} s; test wall "
          f"{wall:.1f} s, CPU {os.times().user - c0.user:.1f} s; load {os.getloadavg()[0]:.2f}")

    assert "Traceback" not in err and "Error" not in err, err[-3000:]
    assert len(lat) == N_CLIENTS * N_CLICKS  # every click answered (else click() raised)
    assert lat.max() < CLICK_TIMEOUT_S * 1e3
    # (how long the clicks took is bench/bench_viewer_load.py's figure, not a test's: a busy
    # machine may take any time)
    for c, p in zip(res["clients"], plans):
        # the scene arrived as the server holds it
        np.testing.assert_array_equal(c.cloud_points(), ref.world)
        # only this client's answers, each once, in order: no crosstalk, none lost
        got = [a for a in c.answers if a.content != PANEL_PLACEHOLDER]
        assert [a.index for a in got] == [r[2] for r in p["rays"]]
        assert c.foreign == []
        for a in got:
            check_answer(data, a.index, a.content)
    growth = res["rss"][-1] - res["rss"][N_WARM]
    assert growth < RSS_GROWTH_MB, f"server RSS grew {growth:.1f} MB after warm-up"
    growth = max(rss_churn) - rss_end
    assert growth < CHURN_GROWTH_MB, f"server RSS grew {growth:.1f} MB over the churn"


def test_back_to_back_clicks_newest_wins(demo, server):
    """A client that clicks twice without waiting ends on its second click (viser runs sync
    callbacks on a thread pool: unordered, ~1 pair in 4 ended on the older pick)."""
    ref = demo["ref"]
    rng = np.random.default_rng(7)
    plans = [plan_clicks(ref, k, 4, 40, rng) for k in range(4)]

    async def one(url, p):
        c = await ProtocolClient(url, p["camera"]).connect()
        wrong = 0
        for a, b in zip(p["rays"][0::2], p["rays"][1::2]):
            if a[2] == b[2]:
                continue
            await c.send(click_message(p["origin"], a[0]))
            await c.send(click_message(p["origin"], b[0]))
            await c.wait_for(lambda b=b: c.answers and c.answers[-1].index == b[2],
                             CLICK_TIMEOUT_S, "the second click's answer")
            await asyncio.sleep(0.15)  # an overtaken first click would land now
            wrong += c.answers[-1].index != b[2]
        await c.close()
        return wrong

    async def main(url):
        return await asyncio.gather(*[one(url, p) for p in plans])

    wrong = asyncio.run(main(server.url))
    assert server.proc.poll() is None, "the server died"
    err = server.stderr()
    assert wrong == [0] * len(plans)
    assert "Traceback" not in err, err[-3000:]


def test_clients_that_leave_free_their_state(demo):
    """Connect/disconnect churn (in-process server, so its maps can be read): clients that
    click and leave, leave mid-click, or leave before their view is built; afterwards the
    app's and viser's client maps are empty and every ClientView is garbage."""
    ref = demo["ref"]
    app = ViewerApp(demo["data"], port=free_port()).start()
    rng = np.random.default_rng(8)
    plans = [plan_clicks(ref, k, N_CLIENTS, 6, rng) for k in range(N_CLIENTS)]
    views: list[weakref.ref] = []

    async def visit(p, how: str):
        c = ProtocolClient(app.url, p["camera"])
        if how == "early":  # gone right after its first camera message
            await c.connect_raw()
            await c.send(p["camera"])
            await asyncio.sleep(0.002 * rng.integers(10))  # gone while its view is built
            await c.close()
            return
        await c.connect()
        views.extend(weakref.ref(v) for v in list(app.views.values()))
        for direction, _, expect in p["rays"][:3]:
            await c.click(p["origin"], direction, expect, timeout=CLICK_TIMEOUT_S)
        if how == "mid":  # leaves with clicks in flight
            for direction, _, _ in p["rays"][3:]:
                await c.send(click_message(p["origin"], direction))
        await c.close()

    async def main():
        for rnd in range(4):
            hows = ["clean", "mid", "early"] * 4
            await asyncio.gather(*[visit(plans[k], hows[(k + rnd) % len(hows)])
                                   for k in range(N_CLIENTS)])

    try:
        asyncio.run(main())
        with contextlib.suppress(TimeoutError):  # the asserts below say what is left
            wait_for(lambda: not (app.views or app.server.get_clients()),
                     what="the clients' state to be freed")
        assert app.views == {}
        assert app.server.get_clients() == {}
        assert app.server._websock_server._client_state_from_id == {}
        time.sleep(0.5)  # late callbacks (a view built for a client already gone)
        assert app.views == {}
        gc.collect()
        alive = [r for r in views if r() is not None]
        assert len(views) >= 20 and alive == []
    finally:
        app.stop()


@pytest.mark.browser
@pytest.mark.slow
def test_three_browser_tabs_click_at_once(demo):
    """The same in Debian's headless chromium: 3 tabs x 6 clicks, each round a click in every
    tab before any answer is awaited; each tab's pick lies under its click, its panel (in the
    browser) shows its own pick with the core's depth, never another tab's."""
    from playwright.sync_api import sync_playwright
    from viewer_browser import (
        CHROMIUM_ARGS,
        NO_PIXELS_DPR,
        canvas_box,
        chromium_path,
        connect,
        new_page,
        project,
        set_camera,
        wait_drawn,
    )

    if chromium_path() is None:
        pytest.fail("Debian's chromium is missing: bash scripts/setup.sh --test installs it")
    data = demo["data"]
    app = ViewerApp(data, port=free_port()).start()
    # 6 rounds: every round is a click in each tab before any answer is awaited, so each one
    # tests the tabs' isolation in the browser; the statistics of crosstalk and ordering are
    # the protocol tests' above (1000 concurrent clicks, 80 back-to-back pairs), which is why
    # this one need not repeat them: 30 rounds took ~60 s once a rut click also draws its
    # profile plots in software WebGL, 12 rounds ~38 s on free cores and 224 s under load ~10
    # (the load itself is bench_viewer_load's)
    n_tabs, n_clicks = 3, 6
    t_sel = t_panel = 0.0
    pw = sync_playwright().start()
    browser = pw.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
    try:
        t0 = time.time()
        # the clicks need the server's answers, not pictures: tabs of the usual layout whose
        # canvas is drawn at a 16th of its pixels (clicks and the projection are in CSS
        # pixels), ready once the whole first view went to WebGL (an in-page count)
        pages = [new_page(browser) for _ in range(n_tabs)]
        known: set[int] = set()
        views = [connect(app, page, known, dpr=NO_PIXELS_DPR) for page in pages]
        for page, view in zip(pages, views):
            wait_drawn(page, view)
        t_ready = time.time() - t0
        n = data.plane.normal
        rut = np.flatnonzero(data.in_rut & np.isfinite(data.depth_mm))
        rng = np.random.default_rng(9)
        targets = []
        for k, (page, view) in enumerate(zip(pages, views)):
            # each tab looks down at its own rut point from ~0.7 m, slightly oblique
            c = data.points_mm[rut[int((k + 0.5) / n_tabs * len(rut))]]
            set_camera(view, app.to_world(c + 700 * n - 200 * np.cross(n, [1.0, 0, 0])),
                       app.to_world(c), n)
            uv = project(page, view, app.world)
            box = canvas_box(page)
            x0, y0, w, h = box["x"], box["y"], box["width"], box["height"]
            ok = np.flatnonzero((uv[:, 0] > x0 + 40) & (uv[:, 0] < x0 + 0.6 * w)  # not the GUI
                                & (uv[:, 1] > y0 + 40) & (uv[:, 1] < y0 + h - 40)
                                & np.isfinite(uv).all(axis=1))
            cand = rng.choice(ok, 4 * n_clicks, replace=False)
            # only pixels where the canvas itself takes the click (viser's "software WebGL"
            # notification covers a corner of it and swallows clicks)
            on_canvas = page.evaluate(
                "pts => pts.map(([x, y]) => document.elementFromPoint(x, y)?.tagName === 'CANVAS')",
                uv[cand].tolist())
            cand = cand[np.asarray(on_canvas, bool)]
            assert len(cand) >= n_clicks
            targets.append((cand[:n_clicks], uv))
        t1 = time.time()
        for j in range(n_clicks):
            for page, view, (idx, uv) in zip(pages, views, targets):  # all tabs, no waiting
                view.selected = None
                page.mouse.click(float(uv[idx[j], 0]), float(uv[idx[j], 1]))
            for k, (page, view, (idx, uv)) in enumerate(zip(pages, views, targets)):
                ta = time.time()
                got = wait_for(lambda v=view: v.selected, timeout=CLICK_TIMEOUT_S,
                               what=f"tab {k}'s pick {j} (clicks handled {view.n_clicks}, "
                               f"panel {view.gui_point.content[:60]!r})")
                t_sel += time.time() - ta
                ta = time.time()
                assert np.linalg.norm(uv[got] - uv[idx[j]]) <= 6.0
                text = wait_for(lambda p=page, g=got: (t := panel_text(p)) and f"Point {g}" in t
                                and t, timeout=CLICK_TIMEOUT_S, what=f"tab {k}'s panel {j}")
                assert f"depth: {_fmt(data.depth_mm[got], 3)} ± " in text
                t_panel += time.time() - ta
        t_clicks = time.time() - t1
        assert [v.n_clicks for v in views] == [n_clicks] * n_tabs
        sel = [v.selected for v in views]
        assert len(set(sel)) == n_tabs
        for k, page in enumerate(pages):  # each panel shows its own tab's last pick
            assert f"Point {sel[k]}" in panel_text(page)
        print(f"\n{n_tabs} chromium tabs x {n_clicks} clicks: ready in {t_ready:.1f} s, "
              f"cameras and aims {t1 - t0 - t_ready:.1f} s, clicks {t_clicks:.1f} s "
              f"({t_clicks / n_clicks / n_tabs * 1e3:.0f} ms per click "
              f"incl. panel reads; waits: pick {t_sel:.1f} s, panel {t_panel:.1f} s); load "
              f"{os.getloadavg()[0]:.2f}")
    finally:
        browser.close()
        pw.stop()
        app.stop()
