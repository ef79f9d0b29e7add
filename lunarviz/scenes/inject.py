"""Carve a known rut pair into a real stereo pair of rover products (exact truth, real texture).

The left product is kept as it is. The reconstructed surface of the pair (the points of a
``lunarviz reconstruct`` run, left-camera frame, and their ground plane) is smoothed into a
height field above that plane; a rut pair (two parallel tracks, a flat floor of depth ``h``
and cosine walls, as :mod:`lunarviz.scenes.tracks` carves them) lowers it along the plane's
normal. For each left pixel, its ray (the left product's own camera model) hits the real
surface at ``P0`` and the carved one at ``P1``; the right model projects both (``q0``,
``q1``), and the right image's content at ``q0`` moves to ``q1``: a displacement field on the
right grid, inverted by fixed-point iterations and applied with ``cv2.remap`` to the stored
16-bit samples (each Bayer phase plane of a raw mosaic on its own, at half resolution, so the
mosaic keeps its pattern). The right product is written back with its label unchanged (the
same layout, only the image bytes differ).

Truth: per original left pixel, the carved depth below the real surface and the track id
(:class:`Carving`). :func:`score` compares a reconstruction's output with it, through
:func:`lunarviz.scenes.evaluate.mask_scores`.

Written by hand (no library does it): the ray march against a height field (first crossing,
then bisection) and the displacement field's scatter, fill and inversion; the rest is
OpenCV/SciPy (``remap``, ``griddata``, ``gaussian_filter``). Occlusion inside the rut as the
right camera would see it is not modelled beyond the first hit of the LEFT ray: where the
right camera's ray meets a rut wall first, the warp folds instead of hiding texture.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from .. import atomic
from ..errors import GeometryError, InputError
from ..ground.plane import plane_basis
from ..ground.rocks import group_medians

#: the Bayer phase planes' (row, column) offsets in a 2x2 cell
PHASES = ((0, 0), (0, 1), (1, 0), (1, 1))


@dataclass(frozen=True)
class RutPair:
    """Two parallel tracks in the ground frame (mm).

    Attributes:
        depth_mm: the floor's depth below the real surface (``h``).
        wheel_width_mm: the rut's width at the surface (wall tops).
        track_width_mm: centre-to-centre distance of the two tracks.
        wall_mm: horizontal width of each cosine wall (the floor is ``wheel_width - 2 wall``).
        centre_mm: (g1, g2) of the pair's centre in the ground frame.
        heading_deg: the tracks' direction, degrees from the ground frame's g2 axis toward g1
            (0: along g2, the image's up-down on a forward view).
        length_mm: the tracks' length (centred on ``centre_mm``; None: unbounded).
    """

    depth_mm: float
    wheel_width_mm: float = 120.0
    track_width_mm: float = 375.0
    wall_mm: float = 20.0
    centre_mm: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 0.0
    length_mm: float | None = None

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(along, lateral) unit vectors in (g1, g2)."""
        a = math.radians(self.heading_deg)
        along = np.array([math.sin(a), math.cos(a)])
        return along, np.array([along[1], -along[0]])

    def depth_at(self, g1, g2) -> tuple[np.ndarray, np.ndarray]:
        """(depth mm >= 0, track id 0/1/2) at ground points (broadcasting)."""
        along, lat = self.axes()
        d1 = np.asarray(g1, float) - self.centre_mm[0]
        d2 = np.asarray(g2, float) - self.centre_mm[1]
        s_al = d1 * along[0] + d2 * along[1]
        s_lat = d1 * lat[0] + d2 * lat[1]
        a = 0.5 * self.wheel_width_mm - self.wall_mm
        b = 0.5 * self.wheel_width_mm
        depth = np.zeros(np.broadcast(d1, d2).shape)
        ids = np.zeros(depth.shape, np.uint8)
        for k, off in enumerate((-0.5 * self.track_width_mm, 0.5 * self.track_width_mm), 1):
            s = np.abs(s_lat - off)
            w = np.where(s <= a, 1.0, np.where(s >= b, 0.0, 0.5 + 0.5 * np.cos(
                np.pi * np.clip((s - a) / max(b - a, 1e-9), 0, 1))))
            if self.length_mm is not None:
                w = w * (np.abs(s_al) <= 0.5 * self.length_mm)
            dk = self.depth_mm * w
            ids[(dk > 0) & (dk > depth)] = k
            depth = np.maximum(depth, dk)
        return depth, ids


@dataclass
class HeightField:
    """The real surface as heights above a plane, on a regular grid in the plane's frame.

    A point ``p`` (mm, the frame the plane is given in) has ground coordinates
    ``g = ((p - o) . e1, (p - o) . e2)`` and height ``(p - o) . n``; ``o`` is the plane's point
    nearest the origin.
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    n: np.ndarray
    g0: tuple[float, float]
    cell_mm: float
    z: np.ndarray  # (rows along g2, columns along g1)

    def save(self, path: str | Path) -> Path:
        """Write the field to an ``.npz`` (its frame, grid and heights)."""
        path = Path(path)
        np.savez_compressed(path, origin=self.origin, e1=self.e1, e2=self.e2, n=self.n,
                            g0=np.asarray(self.g0, float), cell_mm=float(self.cell_mm),
                            z=self.z.astype(np.float32))
        return path

    @classmethod
    def load(cls, path: str | Path) -> HeightField:
        """Read a field :meth:`save` wrote."""
        try:
            d = np.load(path)
            return cls(origin=d["origin"], e1=d["e1"], e2=d["e2"], n=d["n"],
                       g0=tuple(float(v) for v in d["g0"]), cell_mm=float(d["cell_mm"]),
                       z=d["z"].astype(np.float64))
        except (OSError, KeyError, ValueError) as e:
            raise InputError(f"{path}: not a height field ({e})") from None

    def ground(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(g1, g2, height) of (..., 3) points."""
        d = p - self.origin
        return d @ self.e1, d @ self.e2, d @ self.n

    def height(self, g1, g2) -> np.ndarray:
        """The surface's height (mm, bilinear; clamped to the border nodes beyond the grid)."""
        nr, nc = self.z.shape
        c = np.clip((np.asarray(g1, float) - self.g0[0]) / self.cell_mm, 0, nc - 1.000001)
        r = np.clip((np.asarray(g2, float) - self.g0[1]) / self.cell_mm, 0, nr - 1.000001)
        c0, r0 = c.astype(np.int64), r.astype(np.int64)
        fc, fr = c - c0, r - r0
        z = self.z
        return ((z[r0, c0] * (1 - fc) + z[r0, c0 + 1] * fc) * (1 - fr)
                + (z[r0 + 1, c0] * (1 - fc) + z[r0 + 1, c0 + 1] * fc) * fr)


def height_field(points_mm: np.ndarray, normal, offset_mm: float, cell_mm: float = 10.0,
                 smooth_mm: float = 30.0) -> HeightField:
    """A smooth height field through reconstructed points above their ground plane.

    Args:
        points_mm: (n, 3) points (the frame the plane is given in).
        normal, offset_mm: the plane ``normal . p + offset = 0``, normal up (out of the ground).
        cell_mm: the grid's cell.
        smooth_mm: Gaussian sigma of the smoothing (empty cells take the nearest cell first).
    """
    P = np.asarray(points_mm, float)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) < 100:
        raise GeometryError(f"height field: {len(P)} points (need >= 100)")
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    origin = -offset_mm * n
    e1, e2 = plane_basis(n)
    d = P - origin
    g1, g2, hz = d @ e1, d @ e2, d @ n
    lo1, lo2 = g1.min() - 2 * cell_mm, g2.min() - 2 * cell_mm
    nc = int(math.ceil((g1.max() - lo1) / cell_mm)) + 3
    nr = int(math.ceil((g2.max() - lo2) / cell_mm)) + 3
    ci = np.clip(((g1 - lo1) / cell_mm + 0.5).astype(int), 0, nc - 1)
    ri = np.clip(((g2 - lo2) / cell_mm + 0.5).astype(int), 0, nr - 1)
    flat = ri * nc + ci
    order = np.argsort(flat, kind="stable")
    cells, start, counts = np.unique(flat[order], return_index=True, return_counts=True)
    med = group_medians(hz[order], start, counts)
    Z = np.full((nr, nc), np.nan)
    Z.flat[cells] = med
    empty = ~np.isfinite(Z)
    if empty.any():
        idx = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        Z = Z[tuple(idx)]
    Z = ndimage.gaussian_filter(Z, smooth_mm / cell_mm, mode="nearest")
    return HeightField(origin=origin, e1=e1, e2=e2, n=n, g0=(lo1, lo2), cell_mm=cell_mm, z=Z)


def _march(C: np.ndarray, D: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray, f,
           step_mm: float = 0.5, n_bisect: int = 20) -> np.ndarray:
    """The first t in [t_lo, t_hi] where ``f(C + t D)`` (height above the surface) turns
    from > 0 to <= 0, per ray; NaN where it does not."""
    n_steps = int(math.ceil(float(np.max(t_hi - t_lo)) / step_mm)) + 1
    t_prev = t_lo.copy()
    f_prev = f(C + t_prev[:, None] * D)
    lo = np.full(len(C), np.nan)
    hi = np.full(len(C), np.nan)
    todo = np.ones(len(C), bool)
    for k in range(1, n_steps + 1):
        ii = np.flatnonzero(todo)
        if not len(ii):
            break
        t = np.minimum(t_lo[ii] + k * step_mm, t_hi[ii])
        fk = f(C[ii] + t[:, None] * D[ii])
        cross = (f_prev[ii] > 0) & (fk <= 0)
        lo[ii[cross]], hi[ii[cross]] = t_prev[ii[cross]], t[cross]
        todo[ii[cross | (t >= t_hi[ii])]] = False
        t_prev[ii], f_prev[ii] = t, fk
    jj = np.flatnonzero(np.isfinite(lo))
    a, b = lo[jj], hi[jj]
    for _ in range(n_bisect):
        m = 0.5 * (a + b)
        above = f(C[jj] + m[:, None] * D[jj]) > 0
        a = np.where(above, m, a)
        b = np.where(above, b, m)
    hit = np.full(len(C), np.nan)
    hit[jj] = 0.5 * (a + b)
    return hit


def surface_hit(C: np.ndarray, D: np.ndarray, hf: HeightField) -> np.ndarray:
    """The ray parameter t of each ray ``C + t D`` at its hit on the height field (the
    plane's hit, then fixed-point iterations along the normal: the field is smooth); NaN for
    rays that do not descend toward the plane."""
    nd = D @ hf.n
    good = np.isfinite(D).all(axis=1) & np.isfinite(C).all(axis=1) & (nd < -1e-6)
    t0 = np.full(len(C), np.nan)
    Cg, Dg, ng = C[good], D[good], nd[good]
    tt = -((Cg - hf.origin) @ hf.n) / ng
    for _ in range(30):
        g1, g2, hz = hf.ground(Cg + tt[:, None] * Dg)
        step = (hz - hf.height(g1, g2)) / ng
        tt = tt - step
        if not len(step) or np.nanmax(np.abs(step)) < 1e-4:
            break
    t0[good] = tt
    return t0


def left_rays(left_model, px: np.ndarray, to_models) -> tuple[np.ndarray, np.ndarray]:
    """The left model's rays of pixels ``px`` in the left-camera frame (mm): (C, D)."""
    R, t = (np.asarray(x, float) for x in to_models)
    C_m, D_m = left_model.rays(np.asarray(px, float))
    return (C_m * 1000.0 - t) @ R, D_m @ R


@dataclass
class Carving:
    """The carved right image and its truth, in original left pixels.

    Attributes:
        right_dn: the new right samples (the stored dtype).
        depth_mm: (H, W) float32 carved depth below the real surface at each left pixel's
            carved hit (0 outside the ruts; NaN: the ray misses the surface).
        track_ids: (H, W) uint8 track 1/2 (0: none).
        disparity_change_px: (H, W) float32 ``q1 - q0`` along the right image's x at the
            left pixels (signed; 0 outside).
        delta_right: (H_r, W_r, 2) the displacement field on the right grid (px).
        info: numbers (the height field's spread, rays, timings).
    """

    right_dn: np.ndarray
    depth_mm: np.ndarray
    track_ids: np.ndarray
    disparity_change_px: np.ndarray
    delta_right: np.ndarray
    info: dict = field(default_factory=dict)


def carve(left_model, right_model, left_size: tuple[int, int], right_dn: np.ndarray,
          hf: HeightField, rut: RutPair, to_models: tuple[np.ndarray, np.ndarray],
          cfa: bool, sample: int = 2, n_inverse: int = 4) -> Carving:
    """Carve ``rut`` into the surface ``hf`` and re-synthesise the right image.

    Args:
        left_model, right_model: the products' camera models (their frame, metres).
        left_size: (W, H) of the left image.
        right_dn: the right product's stored samples (H, W), kept as they are outside the rut.
        hf: the real surface (:func:`height_field`, in the left-camera frame, mm).
        rut: the rut pair, in ``hf``'s ground frame.
        to_models: (R, t) mapping a left-camera point (mm) into the models' frame (mm):
            ``R @ p + t`` (:func:`lunarviz.rover_frame.left_to_rover`).
        cfa: the right image is a raw Bayer mosaic (warp its four phase planes apart).
        sample: the displacement field is scattered from every ``sample``-th left pixel.
        n_inverse: fixed-point iterations of the field's inverse.
    """
    W, H = left_size
    R, t = (np.asarray(x, float) for x in to_models)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    px = np.column_stack([u.ravel(), v.ravel()])
    C, D = left_rays(left_model, px, to_models)
    t0 = surface_hit(C, D, hf)
    nd = D @ hf.n
    P0 = C + t0[:, None] * D
    g1, g2, _ = hf.ground(P0)
    d0, _ = rut.depth_at(g1, g2)
    # rays near the rut: march against the carved surface (first hit: the near wall may hide
    # part of the floor)
    near = np.isfinite(t0) & (d0 > 0)
    near = ndimage.binary_dilation(near.reshape(H, W), iterations=max(8, int(rut.depth_mm))
                                   ).ravel() & np.isfinite(t0)
    idx = np.flatnonzero(near)
    t1 = t0.copy()
    if len(idx):
        def above(Pq):
            a1, a2, hh = hf.ground(Pq)
            dd, _ = rut.depth_at(a1, a2)
            return hh - (hf.height(a1, a2) - dd)

        span = 3.0 * rut.depth_mm / np.maximum(-nd[idx], 0.05)
        # the carved surface lies below the real one, so its first hit is past t0; the walls
        # are smooth over wall_mm, so a step of a fraction of it finds the first crossing
        step = float(np.clip(min(rut.wall_mm, rut.depth_mm) / 4.0, 0.25, 2.0))
        hit = _march(C[idx], D[idx], t0[idx] - 1e-3, t0[idx] + span + 2.0 * step, above,
                     step_mm=step, n_bisect=14)
        t1[idx] = np.where(np.isfinite(hit), hit, t0[idx])
    P1 = C + t1[:, None] * D
    a1, a2, _ = hf.ground(P1)
    depth, ids = rut.depth_at(a1, a2)
    depth = np.where(np.isfinite(t1), depth, np.nan).reshape(H, W).astype(np.float32)
    ids = np.where(np.isfinite(t1), ids, 0).reshape(H, W).astype(np.uint8)

    # the displacement on the right grid: q0 -> q1, scattered from a sample of the left pixels
    def to_right(P):
        return right_model.project((P @ R.T + t) / 1000.0)

    Hr, Wr = right_dn.shape[:2]
    delta = np.zeros((Hr, Wr, 2), np.float32)
    dchange = np.zeros(H * W, np.float32)
    if len(idx):
        q0 = to_right(P0[idx])
        q1 = to_right(P1[idx])
        dq = q1 - q0
        dchange[idx] = dq[:, 0]
        fin = np.isfinite(q0).all(axis=1) & np.isfinite(dq).all(axis=1)
        if sample > 1:
            fin &= ((px[idx, 0] % sample) == 0) & ((px[idx, 1] % sample) == 0)
        delta = splat(q0[fin], dq[fin], (Hr, Wr), sigma_px=0.5 * sample)
    # inverse: the source q0 of each right pixel q solves q0 + delta(q0) = q
    qx, qy = np.meshgrid(np.arange(Wr, dtype=np.float32), np.arange(Hr, dtype=np.float32))
    sx, sy = qx.copy(), qy.copy()
    for _ in range(n_inverse):
        dx = cv2.remap(delta[..., 0], sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        dy = cv2.remap(delta[..., 1], sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        sx, sy = qx - dx, qy - dy
    out = warp_samples(right_dn, sx, sy, cfa)
    info = {"height_field_mm": [round(float(np.min(hf.z)), 2), round(float(np.max(hf.z)), 2)],
            "rays_marched": int(len(idx)), "rut_px": int((depth > 0).sum()),
            "max_shift_px": round(float(np.abs(delta).max()), 3)}
    return Carving(right_dn=out, depth_mm=depth, track_ids=ids,
                   disparity_change_px=dchange.reshape(H, W), delta_right=delta, info=info)


def splat(q: np.ndarray, val: np.ndarray, shape: tuple[int, int],
          sigma_px: float = 1.0) -> np.ndarray:
    """A field on a pixel grid from scattered samples: each sample spread bilinearly on its
    four pixels, then normalised convolution (a Gaussian of ``sigma_px`` over values and
    weights) fills the gaps between samples; 0 where no sample reaches.

    Args:
        q: (n, 2) sample positions (x, y), pixels.
        val: (n, k) values.
        shape: (H, W) of the grid.
        sigma_px: the Gaussian's sigma.

    Returns:
        (H, W, k) float32.
    """
    Hh, Ww = shape
    k = val.shape[1]
    x0 = np.floor(q[:, 0]).astype(np.int64)
    y0 = np.floor(q[:, 1]).astype(np.int64)
    fx, fy = q[:, 0] - x0, q[:, 1] - y0
    num = np.zeros((k, Hh * Ww))
    den = np.zeros(Hh * Ww)
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                      (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = x0 + dx, y0 + dy
        ok = (xi >= 0) & (xi < Ww) & (yi >= 0) & (yi < Hh)
        flat = yi[ok] * Ww + xi[ok]
        den += np.bincount(flat, w[ok], Hh * Ww)
        for j in range(k):
            num[j] += np.bincount(flat, w[ok] * val[ok, j], Hh * Ww)
    den_s = cv2.GaussianBlur(den.reshape(Hh, Ww).astype(np.float32), (0, 0), sigma_px)
    out = np.zeros((Hh, Ww, k), np.float32)
    has = den_s > 1e-3
    for j in range(k):
        nj = cv2.GaussianBlur(num[j].reshape(Hh, Ww).astype(np.float32), (0, 0), sigma_px)
        out[..., j][has] = nj[has] / den_s[has]
    return out


def warp_samples(dn: np.ndarray, sx: np.ndarray, sy: np.ndarray, cfa: bool) -> np.ndarray:
    """``dn`` resampled at full-resolution source positions (sx, sy) (bicubic), in its dtype.

    A raw Bayer mosaic is warped per phase plane: plane (i, j) holds pixels (2r + i, 2c + j),
    and its pixel (r, c) takes its own plane's value at ((sx - j) / 2, (sy - i) / 2) of the
    source position of (2c + j, 2r + i); integer positions (no displacement) return the
    samples exactly.
    """
    src = dn.astype(np.float32)
    info = np.iinfo(dn.dtype) if dn.dtype.kind in "ui" else None
    if not cfa:
        out = cv2.remap(src, sx, sy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    else:
        out = np.empty_like(src)
        for i, j in PHASES:
            plane = np.ascontiguousarray(src[i::2, j::2])
            mx = (sx[i::2, j::2] - j) / 2.0
            my = (sy[i::2, j::2] - i) / 2.0
            out[i::2, j::2] = cv2.remap(plane, mx.astype(np.float32), my.astype(np.float32),
                                        cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    if info is not None:  # bicubic overshoot kept within the samples' own range
        out = np.clip(np.rint(out), float(src.min()), float(src.max()))
    return out.astype(dn.dtype)


# ------------------------------------------------------------------------ the PDS3 product


def image_span(path: str | Path) -> tuple[int, int, str]:
    """(byte offset, byte count, numpy dtype) of a PDS3 attached-label product's IMAGE
    (``^IMAGE`` records of ``RECORD_BYTES``; 16-bit ``MSB``/``LSB`` integers), from its label
    (:func:`lunarviz.products.read_label`)."""
    from ..products import read_label

    path = Path(path)
    label = read_label(path)
    img, rb, rec = label.get("IMAGE"), label.get("RECORD_BYTES"), label.get("^IMAGE")
    if not isinstance(img, dict) or not isinstance(rb, int) or not isinstance(rec, int):
        raise InputError(f"{path}: not a PDS3 product with an attached label and an IMAGE "
                         "object (RECORD_BYTES, ^IMAGE as a record number)")
    bits, stype = img.get("SAMPLE_BITS"), str(img.get("SAMPLE_TYPE", ""))
    if bits != 16:
        raise InputError(f"{path}: SAMPLE_BITS {bits} (16-bit products only)")
    dtype = ">u2" if stype.startswith("MSB") else "<u2"
    if "INTEGER" in stype and "UNSIGNED" not in stype:
        dtype = dtype.replace("u", "i")
    return (rec - 1) * rb, int(img["LINES"]) * int(img["LINE_SAMPLES"]) * 2, dtype


def write_like(src: str | Path, dst: str | Path, dn: np.ndarray) -> Path:
    """Copy the PDS3 product ``src`` to ``dst`` with its image samples replaced by ``dn``
    (same shape; the label and every other byte unchanged)."""
    off, n, dtype = image_span(src)
    data = bytearray(Path(src).read_bytes())
    lim = np.iinfo(np.dtype(dtype))
    if dn.min() < lim.min or dn.max() > lim.max:
        raise InputError(f"{src}: samples {dn.min()}..{dn.max()} do not fit {dtype}")
    new = np.ascontiguousarray(dn).astype(dtype).tobytes()
    if len(new) != n:
        raise InputError(f"{src}: image of {n} bytes, replacement {len(new)}")
    data[off:off + n] = new
    return atomic.write_bytes(dst, bytes(data))


def session_toml(rut: RutPair, extra: dict | None = None) -> str:
    """A session.toml carrying the rover prior (``[reconstruct.rutfind]`` track_width_mm,
    wheel_width_mm) and any further ``[reconstruct.rutfind]`` keys in ``extra`` (a dict value
    is a sub-table: ``{"terrain": {"k_below": 2.5}}`` is ``[reconstruct.rutfind.terrain]``)."""
    keys = {"track_width_mm": float(rut.track_width_mm),
            "wheel_width_mm": float(rut.wheel_width_mm), **(extra or {})}

    def val(v):
        return f'"{v}"' if isinstance(v, str) else ("true" if v is True else "false"
                                                    if v is False else repr(v))

    flat = "".join(f"{k} = {val(v)}\n" for k, v in keys.items() if not isinstance(v, dict))
    subs = "".join(f"\n[reconstruct.rutfind.{k}]\n" + "".join(
        f"{kk} = {val(vv)}\n" for kk, vv in v.items())
        for k, v in keys.items() if isinstance(v, dict))
    return f"[reconstruct.rutfind]\n{flat}{subs}"


def make_session(folder: str | Path, left: str | Path, right: str | Path,
                 right_dn: np.ndarray, rut: RutPair, extra: dict | None = None) -> Path:
    """A session folder: the left product copied, the right written with ``right_dn``, and a
    session.toml with the rover prior."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(left, folder / Path(left).name)
    write_like(right, folder / Path(right).name, right_dn)
    atomic.write_text(folder / "session.toml", session_toml(rut, extra))
    return folder


# ------------------------------------------------------------------------------- scoring


def score(out, carving: Carving, max_range_mm: float = 8000.0) -> dict:
    """A reconstruction's output (:func:`lunarviz.output.read_output`) against the carving.

    Returns:
        dict: the tracks reported, per truth track (found, covered, reported depth vs h),
        phantoms (reported ruts of which less than a fifth lies on a truth track), mask
        IoU/precision/recall (:func:`lunarviz.scenes.evaluate.mask_scores`; the truth: depth
        > 0), point precision
        (in-rut points whose (u, v) lies in the truth mask), the floor points' depth error,
        the verdict and the dropped / below-noise records.
    """
    from .evaluate import mask_scores

    ids = carving.track_ids
    H, W = ids.shape
    ruts = (out.ruts or {}).get("ruts", [])
    pred = np.zeros((H, W), np.uint8)
    per_rut = []
    for r in ruts:
        m = np.zeros((H, W), np.uint8)
        for poly in r.get("outline_uv", []):
            cv2.fillPoly(m, [np.round(np.asarray(poly, float)).astype(np.int32)], 1)
        pred |= m
        per_rut.append((r, m.astype(bool)))
    depth = carving.depth_mm
    meta = [{"id": k, "kind": "track", "source": "carved", "name": f"track {k}"}
            for k in (1, 2)]
    s = mask_scores(pred.astype(bool), ids, np.isfinite(depth), meta)
    h = float(np.nanmax(depth)) if np.isfinite(depth).any() else 0.0
    phantoms = []
    tracks = []
    for f in s["features"]:
        tm = ids == f["id"]
        best = max(per_rut, key=lambda rm: (rm[1] & tm).sum(), default=None)
        row = {"id": f["id"], "true_px": f["in_range_px"], "covered": round(f["covered"], 3),
               "found": f["found"]}
        if best is not None and (best[1] & tm).any():
            row.update(rut_id=best[0]["id"], kind=best[0]["kind"],
                       depth_median_mm=best[0]["depth_mm"].get("median"),
                       depth_error_mm=round(best[0]["depth_mm"].get("median", math.nan) - h, 3))
        tracks.append(row)
    for r, m in per_rut:
        if (m & (ids > 0)).sum() < 0.2 * max(m.sum(), 1):
            phantoms.append({"id": r["id"], "kind": r["kind"], "px": int(m.sum())})
    c = out.cloud or {}
    res: dict = {"h_mm": h, "n_ruts": len(ruts), "tracks": tracks, "phantoms": phantoms,
                 "iou": s["iou"], "mask_precision": s["precision"], "mask_recall": s["recall"],
                 "found": sum(t["found"] for t in tracks)}
    if c:
        uu = np.clip(np.round(np.asarray(c["u"], float)).astype(int), 0, W - 1)
        vv = np.clip(np.round(np.asarray(c["v"], float)).astype(int), 0, H - 1)
        in_rut = np.isin(np.asarray(c["in_rut"]), (1, 2))
        truth_px = np.nan_to_num(depth[vv, uu]) > 0
        res["rut_points"] = int(in_rut.sum())
        res["point_precision"] = (float((in_rut & truth_px).mean() / in_rut.mean())
                                  if in_rut.any() else math.nan)
        floor = np.nan_to_num(depth[vv, uu]) >= h - 1e-6
        err = np.asarray(c["depth_mm"], float)[floor] - h
        err = err[np.isfinite(err)]
        res["floor_points"] = int(floor.sum())
        res["floor_points_in_rut"] = int((floor & in_rut).sum())
        if err.size:
            res["floor_depth_error_mm"] = {"median": round(float(np.median(err)), 3),
                                           "mad": round(float(np.median(np.abs(
                                               err - np.median(err)))), 3)}
    rep = out.report or {}
    res["verdict"] = rep.get("verdict")
    res["verdict_reasons"] = rep.get("verdict_reasons")
    noise = (rep.get("rut") or {}).get("noise") or {}
    res["min_detectable_depth_mm"] = noise.get("min_detectable_depth_mm")
    rj = out.ruts or {}
    res["dropped"] = [{k: d.get(k) for k in ("kind", "reason", "length_mm", "width_mm",
                                             "depth_mm", "depth_over_sigma")}
                      for d in rj.get("dropped", [])]
    res["below_noise"] = [{k: d.get(k) for k in ("kind", "reason", "depth_mm",
                                                 "depth_over_sigma")}
                          for d in rj.get("below_noise", [])]
    return res


# --------------------------------------------------------------------------- the whole way


def load_pair(left: str | Path, right: str | Path) -> dict:
    """The two products' models (as a session without a calibration file takes them,
    :func:`lunarviz.rover_frame.rig_from_products`), the left-camera -> models' frame map, and
    the right product's stored samples."""
    from ..products import read_product
    from ..rover_frame import left_to_rover, rig_from_products

    lp = read_product(left, "left")
    rp = read_product(right, "right")
    rig, why = rig_from_products(Path(left), Path(right), lp.size)
    if rig is None:
        raise InputError(f"{left}: no camera models in the labels ({why})")
    return {"left_model": rig.models[0], "right_model": rig.models[1],
            "to_models": left_to_rover(rig), "right_dn": rp.dn, "cfa": rp.mosaic,
            "size": lp.size}


def inject(baseline, left: str | Path, right: str | Path, rut: RutPair,
           folder: str | Path, extra: dict | None = None, pair: dict | None = None,
           cell_mm: float = 10.0, smooth_mm: float = 30.0,
           surface: HeightField | None = None) -> Carving:
    """Carve ``rut`` into the pair and write the session ``folder`` (left unchanged, right
    re-synthesised, session.toml with the rover prior).

    Args:
        baseline: the unmodified pair's output (:func:`lunarviz.output.read_output`): its
            cloud (left-camera frame) and ground plane give the real surface; or that
            surface itself (a :class:`HeightField`, e.g. :meth:`HeightField.load`).
        left, right: the products.
        rut: the rut pair, in the height field's ground frame (:func:`height_field`).
        folder: the new session folder.
        extra: further ``[reconstruct.rutfind]`` keys for session.toml.
        pair: :func:`load_pair`'s result (to reuse it across depths).
        cell_mm, smooth_mm: the height field's grid and smoothing.
        surface: the real surface, if already made (``baseline`` is then not read).
    """
    pair = pair or load_pair(left, right)
    hf = surface or (baseline if isinstance(baseline, HeightField)
                     else baseline_surface(baseline, cell_mm, smooth_mm))
    c = carve(pair["left_model"], pair["right_model"], pair["size"], pair["right_dn"], hf,
              rut, pair["to_models"], pair["cfa"])
    make_session(folder, left, right, c.right_dn, rut, extra)
    return c


def baseline_surface(baseline, cell_mm: float = 10.0, smooth_mm: float = 30.0,
                     context: bool = False, max_range_mm: float | None = None,
                     max_height_mm: float | None = None) -> HeightField:
    """:func:`height_field` of a reconstruction's cloud above its ground plane (ground.json:
    ``normal . p + offset = 0``, the normal toward the camera).

    Args:
        baseline: :func:`lunarviz.output.read_output`'s record (with ``surface=True`` for
            ``context``).
        cell_mm, smooth_mm: the field's grid and smoothing.
        context: add surface.ply's points (the coarse surface context over the whole view:
            a view whose fine cloud covers only part of the ground).
        max_range_mm: leave out points farther from the left camera ...
        max_height_mm: ... and farther above or below the ground plane (the rover's deck).
    """
    c = baseline.cloud
    if not c or baseline.ground is None:
        raise InputError(f"{baseline.folder}: no cloud.ply / ground.json to carve into")
    P = np.column_stack([c["x"], c["y"], c["z"]]).astype(float)
    if context:
        sf = baseline.surface or {}
        if not sf:
            raise InputError(f"{baseline.folder}: no surface.ply (read it with surface=True)")
        P = np.vstack([P, np.column_stack([sf["x"], sf["y"], sf["z"]]).astype(float)])
    if max_range_mm is not None:
        P = P[np.linalg.norm(P, axis=1) <= max_range_mm]
    if max_height_mm is not None:
        n = np.asarray(baseline.ground["normal"], float)
        P = P[np.abs(P @ n + baseline.ground["offset_mm"]) <= max_height_mm]
    return height_field(P, baseline.ground["normal"], baseline.ground["offset_mm"], cell_mm,
                        smooth_mm)
