"""Chessboard views for stereo calibration: the board, pairing the images, finding the corners.

The first two steps of :func:`lunarviz.calibration.calibrate.calibrate_folder`:

1. :func:`pair_views` pairs the images of a folder by name: ``left*`` / ``right*`` files with the
   same rest of the name (``left07.png`` <-> ``right07.png``), or two folders ``left/`` and
   ``right/`` holding files of the same name (a ``left``/``right`` prefix is ignored there too).
2. :func:`detect_pairs` finds the inner corners of every view (``cv2.findChessboardCorners``, then
   ``cv2.cornerSubPix``), with a progress bar. A view without a board is named and skipped.

The solve and the quality figures are :mod:`lunarviz.calibration.calibrate`.

Conventions: the board's object frame has its origin at the first inner corner OpenCV returns,
x along the corner rows, y along the columns, z = 0 on the board, units of ``square_mm``.
``--board 12x9`` counts SQUARES like the paper (12 x 9 squares = 11 x 8 inner corners).
"""

from __future__ import annotations

import logging
import math
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import CalibrationError, InputError
from ..imageio import read_image
from ..progress import progress

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".webp")
#: cornerSubPix stops after 30 iterations or a move below 0.001 px (OpenCV tutorial values use
#: 0.001; the upstream unit test uses 0.1, pass it explicitly to reproduce that test).
DEFAULT_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.001)


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Board:
    """A chessboard, counted in SQUARES as the paper does (12 x 9 squares = 11 x 8 corners).

    Attributes:
        squares: (columns, rows) of squares.
        square_mm: side of one square (mm, or any unit: the rig's T comes out in it).
    """

    squares: tuple[int, int] = (12, 9)
    square_mm: float = 30.0

    def __post_init__(self):
        if min(self.squares) < 3:
            raise InputError(
                f"board {self.label}: need at least 3 x 3 squares (2 x 2 inner corners)"
            )
        if not (self.square_mm > 0 and math.isfinite(self.square_mm)):
            raise InputError(f"square size {self.square_mm!r} mm: expected a positive number")

        if self.squares[0] == self.squares[1]:
            log.warning(
                "board %s: the corner grid is square, so its orientation is ambiguous between "
                "views; a board with an odd and an even count of squares (12x9) avoids it",
                self.label,
            )

    @property
    def label(self) -> str:
        return f"{self.squares[0]}x{self.squares[1]}"

    @property
    def inner(self) -> tuple[int, int]:
        """(columns, rows) of inner corners: the ``patternSize`` of findChessboardCorners."""
        return self.squares[0] - 1, self.squares[1] - 1

    @property
    def n_corners(self) -> int:
        return self.inner[0] * self.inner[1]

    def object_points(self) -> np.ndarray:
        """(n_corners, 3) float32 corner coordinates on the board, in the order OpenCV returns
        corners (row by row, x fastest), z = 0."""
        cols, rows = self.inner
        xx, yy = np.meshgrid(np.arange(cols), np.arange(rows))
        pts = np.zeros((rows * cols, 3), np.float32)
        pts[:, 0] = xx.ravel() * self.square_mm
        pts[:, 1] = yy.ravel() * self.square_mm
        return pts


def parse_board(text: str) -> tuple[int, int]:
    """``"12x9"`` -> ``(12, 9)`` squares; raises InputError on anything else."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX*]\s*(\d+)\s*", str(text))
    if not m:
        raise InputError(f"--board {text!r}: expected COLSxROWS squares, e.g. 12x9")
    cols, rows = int(m.group(1)), int(m.group(2))
    if min(cols, rows) < 3:
        raise InputError(f"--board {text!r}: need at least 3x3 squares (2x2 inner corners)")
    return cols, rows


@dataclass(frozen=True)
class ViewPair:
    """Two image files of one board pose. ``name`` is the shared part of the file names."""

    name: str
    left: Path
    right: Path


@dataclass(frozen=True)
class CornerParams:
    """How corners are found and refined.

    Attributes:
        subpix_window: cornerSubPix half window (w, h) in px; None = automatic: a third of the
            smallest corner spacing of the view, clipped to [3, 20]: the window must stay
            well clear of the next corner, so a fixed window too large for closely spaced
            corners spoils them, and one too small for widely spaced corners wastes the edge
            information (figures: docs/measured.md, "Figures moved out of the code").
        subpix_criteria: cornerSubPix termination criteria (type, max_iter, eps).
        find_flags: findChessboardCorners flags.
        max_detect_side: boards are searched in a copy downscaled to this longest side (the
            search is slow on big images and gains nothing from the resolution); refinement
            always runs at full resolution. 0 = never downscale.
        subpix_blur_px: sigma (px) of a Gaussian blur applied to the (float) copy that
            cornerSubPix refines on (0 = none). cornerSubPix locks onto pixel positions when an
            edge is only a pixel wide (sharp optics, renders); the blur widens the edge so
            the refinement interpolates, and a symmetric blur does not move a corner (figures:
            docs/measured.md, "Figures moved out of the code").
    """

    subpix_window: tuple[int, int] | None = None
    subpix_criteria: tuple[int, int, float] = DEFAULT_SUBPIX_CRITERIA
    find_flags: int = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    max_detect_side: int = 1280
    subpix_blur_px: float = 1.5


@dataclass(frozen=True)
class PairCorners:
    """Detected corners of one pair.

    Attributes:
        pair: the two files.
        left, right: (n_corners, 2) float32 sub-pixel corners, same order in both images.
    """

    pair: ViewPair
    left: np.ndarray
    right: np.ndarray

    @property
    def name(self) -> str:
        return self.pair.name


@dataclass(frozen=True)
class Detections:
    """Result of :func:`detect_pairs`.

    Attributes:
        pairs: the usable pairs, in name order.
        image_size: (width, height) shared by every view.
        skipped: (name, reason) of the pairs that could not be used.
    """

    pairs: tuple[PairCorners, ...]
    image_size: tuple[int, int]
    skipped: tuple[tuple[str, str], ...] = ()


# --------------------------------------------------------------------------------------------
# 1. Pairing
# --------------------------------------------------------------------------------------------


def _natural_key(s: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def _strip_side(stem: str, side: str) -> str | None:
    low = stem.lower()
    if not low.startswith(side):
        return None
    return stem[len(side) :].strip("_-. ") or "0"


def _images(folder: Path) -> list[Path]:
    return sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
        key=lambda p: _natural_key(p.name),
    )


def pair_views(images_dir: str | Path) -> tuple[list[ViewPair], list[str]]:
    """Pair the calibration images of ``images_dir``.

    Returns:
        (pairs in natural name order, warnings about unpaired or duplicate files).

    Raises:
        CalibrationError: the folder is missing or holds no left/right images at all.
    """
    root = Path(images_dir)
    if not root.is_dir():
        raise CalibrationError(f"{root}: not a folder (expected calibration images)")
    warnings: list[str] = []
    sides: dict[str, dict[str, Path]] = {"left": {}, "right": {}}
    if (root / "left").is_dir() and (root / "right").is_dir():
        for side in sides:
            for p in _images(root / side):
                key = _strip_side(p.stem, side) or p.stem
                _add(sides[side], key, p, warnings)
    else:
        for p in _images(root):
            for side in sides:
                key = _strip_side(p.stem, side)
                if key is not None:
                    _add(sides[side], key, p, warnings)
                    break
    left, right = sides["left"], sides["right"]
    if not left and not right:
        raise CalibrationError(
            f"{root}: no calibration images (expected image files named left*/right*, "
            "or folders left/ and right/)"
        )
    if not left or not right:
        have, miss = ("left", "right") if left else ("right", "left")
        raise CalibrationError(
            f"{root}: found {len(left or right)} {have} view(s) but no {miss} view "
            f"(expected {miss}* files beside the {have}* files)"
        )
    pairs = []
    for key in sorted(set(left) | set(right), key=_natural_key):
        if key in left and key in right:
            pairs.append(ViewPair(key, left[key], right[key]))
        else:
            p = left.get(key) or right.get(key)
            miss = "right" if key in left else "left"
            warnings.append(f"{p.relative_to(root)}: unpaired (no matching {miss} view), skipped")
    return pairs, warnings


def _add(d: dict[str, Path], key: str, p: Path, warnings: list[str]) -> None:
    if key in d:
        warnings.append(f"{p}: same view name as {d[key].name}, ignored")
    else:
        d[key] = p


# --------------------------------------------------------------------------------------------
# 2. Corners
# --------------------------------------------------------------------------------------------


def read_gray(path: Path) -> np.ndarray:
    """(h, w) uint8 image (16-bit, colour and alpha converted); raises CalibrationError if
    it is missing, empty, truncated, corrupt or too large (:func:`lunarviz.imageio.read_image`)."""
    return read_image(path, "calibration", mode="gray", error=CalibrationError)


def auto_subpix_window(corners: np.ndarray, inner: tuple[int, int]) -> tuple[int, int]:
    """Half window for cornerSubPix: a third of the smallest corner spacing, in [3, 20]."""
    cols, rows = inner
    g = corners.reshape(rows, cols, 2)
    d = []
    if cols > 1:
        d.append(np.linalg.norm(np.diff(g, axis=1), axis=2).min())
    if rows > 1:
        d.append(np.linalg.norm(np.diff(g, axis=0), axis=2).min())
    w = int(np.clip(round(min(d) / 3.0), 3, 20))
    return w, w


def detect_corners(
    gray: np.ndarray, board: Board, params: CornerParams | None = None
) -> np.ndarray | None:
    """Find and refine the inner corners of ``board`` in one image.

    Args:
        gray: (h, w) uint8 image.
        board: the board.
        params: detection parameters.

    Returns:
        (n_corners, 2) float32 corners or None when no full board was found.
    """
    params = params or CornerParams()
    h, w = gray.shape[:2]
    scale = 1.0
    search = gray
    if params.max_detect_side and max(h, w) > params.max_detect_side:
        scale = params.max_detect_side / max(h, w)
        search = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    found, corners = cv2.findChessboardCorners(search, board.inner, flags=params.find_flags)
    if not found or corners is None or len(corners) != board.n_corners:
        return None
    corners = corners.astype(np.float32)
    if scale != 1.0:  # pixel centres: x_full = (x_small + 0.5) / scale - 0.5
        corners = ((corners + 0.5) / scale - 0.5).astype(np.float32)
    win = params.subpix_window or auto_subpix_window(corners, board.inner)
    refine_on = gray
    if params.subpix_blur_px > 0:
        refine_on = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), params.subpix_blur_px)
    corners = cv2.cornerSubPix(refine_on, corners, tuple(win), (-1, -1), params.subpix_criteria)
    return corners.reshape(-1, 2).astype(np.float32)


def _same_order(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Right corners in the left corners' order.

    findChessboardCorners may start a board from either end (a 180 deg turn of the grid maps
    it onto itself), independently in the two images. The two cameras of a rig see the board
    nearly the same way up, so the first-to-last-corner direction must agree; if it does not,
    the right list is reversed.
    """
    dl, dr = left[-1] - left[0], right[-1] - right[0]
    return right[::-1].copy() if float(dl @ dr) < 0 else right


def detect_pairs(
    pairs: list[ViewPair],
    board: Board,
    params: CornerParams | None = None,
    workers: int = 2,
) -> Detections:
    """Detect corners in every pair, with a progress bar.

    A view without a full board, or a file that cannot be read, is named in
    ``Detections.skipped`` and its pair skipped (:func:`calibrate_folder` logs them once the
    calibration can go on); an image of another size than the first one is a fatal
    CalibrationError.
    """
    params = params or CornerParams()

    def one(pair: ViewPair):
        try:
            gl, gr = read_gray(pair.left), read_gray(pair.right)
        except CalibrationError as e:
            return pair, None, None, None, str(e)
        cl = detect_corners(gl, board, params)
        cr = detect_corners(gr, board, params)
        return pair, gl.shape[::-1], gr.shape[::-1], cl, cr

    out: list[PairCorners] = []
    skipped: list[tuple[str, str]] = []
    size: tuple[int, int] | None = None
    size_from: Path | None = None
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        results = pool.map(one, pairs)
        for pair, sl, sr, cl, cr in progress(
            results, desc="corners", total=len(pairs), unit="pair"
        ):
            if sl is None:
                reason = f"{cr}, pair {pair.name} skipped"
                skipped.append((pair.name, reason))
                continue
            for path, s in ((pair.left, sl), (pair.right, sr)):
                if size is None:
                    size, size_from = tuple(s), path
                elif tuple(s) != size:
                    raise CalibrationError(
                        f"{path}: image size {s[0]}x{s[1]} differs from {size[0]}x{size[1]} "
                        f"of {size_from.name}: all views must come from the same cameras"
                    )
            missing = [p.name for p, c in ((pair.left, cl), (pair.right, cr)) if c is None]
            if missing:
                reason = (
                    f"{' and '.join(missing)}: no {board.inner[0]}x{board.inner[1]} inner-corner "
                    f"board ({board.label} squares) found, pair {pair.name} skipped"
                )
                skipped.append((pair.name, reason))
                continue
            out.append(PairCorners(pair, cl, _same_order(cl, cr)))
    return Detections(tuple(out), size or (0, 0), tuple(skipped))
