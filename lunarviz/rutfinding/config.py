"""What every rut cue shares: its configuration, its result, the paper's threshold and mask helpers.

The cues themselves are :mod:`lunarviz.rutfinding.image` (the paper's Fig. 4 intensity chain and
the walls cue, and :func:`lunarviz.rutfinding.image.extract_rut`, the entry point) and
:mod:`lunarviz.rutfinding.tracks` (the real-frame tracks cue). Here:

- :class:`RutConfig`: the parameters of all three cues (``cue`` picks one);
- :class:`RutMask`: the result (mask, threshold, polarity, debug stages, component table);
- :func:`pso_otsu_threshold` and :func:`between_class_variance`: the paper's threshold,
  Otsu's criterion maximised by particle swarm optimisation, which every cue uses;
- :func:`margin`, :func:`component_table` and two small image helpers (:func:`odd`,
  :func:`big_blur`).

What was tried for rut finding and dropped (with the measurements) is in ``docs/design.md``,
section "Rut finding: what was tried".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import InputError
from .groundview import CameraModel

POLARITIES = ("dark", "bright", "auto")
CUES = ("intensity", "walls", "tracks")


@dataclass(frozen=True)
class RutConfig:
    """Parameters of the rut extraction (defaults follow the paper where it gives a value).

    Attributes:
        polarity: ``"dark"`` (rut darker than the ground), ``"bright"`` or ``"auto"``
            (cue ``"intensity"`` only).
        cue: ``"intensity"`` (the paper's chain: the rut differs from the ground in grey
            level), ``"walls"`` (a rut under a low sun is a band between a shadowed wall and a
            lit wall; see :mod:`lunarviz.rutfinding.image`) or ``"tracks"`` (real single rover
            frames with sky, hardware and rocks; see :mod:`lunarviz.rutfinding.tracks`).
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
            diagonal; 0 disables it (the paper does not flatten). The walls cue uses 0.03 and
            the tracks cue 0.08 when it is 0.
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
        sky_texture_frac: tracks cue, no-surface mask: a pixel is smooth (sky) when its
            fine-scale texture is below this fraction of the median texture of the frame's lower
            half; the smooth region touching the top edge is the sky.
        black_frac: tracks cue: pixels darker than this fraction of the median grey level,
            connected to the image border, are no surface (vignetted corners, black wedges).
        horizon_frac: tracks cue: the sky mask is grown downward by this fraction of the
            diagonal (the horizon line and the far field right below it).
        track_poly_degree: tracks cue: degree of the (x, y) polynomial fitted to the log grey
            level and removed (vignetting, sun gradient); 0 disables.
        track_widths: tracks cue: band widths searched, fractions of the diagonal.
        track_angles: tracks cue: band directions searched over 180 degrees.
        track_min_tilt_deg: tracks cue: directions closer than this to horizontal are not
            searched (the far field's ridges and the horizon are horizontal bands; a track
            crossing the view straight in front of the camera would be missed).
        track_window_frac: tracks cue: length of the short window over which a band's contrast
            with its flanks is measured (fraction of the diagonal).
        track_clip: tracks cue: the flattened image is clipped at +- this many robust standard
            deviations (a rock weighs no more than soil).
        track_bias: tracks cue: subtracted from the band contrast z of every window along a
            band; a band must stay above it on average to grow (noise drifts negative).
        track_near_frac: tracks cue: a band must reach the bottom ``track_near_frac`` of the
            frame (where a rover sees its own tracks).
        track_min_score: tracks cue: the search stops when the best band's score (sum of
            ``z - track_bias`` along it, in pixels, / diagonal) is below this.
        track_max_contrast: tracks cue: a band whose mean contrast with the ground is above
            this many robust standard deviations is rejected (disturbed soil differs from the
            ground less than rover hardware, deep shadows and bright patches do; the measured
            ranges are in docs/design.md).
        track_max_rejects: tracks cue: at most this many rejected bands before the search stops.
        track_work_px: tracks cue: like ``work_px``, for this cue (the band search is the
            costly part, and its time grows with the pixel count).
        camera: tracks cue: the frame's camera model
            (:class:`lunarviz.rutfinding.groundview.CameraModel`, in pixels of the image given
            to :func:`lunarviz.rutfinding.image.extract_rut`), or None. With it, a band whose
            ground points lie (median) farther than ``ortho_range_m`` from the camera is
            rejected (far field: not a track the rover is measuring).
        ortho_range_m: tracks cue with ``camera``: farthest ground (horizontal metres) where a
            band may lie.
        track_to_border: tracks cue: continue the mask into the border strip (1 % of the
            diagonal) that the band search leaves out, by replicating its inner edge.
        hardware_edge_frac, hardware_edge_deg, hardware_edge_cover: tracks cue: rover
            hardware. A band is rejected when straight edges (LSD segments at least
            ``hardware_edge_frac`` of the diagonal long, on the ground) within
            ``hardware_edge_deg`` of its direction run beside it (within its width) over at
            least ``hardware_edge_cover`` of its length: the rims of solar panels and decks are
            straight, soil and tracks are not (:mod:`lunarviz.rutfinding.tracks`); 0 for the
            length turns it off.
        track_grow, track_grow_px, track_grow_z, track_grow_dist: tracks cue: grow the kept
            bands into the smooth soil beside them
            (:func:`lunarviz.rutfinding.tracks.grow_smooth`): wheels press the
            pebbles of the ground into a smoother surface, so a pixel connected to a kept band,
            within ``track_grow_dist`` times the band's width of it, whose fine-scale texture is
            more than ``track_grow_z`` robust standard deviations below the ground's (computed
            on the frame at up to ``track_grow_px`` pixels, finer than the band search) joins
            the mask. Seeded by the bands only: a frame with no kept band gains nothing.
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
    sky_texture_frac: float = 0.25
    black_frac: float = 0.25
    horizon_frac: float = 0.03
    track_poly_degree: int = 4
    track_widths: tuple[float, ...] = (0.02, 0.035, 0.06, 0.1)
    track_angles: int = 36
    track_min_tilt_deg: float = 15.0
    track_window_frac: float = 0.03
    track_clip: float = 2.5
    track_bias: float = 0.7
    track_near_frac: float = 0.4
    track_min_score: float = 0.2
    track_max_contrast: float = 1.2
    track_max_rejects: int = 4
    track_work_px: int = 512
    camera: CameraModel | None = None
    ortho_range_m: float = 8.0
    track_to_border: bool = True
    hardware_edge_frac: float = 0.04
    hardware_edge_deg: float = 25.0
    hardware_edge_cover: float = 0.3
    track_grow: bool = True
    track_grow_px: int = 1024
    track_grow_z: float = 1.0
    track_grow_dist: float = 0.5


@dataclass(frozen=True)
class RutMask:
    """Result of :func:`lunarviz.rutfinding.image.extract_rut`.

    Attributes:
        mask: (H, W) bool, True on the rut.
        threshold: the PSO/Otsu threshold t (0-255) applied to the ``dilated`` stage
            (foreground = ``dilated > t``).
        polarity: ``"dark"`` or ``"bright"``: the polarity used (resolved when ``"auto"``).
        stages: stage name -> (h, w) uint8 image, in processing order (see
            :mod:`lunarviz.rutfinding.image` and :mod:`lunarviz.rutfinding.tracks`),
            at the WORKING resolution (``RutConfig.work_px``; equal to H, W for small images).
        component_stats: (k, 6) float (working-resolution pixels), one row per component of
            the ``filled`` stage (tracks cue: one row per band found, elongation = length /
            width): area_px, elongation, length_px, cx, cy, kept (1.0 / 0.0).
        score: sum over kept components of area_px * min(elongation, 10) (tracks cue: sum of
            the kept bands' scores, see :mod:`lunarviz.rutfinding.tracks`); 0 when none kept.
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


def odd(n: float) -> int:
    """``n`` rounded to the nearest odd integer >= 1 (a kernel side)."""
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


def big_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with a large sigma, computed on a 4x smaller image (the result is smooth at
    that scale anyway) and scaled back up."""
    h, w = img.shape
    if sigma < 16 or min(h, w) < 64:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    small = cv2.resize(img, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / 4)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
