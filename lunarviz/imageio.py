"""Reading input images: the one place lunarviz decodes an image file.

:func:`read_image` refuses, with one-line messages naming the file, what OpenCV alone turns
into ``None`` (with libpng/OpenCV chatter on the terminal), a traceback or a vague
"unreadable": a missing or empty file, a file that is no image, a truncated or corrupt one,
and a header claiming more pixels than :data:`MAX_PIXELS` (refused before any pixel buffer
is allocated: OpenCV raises cv2.error above 2^30 pixels and tries to allocate below).

What a camera legitimately produces is converted, not refused: 16-bit images (12-bit
sensors often store 0..4095 in 16 bits, so the shift to 8 bits follows the highest bit in
use, not a fixed >> 8 that would leave them nearly black), grey or colour, and an alpha
channel (dropped). The same conversions for arrays already in memory: :func:`to_u8` (depth)
and :func:`to_gray_u8` (to 8-bit grey), the one grey converter every stage uses. A stereo
pair deeper than 8 bits is brought to 8 bits for matching by :func:`pair_to_u8` instead: one
gain and offset for both images, from their joint percentiles (a rover frame's samples often
fill a few of the bits the highest one in use implies; see docs/measured.md).

Validation uses Pillow (header only, then a full decode that raises on truncation without
printing to the terminal); the pixels come from OpenCV so that orientation and colour
order (BGR) are OpenCV's, as everywhere else in lunarviz.
"""

from __future__ import annotations

import io
import logging
import re
import struct
import warnings
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError, LunarvizError
from .products import is_product, read_product

#: Largest image accepted, in pixels (64 Mpx: 8000 x 8000; the paper's camera is 5 Mpx).
MAX_PIXELS = 64_000_000
#: :func:`pair_to_u8`: the percentiles of a pair's joint samples mapped to 0 and 255
PAIR_STRETCH_PCT = (0.5, 99.5)


def to_u8(img: np.ndarray) -> np.ndarray:
    """Any integer or float image -> uint8, every channel alike (uint8 comes back as it is).

    Integers: drop the bits above the highest one in use (a 12-bit image stored in 16 bits,
    0..4095, becomes ``>> 4``; a full 16-bit one ``>> 8``), so a sensor's grey levels keep all
    256 steps of the 8-bit scale whatever container they came in, and the two images of a pair
    (same sensor, same depth) keep one common gain. Negative values clip to 0. Floats (and
    bool): scaled so that the maximum maps to 255 (NaN and inf as 0).
    """
    if img.dtype == np.uint8:
        return img
    if np.issubdtype(img.dtype, np.integer):
        a = np.clip(img.astype(np.int64), 0, None)
        top = int(a.max()) if a.size else 0
        shift = max(0, top.bit_length() - 8)
        return (a >> shift).astype(np.uint8)
    f = np.nan_to_num(img.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    top = float(f.max()) if f.size else 0.0
    if top <= 0:
        return np.zeros(img.shape, np.uint8)
    return np.clip(np.round(f * (255.0 / top)), 0, 255).astype(np.uint8)


def pair_to_u8(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A stereo pair of any depth -> uint8, both images with ONE gain and offset.

    An 8-bit pair comes back as it is. Otherwise the :data:`PAIR_STRETCH_PCT` percentiles of
    both images' samples together (every channel, every 4th row and column) are mapped to 0
    and 255, linearly, clipped: the two images keep one common gain, as matching needs, and
    the grey levels in use fill the 8-bit scale whatever bits the container or a few bright
    pixels suggest (:func:`to_u8`'s highest-bit shift keeps only the levels of the bits in
    use; docs/measured.md compares the two on rover pairs).
    Bool images and pairs without a finite sample go through :func:`to_u8` each.
    """
    a, b = np.asarray(left), np.asarray(right)
    if a.dtype == np.uint8 and b.dtype == np.uint8:
        return a, b
    if a.dtype == np.bool_ or b.dtype == np.bool_:
        return to_u8(a), to_u8(b)
    sample = np.concatenate([a[::4, ::4].ravel(), b[::4, ::4].ravel()]).astype(np.float64)
    sample = sample[np.isfinite(sample)]
    if sample.size == 0:
        return to_u8(a), to_u8(b)
    lo, hi = (float(v) for v in np.percentile(sample, PAIR_STRETCH_PCT))
    gain = 255.0 / max(hi - lo, 1e-6 if np.issubdtype(a.dtype, np.floating) else 1.0)

    def stretch(x: np.ndarray) -> np.ndarray:
        f = np.nan_to_num(x.astype(np.float64), nan=lo, posinf=lo, neginf=lo)
        return np.clip(np.round((f - lo) * gain), 0, 255).astype(np.uint8)

    return stretch(a), stretch(b)


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 1) or (H, W, 3|4) image of any integer/float type -> (H, W) uint8 grey.

    The one grey converter of lunarviz (rut finding, surface mask, matching, rectification):
    the depth is brought to 8 bits first by :func:`to_u8` (as :func:`read_image` does, so an
    array and the same image read from a file give the same grey), then colour is converted
    with ``cv2.cvtColor`` (BGR / BGRA order, as OpenCV reads files). An 8-bit grey image comes
    back as it is.

    Raises:
        InputError: not a grey or colour image (or empty).
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.size == 0 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))):
        raise InputError(f"expected a grey or colour image, got an array of shape {img.shape}")
    img = to_u8(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return img


def _check_with_pillow(path: Path, data: bytes, what: str, error: type[LunarvizError]) -> None:
    """Header size limit and a full decode with Pillow (every format of
    :data:`lunarviz.session.IMAGE_SUFFIXES`); raises ``error`` on anything else."""
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            # bomb and corrupt-EXIF warnings: a refusal below says it in one line instead
            warnings.simplefilter("ignore")
            im = Image.open(io.BytesIO(data))
            w, h = im.size
            if w < 1 or h < 1:
                raise error(f"{path}: {what} image header claims {w}x{h} pixels")
            if w * h > MAX_PIXELS:
                raise error(
                    f"{path}: {what} image is {w}x{h} pixels, more than the limit of "
                    f"{MAX_PIXELS // 1_000_000} Mpx (refused before decoding)"
                )
            im.load()
    except UnidentifiedImageError:
        if data[:4] in (b"II*\0", b"MM\0*"):  # a TIFF layout Pillow lacks (float RGB, ...)
            _check_tiff_size(path, data, what, error)
            return
        # Not handed on to OpenCV: its decoders print to the terminal on such files.
        raise error(
            f"{path}: {what} image is not an image file (unknown format or corrupt header)"
        ) from None
    except Image.DecompressionBombError as e:
        m = re.search(r"\((\d+) pixels\)", str(e))
        claim = f"{int(m.group(1)) / 1e6:.0f} Mpx" if m else "a huge size"
        raise error(
            f"{path}: {what} image header claims {claim}, more than the limit of "
            f"{MAX_PIXELS // 1_000_000} Mpx (refused before decoding)"
        ) from None
    except LunarvizError:
        raise
    except (OSError, ValueError, SyntaxError, EOFError, struct.error, MemoryError) as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        kind = "truncated" if "truncat" in reason.lower() else "corrupt"
        raise error(f"{path}: {what} image is {kind} ({reason})") from None


def _check_tiff_size(path: Path, data: bytes, what: str, error: type[LunarvizError]) -> None:
    """Header size limit of a TIFF Pillow cannot open, with tifffile when it is installed
    (OpenCV itself refuses above 2^30 pixels)."""
    try:
        import tifffile
    except ImportError:
        return
    quiet = logging.getLogger("tifffile")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # it logs what the refusal below says in one line
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with tifffile.TiffFile(io.BytesIO(data)) as tif:
                shape = tif.pages[0].shape
    except Exception as e:  # noqa: BLE001 - any parse failure is a corrupt file here
        raise error(f"{path}: {what} image is a corrupt TIFF ({e})") from None
    finally:
        quiet.setLevel(level)
    h, w = (int(shape[0]), int(shape[1])) if len(shape) >= 2 else (0, 0)
    if h * w > MAX_PIXELS:
        raise error(
            f"{path}: {what} image is {w}x{h} pixels, more than the limit of "
            f"{MAX_PIXELS // 1_000_000} Mpx (refused before decoding)"
        )


def _decode_file(path: Path, what: str, error: type[LunarvizError]) -> np.ndarray:
    """The pixels of an image file as OpenCV decodes them, checked by Pillow first."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise error(f"{path}: {what} image cannot be read ({e.strerror})") from None
    if not data:
        raise error(f"{path}: {what} image is empty (0 bytes)")
    _check_with_pillow(path, data, what, error)
    try:
        img = cv2.imdecode(
            np.frombuffer(data, np.uint8), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR
        )
    except cv2.error as e:  # e.g. CV_IO_MAX_IMAGE_PIXELS on a format Pillow lacks
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "decoder error"
        raise error(f"{path}: {what} image cannot be decoded ({msg})") from None
    if img is None or img.size == 0:
        raise error(f"{path}: {what} image is not one OpenCV can decode (corrupt)")
    return img


def read_image(
    path: str | Path,
    what: str,
    mode: str = "color",
    error: type[LunarvizError] = InputError,
    native: bool = False,
) -> np.ndarray:
    """Read an image file as 8 bits (or, with ``native``, at its stored depth).

    Args:
        path: the image file, or a rover product (PDS3 .IMG/.LBL, PDS4 .xml, VICAR .VIC:
            :mod:`lunarviz.products`; a raw Bayer mosaic comes demosaiced by its label's CFA).
        what: what the image is, for messages ("left", "calibration view", ...).
        mode: "color" -> (H, W, 3) uint8 BGR; "gray" -> (H, W) uint8.
        error: the LunarvizError subclass to raise.
        native: keep the stored depth (uint16, float32 ...; other types as float32) instead
            of shifting to 8 bits: for :func:`pair_to_u8`, which brings a pair to 8 bits.

    Returns:
        The image (alpha dropped, 16-bit shifted to 8 bits unless ``native``, grey
        replicated or colour converted as ``mode`` asks).

    Raises:
        ``error``: missing, empty, unreadable, truncated, corrupt or too large.
    """
    if mode not in ("color", "gray"):
        raise ValueError(f"mode {mode!r}: expected 'color' or 'gray'")
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} image not found")
    if is_product(path):  # PDS3 / PDS4 / VICAR: the pixels as stored, a Bayer mosaic demosaiced
        img = read_product(path, what, error).image()
    else:
        img = _decode_file(path, what, error)
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.ndim == 3 and img.shape[2] == 2:  # grey + alpha
        img = np.ascontiguousarray(img[:, :, 0])
    elif img.ndim == 3 and img.shape[2] == 1:
        img = np.ascontiguousarray(img[:, :, 0])
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise error(f"{path}: {what} image has an unsupported layout {img.shape}")
    if not native:
        img = to_u8(img)
    elif img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)  # the depths cv2.cvtColor converts
    if mode == "gray" and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif mode == "color" and img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img
