"""The tracks cue: wheel tracks on a real single rover frame (``RutConfig(cue="tracks")``).

A real frame shows sky, the horizon, rocks and the rover's own hardware, and has no stereo
partner. The cue finds the ground (:func:`no_surface_mask`), removes the illumination
(:func:`_flatten_log`), then searches long straight bands brighter or darker than BOTH their
flanks, one after the other (:func:`_band_maps`, :func:`_best_band`); each kept band is snapped
to the track's edges by the paper's PSO-Otsu threshold inside the band grown by its width
(:func:`_search_bands`), continued into the frame's border strip and grown into the smooth soil
beside it (:func:`grow_smooth`). Bands are rejected when their contrast is too high (hardware,
shadows, bright patches), when they run along long straight edges (rover hardware,
:func:`_edged_by_hardware`) or, with the frame's camera model (``RutConfig.camera``), when their
ground lies beyond ``RutConfig.ortho_range_m`` (far field). :func:`tracks_chain` runs it;
:func:`lunarviz.rutfinding.image.extract_rut` is the entry point.

Stages (:attr:`lunarviz.rutfinding.config.RutMask.stages`, in this order): ``gray``,
``surface``, ``flattened``, ``equalized``, ``bands`` (the straight bands found: kept 255,
rejected 96), ``refined``, ``components``, ``grown`` (what :func:`grow_smooth` added; only when
a band was kept), ``mask``.

Written here: no library finds wheel tracks on a rover frame. How well it does on the five real
frames of ``tests/data/real_frames`` and what was tried and dropped is in ``docs/design.md``
("Rut finding: what was tried") and ``bench/bench_rut_real_frames.py``.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import cv2
import numpy as np
from scipy import ndimage

from ..errors import InputError
from .config import RutConfig, RutMask, big_blur, odd, pso_otsu_threshold
from .groundview import ground_range

log = logging.getLogger(__name__)


def no_surface_mask(gray: np.ndarray, cfg: RutConfig) -> tuple[np.ndarray, np.ndarray]:
    """Where a single real frame shows no measurable ground: sky, black, the image border.

    Written here (no library does this for rover frames). Sky: the smooth region (fine-scale
    texture ``|g - G_1(g)|`` smoothed over 1 % of the diagonal, below ``sky_texture_frac`` times
    its median over the lower half of the frame) connected to the top edge; it lies above the
    horizon, so every pixel above the lowest sky pixel of its column is sky too. Black: pixels
    darker than ``black_frac`` times the median grey level connected to the image border
    (vignetted corners, the black wedges of linearized frames). The sky is grown downward by
    ``horizon_frac`` of the diagonal (the horizon and the far field right below it), the black
    by 1 % of the diagonal, and a border of 1 % of the diagonal is dropped. Rover hardware is
    NOT found here (a solar panel or a mast part passes as ground).

    Args:
        gray: (h, w) uint8 grey image.
        cfg: :class:`RutConfig` (``sky_texture_frac``, ``black_frac``, ``horizon_frac``).

    Returns:
        ground (h, w) bool (True where the ground may be searched) and sky (h, w) bool.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    g = gray.astype(np.float32)
    tex = cv2.GaussianBlur(np.abs(g - cv2.GaussianBlur(g, (0, 0), 1.0)), (0, 0), 0.01 * diag)
    smooth = tex < cfg.sky_texture_frac * max(float(np.median(tex[h // 2:])), 1e-3)
    _, lab = cv2.connectedComponents(smooth.astype(np.uint8), connectivity=4)
    top = np.unique(lab[0][smooth[0]])
    sky = np.isin(lab, top[top > 0])
    lowest = np.where(sky.any(axis=0), h - 1 - np.argmax(sky[::-1], axis=0), -1)
    sky = np.arange(h)[:, None] <= lowest[None, :]
    black = g < cfg.black_frac * float(np.median(g))
    _, lab = cv2.connectedComponents(black.astype(np.uint8), connectivity=4)
    edge = np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    black = np.isin(lab, edge[edge > 0])
    m = max(1, int(round(cfg.horizon_frac * diag)))
    below = np.zeros((2 * m + 1, 3), np.uint8)
    below[: m + 1, :] = 1  # dst(y) = max src(y - k), k = 0..m: the sky grows downward only
    bad = cv2.dilate(sky.astype(np.uint8), below) > 0
    kb = odd(0.01 * diag)
    bad |= cv2.dilate(black.astype(np.uint8), np.ones((kb, kb), np.uint8)) > 0
    b = max(2, int(round(0.01 * diag)))
    bad[:b], bad[-b:], bad[:, :b], bad[:, -b:] = True, True, True, True
    return ~bad, sky


def _flatten_log(gray: np.ndarray, ground: np.ndarray, cfg: RutConfig) -> np.ndarray:
    """Log grey level with the illumination removed, in robust z units, clipped.

    A polynomial of degree ``track_poly_degree`` in (x, y) fitted to the log grey level of the
    ground (least squares, refitted twice without > 3 MAD residuals) removes vignetting (Navcam
    frames are darker at the edges) and the sun's gradient; then the normalised Gaussian
    blur of ``flatten_sigma_frac`` of the diagonal (over the ground only) removes albedo patches
    larger than a track. The result is divided by its robust standard deviation (1.4826 MAD)
    and clipped at +-``track_clip``, so that a rock or a shadow weighs no more than soil.
    Pixels off the ground are 0.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    gm = ground.astype(np.float32)
    lg = np.log(np.maximum(gray.astype(np.float32), 1.0))
    deg = int(cfg.track_poly_degree)
    if deg > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        xn, yn = 2 * xx / w - 1, 2 * yy / h - 1
        terms = [xn**i * yn**j for i in range(deg + 1) for j in range(deg + 1 - i)]
        sub = ground.copy()
        sub[1::2, :] = False  # every other row is plenty for a smooth fit
        sub[:, 1::2] = False
        A = np.stack([t[sub] for t in terms], axis=1).astype(np.float64)
        b = lg[sub].astype(np.float64)
        keep = np.ones(b.size, bool)
        for _ in range(3):
            coef, *_ = np.linalg.lstsq(A[keep], b[keep], rcond=None)
            res = b - A @ coef
            mad = 1.4826 * float(np.median(np.abs(res[keep]))) + 1e-9
            keep = np.abs(res) < 3 * mad
        lg = lg - sum(c * t for c, t in zip(coef, terms, strict=True)).astype(np.float32)
    sb = (cfg.flatten_sigma_frac or 0.08) * diag
    flat = lg - big_blur(lg * gm, sb) / np.maximum(big_blur(gm, sb), 1e-3)
    v = flat[ground]
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med))) + 1e-9
    return (np.clip((flat - med) / mad, -cfg.track_clip, cfg.track_clip) * gm).astype(np.float32)


def _straight_edges(gray: np.ndarray, ground: np.ndarray, cfg: RutConfig) -> np.ndarray:
    """(n, 4) float: line segments (x0, y0, x1, y1) at least ``hardware_edge_frac`` of the
    diagonal long whose midpoint lies on the ground: OpenCV's LSD line segment detector
    (``cv2.createLineSegmentDetector``). Soil, rocks and wheel tracks have no straight edges
    that long; the rims of solar panels, a deck or a mast do."""
    h, w = gray.shape
    if cfg.hardware_edge_frac <= 0:
        return np.zeros((0, 4))
    segs = cv2.createLineSegmentDetector().detect(gray)[0]
    if segs is None:
        return np.zeros((0, 4))
    segs = segs.reshape(-1, 4).astype(np.float64)
    length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    segs = segs[length >= cfg.hardware_edge_frac * np.hypot(h, w)]
    mx = np.clip(np.round((segs[:, 0] + segs[:, 2]) / 2).astype(int), 0, w - 1)
    my = np.clip(np.round((segs[:, 1] + segs[:, 3]) / 2).astype(int), 0, h - 1)
    return segs[ground[my, mx]]


def _edged_by_hardware(band: np.ndarray, W: int, edges: np.ndarray, L: float,
                       cfg: RutConfig) -> bool:
    """A band whose side runs along long straight edges (:func:`_straight_edges`): the parts
    of the edges within the band grown by its width and within ``hardware_edge_deg`` of its
    direction cover at least ``hardware_edge_cover`` of its length."""
    if edges.shape[0] == 0 or L <= 0:
        return False
    ys, xs = np.nonzero(band)
    if xs.size < 10:
        return False
    P = np.c_[xs, ys].astype(np.float64)
    _, evec = np.linalg.eigh(np.cov((P - P.mean(axis=0)).T))
    u = evec[:, -1]
    zone = cv2.dilate(band.astype(np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * W + 1, 2 * W + 1))) > 0
    h, w = band.shape
    cover = 0.0
    for x0, y0, x1, y1 in edges:
        d = np.array([x1 - x0, y1 - y0])
        n = float(np.hypot(*d))
        if abs(float(d @ u)) / n < np.cos(np.deg2rad(cfg.hardware_edge_deg)):
            continue
        t = np.linspace(0.0, 1.0, max(2, int(n)))
        xi = np.clip(np.round(x0 + t * d[0]).astype(int), 0, w - 1)
        yi = np.clip(np.round(y0 + t * d[1]).astype(int), 0, h - 1)
        cover += n * float(zone[yi, xi].mean())
    return cover >= cfg.hardware_edge_cover * L


def _box(a: np.ndarray, kw: int, kh: int) -> np.ndarray:
    return cv2.boxFilter(a, cv2.CV_32F, (kw, kh), normalize=False, borderType=cv2.BORDER_CONSTANT)


def _band_maps(flat: np.ndarray, ground: np.ndarray, cfg: RutConfig) -> list:
    """Bar-contrast maps for the straight-band search (:func:`_best_band`), computed once.

    For each direction (``track_angles`` over 180 degrees, skipping those within
    ``track_min_tilt_deg`` of horizontal: the far field's ridges and the horizon) the image is
    rotated so that the direction is vertical; there, for each width in ``track_widths``
    (fractions of the diagonal), box filters give the mean over a short window
    (``track_window_frac`` of the diagonal long, the width wide) minus the mean of each flank
    (``width / 2`` wide, beside it), over ground pixels only. A bar differs from BOTH flanks
    with the same sign (a step edge, such as the rim of a solar panel, differs from one flank
    only), so the weaker of the two contrasts is kept; at the image or ground edge one flank is
    enough. The contrast is divided by its robust scale (1.4826 MAD) into z. The maps are smooth
    over the window and the width, so they are kept point-sampled every ``win / 4`` rows and
    ``width / 3`` columns.

    Returns:
        a list of (angle_deg, rotation (2, 3), canvas size, width_px, row step, column step,
        z_bright, z_dark, valid) with the sampled (r, c) maps.
    """
    h, w = flat.shape
    diag = float(np.hypot(h, w))
    size = int(np.ceil(np.hypot(h, w))) + 2
    centre = (w / 2.0, h / 2.0)
    win = odd(cfg.track_window_frac * diag)
    rs = max(1, win // 4)
    out = []
    for ang in np.arange(cfg.track_angles) * (180.0 / cfg.track_angles):
        if abs(ang - 90.0) < cfg.track_min_tilt_deg:
            continue  # a direction rotated by 90 degrees to vertical is horizontal in the image
        M = cv2.getRotationMatrix2D(centre, float(ang), 1.0)
        M[0, 2] += size / 2 - centre[0]
        M[1, 2] += size / 2 - centre[1]
        G = (cv2.warpAffine(ground.astype(np.float32), M, (size, size)) > 0.5).astype(np.float32)
        F = cv2.warpAffine(flat, M, (size, size)) * G
        for wf in cfg.track_widths:
            W = odd(wf * diag)
            fw = odd(0.5 * W)
            off = (W + fw) // 2
            cs = max(1, W // 3)
            si, ni = _box(F, W, win)[::rs, ::cs], _box(G, W, win)[::rs, ::cs]
            sf, nf = _box(F, fw, win), _box(G, fw, win)
            sl, nl = np.roll(sf, off, axis=1)[::rs, ::cs], np.roll(nf, off, axis=1)[::rs, ::cs]
            sr, nr = np.roll(sf, -off, axis=1)[::rs, ::cs], np.roll(nf, -off, axis=1)[::rs, ::cs]
            okl, okr = nl >= 0.5 * fw * win, nr >= 0.5 * fw * win
            valid = (ni >= 0.5 * W * win) & (okl | okr)
            if valid.sum() < 50:
                continue
            mi = si / np.maximum(ni, 1)
            dl = np.where(okl, mi - sl / np.maximum(nl, 1), np.nan)
            dr = np.where(okr, mi - sr / np.maximum(nr, 1), np.nan)
            v = np.where(np.isnan(dl), dr, dl)[valid]
            scale = 1.4826 * float(np.median(np.abs(v - np.median(v)))) + 1e-9
            zb = np.where(valid, np.fmin(dl, dr), 0) / scale
            zd = -np.where(valid, np.fmax(dl, dr), 0) / scale
            out.append((float(ang), M, size, W, rs, cs, zb.astype(np.float32),
                        zd.astype(np.float32), valid))
    return out


def _best_band(maps: list, blocked: np.ndarray, shape: tuple[int, int], cfg: RutConfig):
    """The strongest straight band not yet taken: along every column of every map of
    :func:`_band_maps`, the contiguous run maximising the sum of ``z - track_bias`` (Kadane's
    maximum subarray, vectorised with a cumulative sum and its running minimum; pixels off the
    ground or in ``blocked`` count ``-track_bias``). A track is long and consistently brighter
    (or darker) than both sides, a rock is short, noise drifts negative. The score is that sum
    (in pixels along the run) divided by the diagonal. Bands whose lower end is above the near
    field (the bottom ``track_near_frac`` of the frame, where a rover sees its own tracks) are
    skipped. Written here (a Radon-like search; no library finds tracks).

    Returns:
        (score, band mask (h, w) bool, sign (+1 bright / -1 dark), width_px, length_px,
        angle_deg), or None.
    """
    h, w = shape
    diag = float(np.hypot(h, w))
    best = None
    rot_blocked = {}
    for ang, M, size, W, rs, cs, zb, zd, valid in maps:
        if ang not in rot_blocked:
            rot_blocked[ang] = cv2.warpAffine(blocked.astype(np.uint8), M, (size, size),
                                              flags=cv2.INTER_NEAREST) > 0
        ok = valid & ~rot_blocked[ang][::rs, ::cs][: valid.shape[0], : valid.shape[1]]
        Minv = cv2.invertAffineTransform(M)
        for sign, z in ((1, zb), (-1, zd)):
            gain_in = np.where(ok, z - cfg.track_bias, -cfg.track_bias) * rs
            C = np.vstack([np.zeros((1, z.shape[1]), np.float32), np.cumsum(gain_in, axis=0)])
            gain = C - np.minimum.accumulate(C, axis=0)
            order = np.argsort(gain.max(axis=0))[::-1][:8]  # the best columns, near field first
            for x in order:
                j = int(np.argmax(gain[:, x]))
                score = float(gain[j, x]) / diag
                if best is not None and score <= best[0]:
                    break
                i = int(np.argmin(C[: j + 1, x]))
                X = x * cs
                ys = [Minv[1, 0] * X + Minv[1, 1] * yy * rs + Minv[1, 2] for yy in (i, j)]
                if max(ys) < (1 - cfg.track_near_frac) * h:
                    continue
                best = (score, (M, size, W, X, i * rs, j * rs), sign, float(ang))
                break
    if best is None:
        return None
    score, (M, size, W, X, i, j), sign, ang = best
    band = np.zeros((size, size), np.uint8)
    band[i:j, max(0, X - W // 2):X + W // 2 + 1] = 1
    bmask = cv2.warpAffine(band, cv2.invertAffineTransform(M), (w, h),
                           flags=cv2.INTER_NEAREST) > 0
    return score, bmask, sign, W, j - i, ang


def _search_bands(flat: np.ndarray, ground: np.ndarray, cfg: RutConfig, rng,
                  ranges: np.ndarray | None = None, edges: np.ndarray | None = None):
    """The band search and snap of :func:`tracks_chain` on one (flattened) image: returns
    the mask, the ``bands`` stage, the band rows, their polarities and the total score. With
    ``ranges`` (metres from the camera to each pixel's ground point, inf above the horizon) a
    band whose median range is beyond ``ortho_range_m`` is rejected (far field)."""
    h, w = flat.shape
    avail = ground.copy()
    bands_img = np.zeros((h, w), np.uint8)
    mask = np.zeros((h, w), bool)
    rows, pols, total = [], [], 0.0
    maps = _band_maps(flat, ground, cfg)
    for _ in range(cfg.max_components + cfg.track_max_rejects):
        if len(pols) >= cfg.max_components:
            break
        found = _best_band(maps, ~avail, (h, w), cfg)
        if found is None or found[0] < cfg.track_min_score:
            break
        score, band, sign, W, L, ang = found
        band &= ground
        contrast = float(np.mean(sign * flat[band])) if band.any() else 0.0
        ys, xs = np.nonzero(band)
        # a near-vertical band hugging the left or right border is the vignetting's residue
        hugs = (bool(xs.size) and min(ang, 180.0 - ang) < cfg.track_min_tilt_deg
                and min(xs.mean(), w - 1 - xs.mean()) < max(2 * W, 0.04 * w))
        far = (ranges is not None and bool(band.any())
               and float(np.median(ranges[band])) > cfg.ortho_range_m)
        edged = (edges is not None and bool(band.any()) and not hugs and not far
                 and _edged_by_hardware(band, W, edges, float(L), cfg))
        kept = (bool(band.any()) and contrast <= cfg.track_max_contrast and not hugs and not far
                and not edged)
        rows.append([float(band.sum()), L / max(W, 1), float(L),
                     float(xs.mean()) if xs.size else 0.0, float(ys.mean()) if ys.size else 0.0,
                     1.0 if kept else 0.0])
        verdict = ("kept" if kept else "rejected (border)" if hugs
                   else "rejected (far field: beyond ortho_range_m)" if far
                   else "rejected (along straight edges: rover hardware)" if edged
                   else "rejected (contrast: hardware, shadow or patch)")
        log.info("rut tracks cue: band %s, angle %.0f deg, width %d px, length %d px, score "
                 "%.2f, contrast %.2f -> %s", "bright" if sign > 0 else "dark", ang, W, L,
                 score, contrast, verdict)
        avail &= ~(cv2.dilate(band.astype(np.uint8), np.ones((W, W), np.uint8)) > 0)
        bands_img[band & (bands_img == 0)] = 255 if kept else 96
        if not kept:
            continue
        zone = (cv2.dilate(band.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (W, W))) > 0) & ground
        sm = cv2.GaussianBlur(flat, (0, 0), max(W / 4.0, 1.0))
        s8 = np.clip(sign * sm * (127.0 / cfg.track_clip) + 128, 0, 255).astype(np.uint8)
        tz = pso_otsu_threshold(s8, zone, cfg.pso_iterations, cfg.pso_particles, rng)
        part = (s8 > tz) & zone
        _, lab = cv2.connectedComponents(part.astype(np.uint8), connectivity=8)
        ids = np.unique(lab[band & part])
        part = ndimage.binary_fill_holes(np.isin(lab, ids[ids > 0]) | band)
        mask |= part if part.sum() <= 2 * band.sum() else band
        pols.append("bright" if sign > 0 else "dark")
        total += score
    return mask, bands_img, rows, pols, total


def tracks_chain(gray: np.ndarray, cfg: RutConfig, rng) -> RutMask:
    """The tracks cue, for real single rover frames (sky, horizon, rocks, rover hardware).

    Stages: ``gray``; ``surface`` (255 where ground may be searched, see
    :func:`no_surface_mask`); ``flattened`` (see :func:`_flatten_log`, 128 = ground level);
    ``equalized`` (the paper's histogram equalisation of it, for display and the PSO-Otsu value
    reported); ``bands`` (the straight bands found by :func:`_best_band`, one after the other,
    each removed from the search before the next; kept 255, rejected 96); ``refined`` (each kept
    band snapped to the track's edges: the paper's PSO-Otsu threshold of the flattened image
    smoothed over a quarter of the band's width, in the band's polarity, inside the band grown
    by its own width, the part connected to the band; kept only if it at most doubles the band,
    else the band itself);
    ``components`` (= refined, kept 255); ``mask``.

    A band is rejected (and the search goes on) when its mean contrast is above
    ``track_max_contrast`` robust standard deviations: churned or compacted soil differs from
    the ground less than rover hardware, deep shadows and bright patches do (the measured
    ranges are in docs/design.md, "Rut finding: what was tried"). The search stops when the
    best band scores below ``track_min_score`` or ``max_components`` bands are kept.
    """
    h, w = gray.shape
    stages: dict[str, np.ndarray] = {"gray": gray}
    ground, _ = no_surface_mask(gray, cfg)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        inside = np.zeros((h, w), bool)
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        if not inside.any():
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
        ground &= inside
    stages["surface"] = ground.astype(np.uint8) * 255
    empty = np.zeros((h, w), bool)
    if ground.sum() < 0.05 * h * w:
        log.info("rut tracks cue: only %.1f %% of the frame is ground; no track searched",
                 100 * ground.mean())
        for name in ("flattened", "equalized", "bands", "refined", "components", "mask"):
            stages[name] = np.zeros((h, w), np.uint8)
        return RutMask(empty, 0, "dark", stages, np.zeros((0, 6)), 0.0)
    flat = _flatten_log(gray, ground, cfg)
    stages["flattened"] = np.clip(flat * (127.0 / cfg.track_clip) + 128, 0, 255).astype(np.uint8)
    eq = cv2.equalizeHist(stages["flattened"])
    stages["equalized"] = eq
    t = pso_otsu_threshold(eq, ground, cfg.pso_iterations, cfg.pso_particles, rng)

    ranges = None if cfg.camera is None else ground_range(cfg.camera, (h, w))
    edges = _straight_edges(gray, ground, cfg)
    mask, bands_img, rows, pols, total = _search_bands(flat, ground, cfg, rng, ranges, edges)
    stages["bands"] = bands_img
    stages["refined"] = mask.astype(np.uint8) * 255
    stages["components"] = stages["refined"]
    if cfg.track_to_border and mask.any():
        # the border strip was left out of the search (box filters), not out of the ground:
        # a track that reaches it goes on to the frame's edge
        mask = _continue_to_border(mask)
    stages["mask"] = mask.astype(np.uint8) * 255
    # the kept bands' majority; a tie goes to the first (strongest) band, not to set order
    polarity = max(pols, key=pols.count) if pols else "dark"
    stats = np.array(rows) if rows else np.zeros((0, 6))
    return RutMask(mask, int(t), polarity, stages, stats, total)


def _continue_to_border(mask: np.ndarray, frac: float = 0.01) -> np.ndarray:
    """``mask`` continued across the frame's border strip (``frac`` of the diagonal, >= 2 px):
    the strip's pixels take the value of the nearest pixel inside it (the band search's box
    filters leave the strip out, the ground goes on to the edge)."""
    h, w = mask.shape
    b = max(2, int(round(frac * np.hypot(h, w))))
    if min(h, w) <= 2 * b:
        return mask
    inner = np.ascontiguousarray(mask[b:-b, b:-b].astype(np.uint8))
    return mask | (cv2.copyMakeBorder(inner, b, b, b, b, cv2.BORDER_REPLICATE) > 0)


def _texture_z(gray: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """Fine-scale texture of the ground in robust z units (0 off the ground): the log of the
    local energy of the log grey level's high-pass (``log g - G(log g)``, sigma 0.17 % of the
    diagonal: grain and pebble scale), averaged over 0.5 % of the diagonal, minus its normalised
    blur over 8 % (texture fades with distance up the frame), over the MAD of the ground."""
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    gm = ground.astype(np.float32)
    lg = np.log(np.maximum(gray.astype(np.float32), 1.0))
    hp = lg - cv2.GaussianBlur(lg, (0, 0), 0.0017 * diag)
    sw = 0.005 * diag
    e = cv2.GaussianBlur(hp * hp * gm, (0, 0), sw) / np.maximum(cv2.GaussianBlur(gm, (0, 0), sw),
                                                                1e-3)
    le = np.log(e + 1e-6)
    le = le - big_blur(le * gm, 0.08 * diag) / np.maximum(big_blur(gm, 0.08 * diag), 1e-3)
    v = le[ground]
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med))) + 1e-9
    return ((le - med) / mad * gm).astype(np.float32)


def _fill_border_pockets(mask: np.ndarray) -> np.ndarray:
    """Fill the gaps of a mask that open onto the frame's edge over less than the mask's width
    (twice its largest inscribed radius) and are smaller than a quarter of it: a hole of the
    track that the frame cut open (``binary_fill_holes`` fills only closed holes). The rest
    of the ground touches the edge over far more than a track's width and is left alone."""
    if not mask.any():
        return mask
    width = 2.0 * float(cv2.distanceTransform(
        np.pad(mask, 1, constant_values=True).astype(np.uint8), cv2.DIST_L2, 5).max())
    n, lab = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4)
    edge = np.r_[lab[0], lab[-1], lab[1:-1, 0], lab[1:-1, -1]]
    contact = np.bincount(edge, minlength=n)
    area = np.bincount(lab.ravel(), minlength=n)
    fill = (contact > 0) & (contact < width) & (area < 0.25 * mask.sum())
    fill[0] = False  # label 0 is the mask itself
    return mask | fill[lab]


def grow_smooth(gray: np.ndarray, mask: np.ndarray, cfg: RutConfig) -> np.ndarray:
    """Grow a tracks-cue mask into the smooth soil beside it (``RutConfig.track_grow``).

    A wheel presses the ground's pebbles and grains into a smoother surface, and the part of a
    track the band search misses (its other edge, a second track cut by the frame border) is
    often no darker or brighter than the ground, only smoother. Each connected part of
    ``mask`` (a kept band, snapped) is a seed; a ground pixel (:func:`no_surface_mask`) joins
    when it is connected to a seed through pixels whose texture (:func:`_texture_z`) is more
    than ``track_grow_z`` below the ground's, within ``track_grow_dist`` times the seed's width
    (twice its largest inscribed radius) of it. The grown part is opened over 1 % of the
    diagonal (no thin leaks), holes are filled and it is continued into the border strip like
    the band mask. Runs on the frame at up to ``track_grow_px`` pixels (the band search runs
    coarser: the texture is finer than its grid). Written here (no library grows a region on a
    texture statistic seeded like this; GrabCut on brightness and texture was measured worse:
    it drops a track's tread marks, which are textured like the ground).

    Args:
        gray: (H, W) uint8 grey frame.
        mask: (H, W) bool, the tracks cue's mask; an empty mask comes back unchanged.
        cfg: :class:`RutConfig`.

    Returns:
        (H, W) bool: ``mask`` and what grew from it.
    """
    if not mask.any():
        return mask
    H, W = gray.shape
    f = min(1.0, cfg.track_grow_px / max(H, W)) if cfg.track_grow_px else 1.0
    g, m = gray, mask
    if f < 1.0:
        size = (max(8, round(W * f)), max(8, round(H * f)))
        g = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        m = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5
    h, w = g.shape
    diag = float(np.hypot(h, w))
    ground, _ = no_surface_mask(g, cfg)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(round(v * f)) for v in cfg.roi)
        inside = np.zeros((h, w), bool)
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        ground &= inside
    if not (m & ground).any():
        return mask
    smooth = ground & (_texture_z(g, ground) < -cfg.track_grow_z)
    zone = np.zeros((h, w), bool)
    n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    for i in range(1, n):
        part = lab == i
        width = 2.0 * float(cv2.distanceTransform(part.astype(np.uint8), cv2.DIST_L2, 5).max())
        dist = cv2.distanceTransform((~part).astype(np.uint8), cv2.DIST_L2, 5)
        zone |= dist <= cfg.track_grow_dist * width
    cand = (smooth & zone) | (m & ground)
    _, lab = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
    ids = np.unique(lab[m & ground])
    grown = np.isin(lab, ids[ids > 0])
    k = odd(0.01 * diag)
    grown = cv2.morphologyEx(grown.astype(np.uint8), cv2.MORPH_OPEN,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    grown = ndimage.binary_fill_holes((grown & ground) | m)
    grown = _continue_to_border(grown)
    grown = _fill_border_pockets(grown)
    if f < 1.0:
        grown = cv2.resize(grown.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR) >= 0.5
    log.info("rut tracks cue: grown into smooth soil: %.2f %% -> %.2f %% of the frame",
             100 * mask.mean(), 100 * (grown | mask).mean())
    return grown | mask



def with_growth(result: RutMask, full: np.ndarray, cfg: RutConfig, scale: float) -> RutMask:
    """``result`` (of :func:`tracks_chain`, its mask already at full resolution) with its mask
    grown into the smooth soil beside it (:func:`grow_smooth`, on the full-resolution grey
    ``full``) and a ``grown`` stage; unchanged when ``track_grow`` is off or nothing was kept.

    Args:
        result: the tracks cue's :class:`RutMask`.
        full: (H, W) uint8 grey frame at full resolution.
        cfg: the config the chain ran with (``roi`` in working pixels).
        scale: working / full resolution (the ``roi`` is scaled back by it).
    """
    if not (cfg.track_grow and result.mask.any()):
        return result
    cfg_full = replace(cfg, roi=None if cfg.roi is None else tuple(v / scale for v in cfg.roi))
    grown = grow_smooth(full, result.mask, cfg_full)
    stages = {k: v for k, v in result.stages.items() if k != "mask"}
    size = result.stages["mask"].shape[::-1]
    stages["grown"] = (cv2.resize((grown & ~result.mask).astype(np.uint8), size,
                                  interpolation=cv2.INTER_AREA) > 0).astype(np.uint8) * 255
    stages["mask"] = (cv2.resize(grown.astype(np.float32), size,
                                 interpolation=cv2.INTER_AREA) >= 0.5).astype(np.uint8) * 255
    return replace(result, mask=grown, stages=stages)
