"""``lunarviz serve [SESSION_DIR | CLOUD.ply/.pcd]``: the inspection viewer in the browser."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .argtypes import integer


def register(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "serve",
        help="inspect a session (or a point cloud) in the browser",
        description="Open a session folder in the browser viewer: the rut in 3D coloured by "
        "image, depth, soil state, hardness or depth uncertainty; click a point to read its "
        "depth, condition, state(s) and hardness; sample it by the paper's overlap rule or with "
        "a circle; export PLY/CSV. The session is reconstructed first when output/ is missing "
        "or stale. A .ply/.pcd point cloud (e.g. a LiDAR scan, mm) is measured the same way. "
        "A traverse folder (lunarviz batch's TRAVERSE_DIR) opens its station map: click a station "
        "to open its session. Without an argument, the bundled demo session (assets/demo).",
    )
    p.add_argument("input", nargs="?", default=None, metavar="SESSION_DIR|CLOUD|TRAVERSE_DIR",
                   help="session folder, a .ply/.pcd point cloud, or a traverse folder "
                   "(default: the demo)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1, this machine only)")
    p.add_argument("--port", type=integer(0, 65535), default=8080,
                   help="port (default 8080; 0: any free port)")
    p.add_argument("--units", choices=("mm", "m"), default="mm",
                   help="units of a point-cloud file's coordinates (default mm)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..errors import InputError
    from ..viewer.data import open_any

    if not 0 <= args.port < 65536:
        raise InputError(f"--port {args.port}: expected 0-65535 (0: any free port)")
    from ..viewer.app import ViewerApp, check_port_free, mmap_large_buffers

    check_port_free(args.host, args.port)  # before a possibly long reconstruction
    from ..viewer.traverse import is_traverse_dir

    if is_traverse_dir(args.input):  # a traverse folder: the station map (viewer/traverse.py)
        return _serve_traverse(args)
    mmap_large_buffers()  # before loading: keeps the long-lived server's heap compact
    _say_if_reconstructing(args.input)
    data = open_any(args.input, units=args.units)
    app = ViewerApp(data, host=args.host, port=args.port).start()
    sys.stdout.write(f"lunarviz serve: {data.source} ({len(data)} points) at {app.url} "
                     "(Ctrl+C to stop)\n")
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        sys.stdout.write(f"lunarviz serve: listening on {args.host}: reachable from other "
                         "machines\n")
    sys.stdout.flush()
    app.serve_forever()
    return 0


def _serve_traverse(args) -> int:
    from ..viewer.traverse import TraverseViewer

    viewer = TraverseViewer(args.input, host=args.host, port=args.port).start()
    sys.stdout.write(f"lunarviz serve: traverse {args.input} ({len(viewer.stations)} stations) "
                     f"at {viewer.url} (Ctrl+C to stop)\n")
    sys.stdout.flush()
    viewer.serve_forever()
    return 0


def _say_if_reconstructing(path) -> None:
    """One line on stderr before a session's stale result is reconstructed again for the
    viewer: it is redone with the settings it was made with (report.json's ``made_with``:
    ``--method sparse`` stays sparse), never silently and never with other settings."""
    from ..errors import LunarvizError
    from ..output import REPORT
    from ..reconstruct import fingerprint, is_fresh, made_with, made_with_text, output_config
    from ..session import open_session

    if path is None:
        from ..scenes.demo import bundled_demo_path

        path = bundled_demo_path()
    if not Path(path).is_dir():
        return
    try:
        session = open_session(path)
        cfg = output_config(session)
        if is_fresh(session, fingerprint(session, cfg)):
            return
        flags = made_with_text(made_with(session, cfg))
    except LunarvizError:  # open_any says what is wrong
        return
    if not (session.output / REPORT).is_file():  # no result of the user's to replace: a
        return  # first reconstruction says nothing (a refused input stays one line)
    how = f"with {flags}, as it was made" if flags else "with the session's own settings"
    sys.stderr.write(f"lunarviz serve: {session.output}: out of date (its inputs, session.toml "
                     f"or lunarviz changed since it was made, or a file is missing): "
                     f"reconstructing it {how}\n")
    sys.stderr.flush()
