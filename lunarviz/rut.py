"""Rut extraction: the paper's Fig. 4 chain, from one grey image to a boolean rut mask.

Stages (each kept as a uint8 image in :attr:`RutMask.stages`, in this order, so the pipeline can
save them in ``output/debug/``):

``gray``        the input as 8-bit grey (colour averaged to grey, 16-bit scaled by its maximum).
``flattened``   optional illumination flattening (grey divided by a heavy Gaussian blur of itself);
                not in the paper, off when ``RutConfig.flatten_sigma_frac`` is 0.
``equalized``   histogram equalisation (``cv2.equalizeHist``), the paper's Fig. 4(a).
``oriented``    the equalised image turned so that the rut is BRIGHT (inverted when the rut is
                darker than the ground). The morphology below then works as in the paper: closing
                removes small dark shadows inside the rut, dilation removes the "black holes" left.
``closed``      grey closing (``cv2.morphologyEx(MORPH_CLOSE)``), Fig. 4(b).
``dilated``     grey dilation (``cv2.dilate``), Fig. 4(c).
``threshold``   ``dilated > t`` with t maximising Otsu's between-class variance, found by particle
                swarm optimisation (:func:`pso_otsu_threshold`, 50 iterations), Fig. 4(d).
``smoothed``    Gaussian smoothing of the binary image, Fig. 4(e).
``binary``      re-binarised at half level (Fig. 4(h)).
``filled``      holes filled (``scipy.ndimage.binary_fill_holes``), Fig. 4(i).
``components``  every connected component (``cv2.connectedComponentsWithStats``): kept ones 255,
                dropped ones (rocks, craters, small or compact blobs) 96.
``mask``        the final rut mask, Fig. 4(j).

Polarity: under a low sun the rut of our renders is darker than the ground; on real frames the
churned soil of a track may be brighter or darker. ``RutConfig.polarity`` is ``"dark"``,
``"bright"`` or ``"auto"`` (run both and keep the one whose kept components score higher, see
:func:`extract_rut`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from .errors import InputError

log = logging.getLogger(__name__)

POLARITIES = ("dark", "bright", "auto")


@dataclass(frozen=True)
class RutConfig:
    """Parameters of the rut extraction (defaults follow the paper where it gives a value).

    Attributes:
        polarity: ``"dark"`` (rut darker than the ground), ``"bright"`` or ``"auto"``.
        flatten_sigma_frac: sigma of the illumination-flattening blur as a fraction of the image
            diagonal; 0 disables it (the paper does not flatten).
        close_frac: side of the (elliptic) closing kernel as a fraction of the image diagonal.
        dilate_frac: side of the dilation kernel as a fraction of the image diagonal.
        pso_iterations: PSO iterations (the paper: 50).
        pso_particles: PSO swarm size.
        smooth_sigma_frac: sigma of the Gaussian smoothing of the binary image (fraction of the
            diagonal).
        min_area_frac: smallest kept component, as a fraction of the image area.
        max_area_frac: largest kept component; a component covering more than this is the
            ground itself (the threshold split the ground, not a rut) and is dropped.
        min_elongation: smallest kept ratio of the principal axes (major / minor, from second
            moments); rocks and craters are compact (~1-2), wheel tracks are long bands.
        min_length_frac: smallest kept major-axis length (4 sigma along the principal axis) as a
            fraction of the image diagonal.
        max_components: keep at most this many components (best score first; a rover leaves
            two tracks).
        roi: optional (x0, y0, x1, y1) pixel box; outside it the mask is False and the
            threshold is computed from the pixels inside only.
    """

    polarity: str = "dark"
    flatten_sigma_frac: float = 0.0
    close_frac: float = 0.008
    dilate_frac: float = 0.004
    pso_iterations: int = 50
    pso_particles: int = 16
    smooth_sigma_frac: float = 0.003
    min_area_frac: float = 0.002
    max_area_frac: float = 0.6
    min_elongation: float = 2.0
    min_length_frac: float = 0.15
    max_components: int = 2
    roi: tuple[int, int, int, int] | None = None


@dataclass(frozen=True)
class RutMask:
    """Result of :func:`extract_rut`.

    Attributes:
        mask: (H, W) bool, True on the rut.
        threshold: the PSO/Otsu threshold t (0-255) applied to the ``dilated`` stage
            (foreground = ``dilated > t``).
        polarity: ``"dark"`` or ``"bright"``: the polarity used (resolved when ``"auto"``).
        stages: stage name -> (H, W) uint8 image, in processing order (see the module docstring).
        component_stats: (k, 6) float, one row per component of the ``filled`` stage:
            area_px, elongation, length_px, cx, cy, kept (1.0 / 0.0).
        score: sum over kept components of area_px * min(elongation, 10); 0 when none kept.
    """

    mask: np.ndarray
    threshold: int
    polarity: str
    stages: dict[str, np.ndarray] = field(repr=False)
    component_stats: np.ndarray = field(repr=False)
    score: float = 0.0


# --------------------------------------------------------------------------- Otsu + PSO


def between_class_variance(hist: np.ndarray) -> np.ndarray:
    """Otsu's between-class variance for every threshold.

    Args:
        hist: (256,) counts of grey levels.

    Returns:
        (256,) float: value t is the variance of classes ``[0..t]`` and ``[t+1..255]``
        (the convention of ``cv2.threshold(..., THRESH_OTSU)``: foreground is ``> t``).
    """
    p = np.asarray(hist, dtype=np.float64).ravel()
    p = p / max(p.sum(), 1.0)
    levels = np.arange(p.size, dtype=np.float64)
    w0 = np.cumsum(p)
    mu_t = np.cumsum(p * levels)
    mu = mu_t[-1]
    w1 = 1.0 - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        sb = (mu * w0 - mu_t) ** 2 / (w0 * w1)
    sb[~np.isfinite(sb)] = 0.0
    sb[(w0 <= 0) | (w1 <= 1e-12)] = 0.0
    return sb


def pso_otsu_threshold(
    image: np.ndarray,
    mask: np.ndarray | None = None,
    iterations: int = 50,
    particles: int = 16,
    rng: np.random.Generator | int | None = 0,
) -> int:
    """Threshold maximising Otsu's between-class variance, found by particle swarm optimisation.

    Written by hand: none of numpy/scipy/OpenCV/Open3D has a PSO, and the paper finds its
    threshold this way (50 iterations). A standard global-best PSO (inertia 0.72, cognitive and
    social weights 1.49) over the continuous range [0, 255]; a particle's fitness is the
    between-class variance at ``floor(x)`` (see :func:`between_class_variance`). On a 1-D
    256-level problem an exhaustive scan (``cv2.threshold(..., THRESH_OTSU)``) gives the same
    optimum; tests check that.

    Args:
        image: (H, W) uint8.
        mask: optional (H, W) bool: only these pixels enter the histogram.
        iterations: PSO iterations.
        particles: swarm size.
        rng: seed or generator.

    Returns:
        The integer threshold t; foreground is ``image > t``.
    """
    rng = np.random.default_rng(rng)
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise InputError(f"pso_otsu_threshold: expected a 2-D uint8 image, got {img.dtype} {img.shape}")
    m = None if mask is None else np.asarray(mask, dtype=np.uint8)
    hist = cv2.calcHist([img], [0], m, [256], [0, 256]).ravel()
    fitness_table = between_class_variance(hist)

    def fitness(x: np.ndarray) -> np.ndarray:
        return fitness_table[np.clip(np.floor(x), 0, 255).astype(np.int64)]

    w, c1, c2 = 0.72, 1.49, 1.49
    x = rng.uniform(0.0, 256.0, particles)
    v = rng.uniform(-32.0, 32.0, particles)
    pbest, pbest_f = x.copy(), fitness(x)
    g = int(np.argmax(pbest_f))
    gbest, gbest_f = pbest[g], pbest_f[g]
    for _ in range(int(iterations)):
        r1, r2 = rng.random(particles), rng.random(particles)
        v = w * v + c1 * r1 * (pbest - x) + c2 * r2 * (gbest - x)
        v = np.clip(v, -64.0, 64.0)
        x = np.clip(x + v, 0.0, 255.999)
        f = fitness(x)
        better = f > pbest_f
        pbest[better], pbest_f[better] = x[better], f[better]
        g = int(np.argmax(pbest_f))
        if pbest_f[g] > gbest_f:
            gbest, gbest_f = pbest[g], pbest_f[g]
    return int(np.floor(gbest))


# --------------------------------------------------------------------------- helpers


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3|4) image of any integer/float type -> (H, W) uint8 grey.

    Colour is converted with ``cv2.cvtColor`` (BGR order, as OpenCV reads files); 16-bit or
    float images are scaled so that their maximum maps to 255.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise InputError(f"expected a grey or colour image, got an array of shape {img.shape}")
    if img.dtype == np.uint8:
        return img
    f = img.astype(np.float64)
    if not np.all(np.isfinite(f)):
        f = np.nan_to_num(f)
    top = f.max()
    if top <= 0:
        return np.zeros(img.shape, np.uint8)
    return np.clip(np.round(f * (255.0 / top)), 0, 255).astype(np.uint8)


def _odd(n: float) -> int:
    k = max(1, int(round(n)))
    return k if k % 2 == 1 else k + 1


def margin(mask: np.ndarray, px: float) -> np.ndarray:
    """The ground margin around a rut: pixels within ``px`` of the mask but not in it.

    Args:
        mask: (H, W) bool rut mask.
        px: margin width in pixels (Euclidean distance, ``cv2.distanceTransform``).

    Returns:
        (H, W) bool, True on the ring ``0 < distance(pixel, mask) <= px``.
    """
    m = np.asarray(mask, dtype=bool)
    if px <= 0 or not m.any():
        return np.zeros_like(m)
    dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5)
    return (~m) & (dist <= float(px))


def component_table(binary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Connected components of a binary image with their shape statistics.

    Args:
        binary: (H, W) bool.

    Returns:
        labels (H, W) int32 (0 = background) and stats (k, 5) float for labels 1..k:
        area_px, elongation (major/minor principal-axis ratio, from second moments),
        length_px (4 sigma along the major axis), cx, cy.
    """
    n, labels, stats, cent = cv2.connectedComponentsWithStats(
        binary.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    k = n - 1
    if k <= 0:
        return labels, np.zeros((0, 5))
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    area = np.bincount(lab, minlength=n).astype(np.float64)
    sx = np.bincount(lab, xs, n)
    sy = np.bincount(lab, ys, n)
    mx, my = sx / np.maximum(area, 1), sy / np.maximum(area, 1)
    dx, dy = xs - mx[lab], ys - my[lab]
    cxx = np.bincount(lab, dx * dx, n) / np.maximum(area, 1) + 1.0 / 12
    cyy = np.bincount(lab, dy * dy, n) / np.maximum(area, 1) + 1.0 / 12
    cxy = np.bincount(lab, dx * dy, n) / np.maximum(area, 1)
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 1e-12)
    elong = np.sqrt(l1 / l2)
    length = 4.0 * np.sqrt(l1)
    out = np.stack([area, elong, length, mx, my], axis=1)[1:]
    return labels, out


# --------------------------------------------------------------------------- the chain


def _chain(gray: np.ndarray, polarity: str, cfg: RutConfig, rng) -> RutMask:
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    stages: dict[str, np.ndarray] = {"gray": gray}
    roi_mask = None
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        x0, x1 = max(0, min(x0, x1)), min(w, max(x0, x1))
        y0, y1 = max(0, min(y0, y1)), min(h, max(y0, y1))
        if x1 - x0 < 2 or y1 - y0 < 2:
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
        roi_mask = np.zeros((h, w), bool)
        roi_mask[y0:y1, x0:x1] = True

    img = gray
    if cfg.flatten_sigma_frac > 0:
        # Not in the paper: divide out the slow illumination gradient (sun, vignetting) so one
        # global threshold can separate a rut from the ground everywhere in the frame.
        s = cfg.flatten_sigma_frac * diag
        bg = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), s)
        ratio = gray.astype(np.float32) / np.maximum(bg, 1.0)
        img = cv2.normalize(ratio, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    stages["flattened"] = img

    if roi_mask is None:
        eq = cv2.equalizeHist(img)
    else:
        # Equalise with the histogram of the ROI only (a lookup table built from it).
        hist = np.bincount(img[roi_mask], minlength=256).astype(np.float64)
        cdf = np.cumsum(hist)
        cdf_min = cdf[np.nonzero(hist)[0][0]]
        lut = np.clip(np.round((cdf - cdf_min) / max(cdf[-1] - cdf_min, 1) * 255), 0, 255)
        eq = lut.astype(np.uint8)[img]
    stages["equalized"] = eq
    oriented = 255 - eq if polarity == "dark" else eq
    stages["oriented"] = oriented

    kc = _odd(cfg.close_frac * diag)
    kd = _odd(cfg.dilate_frac * diag)
    closed = cv2.morphologyEx(oriented, cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc)))
    stages["closed"] = closed
    dilated = cv2.dilate(closed, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd)))
    stages["dilated"] = dilated

    t = pso_otsu_threshold(dilated, roi_mask, cfg.pso_iterations, cfg.pso_particles, rng)
    fg = dilated > t
    if roi_mask is not None:
        fg &= roi_mask
    stages["threshold"] = fg.astype(np.uint8) * 255

    ss = max(cfg.smooth_sigma_frac * diag, 0.3)
    smooth = cv2.GaussianBlur(stages["threshold"], (0, 0), ss)
    stages["smoothed"] = smooth
    binary = smooth >= 128
    stages["binary"] = binary.astype(np.uint8) * 255
    filled = ndimage.binary_fill_holes(binary)
    stages["filled"] = filled.astype(np.uint8) * 255

    labels, comp = component_table(filled)
    area_ok = (comp[:, 0] >= cfg.min_area_frac * h * w) & (comp[:, 0] <= cfg.max_area_frac * h * w)
    shape_ok = (comp[:, 1] >= cfg.min_elongation) & (comp[:, 2] >= cfg.min_length_frac * diag)
    ok = area_ok & shape_ok
    score = comp[:, 0] * np.minimum(comp[:, 1], 10.0) if len(comp) else np.zeros(0)
    order = np.argsort(-np.where(ok, score, -1.0))
    keep = np.zeros(len(comp), bool)
    keep[order[: cfg.max_components]] = True
    keep &= ok
    keep_lut = np.concatenate([[False], keep])
    mask = keep_lut[labels]
    comp_img = np.where(labels > 0, 96, 0).astype(np.uint8)
    comp_img[mask] = 255
    stages["components"] = comp_img
    stages["mask"] = mask.astype(np.uint8) * 255
    stats = np.column_stack([comp, keep.astype(np.float64)]) if len(comp) else np.zeros((0, 6))
    total = float(score[keep].sum()) if len(comp) else 0.0
    return RutMask(mask, int(t), polarity, stages, stats, total)


def extract_rut(
    image: np.ndarray,
    config: RutConfig = RutConfig(),
    rng: np.random.Generator | int | None = 0,
) -> RutMask:
    """Extract the rut mask from one image (the paper's Fig. 4 chain).

    Args:
        image: (H, W) grey or (H, W, 3) BGR image, uint8/uint16/float.
        config: :class:`RutConfig`.
        rng: seed or generator for the PSO.

    Returns:
        :class:`RutMask`. With ``polarity="auto"`` the chain runs for both polarities with the
        same seed and the one with the higher component score (sum of area x elongation of the
        kept components) wins. The mask may be empty (no elongated component found); the caller
        decides whether that is an error.
    """
    if config.polarity not in POLARITIES:
        raise InputError(f"rut polarity {config.polarity!r}: expected one of {', '.join(POLARITIES)}")
    gray = to_gray_u8(image)
    if min(gray.shape) < 8:
        raise InputError(f"image of {gray.shape[1]}x{gray.shape[0]} px is too small for rut extraction")
    seed = np.random.default_rng(rng).integers(0, 2**63 - 1)
    if config.polarity != "auto":
        return _chain(gray, config.polarity, config, seed)
    results = [_chain(gray, p, config, seed) for p in ("dark", "bright")]
    best = max(results, key=lambda r: r.score)
    log.info("rut polarity auto: dark score %.0f, bright score %.0f -> %s",
             results[0].score, results[1].score, best.polarity)
    return best
