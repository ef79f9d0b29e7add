"""Where stereo can work: the usable surface of an image.

Before any matching, lunarviz masks what cannot be measured:

* **no signal**: black background, a lunar sky, the dark border a rectification leaves
  (window mean below ``SurfaceConfig.dark_dn``);
* **saturated**: more than a third of the window at the sensor's top (a bright sky, a
  specular highlight);
* **textureless**: the local RMS of the high-passed image below both an absolute floor and
  a fraction of the scene's typical texture (a smooth Martian sky, a blank wall).

Small unusable specks inside the ground (a shadow in a rut, a glint) are left to the matcher's
own checks (uniqueness, left-right consistency, texture in the refinement): only regions that
touch the image border or cover a noticeable share of it count as "no surface", so a rut's
shadowed wall is never masked away.

The disparities a rig can see are the rig's own
(:attr:`lunarviz.stereo.rectification.Rectification.disparity_bounds`).

Libraries: OpenCV for the filters and connected components; the thresholds are this module's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..imageio import to_gray_u8


@dataclass(frozen=True)
class SurfaceConfig:
    """Parameters of the usable-surface mask (grey levels on the 8-bit scale).

    Attributes:
        work_px: the mask is computed on a copy whose longer side is at most this (then
            scaled back up); every size below is relative to the image, so it barely matters.
        window_frac: side of the texture / brightness window, fraction of the image diagonal.
        highpass_sigma_frac: sigma of the blur subtracted before measuring texture (fraction of
            the diagonal): texture is detail finer than this.
        dark_dn: a window whose mean grey is below this has no signal (black sky, background).
        saturated_dn: grey level counted as saturated.
        saturated_share: a window with more than this share of saturated pixels is unusable.
        min_texture_dn: a window whose high-pass RMS is below this is textureless, whatever the
            scene (sensor noise of a blank sky is ~0.5-1 DN).
        rel_texture: ... or below this fraction of the scene's typical texture (the 75th
            percentile of the high-pass RMS over the pixels with signal).
        min_region_frac: unusable regions smaller than this share of the image that do not
            touch its border are left to the matcher (shadows, glints, small blank patches).
        grow_frac: the unusable region is grown by this fraction of the diagonal (a matching
            window must not straddle the horizon).
    """

    work_px: int = 1024
    window_frac: float = 0.008
    highpass_sigma_frac: float = 0.0015
    dark_dn: float = 6.0
    saturated_dn: float = 250.0
    saturated_share: float = 0.33
    min_texture_dn: float = 0.9
    rel_texture: float = 0.12
    min_region_frac: float = 0.01
    grow_frac: float = 0.004


@dataclass(frozen=True)
class SurfaceMask:
    """The usable surface of one image.

    Attributes:
        usable: (h, w) bool, where stereo can work.
        no_signal, saturated, textureless: (h, w) bool, why the rest cannot (may overlap);
            after the small-region rule, so they add up to ``~usable`` before growing.
        fractions: shares of the image: ``usable``, ``no_signal``, ``saturated``,
            ``textureless``.
        texture_dn: the scene's typical texture (75th percentile of the high-pass RMS) and the
            threshold used, for the report.
    """

    usable: np.ndarray
    no_signal: np.ndarray
    saturated: np.ndarray
    textureless: np.ndarray
    fractions: dict = field(default_factory=dict)
    texture_dn: dict = field(default_factory=dict)


def usable_surface(image: np.ndarray, valid: np.ndarray | None = None,
                   config: SurfaceConfig | None = None) -> SurfaceMask:
    """Mask what stereo cannot measure in one image.

    Args:
        image: (h, w[, c]) uint8 / uint16 image (rectified or original; grey levels on the
            8-bit scale, :func:`lunarviz.imageio.to_gray_u8`).
        valid: optional (h, w) bool, pixels that exist at all (a rectification's valid area);
            the rest is no signal.
        config: :class:`SurfaceConfig`.

    Returns:
        :class:`SurfaceMask` at the image's size.
    """
    cfg = config or SurfaceConfig()
    g = to_gray_u8(image).astype(np.float32)
    h, w = g.shape
    s = min(1.0, cfg.work_px / max(h, w)) if cfg.work_px else 1.0
    gs = cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else g
    hs, ws = gs.shape
    diag = math.hypot(hs, ws)
    k = max(3, int(round(cfg.window_frac * diag)) | 1)
    hp = gs - cv2.GaussianBlur(gs, (0, 0), max(0.7, cfg.highpass_sigma_frac * diag))
    rms = np.sqrt(np.maximum(cv2.boxFilter(hp * hp, -1, (k, k)), 0.0))
    mean = cv2.boxFilter(gs, -1, (k, k))
    sat = cv2.boxFilter((gs >= cfg.saturated_dn).astype(np.float32), -1, (k, k))
    vs = np.ones((hs, ws), bool)
    if valid is not None:
        vs = cv2.resize(np.asarray(valid, np.uint8), (ws, hs), interpolation=cv2.INTER_NEAREST) > 0
        vs = cv2.erode(vs.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    no_signal = (mean < cfg.dark_dn) | ~vs
    saturated = (sat > cfg.saturated_share) & ~no_signal
    signal = ~no_signal & ~saturated
    typical = float(np.percentile(rms[signal], 75)) if signal.any() else 0.0
    thr = max(cfg.min_texture_dn, cfg.rel_texture * typical)
    textureless = (rms < thr) & signal
    bad = no_signal | saturated | textureless
    # small unusable regions inside the ground are the matcher's business (rut shadows)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bad.astype(np.uint8), connectivity=8)
    if n > 1:
        area = stats[:, cv2.CC_STAT_AREA]
        x0, y0 = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
        x1, y1 = x0 + stats[:, cv2.CC_STAT_WIDTH], y0 + stats[:, cv2.CC_STAT_HEIGHT]
        border = (x0 == 0) | (y0 == 0) | (x1 == ws) | (y1 == hs)
        keep = (area >= cfg.min_region_frac * hs * ws) | border
        keep[0] = False
        bad = keep[lab]
        bad |= ~vs
    g_px = int(round(cfg.grow_frac * diag))
    grown = cv2.dilate(bad.astype(np.uint8), np.ones((2 * g_px + 1,) * 2, np.uint8)) > 0 \
        if g_px > 0 else bad
    usable = ~grown

    def up(m: np.ndarray) -> np.ndarray:
        if s >= 1:
            return m
        return cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0

    out_ns, out_sat, out_tl = up(no_signal & bad), up(saturated & bad), up(textureless & bad)
    us = up(usable)
    if valid is not None:
        us &= np.asarray(valid, bool)
    fr = {"usable": float(us.mean()), "no_signal": float(out_ns.mean()),
          "saturated": float(out_sat.mean()), "textureless": float(out_tl.mean())}
    return SurfaceMask(usable=us, no_signal=out_ns, saturated=out_sat, textureless=out_tl,
                       fractions=fr, texture_dn={"typical": typical, "threshold": thr})
