"""Wheel slip from grouser imprints along a rut's floor.

A grousered wheel prints one transverse imprint per grouser passage. On the ground the
imprints lie L = p (1 - s) apart, p = 2 pi r / N_g the grouser pitch on the wheel and s the
travel-reduction slip (a skid, s < 0, spreads them out: L > p); so s = 1 - L / p.

:func:`imprint_spacing` finds L in a 1-D profile along the track: the floor's elevation and,
as a second cue, the left image's intensity along the same line (the imprints' shading), both
binned along the centreline and detrended (a Gaussian high-pass well above L, which removes
the steps between segments of different depth). The spacing is the peak of the two cues'
mean normalised periodogram (zero-padded FFT, empty bins as zeros: Lomb-Scargle's normalised
power where the profile has no gaps) on a fine grid, refined by parabolic interpolation,
then by the autocorrelation's peak at the largest whole multiple of L the profile holds
(parabolic too). Its sigma is the larger of the
Cramer-Rao bound of a sinusoid's frequency in white noise and half the disagreement of the
two refinements. Written here: no library measures a periodic pattern's spacing with these
tests.

The imprints count as not resolved, and no number is given, when
  * the spacing covers fewer than ``MIN_PX`` pixels in the image (``px_per_imprint``);
  * the imprints' relief (crest to trough of the fundamental fitted at the peak) is under
    3 sigma (the fitted relief's, from the profile's depth noise) or under ``MIN_RELIEF_MM``
    (``relief_mm``), and the image's modulation at the spacing (crest to trough over the mean
    grey) is under ``MIN_CONTRAST``: dense stereo smooths imprints of a few pixels away
    (their relief is a small fraction of a pixel of disparity) while their shading stays;
  * the peak is not significant: its false-alarm probability over the band's independent
    frequencies is above ``MAX_FAP`` in both cues (``fap``);
and ``slip_reason`` names the figure that decided. Without the wheel (``[rover]``: radius and
``grouser_count``, :mod:`lunarviz.terramechanics.rover`) the spacing is reported and slip is
None.

:func:`rut_slips` measures every track of a reconstruction: per rut over its whole length,
and per along-track window centred on every profile section (profiles.csv).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .rover import Wheel

BIN_MM = 2.0  # along-track bins of the 1-D profile
MIN_PX = 4.0  # "a few pixels": imprints closer than this in the image are not resolved
RELIEF_SIGMAS = 3.0
MIN_RELIEF_MM = 0.5
MAX_FAP = 1e-3
MIN_CONTRAST = 0.06  # the image cue: crest-to-trough grey modulation / mean grey
WINDOW_MM = 400.0  # along-track windows of the per-section estimate
FLOOR_HALF_WIDTH = 0.25  # points within this fraction of the rut's width of the centreline
SPACING_BAND = (0.25, 1.6)  # the search band with a wheel: L / p (slip -0.6 to 0.75)
NO_WHEEL_BAND_MM = (8.0, 200.0)
MIN_CYCLES = 3.0  # a window must hold this many imprints of the longest spacing searched


def _pitch(wheel: Wheel | None) -> float | None:
    """The wheel's grouser pitch, None without a wheel or without grousers."""
    if wheel is None or not wheel.grouser_count:
        return None
    return wheel.grouser_pitch_mm


@dataclass(frozen=True)
class SlipEstimate:
    """The imprint spacing and slip of one stretch of track.

    Attributes:
        resolved: the imprints were resolved (spacing given).
        imprint_spacing_mm, spacing_sigma_mm: L and its one-sigma (None: not resolved).
        slip, slip_sigma: s = 1 - L / p and its one-sigma (None: not resolved or no wheel).
        slip_reason: why not resolved, or why no slip ("" when both are given), naming the
            figure that decided.
        relief_mm: crest-to-trough relief of the fitted fundamental in the floor's elevation.
        noise_mm: one-sigma depth noise of the binned profile.
        fap: the peak's false-alarm probability (the smaller of the two cues').
        px_per_imprint: the spacing in left-image pixels along the line.
        length_mm: the stretch's length; station_mm: its middle.
        contrast: crest-to-trough modulation of the image's grey value at the spacing, over
            its mean (None: no image cue).
        cue: what showed the imprints: ``"depth"``, ``"image"`` or ``"depth+image"``.
    """

    resolved: bool
    imprint_spacing_mm: float | None
    spacing_sigma_mm: float | None
    slip: float | None
    slip_sigma: float | None
    slip_reason: str
    relief_mm: float | None = None
    noise_mm: float | None = None
    fap: float | None = None
    px_per_imprint: float | None = None
    length_mm: float = 0.0
    station_mm: float | None = None
    contrast: float | None = None
    cue: str | None = None

    def as_dict(self) -> dict:
        """The ruts.json fields (rounded)."""
        def r(v, nd):
            return None if v is None or not math.isfinite(v) else round(float(v), nd)

        return {"slip": r(self.slip, 4), "slip_sigma": r(self.slip_sigma, 4),
                "imprint_spacing_mm": r(self.imprint_spacing_mm, 3),
                "imprint_spacing_sigma_mm": r(self.spacing_sigma_mm, 3),
                "resolved": bool(self.resolved), "slip_reason": self.slip_reason,
                "imprint_relief_mm": r(self.relief_mm, 3),
                "imprint_noise_mm": r(self.noise_mm, 3),
                "imprint_fap": None if self.fap is None else float(f"{self.fap:.3g}"),
                "imprint_px": r(self.px_per_imprint, 2),
                "imprint_contrast": r(self.contrast, 4), "imprint_cue": self.cue}


def _unresolved(reason: str, **kw) -> SlipEstimate:
    return SlipEstimate(False, None, None, None, None, reason, **kw)


def _highpass(v: np.ndarray, sigma_bins: float) -> np.ndarray:
    """``v`` minus its NaN-aware Gaussian smoothing (normalised convolution); NaN stays NaN."""
    from scipy.ndimage import gaussian_filter1d

    ok = np.isfinite(v)
    # both smoothings in one call, a row each (scipy filters each row on its own)
    num, den = gaussian_filter1d(np.stack([np.where(ok, v, 0.0), ok.astype(np.float64)]),
                                 sigma_bins, axis=1, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, v - num / np.maximum(den, 1e-9), np.nan)


def _periodogram(v: np.ndarray, step: float, npad: int) -> np.ndarray:
    """Normalised periodogram of the uniformly binned ``v`` (NaN: empty bins, left out as
    zeros after the mean is taken off): at each of ``numpy.fft.rfftfreq(npad, step)``, about
    the fraction of the variance a sinusoid of that frequency explains (0-1; Lomb-Scargle's
    normalised power for a profile without gaps)."""
    ok = np.isfinite(v)
    y = np.where(ok, v - (v[ok].mean() if ok.any() else 0.0), 0.0)
    ss = float(np.dot(y, y))
    if not ss > 0:
        return np.zeros(npad // 2 + 1)
    Y = np.fft.rfft(y, npad)
    return np.clip(2.0 * (Y.real ** 2 + Y.imag ** 2) / (ok.sum() * ss), 0.0, 1.0)


def _fap(power: float, n: int, m_indep: float) -> float:
    """False-alarm probability of a normalised periodogram peak ``power`` among ``m_indep``
    independent frequencies (n points; Scargle 1982, Horne & Baliunas 1986)."""
    single = (1.0 - min(power, 1.0 - 1e-15)) ** (0.5 * max(n - 3, 1))
    return float(-np.expm1(m_indep * np.log1p(-min(single, 1.0 - 1e-15))))


def _parabola(y0: float, y1: float, y2: float) -> float:
    """Offset (-0.5..0.5 grid steps) of the vertex of the parabola through three samples."""
    den = y0 - 2.0 * y1 + y2
    return 0.0 if den >= 0 else float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))


def _acf_spacing(v: np.ndarray, spacing_bins: float) -> float | None:
    """The spacing (bins) from the autocorrelation's peak near the largest whole multiple
    of ``spacing_bins`` within half the profile (gaps as zeros, normalised by the overlap)."""
    ok = np.isfinite(v)
    n = len(v)
    k = int((0.5 * n) // spacing_bins)
    if k < 1:
        return None
    z = np.where(ok, v, 0.0)
    w = ok.astype(np.float64)
    lag0 = k * spacing_bins
    lags = np.arange(max(1, int(lag0 - 0.3 * spacing_bins)),
                     min(n - 2, int(lag0 + 0.3 * spacing_bins) + 2))
    if len(lags) < 3:
        return None
    ac = np.array([np.dot(z[:-lag], z[lag:]) / max(np.dot(w[:-lag], w[lag:]), 1.0)
                   for lag in lags])
    i = int(np.argmax(ac))
    if i == 0 or i == len(lags) - 1:
        return None
    return float((lags[i] + _parabola(ac[i - 1], ac[i], ac[i + 1])) / k)


def imprint_spacing(station_mm, elevation_mm, noise_mm=None, intensity=None,
                    mm_per_px=None, wheel: Wheel | None = None,
                    band_mm: tuple[float, float] | None = None) -> SlipEstimate:
    """Imprint spacing and slip from a 1-D profile along the track.

    Args:
        station_mm: (m,) uniformly spaced station of each bin (ascending).
        elevation_mm: (m,) floor elevation per bin (NaN: empty bin).
        noise_mm: one-sigma noise of a bin's elevation (scalar or (m,)); None: the robust
            spread of the residual after the fitted fundamental.
        intensity: (m,) the image's mean grey value per bin (the second cue) or None.
        mm_per_px: ground mm per image pixel along the line (None: the pixel test is off).
        wheel: the wheel (:class:`lunarviz.terramechanics.rover.Wheel`; None or no grouser
            count: spacing only, slip None with "no wheel given").
        band_mm: the spacings searched (default: 0.25-1.6 p with a wheel, 8-200 mm without).

    Returns:
        The :class:`SlipEstimate`.
    """
    st = np.asarray(station_mm, np.float64)
    z = np.asarray(elevation_mm, np.float64)
    g = None if intensity is None else np.asarray(intensity, np.float64)
    m = len(st)
    length = float(st[-1] - st[0]) if m > 1 else 0.0
    mid = float(0.5 * (st[0] + st[-1])) if m else None
    kw = {"length_mm": length, "station_mm": mid}
    p = _pitch(wheel)
    if band_mm is None:
        band_mm = ((SPACING_BAND[0] * p, SPACING_BAND[1] * p) if p is not None
                   else NO_WHEEL_BAND_MM)
    lo, hi = float(band_mm[0]), float(band_mm[1])
    step = float(np.median(np.diff(st))) if m > 1 else BIN_MM
    lo = max(lo, 2.5 * step)  # below ~2.5 bins the binning itself washes a pattern out
    if mm_per_px is not None and math.isfinite(mm_per_px):
        lo_px = MIN_PX * float(mm_per_px)
    else:
        lo_px = 0.0
    ok = np.isfinite(z)
    if ok.sum() < 20 or length < MIN_CYCLES * lo:
        return _unresolved(f"profile too short: {ok.sum()} bins over {length:.0f} mm "
                           f"(>= 20 bins and {MIN_CYCLES:g} imprints of {lo:.0f} mm needed)",
                           **kw)
    hi = min(hi, length / MIN_CYCLES)
    if hi <= lo:
        return _unresolved(f"profile too short: {length:.0f} mm holds fewer than "
                           f"{MIN_CYCLES:g} imprints of the spacings searched "
                           f"({band_mm[0]:.0f}-{band_mm[1]:.0f} mm)", **kw)
    sig = max(2.0 * hi, 40.0) / step  # the high-pass: a Gaussian of twice the longest L
    zd = _highpass(z, sig)
    x = st[ok]
    f_lo, f_hi = 1.0 / hi, 1.0 / lo
    npad = 1 << int(math.ceil(math.log2(10 * m)))  # >= 10 x oversampled
    freqs_all = np.fft.rfftfreq(npad, step)
    band = np.flatnonzero((freqs_all >= f_lo) & (freqs_all <= f_hi))
    freqs = freqs_all[band]
    df = float(freqs_all[1])
    pz = _periodogram(zd, step, npad)[band]
    n_indep = max(1.0, (f_hi - f_lo) * length)
    if g is not None:
        okg = ok & np.isfinite(g)
        gd = _highpass(np.where(okg, g, np.nan), sig)
        pg = (_periodogram(gd, step, npad)[band] if okg.sum() >= 20
              else np.zeros(len(freqs)))
        power = 0.5 * (pz + pg)
    else:
        okg, gd, pg, power = None, None, np.zeros(len(freqs)), pz
    if not len(freqs):
        return _unresolved(f"profile too short for the spacings searched ({lo:.0f}-{hi:.0f} "
                           f"mm)", **kw)
    i = int(np.argmax(power))
    f = freqs[i]
    if 0 < i < len(freqs) - 1:
        f = f + df * _parabola(power[i - 1], power[i], power[i + 1])
    L_spec = 1.0 / f
    # the fundamental at the peak: amplitude and residual
    A = np.column_stack([np.cos(2 * np.pi * f * x), np.sin(2 * np.pi * f * x), np.ones(len(x))])
    coef, *_ = np.linalg.lstsq(A, zd[ok], rcond=None)
    amp = float(math.hypot(coef[0], coef[1]))
    relief = 2.0 * amp
    resid = zd[ok] - A @ coef
    if noise_mm is None:
        noise = float(1.4826 * np.median(np.abs(resid - np.median(resid))))
    else:
        nz = np.broadcast_to(np.asarray(noise_mm, np.float64), z.shape)[ok]
        nz = nz[np.isfinite(nz)]
        noise = float(np.median(nz)) if nz.size else float(np.std(resid))
    fap_z = _fap(float(pz[i]), int(ok.sum()), n_indep)
    fap_g = _fap(float(pg[i]), int(okg.sum()), n_indep) if okg is not None else 1.0
    fap = min(fap_z, fap_g)
    px = L_spec / mm_per_px if mm_per_px is not None and mm_per_px > 0 else None
    kw.update(relief_mm=relief, noise_mm=noise, fap=fap, px_per_imprint=px)
    if px is not None and L_spec < lo_px:
        return _unresolved(f"imprints not resolved: spacing {L_spec:.1f} mm covers {px:.1f} px "
                           f"(< {MIN_PX:g} px)", **kw)
    if fap > MAX_FAP:
        return _unresolved(f"imprints not resolved: no significant spacing (false-alarm "
                           f"probability {fap:.2g} > {MAX_FAP:g} at {L_spec:.1f} mm)", **kw)
    # the relief's sigma: that of a fitted sinusoid's crest-to-trough height
    s_relief = 2.0 * noise * math.sqrt(2.0 / ok.sum())
    contrast = None
    if okg is not None and okg.sum() >= 20:
        xg = st[okg]
        Ag = np.column_stack([np.cos(2 * np.pi * f * xg), np.sin(2 * np.pi * f * xg),
                              np.ones(len(xg))])
        cg, *_ = np.linalg.lstsq(Ag, gd[okg], rcond=None)
        mean_g = float(np.mean(g[okg]))
        contrast = 2.0 * math.hypot(cg[0], cg[1]) / mean_g if mean_g > 0 else None
    kw["contrast"] = contrast
    depth_ok = relief >= max(RELIEF_SIGMAS * s_relief, MIN_RELIEF_MM) and fap_z <= MAX_FAP
    image_ok = contrast is not None and contrast >= MIN_CONTRAST and fap_g <= MAX_FAP
    if not (depth_ok or image_ok):
        img = "" if contrast is None else (
            f"; the image's modulation {100 * contrast:.1f} % < {100 * MIN_CONTRAST:g} %")
        return _unresolved(f"imprints not resolved: relief {relief:.2f} mm < "
                           f"{max(RELIEF_SIGMAS * s_relief, MIN_RELIEF_MM):.2f} mm "
                           f"({RELIEF_SIGMAS:g} sigma {s_relief:.2f} mm of the relief in the "
                           f"depth noise {noise:.2f} mm, at least {MIN_RELIEF_MM:g} mm){img}",
                           **kw)
    kw["cue"] = "depth+image" if depth_ok and image_ok else ("depth" if depth_ok else "image")
    # refine by the autocorrelation of the better cue
    use = zd if kw["cue"] != "image" else gd
    L_acf = _acf_spacing(use, L_spec / step)
    L_acf = None if L_acf is None else L_acf * step
    L = L_spec if L_acf is None or abs(L_acf - L_spec) > 0.1 * L_spec else 0.5 * (L_spec + L_acf)
    # Cramer-Rao bound of the frequency of a sinusoid in white noise (Kay 1993)
    rms = float(np.std(resid)) if noise_mm is None else max(noise, float(np.std(resid)))
    T = length
    sf = math.sqrt(6.0 / ok.sum()) * rms / (math.pi * T * max(amp, 1e-9))
    sL = L * L * sf
    if L_acf is not None:
        sL = max(sL, 0.5 * abs(L_acf - L_spec))
    if p is None:
        why = ("no wheel given" if wheel is None else
               "the wheel has no grousers" if wheel.grouser_count == 0 else
               "no grouser_count given")
        return SlipEstimate(True, L, sL, None, None, why, **kw)
    return SlipEstimate(True, L, sL, 1.0 - L / p, sL / p, "", **kw)


@dataclass(frozen=True)
class RutSlip:
    """One rut's slip: over its whole length and per along-track window.

    Attributes:
        rut: rut id.
        whole: the estimate over the whole track.
        windows: one per profile section, the window centred on it (``station_mm``).
    """

    rut: int
    whole: SlipEstimate
    windows: tuple[SlipEstimate, ...]


def _bin_medians(b: np.ndarray, v: np.ndarray, nb: int) -> np.ndarray:
    """Per bin ``j`` of ``range(nb)`` the median of ``v[b == j]``, as ``np.median`` gives it
    (the middle value, or the mean of the two middle ones; NaN when the bin is empty or holds
    a NaN), for all bins from one sort."""
    out = np.full(nb, np.nan)
    if len(v) == 0:
        return out
    order = np.lexsort((v, b))  # by bin, then by value (NaN last)
    vs = v[order]
    cnt = np.bincount(b, minlength=nb)
    start = np.concatenate(([0], np.cumsum(cnt)[:-1]))
    has = cnt > 0
    lo = (start + (cnt - 1) // 2)[has]
    hi = (start + cnt // 2)[has]
    med = np.where(lo == hi, vs[lo], (vs[lo] + vs[hi]) / 2.0)
    last = (start + cnt - 1)[has]
    med[np.isnan(vs[last])] = np.nan
    out[has] = med
    return out


def _bin_stats(b, nb, elev, sg, gv, uvn):
    """Per bin ``j`` of ``range(nb)`` (``b``: each point's bin) the median elevation, its
    noise (the median finite sigma times sqrt(pi / 2) over the square root of the bin's
    count), the mean grey and the mean (u, v); NaN for an empty bin."""
    order = np.argsort(b, kind="stable")
    bounds = np.searchsorted(b[order], np.arange(nb + 1))
    cnt = np.diff(bounds)
    bounds = bounds.tolist()
    z = _bin_medians(b, elev, nb)
    fin = np.isfinite(sg)
    noise = _bin_medians(b[fin], sg[fin], nb) * math.sqrt(math.pi / 2) / np.sqrt(
        np.maximum(cnt, 1))  # a median's sigma
    noise[cnt == 0] = np.nan
    g = np.full(nb, np.nan)
    u = np.full((nb, 2), np.nan)
    gs, us = gv[order], uvn[order]  # each bin's points, contiguous and in the same order
    add = np.add.reduce  # what ndarray.mean sums with, then / count: bit for bit its answer
    for j in np.flatnonzero(cnt).tolist():
        a, b_ = bounds[j], bounds[j + 1]
        g[j] = add(gs[a:b_]) / (b_ - a)
        u[j] = add(us[a:b_], axis=0) / (b_ - a)
    return z, noise, g, u


def floor_line(points_mm, depth_mm, sigma_mm, grey, uv, own, profile, plane, width_mm,
               bin_mm: float = BIN_MM) -> dict | None:
    """The 1-D profile of a rut's floor along its centreline (the profile's section
    centres): per ``bin_mm`` bin of station, the median elevation of the points within
    ``FLOOR_HALF_WIDTH`` of the rut's width of the line, its noise (the points' median
    sigma over the square root of their count), the mean grey value and the ground mm per
    image pixel along the line. None when the profile has fewer than two sections."""
    from scipy.spatial import cKDTree

    secs = [s for s in profile.sections if np.isfinite(s.centre_mm).all()]
    if len(secs) < 2:
        return None
    e1, e2 = plane.basis()
    c3 = np.array([s.centre_mm for s in secs])
    st0 = np.array([s.station_mm for s in secs])
    dense = np.arange(st0[0], st0[-1] + 0.5, 1.0)
    c2 = np.stack([np.interp(dense, st0, c3 @ e1), np.interp(dense, st0, c3 @ e2)], axis=1)
    p = np.asarray(points_mm, np.float64)[own]
    q = np.stack([p @ e1, p @ e2], axis=1)
    dist, k = cKDTree(c2).query(q, distance_upper_bound=FLOOR_HALF_WIDTH * width_mm)
    near = np.isfinite(dist) & (k > 0) & (k < len(dense) - 1)  # not past the line's ends
    if near.sum() < 20:
        return None
    s = dense[k[near]]
    elev = -np.asarray(depth_mm, np.float64)[own][near]
    sg = np.asarray(sigma_mm, np.float64)[own][near]
    gv = np.asarray(grey, np.float64)[own][near]
    uvn = np.asarray(uv, np.float64)[own][near]
    edges = np.arange(dense[0], dense[-1] + bin_mm, bin_mm)
    b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(edges) - 2)
    z, noise, g, u = _bin_stats(b, len(edges) - 1, elev, sg, gv, uvn)
    ok = np.isfinite(u).all(axis=1)
    mm_per_px = None
    if ok.sum() >= 10:  # bins 50 mm apart: the points' spread across the line averages out
        j = np.flatnonzero(ok)
        k = max(1, int(round(50.0 / bin_mm)))
        a = j[:-k] if len(j) > k else j[:0]
        if len(a):
            pos = np.searchsorted(j, a + k)
            good = pos < len(j)
            a, b2 = a[good], j[np.minimum(pos[good], len(j) - 1)]
            du = np.linalg.norm(u[b2] - u[a], axis=1)
            ds = (b2 - a) * bin_mm
            good = du > 0
            if good.any():
                mm_per_px = float(np.median(ds[good] / du[good]))
    return {"station_mm": 0.5 * (edges[:-1] + edges[1:]), "elevation_mm": z,
            "noise_mm": noise, "grey": g, "mm_per_px_along": mm_per_px}


def profile_slip(line: dict, wheel: Wheel | None, stations=(),
                 window_mm: float = WINDOW_MM) -> tuple[SlipEstimate, tuple[SlipEstimate, ...]]:
    """The whole line's estimate and one per window of ``window_mm`` centred on each of
    ``stations`` (mm per pixel: the whole line's)."""
    st, z = line["station_mm"], line["elevation_mm"]
    whole = imprint_spacing(st, z, line["noise_mm"], line["grey"], line["mm_per_px_along"],
                            wheel)
    wins = []
    for c in stations:
        sel = np.abs(st - c) <= 0.5 * window_mm
        if sel.sum() < 20:
            wins.append(_unresolved("window outside the measured floor", station_mm=float(c)))
            continue
        e = imprint_spacing(st[sel], z[sel], line["noise_mm"][sel], line["grey"][sel],
                            line["mm_per_px_along"], wheel)
        wins.append(replace(e, station_mm=float(c)))
    return _with_window_scatter(whole, wins, window_mm), tuple(wins)


def _with_window_scatter(whole: SlipEstimate, wins: list[SlipEstimate],
                         window_mm: float) -> SlipEstimate:
    """``whole`` with its sigma at least the standard error of the resolved windows' spacing
    (their scatter over the square root of the independent windows they make): the bound of
    one sinusoid in white noise misses the station's errors and a slip that varies."""
    if not whole.resolved:
        return whole
    L = np.array([w.imprint_spacing_mm for w in wins if w.resolved])
    if len(L) < 3:
        return whole
    st = np.array([w.station_mm for w in wins if w.resolved])
    n_eff = max(1.0, (st.max() - st.min()) / window_mm + 1.0)
    sL = max(whole.spacing_sigma_mm, float(np.std(L, ddof=1)) / math.sqrt(n_eff))
    if whole.slip is None:
        return replace(whole, spacing_sigma_mm=sL)
    p = whole.imprint_spacing_mm / (1.0 - whole.slip)
    return replace(whole, spacing_sigma_mm=sL, slip_sigma=sL / p)


def rut_slips(rec, profiles, wheel: Wheel | None = None,
              window_mm: float = WINDOW_MM) -> dict[int, RutSlip]:
    """Every track's :class:`RutSlip` of a reconstruction (``rec``: points_mm, depth_mm,
    sigma_depth_mm, colour, uv, rut_id, plane, ruts), from its profile (``profiles`` of
    :func:`lunarviz.ground.profiles.rut_profiles`) and the session's ``wheel``
    (:func:`lunarviz.terramechanics.rover.rover_from_config`; None: spacing only).
    Depressions and ruts without a floor line get none."""
    if rec.plane is None or not profiles or rec.rut_id is None:
        return {}
    grey = np.asarray(rec.colour, np.float64).mean(axis=1)
    widths = {int(r.id): float(getattr(r, "width_mm", math.nan) or math.nan) for r in rec.ruts}
    out = {}
    for pr in profiles:
        if pr.kind != "track":
            continue
        w = widths.get(pr.rut, math.nan)
        w = w if math.isfinite(w) and w > 0 else 150.0
        own = np.asarray(rec.rut_id) == pr.rut
        line = floor_line(rec.points_mm, rec.depth_mm, rec.sigma_depth_mm, grey, rec.uv, own,
                          pr, rec.plane, w)
        if line is None:
            est = _unresolved("too few floor points along the centreline")
            out[pr.rut] = RutSlip(pr.rut, est, tuple(
                replace(est, station_mm=s.station_mm) for s in pr.sections))
            continue
        whole, wins = profile_slip(line, wheel, [s.station_mm for s in pr.sections], window_mm)
        out[pr.rut] = RutSlip(pr.rut, whole, wins)
    return out


def slip_columns(profiles, slips: dict[int, RutSlip]) -> tuple[dict, dict]:
    """profiles.csv's slip columns, one row per section in the order of
    :func:`lunarviz.ground.profiles.sections_table` (NaN where not resolved)."""
    cols = {"slip": [], "slip_sigma": [], "imprint_spacing_mm": []}
    for pr in profiles:
        rs = slips.get(pr.rut)
        for k, _ in enumerate(pr.sections):
            e = rs.windows[k] if rs is not None and k < len(rs.windows) else None
            for name, v in (("slip", e and e.slip), ("slip_sigma", e and e.slip_sigma),
                            ("imprint_spacing_mm", e and e.imprint_spacing_mm)):
                cols[name].append(math.nan if v is None else float(v))
    cols = {k: np.array(v, np.float64) for k, v in cols.items()}
    return cols, {k: "%.4f" for k in cols}


SLIP_FIELDS = ("slip", "slip_sigma", "imprint_spacing_mm", "resolved", "slip_reason")


def slip_text(rut: dict) -> str | None:
    """One line on a ruts.json rut's slip (None when it carries none: a depression, or a
    reconstruction made before slip was measured)."""
    if "resolved" not in rut:
        return None
    if not rut["resolved"]:
        return f"slip: {rut.get('slip_reason') or 'imprints not resolved'}"
    L = rut.get("imprint_spacing_mm")
    cue = rut.get("imprint_cue")
    where = f"imprints {L:.1f} mm apart" + (f", {cue} cue" if cue else "")
    if rut.get("slip") is None:
        return f"slip: not given ({rut.get('slip_reason')}); {where}"
    return f"slip: {rut['slip']:+.3f} +- {rut.get('slip_sigma') or 0:.3f} ({where})"
