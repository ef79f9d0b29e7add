"""Ruts on sand ripples: the ripples made part of the ground before the ruts are looked for.

On rippled sand a rut's depth below a ground smooth at a few wheel widths carries the
ripples' troughs: pixel by pixel a 3 mm rut cannot be told from a trough of 3 mm ripples,
the mask spills into the troughs beside the rut, a rut parallel to the crests is taken for
one, and a trough alone is found as a phantom track. :func:`ripple_ground` fits the
ripples' periodic field (:func:`lunarviz.ground.ripples.fit_ripples`) to the ground's height
above the smooth ground model, away from the ruts found so far and their corridors, refits
the smooth ground under it (the two alternately: the smooth surface follows long ripples in
part), and looks for the ruts again below ground plus ripples; then fits the ripples once
more without the ruts that look found. The field is periodic, so it continues under a rut
from the ground around it whatever the rut's direction against the crests, and the rut's
depth below it is its own.

The field is used when, on the points where it can be seen (depth sigma at most a third of
its amplitude), it lowers the ground's robust residual enough and its amplitude stands
above the noise of those points. Ripples longer than the smooth ground's smoothing are
followed by the smooth ground itself, on the ground, so that the field lowers the residual
there little; under a rut, though, the smooth ground bridges from beside it and cannot follow
them. Such a field is used too when it is periodic over the ground it is judged on (at least
``min_cycles`` wavelengths across the crests), explains the height above the joint fit's own
smooth surface (its residual at most ``min_gain`` of that surface's), and leaves the ground's
residual no larger than the smooth ground's.

Cost: every fit runs on a subset (the searches on ``search_points``, the refinement on
``max_points``, the smooth surface's rounds on :func:`lunarviz.ground.terrain.
fit_height_field`'s own), so the heights are evaluated on those subsets alone, and the
smooth ground's figures once a stage; the second round searches only above the ground
(smooth or smoother) whose field the first round chose; a field is let go after its first
joint fit when it is clearly short of the gain rule.

Libraries: numpy, OpenCV (through the finder's callbacks). Written here (no library does
it): the alternation of the smooth ground and the ripples, the rounds with the ruts left out.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError
from ..ground.ripples import RippleFitConfig, fit_ripples
from ..ground.terrain import TerrainConfig, fit_height_field, robust_scale

# the ripples' geometry is also looked for above a surface this many times smoother
SMOOTHER = 3.0
# the joint fit starts about the smooth ground plus the field: a few rounds settle it
JOINT_ROUNDS = 6
# the field is judged on the points whose depth sigma is at most its amplitude / VISIBLE,
# when at least MIN_VISIBLE are (else on all)
VISIBLE = 3.0
MIN_VISIBLE = 1000
# after the first joint fit the field is let go when the ground's residual with it is above
# (min_gain + EARLY_MARGIN) times the smooth ground's: the refinement and the second joint
# fit lower that ratio little (docs/measured.md, "Ripple stage: cost and the horizon views")
EARLY_MARGIN = 0.05


@dataclass(frozen=True)
class _Smooth:
    """The smooth ground's figures at every point, computed once a stage: ``plain`` (the
    model without a field), ``xy`` its in-plane coordinates, ``z`` the heights above its
    plane, ``g`` the smooth ground's, ``d`` the depth below it, ``fin`` where it is finite."""

    plain: object
    xy: np.ndarray
    z: np.ndarray
    g: np.ndarray
    d: np.ndarray
    fin: np.ndarray


def _smooth(base, P) -> _Smooth:
    plain = dataclasses.replace(base, ripples=None)
    xy = plain.to_plane_xy(P)
    z = -plain.plane.depth_mm(P)
    g = plain.height_at(xy)
    d = -z + g  # = plain.depth_mm(P), from the parts kept
    return _Smooth(plain, xy, z, g, d, np.isfinite(d) & np.isfinite(xy).all(axis=1))


def _even(mask: np.ndarray, n: int) -> np.ndarray:
    """The indices of ``mask``, at most ``n`` of them (the even subset
    :func:`lunarviz.ground.ripples.fit_ripples` takes: seed 0, sorted)."""
    idx = np.flatnonzero(mask)
    if len(idx) > n:
        idx = np.sort(np.random.default_rng(0).choice(idx, n, replace=False))
    return idx


def _fit_on(sm: _Smooth, xy, grid, sub, sig, noise, rcfg, **kw):
    """:func:`fit_ripples` on the points ``sub``, the heights there above the smooth surface
    ``grid`` over the smooth ground's plane (``None``: the smooth ground itself)."""
    h = -sm.d[sub] if grid is None else -(-sm.z[sub] + grid(sm.xy[sub]))
    return fit_ripples(xy[sub], h, np.ones(len(sub), bool), noise, rcfg, gate=False,
                       sigma=sig[sub], **kw)


def _smoother(sm: _Smooth, sig, ground, tcfg: TerrainConfig, smooth_mm: float):
    """The smooth ground refitted ``smooth_mm`` smooth on ``ground``, from its own heights
    (what :func:`lunarviz.ground.terrain.refine_terrain` does with ``smooth_mm``, its
    figures at every point already in hand): the height grid."""
    use = ground & np.isfinite(sm.z) & np.isfinite(sig)
    if use.sum() < 20:
        raise GeometryError(f"only {int(use.sum())} ground points beside the ruts: too few to "
                            "refine the ground model")
    noise = float(np.median(np.maximum(sig[use], 1e-3)))
    tau = math.sqrt(max(robust_scale(sm.d[use]) ** 2 - noise**2, 0.0))
    cfg = dataclasses.replace(tcfg, smooth_mm=smooth_mm, cell_mm=smooth_mm / 4.0)
    g, _, _ = fit_height_field(sm.xy, sm.z, sig, use, cfg, max(tau, noise),
                               start=sm.g)
    return g


def _joint(sm: _Smooth, rip, sig, ground, xy, tcfg: TerrainConfig, smooth: float):
    """The smooth surface and the ripples' harmonics fitted together (robust, the ripples'
    geometry fixed; the first weights about the smooth ground plus ``rip``): (the model with
    the ripples, the harmonics refitted)."""
    cfg = dataclasses.replace(tcfg, smooth_mm=smooth, cell_mm=smooth / 4.0,
                              rounds=min(tcfg.rounds, JOINT_ROUNDS))
    use = ground & np.isfinite(sm.z) & np.isfinite(sig)
    noise = float(np.median(sig[use]))
    # the harmonics where the fit reads them (its points are among ``use``)
    B = np.zeros((len(sm.z), 2 * (len(rip.coef) // 2)))
    B[use] = rip.basis(xy[use])
    start = sm.d + sm.z + B @ rip.coef
    tau0 = max(math.sqrt(max(robust_scale((sm.z - start)[use]) ** 2 - noise**2, 0.0)), noise)
    coef: list = []
    g, _, _ = fit_height_field(xy, sm.z, sig, use, cfg, tau0, basis=B, coef_out=coef,
                               start=start)
    rip = dataclasses.replace(rip, coef=np.asarray(coef))
    return dataclasses.replace(sm.plain, grid=g, ripples=rip)


def _gain(rip) -> float:
    """The residual the field leaves over the one it was fitted to."""
    st = rip.stats
    return st["residual_after_mm"] / max(st["residual_before_mm"], 1e-9)


def _judge(sm: _Smooth, model, use, sig, xy):
    """The ground's residual without and with the field on the points that can see it:
    (s_plain, s_with, s_own, the wavelengths the points span across the crests, the points'
    noise, the points, whether they are the visible ones)."""
    amp = model.ripples.amplitude_mm
    # judged where the field can be seen: the points whose sigma is at most a third of
    # its amplitude (far out, on a view to the horizon, the matcher's noise is larger than
    # the ripples)
    vis = use & (sig <= amp / VISIBLE)
    on = vis if vis.sum() >= MIN_VISIBLE else use
    d1 = -sm.z[on] + (model.grid(sm.xy[on]) + model.ripples(sm.xy[on]))
    s_plain, s1 = robust_scale(sm.d[on]), robust_scale(d1)
    # the joint fit's smooth surface alone (reported: ripples longer than the smooth
    # ground's smoothing are followed by the smooth ground in part, without the field as
    # well, so that the field lowers the ground's residual little)
    s_own = robust_scale(d1 - model.ripples(xy[on]))
    cycles = model.ripples.cycles(sm.xy[on])
    return s_plain, s1, s_own, cycles, float(np.median(sig[on])), on, on is vis


def _periodic(s_plain, s1, s_own, cycles, rcfg) -> bool:
    """The field's second way in (module docstring): periodic over the judged ground,
    explaining the height above its own smooth surface, no worse than the smooth ground."""
    return cycles >= rcfg.min_cycles and s1 <= rcfg.min_gain * s_own and s1 <= s_plain


def with_ripples(base, P, sig, ground, use, xy, rcfg: RippleFitConfig,
                 tcfg: TerrainConfig, rounds: int = 2):
    """The smooth ground ``base`` with the ripples' field: its geometry from the height
    above the smooth ground or above a smoother one (the smooth surface follows long
    ripples in part), the smooth surface and the harmonics then fitted together, the
    geometry refined on the height above that surface (``rounds`` times); (model, report).
    ``xy``: the points' in-plane coordinates over ``base``'s plane."""
    model, rep, _, _ = _with_ripples(_smooth(base, P), base, sig, ground, use, xy, rcfg,
                                     tcfg, rounds)
    return model, rep


def _with_ripples(sm: _Smooth, base, sig, ground, use, xy, rcfg: RippleFitConfig,
                  tcfg: TerrainConfig, rounds: int = 2, above=(None, SMOOTHER)):
    """:func:`with_ripples` on the smooth ground's figures ``sm``, the geometry searched
    above the grounds ``above`` (None: the smooth one; a factor: that many times smoother):
    (model, report, the depth below the model at every point when the field is used, the
    ground the field was found above)."""
    noise = float(np.median(sig[use])) if use.any() else 0.0
    smooth = (base.grid.smooth_mm if base.grid is not None and base.grid.smooth_mm
              else tcfg.smooth_mm)
    can = use & sm.fin  # the points fit_ripples may read
    best, rep, won = None, {"used": False}, None
    for k in above:
        grid = None if k is None else _smoother(sm, sig, ground, tcfg, k * smooth)
        # the geometry on an even subset (a few thousand points: the periodogram's peak
        # and the crests' shift are set long before); the harmonics on all, in _joint
        rip, r = _fit_on(sm, xy, grid, _even(can, rcfg.search_points), sig, noise,
                         dataclasses.replace(rcfg, max_points=rcfg.search_points))
        # the one that explains more of its own ground's residual (above the smoother
        # ground a wave of metre-scale relief can be larger than short ripples)
        if rip is not None and (best is None or _gain(rip) < _gain(best)):
            best, rep, won = rip, r, k
    if best is None:
        return base, rep, None, None
    rip, sub = best, None
    for i in range(rounds):
        model = _joint(sm, rip, sig, ground, xy, tcfg, smooth)
        if i == rounds - 1:
            break
        if i == 0 and rounds > 1:
            # a field clearly short of the gain rule is let go before its refinement
            s_plain, s1, s_own, cycles, _, _, _ = _judge(sm, model, use, sig, xy)
            if (s1 > (rcfg.min_gain + EARLY_MARGIN) * s_plain
                    and not _periodic(s_plain, s1, s_own, cycles, rcfg)):
                rep = {**rep, "residual_smooth_mm": round(s_plain, 4),
                       "residual_with_ripples_mm": round(s1, 4), "used": False,
                       "reason": f"the field ({model.ripples.amplitude_mm:.2f} mm at "
                       f"{model.ripples.wavelength_mm:.0f} mm) lowers the ground's residual "
                       f"{s_plain:.2f} -> {s1:.2f} mm only (after its first joint fit)"}
                return base, rep, None, won
        if sub is None:
            sub = _even(can, rcfg.max_points)
        got, _ = _fit_on(sm, xy, model.grid, sub, sig, noise, rcfg, init=model.ripples)
        rip = got if got is not None else model.ripples
    amp = model.ripples.amplitude_mm
    s_plain, s1, s_own, cycles, noise_on, on, is_vis = _judge(sm, model, use, sig, xy)
    rep = {**rep, "residual_smooth_mm": round(s_plain, 4),
           "residual_with_ripples_mm": round(s1, 4),
           "residual_own_smooth_mm": round(s_own, 4), "cycles": round(cycles, 2),
           "judged_on": (f"{int(on.sum())} points with sigma <= amplitude / {VISIBLE:g}"
                         if is_vis else f"all {int(on.sum())} points")}
    what = (f"the field ({amp:.2f} mm at {model.ripples.wavelength_mm:.0f} mm)")
    if s1 <= rcfg.min_gain * s_plain:
        rep["judged_by"] = "the ground's residual"
    elif _periodic(s_plain, s1, s_own, cycles, rcfg):
        rep["judged_by"] = (f"periodic over {cycles:.1f} wavelengths, the height above its own "
                            f"smooth surface {s_own:.2f} -> {s1:.2f} mm")
    else:
        rep.update(used=False, reason=f"{what} lowers the ground's residual {s_plain:.2f} -> "
                   f"{s1:.2f} mm only ({rep['judged_on']})")
        return base, rep, None, won
    if amp < max(rcfg.min_amplitude_mm, rcfg.min_amplitude_noise * noise_on):
        rep.update(used=False, reason=f"{what} is within the noise ({noise_on:.2f} mm)")
        return base, rep, None, won
    rep["used"] = True
    d1 = -sm.z + (model.grid(sm.xy) + model.ripples(sm.xy))  # = model.depth_mm(P)
    return model, rep, d1, won


def ripple_ground(base, P, sig, xy, ground, seen, ys, xs, det, detect, leave_out,
                  rcfg: RippleFitConfig, tcfg: TerrainConfig, inl):
    """The ground model with the sand ripples' field, and the ruts looked for below it.

    Args:
        base: the run's smooth ground model (kind "surface").
        P, sig: (n, 3) coarse points and their depth sigma along the normal.
        xy: (n, 2) their in-plane coordinates.
        ground: (n,) bool, the ground fit's points (the smooth surface's refits rest on them,
            the ruts found left out).
        seen: (n,) bool, the points the ripples may be read from (in range, no rock, low
            noise).
        ys, xs: (n,) the points' coarse pixels.
        det: the finder's detection below ``base``; ``detect(depth, inl)`` looks again;
            ``leave_out(cands)`` is the coarse-pixel mask of the ruts found and their
            corridors.
        rcfg, tcfg: the ripple fit's and the ground model's parameters.
        inl: (n,) bool, the ground inliers the noise model is read from.

    Returns:
        (the model (``base`` when no ripple field is found), the detection below it, the
        report dict).
    """
    model, rep = base, {"used": False}
    sm, above = _smooth(base, P), (None, SMOOTHER)
    for _ in range(2):
        found = leave_out(det["cands"])[ys, xs]
        use = seen & ~found
        # the second round searches the geometry again (kept from the first, whose ground
        # still held the ruts found only below ground plus ripples, a pothole pulled it
        # off), but only above the ground whose field the first round chose
        got, rep, d1, won = _with_ripples(sm, base, sig, ground & ~found, use, xy, rcfg,
                                          tcfg, above=above)
        if got.ripples is None:
            break
        model, above = got, (won,)
        det = detect(d1, inl & ~found)
    rep = dict(rep)
    if model.ripples is not None:
        rep = {**model.ripples.as_dict(), **rep}
    return model, det, rep


__all__ = ["ripple_ground", "with_ripples"]
