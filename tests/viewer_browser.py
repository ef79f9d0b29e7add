"""Helpers for driving the viewer in Debian's headless chromium (Playwright, no download)."""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import shutil
import socket
import threading
import time
import weakref

import numpy as np
import pytest

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
# The tabs' size. Software WebGL (SwiftShader) draws and screenshots every pixel on the CPU:
# 960 x 600 is 56 % of the pixels of the 1280 x 800 the tests used before, in the same
# desktop layout (the GUI panel keeps its 320 px). Figures: docs/measured.md, 'Suite time'.
VIEWPORT = {"width": 960, "height": 600}
# The canvas's resolution (device pixels per CSS pixel, :func:`connect`'s ``dpr``) of the tabs
# whose tests read no pixels (picks, panels, downloads): software WebGL draws a 16th of the
# pixels of a full-resolution tab, the page's layout is the same. Figures: docs/measured.md,
# 'Suite time'.
NO_PIXELS_DPR = 0.25
# The GUI panel and its margin at the page's right edge (viser's 320 px panel 15 px from the
# edge, and 25 px of its shadow): the cloud is looked for left of it.
PANEL_PX = 360
# Ceiling of every condition wait here (seconds). It bounds how long a broken viewer takes to
# fail, not how fast a working one must be: beside other engineers' benchmarks (load ~10 on 2
# cores) software WebGL took over 30 s to draw the demo's first frame in a second tab, and
# waits of 10-30 s failed tests that then passed on free cores. Speed is bench/bench_viewer*'s.
WAIT_S = 180.0


#: Ports the tests' servers take: below Linux's ephemeral range (32768-60999, where the OS puts
#: port-0 binds and chromium's own connections), a block of ``PORT_BLOCK`` per xdist worker
#: (gw0, gw1, ...), so two workers never pick the same one between the check and the bind.
PORT_BASE, PORT_BLOCK = 20000, 1000
_next_port = itertools.count((os.getpid() * 37) % PORT_BLOCK)


def free_port() -> int:
    """A free TCP port on 127.0.0.1 for a test's server: the next one of this worker's block
    that binds (the block's start varies with the process, so runs side by side rarely meet;
    a lost race is still an InputError from ``open_server``, not a silent other port)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker[2:].isdigit() else 0
    base = PORT_BASE + PORT_BLOCK * (index % 10)
    for _ in range(PORT_BLOCK):
        port = base + next(_next_port) % PORT_BLOCK
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port
    raise RuntimeError(f"no free port in {base}-{base + PORT_BLOCK - 1}")


def chromium_path() -> str | None:
    return shutil.which("chromium")


def require_chromium() -> str:
    """Debian's chromium, or a test failure saying how to install it (never a skip: CI has it)."""
    path = chromium_path()
    if path is None:
        pytest.fail("Debian's chromium is missing: bash scripts/setup.sh --test installs it")
    return path


@contextlib.contextmanager
def browser_page(**page_options):
    """A headless chromium page (Playwright driving Debian's chromium; it cannot download its
    own here): yields (browser, page); closes both on exit."""
    from playwright.sync_api import sync_playwright

    path = require_chromium()
    pw = sync_playwright().start()
    try:
        browser = pw.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        try:
            yield browser, new_page(browser, **page_options)
        finally:
            browser.close()
    finally:
        pw.stop()


#: An in-page record of the frames that draw points, installed in every tab before the viewer's
#: scripts run (:func:`new_page`): ``window.__lvDrawn.frames`` counts the animation frames that
#: drew points, ``.pts`` is how many points the last of them drew. Reading it is a round trip that
#: draws nothing; a screenshot waits for a frame of its own, drawn on the CPU by software WebGL
#: (docs/measured.md, 'Suite time'). bench/bench_viewer.py's SETTLE_JS without its read-back of
#: the canvas.
DRAWN_JS = """
(() => {
  if (window.__lvDrawn) return;
  const s = window.__lvDrawn = {frames: 0, pts: 0};
  let drawn = 0;
  for (const P of [WebGL2RenderingContext.prototype, WebGLRenderingContext.prototype]) {
    const da = P.drawArrays;
    P.drawArrays = function (mode, first, count) {
      if (mode === this.POINTS) drawn += count;
      return da.call(this, mode, first, count);
    };
  }
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((t) => {
    drawn = 0;
    cb(t);
    if (drawn > 0) { s.frames += 1; s.pts = drawn; }
  });
})();
"""


def new_page(browser, **page_options):
    """A new tab of ``browser`` at the tests' viewport, whose Playwright actions (clicks,
    locators, downloads) wait up to ``WAIT_S`` (Playwright's own default, 30 s, is a wall-clock
    limit a loaded machine overruns), recording the frames that draw points (``DRAWN_JS``,
    :func:`wait_drawn`)."""
    page = browser.new_page(viewport=VIEWPORT, **page_options)
    page.set_default_timeout(WAIT_S * 1e3)
    page.add_init_script(DRAWN_JS)
    return page


def wait_for(cond, timeout=WAIT_S, step=0.05, what="condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(step)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def connect(app, page, known: set[int], dpr: float | None = None):
    """Load the viewer in ``page``; return the new ClientView (waits for its camera state).
    ``dpr``: the canvas's resolution in device pixels per CSS pixel (viser's ``fixedDpr``; by
    default the page's, 1): below 1 software WebGL draws fewer pixels (0.5: a quarter) in the
    same page layout (clicks, :func:`project`, the panel and screenshots are in CSS pixels)."""
    page.goto(app.url if dpr is None else f"{app.url.rstrip('/')}/?fixedDpr={dpr:g}")
    view = wait_for(lambda: next((v for k, v in list(app.views.items()) if k not in known), None),
                    what="the tab's websocket connection")
    known.add(view.client.client_id)
    wait_camera(view.client, "the tab's camera message")
    return view


def wait_drawn(page, view, timeout: float = WAIT_S) -> int:
    """Wait until the tab of ``view`` has drawn a frame with every point of its first view
    (the coarse level of each layer, :meth:`lunarviz.viewer.levels.TabLevels.counts`): the
    scene arrived and the cloud went to WebGL whole. An in-page condition (``DRAWN_JS``):
    nothing is drawn for the check, unlike :func:`wait_rendered`'s screenshots. Returns the
    points drawn."""
    wait_for(lambda: view.levels.layers and hasattr(view, "gui_point"), timeout=timeout,
             what="the tab's scene and GUI")
    want = sum(a for a, _ in view.levels.counts().values())
    last = [0, 0]

    def drawn():
        last[:] = page.evaluate("() => (s => s ? [s.frames, s.pts] : [0, 0])(window.__lvDrawn)")
        return last[1] >= want and last[1]

    try:
        return wait_for(drawn, timeout=timeout, step=0.2, what="a frame of the whole first view")
    except TimeoutError as e:
        raise TimeoutError(f"{e} ({want} points; {last[0]} frames drew points, the last "
                           f"{last[1]})") from None


def wait_camera(client, what: str = "the camera message") -> None:
    """Wait until the browser has sent its camera state (viser raises before it has)."""

    def has_camera():
        try:
            return client.camera.image_height > 0
        except AssertionError:
            return False

    wait_for(has_camera, what=what)


def set_camera(view, position, look_at, up, timeout=WAIT_S):
    """Set the tab's camera from the server and wait until the browser has applied it."""
    cam = view.client.camera
    event = threading.Event()
    target = np.asarray(look_at, float)
    target_pos = np.asarray(position, float)

    def on_update(c):
        if (np.allclose(c.look_at, target, atol=1e-4)
                and np.allclose(c.position, target_pos, atol=1e-4)):
            event.set()

    cam.on_update(on_update)
    cam.up_direction = tuple(float(v) for v in up)
    cam.position = tuple(float(v) for v in position)
    cam.look_at = tuple(float(v) for v in look_at)
    if not event.wait(timeout):
        raise TimeoutError("the browser did not echo the camera pose")
    # Let the orbit controls settle (damping after a drag keeps moving the camera); project()
    # then uses the pose the browser last reported. Best effort, as before: at most 10 s (no
    # failure when it keeps moving; a click's check then says so).
    t0 = time.time()
    while time.time() - t0 < 10.0:
        ts = cam.update_timestamp
        time.sleep(0.4)
        if cam.update_timestamp == ts:
            break


#: The canvas's box per page (:func:`canvas_box`).
_canvas_boxes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def canvas_box(page) -> dict:
    """The viewer canvas's box on ``page`` (CSS pixels), asked once per page: the tab's size is
    fixed (``VIEWPORT``) and the canvas fills it behind the GUI panel. Each ask is a round trip
    to the renderer's main thread, which waits behind the frame software WebGL is drawing
    (docs/measured.md, 'Suite time')."""
    box = _canvas_boxes.get(page)
    if box is None:
        box = page.locator("canvas").first.bounding_box()
        if box and box["width"] > 0 and box["height"] > 0:
            _canvas_boxes[page] = box
    return box


def project(page, view, p_world) -> np.ndarray:
    """(m, 2) CSS-pixel page positions of world points (OpenCV camera model with the tab's
    pose and vertical fov over the canvas's box; the camera's image_width/height are the
    render buffer's, which viser shrinks when frames are slow)."""
    import viser.transforms as vtf

    cam = view.client.camera
    box = canvas_box(page)
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    pc = (np.asarray(p_world, float).reshape(-1, 3) - np.asarray(cam.position)) @ R
    W, H = box["width"], box["height"]
    f = (H / 2) / np.tan(cam.fov / 2)
    return np.stack([box["x"] + W / 2 + f * pc[:, 0] / pc[:, 2],
                     box["y"] + H / 2 + f * pc[:, 1] / pc[:, 2]], axis=1)


def screenshot(page) -> np.ndarray:
    """(H, W, 3) uint8 RGB screenshot of the page."""
    import cv2

    png = page.screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]


def cloud_pixels(img: np.ndarray, panel_px: int = PANEL_PX) -> int:
    """Pixels left of the GUI panel that are not the white background."""
    a = img[:, : img.shape[1] - panel_px].astype(np.int16)
    return int((a.min(axis=2) < 235).sum())


def wait_rendered(page, min_pixels: int = 2000, timeout: float = WAIT_S) -> np.ndarray:
    """Screenshots until the cloud is drawn and two in a row agree pixel for pixel (the
    render settled, fade-in done); returns the last one.

    (``ClientHandle.get_render`` would be the natural round trip, but after it the browser
    stops echoing server-set camera poses in viser 1.1, so the tests do not use it.)
    """
    t0, last, pixels, change = time.time(), None, 0, float("nan")
    while time.time() - t0 < timeout:
        img = screenshot(page)
        a = img[:, : img.shape[1] - PANEL_PX].astype(np.int16)
        pixels = cloud_pixels(img)
        change = np.abs(a - last).mean() if last is not None else float("nan")
        if pixels >= min_pixels and change < 0.05:
            return img
        last = a
        time.sleep(0.05)
    raise TimeoutError(f"the cloud was not drawn within {timeout:.0f} s (last screenshot: "
                       f"{pixels} cloud pixels of {min_pixels}, mean change {change:.3f})")


def panel_text(page) -> str:
    """The tab's point panel as rendered text: from "Point <i>" to its "flags:" line (one
    ``innerText`` read of the page; an XPath over every element is slow in a busy
    software-WebGL tab: docs/measured.md, 'Suite time')."""
    m = re.search(r"Point \d+.*?flags:[^\n]*", page.evaluate("document.body.innerText"), re.S)
    return m.group(0) if m else ""
