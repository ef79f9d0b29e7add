"""Rocks: what stands on the ground, found on the image grid of the coarse pass.

A rock is a protrusion above the ground: higher than its threshold above a reference (the
envelope of the ground, then the ground model), compact, no longer than a rock can be, and
steep (a crest of rolling ground is neither). The ground model (:mod:`lunarviz.ground.terrain`)
leaves the rocks out of its fit and lists them as :class:`Rock` records.

:func:`envelope` is the ground's first guess: the heights rasterised over the plane, a grey
opening by a disc (protrusions narrower than it go; ruts and holes stay).

Libraries: OpenCV (rasters' morphology, box filters, components, contours), scipy (the
nearest-neighbour fill of holes). Written here: the rasterising, the hysteresis on a local
threshold and the rock shape measures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Rock:
    """A protrusion above the ground model.

    Attributes:
        id: 1.. by decreasing area.
        height_mm: highest point above the model (p98 of its points), mm.
        area_mm2: footprint on the ground, mm^2.
        extent_mm: its length along its principal axis, mm.
        centre_mm: (3,) left-camera frame, the footprint's centre on the ground.
        outline_xy_mm: list of (k, 2) closed polygons on the plane (in-plane mm).
        outline_px: list of (k, 2) closed polygons in the grid's pixels (the caller maps them
            to image pixels).
        n_px: grid pixels.
    """

    id: int
    height_mm: float
    area_mm2: float
    extent_mm: float
    centre_mm: np.ndarray
    outline_xy_mm: list
    outline_px: list
    n_px: int

    def as_dict(self, outline_uv: list | None = None) -> dict:
        out = {"id": self.id, "kind": "rock", "height_mm": round(self.height_mm, 2),
               "area_mm2": round(self.area_mm2, 1), "extent_mm": round(self.extent_mm, 1),
               "centre_mm": np.round(self.centre_mm, 2).tolist(),
               "outline_xy_mm": [np.round(p, 1).tolist() for p in self.outline_xy_mm]}
        if outline_uv is not None:
            out["outline_uv"] = [np.round(p, 1).tolist() for p in outline_uv]
        return out


@dataclass(frozen=True)
class ImageGrid:
    """Where the points lie on an image grid (the coarse pass's pixels): the rocks need
    connectivity.

    Attributes:
        ys, xs: (n,) grid pixel of each point.
        shape: (h, w) of the grid.
        footprint_mm2: (n,) ground area one grid pixel covers at each point.
    """

    ys: np.ndarray
    xs: np.ndarray
    shape: tuple[int, int]
    footprint_mm2: np.ndarray


def envelope(xy: np.ndarray, z: np.ndarray, use: np.ndarray, open_mm: float,
             at: np.ndarray | None = None, close_mm: float = 0.0) -> np.ndarray:
    """The undisturbed ground's first guess at every point: the heights rasterised over
    the plane (cell median), a 3-cell median against stray cells, then a grey opening by a
    disc of ``open_mm``: protrusions narrower than it go (rocks stand on the ground; ruts and
    holes stay, the robust fit started from here leaves them out), relief wider than it
    stays. With ``close_mm`` > 0, a grey closing by a disc of ``close_mm`` comes first (of
    the raster's box mean over ``close_mm / 4``: a closing of the raw cells would lift the
    ground by their noise): valleys narrower than it (wide ruts) are lifted to the ground
    beside them, and the strip
    of ground between two wide ruts, narrower than ``open_mm``, is no longer opened away with
    them. Read back at each point of ``at`` ((n,) bool, default ``use``: its cell; NaN
    beyond the rasterised ground). OpenCV's morphology on the raster; written here: the
    rasterising."""
    out = np.full(len(z), np.nan)
    idx = np.flatnonzero(use & np.isfinite(z))
    if len(idx) < 20:
        return out
    q = xy[idx]
    lo = q.min(axis=0)
    cell = max(open_mm / 16.0, 1.0)
    ext = q.max(axis=0) - lo
    while (ext[0] / cell + 1) * (ext[1] / cell + 1) > 400_000:
        cell *= 1.25
    ij = np.floor((q - lo) / cell).astype(np.int64)
    nx, ny = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
    key = ij[:, 1] * nx + ij[:, 0]
    order = np.argsort(key, kind="stable")
    ks, vs = key[order], z[idx][order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    counts = np.diff(np.r_[starts, len(ks)])
    img = np.full(ny * nx, np.nan, np.float32)
    img[ks[starts]] = group_medians(vs, starts, counts)
    img = img.reshape(ny, nx)
    have = np.isfinite(img)
    big = np.float32(1e9)
    # holes inside the matched ground take their neighbours' values; beyond it (the edge
    # of the view) nothing is known: a disc must lie inside the ground to open anything
    # (a disc cut by the edge would fit inside a rock there and keep it)
    inside = cv2.morphologyEx(have.astype(np.uint8), cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))) > 0
    inside = fill_holes(inside | have)
    base = np.where(have, img, 0.0).astype(np.float32)
    if (inside & ~have).any():
        _, (iy, ix) = _edt_indices(~have)
        base = np.where(have, base, base[iy, ix]).astype(np.float32)
    base = np.where(inside, cv2.medianBlur(base, 3), base).astype(np.float32)
    if close_mm > 0:  # on a box mean of a quarter of it (a closing lifts by the noise)
        kc, kb = (max(3, int(round(f * close_mm / cell)) | 1) for f in (1.0, 0.25))
        shut = cv2.morphologyEx(cv2.blur(base, (kb, kb), borderType=cv2.BORDER_REPLICATE),
                                cv2.MORPH_CLOSE, cv2.getStructuringElement(
                                    cv2.MORPH_ELLIPSE, (kc, kc)),
                                borderType=cv2.BORDER_REPLICATE)
        base = np.where(inside, shut, base).astype(np.float32)
    k = max(3, int(round(open_mm / cell)) | 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    # a disc opens only where at least half of it lies on the ground (cut deeper by the edge
    # of the view, it would fit inside a rock there and keep it; whole discs only, and a
    # strip of ground at the edge narrower than the disc would go)
    share = cv2.filter2D(inside.astype(np.float32), -1, disc.astype(np.float32) / disc.sum(),
                         borderType=cv2.BORDER_CONSTANT)
    e = cv2.erode(np.where(inside, base, big), disc, borderType=cv2.BORDER_CONSTANT,
                  borderValue=float(big))
    g = cv2.dilate(np.where(share >= 0.5, e, -big), disc, borderType=cv2.BORDER_CONSTANT,
                   borderValue=float(-big))
    # where no such disc reaches (a view narrower than it), the lowest ground within a disc
    g = np.where(g < -0.5 * big, e, g)
    g = np.where(inside, g, np.nan).ravel()
    at_idx = idx if at is None else np.flatnonzero(at & np.isfinite(xy).all(axis=1))
    ij = np.floor((xy[at_idx] - lo) / cell).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    out[at_idx[ok]] = g[ij[ok, 1] * nx + ij[ok, 0]]
    return out


def _edt_indices(mask: np.ndarray):
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(mask, return_indices=True)


def fill_holes(m: np.ndarray) -> np.ndarray:
    """A binary mask with its holes filled: what its background cannot reach from the
    border (4-connected)."""
    inv = (~m).astype(np.uint8)
    pad = np.pad(inv, 1, constant_values=1)
    n, lab = cv2.connectedComponents(pad, connectivity=4)
    outside = lab == lab[0, 0]
    return m | ~outside[1:-1, 1:-1]


def group_medians(vs: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Medians of consecutive groups (sorted by group, then by value within each)."""
    grp = np.repeat(np.arange(len(starts)), counts)
    o = np.lexsort((vs, grp))
    v = vs[o]
    lo = starts + (counts - 1) // 2
    hi = starts + counts // 2
    return 0.5 * (v[lo] + v[hi])


def _components(mask: np.ndarray, min_px: int):
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_px]
    return lab, keep


def _shape(q: np.ndarray, area: float) -> tuple[float, float]:
    """(length along the principal axis, elongation) of in-plane points of a region."""
    if len(q) < 3:
        return 0.0, 1.0
    mu = q.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((q - mu).T))
    t = (q - mu) @ vecs[:, 1]
    lo, hi = np.percentile(t, [1, 99])
    length = float(max(hi - lo, 1.0))
    return length, length / max(area / length, 1e-6)


def _grid_images(grid: ImageGrid, values: dict) -> dict:
    out = {}
    for k, v in values.items():
        img = np.full(grid.shape, np.nan if v.dtype.kind == "f" else 0, v.dtype)
        img[grid.ys, grid.xs] = v
        out[k] = img
    return out


def _smooth_img(img: np.ndarray, k: int = 5) -> np.ndarray:
    ok = np.isfinite(img)
    num = cv2.boxFilter(np.where(ok, img, 0).astype(np.float32), -1, (k, k), normalize=False,
                        borderType=cv2.BORDER_REFLECT_101)
    den = cv2.boxFilter(ok.astype(np.float32), -1, (k, k), normalize=False,
                        borderType=cv2.BORDER_REFLECT_101)
    out = np.where(den >= 0.3 * k * k, num / np.maximum(den, 1e-6), np.nan)
    return out.astype(np.float32)


def _protrusions(height: np.ndarray, thr: np.ndarray, grid: ImageGrid, xy_img: np.ndarray,
                 fp_img: np.ndarray, cfg) -> tuple[np.ndarray, list]:
    """Rock candidates: connected regions higher than ``rock_grow`` x ``thr`` above the
    model that hold ``rock_min_px`` pixels higher than ``thr`` (hysteresis: a rock's lower
    margin joins its top; smoothed heights, small gaps closed), rock-sized and compact.
    Returns (label image, [dicts])."""
    fin = np.isfinite(height)
    seed = fin & (height > thr)
    b = 4  # matching is least sure at the image border: no rock seeds there
    seed[:b] = seed[-b:] = False
    seed[:, :b] = seed[:, -b:] = False
    above = fin & (height > cfg.rock_grow * thr)
    above = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_CLOSE,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    above = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN,
                             np.ones((3, 3), np.uint8)) > 0
    lab, keep = _components(above, cfg.rock_min_px)
    n_seed = np.bincount(lab[seed & above], minlength=int(lab.max()) + 1)
    keep = [i for i in keep if n_seed[i] >= cfg.rock_min_px]
    labels = np.zeros(grid.shape, np.int32)
    out = []
    for i in keep:
        comp = lab == i
        sel = comp & np.isfinite(fp_img)
        if sel.sum() < 6:
            continue
        area = float(np.nanmedian(fp_img[sel]) * comp.sum())
        q = xy_img[sel]
        q = q[np.isfinite(q).all(axis=1)]
        length, elong = _shape(q, area)
        if area < cfg.rock_min_area_mm2:
            continue
        out.append(dict(comp=comp, area=area, length=length, elong=elong,
                        rock=(length <= cfg.rock_max_extent_mm
                              and elong <= cfg.rock_max_elongation)))
    for j, c in enumerate(out, start=1):
        labels[c["comp"]] = j
    return labels, out


def _outline(comp: np.ndarray) -> list:
    cs, _ = cv2.findContours(comp.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [cv2.approxPolyDP(c, 1.0, True).reshape(-1, 2).astype(np.float64)
            for c in cs if len(c) >= 3]


def rock_labels(xy, height, sig, tau, cand, grid: ImageGrid, cfg) -> np.ndarray:
    """Protrusions ``height`` above a reference (grid label image, 1.. by area): higher than
    ``rock_k_sigma`` x the local scale and ``rock_min_height_mm``, compact, rock-sized."""
    scale = np.sqrt(sig**2 + tau**2)
    imgs = _grid_images(grid, {"h": np.where(cand, height, np.nan), "s": scale,
                               "fp": grid.footprint_mm2, "x": xy[:, 0], "y": xy[:, 1]})
    hs = _smooth_img(imgs["h"])
    # the level and the scale the smoothed heights really have around each pixel: the mean
    # and the standard deviation of the ground pixels (within ``rock_local_k`` x their
    # scale: a rock's own lower margin would lift the level beside it) in a window
    # of ``local_mm`` (the matcher's sigma misses what the coarse far field and the image
    # border add; a reference below the ground's convex parts lifts its level)
    s0 = np.nan_to_num(imgs["s"], nan=0.0)
    gnd = np.isfinite(hs) & (np.abs(hs) <= cfg.rock_local_k * s0)
    px = math.sqrt(float(np.nanmedian(grid.footprint_mm2)))
    k = max(5, int(round(cfg.local_mm / max(px, 1e-6))) | 1)
    k = min(k, 2 * max(grid.shape) + 1)

    def box(a):
        return cv2.boxFilter(a.astype(np.float32), -1, (k, k), normalize=False,
                             borderType=cv2.BORDER_REFLECT_101)

    h0 = np.where(gnd, hs, 0.0)
    den = box(gnd)
    ok = den >= 10
    mean = np.where(ok, box(h0) / np.maximum(den, 1.0), 0.0)
    sd = np.sqrt(np.maximum(np.where(ok, box(h0 * h0) / np.maximum(den, 1.0), 0.0)
                            - mean**2, 0.0))
    s_img = np.fmax(np.nan_to_num(imgs["s"], nan=np.inf), np.where(ok, sd, 0.0))
    hs = hs - mean
    thr = np.maximum(cfg.rock_k_sigma * s_img, cfg.rock_min_height_mm)
    xy_img = np.dstack([imgs["x"], imgs["y"]])
    _, cands = _protrusions(hs, thr, grid, xy_img, imgs["fp"], cfg)
    found = sorted((c for c in cands if c["rock"]), key=lambda c: -c["area"])
    labels = np.zeros(grid.shape, np.int32)
    for j, c in enumerate(found, start=1):
        labels[c["comp"]] = j
    return labels


def rock_records(P, xy, depth, cand, grid: ImageGrid, labels: np.ndarray) -> tuple:
    """The :class:`Rock` records of a label image, heights above the final model."""
    imgs = _grid_images(grid, {"fp": grid.footprint_mm2, "x": xy[:, 0], "y": xy[:, 1]})
    xy_img = np.dstack([imgs["x"], imgs["y"]])
    lab_pts = labels[grid.ys, grid.xs]
    recs = []
    for j in range(1, int(labels.max()) + 1):
        comp = labels == j
        on = (lab_pts == j) & cand
        hh = -depth[on]
        sel = comp & np.isfinite(imgs["fp"])
        area = float(np.nanmedian(imgs["fp"][sel]) * comp.sum()) if sel.any() else 0.0
        q = xy_img[sel]
        length, _ = _shape(q[np.isfinite(q).all(axis=1)], area)
        outl_px = _outline(comp)
        outl_xy = []
        for poly in outl_px:
            xi = np.clip(np.round(poly[:, 0]).astype(int), 0, grid.shape[1] - 1)
            yi = np.clip(np.round(poly[:, 1]).astype(int), 0, grid.shape[0] - 1)
            pxy = xy_img[yi, xi]
            outl_xy.append(pxy[np.isfinite(pxy).all(axis=1)])
        on_p = P[on]
        recs.append(Rock(id=j, height_mm=float(np.percentile(hh, 98)) if hh.size else math.nan,
                         area_mm2=area, extent_mm=length,
                         centre_mm=on_p.mean(axis=0) if len(on_p) else np.full(3, np.nan),
                         outline_xy_mm=outl_xy, outline_px=outl_px, n_px=int(comp.sum())))
    return tuple(recs)


__all__ = ["ImageGrid", "Rock", "envelope", "fill_holes", "rock_labels", "rock_records"]
