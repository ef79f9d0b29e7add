"""Where stereo can work (lunarviz.rutfinding.surface) and the search ranges within the rig's
disparities (lunarviz.stereo.dense)."""

from __future__ import annotations

import cv2
import numpy as np

from lunarviz.stereo.dense import DenseConfig, dense_match
from lunarviz.rutfinding.surface import usable_surface
from tests.synth_stereo import texture


def _scene(seed: int = 0) -> np.ndarray:
    """480 x 640: black sky on top (sensor noise), a saturated sun glint, a smooth bright
    gradient, textured ground with one thin dark shadow strip."""
    rng = np.random.default_rng(seed)
    img = cv2.resize(texture(512, seed), (640, 480)).astype(np.float32)
    img[:120] = 2.0 + rng.normal(0, 0.7, (120, 640))  # lunar sky: black + noise
    img[200:260, 40:120] = 255.0  # saturated
    img[300:480, 480:640] = np.linspace(90, 180, 160)[None, :] + rng.normal(0, 0.4, (180, 160))
    img[380:386, 100:400] *= 0.25  # a shadow strip in a rut: dark, but ground
    return np.clip(img, 0, 255).astype(np.uint8)


def test_usable_surface_masks_sky_saturation_and_blank_areas():
    img = _scene()
    s = usable_surface(img)
    # the sky (top rows) has no signal, the glint is saturated, the gradient textureless
    assert s.no_signal[:100].mean() > 0.98
    assert not s.usable[:110].any()
    assert s.saturated[210:250, 50:110].mean() > 0.9
    assert s.textureless[320:470, 500:630].mean() > 0.9
    # the textured ground is usable, the thin shadow strip inside it too (the matcher's job)
    assert s.usable[150:190, 200:600].mean() > 0.99
    assert s.usable[381:385, 150:350].mean() > 0.99
    assert 0.4 < s.fractions["usable"] < 0.75
    # a plain textured frame is all usable
    full = usable_surface(cv2.resize(texture(512, 1), (640, 480)).astype(np.uint8))
    assert full.fractions["usable"] > 0.99


def test_a_band_is_never_narrower_than_its_search():
    # a 60 px wide region with a search of 0-752 px on a 640 px image: SGBM used to abort
    # ("Failed to allocate 18446744073705713489 bytes"); now the band widens or its search
    # shrinks, and the answer stays inside the bounds
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (240, 640), dtype=np.uint8)
    right = np.roll(left, -12, axis=1)  # disparity 12 everywhere
    mask = np.zeros(left.shape, bool)
    mask[60:180, 560:620] = True
    dm = dense_match(left, right, mask, DenseConfig(margin_px=0, refine=False),
                     bounds=(0.0, 752.0), search=(0.0, 752.0))
    assert dm.disparity_range[1] - dm.disparity_range[0] < 640
    dm = dense_match(left, right, mask, DenseConfig(margin_px=0, refine=False),
                     bounds=(-2.0, 40.0))
    d = dm.disparity[mask]
    d = d[np.isfinite(d)]
    assert d.size > 0.8 * mask.sum() and np.median(np.abs(d - 12)) < 0.5
    assert dm.disparity_range[0] >= -2.0 - 1 and dm.disparity_range[1] <= 40 + 16
