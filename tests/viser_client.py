"""A headless viser client that speaks viser's real websocket protocol, and a ``lunarviz serve``
subprocess to point it at (load tests and benchmarks).

The wire format is viser 1.1's (``viser/infra/_infra.py``, ``_message_producer``; the browser's
``WebsocketClientWorker.ts`` / ``BinaryMessageDecode.ts``):

* subprotocol ``viser-v<version>`` (the server rejects any other version);
* server -> client: one binary frame per window of messages, laid out as
  ``[u64 LE inner size][u64 LE compressed size][zstd(msgpack)][pad to 8][binary buffers...]``;
  the msgpack is ``{"messages": [...], "timestampSec", "binaryBufferLengths"}`` and numpy arrays
  are placeholders ``{"__binary_index": i, "dtype": "<f4"}`` into the buffers (each 8-aligned);
* client -> server: one plain msgpack dict per message, ``{"type": "<MessageClass>", ...}``.

A client connects, sends a ``ViewerCameraMessage`` (viser registers a client, and runs the
app's ``on_client_connect``, on its first camera message, as the browser does once it renders),
receives the scene and GUI, and clicks with the ``ScenePointerMessage`` a browser's click sends
(``App.tsx``, ``sendClickMessage``). The protocol itself is viser's; only this small decoder is
written here (viser ships no Python client).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec.msgpack
import numpy as np
import viser
import websockets.asyncio.client
import websockets.exceptions
import zstandard
from viewer_browser import free_port
from websockets.typing import Subprotocol

FOV, W, H = 1.0, 1280, 800  # the load clients' camera (vertical fov, image size)
PANEL_PLACEHOLDER = "_Click a point of the cloud._"  # the point panel's first content (app.py)
POINT_RE = re.compile(r"\*\*Point (\d+)\*\*")
DEPTH_RE = re.compile(r"- depth: \*\*(\S+) ± (\S+) mm\*\*")
CONDITION_RE = re.compile(r"- condition: \*\*\((\S+)\)\*\*")


# ---------------------------------------------------------------------------- wire format
def _resolve(obj, frame: bytes, offsets: list[int], lengths: list[int]):
    """Replace binary placeholders by numpy views into ``frame`` (in place for containers)."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            i = obj["__binary_index"]
            dt = np.dtype(obj["dtype"])
            return np.frombuffer(frame, dt, lengths[i] // dt.itemsize, offsets[i])
        for k, v in obj.items():
            obj[k] = _resolve(v, frame, offsets, lengths)
        return obj
    if isinstance(obj, list):
        return [_resolve(v, frame, offsets, lengths) for v in obj]
    return obj


def decode_frame(frame: bytes, dctx: zstandard.ZstdDecompressor) -> list[dict]:
    """The messages of one server -> client websocket frame (arrays as numpy views)."""
    inner_len = int.from_bytes(frame[0:8], "little")
    comp_len = int.from_bytes(frame[8:16], "little")
    inner = dctx.decompress(frame[16:16 + comp_len], max_output_size=inner_len)
    payload = msgspec.msgpack.decode(inner)
    lengths = list(payload.get("binaryBufferLengths", ()))
    offsets, off = [], 16 + comp_len
    for n in lengths:
        off += (8 - off % 8) % 8
        offsets.append(off)
        off += n
    if off > len(frame):
        raise ValueError(f"frame of {len(frame)} bytes too short for its buffers ({off})")
    return [_resolve(m, frame, offsets, lengths) for m in payload["messages"]]


def camera_message(position, look_at, up, fov: float = 1.0, width: int = 1280,
                   height: int = 800) -> dict:
    """The ``ViewerCameraMessage`` a browser sends (pose T_world_camera, OpenCV axes)."""
    import viser.transforms as vtf

    p, t, u = (np.asarray(v, float) for v in (position, look_at, up))
    z = (t - p) / np.linalg.norm(t - p)
    x = np.cross(-u, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    wxyz = vtf.SO3.from_matrix(np.stack([x, y, z], axis=1)).wxyz
    return {"type": "ViewerCameraMessage", "wxyz": [float(v) for v in wxyz],
            "position": [float(v) for v in p], "fov": float(fov), "near": 0.01, "far": 1000.0,
            "image_height": int(height), "image_width": int(width),
            "look_at": [float(v) for v in t], "up_direction": [float(v) for v in u]}


def click_message(origin, direction, screen_pos=(0.5, 0.5)) -> dict:
    """The ``ScenePointerMessage`` of a browser click (App.tsx ``sendClickMessage``)."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    return {"type": "ScenePointerMessage", "event_type": "click",
            "ray_origin": [float(v) for v in origin], "ray_direction": [float(v) for v in d],
            "screen_pos": [[float(screen_pos[0]), float(screen_pos[1])]], "modifier": None}


# ---------------------------------------------------------------------------- the client
@dataclass
class PanelAnswer:
    """One content update of the point panel (the answer to a click)."""

    t: float  # time.perf_counter() at reception
    content: str

    @property
    def index(self) -> int | None:
        m = POINT_RE.search(self.content)
        return int(m.group(1)) if m else None


@dataclass
class ProtocolClient:
    """One viser client over a real websocket (see the module docstring).

    Attributes (filled while connected):
        gui: uuid -> (message type, props) of every GUI element created for this client.
        markdown: uuid -> current markdown of each markdown element.
        scene: node name -> create message (removed nodes dropped).
        panel_uuid: uuid of the point panel ("Selection" folder), once the GUI arrived.
        answers: every update of the point panel, in arrival order.
        foreign: GUI updates naming a uuid this client never created (crosstalk).
        n_messages, n_bytes: totals received.
    """

    url: str
    camera: dict
    gui: dict = field(default_factory=dict)
    markdown: dict = field(default_factory=dict)
    scene: dict = field(default_factory=dict)
    panel_uuid: str | None = None
    answers: list = field(default_factory=list)
    foreign: list = field(default_factory=list)
    n_messages: int = 0
    n_bytes: int = 0
    closed_error: BaseException | None = None

    async def connect_raw(self, timeout: float = 120.0) -> ProtocolClient:
        """Open the websocket and start reading (no camera message yet)."""
        ws_url = self.url.replace("http://", "ws://", 1)
        self._changed = asyncio.Event()
        self._dctx = zstandard.ZstdDecompressor()
        self.ws = await websockets.asyncio.client.connect(
            ws_url, subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None, compression=None, open_timeout=timeout)
        self._reader = asyncio.create_task(self._read())
        return self

    async def connect(self, timeout: float = 120.0) -> ProtocolClient:
        """Connect as a browser tab does: open, send the camera, wait for the GUI and cloud."""
        await self.connect_raw(timeout)
        await self.send(self.camera)
        await self.wait_for(lambda: self.panel_uuid is not None, timeout, "the GUI")
        await self.wait_for(lambda: "/cloud" in self.scene, timeout, "the point cloud")
        return self

    async def send(self, message: dict) -> None:
        await self.ws.send(msgspec.msgpack.encode(message))

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await self.ws.close()
        with contextlib.suppress(BaseException):
            await self._reader

    async def _read(self) -> None:
        try:
            async for frame in self.ws:
                t = time.perf_counter()
                self.n_bytes += len(frame)
                for m in decode_frame(frame, self._dctx):
                    self.n_messages += 1
                    self._apply(m, t)
                self._changed.set()
        except websockets.exceptions.ConnectionClosed as e:
            self.closed_error = e
            self._changed.set()

    def _apply(self, m: dict, t: float) -> None:
        typ = m.get("type", "")
        if typ.startswith("Gui") and typ.endswith("Message") and "props" in m and "uuid" in m:
            self.gui[m["uuid"]] = (typ, m["props"])
            if typ == "GuiMarkdownMessage":
                self.markdown[m["uuid"]] = m["props"].get("_markdown", "")
                if self.markdown[m["uuid"]] == PANEL_PLACEHOLDER:
                    self.panel_uuid = m["uuid"]
        elif typ == "GuiUpdateMessage":
            uuid = m["uuid"]
            if uuid not in self.gui:
                self.foreign.append(m)
                return
            if "_markdown" in m["updates"]:
                self.markdown[uuid] = m["updates"]["_markdown"]
                # viser creates a markdown element empty and sends its content as an update
                # (merged into the create message only when both leave in one window)
                if self.panel_uuid is None and self.markdown[uuid] == PANEL_PLACEHOLDER:
                    self.panel_uuid = uuid
                if uuid == self.panel_uuid:
                    self.answers.append(PanelAnswer(t, self.markdown[uuid]))
        elif typ == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif "name" in m and "props" in m and typ.endswith("Message"):
            self.scene[m["name"]] = m
        elif typ == "RemoveSceneNodeMessage":
            self.scene.pop(m["name"], None)

    async def wait_for(self, cond, timeout: float, what: str):
        deadline = time.perf_counter() + timeout
        while True:
            v = cond()
            if v:
                return v
            if self.closed_error is not None:
                raise ConnectionError(f"connection closed waiting for {what}: "
                                      f"{self.closed_error!r}")
            left = deadline - time.perf_counter()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
            self._changed.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._changed.wait(), left)

    async def click(self, origin, direction, expect: int | None, timeout: float = 60.0):
        """Send a click and wait for the point panel's answer.

        Args:
            origin, direction: the ray (scene frame).
            expect: the point index the answer must name (None: the "no point" message).
            timeout: seconds to wait (a ceiling for a lost answer, not a speed target).

        Returns:
            (latency in s, the answer).
        """
        n0 = len(self.answers)
        t0 = time.perf_counter()
        await self.send(click_message(origin, direction))

        def answered():
            for a in self.answers[n0:]:
                if (a.index == expect) if expect is not None else (a.index is None):
                    return a
            return None

        a = await self.wait_for(answered, timeout, f"the answer to a click on point {expect}")
        return a.t - t0, a

    def cloud_points(self) -> np.ndarray:
        """(n, 3) float32 positions of the point cloud this client received."""
        return np.asarray(self.scene["/cloud"]["props"]["points"]).reshape(-1, 3)


# ---------------------------------------------------------------------------- load
def plan_clicks(ref, k: int, n_clients: int, n_clicks: int, rng) -> dict:
    """Camera and clicks of load client ``k`` of ``n_clients`` on ``ref`` (a ViewerApp built on
    the served data, not started): rays from its camera through known points.

    Returns dict(camera=ViewerCameraMessage, origin=(3,), rays=[(direction (3,), aimed index,
    expected index)] with consecutive expected indices distinct (an unchanged panel sends no
    update, so a repeated answer would be invisible)."""
    d = ref.data
    n = d.plane.normal
    e1, _ = d.plane.basis()
    cam0 = d.cameras[0].centre_mm if d.cameras else ref.centre_mm + 1500.0 * n
    # the viewer's initial camera, shifted sideways per client: each client sees its own rays
    pos = ref.to_world(ref.centre_mm + 1.25 * (cam0 - ref.centre_mm) + 150.0 * n
                       + (k - n_clients / 2) * 25.0 * e1).astype(float)
    finite = np.flatnonzero(np.isfinite(d.points_mm).all(axis=1))
    pool = []
    for i in rng.choice(finite, 120, replace=False):
        direction = ref.world[i].astype(float) - pos
        pick = ref.pick_ray(pos, direction, FOV, H)
        if pick is not None:
            pool.append((direction, int(i), pick.index))
    rays, last = [], None
    while len(rays) < n_clicks:
        r = pool[rng.integers(len(pool))]
        if r[2] != last:
            rays.append(r)
            last = r[2]
    return dict(camera=camera_message(pos, (0.0, 0.0, 0.0), n, FOV, W, H), origin=pos, rays=rays)


async def run_load(url: str, plans: list[dict], rss, marks=(), timeout: float = 60.0) -> dict:
    """Connect every client at once, then all click concurrently (each waits for its answer
    before its next click). ``rss()`` is sampled when every client has made ``marks`` clicks
    (and at the end, key -1).

    Returns:
        dict(clients, latencies (per client, s), rss {mark: MB}, t_connect, t_clicks).
    """
    t0 = time.perf_counter()
    clients = await asyncio.gather(*[ProtocolClient(url, p["camera"]).connect() for p in plans])
    t_connect = time.perf_counter() - t0
    barrier = {m: asyncio.Event() for m in marks}
    reached = {m: 0 for m in marks}
    samples = {}
    latencies = [[] for _ in plans]

    async def drive(k: int):
        c, p = clients[k], plans[k]
        for j, (direction, _, expect) in enumerate(p["rays"]):
            if j in barrier:  # all clients pause here so RSS is read at a common point
                reached[j] += 1
                if reached[j] == len(clients):
                    samples[j] = rss()
                    barrier[j].set()
                await barrier[j].wait()
            lat, _ = await c.click(p["origin"], direction, expect, timeout=timeout)
            latencies[k].append(lat)

    t1 = time.perf_counter()
    await asyncio.gather(*[drive(k) for k in range(len(clients))])
    t_clicks = time.perf_counter() - t1
    samples[-1] = rss()
    await asyncio.sleep(0.5)  # late (crosstalk) messages would arrive now
    out = dict(clients=clients, latencies=latencies, rss=samples, t_connect=t_connect,
               t_clicks=t_clicks)
    await asyncio.gather(*[c.close() for c in clients])
    return out


async def churn(url: str, plans: list[dict], rounds: int, rss, timeout: float = 120.0) -> list:
    """Connect/disconnect churn: ``rounds`` times, every client (one per plan) connects, makes 3
    clicks (each answered) and leaves, every other one with 3 more clicks still in flight.
    Returns ``rss()`` after each round (1 s after its clients left)."""
    out = []

    async def visit(k: int, p: dict):
        c = await ProtocolClient(url, p["camera"]).connect(timeout=timeout)
        for direction, _, expect in p["rays"][:3]:
            await c.click(p["origin"], direction, expect, timeout=timeout)
        if k % 2:
            for direction, _, _ in p["rays"][3:6]:
                await c.send(click_message(p["origin"], direction))
        await c.close()

    for _ in range(rounds):
        await asyncio.gather(*[visit(k, p) for k, p in enumerate(plans)])
        await asyncio.sleep(1.0)
        out.append(round(rss(), 1))
    return out


# ---------------------------------------------------------------------------- the server
def _default_sigint() -> None:
    """In the server's child before exec: SIGINT back to its default. A test run started in
    the background of a non-interactive shell (``cmd &``, as a CI step or a script) inherits
    SIGINT ignored; Python then installs no Ctrl-C handler, :meth:`ServeProcess.stop`'s SIGINT
    did nothing and every stop waited its 10 s before the kill."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class ServeProcess:
    """``lunarviz serve SESSION --port P`` in a subprocess (stdout/stderr to files).

    Args:
        session: what to serve (a session folder or a cloud file).
        out_dir: where ``serve.stdout`` / ``serve.stderr`` go.
        port: port (default: a free one).
        timeout: seconds to wait for the "at http://" line.
    """

    def __init__(self, session: Path, out_dir: Path, port: int | None = None,
                 timeout: float = 120.0):
        self.port = port or free_port()
        out_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path, self.stderr_path = out_dir / "serve.stdout", out_dir / "serve.stderr"
        env = dict(os.environ, LUNARVIZ_PROGRESS="0", PYTHONUNBUFFERED="1")
        with open(self.stdout_path, "wb") as so, open(self.stderr_path, "wb") as se:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "lunarviz.cli", "serve", str(session), "--port",
                 str(self.port)], stdout=so, stderr=se, env=env, preexec_fn=_default_sigint)
        t0 = time.time()
        while "at http://" not in self.stdout_path.read_text(errors="replace"):
            if self.proc.poll() is not None:
                raise RuntimeError(f"lunarviz serve exited with {self.proc.returncode}: "
                                   f"{self.stderr().strip()[-2000:]}")
            if time.time() - t0 > timeout:
                self.stop()
                raise TimeoutError(f"lunarviz serve did not start within {timeout:.0f} s")
            time.sleep(0.1)
        self.url = f"http://127.0.0.1:{self.port}/"

    def rss_mb(self) -> float:
        """Resident set size of the server process, MB (VmRSS)."""
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        raise RuntimeError("no VmRSS")

    def cpu_s(self) -> float:
        """User + system CPU seconds of the server process so far."""
        f = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)

    def __enter__(self) -> ServeProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
