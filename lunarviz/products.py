"""Rover image products as inputs: PDS3, PDS4 and VICAR images with their labels.

:func:`read_product` reads one product into a :class:`Product`: the pixels at full precision, the
bit depth they carry, the colour-filter array (and, for a raw Bayer mosaic, the demosaiced
image), and the label groups a stereo session needs as plain dicts: the camera model
(``GEOMETRIC_CAMERA_MODEL``, handed to :func:`lunarviz.calibration.camera_models.from_label`)
and the rover attitude (``ROVER_COORDINATE_SYSTEM``, ``SITE_COORDINATE_SYSTEM``).

Readers (not written here):

- PDS3 (attached or detached ``.LBL`` label) and PDS4 (``.xml`` label): ``pdr``, the Planetary
  Data Reader (Million Concepts). It parses ODL and PDS4 labels (its own parsers; ``pvl`` is not
  needed), follows ``^IMAGE`` pointers into attached or detached data files and decodes the
  sample types, in one maintained package that reads almost every PDS image product.
  ``rms-vicar`` reads VICAR only and ``pvl`` parses labels only: either would leave the pixel
  decoding of PDS3/PDS4 to be written here.
- VICAR files (``LBLSIZE=`` at byte 0, no PDS label): ``rms-vicar`` (PDS Ring-Moon Systems
  Node), because ``pdr`` reads a VICAR header only inside a PDS3 product.
- Demosaicing: OpenCV ``cv2.cvtColor`` (bilinear).

Written here, because no library does it: choosing which label keys mean what (the bit mask, the
CFA, scaling), turning PDS4's ``geom:`` classes into the PDS3 group layout, so that one
``from_label`` reads all three standards, and the one-line refusals.

Pixels: ``dn`` holds the stored samples; integers of up to 16 bits that are never negative (every
rover camera's) become ``uint8``/``uint16``, anything else keeps its stored type. ``pixels``
is ``dn`` itself, or ``float32`` ``dn * factor + offset`` when the label gives a radiometric
scaling (PDS3 ``SCALING_FACTOR``/``OFFSET`` of the ``IMAGE`` object, PDS4 ``scaling_factor``/
``value_offset``, VICAR ``RADIANCE_SCALING_FACTOR``/``RADIANCE_OFFSET``). The stereo pipeline
matches ``dn`` (:meth:`Product.image`): a positive linear scaling changes nothing for matching.

Bayer mosaics (PDS3/VICAR ``BAYER_METHOD = RAW_BAYER``, PDS4 ``color_filter_array_state =
Encoded``) are demosaiced with the OpenCV code for the label's ``CFA_TYPE``. OpenCV names a
pattern by the second row's second and third pixels, one pixel off the usual top-left naming:
an RGGB sensor is ``COLOR_BayerBG2BGR`` (OpenCV >= 4.5 also spells it ``COLOR_BayerRGGB2BGR``).
The label's pattern is taken to start at the full frame's pixel (1, 1); an image that starts
on an even (1-based) line or sample of it (``FIRST_LINE``/``FIRST_LINE_SAMPLE`` of the PDS3
``IMAGE`` object, VICAR ``IMAGE_DATA``) has the pattern shifted. PDS4 labels: no shift.
"""

from __future__ import annotations

import logging
import re
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError, LunarvizError

log = logging.getLogger(__name__)

#: File suffixes read as products (case ignored): PDS3 attached (.img) or detached (.lbl) labels,
#: PDS4 labels (.xml, .lblx), VICAR (.vic, or an .img that starts with ``LBLSIZE=``).
PRODUCT_SUFFIXES = (".img", ".lbl", ".xml", ".lblx", ".vic")

#: CFA pattern (top-left 2x2, row by row) -> OpenCV demosaic code (see the module docstring).
CFA_CODES = {
    "RGGB": cv2.COLOR_BayerBG2BGR,
    "BGGR": cv2.COLOR_BayerRG2BGR,
    "GRBG": cv2.COLOR_BayerGB2BGR,
    "GBRG": cv2.COLOR_BayerGR2BGR,
}

CAMERA_GROUPS = ("GEOMETRIC_CAMERA_MODEL", "GEOMETRIC_CAMERA_MODEL_PARMS")
ROVER_GROUPS = ("ROVER_COORDINATE_SYSTEM", "ROVER_COORDINATE_SYSTEM_PARMS")
SITE_GROUPS = ("SITE_COORDINATE_SYSTEM", "SITE_COORDINATE_SYSTEM_PARMS")


@dataclass(frozen=True, eq=False)
class Product:
    """One image product.

    Attributes:
        path: the file that was named (data file, or label for detached/PDS4 products).
        standard: "PDS3", "PDS4" or "VICAR".
        dn: the stored samples, (H, W) or (H, W, bands), bands in label order; uint8/uint16
            for non-negative integers of up to 16 bits, else the stored type.
        pixels: ``dn``, or float32 ``dn * factor + offset`` when ``scaling`` is given.
        scaling: (factor, offset) from the label, or None (no scaling, or factor 1 offset 0).
        bits: the bit depth the samples carry: the label's bit mask when the samples fit in
            it, else the bits the largest sample needs (a stale mask); the sample size for
            floats or when there is no mask.
        mask_bits: bits set in the label's ``SAMPLE_BIT_MASK``, or None.
        bayer_method: ``BAYER_METHOD`` (PDS3/VICAR: "RAW_BAYER", "AVERAGED", ...) or PDS4's
            ``color_filter_array_state`` ("Encoded", "Decoded", "No CFA"), or None.
        cfa: the colour-filter pattern at the image's first pixel ("RGGB", ...), or None.
        demosaiced: (H, W, 3) BGR of ``dn``'s dtype when the frame is a raw Bayer mosaic.
        camera_model: the ``GEOMETRIC_CAMERA_MODEL`` group as a plain dict, or None.
        rover_frame: the ``ROVER_COORDINATE_SYSTEM`` group as a plain dict, or None.
        site_frame: the ``SITE_COORDINATE_SYSTEM`` group as a plain dict, or None.
        frame_id: ``FRAME_ID`` ("LEFT", "RIGHT", ...) or None.
        label: the whole label as plain dicts (PDS4: the geometry groups only).
    """

    path: Path
    standard: str
    dn: np.ndarray
    pixels: np.ndarray
    scaling: tuple[float, float] | None
    bits: int
    mask_bits: int | None
    bayer_method: str | None
    cfa: str | None
    demosaiced: np.ndarray | None
    camera_model: dict | None
    rover_frame: dict | None
    site_frame: dict | None
    frame_id: str | None
    label: dict

    @property
    def mosaic(self) -> bool:
        """True for a raw Bayer mosaic (``demosaiced`` holds its colour image)."""
        return self.demosaiced is not None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.dn.shape[1]), int(self.dn.shape[0])

    def image(self) -> np.ndarray:
        """What a stereo session matches: the demosaiced BGR image of a mosaic, a 3-band
        product as BGR (bands taken as R, G, B), else the grey ``dn``; stored precision kept."""
        if self.demosaiced is not None:
            return self.demosaiced
        if self.dn.ndim == 2:
            return self.dn
        if self.dn.shape[2] == 1:
            return np.ascontiguousarray(self.dn[:, :, 0])
        if self.dn.shape[2] == 3:
            return np.ascontiguousarray(self.dn[:, :, ::-1])
        raise InputError(f"{self.path}: product has {self.dn.shape[2]} bands; a stereo image "
                         f"has 1 (grey) or 3 (colour)")


def is_product(path: str | Path) -> bool:
    """Whether ``path`` names a product (by suffix, :data:`PRODUCT_SUFFIXES`)."""
    return Path(path).suffix.lower() in PRODUCT_SUFFIXES


def read_label(path: str | Path, what: str = "product",
               error: type[LunarvizError] = InputError) -> dict:
    """The label of a product as plain dicts, without decoding its pixels (PDS4: the geometry
    groups and ``FRAME_ID``). Raises ``error`` when the file is missing or no product."""
    path = _existing(Path(path), what, error)
    if _is_vicar(path):
        return _vicar_label(_vicar(path, what, error).label.items(unique=False))
    data = _pdr(path, what, error)
    if data.standard == "PDS4":
        return _pds4_groups(Path(data.labelname), what, error)
    return _plain(data.metadata)


def frame_id(path: str | Path) -> str | None:
    """``FRAME_ID`` of a product's label ("LEFT", "RIGHT"), or, when the label lacks it, "LEFT"
    or "RIGHT" from ``INSTRUMENT_ID``; None when neither says. Raises InputError as
    :func:`read_label`."""
    label = read_label(path)
    fid = _find(label, "FRAME_ID")
    if isinstance(fid, str) and fid.strip().upper() in ("LEFT", "RIGHT"):
        return fid.strip().upper()
    inst = str(_find(label, "INSTRUMENT_ID") or "").upper()
    for side in ("LEFT", "RIGHT"):
        if side in inst:
            return side
    return None


def read_product(path: str | Path, what: str = "product",
                 error: type[LunarvizError] = InputError) -> Product:
    """Read a PDS3, PDS4 or VICAR image product.

    Args:
        path: the data file (.IMG with an attached label, or with a detached .LBL beside it;
            a VICAR .VIC/.IMG) or the label (.LBL, PDS4 .xml).
        what: what the product is, for messages ("left", ...).
        error: the LunarvizError subclass to raise.

    Returns:
        The :class:`Product`.

    Raises:
        ``error``: missing file, no product, truncated data, a pointer past the end of the
        file, a label without an image, a raw mosaic without a known CFA pattern; one line
        naming the file.
    """
    path = _existing(Path(path), what, error)
    if _is_vicar(path):
        vic = _vicar(path, what, error)
        label = _vicar_label(vic.label.items(unique=False))
        arr = np.asarray(vic.array3d)  # (bands, lines, samples)
        dn = arr[0] if arr.shape[0] == 1 else np.moveaxis(arr, 0, -1)
        standard, image_block = "VICAR", label.get("IMAGE_DATA", {})
        scaling = _scaling(_find(label.get("DERIVED_IMAGE_PARMS", {}), "RADIANCE_SCALING_FACTOR"),
                           _find(label.get("DERIVED_IMAGE_PARMS", {}), "RADIANCE_OFFSET"))
        mask = image_block.get("SAMPLE_BIT_MASK")
        method = _find(label, "BAYER_METHOD")
        cfa_type = _find(label, "CFA_TYPE")
    else:
        data = _pdr(path, what, error)
        standard = data.standard
        dn = _pdr_image(data, path, what, error)
        if standard == "PDS4":
            label = _pds4_groups(Path(data.labelname), what, error)
            arr_meta = label.get("IMAGE", {})
            scaling = _scaling(arr_meta.get("SCALING_FACTOR"), arr_meta.get("OFFSET"))
            mask = arr_meta.get("SAMPLE_BIT_MASK")
            method = label.get("CFA", {}).get("STATE")
            cfa_type = label.get("CFA", {}).get("TYPE")
        else:
            label = _plain(data.metadata)
            image_block = label.get("IMAGE", {}) if isinstance(label.get("IMAGE"), dict) else {}
            scaling = _scaling(image_block.get("SCALING_FACTOR"), image_block.get("OFFSET"))
            mask = image_block.get("SAMPLE_BIT_MASK")
            method = _find(label, "BAYER_METHOD")
            cfa_type = _find(label, "CFA_TYPE")
    dn = _fit_dtype(dn)
    mask_bits = _mask_bits(mask)
    bits = _bits_carried(dn, mask_bits)
    pixels = dn
    if scaling is not None:
        pixels = (dn.astype(np.float32) * np.float32(scaling[0])
                  + np.float32(scaling[1])).astype(np.float32)
    method = str(method).strip().upper() if method not in (None, "") else None
    mosaic = method in ("RAW_BAYER", "ENCODED")
    cfa = _cfa_pattern(cfa_type, label) if cfa_type not in (None, "", "NONE") else None
    demosaiced = None
    if mosaic:
        if cfa is None or cfa not in CFA_CODES:
            raise error(f"{path}: {what} product is a raw Bayer mosaic (BAYER_METHOD {method}) "
                        f"with no known CFA_TYPE ({cfa_type!r}; known: "
                        f"{', '.join('BAYER_' + k for k in CFA_CODES)})")
        if dn.ndim != 2 or dn.dtype not in (np.uint8, np.uint16):
            raise error(f"{path}: {what} product is a raw Bayer mosaic but its samples are "
                        f"{dn.dtype} with shape {dn.shape} (OpenCV demosaics 8/16-bit grey)")
        demosaiced = cv2.cvtColor(dn, CFA_CODES[cfa])
    fid = _find(label, "FRAME_ID")
    return Product(
        path=path, standard=standard, dn=dn, pixels=pixels, scaling=scaling, bits=bits,
        mask_bits=mask_bits, bayer_method=method, cfa=cfa, demosaiced=demosaiced,
        camera_model=_group(label, CAMERA_GROUPS), rover_frame=_group(label, ROVER_GROUPS),
        site_frame=_group(label, SITE_GROUPS),
        frame_id=fid.strip().upper() if isinstance(fid, str) else None, label=label,
    )


# --------------------------------------------------------------------------------- helpers


def _existing(path: Path, what: str, error: type[LunarvizError]) -> Path:
    if not path.is_file():
        raise error(f"{path}: {what} product not found")
    if path.stat().st_size == 0:
        raise error(f"{path}: {what} product is empty (0 bytes)")
    return path


def _is_vicar(path: Path) -> bool:
    if path.suffix.lower() in (".xml", ".lbl", ".lblx"):
        return False
    with path.open("rb") as f:
        return f.read(8) == b"LBLSIZE="


def _vicar(path: Path, what: str, error: type[LunarvizError]):
    with warnings.catch_warnings():  # its grammar uses pyparsing names pyparsing deprecates
        warnings.simplefilter("ignore")
        import vicar

    try:
        return vicar.VicarImage.from_file(path)
    except (vicar.VicarError, OSError, ValueError, IndexError) as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        kind = "truncated" if path.stat().st_size < _vicar_expected(path) else "unreadable"
        raise error(f"{path}: {what} VICAR file is {kind} ({reason})") from None


def _vicar_expected(path: Path) -> int:
    """Bytes a VICAR file's system label promises (LBLSIZE + NLB/NL*NB records), or 0."""
    head = path.read_bytes()[:4096].decode("latin-1")
    vals = {k: int(v) for k, v in re.findall(r"\b(LBLSIZE|RECSIZE|NL|NB|NLB)=\s*(\d+)", head)}
    try:
        return vals["LBLSIZE"] + vals["RECSIZE"] * (vals.get("NLB", 0) + vals["NL"] * vals["NB"])
    except KeyError:
        return 0


def _pdr(path: Path, what: str, error: type[LunarvizError]):
    """``pdr.read`` with its warnings caught (they become the one-line refusal)."""
    import pdr

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = pdr.read(str(path))
    except Exception as e:  # noqa: BLE001 - pdr raises many kinds on a file that is no product
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise error(f"{path}: {what} is not a readable PDS product ({reason[:200]})") from None
    return data


def _image_key(data) -> str | None:
    keys = list(data.keys())
    if "IMAGE" in keys:
        return "IMAGE"
    if data.standard == "PDS4":  # an Array_*_Image object is named by its local_identifier
        for k in keys:
            if k.upper() != "LABEL" and "HEADER" not in k.upper():
                return k
    return None


def _pdr_image(data, path: Path, what: str, error: type[LunarvizError]) -> np.ndarray:
    key = _image_key(data)
    if key is None:
        raise error(f"{path}: {what} product has no IMAGE object in its label (not an image "
                    f"product, or not a PDS label at all)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            img = data[key]
        except Exception as e:  # noqa: BLE001 - pdr's loaders raise what numpy raises
            img, caught = None, [*caught, type("W", (), {"message": e})()]
    if isinstance(img, np.ndarray) and img.size:
        expect = _label_shape(data)
        if expect and img.shape[-2:] != expect:
            raise error(f"{path}: {what} product decoded as {img.shape[-1]}x{img.shape[-2]} "
                        f"pixels, its label says {expect[1]}x{expect[0]}")
        if img.ndim == 3:
            img = img[0] if img.shape[0] == 1 else np.moveaxis(img, 0, -1)
        return np.ascontiguousarray(img)
    why = _why_short(data, path)
    if why == _DISAGREE:  # no diagnosis of ours: pdr's own words
        reason = "; ".join(str(w.message).strip().splitlines()[0] for w in caught) or "no pixels"
        why += f" ({reason[:160]})"
    raise error(f"{path}: {what} product's pixels cannot be read: {why}")


_DISAGREE = "the label's IMAGE object and the file disagree"


def _label_shape(data) -> tuple[int, int] | None:
    if data.standard != "PDS3":
        return None
    block = data.metablock_("IMAGE")
    try:
        return int(block["LINES"]), int(block["LINE_SAMPLES"])
    except (KeyError, TypeError, ValueError):
        return None


def _why_short(data, path: Path) -> str:
    """Why a PDS3 image failed to load: the pointer past the end, or a truncated file."""
    try:
        block = data.metablock_("IMAGE")
        lines, samples = int(block["LINES"]), int(block["LINE_SAMPLES"])
        bands = int(block.get("BANDS", 1) or 1)
        nbytes = lines * samples * bands * int(block["SAMPLE_BITS"]) // 8
        pointer = data.metaget_("^IMAGE")
        target = path
        if isinstance(pointer, list | tuple):
            target = Path(data.labelname).parent / str(pointer[0])
            pointer = pointer[-1] if len(pointer) > 1 else 1
        if isinstance(pointer, Mapping):  # n <BYTES>
            start = int(pointer["value"]) - 1
        else:
            start = (int(pointer) - 1) * int(data.metaget_("RECORD_BYTES"))
        size = target.stat().st_size if target.is_file() else 0
    except (KeyError, TypeError, ValueError, OSError):
        return _DISAGREE
    if not target.is_file():
        return f"the data file {target.name} named by ^IMAGE is missing"
    if start >= size:
        return (f"^IMAGE points to byte {start}, past the end of the {size}-byte file "
                f"{target.name}")
    if start + nbytes > size:
        return (f"truncated: the label's {samples}x{lines} image needs {nbytes} bytes from "
                f"byte {start}, the file ends {start + nbytes - size} bytes short")
    return _DISAGREE


def _fit_dtype(dn: np.ndarray) -> np.ndarray:
    """Native byte order; non-negative integers of <= 16 bits as uint8 (8-bit samples) or
    uint16, which holds them exactly; other samples as stored."""
    dn = dn.astype(dn.dtype.newbyteorder("="), copy=False)
    if np.issubdtype(dn.dtype, np.integer) and dn.size:
        lo, hi = int(dn.min()), int(dn.max())
        if lo >= 0 and dn.dtype.itemsize == 1:
            return dn.astype(np.uint8, copy=False)
        if lo >= 0 and hi <= 0xFFFF and dn.dtype.itemsize <= 2:
            return dn.astype(np.uint16, copy=False)
        if lo >= 0 and hi <= 0xFFFF:
            return dn.astype(np.uint16)
    if np.issubdtype(dn.dtype, np.floating) and dn.dtype != np.float32 and dn.dtype.itemsize < 8:
        return dn.astype(np.float32)
    return dn


def _mask_int(value) -> int | None:
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, int | np.integer):
        return int(value)
    m = re.fullmatch(r"\s*(\d+)#([0-9A-Fa-f]+)#?\s*", str(value))
    if m:
        return int(m.group(2), int(m.group(1)))
    try:
        return int(float(str(value)))
    except ValueError:
        return None


def _mask_bits(value) -> int | None:
    mask = _mask_int(value)
    return int(mask).bit_length() if mask else None


def _bits_carried(dn: np.ndarray, mask_bits: int | None) -> int:
    if not np.issubdtype(dn.dtype, np.integer):
        return 8 * dn.dtype.itemsize
    used = int(dn.max()).bit_length() if dn.size else 0
    if mask_bits is not None and used <= mask_bits:
        return mask_bits
    if mask_bits is not None:  # e.g. a RAD product carrying its EDR's 12-bit mask
        log.debug("samples use %d bits, more than the %d-bit mask", used, mask_bits)
        return used
    return 8 * dn.dtype.itemsize


def _number(value) -> float | None:
    if isinstance(value, Mapping):
        value = value.get("value")
    if isinstance(value, list | tuple):
        value = value[0] if value else None
    try:
        v = float(str(value).split("<")[0])
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _scaling(factor, offset) -> tuple[float, float] | None:
    f = _number(factor)
    o = _number(offset)
    if f is None and o is None:
        return None
    f = 1.0 if f is None else f
    o = 0.0 if o is None else o
    return None if (f == 1.0 and o == 0.0) else (f, o)


def _cfa_pattern(cfa_type, label: dict) -> str | None:
    """"BAYER_RGGB"/"Bayer RGGB" -> the pattern at the image's first pixel: shifted when the
    image starts on an even (1-based) line or sample of the full frame (``FIRST_LINE``/
    ``FIRST_LINE_SAMPLE`` of the PDS3 ``IMAGE`` object or VICAR ``IMAGE_DATA``)."""
    m = re.search(r"([RGB]{4})", str(cfa_type).upper())
    if not m:
        return None
    pat = m.group(1)
    image = label.get("IMAGE") or label.get("IMAGE_DATA") or {}
    image = image if isinstance(image, dict) else {}
    row0 = (int(_number(image.get("FIRST_LINE")) or 1) - 1) % 2
    col0 = (int(_number(image.get("FIRST_LINE_SAMPLE")) or 1) - 1) % 2
    grid = [[pat[0], pat[1]], [pat[2], pat[3]]]
    if row0:
        grid = grid[::-1]
    if col0:
        grid = [r[::-1] for r in grid]
    return "".join(grid[0] + grid[1])


def _plain(obj):
    """pdr's metadata (nested MultiDicts, tuples) -> dicts (first occurrence of a repeated
    key kept), lists, numbers and strings without their ODL quotes."""
    if isinstance(obj, Mapping) or hasattr(obj, "items") and not isinstance(obj, str):
        out: dict = {}
        for k, v in obj.items():
            if k not in out:
                out[str(k)] = _plain(v)
        return out
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, str):
        return obj.strip().strip('"')
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _find(tree, key: str):
    """The first value of ``key`` anywhere in nested dicts (depth first, label order)."""
    if isinstance(tree, dict):
        if key in tree:
            return tree[key]
        for v in tree.values():
            if isinstance(v, dict):
                hit = _find(v, key)
                if hit is not None:
                    return hit
    return None


def _group(label: dict, names: tuple[str, ...]) -> dict | None:
    for name in names:
        hit = _find(label, name)
        if isinstance(hit, dict):
            return hit
    return None


def _vicar_label(items) -> dict:
    """A VICAR label's (name, value) list -> dict: the system keys at the top, each
    ``PROPERTY='X'`` section as ``{"X": {...}}``; the ``TASK`` history sections are dropped."""
    out: dict = {}
    section: dict | None = None
    for name, value in items:
        if name == "PROPERTY":
            section = out.setdefault(str(value), {})
            continue
        if name == "TASK":
            section = {}  # history: read and dropped
            continue
        target = out if section is None else section
        if name not in target:
            target[name] = [_plain(v) for v in value] if isinstance(value, list) else _plain(value)
    return out


# ------------------------------------------------------------------------------------ PDS4


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child(el, name: str):
    for c in el:
        if _local(c.tag) == name:
            return c
    return None


def _children(el, name: str):
    return [c for c in el if _local(c.tag) == name]


def _descendants(el, name: str):
    return [c for c in el.iter() if _local(c.tag) == name]


def _text(el, name: str):
    c = _child(el, name) if el is not None else None
    if c is None or c.text is None:
        return None
    t = c.text.strip()
    try:
        return float(t) if re.fullmatch(r"[-+]?[\d.]+([eE][-+]?\d+)?", t) else t
    except ValueError:
        return t


def _vector(el, names) -> list[float] | None:
    if el is None:
        return None
    vals = [_text(el, n) for n in names]
    return [float(v) for v in vals] if all(isinstance(v, float) for v in vals) else None


_PDS4_MODEL = (  # (class, component id, element names)
    ("Vector_Center", "C", ("x_position", "y_position", "z_position")),
    ("Vector_Axis", "A", ("x_unit", "y_unit", "z_unit")),
    ("Vector_Horizontal", "H", ("x_pixel", "y_pixel", "z_pixel")),
    ("Vector_Vertical", "V", ("x_pixel", "y_pixel", "z_pixel")),
    ("Vector_Optical", "O", ("x_unit", "y_unit", "z_unit")),
    ("Radial_Terms", "R", ("c0", "c1", "c2")),
    ("Entrance_Terms", "E", ("c0", "c1", "c2")),
)


def _pds4_frame(ref) -> tuple[str | None, list]:
    """(frame name, index values) of a geom Coordinate_Space_Indexed element's parent."""
    idx = _child(ref, "Coordinate_Space_Indexed") if ref is not None else None
    if idx is None:
        if ref is not None:
            lid = _descendants(ref, "local_identifier_reference")
            if lid and lid[0].text:
                name = re.sub(r"(_\d+)+$", "", lid[0].text.strip())
                return name, []
        return None, []
    name = _text(idx, "coordinate_space_frame_type")
    values = [_text(i, "index_value_number") for i in _children(idx, "Coordinate_Space_Index")]
    return (str(name) if name else None), [int(v) if isinstance(v, float) else v for v in values]


def _pds4_groups(label_path: Path, what: str, error: type[LunarvizError]) -> dict:
    """A PDS4 label's geometry (``geom:``), colour-filter (``img:``) and array facts in the
    PDS3 layout: ``GEOMETRIC_CAMERA_MODEL``, ``ROVER_COORDINATE_SYSTEM``,
    ``SITE_COORDINATE_SYSTEM``, ``IMAGE`` (scaling, bit mask), ``CFA``, ``FRAME_ID``."""
    try:
        root = ET.parse(label_path).getroot()
    except (ET.ParseError, OSError) as e:
        raise error(f"{label_path}: {what} PDS4 label is not readable XML ({e})") from None
    out: dict = {}
    cam = next(iter(_descendants(root, "Camera_Model_Parameters")), None)
    if cam is not None:
        model = next((c for c in cam if _local(c.tag).endswith("_Model")), None)
        group: dict = {"MODEL_TYPE": _text(cam, "model_type")
                       or (_local(model.tag)[:-6] if model is not None else None)}
        ids = []
        if model is not None:
            for k, (cls, cid, names) in enumerate(_PDS4_MODEL, 1):
                vec = _vector(_child(model, cls), names)
                if vec is not None:
                    group[f"MODEL_COMPONENT_{k}"] = vec
                    ids.append(cid)
            for k, name in ((8, "cahvore_model_type"), (9, "cahvore_model_parameter")):
                v = _text(model, name)
                if v is not None:
                    group[f"MODEL_COMPONENT_{k}"] = v
                    ids.append("T" if k == 8 else "P")
        group["MODEL_COMPONENT_ID"] = ids
        frame, index = _pds4_frame(_child(cam, "Coordinate_Space_Reference"))
        group["REFERENCE_COORD_SYSTEM_NAME"] = frame
        group["REFERENCE_COORD_SYSTEM_INDEX"] = index
        out["GEOMETRIC_CAMERA_MODEL"] = group
    for defn in _descendants(root, "Coordinate_Space_Definition"):
        name, index = _pds4_frame(_child(defn, "Coordinate_Space_Present"))
        key = {"ROVER_NAV_FRAME": "ROVER_COORDINATE_SYSTEM",
               "ROVER_FRAME": "ROVER_COORDINATE_SYSTEM",
               "SITE_FRAME": "SITE_COORDINATE_SYSTEM"}.get(str(name))
        if key is None or key in out:
            continue
        q = _vector(_child(defn, "Quaternion_Plus_Direction"), ("qcos", "qsin1", "qsin2", "qsin3"))
        ref, ref_index = _pds4_frame(_child(defn, "Coordinate_Space_Reference"))
        out[key] = {
            "COORDINATE_SYSTEM_NAME": name,
            "COORDINATE_SYSTEM_INDEX": index,
            "ORIGIN_OFFSET_VECTOR": _vector(_child(defn, "Vector_Origin_Offset"),
                                            ("x_position", "y_position", "z_position")),
            "ORIGIN_ROTATION_QUATERNION": q,
            "REFERENCE_COORD_SYSTEM_NAME": ref,
            "REFERENCE_COORD_SYSTEM_INDEX": ref_index,
        }
    cfa = next(iter(_descendants(root, "Color_Filter_Array")), None)
    if cfa is not None:
        out["CFA"] = {"STATE": _text(cfa, "color_filter_array_state"),
                      "TYPE": _text(cfa, "color_filter_array_type")}
    arr = next((a for a in root.iter() if re.fullmatch(r"Array_[23]D_Image", _local(a.tag))),
               None)
    if arr is not None:
        elem = _child(arr, "Element_Array")
        mask = next(iter(_descendants(arr, "bit_mask") + _descendants(arr, "sample_bit_mask")),
                    None)
        out["IMAGE"] = {
            "SCALING_FACTOR": _text(elem, "scaling_factor"),
            "OFFSET": _text(elem, "value_offset"),
            "SAMPLE_BIT_MASK": mask.text.strip() if mask is not None and mask.text else None,
        }
    fid = next(iter(_descendants(root, "frame_id")), None)
    if fid is not None and fid.text:
        out["FRAME_ID"] = fid.text.strip()
    return out
