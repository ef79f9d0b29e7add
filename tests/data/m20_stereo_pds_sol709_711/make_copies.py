"""Make the cropped test copies of the Mars 2020 products (run once; the tests never run it).

    .venv/bin/python tests/data/m20_stereo_pds_sol709_711/make_copies.py SOURCE_FOLDER

SOURCE_FOLDER is the shared data folder ``m20_stereo_pds_sol709_711`` (see README.md). Each
product is cropped to the window in :data:`CROPS` and written back as a PDS3 product with an
attached label and its VICAR header, as the original is laid out:

    PDS3 label records | VICAR label (rms-vicar writes it) | the cropped 16-bit lines

Changed in both labels (PDS3 and VICAR), nothing else:
- the image size: PDS3 ``RECORD_BYTES`` (= one line), ``FILE_RECORDS``, ``LABEL_RECORDS``,
  ``^IMAGE_HEADER``, ``^IMAGE`` and the ``IMAGE`` object's ``LINES``/``LINE_SAMPLES``; VICAR
  ``LBLSIZE``/``RECSIZE``/``NL``/``NS`` (rms-vicar sets them from the array);
- where the crop starts in the full frame: the ``IMAGE`` object's (VICAR: ``IMAGE_DATA``)
  ``FIRST_LINE``/``FIRST_LINE_SAMPLE`` grow by ``y0``/``x0`` (1 in the full frames, so
  ``y0 + 1``/``x0 + 1``);
- the camera model for the crop: ``H' = H - x0 A`` and ``V' = V - y0 A`` (MODEL_COMPONENT_3
  and _4), exact for CAHV, CAHVOR and CAHVORE (each projects as ``x = (P'.H)/(P'.A)``,
  ``y = (P'.V)/(P'.A)`` after its distortion of the ray, so a shift of the pixel origin is this
  change of H and V alone); written with 9 significant digits.
Crops start on even lines and samples, so the Bayer pattern (RGGB at the first pixel) holds.
"""

from __future__ import annotations

import hashlib
import math
import re
import sys
import tempfile
from pathlib import Path

import numpy as np
import vicar

HERE = Path(__file__).resolve().parent

#: name -> (x0, y0, width, height) in the full frame, 0-based
CROPS = {
    "ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG": (312, 344, 1024, 512),
    "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG": (312, 344, 1024, 512),
    "NLMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG": (128, 240, 1024, 480),
    "NRMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG": (128, 240, 1024, 480),
}


def _fmt(v: float) -> str:
    return f"{v:.9g}"


def _vec(text: str, key: str) -> np.ndarray:
    m = re.search(rf"{key}\s*=\s*\(([^)]*)\)", text)
    return np.array([float(x) for x in m.group(1).replace("\r", "").replace("\n", "").split(",")])


def _odl_int(text: str, key: str) -> int:
    return int(re.search(rf"^\s*{re.escape(key)}\s*=\s*(\d+)", text, re.M).group(1))


def _set_odl(text: str, key: str, value: str, within: tuple[str, str] | None = None) -> str:
    """Replace ``KEY = value`` (the first one, or the first inside the ``within`` span: from
    the line matching a regex to the next end marker)."""
    lo, hi = 0, len(text)
    if within:  # (start line regex, end marker)
        lo = re.search(within[0], text, re.M).end()
        hi = text.index(within[1], lo)
    pat = re.compile(rf"(^\s*{re.escape(key)}\s*=\s*)(\([^)]*\)|[^\r\n]+)", re.M)
    m = pat.search(text, lo, hi)
    assert m, key
    return text[: m.start(2)] + value + text[m.end(2):]


def crop_product(src: Path, dst: Path, x0: int, y0: int, w: int, h: int) -> None:
    data = src.read_bytes()
    rb = _odl_int(data[:4096].decode("latin-1"), "RECORD_BYTES")
    label_records = _odl_int(data[:4096].decode("latin-1"), "LABEL_RECORDS")
    odl = data[: rb * label_records].decode("latin-1").rstrip("\0 ")
    header_rec = _odl_int(odl, "^IMAGE_HEADER")
    A = _vec(odl, "MODEL_COMPONENT_2")
    H = _vec(odl, "MODEL_COMPONENT_3") - x0 * A
    V = _vec(odl, "MODEL_COMPONENT_4") - y0 * A

    # VICAR part: read with rms-vicar from a copy that starts at the VICAR label
    with tempfile.TemporaryDirectory() as tmp:
        vic_in = Path(tmp) / "in.vic"
        vic_in.write_bytes(data[(header_rec - 1) * rb:])
        vic = vicar.VicarImage.from_file(vic_in)
        arr = np.asarray(vic.array3d)[:, y0:y0 + h, x0:x0 + w].copy()
        vic.array = arr.astype(arr.dtype.newbyteorder(">"))  # MSB_INTEGER, as the label says
        cam = ("PROPERTY", "GEOMETRIC_CAMERA_MODEL")
        vic["MODEL_COMPONENT_3", *cam] = [float(_fmt(v)) for v in H]
        vic["MODEL_COMPONENT_4", *cam] = [float(_fmt(v)) for v in V]
        first_line = int(vic["FIRST_LINE", "PROPERTY", "IMAGE_DATA"]) + y0
        first_sample = int(vic["FIRST_LINE_SAMPLE", "PROPERTY", "IMAGE_DATA"]) + x0
        vic["FIRST_LINE", "PROPERTY", "IMAGE_DATA"] = first_line
        vic["FIRST_LINE_SAMPLE", "PROPERTY", "IMAGE_DATA"] = first_sample
        vic_out = Path(tmp) / "out.vic"
        vic.write_file(vic_out)
        vic_bytes = vic_out.read_bytes()
    new_rb = w * arr.dtype.itemsize
    lblsize = int(re.match(rb"LBLSIZE=\s*(\d+)", vic_bytes).group(1))
    assert lblsize % new_rb == 0 and len(vic_bytes) == lblsize + new_rb * h

    obj = (r"^OBJECT\s*=\s*IMAGE\r?$", "END_OBJECT")
    odl = _set_odl(odl, "LINES", str(h), obj)
    odl = _set_odl(odl, "LINE_SAMPLES", str(w), obj)
    odl = _set_odl(odl, "FIRST_LINE", str(first_line), obj)
    odl = _set_odl(odl, "FIRST_LINE_SAMPLE", str(first_sample), obj)
    cam_span = (r"^GROUP\s*=\s*GEOMETRIC_CAMERA_MODEL\r?$", "END_GROUP")
    odl = _set_odl(odl, "MODEL_COMPONENT_3", "(" + ",".join(_fmt(v) for v in H) + ")", cam_span)
    odl = _set_odl(odl, "MODEL_COMPONENT_4", "(" + ",".join(_fmt(v) for v in V) + ")", cam_span)
    odl = _set_odl(odl, "RECORD_BYTES", str(new_rb))
    n_label = math.ceil(len(odl.encode("latin-1")) / new_rb) + 1
    for _ in range(3):  # the pointers' digits change the label's length
        vic_records = lblsize // new_rb
        odl = _set_odl(odl, "LABEL_RECORDS", str(n_label))
        odl = _set_odl(odl, "FILE_RECORDS", str(n_label + vic_records + h))
        odl = _set_odl(odl, "^IMAGE_HEADER", str(n_label + 1))
        odl = _set_odl(odl, "^IMAGE", str(n_label + vic_records + 1))
        n_label = max(n_label, math.ceil((len(odl.encode("latin-1")) + 2) / new_rb))
    text = odl.encode("latin-1") + b"\r\n"
    assert len(text) <= n_label * new_rb
    dst.write_bytes(text.ljust(n_label * new_rb, b" ") + vic_bytes)


def main(source: str) -> None:
    src = Path(source)
    for name, (x0, y0, w, h) in CROPS.items():
        crop_product(src / name, HERE / name, x0, y0, w, h)
        print(name, f"{(HERE / name).stat().st_size / 1e6:.2f} MB")
    files = sorted(p for p in HERE.iterdir()
                   if p.is_file() and p.name not in ("SHA256SUMS",) and p.suffix != ".pyc")
    (HERE / "SHA256SUMS").write_text("".join(
        f"{hashlib.sha256(p.read_bytes()).hexdigest()}  {p.name}\n" for p in files))


if __name__ == "__main__":
    main(sys.argv[1])
