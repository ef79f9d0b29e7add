"""Pairs that are not ground at all get a verdict that says so, and nothing absurd.

The Middlebury "Aloe" pair (tests/data/middlebury_aloe, a plant in a studio) is no rut in
regolith: with a guessed calibration (OpenCV's own stereo_match.py guess, f = 0.8 w, and the
Middlebury 160 mm baseline) the pipeline fits a "ground" through leaves and pots; without one
the reconstruction is projective. Either way the verdict must not be ok, every hardness
written must be a number a penetrometer could read (or NaN with a flag), and the command
must not crash or exit 0 under --strict.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.cloud_io import read_ply
from lunarviz.calibration.rig import make_rig, save_rig
from lunarviz.soil import FLAG_IMPLAUSIBLE

ALOE = Path(__file__).parent / "data" / "middlebury_aloe"


def _session(root: Path, calibrated: bool, scale: float = 0.5) -> Path:
    root.mkdir(parents=True)
    for side, name in (("left", "aloeL.jpg"), ("right", "aloeR.jpg")):
        img = cv2.imread(str(ALOE / name))
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(root / f"{side}.png"), img)
    if calibrated:
        h, w = img.shape[:2]
        f = 0.8 * w
        K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
        save_rig(make_rig(K, np.zeros(5), K, np.zeros(5), np.eye(3),
                          np.array([-160.0, 0, 0]), (w, h)), root / "calibration.yaml")
    return root


@pytest.mark.parametrize("calibrated", [True, False])
def test_a_plant_is_not_ground(tmp_path, run_cli, calibrated):
    s = _session(tmp_path / "aloe", calibrated)
    code, out, err = run_cli("reconstruct", s, "--strict")
    assert code == 3, (out, err)
    last = err.strip().splitlines()[-1]
    assert last.startswith("verdict: failed") or last.startswith("verdict: doubtful"), err
    rep = json.loads((s / "output" / "report.json").read_text())
    assert rep["verdict"] in ("failed", "doubtful") and rep["verdict_reasons"]
    ply = read_ply(s / "output" / "cloud.ply")
    h = ply["hardness_kgcm2"]
    # nothing absurd: a hardness is NaN or what a cone penetrometer reads (< 10 kg/cm^2 here)
    assert np.all(~np.isfinite(h) | (np.abs(h) < 10.0))
    if calibrated:
        # depths far beyond any rut are flagged, not judged
        d = ply["depth_mm"]
        far = np.isfinite(d) & (np.abs(d) > 300.0)
        assert far.any()
        assert np.all(ply["flags"][far] & FLAG_IMPLAUSIBLE)
        assert np.all(~np.isfinite(h[far]))
    else:
        assert rep["metric"] is False
