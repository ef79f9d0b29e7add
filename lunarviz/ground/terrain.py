"""The undisturbed terrain: a reference plane and a smooth height field over it, fitted once.

A rut's depth is its depth below the undisturbed ground beside it. On a rendered plane that
ground is one plane; on real terrain (a slope, metre-scale undulation, a cambered road, sand
between rocks) it is not, and the residual about one plane is the terrain's relief, not the
matcher's noise. This module fits the ground model every stage uses:

* ``plane``: the reference plane (:func:`lunarviz.ground.plane.reference_plane`, then refitted
  through the ground the surface below found when it is off it);
* ``quadratic``: a robust quadratic height field over the plane (a cambered road, a bowl);
* ``surface``: a smooth height field over the plane on a regular grid of nodes, bilinear between
  them, regularised by its second differences (a thin-plate penalty on the grid) so that relief
  of wavelength ``smooth_mm`` is followed at half its amplitude, longer relief in full and
  shorter relief not at all (the smoothing spline's transfer 1 / (1 + (lambda/rho) k^4),
  ``lambda / rho = (smooth_mm / 2 pi)^4``);
* ``auto``: the plane when the ground's residual about it is within ``auto_noise_factor`` times
  the matcher's noise (or the surface does not lower it to ``auto_gain`` of it: rough, not
  curved ground), else the surface; the choice and why are reported.

The fit (:func:`fit_terrain`), on the coarse pass's points and their image grid:

1. the ground's first guess, :func:`lunarviz.ground.rocks.envelope` (a grey opening of the
   rasterised heights: protrusions narrower than ``open_mm`` go; for a wide wheel a closing
   first, ``close_mm``), the plane tilted to the ground near it until it stays put (a flat
   disc opens a slope with a bias at the edge);
2. the rocks: what stands above the envelope (:func:`lunarviz.ground.rocks.rock_labels`), so
   that the surface never climbs them even where they cover most of a close view (the matcher
   smooths a rock's edge into a flank);
3. the surface over the rest, annealed from the plane: iteratively reweighted least squares with
   Tukey's biweight on the residual over each point's scale ``sqrt(sigma_i^2 + tau^2)``,
   ``sigma_i`` the matcher's own depth sigma of the point (``Z^2 sigma_d / (f B)`` along the
   normal, :mod:`lunarviz.stereo.triangulate`), ``tau`` the ground's roughness at scales the
   model does not follow (from the points near the fit, coming down from the relief's scale by
   at most ``ANNEAL`` a round): points far below (ruts, holes) or above (rocks) do not pull it;
4. the rocks again with the ground's own roughness; a rock stands clear of the surface fitted
   without it, and steeply (a crest of rolling ground the opening cut does neither: it returns
   to the ground); the ``model`` is then chosen.

The noise is never taken from the relief: the residual of the ground about the model is reported
against the matcher's sigma, and the relief on its own (roughness, slope, undulation of the
surface about the plane).

:func:`refine_terrain` refits the same model with the fine dense pass's ground points beside the
ruts (the finder's model is the prior where they do not reach): one ground per run, the
finding's and the reported depths' alike.

Depth is taken along the reference plane's normal: below a surface sloping by ``a`` against the
plane this over-reads a depth by 1 / cos(a) - 1 (1.5 % at 10 deg).

Libraries: numpy, scipy.sparse (the penalised least squares). Written here (no library does it):
the robust penalised height field and its annealing, the model choice.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import GeometryError
from .gridfit import bilinear, design_matrix, solve_grid, thin_plate_penalty
from .plane import Plane, weighted_plane
from .plane import mad as _mad
from .rocks import ImageGrid, envelope, rock_records
from .rocks import rock_labels as find_rocks

GROUND_MODELS = ("plane", "quadratic", "surface", "auto")
TUKEY_C = 4.685  # Tukey's biweight constant for 95 % efficiency at the Gaussian
ANNEAL = 0.7  # the robust fits' scale comes down by at most this factor a round
PRIOR_W = 0.05  # refine_terrain's pull of a surface's nodes toward the finder's heights


@dataclass(frozen=True)
class TerrainConfig:
    """Parameters of the ground model (``[reconstruct.rutfind.terrain]`` in session.toml).

    Attributes:
        smooth_mm: the surface follows relief of this wavelength at half its amplitude (a few
            wheel widths: a rut is narrower and is bridged, a slope or an undulation is
            followed).
        cell_mm: grid spacing of the height field (0: ``smooth_mm / 4``); grown when the
            ground would need more than ``max_nodes`` nodes.
        max_nodes: most nodes of the height field.
        k_out: a point higher above the model than ``k_out`` x its scale does not pull it
            (Tukey's cut-off, in units of ``sqrt(sigma^2 + tau^2)``) ...
        k_below: ... nor one lower than ``k_below`` x its scale, once the scale has come
            down (lower than ``k_out``: asymmetric; but where the field cannot follow the
            ground, at the edge of a curved one, the ground below it then stops pulling and
            the field lifts off: symmetric by default, and the rut finder refits the surface
            without the ruts it found instead).
        rounds: most reweighting rounds of each fit (it stops once the scale has come
            down and the field stays put).
        auto_noise_factor: ``auto`` takes the plane when the ground's robust residual about
            it is at most this many times the matcher's noise (median sigma of the ground
            points) ...
        auto_gain: ... or when the surface does not lower that residual to this share of
            the plane's (the ground is rough, not curved: the plane is as good); else the
            surface.
        rock_k_sigma: a rock stands higher above the model than this many times the local
            scale ...
        rock_min_height_mm: ... and than this.
        rock_min_area_mm2: smallest rock listed (on the ground, mm^2).
        rock_max_extent_mm: a protrusion longer than this is no rock (the ground's own upper
            level, a wall, a bank); the envelope opens narrower ones away.
        rock_max_elongation: a protrusion more elongated than this (length / width) is no
            rock (a berm, a ridge).
        rock_min_px: a rock covers at least this many grid (coarse) pixels.
        rock_grow: hysteresis: a rock grows into the neighbouring pixels higher than this
            share of its threshold (its lower margin, the smeared edge).
        rock_min_slope: a rock's height is at least this share of its half extent (a rock
            stands steeply; a crest of rolling ground the envelope cut does not).
        local_mm: a rock's height is taken above the ground's mean level in a window of
            this size around it, and its threshold also holds ``rock_k_sigma`` x the
            ground's standard deviation there (the coarse far field and the image border
            are noisier than the matcher's sigma says) ...
        rock_local_k: ... from the pixels within this many scales of the reference (a
            rock's own lower margin would lift the level beside it).
        detail_mm: the rut finder refits a surface model once more at this smoothing with
            the ruts it found left out (sand ripples, relief a few wheel widths long: the
            ground beside a rut bridges it), and looks again (0: not) ...
        detail_rounds: ... at most this many times, while the finer ground shows ruts the
            coarser one hid.
        open_mm: the first guess of the ground (:func:`envelope`) opens protrusions
            narrower than this away (rocks; the ground between two ruts is wider) ...
        close_mm: ... after closing valleys narrower than this (0: not): wide ruts, a third
            of the ground, with a strip between them narrower than ``open_mm``. The first
            surface fit then starts about it, leaves out what lies more than ``k_below``
            scales below it (the ruts it bridged, as the rocks) and takes the roughness
            from the points above the field only (:func:`fit_height_field`).
        wheel_width_mm, wheel_from: the wheel the scales were set for, and where its width
            came from (:func:`lunarviz.config.wheel_prior`; reported, never read).
    """

    smooth_mm: float = 450.0
    cell_mm: float = 0.0
    max_nodes: int = 4096
    k_out: float = 4.685
    k_below: float = 4.685
    rounds: int = 20
    auto_noise_factor: float = 2.0
    auto_gain: float = 0.8
    rock_k_sigma: float = 4.0
    rock_min_height_mm: float = 8.0
    rock_min_area_mm2: float = 300.0
    rock_max_extent_mm: float = 600.0
    rock_max_elongation: float = 4.0
    rock_min_px: int = 12
    rock_grow: float = 0.5
    rock_min_slope: float = 0.1
    local_mm: float = 150.0
    rock_local_k: float = 1.5
    open_mm: float = 400.0
    detail_mm: float = 200.0
    detail_rounds: int = 2
    close_mm: float = 0.0
    wheel_width_mm: float | None = None
    wheel_from: str = ""


@dataclass(frozen=True)
class HeightGrid:
    """A height field on a regular grid over the reference plane, bilinear between nodes
    (clamped to the edge nodes outside).

    Attributes:
        x0, y0: in-plane coordinates of node [0, 0], mm.
        cell_mm: node spacing along x, mm.
        h: (ny, nx) heights above the plane, mm.
        cell_y_mm: node spacing along y (None: ``cell_mm``).
        smooth_mm: the smoothing it was fitted with (a refit keeps it).
    """

    x0: float
    y0: float
    cell_mm: float
    h: np.ndarray = field(repr=False)
    cell_y_mm: float | None = None
    smooth_mm: float | None = None

    @property
    def cells(self) -> tuple[float, float]:
        return self.cell_mm, self.cell_y_mm or self.cell_mm

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """(n,) heights at in-plane ``xy`` (NaN where ``xy`` is not finite)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        ny, nx = self.h.shape
        fin = np.isfinite(xy).all(axis=1)
        out = np.full(len(xy), np.nan)
        cols, vals = bilinear(xy[fin], self.x0, self.y0, *self.cells, nx, ny)
        out[fin] = (self.h.ravel()[cols] * vals).sum(axis=1)
        return out

    def slope_deg(self) -> np.ndarray:
        """(ny, nx) slope of the field against the plane at each node, deg."""
        cx, cy = self.cells
        gy, gx = np.gradient(self.h, cy, cx)
        return np.degrees(np.arctan(np.hypot(gx, gy)))


@dataclass(frozen=True)
class TerrainModel:
    """The ground model of one run.

    Attributes:
        kind: "plane", "quadratic" or "surface".
        plane: the reference plane (left-camera frame; its normal is "up").
        quad: (6,) quadratic height coefficients over the plane (kind "quadratic": metres
            in, mm out, :func:`quadratic_terms`), else None.
        grid: the height field (kind "surface"), else None.
        reason: why this kind (the ``auto`` choice, or "asked for").
        stats: the fit's figures (noise, residual, roughness, slope, undulation).
        ripples: the sand ripples' field on the surface (:class:`lunarviz.ground.ripples.
            RippleModel`: in-plane xy -> height), added to the grid's heights, or None.
    """

    kind: str
    plane: Plane
    quad: np.ndarray | None = None
    grid: HeightGrid | None = None
    reason: str = ""
    stats: dict = field(default_factory=dict, compare=False)
    ripples: object | None = field(default=None, compare=False)

    @property
    def normal(self) -> np.ndarray:
        return self.plane.normal

    def to_plane_xy(self, points_mm) -> np.ndarray:
        return self.plane.to_plane_xy(points_mm)

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """(n,) height of the undisturbed ground above the reference plane at in-plane ``xy``."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if self.kind == "quadratic" and self.quad is not None:
            return quadratic_terms(xy) @ self.quad
        if self.kind == "surface" and self.grid is not None:
            return self.grid(xy) + self.ripple_height(xy)
        return np.zeros(len(xy))

    def ripple_height(self, xy: np.ndarray) -> np.ndarray | float:
        """The ripples' field at in-plane ``xy`` (mm), 0.0 without one."""
        return 0.0 if self.ripples is None else self.ripples(xy)

    def depth_mm(self, points_mm) -> np.ndarray:
        """(n,) signed depth below the undisturbed ground (positive in a rut, negative on a
        rock or a berm), along the plane's normal."""
        p = np.asarray(points_mm, np.float64).reshape(-1, 3)
        d = self.plane.depth_mm(p)
        if self.kind == "plane":
            return d
        return d + self.height_at(self.plane.to_plane_xy(p))

    def as_dict(self) -> dict:
        """The ground model in ``ground.json`` / report.json (the height field as its size
        and range; the plane's equation in full)."""
        out = {"kind": self.kind, "reason": self.reason, **_round(self.stats)}
        if self.quad is not None:
            out["quadratic_mm"] = [float(v) for v in self.quad]
        if self.grid is not None:
            h = self.grid.h
            out["grid"] = {"cell_mm": [round(float(c), 2) for c in self.grid.cells],
                           "smooth_mm": self.grid.smooth_mm,
                           "nodes": [int(h.shape[1]), int(h.shape[0])],
                           "origin_mm": [round(self.grid.x0, 2), round(self.grid.y0, 2)],
                           "height_mm": [round(float(h.min()), 3), round(float(h.max()), 3)]}
        if self.ripples is not None:
            out["ripples"] = self.ripples.as_dict()
        return out


@dataclass(frozen=True)
class TerrainFit:
    """What :func:`fit_terrain` found.

    Attributes:
        model: the :class:`TerrainModel`.
        ground: (n,) bool, the points the final fit rests on (undisturbed ground).
        depth_mm: (n,) depth of every point below the model.
        rock: (n,) bool, points on a rock.
        rocks: the :class:`Rock` records (with an image grid; else empty).
        rock_labels: (h, w) int32 rock id per grid pixel (with an image grid), else None.
    """

    model: TerrainModel
    ground: np.ndarray
    depth_mm: np.ndarray
    rock: np.ndarray
    rocks: tuple = ()
    rock_labels: np.ndarray | None = None


# --------------------------------------------------------------------------- helpers


def _round(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, float):
            out[k] = round(v, 4) if math.isfinite(v) else None
        elif isinstance(v, dict):
            out[k] = _round(v)
        else:
            out[k] = v
    return out


def robust_scale(v: np.ndarray) -> float:
    """1.4826 x the median absolute value (about 0, not the median: a model that is off
    counts as residual), NaN when empty."""
    v = np.asarray(v, np.float64)
    v = v[np.isfinite(v)]
    return float(1.4826 * np.median(np.abs(v))) if v.size else math.nan


def _tukey(u: np.ndarray) -> np.ndarray:
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def _ground_weights(height: np.ndarray, scale: np.ndarray, cfg: TerrainConfig) -> np.ndarray:
    """Asymmetric Tukey weights of points ``height`` above the model (scale ``scale``): cut
    off at ``k_out`` x scale above and the tighter ``k_below`` x scale below (a shallow rut
    must not drag the surface into itself; rocks above are taken out as such)."""
    c = np.where(height < 0, cfg.k_below, cfg.k_out)
    return _tukey(height / (c * scale))


def quadratic_terms(xy: np.ndarray) -> np.ndarray:
    """(n, 6) quadratic terms of in-plane mm coordinates (taken in metres: well-conditioned)."""
    x, y = xy[:, 0] / 1000.0, xy[:, 1] / 1000.0
    return np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])


def fit_quadratic(xy: np.ndarray, r: np.ndarray, scale: float, rounds: int = 4) -> np.ndarray:
    """Robust (Tukey-weighted) least squares of the heights ``r`` (mm) over the in-plane
    coordinates: the quadratic height field's 6 coefficients (metres in, mm out)."""
    A = quadratic_terms(xy)
    w = np.ones(len(r))
    c = np.zeros(6)
    for _ in range(rounds):
        sw = np.sqrt(w)
        c, *_ = np.linalg.lstsq(A * sw[:, None], r * sw, rcond=None)
        u = (r - A @ c) / (TUKEY_C * max(scale, 1e-6))
        w = _tukey(u)
        if w.sum() < 10:
            break
    return c


def robust_plane(points_mm: np.ndarray, sigma_mm: np.ndarray, use: np.ndarray, plane: Plane,
                 cfg: TerrainConfig, rounds: int = 6,
                 max_points: int = 30_000) -> tuple[Plane, float]:
    """Tukey-reweighted total least squares plane through the points ``use``, from
    ``plane``: weights Tukey(r / (k_out s)), s = sqrt(sigma^2 + tau^2), tau the roughness
    above the noise (from the inliers; started at their robust scale about ``plane``). Not
    weighted by 1 / s^2 beyond the cut-off: on the ring beside a rut that tilted the plane
    toward the near ground (the profiles' width at half depth moved). The
    returned plane's ``inliers`` are over all points.

    Returns:
        (plane, tau).
    """
    P = np.asarray(points_mm, np.float64)
    idx = np.flatnonzero(use)
    sig_all = np.maximum(np.asarray(sigma_mm, np.float64)[idx], 1e-3)
    # the rounds on an even subset of at most max_points (a plane's error is far below the
    # noise at 10^4 points), the inliers on all
    few = (np.sort(np.random.default_rng(0).choice(len(idx), max_points, replace=False))
           if len(idx) > max_points else slice(None))
    p, s = P[idx][few], sig_all[few]
    noise2 = float(np.median(s**2))
    d = plane.depth_mm(p)
    tau = math.sqrt(max(robust_scale(d) ** 2 - noise2, 0.0))
    for _ in range(rounds):
        sc = np.sqrt(s**2 + tau**2)
        w = _ground_weights(-d, sc, cfg)
        if (w > 0).sum() < 10:
            break
        plane = weighted_plane(p[w > 0], w[w > 0], plane)
        d = plane.depth_mm(p)
        tau = math.sqrt(max(robust_scale(d[w > 0]) ** 2 - noise2, 0.0))
    p, s = P[idx], sig_all
    d = plane.depth_mm(p)
    inl = np.zeros(len(P), bool)
    inl[idx] = _ground_weights(-d, np.sqrt(s**2 + tau**2), cfg) > 0
    r = d[inl[idx]]
    rms = float(np.sqrt(np.mean(r**2))) if r.size else math.nan
    return Plane(plane.normal, plane.offset_mm, inl, rms, int(inl.sum()),
                 plane.threshold_mm), tau


# --------------------------------------------------------------------------- height field


def _grid_for(xy: np.ndarray, cfg: TerrainConfig):
    """(x0, y0, cx, cy, nx, ny): nodes spanning the points' extent exactly (the edge nodes
    rest on the edge points), spaced at most ``cell_mm`` (grown for ``max_nodes``)."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    cell = cfg.cell_mm if cfg.cell_mm > 0 else cfg.smooth_mm / 4.0
    ext = np.maximum(hi - lo, 1.0)

    def count(c):
        return (int(math.ceil(ext[0] / c)) + 1, int(math.ceil(ext[1] / c)) + 1)

    while count(cell)[0] * count(cell)[1] > cfg.max_nodes:
        cell *= 1.25
    nx, ny = (max(2, v) for v in count(cell))
    return float(lo[0]), float(lo[1]), float(ext[0] / (nx - 1)), float(ext[1] / (ny - 1)), \
        nx, ny


def fit_height_field(xy: np.ndarray, z: np.ndarray, sigma: np.ndarray, use: np.ndarray,
                     cfg: TerrainConfig, tau0: float, init: HeightGrid | None = None,
                     prior_w: float = 0.0, start: np.ndarray | None = None,
                     start_use: np.ndarray | None = None, max_points: int = 40_000,
                     basis: np.ndarray | None = None, coef_out: list | None = None
                     ) -> tuple[HeightGrid, np.ndarray, float]:
    """Robust smooth height field through the heights ``z`` (mm above the plane) of the
    points ``use`` at in-plane ``xy``.

    Iteratively reweighted: weights Tukey(r / (k_out s)) / s^2 with s = sqrt(sigma^2 +
    tau^2); tau starts at ``tau0`` (the relief's scale) and follows the inliers' robust scale
    above the noise, at most halving per round (annealing: the fit settles on the locally
    dominant level before it narrows); with ``cfg.close_mm`` > 0 (wide ruts below the
    ground) that scale is the points' above the field alone. With ``init``, its grid and
    values are the start and, with ``prior_w`` > 0, a pull toward them (nodes the points do
    not reach keep them);
    with ``start`` ((n,) heights, e.g. :func:`envelope`'s), the first weights are taken
    about it instead, and only on ``start_use`` (the points near it) when given.
    Beyond 12 points a node (at least 15 000, at most ``max_points``) the rounds run on an
    even random subset (seed 0; the field's statistical error is then far below the noise),
    the weights on all. With ``basis`` ((n, m) values of m functions at the points: the
    sand ripples' harmonics) they are fitted jointly with the field, unpenalised, and their
    coefficients appended to ``coef_out``.

    Returns:
        (grid, inlier weights (n,) in [0, 1] (0 off ``use``), tau).
    """
    n = len(z)
    out_w = np.zeros(n)
    idx = np.flatnonzero(use & np.isfinite(z) & np.isfinite(sigma))
    if len(idx) < 20:
        raise GeometryError(f"{len(idx)} ground points: too few for a height field")
    if init is not None:
        x0, y0, (cx, cy) = init.x0, init.y0, init.cells
        ny, nx = init.h.shape
        h = init.h.copy()
    else:
        x0, y0, cx, cy, nx, ny = _grid_for(xy[idx], cfg)
        h = np.zeros((ny, nx))
    sub = idx
    cap = min(max_points, max(15_000, 12 * nx * ny))
    if len(idx) > cap:  # the iterations on an even subset; the weights on all
        sub = np.sort(np.random.default_rng(0).choice(idx, cap, replace=False))
    q, zz, sg = xy[sub], z[sub], np.maximum(sigma[sub], 1e-3)
    A = design_matrix(q, x0, y0, cx, cy, nx, ny)
    R = thin_plate_penalty(nx, ny, cx, cy)
    hv = h.ravel()
    n_extra = 0 if basis is None else basis.shape[1]
    if n_extra:
        import scipy.sparse as sp

        A = sp.hstack([A, sp.csr_matrix(basis[sub])]).tocsr()
        hv = np.concatenate([hv, np.zeros(n_extra)])
    prior = init.h if (init is not None and np.any(np.asarray(prior_w) > 0)) else None
    tau = float(tau0)
    s2n = float(np.median(sg**2))
    wr = np.ones(len(sub))
    settled = 0
    r = zz - (A @ hv if start is None else start[sub])
    for it in range(max(1, cfg.rounds)):
        s = np.sqrt(sg**2 + tau**2)
        wr = _ground_weights(r, s, cfg)
        if it == 0 and start_use is not None:
            wr = wr * start_use[sub]
        if wr.sum() < 10:
            break
        hv = solve_grid(A, R, zz, wr / s**2, cfg.smooth_mm, prior, prior_w, n_extra)
        r_old = r
        r = zz - A @ hv
        change = float(np.percentile(np.abs(r - r_old), 99))
        # the roughness from the points within twice the cut-off (the inliers alone would
        # truncate it, and the fit would lock out ground it does not yet follow); it comes
        # down by at most ANNEAL a round (faster, the field has not settled on the ground
        # before the cut-off closes on it)
        near = (np.abs(r) < 2.0 * cfg.k_out * s) & ((r > 0) | (cfg.close_mm <= 0))
        est = math.sqrt(max(robust_scale(r[near]) ** 2 - s2n, 0.0))
        annealing = est < ANNEAL * tau
        tau = max(est, ANNEAL * tau)
        # done once the scale has come down and the field stays put (two rounds)
        settled = settled + 1 if (not annealing and change < 0.05 * math.sqrt(s2n + tau**2)) \
            else 0
        if settled >= 2:
            break
    grid = HeightGrid(x0, y0, cx, hv[:nx * ny].reshape(ny, nx), cy, cfg.smooth_mm)
    r = z[idx] - grid(xy[idx])
    if n_extra:
        r = r - basis[idx] @ hv[nx * ny:]
        if coef_out is not None:
            coef_out.extend(float(v) for v in hv[nx * ny:])
    s = np.sqrt(np.maximum(sigma[idx], 1e-3) ** 2 + tau**2)
    out_w[idx] = _ground_weights(r, s, cfg)
    return grid, out_w, tau


# --------------------------------------------------------------------------- the fit


def _plane_choice(model: str, s_plane: float, s_surface: float, noise: float,
                  cfg: TerrainConfig) -> tuple[str, str]:
    if model in ("plane", "quadratic", "surface"):
        return model, "asked for"
    lim = cfg.auto_noise_factor * noise
    what = (f"auto: the ground's residual about the plane {s_plane:.2f} mm "
            f"{'<=' if s_plane <= lim else '>'} {cfg.auto_noise_factor:g} x the matcher's "
            f"noise {noise:.2f} mm")
    if s_plane <= lim:
        return "plane", what
    if s_surface > cfg.auto_gain * s_plane:
        return "plane", (what + f", but the surface lowers it only to {s_surface:.2f} mm "
                         f"(> {cfg.auto_gain:g} x): rough, not curved ground")
    return "surface", what + f"; about the surface {s_surface:.2f} mm: the terrain is not a plane"


def fit_terrain(points_mm: np.ndarray, sigma_mm: np.ndarray, plane: Plane,
                candidates: np.ndarray, model: str = "auto",
                cfg: TerrainConfig = TerrainConfig(), grid: ImageGrid | None = None,
                quad_scale: float | None = None, max_points: int = 30_000,
                max_grid_points: int = 100_000) -> TerrainFit:
    """Fit the undisturbed ground once, over the reference ``plane``.

    On an image grid of more than ``max_grid_points`` points the model and the rocks are
    found on every k-th pixel along both axes (k the smallest that brings it below), then
    every point's depth, ground weight and rock id are read from them.

    The surface is fitted first (on every model: it tells ground from rut and rock), from
    :func:`envelope`'s first guess; the ``model`` (or the ``auto`` choice) then decides
    which model the depths are measured below.

    Args:
        points_mm: (n, 3) left-camera frame points.
        sigma_mm: (n,) the matcher's depth sigma of each point along the plane's normal.
        plane: the reference plane (:func:`reference_plane`); refitted through the ground
            the surface found when it is off it (tilted by more than 0.5 deg, or offset by
            more than the noise).
        candidates: (n,) bool, the points the ground may rest on (in range, finite).
        model: one of :data:`GROUND_MODELS`.
        cfg: :class:`TerrainConfig`.
        grid: where the points lie on an image grid: enables the rocks.
        quad_scale: the robust scale for the quadratic fit (default: the plane residual's).
        max_points: planes, envelopes and scales come from an even random subset of this
            many candidates (seed 0).
        max_grid_points: see above.

    Returns:
        :class:`TerrainFit`.

    Raises:
        GeometryError: an unknown model, or too few ground points.
    """
    if model not in GROUND_MODELS:
        raise GeometryError(f"ground_model {model!r}: expected one of {', '.join(GROUND_MODELS)}")
    P = np.asarray(points_mm, np.float64)
    sig = np.asarray(sigma_mm, np.float64)
    cand = np.asarray(candidates, bool) & np.isfinite(P).all(axis=1) & np.isfinite(sig)
    if cand.sum() < 20:
        raise GeometryError(f"{int(cand.sum())} ground points: too few for a ground model")
    st = 1
    if grid is not None:
        while len(P) / (st * st) > max_grid_points:
            st += 1
    if st == 1:
        return _fit_terrain(P, sig, plane, cand, model, cfg, grid, quad_scale, max_points)
    # on every st-th pixel, then read back at every point
    sub = np.flatnonzero((grid.ys % st == 0) & (grid.xs % st == 0))
    h, w = grid.shape
    sg = ImageGrid(grid.ys[sub] // st, grid.xs[sub] // st, (-(-h // st), -(-w // st)),
                   grid.footprint_mm2[sub] * st * st)
    fit = _fit_terrain(P[sub], sig[sub], plane, cand[sub], model, cfg, sg, quad_scale,
                       max_points)
    m = fit.model
    labels = fit.rock_labels
    rock = (labels[grid.ys // st, grid.xs // st] > 0) & cand
    depth = m.depth_mm(P)
    ground = ground_inliers(m, depth, cand & ~rock, sig, cfg)
    rocks = tuple(dataclasses.replace(r, outline_px=[p_ * st for p_ in r.outline_px],
                                      n_px=r.n_px * st * st) for r in fit.rocks)
    full = np.repeat(np.repeat(labels, st, axis=0), st, axis=1)[:h, :w]
    return TerrainFit(m, ground, depth, rock, rocks, full)


def _fit_terrain(P, sig, plane, cand, model, cfg, grid, quad_scale, max_points) -> TerrainFit:
    """:func:`fit_terrain` on the points as given."""
    n = len(P)
    xy = plane.to_plane_xy(P)
    z = -plane.depth_mm(P)  # height above the plane
    # planes, envelopes and scales from an even subset (their statistical error is far
    # below the noise at 10^4-10^5 points); the field's weights and the rocks on all
    few = cand.copy()
    if cand.sum() > max_points:
        few[:] = False
        few[np.random.default_rng(0).choice(np.flatnonzero(cand), max_points,
                                            replace=False)] = True
    noise = float(np.median(sig[few]))
    # the first guess: rocks opened away (the fit then settles on the ground, even where
    # rocks cover most of the view)
    open_mm = cfg.open_mm
    tol = max(cfg.rock_min_height_mm, 4.0 * noise)
    for _ in range(3):
        g0 = envelope(xy, z, few, open_mm, at=cand, close_mm=cfg.close_mm)
        r0 = z - g0
        # the ground near the envelope (about its own median there: the envelope may be off
        # by a few mm where a slope meets the edge of view)
        band = few & (np.abs(r0) <= 2.0 * tol)
        c0 = float(np.median(r0[band])) if band.any() else 0.0
        near0 = cand & (np.abs(r0 - c0) <= tol)
        if (near0 & few).sum() < 0.1 * few.sum():  # no envelope: start from the plane
            g0, r0, near0, c0 = np.zeros(n), z, cand, 0.0
            break
        # a flat disc opens a slope against the plane with a bias at the edge of view: tilt
        # the plane to the ground near the envelope and open again, until it stays put
        nf = near0 & few
        new, _ = robust_plane(P, sig, nf, weighted_plane(P[nf], 1.0 / sig[nf] ** 2, plane),
                              cfg)
        tilt = math.degrees(math.acos(min(1.0, abs(float(new.normal @ plane.normal)))))
        if tilt < 0.25:
            break
        plane = new
        xy = plane.to_plane_xy(P)
        z = -plane.depth_mm(P)
    # the first scale: the ground's about the envelope (the rocks' and ruts' left out; about
    # its median: the envelope may be off by a few mm where a slope meets the edge of view)
    tau0 = max(_mad(r0[near0 & few]), noise)
    start = g0 + c0
    rock = np.zeros(n, bool)
    rocks: tuple = ()
    rock_labels = None
    if grid is not None:
        # the rocks first: what stands above the envelope (its top-hat), compact and of a
        # rock's size (the matcher smooths a rock's edges into a flank a surface could
        # climb: the surface is fitted without them)
        rock_labels = find_rocks(xy, z - start, sig, tau0, cand, grid, cfg)
        rock = (rock_labels[grid.ys, grid.xs] > 0) & cand
    # the surface over the rest, annealed from the plane (the envelope trims crests of
    # rolling ground; the annealed fit follows them)
    use = cand & ~rock
    valley = np.zeros(n, bool)
    if cfg.close_mm > 0:  # from the closed envelope, its scale from the ground above it;
        # what lies clearly below it (the wide ruts it bridged) is left out, as the rocks
        up = use & few & (z > g0)
        tau0 = max(math.sqrt(max(robust_scale((z - g0)[up]) ** 2 - noise**2, 0.0)), noise)
        valley = cand & (z - g0 < -cfg.k_below * np.sqrt(sig**2 + tau0**2))
        use &= ~valley
        g, wr, tau = fit_height_field(xy, z, sig, use & few, cfg, tau0, start=g0)
    else:
        g, wr, tau = fit_height_field(xy, z, sig, use & few, cfg,
                                      max(robust_scale(z[use & few]), 3.0 * noise))
    # the reference plane through the ground the surface found, when the first one is off
    # it (it may rest on rocks or be tilted by them)
    gnd = (wr > 0) & few
    if gnd.sum() >= 20:
        new = weighted_plane(P[gnd], wr[gnd] / (sig[gnd] ** 2 + tau**2), plane)
        tilt = math.degrees(math.acos(min(1.0, abs(float(new.normal @ plane.normal)))))
        if tilt > 0.5 or abs(float(np.median(plane.depth_mm(P[gnd])))) > noise:
            r_old = z - g(xy)
            plane = new
            xy = plane.to_plane_xy(P)
            z = -plane.depth_mm(P)
            g, wr, tau = fit_height_field(xy, z, sig, use & few, cfg, max(tau, noise),
                                          start=z - r_old)
    if rock_labels is not None and (rock.any() or robust_scale((z - g(xy))[use & few])
                                    <= cfg.auto_gain * robust_scale(z[use & few])):
        # again with the ground's own roughness (the envelope's scale overstates it: the
        # opening lies below the ground's convex parts): the rocks' lower parts join
        lab2 = find_rocks(xy, z - start, sig, tau, cand, grid, cfg)
        rock2 = (lab2[grid.ys, grid.xs] > 0) & cand
        if (rock2 & ~rock).sum() > 0.01 * max(int(rock.sum()), 1):
            rock_labels, rock, use = lab2, rock2, cand & ~rock2 & ~valley
            g, wr, tau = fit_height_field(xy, z, sig, use & few, cfg, tau, start=g(xy))
        # a rock stands clear of the surface fitted without it, and steeply: a crest of
        # rolling ground the opening cut is neither (its kept ones return to the ground)
        recs = rock_records(P, xy, g(xy) - z, cand, grid, rock_labels)
        s_rock = cfg.rock_k_sigma * math.sqrt(noise**2 + tau**2)
        keep = [r for r in recs if r.height_mm >= max(cfg.rock_min_height_mm, s_rock)
                and r.height_mm >= cfg.rock_min_slope * 0.5 * max(r.extent_mm, 1.0)]
        if len(keep) < len(recs):
            remap = np.zeros(len(recs) + 1, np.int32)
            for new_id, r in enumerate(keep, start=1):
                remap[r.id] = new_id
            rock_labels = remap[rock_labels]
            rock = (rock_labels[grid.ys, grid.xs] > 0) & cand
            g, wr, tau = fit_height_field(xy, z, sig, cand & ~rock & ~valley & few, cfg, tau,
                                          start=g(xy))
            recs = rock_records(P, xy, g(xy) - z, cand, grid, rock_labels)
        rocks = recs
    # the ground: every candidate the surface's weights keep
    gz = g(xy)
    ground = cand & ~rock & (_ground_weights(z - gz, np.sqrt(sig**2 + tau**2), cfg) > 0)
    s_plane = robust_scale(z[ground & few])
    s_surface = robust_scale((z - gz)[ground & few])
    kind, reason = _plane_choice(model, s_plane, s_surface, noise, cfg)
    quad = None
    if kind == "surface":
        m = TerrainModel("surface", plane, grid=g, reason=reason)
    else:
        if kind == "quadratic":
            quad = fit_quadratic(xy[ground], z[ground], quad_scale or max(s_plane, noise))
        m = TerrainModel(kind, plane, quad=quad, reason=reason)
        ground, tau = _inliers(m.depth_mm(P), sig, cand & ~rock & ~valley, cfg, s_plane)
    depth = m.depth_mm(P)
    stats = {"noise_mm": noise}
    stats.update(_relief(g, xy, depth, sig, ground, cand, s_plane, tau, noise))
    stats["envelope_open_mm"] = open_mm
    stats["wheel"] = {"width_mm": cfg.wheel_width_mm, "from": cfg.wheel_from or "none",
                      "smooth_mm": cfg.smooth_mm, "close_mm": cfg.close_mm}
    stats["n_rocks"] = len(rocks)
    m = TerrainModel(m.kind, m.plane, m.quad, m.grid, m.reason, stats)
    return TerrainFit(m, ground, depth, rock, rocks, rock_labels)


def _inliers(depth, sig, use, cfg: TerrainConfig, tau: float, rounds: int = 3):
    """The ground about a fixed model: points within ``k_out`` x sqrt(sigma^2 + tau^2), tau
    re-estimated from them. Returns (inliers, tau)."""
    inl = use
    for _ in range(rounds):
        inl = use & (_ground_weights(-depth, np.sqrt(sig**2 + tau**2), cfg) > 0)
        if inl.sum() < 10:
            break
        tau = math.sqrt(max(robust_scale(depth[inl]) ** 2 - float(np.median(sig[inl] ** 2)),
                            0.0))
    return inl, tau


def _relief(g: HeightGrid, xy, depth, sig, ground, cand, s_plane, tau, noise) -> dict:
    """The relief, reported on its own: roughness (residual rms about the model), slope,
    undulation (the surface about the plane), and the residual against the noise."""
    r = depth[ground]
    resid = robust_scale(r)
    hs = g(xy[ground])
    und = float(np.percentile(hs, 95) - np.percentile(hs, 5)) if hs.size else math.nan
    slope = g.slope_deg()
    noise_g = float(np.median(sig[ground])) if ground.any() else noise
    return {
        "residual_mm": resid,  # robust scale of the ground about the model
        "residual_rms_mm": float(np.sqrt(np.mean(r**2))) if r.size else math.nan,
        "noise_ground_mm": noise_g,
        "residual_over_noise": resid / noise_g if noise_g > 0 else math.nan,
        "plane_residual_mm": s_plane,
        "roughness_mm": float(tau),
        "undulation_mm": und,
        "slope_deg": {"median": float(np.median(slope)), "max": float(slope.max())},
        "ground_fraction": float(ground.sum() / max(int(cand.sum()), 1)),
    }


def ground_inliers(model: TerrainModel, depth_mm: np.ndarray, ground: np.ndarray,
                   sigma_mm: np.ndarray | None = None,
                   cfg: TerrainConfig = TerrainConfig()) -> np.ndarray:
    """(n,) bool: the ``ground`` points within the model's band: Tukey weight > 0 at scale
    sqrt(sigma^2 + tau^2), tau the model's roughness (the refined one when refined),
    sigma the points' own (default: the model's noise)."""
    st = model.stats
    tau = float((st.get("refined") or {}).get("roughness_mm", st.get("roughness_mm", 0.0))
                or 0.0)
    noise = float(st.get("noise_mm", 0.0) or 0.0)
    sig = np.full(len(depth_mm), noise) if sigma_mm is None else np.asarray(sigma_mm, float)
    sig = np.where(np.isfinite(sig), sig, noise)
    w = _ground_weights(-np.asarray(depth_mm, float), np.sqrt(sig**2 + tau**2 + 1e-12), cfg)
    return np.asarray(ground, bool) & (w > 0)


# --------------------------------------------------------------------------- refinement


def refine_terrain(model: TerrainModel, points_mm: np.ndarray, sigma_mm: np.ndarray,
                   ground: np.ndarray, cfg: TerrainConfig = TerrainConfig(),
                   prior_w: float = PRIOR_W, smooth_mm: float | None = None,
                   stat: str = "refined", start_mm: np.ndarray | None = None) -> TerrainModel:
    """The same model refitted with the fine pass's ground points (the ring beside the
    ruts): the plane by Tukey-reweighted total least squares from the finder's plane, the
    quadratic's coefficients over the same plane, the surface's nodes with a pull of
    ``prior_w`` toward the finder's (the nodes the ring does not reach keep them). With
    ``smooth_mm`` a surface is refitted on a finer grid (``smooth_mm / 4``) at that
    smoothing, from the model's heights (the rut finder's detail pass, the ruts it found
    left out of ``ground``; ``start_mm``: (n,) heights above the plane to start that
    refit's weights from instead, e.g. the model's with the sand ripples' field). Its
    figures go to ``stats[stat]``.

    Raises:
        GeometryError: too few ground points.
    """
    P = np.asarray(points_mm, np.float64)
    sig = np.asarray(sigma_mm, np.float64)
    use = np.asarray(ground, bool) & np.isfinite(P).all(axis=1) & np.isfinite(sig)
    if use.sum() < 20:
        raise GeometryError(f"only {int(use.sum())} ground points beside the ruts: too few to "
                            "refine the ground model")
    d = model.depth_mm(P[use])
    s = np.maximum(sig[use], 1e-3)
    noise = float(np.median(s))
    tau = math.sqrt(max(robust_scale(d) ** 2 - noise**2, 0.0))
    stats = dict(model.stats)
    if model.kind == "plane":
        plane, tau = robust_plane(P, sig, use, model.plane, cfg)
        new = TerrainModel("plane", plane, reason=model.reason, stats=stats)
    elif model.kind == "quadratic":
        xy = model.plane.to_plane_xy(P[use])
        z = -model.plane.depth_mm(P[use])
        quad = fit_quadratic(xy, z, max(robust_scale(d), noise))
        new = TerrainModel("quadratic", model.plane, quad=quad, reason=model.reason,
                           stats=stats)
    elif smooth_mm:
        xy = model.plane.to_plane_xy(P)
        rip = model.ripple_height(xy)  # (kept, not refitted)
        z = -model.plane.depth_mm(P) - rip
        fine = dataclasses.replace(cfg, smooth_mm=smooth_mm, cell_mm=smooth_mm / 4.0)
        start = (model.height_at(xy) if start_mm is None
                 else np.asarray(start_mm, np.float64)) - rip
        if start_mm is not None:
            tau = math.sqrt(max(robust_scale((z - start)[use]) ** 2 - noise**2, 0.0))
        g, _, tau = fit_height_field(xy, z, sig, use, fine, max(tau, noise), start=start)
        new = TerrainModel("surface", model.plane, grid=g, reason=model.reason, stats=stats,
                           ripples=model.ripples)
    else:
        xy = model.plane.to_plane_xy(P)
        z = -model.plane.depth_mm(P) - model.ripple_height(xy)
        same = dataclasses.replace(cfg, smooth_mm=model.grid.smooth_mm or cfg.smooth_mm)
        g, _, tau = fit_height_field(xy, z, sig, use, same, max(tau, noise), init=model.grid,
                                     prior_w=prior_w)
        new = TerrainModel("surface", model.plane, grid=g, reason=model.reason, stats=stats,
                           ripples=model.ripples)
    r = new.depth_mm(P[use])
    stats[stat] = {"points": int(use.sum()), "residual_mm": robust_scale(r),
                        "noise_mm": noise,
                        "residual_over_noise": robust_scale(r) / noise if noise > 0 else None,
                        "roughness_mm": float(tau)}
    return new


__all__ = ["GROUND_MODELS", "HeightGrid", "TerrainConfig", "TerrainFit", "TerrainModel",
           "fit_height_field", "fit_quadratic", "fit_terrain", "ground_inliers",
           "quadratic_terms", "refine_terrain", "robust_plane", "robust_scale"]
