"""Rut extraction: from one grey image to a boolean rut mask.

Two cues (``RutConfig.cue``):

``"walls"`` (default)  a rut under a low sun is a band between a SHADOWED wall and a LIT wall;
    its floor may have the ground's albedo and texture (it does in ``lunarviz demo`` renders,
    where the paper's intensity chain finds nothing: IoU 0.0). See :func:`_walls_chain`.
    Measured against ``ground_truth/rut_mask.png`` (IoU): 0.91 / 0.90 / 0.88 (seeds 0-2, scale
    0.25, used for tuning), 0.90 (seed 7, scale 0.25), 0.90 (seed 11, scale 0.25, --distort),
    0.86 (seed 3, scale 0.5), 0.88 (seed 5, scale 1: precision 0.88, recall 0.998; 0.5 s).
    The shallowest (3 mm) segment casts almost no shadow; it is recovered by continuing the
    bands along their fitted edges (``RutConfig.extend_frac``); without that the IoUs are
    0.73-0.81. The excess is mostly the lit wall's outer edge and the berm beside it.
``"intensity"``  the paper's Fig. 4 chain, for ruts whose grey level differs from the ground
    (churned or compacted soil, tread marks). Real Perseverance tracks (NLF sol 670, in a region
    of interest): IoU 0.72 against a hand-drawn outline.

Stages of the intensity chain (each kept as a uint8 image in :attr:`RutMask.stages`, in this
order, so the pipeline can save them in ``output/debug/``):

``gray``        the input as 8-bit grey (colour averaged to grey, 16-bit scaled by its maximum).
``flattened``   optional illumination flattening (grey divided by a heavy Gaussian blur of itself);
                not in the paper, off when ``RutConfig.flatten_sigma_frac`` is 0.
``equalized``   histogram equalisation (``cv2.equalizeHist``), the paper's Fig. 4(a).
``oriented``    the equalised image turned so that the rut is BRIGHT (inverted when the rut is
                darker than the ground). The morphology below then works as in the paper: closing
                removes small dark shadows inside the rut, dilation removes the "black holes" left.
``closed``      grey closing (``cv2.morphologyEx(MORPH_CLOSE)``), Fig. 4(b).
``dilated``     grey dilation (``cv2.dilate``), Fig. 4(c).
``blurred``     optional Gaussian low-pass of ``dilated`` (``RutConfig.blur_frac``; not in the
                paper).
``threshold``   ``blurred > t`` with t maximising Otsu's between-class variance, found by particle
                swarm optimisation (:func:`pso_otsu_threshold`, 50 iterations), Fig. 4(d).
``smoothed``    Gaussian smoothing of the binary image, Fig. 4(e).
``binary``      re-binarised at half level (Fig. 4(h)).
``filled``      holes filled (``scipy.ndimage.binary_fill_holes``), Fig. 4(i).
``components``  every connected component (``cv2.connectedComponentsWithStats``): kept ones 255,
                dropped ones (rocks, craters, small or compact blobs) 96.
``mask``        the final rut mask, Fig. 4(j).

The walls cue keeps the same frame (gray, flattened, equalized, threshold, smoothed, binary,
filled, components, mask) with ``shadow``, ``lit``, ``walls`` (both: shadow 255, lit 127) and
``bridged`` in between, and ``extended`` (bands continued along their fitted edges, see
``RutConfig.extend_frac``) before ``mask``.

Polarity (intensity cue): on real frames the churned soil of a track may be brighter or darker
than the ground. ``RutConfig.polarity`` is ``"dark"``, ``"bright"`` or ``"auto"`` (run both and
keep the one whose kept components score higher, see :func:`extract_rut`).

Caveat (both cues): on textured ground an equalised histogram is flat, so Otsu's threshold of
it is close to a median split; the intensity chain therefore works when the rut covers a good
part of the image or of ``RutConfig.roi``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy import ndimage

from .errors import InputError

log = logging.getLogger(__name__)

POLARITIES = ("dark", "bright", "auto")
CUES = ("intensity", "walls")


@dataclass(frozen=True)
class RutConfig:
    """Parameters of the rut extraction (defaults follow the paper where it gives a value).

    Attributes:
        polarity: ``"dark"`` (rut darker than the ground), ``"bright"`` or ``"auto"``
            (cue ``"intensity"`` only).
        cue: ``"intensity"`` (the paper's chain: the rut differs from the ground in grey
            level) or ``"walls"`` (a rut under a low sun is a band between a shadowed wall and a
            lit wall; see :func:`_walls_chain`).
        wall_z: walls cue: a pixel is shadow when its flattened grey value is more than
            ``wall_z`` robust standard deviations (1.4826 MAD) below the median, lit when more
            than ``wall_z`` above.
        wall_min_length_frac: walls cue: shadow / lit components shorter than this fraction of
            the diagonal (specks, crater and rock shadows) are not walls.
        max_width_frac: walls cue: largest rut width along an image row, fraction of the image
            width (a shadow and a lit wall farther apart than this are not one rut).
        bridge_frac: walls cue: closing kernel (fraction of the diagonal) applied to the paired
            bands to bridge rows where a wall fades out.
        wall_smooth_frac: walls cue: sigma (fraction of the diagonal) of the oriented smoothing
            along candidate wall directions before the z thresholds (0 disables).
        wall_angles: walls cue: number of smoothing directions over 180 degrees.
        extend_frac: walls cue: a kept band that stops inside the image (a shallow segment whose
            walls cast no shadow) is extended along its fitted straight edges by at most this
            fraction of its own length (0 disables). Straight ruts on a plane image as bands with
            straight edges, so the fit is exact for them; only long (>= 40 % of the image) and
            straight bands are extended, curved tracks are left as found.
        wall_close_frac, wall_dilate_frac: walls cue: the paper's closing and dilation kernels
            (fraction of the diagonal) applied to the shadow and lit maps.
        flatten_sigma_frac: sigma of the illumination-flattening blur as a fraction of the image
            diagonal; 0 disables it (the paper does not flatten).
        close_frac: side of the (elliptic) closing kernel as a fraction of the image diagonal.
        dilate_frac: side of the dilation kernel as a fraction of the image diagonal.
        blur_frac: sigma of a Gaussian low-pass applied to the dilated image BEFORE the threshold,
            as a fraction of the diagonal (not in the paper; 0 disables). On textured real
            ground it suppresses grain-scale texture so the histogram shows the rut as its own
            mode (an equalised histogram is flat, so Otsu on it alone is a median split).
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
        roi: optional (x0, y0, x1, y1) pixel box (full-resolution pixels); outside it the mask
            is False and the threshold is computed from the pixels inside only.
        work_px: the chain runs on the image downscaled (``cv2.INTER_AREA``) so that its longer
            side is at most this many pixels; the mask is scaled back up. Every ``*_frac``
            parameter is relative to the image size, so the result barely depends on it; it
            bounds the run time (a 2592 x 1944 frame runs at 1024 x 768). 0 disables.
    """

    polarity: str = "dark"
    cue: str = "walls"
    wall_z: float = 3.5
    wall_min_length_frac: float = 0.05
    max_width_frac: float = 0.12
    bridge_frac: float = 0.04
    wall_smooth_frac: float = 0.02
    extend_frac: float = 0.5
    wall_angles: int = 18
    wall_close_frac: float = 0.008
    wall_dilate_frac: float = 0.004
    flatten_sigma_frac: float = 0.0
    close_frac: float = 0.004
    dilate_frac: float = 0.002
    blur_frac: float = 0.004
    pso_iterations: int = 50
    pso_particles: int = 16
    smooth_sigma_frac: float = 0.003
    min_area_frac: float = 0.002
    max_area_frac: float = 0.6
    min_elongation: float = 2.0
    min_length_frac: float = 0.08
    max_components: int = 2
    roi: tuple[int, int, int, int] | None = None
    work_px: int = 1024


@dataclass(frozen=True)
class RutMask:
    """Result of :func:`extract_rut`.

    Attributes:
        mask: (H, W) bool, True on the rut.
        threshold: the PSO/Otsu threshold t (0-255) applied to the ``dilated`` stage
            (foreground = ``dilated > t``).
        polarity: ``"dark"`` or ``"bright"``: the polarity used (resolved when ``"auto"``).
        stages: stage name -> (h, w) uint8 image, in processing order (see the module docstring),
            at the WORKING resolution (``RutConfig.work_px``; equal to H, W for small images).
        component_stats: (k, 6) float (working-resolution pixels), one row per component of
            the ``filled`` stage:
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
        raise InputError(
            f"pso_otsu_threshold: expected a 2-D uint8 image, got {img.dtype} {img.shape}")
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


def _select(filled: np.ndarray, stages: dict, cfg: RutConfig, t: int, polarity: str) -> RutMask:
    """Connected components of the filled binary image: keep the long, elongated, large ones
    (the ruts), drop rocks, craters and the ground itself."""
    h, w = filled.shape
    diag = float(np.hypot(h, w))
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
    if cfg.blur_frac > 0:
        dilated = cv2.GaussianBlur(dilated, (0, 0), cfg.blur_frac * diag)
    stages["blurred"] = dilated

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

    return _select(filled, stages, cfg, int(t), polarity)


def _between(a: np.ndarray, b: np.ndarray, wmax: int) -> np.ndarray:
    """Pixels lying, along their row, between an ``a`` pixel on the left and a ``b`` pixel on
    the right at most ``wmax`` apart (both included). (H, W) bool -> (H, W) bool."""
    h, w = a.shape
    idx = np.broadcast_to(np.arange(w), (h, w))
    last_a = np.maximum.accumulate(np.where(a, idx, -10 * w), axis=1)
    next_b = np.minimum.accumulate(np.where(b, idx, 20 * w)[:, ::-1], axis=1)[:, ::-1]
    return (next_b - last_a <= wmax) & (last_a >= 0) & (next_b < w)


def _line_kernel(sigma: float, angle_deg: float) -> np.ndarray:
    """A 1-D Gaussian of ``sigma`` px laid along ``angle_deg`` (0 = along image rows)."""
    half = int(np.ceil(2.5 * sigma))
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    t = np.arange(-half, half + 1, dtype=np.float64)
    a = np.deg2rad(angle_deg)
    xs, ys = half + t * np.cos(a), half + t * np.sin(a)
    wts = np.exp(-0.5 * (t / sigma) ** 2)
    # bilinear splat of each tap so that every angle has the same total weight
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, wv in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = np.clip(x0 + dx, 0, 2 * half), np.clip(y0 + dy, 0, 2 * half)
        np.add.at(k, (yi, xi), (wts * wv).astype(np.float32))
    return k / k.sum()


def _oriented_z(img: np.ndarray, sigma: float, n_angles: int) -> tuple[np.ndarray, np.ndarray]:
    """Robust z-scores of ``img`` smoothed along ``n_angles`` directions (an oriented filter bank,
    ``cv2.filter2D``); returns the per-pixel minimum and maximum over the directions. Smoothing
    ALONG a wall averages the ground texture away and keeps the wall's contrast, so faint walls
    of shallow ruts stand out. For speed the bank runs at half resolution when sigma > 20 px
    (the z maps are scaled back up linearly)."""
    h, w = img.shape
    src = img
    if sigma > 20:
        src = cv2.resize(img, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
        sigma = sigma / 2
    zmin = np.full(src.shape, np.inf, np.float32)
    zmax = np.full(src.shape, -np.inf, np.float32)
    for ang in np.arange(n_angles) * (180.0 / n_angles):
        f = cv2.filter2D(src, cv2.CV_32F, _line_kernel(sigma, ang), borderType=cv2.BORDER_REFLECT)
        sub = f[::2, ::2]
        med = float(np.median(sub))
        mad = 1.4826 * float(np.median(np.abs(sub - med))) + 1e-9
        z = (f - med) / mad
        np.minimum(zmin, z, out=zmin)
        np.maximum(zmax, z, out=zmax)
    if src is not img:
        zmin = cv2.resize(zmin, (w, h), interpolation=cv2.INTER_LINEAR)
        zmax = cv2.resize(zmax, (w, h), interpolation=cv2.INTER_LINEAR)
    return zmin, zmax


def _big_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with a large sigma, computed on a 4x smaller image (the result is smooth at
    that scale anyway) and scaled back up."""
    h, w = img.shape
    if sigma < 16 or min(h, w) < 64:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    small = cv2.resize(img, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / 4)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _walls_chain(gray: np.ndarray, cfg: RutConfig, rng) -> RutMask:
    """The walls cue: a rut seen under a low sun is a band whose one wall is in shadow and
    whose other wall is lit; the floor itself may look like the ground (same albedo texture).

    Stages: ``gray``; ``flattened`` (grey / Gaussian blur, removes albedo patches larger than the
    rut); ``equalized`` (the paper's histogram equalisation, for display and the PSO-Otsu value
    reported); ``shadow``, ``lit`` (robust z thresholds of the grey level smoothed ALONG each of
    ``wall_angles`` directions — an oriented filter bank, so faint walls of shallow ruts stand out
    of the texture — then the paper's closing and dilation of each map, then only long
    components: walls); ``walls`` (both maps); ``threshold`` (pixels between a lit and a shadowed
    wall along a row, at most ``max_width_frac`` apart; both orders — shadow on the left or on
    the right of the lit wall, which depends on the sun — are tried and the one whose components
    score higher wins); ``bridged`` (closing across rows where a wall fades); then the paper's
    ``smoothed``, ``binary``, ``filled``, ``components`` and ``mask``.

    Written here (no library segments ruts). The PSO-Otsu threshold of the equalised image is
    still computed and returned as ``RutMask.threshold`` for the record, but on textured ground
    an equalised histogram is flat, so Otsu alone is a median split and cannot isolate a thin
    band; the robust z thresholds replace it in this cue.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    stages: dict[str, np.ndarray] = {"gray": gray}
    sig = max(cfg.flatten_sigma_frac, 0.0) or 0.03
    bg = _big_blur(gray.astype(np.float32), sig * diag)
    ratio = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0) / np.maximum(bg, 1.0)
    lo, hi = np.percentile(ratio, [0.5, 99.5])
    stages["flattened"] = np.clip((ratio - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    eq = cv2.equalizeHist(stages["flattened"])
    stages["equalized"] = eq
    t = pso_otsu_threshold(eq, None, cfg.pso_iterations, cfg.pso_particles, rng)
    if cfg.wall_smooth_frac > 0:
        zmin, zmax = _oriented_z(ratio, cfg.wall_smooth_frac * diag, cfg.wall_angles)
    else:
        med = float(np.median(ratio))
        mad = 1.4826 * float(np.median(np.abs(ratio - med))) + 1e-9
        zmin = zmax = (ratio - med) / mad
    kc = _odd(cfg.wall_close_frac * diag)
    kd = _odd(cfg.wall_dilate_frac * diag)
    ker_c = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc))
    ker_d = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd))

    def walls(m: np.ndarray, name: str) -> np.ndarray:
        m8 = m.astype(np.uint8) * 255
        m8 = cv2.morphologyEx(m8, cv2.MORPH_CLOSE, ker_c)
        m8 = cv2.dilate(m8, ker_d)
        labels, comp = component_table(m8 > 0)
        ok = comp[:, 2] >= cfg.wall_min_length_frac * diag if len(comp) else np.zeros(0, bool)
        out = np.concatenate([[False], ok])[labels]
        stages[name] = out.astype(np.uint8) * 255
        return out

    inside = np.ones((h, w), bool)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        inside[:] = False
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        if not inside.any():
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
    shadow = walls((zmin < -cfg.wall_z) & inside, "shadow")
    lit = walls((zmax > cfg.wall_z) & inside, "lit")
    stages["walls"] = np.maximum(stages["shadow"], stages["lit"] // 2)  # shadow 255, lit 127
    wmax = max(2, int(round(cfg.max_width_frac * w)))
    cands = [_between(lit, shadow, wmax), _between(shadow, lit, wmax)]

    results = []
    for fg in cands:
        st = dict(stages)
        st["threshold"] = fg.astype(np.uint8) * 255
        # bridge short breaks along the rut (a wall fading out for a few rows)
        kb = _odd(cfg.bridge_frac * diag)
        st["bridged"] = cv2.morphologyEx(st["threshold"], cv2.MORPH_CLOSE,
                                         cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kb, kb)))
        ss = max(cfg.smooth_sigma_frac * diag, 0.3)
        st["smoothed"] = cv2.GaussianBlur(st["bridged"], (0, 0), ss)
        binary = st["smoothed"] >= 128
        st["binary"] = binary.astype(np.uint8) * 255
        filled = ndimage.binary_fill_holes(binary)
        st["filled"] = filled.astype(np.uint8) * 255
        results.append(_select(filled, st, cfg, int(t), "walls"))
    # the right pairing order (shadow left of the lit wall, or right of it: depends on the sun)
    # finds the ruts; the other one only finds scraps (or the ground between two ruts)
    best = max(results, key=lambda r: r.score)
    log.info("rut walls cue: pairing scores %.0f / %.0f", results[0].score, results[1].score)
    if cfg.extend_frac > 0 and best.mask.any():
        ext = _extend_bands(best.mask, cfg.extend_frac)
        st = {k: v for k, v in best.stages.items() if k != "mask"}
        st["extended"] = ext.astype(np.uint8) * 255
        st["mask"] = st["extended"]  # the final stage stays last
        best = replace(best, mask=ext, stages=st)
    return best


def _extend_bands(mask: np.ndarray, frac: float, min_span: float = 0.4,
                  max_rms_frac: float = 0.004) -> np.ndarray:
    """Extend each band of ``mask`` beyond its ends along straight edges fitted to it (written
    here: a per-row left/right edge, fitted by a robust straight line in the row index; for a
    band closer to horizontal the same on the transposed mask). Only bands that are long (they
    span at least ``min_span`` of the image along their axis) and straight (edge residual RMS
    at most ``max_rms_frac`` of the image diagonal) are extended, by at most ``frac`` times
    their own length; rows the band already covers are left alone. Curved tracks are therefore
    not extrapolated."""
    out = mask.copy()
    diag = float(np.hypot(*mask.shape))
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    for lab in range(1, n):
        comp = labels == lab
        ys, xs = np.nonzero(comp)
        if len(ys) < 20:
            continue
        evals, evecs = np.linalg.eigh(np.cov(np.vstack([xs, ys])))
        major = evecs[:, 1]
        vertical = abs(major[1]) >= abs(major[0])
        c = comp if vertical else comp.T
        o = out if vertical else out.T  # a view: writing into it writes into out
        H, W = c.shape
        rows = np.nonzero(c.any(axis=1))[0]
        span = rows.max() - rows.min() + 1
        if len(rows) < 10 or span < min_span * H:
            continue
        idx = np.arange(W)
        left = np.where(c[rows], idx, W).min(axis=1).astype(float)
        right = np.where(c[rows], idx, -1).max(axis=1).astype(float)
        fits, rms = [], []
        for edge in (left, right):
            keep = np.ones(len(rows), bool)
            for _ in range(3):  # robust straight line: refit without > 3 MAD residuals
                coef = np.polyfit(rows[keep], edge[keep], 1)
                res = edge - np.polyval(coef, rows)
                mad = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep]))) + 0.5
                keep = np.abs(res) <= 3 * mad
            fits.append(coef)
            rms.append(float(np.sqrt(np.mean(res[keep] ** 2))))
        if max(rms) > max_rms_frac * diag:
            log.info("rut band %d not extended: edge RMS %.1f px (curved or ragged)", lab,
                     max(rms))
            continue
        L = int(round(frac * span))
        new_rows = np.r_[np.arange(max(0, rows.min() - L), rows.min()),
                         np.arange(rows.max() + 1, min(H, rows.max() + 1 + L))]
        if len(new_rows) == 0:
            continue
        xl = np.polyval(fits[0], new_rows)
        xr = np.polyval(fits[1], new_rows)
        for r, a, b in zip(new_rows, xl, xr, strict=True):
            if b <= a or b < 0 or a > W - 1:
                continue
            o[r, max(0, int(np.ceil(a))):min(W, int(np.floor(b)) + 1)] = True
    return out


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
    if config.cue not in CUES:
        raise InputError(f"rut cue {config.cue!r}: expected one of {', '.join(CUES)}")
    if config.polarity not in POLARITIES:
        raise InputError(
            f"rut polarity {config.polarity!r}: expected one of {', '.join(POLARITIES)}")
    gray = to_gray_u8(image)
    if min(gray.shape) < 8:
        raise InputError(
            f"image of {gray.shape[1]}x{gray.shape[0]} px is too small for rut extraction")
    seed = np.random.default_rng(rng).integers(0, 2**63 - 1)
    H, W = gray.shape
    f = 1.0
    if config.work_px and max(H, W) > config.work_px:
        f = config.work_px / max(H, W)
        gray = cv2.resize(gray, (max(8, round(W * f)), max(8, round(H * f))),
                          interpolation=cv2.INTER_AREA)
        if config.roi is not None:
            config = replace(config, roi=tuple(int(round(v * f)) for v in config.roi))
    if config.cue == "walls":
        best = _walls_chain(gray, config, seed)
    elif config.polarity != "auto":
        best = _chain(gray, config.polarity, config, seed)
    else:
        results = [_chain(gray, p, config, seed) for p in ("dark", "bright")]
        best = max(results, key=lambda r: r.score)
        log.info("rut polarity auto: dark score %.0f, bright score %.0f -> %s",
                 results[0].score, results[1].score, best.polarity)
    if f != 1.0:
        up = cv2.resize(best.mask.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
        best = replace(best, mask=up >= 0.5)
    return best
