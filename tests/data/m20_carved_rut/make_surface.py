"""Make the real surface the carved-rut test carves into (run once; the tests never run it).

    .venv/bin/python tests/data/m20_carved_rut/make_surface.py

Reconstructs a session of the two cropped Mastcam-Z 63 mm products of
``tests/data/m20_stereo_pds_sol709_711`` (the default pipeline, no session.toml) in a temporary
folder and writes :func:`lunarviz.scenes.inject.baseline_surface` of its output (the cloud's
heights above its ground plane on a 10 mm grid, Gaussian-smoothed with sigma 30 mm) as
``surface_mastcamz_crop.npz``; then SHA256SUMS.
"""

from __future__ import annotations

import hashlib
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
sys.path.insert(0, str(REPO))

from lunarviz.output import read_output  # noqa: E402
from lunarviz.reconstruct import reconstruct  # noqa: E402
from lunarviz.scenes.inject import baseline_surface  # noqa: E402

CROPS = HERE.parent / "m20_stereo_pds_sol709_711"
PAIR = ("ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG",
        "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG")


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        s = Path(tmp) / "crop"
        s.mkdir()
        for n in PAIR:
            shutil.copyfile(CROPS / n, s / n)
        reconstruct(s, write=True, force=True)
        baseline_surface(read_output(s / "output")).save(HERE / "surface_mastcamz_crop.npz")
    files = sorted(p for p in HERE.iterdir() if p.is_file() and p.name != "SHA256SUMS"
                   and p.suffix != ".pyc")
    (HERE / "SHA256SUMS").write_text("".join(
        f"{hashlib.sha256(p.read_bytes()).hexdigest()}  {p.name}\n" for p in files))


if __name__ == "__main__":
    main()
