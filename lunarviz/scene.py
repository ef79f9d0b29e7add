"""A synthetic patch of lunar ground with two wheel ruts: the height field and albedo that
``lunarviz demo`` renders.

Ground frame G (millimetres): x across the ruts (to the right as the rover cameras look),
y along them (away from the rover), z along the normal of the undisturbed ground plane, up.
The undisturbed ground is the plane z = 0 of G; the world (gravity) frame W is G tilted by a
few degrees (``Scene.R_world_ground``), so seen from the mast the ground is not level. Every
relief is along G's z, so the depth of a point below the ground plane is exactly ``-z``.

What is in the height field ``z = h(x, y)`` (a regular grid, meshed into triangles):

* sub-millimetre roughness (multi-octave noise, zero mean, ``roughness_rms_mm``);
* two parallel ruts (``rut_centres_x_mm``, ~0.8 m apart, ``rut_width_mm`` wide) with a flat
  floor (``floor_width_mm``), cosine walls, 1-2 mm berms beside them (higher beside deeper
  rut), and faint grouser ridges (zero-mean sine) on the floor;
* along each rut the depth steps through ``depths_mm`` in segments of equal length joined by
  short cosine transitions; the right rut runs through the same depths in reverse order, so
  every depth is seen both near and far;
* a few small craters (bowl + rim) and rocks, kept away from the ruts.

The albedo is a texture in G (``texel_mm`` texels, with a mip pyramid for the renderer), so
both cameras see the same texture attached to the surface: multi-octave noise from 400 mm
patches down to 1 mm grains, bright and dark specks, brighter rocks, bright crater rims and
ejecta, slightly darker compacted rut floors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InputError

# The list plus 9 mm so that both overlap bands (5.5-6 and 8-9.5 mm) are covered:
# 3 compacted, 5.8 compacted/relatively compacted (j), 7 relatively compacted, 9 natural/
# relatively compacted (i), 10 natural, 14 relatively loose, 18 loose.
DEFAULT_DEPTHS_MM = (3.0, 5.8, 7.0, 9.0, 10.0, 14.0, 18.0)
MIN_SEGMENT_MM = 250.0


@dataclass(frozen=True)
class SceneConfig:
    """Parameters of the synthetic ground (lengths in mm, angles in degrees).

    Attributes:
        depths_mm: the rut depth of each segment, nearest first (left rut; the right rut
            runs through them in reverse order).
        rut_centres_x_mm: x of the two rut centre lines in G.
        rut_width_mm: full width of a rut at the ground level (floor + walls).
        floor_width_mm: width of its flat floor.
        rut_y_range_mm: (start, end) of the segmented stretch along y; segments share it
            equally (each must be >= 250 mm).
        transition_mm: length of the cosine transition between segments.
        berm_height_mm: berm height beside the shallowest / deepest segments.
        grouser_amplitude_mm, grouser_period_mm: zero-mean sine ridges on the rut floor.
        roughness_rms_mm: RMS of the sub-millimetre roughness.
        slope_x, slope_y: tilt of the ground plane in W (dz/dx, dz/dy).
        sun_elevation_deg, sun_azimuth_deg: the sun in W; azimuth from +y toward +x.
        ambient: fill light (earthshine, light scattered by the surrounding terrain) as a
            fraction of a surface facing the sun.
        grid_mm: spacing of the height-field mesh.
        texel_mm: albedo texel size.
        n_craters, n_rocks: counts of small craters and rocks.
    """

    depths_mm: tuple[float, ...] = DEFAULT_DEPTHS_MM
    rut_centres_x_mm: tuple[float, float] = (-400.0, 400.0)
    rut_width_mm: float = 150.0
    floor_width_mm: float = 110.0
    rut_y_range_mm: tuple[float, float] = (700.0, 3900.0)
    transition_mm: float = 60.0
    berm_height_mm: tuple[float, float] = (1.0, 2.0)
    grouser_amplitude_mm: float = 0.15
    grouser_period_mm: float = 45.0
    roughness_rms_mm: float = 0.3
    slope_x: float = -0.035
    slope_y: float = 0.03
    sun_elevation_deg: float = 25.0
    sun_azimuth_deg: float = 60.0
    ambient: float = 0.14
    grid_mm: float = 5.0
    texel_mm: float = 1.0
    n_craters: int = 10
    n_rocks: int = 60


@dataclass(frozen=True)
class Segment:
    """One rut segment of constant depth.

    Attributes:
        name: ``L1``..``Ln`` (left rut, nearest first) or ``R1``..``Rn``.
        rut: 0 (left) or 1 (right).
        index: position along the rut, 0 = nearest.
        depth_mm: the nominal floor depth below the ground plane.
        y_range_mm: (start, end) in G of the plateau (full depth, transitions excluded).
        x_centre_mm: rut centre line x in G.
    """

    name: str
    rut: int
    index: int
    depth_mm: float
    y_range_mm: tuple[float, float]
    x_centre_mm: float


@dataclass(frozen=True)
class Scene:
    """The ground: height grid, albedo pyramid, sun, segments.

    Attributes:
        config: the parameters used.
        x0, y0: G coordinates of height sample [0, 0]; ``grid_mm`` spacing.
        heights_mm: (ny, nx) float32 ``z`` of the surface at the grid nodes.
        grad: (ny, nx, 2) float32 dz/dx, dz/dy at the nodes (smooth shading normals).
        tex_x0, tex_y0: G coordinates of texel [0, 0] of the albedo.
        albedo: tuple of 2D float32 arrays, level k has texels of ``texel_mm * 2**k``.
        R_world_ground: (3, 3) rotation G -> W (the tilt of the ground).
        sun_ground: (3,) unit vector toward the sun, in G.
        segments: the rut segments, left rut first.
        craters: (m, 3) x, y, radius of the craters, mm.
        rocks: (k, 3) x, y, radius of the rocks, mm.
    """

    config: SceneConfig
    x0: float
    y0: float
    heights_mm: np.ndarray
    grad: np.ndarray
    tex_x0: float
    tex_y0: float
    albedo: tuple[np.ndarray, ...]
    R_world_ground: np.ndarray
    sun_ground: np.ndarray
    segments: tuple[Segment, ...]
    craters: np.ndarray
    rocks: np.ndarray
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def grid_mm(self) -> float:
        return self.config.grid_mm

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The height field as a triangle mesh: vertices (n, 3) float32 in G, triangles
        (m, 3) uint32 (two per grid cell)."""
        ny, nx = self.heights_mm.shape
        g = self.grid_mm
        xs = (self.x0 + g * np.arange(nx)).astype(np.float32)
        ys = (self.y0 + g * np.arange(ny)).astype(np.float32)
        X, Y = np.meshgrid(xs, ys)
        V = np.stack([X, Y, self.heights_mm], axis=-1).reshape(-1, 3)
        idx = np.arange(nx * ny, dtype=np.uint32).reshape(ny, nx)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
        return V, F

    def rut_coordinates(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the nearest rut centre line (mm) and which rut (0/1) for G points."""
        x = np.asarray(x, dtype=np.float64)
        c = np.asarray(self.config.rut_centres_x_mm, dtype=np.float64)
        d0, d1 = np.abs(x - c[0]), np.abs(x - c[1])
        return np.minimum(d0, d1), (d1 < d0).astype(np.int8)

    def rut_footprint(self, x, y) -> np.ndarray:
        """True where the G point (x, y) lies inside a rut (floor and walls, berms excluded)."""
        s, _ = self.rut_coordinates(x, y)
        return s < 0.5 * self.config.rut_width_mm

    def segment_index(self, x, y, floor_margin_mm: float = 0.0) -> np.ndarray:
        """Index into ``segments`` of the plateau floor the G point lies on, -1 elsewhere.

        ``floor_margin_mm`` shrinks the floor and the plateau by that much on every side.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        s, rut = self.rut_coordinates(x, y)
        out = np.full(x.shape, -1, np.int32)
        on_floor = s < 0.5 * self.config.floor_width_mm - floor_margin_mm
        for k, seg in enumerate(self.segments):
            y0, y1 = seg.y_range_mm
            sel = on_floor & (rut == seg.rut) & (y >= y0 + floor_margin_mm) & (
                y <= y1 - floor_margin_mm
            )
            out[sel] = k
        return out

    def albedo_at(self, x, y, level: float | np.ndarray = 0.0) -> np.ndarray:
        """Albedo at G points, trilinear in the mip pyramid (``level`` 0 = finest)."""
        x = np.asarray(x, dtype=np.float32)
        shape = x.shape
        x = x.ravel()
        y = np.asarray(y, dtype=np.float32).ravel()
        nlev = len(self.albedo)
        lev = np.clip(np.broadcast_to(np.asarray(level, np.float32), shape).ravel(),
                      0.0, nlev - 1.0)
        lo = np.minimum(np.floor(lev).astype(np.int32), nlev - 2) if nlev > 1 else \
            np.zeros(len(x), np.int32)
        frac = (lev - lo).astype(np.float32)
        out = np.zeros(len(x), np.float32)
        t = self.config.texel_mm
        for k in range(nlev):
            for idx, wk in ((np.flatnonzero(lo == k), lambda i: 1.0 - frac[i]),
                            (np.flatnonzero(lo == k - 1), lambda i: frac[i])):
                if len(idx) == 0:
                    continue
                scale = np.float32(t * 2.0**k)
                mx = (x[idx] - np.float32(self.tex_x0)) / scale
                my = (y[idx] - np.float32(self.tex_y0)) / scale
                out[idx] += wk(idx) * _remap(self.albedo[k], mx, my, cv2.BORDER_REFLECT)
        return out.reshape(shape)

    def normals_at(self, x, y) -> np.ndarray:
        """(..., 3) unit shading normals at G points, from the bilinearly interpolated height
        gradient (smooth across triangles)."""
        x = np.asarray(x, dtype=np.float32)
        y = np.asarray(y, dtype=np.float32)
        shape = x.shape
        mx = ((x - self.x0) / self.grid_mm).reshape(1, -1)
        my = ((y - self.y0) / self.grid_mm).reshape(1, -1)
        g = _remap(self.grad, mx, my, cv2.BORDER_REPLICATE).reshape(-1, 2)
        n = np.empty((len(g), 3), np.float32)
        inv = 1.0 / np.sqrt(1.0 + np.einsum("ij,ij->i", g, g))
        n[:, 0] = -g[:, 0] * inv
        n[:, 1] = -g[:, 1] * inv
        n[:, 2] = inv
        return n.reshape(*shape, 3)


def _remap(src: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int) -> np.ndarray:
    """Bilinear lookup of ``src`` at float pixel coordinates (any count): cv2.remap, with the
    points folded into rows of 4096 (remap wants both map sides < 32767)."""
    n = mx.size
    cols = 4096
    rows = max(1, -(-n // cols))
    pad = rows * cols - n
    fx = np.pad(mx.reshape(-1).astype(np.float32), (0, pad)).reshape(rows, cols)
    fy = np.pad(my.reshape(-1).astype(np.float32), (0, pad)).reshape(rows, cols)
    out = cv2.remap(src, fx, fy, cv2.INTER_LINEAR, borderMode=border)
    ch = out.shape[2:] if out.ndim == 3 else ()
    return out.reshape(rows * cols, *ch)[:n]


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _octave(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """Unit-variance smooth noise of ``shape`` with features ~``cell`` samples across: a
    random grid upsampled with bicubic interpolation (value noise)."""
    h, w = shape
    if cell <= 1.0:
        return rng.standard_normal(shape, dtype=np.float32)
    gh, gw = int(math.ceil(h / cell)) + 4, int(math.ceil(w / cell)) + 4
    g = rng.standard_normal((gh, gw), dtype=np.float32)
    big = cv2.resize(g, (int(round(gw * cell)), int(round(gh * cell))),
                     interpolation=cv2.INTER_CUBIC)
    o = int(round(2 * cell))
    out = big[o:o + h, o:o + w]
    out = out - out.mean()
    return out / max(float(out.std()), 1e-6)


def _tilt_rotation(slope_x: float, slope_y: float) -> np.ndarray:
    """Rotation G -> W taking G's z axis to the plane normal (-sx, -sy, 1)/|.| in W."""
    n = np.array([-slope_x, -slope_y, 1.0])
    n /= np.linalg.norm(n)
    axis = np.cross([0.0, 0.0, 1.0], n)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    angle = math.atan2(s, n[2])
    R, _ = cv2.Rodrigues(axis / s * angle)
    return R


def layout_segments(config: SceneConfig) -> tuple[Segment, ...]:
    """The rut segments of ``config``: equal lengths over ``rut_y_range_mm``."""
    depths = [float(d) for d in config.depths_mm]
    if not depths:
        raise InputError("--depths: empty list, expected e.g. 3,5.8,7,9,10,14,18")
    for d in depths:
        if not math.isfinite(d) or d <= 0 or d > 40:
            raise InputError(f"--depths: {d} mm is not a rut depth in (0, 40] mm")
    y0, y1 = config.rut_y_range_mm
    L = (y1 - y0) / len(depths)
    if L < MIN_SEGMENT_MM:
        raise InputError(
            f"--depths: {len(depths)} segments leave {L:.0f} mm each over the "
            f"{y1 - y0:.0f} mm of visible rut; at most {int((y1 - y0) // MIN_SEGMENT_MM)} "
            f"segments of >= {MIN_SEGMENT_MM:.0f} mm fit"
        )
    half_t = 0.5 * config.transition_mm
    out = []
    for rut, order in ((0, depths), (1, depths[::-1])):
        for i, d in enumerate(order):
            a = y0 + i * L + (half_t if i > 0 else 0.0)
            b = y0 + (i + 1) * L - (half_t if i < len(order) - 1 else 0.0)
            out.append(Segment(
                name=f"{'LR'[rut]}{i + 1}", rut=rut, index=i, depth_mm=d,
                y_range_mm=(a, b), x_centre_mm=float(config.rut_centres_x_mm[rut]),
            ))
    return tuple(out)


def _depth_along(config: SceneConfig, order: list[float], y: np.ndarray) -> np.ndarray:
    """Rut floor depth along y: steps with cosine transitions centred on the boundaries."""
    y0, y1 = config.rut_y_range_mm
    L = (y1 - y0) / len(order)
    d = np.full(y.shape, order[0], dtype=np.float64)
    T = config.transition_mm
    for i in range(1, len(order)):
        b = y0 + i * L
        t = np.clip((y - (b - 0.5 * T)) / T, 0.0, 1.0)
        d += (order[i] - order[i - 1]) * (0.5 - 0.5 * np.cos(np.pi * t))
    return d


def _rut_weight(config: SceneConfig, x: np.ndarray) -> np.ndarray:
    """1 on the rut floors, cosine down to 0 at the rut edges, 0 outside."""
    a = 0.5 * config.floor_width_mm
    b = 0.5 * config.rut_width_mm
    out = np.zeros(np.shape(x))
    for c in config.rut_centres_x_mm:
        s = np.abs(x - c)
        out = np.maximum(out, np.where(s <= a, 1.0, np.where(
            s >= b, 0.0, 0.5 + 0.5 * np.cos(np.pi * np.clip((s - a) / (b - a), 0, 1)))))
    return out


def _rut_relief(config: SceneConfig, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Relief (mm, along G's z) of both ruts and their berms at G points (broadcasting)."""
    a = 0.5 * config.floor_width_mm
    b = 0.5 * config.rut_width_mm
    depths = list(config.depths_mm)
    lo_d, hi_d = min(depths), max(depths)
    bh0, bh1 = config.berm_height_mm
    out = np.zeros(np.broadcast(x, y).shape, dtype=np.float64)
    grouser = config.grouser_amplitude_mm * np.sin(2 * np.pi * y / config.grouser_period_mm)
    for rut, order in ((0, depths), (1, depths[::-1])):
        s = np.abs(x - config.rut_centres_x_mm[rut])
        w = np.where(s <= a, 1.0, np.where(s >= b, 0.0,
                     0.5 + 0.5 * np.cos(np.pi * np.clip((s - a) / (b - a), 0, 1))))
        d = _depth_along(config, order, y)
        frac = 0.0 if hi_d == lo_d else (d - lo_d) / (hi_d - lo_d)
        berm = bh0 + (bh1 - bh0) * np.clip(frac, 0, 1)
        out += -d * w + grouser * w + berm * np.exp(-(((s - (b + 10.0)) / 9.0) ** 2))
    return out


def build_scene(
    config: SceneConfig,
    bounds_xy_mm: tuple[float, float, float, float],
    rng: np.random.Generator | int | None = 0,
    margin_mm: float = 300.0,
) -> Scene:
    """Build the ground over ``bounds_xy_mm`` = (x_min, x_max, y_min, y_max) in G.

    The albedo covers the bounds (plus 50 mm); the mesh extends ``margin_mm`` further so
    that shadows cast from just outside the view are right.
    """
    rng = _rng(rng)
    segments = layout_segments(config)
    xmin, xmax, ymin, ymax = bounds_xy_mm
    g = config.grid_mm
    x0, y0 = xmin - margin_mm, ymin - margin_mm
    nx = int(math.ceil((xmax - xmin + 2 * margin_mm) / g)) + 1
    ny = int(math.ceil((ymax - ymin + 2 * margin_mm) / g)) + 1
    xs = x0 + g * np.arange(nx)
    ys = y0 + g * np.arange(ny)

    # Roughness: zero mean, features of ~200, ~50, ~15 and ~5 mm. The wheel smooths the rut
    # floor: there the long wavelengths are gone and the rest is halved, so a segment's floor
    # stays within a few hundredths of a millimetre of its nominal depth on average.
    lo = 0.25 * _octave(rng, (ny, nx), 200.0 / g) + 0.6 * _octave(rng, (ny, nx), 50.0 / g)
    hi = 0.5 * _octave(rng, (ny, nx), 15.0 / g) + 0.35 * _octave(rng, (ny, nx), 1.0)
    k = config.roughness_rms_mm / float(np.sqrt(lo.var() + hi.var()))
    w_rut = _rut_weight(config, xs[None, :])
    H = k * (lo * (1.0 - w_rut) + hi * (1.0 - 0.5 * w_rut)).astype(np.float64)
    H -= H.mean()
    H += _rut_relief(config, xs[None, :], ys[:, None])

    # Craters and rocks, away from the ruts.
    keep_out = 0.5 * config.rut_width_mm + 60.0
    def place(n, rmin, rmax):
        out = []
        tries = 0
        while len(out) < n and tries < 100 * (n + 1):
            tries += 1
            rad = float(np.exp(rng.uniform(math.log(rmin), math.log(rmax))))
            cx = float(rng.uniform(xmin, xmax))
            cy = float(rng.uniform(ymin, ymax))
            s = min(abs(cx - c) for c in config.rut_centres_x_mm)
            if s < keep_out + 2.0 * rad:
                continue
            out.append((cx, cy, rad))
        return np.array(out, dtype=np.float64).reshape(-1, 3)

    craters = place(config.n_craters, 25.0, 130.0)
    rocks = place(config.n_rocks, 6.0, 35.0)
    for cx, cy, rad in craters:
        i0, i1 = np.searchsorted(ys, [cy - 2.5 * rad, cy + 2.5 * rad])
        j0, j1 = np.searchsorted(xs, [cx - 2.5 * rad, cx + 2.5 * rad])
        rr = np.hypot(xs[None, j0:j1] - cx, ys[i0:i1, None] - cy) / rad
        depth = 0.2 * rad
        bowl = np.where(rr < 1.0, -depth * (1.0 - rr**2), 0.0)
        rim = 0.25 * depth * np.exp(-(((rr - 1.0) / 0.3) ** 2))
        H[i0:i1, j0:j1] += bowl + rim
    for cx, cy, rad in rocks:
        i0, i1 = np.searchsorted(ys, [cy - rad, cy + rad])
        j0, j1 = np.searchsorted(xs, [cx - rad, cx + rad])
        rr = np.hypot(xs[None, j0:j1] - cx, ys[i0:i1, None] - cy) / rad
        h = 0.6 * rad * np.sqrt(np.clip(1.0 - rr**2, 0.0, None))
        H[i0:i1, j0:j1] = np.maximum(H[i0:i1, j0:j1], h)
    heights = H.astype(np.float32)
    gy, gx = np.gradient(H, g)
    grad = np.stack([gx, gy], axis=-1).astype(np.float32)

    albedo, tx0, ty0 = _albedo(config, (xmin - 50, xmax + 50, ymin - 50, ymax + 50),
                               craters, rocks, rng)

    R_wg = _tilt_rotation(config.slope_x, config.slope_y)
    el, az = math.radians(config.sun_elevation_deg), math.radians(config.sun_azimuth_deg)
    sun_w = np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
    sun_g = R_wg.T @ sun_w
    return Scene(
        config=config, x0=float(x0), y0=float(y0), heights_mm=heights, grad=grad,
        tex_x0=tx0, tex_y0=ty0, albedo=albedo, R_world_ground=R_wg,
        sun_ground=sun_g / np.linalg.norm(sun_g), segments=segments,
        craters=craters, rocks=rocks,
    )


def _albedo(config: SceneConfig, bounds, craters, rocks, rng) -> tuple[tuple, float, float]:
    """The albedo texture (mean ~1) and its mip pyramid; returns (levels, x0, y0)."""
    t = config.texel_mm
    xmin, xmax, ymin, ymax = bounds
    w = int(math.ceil((xmax - xmin) / t)) + 1
    h = int(math.ceil((ymax - ymin) / t)) + 1
    shape = (h, w)
    A = np.ones(shape, np.float32)
    for cell_mm, amp in ((400, 0.08), (120, 0.07), (40, 0.08), (12, 0.13), (4, 0.13),
                         (2, 0.11), (1, 0.06)):
        A += np.float32(amp) * _octave(rng, shape, cell_mm / t)
    # Bright and dark specks (small fragments, glass beads).
    speck = _octave(rng, shape, 2.5 / t)
    A += np.where(speck > 2.3, np.float32(0.45), np.float32(0.0))
    A -= np.where(speck < -2.5, np.float32(0.35), np.float32(0.0))
    del speck
    xs = xmin + t * np.arange(w)
    ys = ymin + t * np.arange(h)
    # Compacted rut floors are a little darker (as rover tracks look on the Moon).
    a, b = 0.5 * config.floor_width_mm, 0.5 * config.rut_width_mm + 5.0
    for c in config.rut_centres_x_mm:
        s = np.abs(xs - c)
        wgt = np.where(s <= a, 1.0, np.where(s >= b, 0.0,
                       0.5 + 0.5 * np.cos(np.pi * np.clip((s - a) / (b - a), 0, 1))))
        A *= (1.0 - 0.12 * wgt).astype(np.float32)[None, :]
    for cx, cy, rad in craters:
        R2 = 3.0 * rad
        i0, i1 = np.searchsorted(ys, [cy - R2, cy + R2])
        j0, j1 = np.searchsorted(xs, [cx - R2, cx + R2])
        rr = np.hypot(xs[None, j0:j1] - cx, ys[i0:i1, None] - cy) / rad
        f = np.where(rr < 0.9, -0.08, 0.0) + 0.25 * np.exp(-(((rr - 1.0) / 0.25) ** 2))
        f += np.where(rr >= 1.0, 0.12 * np.exp(-(rr - 1.0) / 0.6), 0.0)
        A[i0:i1, j0:j1] += f.astype(np.float32)
    for cx, cy, rad in rocks:
        i0, i1 = np.searchsorted(ys, [cy - rad, cy + rad])
        j0, j1 = np.searchsorted(xs, [cx - rad, cx + rad])
        rr = np.hypot(xs[None, j0:j1] - cx, ys[i0:i1, None] - cy) / rad
        A[i0:i1, j0:j1] += np.where(rr < 1.0, 0.3, 0.0).astype(np.float32)
    np.clip(A, 0.25, 2.2, out=A)
    levels = [A]
    while len(levels) < 7 and min(levels[-1].shape) > 64:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels), float(xmin), float(ymin)
