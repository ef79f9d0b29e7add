"""Makers of bad (and awkward-but-valid) inputs for the robustness corpus.

Everything here is small and made in a few milliseconds: 64x48 images, PNG headers crafted
byte by byte (a 60000x60000 "image" is a 70-byte file), a 181x136 copy of the bundled demo
session with its calibration scaled to match.
"""

from __future__ import annotations

import json
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "assets" / "demo"
CHESSBOARDS = REPO / "tests" / "data" / "opencv_stereo_chessboard"
PAPER_MODEL = REPO / "lunarviz" / "models" / "paper.toml"


# ----------------------------------------------------------------------------------- images


def noise(h: int = 48, w: int = 64, channels: int = 0, dtype=np.uint8, seed: int = 0):
    """A random image (textured, so it is not 'uniform')."""
    rng = np.random.default_rng(seed)
    top = 255 if dtype == np.uint8 else 65535
    shape = (h, w) if not channels else (h, w, channels)
    return rng.integers(0, top + 1, shape).astype(dtype)


def write_png(path: Path, img: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(path.suffix or ".png", img)
    assert ok
    path.write_bytes(buf.tobytes())
    return path


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(
        ">I", zlib.crc32(kind + data) & 0xFFFFFFFF
    )


def huge_png(path: Path, w: int = 60000, h: int = 60000) -> Path:
    """A valid PNG signature and IHDR claiming w x h 8-bit grey pixels, with a tiny IDAT:
    a decoder that trusts the header allocates w*h bytes (3.6 GB here) before failing."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    data = (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr)
        + _chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + _chunk(b"IEND", b"")
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def truncate(path: Path, fraction: float = 0.5) -> Path:
    """Cut a file to ``fraction`` of its length (a copy interrupted mid-way)."""
    data = path.read_bytes()
    path.write_bytes(data[: max(1, int(len(data) * fraction))])
    return path


def corrupt(path: Path) -> Path:
    """Keep the PNG/JPEG signature, overwrite everything after it with noise."""
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(1)
    data[8:] = rng.integers(0, 256, len(data) - 8).astype(np.uint8).tobytes()
    path.write_bytes(bytes(data))
    return path


def to_16bit(src: Path, dst: Path, bits: int = 12) -> Path:
    """The same picture as a 16-bit grey PNG holding ``bits``-bit values (a 12-bit sensor)."""
    g = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
    return write_png(dst, (g.astype(np.uint16) << (bits - 8)))


def to_colour(src: Path, dst: Path, alpha: bool = False) -> Path:
    """The same picture as 8-bit BGR (or BGRA, alpha a gradient)."""
    g = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
    img = cv2.merge([g, g, g])
    if alpha:
        a = np.linspace(255, 128, g.shape[1], dtype=np.uint8)[None, :].repeat(g.shape[0], 0)
        img = cv2.merge([g, g, g, a])
    return write_png(dst, img)


# ----------------------------------------------------------------------------- sessions


def tiny_session(dst: Path, scale: float = 0.2) -> Path:
    """A valid session: the bundled demo pair resized by ``scale`` (907x680 -> 181x136), its
    calibration's K scaled to match (pixel centres: c' = (c + 0.5) s - 0.5)."""
    from lunarviz.calibration.rig import load_rig, make_rig, save_rig

    dst.mkdir(parents=True, exist_ok=True)
    rig = load_rig(DEMO / "calibration.yaml")
    w, h = rig.image_size
    W, H = round(w * scale), round(h * scale)
    sx, sy = W / w, H / h
    for name in ("left", "right"):
        img = cv2.imread(str(DEMO / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        write_png(dst / f"{name}.png", cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA))

    def K(k):
        k = k.copy()
        k[0, 0] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
        return k

    save_rig(make_rig(K(rig.K1), rig.D1, K(rig.K2), rig.D2, rig.R, rig.T, (W, H)),
             dst / "calibration.yaml")
    return dst


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def calibration_json(path: Path, **changes) -> Path:
    """A valid JSON calibration (64x48 px, 100 mm baseline) with ``changes`` applied
    (a value of ``...`` deletes the key)."""
    d = {
        "K1": [[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]],
        "D1": [0, 0, 0, 0, 0],
        "K2": [[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]],
        "D2": [0, 0, 0, 0, 0],
        "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        "T": [-100.0, 0, 0],
        "image_size": [64, 48],
    }
    for k, v in changes.items():
        if v is ...:
            d.pop(k, None)
        else:
            d[k] = v
    path.parent.mkdir(parents=True, exist_ok=True)
    # allow_nan: json writes NaN, which Python's json (and lunarviz) reads back as float nan
    path.write_text(json.dumps(d, allow_nan=True))
    return path


def pair_session(root: Path, left: np.ndarray, right: np.ndarray, calibration: bool = True):
    """A session of two given images and (optionally) a matching JSON calibration."""
    write_png(root / "left.png", left)
    write_png(root / "right.png", right)
    if calibration:
        calibration_json(root / "calibration.json",
                         image_size=[int(left.shape[1]), int(left.shape[0])])
    return root


def chessboard_views(dst: Path, names=("01", "02", "03", "04")) -> Path:
    """Real OpenCV sample chessboard pairs (640x480 JPEG, 10x7 squares) copied to ``dst``."""
    dst.mkdir(parents=True, exist_ok=True)
    for n in names:
        for side in ("left", "right"):
            shutil.copy(CHESSBOARDS / f"{side}{n}.jpg", dst / f"{side}{n}.jpg")
    return dst


# -------------------------------------------------------------------------------- clouds


def ply(path: Path, points: np.ndarray) -> Path:
    """An ASCII PLY of (n, 3) float points (n may be 0)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    head = (
        "ply\nformat ascii 1.0\n"
        f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    )
    body = "".join(f"{x} {y} {z}\n" for x, y, z in pts)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + body)
    return path


def grid_points(n: int = 30, spacing_mm: float = 5.0, z_mm: float = 1500.0) -> np.ndarray:
    """(n*n, 3) points on a flat patch in front of the origin (a flat ground scan)."""
    u = np.arange(n) * spacing_mm
    x, y = np.meshgrid(u - u.mean(), u - u.mean())
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z_mm)], axis=1)


# ------------------------------------------------------------------------ rover products
# Real Mars 2020 products (tests/data/m20_stereo_pds_sol709_711), via tests/pds_inputs.py.


def product_session(dst: Path, *products: Path) -> Path:
    """A session folder holding just the given products (copied)."""
    dst.mkdir(parents=True, exist_ok=True)
    for p in products:
        shutil.copy(p, dst / p.name)
    return dst


def small_bayer_session(dst: Path) -> Path:
    """Two raw Bayer products (PDS4 labels, Mastcam-Z 63 mm, a 512x256 window of each test
    crop, models moved to the window): a session of products that reconstructs in seconds."""
    import pds_inputs as P

    for src in (P.ZL, P.ZR):
        P.pds4(src, dst, window=(256, 128, 512, 256))
    return dst


def u16_navcam_session(dst: Path) -> Path:
    """The Navcam pair's 15-bit samples as 16-bit grey PNGs (a 512x256 window), no
    calibration: an uncalibrated 16-bit pair of a real rover."""
    import pds_inputs as P

    from lunarviz.products import read_product

    for name, src in (("left", P.NL), ("right", P.NR)):
        write_png(dst / f"{name}.png", read_product(src).dn[112:368, 256:768])
    return dst
