"""Dense matching at the disparities rover pairs produce (issue 21 part 5): 500 px and more
(Mastcam-Z at 2.6 m, rectified from its models) and negative ones (an uncalibrated pair, whose
rectification can leave the right image's content to the right). Real texture: the Mastcam-Z
63 mm left crop (tests/data/m20_stereo_pds_sol709_711, demosaiced); truth: the right image is
the left one shifted by exactly ``d`` px, so every pixel's disparity is ``d``.

A negative-disparity region made of narrow pieces used to end in OpenCV's GaussianBlur
"empty source" traceback inside refine_slanted (the piece's right crop was empty), and SGBM's
band crop cut off the matches right of the band (a quarter of the pixels valid)."""

from __future__ import annotations

import inspect

import cv2
import numpy as np
import pds_inputs as P
import pytest

from lunarviz.products import read_product
from lunarviz.stereo.dense import DenseConfig, dense_match


@pytest.fixture(scope="module")
def texture():
    return cv2.cvtColor(read_product(P.ZL).image(), cv2.COLOR_BGR2GRAY)  # (512, 1024) uint16


@pytest.mark.parametrize("d, strips", [(520, False), (-200, False), (-200, True), (-420, True)])
def test_shifted_real_texture_matches_its_disparity(texture, d, strips):
    left = texture
    right = np.roll(texture, -d, axis=1)  # right(x - d) = left(x)
    h, w = left.shape
    lo, hi = (d + 60, w - 40) if d > 0 else (60, w + d - 60)
    mask = np.zeros((h, w), bool)
    if strips:  # narrow pieces, narrower than |d|: the refinement's tiles are small
        for x in range(lo, hi - 6, 150):
            mask[100:400, x:x + 6] = True
    else:
        mask[100:400, lo:hi] = True
    # the search range the truth needs (dense_match's ``search``, before it DenseConfig's
    # ``disparity_range``: the dense module is being reworked as this is written)
    if "search" in inspect.signature(dense_match).parameters:
        kw = {"search": (d - 40, d + 40)}
    else:
        kw = {"config": DenseConfig(disparity_range=(d - 40, d + 40))}
    dm = dense_match(left, right, mask, bounds=(d - 60, d + 60), **kw)
    v = dm.disparity[mask]
    assert np.isfinite(v).mean() > 0.99
    assert dm.refined[mask].mean() > 0.97
    assert np.nanpercentile(np.abs(v - d), 99) < 0.05
