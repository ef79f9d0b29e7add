"""Sand ripples as part of the ground: a periodic field with sinuous crests, fitted and
taken away.

A field of sand ripples is periodic across its crests with one dominant wave vector; its
crest lines wobble sideways, slowly along the crests. Over the ground plane, with ``u`` the
coordinate across the crests (along the wave vector) and ``t`` along them, the ripples'
height is modelled as

    h(u, t) = sum_n a_n cos(n theta) + b_n sin(n theta),   theta = k (u + f(t)),

a Fourier series of ``n_harmonics`` in the phase (an asymmetric profile: a gentle stoss, a
steep lee) and ``f`` the crests' sideways shift, piecewise linear in ``t`` (knots a fraction
of a wavelength apart, smoothed). Because the model is periodic, one rut (a strip at one
``u``, or crossing the crests) is no part of it: the field is read from the ground around a
rut and continues under it, so that the depth below ground plus ripples is the rut's own,
wherever it runs against the crests.

:func:`fit_ripples` finds the wave vector as the peak of an incoherent periodogram (the
power of ``exp(-i k u)`` summed over short bins along ``t``, so that sinuous crests keep
it), starts ``f`` from each bin's phase (unwrapped along ``t``), and refines wavelength,
harmonics and ``f`` by robust nonlinear least squares (``scipy.optimize.least_squares``,
soft-L1 loss, second differences of ``f`` as penalty rows). It is used only when it lowers
the ground's robust residual enough and its amplitude stands out of the noise.

Libraries: numpy, scipy.optimize. Written here (no library does it): the ripple model, the
periodogram along ``t`` bins and the initialisation of the crests' shift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RippleFitConfig:
    """Parameters of the ripple fit (``[reconstruct.rutfind.ripple_model]``).

    Attributes:
        min_wavelength_mm, max_wavelength_mm: the wavelengths searched.
        n_angles: wave-vector orientations searched over 180 deg (0: off).
        n_wavelengths: wavelengths searched (geometric).
        n_harmonics: Fourier terms of the profile.
        knot_frac: knots of the crests' shift this many wavelengths apart along them.
        bin_frac: the periodogram's bins along the crests, in wavelengths.
        max_points: the fit runs on an even subset of at most this many points ...
        search_points: ... and on at most this many when it searches the geometry (the
            caller's choice; :func:`lunarviz.rutfinding.ripples.with_ripples`) ...
        periodogram_points: ... the periodogram on at most this many.
        min_gain: used when the ground's robust residual falls to at most this share ...
        min_amplitude_mm: ... and the field's peak-to-peak half height is at least this ...
        min_amplitude_noise: ... and this many times the matcher's noise.
        min_cycles: the finder's second way to use a field
            (:func:`lunarviz.rutfinding.ripples.with_ripples`): it spans at least this many
            wavelengths of the ground it is judged on ...
        smooth_w: weight of the crests' shift's second differences (per knot, in mm of
            height per mm of shift curvature times a wavelength).
    """

    min_wavelength_mm: float = 100.0
    max_wavelength_mm: float = 1500.0
    n_angles: int = 24
    n_wavelengths: int = 30
    n_harmonics: int = 4
    knot_frac: float = 0.5
    bin_frac: float = 0.34
    max_points: int = 8000
    search_points: int = 3000
    periodogram_points: int = 3000
    min_gain: float = 0.8
    min_amplitude_mm: float = 0.7
    min_amplitude_noise: float = 1.0
    min_cycles: float = 3.0
    smooth_w: float = 0.3


@dataclass(frozen=True)
class RippleModel:
    """The ripples' height above the smooth ground at in-plane points.

    Attributes:
        origin: (2,) in-plane origin of ``u``, ``t`` (mm).
        angle: the wave vector's in-plane direction (rad, from +x toward +y).
        wavelength_mm: the crests' spacing.
        coef: (2 n,) ``a_1, b_1, a_2, b_2, ...`` (mm).
        knots_t: (m,) knot positions along the crests (mm); shift_mm: (m,) ``f`` there
            (constant beyond the ends).
        stats: the fit's figures (residual before / after, amplitude).
    """

    origin: np.ndarray
    angle: float
    wavelength_mm: float
    coef: np.ndarray
    knots_t: np.ndarray
    shift_mm: np.ndarray
    stats: dict = field(default_factory=dict, compare=False)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """(n,) ripple height (mm above the smooth ground) at in-plane ``xy`` (0 where not
        finite)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        out = np.zeros(len(xy))
        fin = np.isfinite(xy).all(axis=1)
        u, t = _ut(xy[fin], self.origin, self.angle)
        th = 2.0 * math.pi / self.wavelength_mm * (u + np.interp(t, self.knots_t,
                                                                 self.shift_mm))
        out[fin] = _series(th, self.coef)
        return out

    def cycles(self, xy: np.ndarray) -> float:
        """How many wavelengths the finite in-plane points ``xy`` span across the crests
        (between the 2nd and the 98th percentile of their position along the wave vector)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        u, _ = _ut(xy[np.isfinite(xy).all(axis=1)], self.origin, self.angle)
        if not len(u):
            return 0.0
        lo, hi = np.percentile(u, [2, 98])
        return float(hi - lo) / self.wavelength_mm

    def basis(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2 n_harmonics) the harmonics ``cos(n theta), sin(n theta)`` at in-plane
        ``xy`` (0 where not finite): the field is ``basis(xy) @ coef``."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        out = np.zeros((len(xy), len(self.coef)))
        fin = np.isfinite(xy).all(axis=1)
        u, t = _ut(xy[fin], self.origin, self.angle)
        th = 2.0 * math.pi / self.wavelength_mm * (u + np.interp(t, self.knots_t,
                                                                 self.shift_mm))
        c1, s1 = np.cos(th), np.sin(th)
        c, sn = c1, s1
        for n in range(len(self.coef) // 2):
            if n:
                c, sn = c * c1 - sn * s1, sn * c1 + c * s1
            out[fin, 2 * n], out[fin, 2 * n + 1] = c, sn
        return out

    @property
    def amplitude_mm(self) -> float:
        """Half the profile's peak-to-peak height."""
        th = np.linspace(0.0, 2.0 * math.pi, 256, endpoint=False)
        p = _series(th, self.coef)
        return float(0.5 * (p.max() - p.min()))

    def as_dict(self) -> dict:
        return {"wavelength_mm": round(self.wavelength_mm, 1),
                "wave_angle_deg": round(math.degrees(self.angle) % 180.0, 1),
                "amplitude_mm": round(self.amplitude_mm, 3),
                "harmonics_mm": [round(float(np.hypot(a, b)), 3)
                                 for a, b in zip(self.coef[::2], self.coef[1::2])],
                "crest_shift_mm": [round(float(self.shift_mm.min() - self.shift_mm.mean()), 1),
                                   round(float(self.shift_mm.max() - self.shift_mm.mean()), 1)],
                **{k: (round(v, 4) if isinstance(v, float) else v)
                   for k, v in self.stats.items()}}


def _ut(xy, origin, angle):
    c, s = math.cos(angle), math.sin(angle)
    d = xy - origin
    return d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c


def _series(th, coef):
    """sum_n a_n cos(n th) + b_n sin(n th) (the harmonics by the angle-addition recurrence)."""
    c1, s1 = np.cos(th), np.sin(th)
    c, sn = c1, s1
    out = coef[0] * c1 + coef[1] * s1
    for n in range(1, len(coef) // 2):
        c, sn = c * c1 - sn * s1, sn * c1 + c * s1
        out += coef[2 * n] * c + coef[2 * n + 1] * sn
    return out


def _rscale(v):
    v = v[np.isfinite(v)]
    return float(1.4826 * np.median(np.abs(v - np.median(v)))) if v.size else math.nan


def _periodogram(u, t, r, wl, bin_frac, var):
    """(len(wl),) A^2 / 4 estimates of a sinusoid of each wavelength ``wl`` across ``u``,
    phase free per bin of ``bin_frac * wl`` along ``t`` (noise bias taken off; ``var``: the
    variance of ``r``); all wavelengths in one pass (one bincount)."""
    wl = np.atleast_1d(np.asarray(wl, np.float64))
    k = 2.0 * math.pi / wl
    b = np.floor(t[None, :] / (bin_frac * wl[:, None])).astype(np.int64)
    b -= b.min(axis=1, keepdims=True)
    nb = int(b.max()) + 1
    b += nb * np.arange(len(wl))[:, None]
    ku = k[:, None] * u[None, :]
    size = nb * len(wl)
    sr = np.bincount(b.ravel(), weights=(r * np.cos(ku)).ravel(), minlength=size)
    si = np.bincount(b.ravel(), weights=(r * np.sin(ku)).ravel(), minlength=size)
    n = np.bincount(b.ravel(), minlength=size).astype(np.float64)
    sr, si, n = (v.reshape(len(wl), nb) for v in (sr, si, n))
    den = (n**2).sum(axis=1)
    return (sr**2 + si**2).sum(axis=1) / den - var * n.sum(axis=1) / den


def _shift_bins(q, r, origin, ang, wl, knot_frac):
    """Knots along the crests (``knot_frac`` wavelengths apart), the crests' shift there
    from each bin's phase (unwrapped along them) and the first harmonic's amplitude, or
    None."""
    u, t = _ut(q, origin, ang)
    k = 2.0 * math.pi / wl
    step = knot_frac * wl
    t0, t1 = float(t.min()), float(t.max())
    knots = np.arange(t0, t1 + step, step)
    if len(knots) < 2:
        knots = np.array([t0, t1 + 1.0])
    b = np.clip(np.round((t - t0) / step).astype(np.int64), 0, len(knots) - 1)
    e = np.exp(-1j * k * u)
    c = (np.bincount(b, weights=r * e.real, minlength=len(knots))
         + 1j * np.bincount(b, weights=r * e.imag, minlength=len(knots)))
    n_b = np.bincount(b, minlength=len(knots))
    have = n_b >= 10
    if have.sum() < 2:
        return None
    ph = np.interp(np.arange(len(knots)), np.flatnonzero(have),
                   np.unwrap(np.angle(c[have])))
    # r ~ A cos(k (u + f)): sum r exp(-i k u) ~ (A / 2) exp(i k f)
    return knots, ph / k, 2.0 * float(np.abs(c[have]).sum() / n_b[have].sum())


def _search(q, r, cfg, rep):
    """The wave vector (periodogram peak), the knots along the crests and the crests' shift
    there, the first harmonic's amplitude: (origin, angle, wavelength, knots, shift, amp)
    or None (the reason in ``rep``)."""
    origin = np.median(q, axis=0)
    rc = r
    # (winsorised beforehand: a rut's depth or a rock's height does not dominate it)
    # the periodogram on an even subset, coarse then fine around its peak
    sub = np.random.default_rng(1).choice(len(q), min(len(q), cfg.periodogram_points),
                                          replace=False)
    qs, rs = q[sub], rc[sub]
    var = float(np.var(rs))
    da = math.pi / cfg.n_angles
    dl = math.log(cfg.max_wavelength_mm / cfg.min_wavelength_mm) / max(cfg.n_wavelengths - 1, 1)
    angles = np.arange(cfg.n_angles) * da
    wls = np.geomspace(cfg.min_wavelength_mm, cfg.max_wavelength_mm, cfg.n_wavelengths)
    best = (-np.inf, 0.0, 0.0)
    for level in range(3):
        if level:
            da, dl = da / 3.0, dl / 3.0
            angles = best[1] + np.linspace(-da, da, 7)
            wls = best[2] * np.exp(np.linspace(-dl, dl, 7))
        for a in angles:
            u, t = _ut(qs, origin, a)
            p = _periodogram(u, t, rs, wls, cfg.bin_frac, var)
            i = int(np.argmax(p))
            if p[i] > best[0]:
                best = (float(p[i]), float(a), float(wls[i]))
    p, ang, wl = best
    rep.update({"peak_wavelength_mm": round(wl, 1),
                "peak_angle_deg": round(math.degrees(ang), 1)})
    if not p > 0:
        rep["reason"] = "no periodic field"
        return None
    # the crests' shift from each bin's phase, unwrapped along t; the periodogram's bins
    # take a turned wave vector (a longer wavelength) for a shift growing along t: its
    # linear trend turns the wave vector back (twice)
    for _ in range(3):
        got = _shift_bins(q, rc, origin, ang, wl, cfg.knot_frac)
        if got is None:
            rep["reason"] = "too few points along the crests"
            return None
        knots, f0, amp0 = got
        slope = float(np.polyfit(knots, f0, 1)[0])
        if abs(slope) < 0.02:
            break
        ang, wl = ang + math.atan(slope), wl / math.sqrt(1.0 + slope * slope)
    return origin, ang, wl, knots, f0, amp0


def fit_ripples(xy: np.ndarray, height: np.ndarray, use: np.ndarray, noise_mm: float,
                cfg: RippleFitConfig = RippleFitConfig(), init: RippleModel | None = None,
                gate: bool = True, sigma: np.ndarray | None = None
                ) -> tuple[RippleModel | None, dict]:
    """Fit the ripple field to the heights of the ground above a smooth ground model.

    Args:
        xy: (n, 2) in-plane coordinates (mm).
        height: (n,) height above the smooth ground model (mm; minus the depth below it).
        use: (n,) bool, the ground points to fit (the ruts found so far, their corridors and
            the rocks left out).
        noise_mm: the matcher's depth noise of these points (median sigma).
        cfg: :class:`RippleFitConfig`.
        init: refine this field (its geometry and harmonics the start) instead of searching.
        gate: False: return the field even when it does not meet the gain and amplitude
            rules (the caller judges it).
        sigma: (n,) the points' depth sigma: a point noisier than ``noise_mm`` pulls the
            least-squares refinement less (1 / sqrt(sigma^2 + noise^2)).

    Returns:
        (the :class:`RippleModel`, or None when the ground shows no ripple field that
        lowers its residual; a report dict).
    """
    from scipy.optimize import least_squares

    xy = np.asarray(xy, np.float64)
    r_all = np.asarray(height, np.float64)
    use = (np.asarray(use, bool) & np.isfinite(r_all) & np.isfinite(xy).all(axis=1))
    rep: dict = {"used": False}
    idx = np.flatnonzero(use)
    if len(idx) < 500 or cfg.n_angles <= 0:
        rep["reason"] = "too few ground points"
        return None, rep
    if len(idx) > cfg.max_points:
        idx = np.sort(np.random.default_rng(0).choice(idx, cfg.max_points, replace=False))
    q, r = xy[idx], r_all[idx]
    wt = np.ones(len(idx))
    if sigma is not None:
        sg = np.asarray(sigma, np.float64)[idx]
        nz = max(noise_mm, 0.1)
        wt = math.sqrt(2.0) * nz / np.sqrt(np.nan_to_num(sg, nan=1e3) ** 2 + nz**2)
    r = r - np.median(r)
    s0 = _rscale(r)
    # winsorised: a rut's depth or a rock's height does not dominate the spectrum
    rc = np.clip(r, -3.0 * s0, 3.0 * s0)
    if init is None:
        got = _search(q, rc, cfg, rep)
        if got is None:
            return None, rep
        origin, ang, wl, knots, f0, amp0 = got
        c0 = np.concatenate([[amp0, 0.0], np.zeros(2 * (int(cfg.n_harmonics) - 1))])
    else:
        origin, ang, wl = init.origin, init.angle, init.wavelength_mm
        knots, f0, c0 = init.knots_t, init.shift_mm, init.coef
    u, t = _ut(q, origin, ang)
    k = 2.0 * math.pi / wl
    step = float(knots[1] - knots[0])
    t0 = float(knots[0])
    nh = len(c0) // 2
    m = len(knots)
    o = 2 + 2 * nh  # x: log wavenumber scale, angle change, harmonics, the shift at the knots
    x0 = np.concatenate([[0.0, 0.0], c0, f0])
    d = q - origin
    sc = max(math.hypot(s0, noise_mm), 1e-3)
    sw = cfg.smooth_w * sc / wl  # per mm of shift curvature

    def geometry(x):
        a = ang + x[1]
        u = d[:, 0] * math.cos(a) + d[:, 1] * math.sin(a)
        t = -d[:, 0] * math.sin(a) + d[:, 1] * math.cos(a)
        pos = (t - t0) / step
        j = np.clip(np.floor(pos).astype(np.int64), 0, max(m - 2, 0))
        fr = np.clip(pos - j, 0.0, 1.0)
        f = x[o:]
        j1 = np.minimum(j + 1, m - 1)
        fu = f[j] * (1.0 - fr) + f[j1] * fr  # np.interp on the even knots (clamped)
        inside = (pos > 0) & (pos < m - 1)
        slope = np.where(inside, (f[j1] - f[j]) / step, 0.0)
        kk = k * math.exp(x[0])
        return u, t, j, j1, fr, slope, kk, kk * (u + fu)

    def model(x):
        return _series(geometry(x)[-1], x[2:o])

    def resid(x):
        pen = sw * np.diff(x[o:], 2) if m > 2 else np.zeros(0)
        return np.concatenate([(model(x) - r) * wt, pen])

    n_pts = len(r)
    rows = np.arange(n_pts)
    pen = np.zeros((max(m - 2, 0), o + m))
    for i in range(m - 2):
        pen[i, o + i:o + i + 3] = (sw, -2.0 * sw, sw)

    def jac(x):
        """Analytic and dense ((points + m - 2) x (2 + 2 n + m): a few thousand points by a
        few tens of unknowns, cheaper dense than sparse): d h / d theta times theta's
        derivatives, the harmonics' own terms."""
        u, t, j, j1, fr, slope, kk, th = geometry(x)
        c1, s1 = np.cos(th), np.sin(th)
        c, sn = c1, s1
        J = np.zeros((n_pts + pen.shape[0], o + m))
        dh = np.zeros(n_pts)
        for n in range(nh):
            if n:
                c, sn = c * c1 - sn * s1, sn * c1 + c * s1
            J[:n_pts, 2 + 2 * n], J[:n_pts, 3 + 2 * n] = c * wt, sn * wt
            dh += (n + 1) * (-x[2 + 2 * n] * sn + x[3 + 2 * n] * c)
        g = dh * kk * wt
        J[:n_pts, 0] = dh * th * wt
        J[:n_pts, 1] = g * (t - slope * u)
        J[rows, o + j] = g * (1.0 - fr)
        J[rows, o + j1] += g * fr
        J[n_pts:] = pen
        return J

    try:
        sol = least_squares(resid, x0, jac=jac, loss="soft_l1", f_scale=sc, max_nfev=80,
                            x_scale="jac", tr_solver="lsmr")
    except (ValueError, np.linalg.LinAlgError) as e:
        rep["reason"] = f"the fit failed: {e}"
        return None, rep
    x = sol.x
    s1 = _rscale(model(x) - r)
    rip = RippleModel(origin=origin, angle=float(ang + x[1]),
                      wavelength_mm=float(wl * math.exp(-x[0])),
                      coef=np.asarray(x[2:o]), knots_t=knots, shift_mm=np.asarray(x[o:]),
                      stats={"residual_before_mm": s0, "residual_after_mm": s1,
                             "points": int(len(r))})
    amp = rip.amplitude_mm
    rep.update({"residual_after_mm": round(s1, 4), "amplitude_mm": round(amp, 3),
                "wavelength_mm": round(rip.wavelength_mm, 1)})
    if gate and (s1 > cfg.min_gain * s0 or amp < max(cfg.min_amplitude_mm,
                                                     cfg.min_amplitude_noise * noise_mm)):
        rep["reason"] = (f"the field ({amp:.2f} mm at {rip.wavelength_mm:.0f} mm) lowers the "
                         f"residual {s0:.2f} -> {s1:.2f} mm only")
        return None, rep
    rep["used"] = True
    return rip, rep


__all__ = ["RippleFitConfig", "RippleModel", "fit_ripples"]
