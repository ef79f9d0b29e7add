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
above the noise of those points.

Libraries: numpy, OpenCV (through the finder's callbacks). Written here (no library does
it): the alternation of the smooth ground and the ripples, the rounds with the ruts left out.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..ground.ripples import RippleFitConfig, fit_ripples
from ..ground.terrain import TerrainConfig, fit_height_field, refine_terrain, robust_scale

# the ripples' geometry is also looked for above a surface this many times smoother
SMOOTHER = 3.0
# the joint fit starts about the smooth ground plus the field: a few rounds settle it
JOINT_ROUNDS = 6
# the field is judged on the points whose depth sigma is at most its amplitude / VISIBLE,
# when at least MIN_VISIBLE are (else on all)
VISIBLE = 3.0
MIN_VISIBLE = 1000


def _joint(plain, rip, P, sig, ground, xy, tcfg: TerrainConfig, smooth: float,
           d_plain: np.ndarray):
    """The smooth surface and the ripples' harmonics fitted together (robust, the ripples'
    geometry fixed; the first weights about the smooth ground ``plain`` (``d_plain``: its
    depth at ``P``) plus ``rip``): (the model with the ripples, the harmonics refitted)."""
    z = -plain.plane.depth_mm(P)
    cfg = dataclasses.replace(tcfg, smooth_mm=smooth, cell_mm=smooth / 4.0,
                              rounds=min(tcfg.rounds, JOINT_ROUNDS))
    use = ground & np.isfinite(z) & np.isfinite(sig)
    noise = float(np.median(sig[use]))
    B = rip.basis(xy)
    start = d_plain + z + B @ rip.coef
    tau0 = max(math.sqrt(max(robust_scale((z - start)[use]) ** 2 - noise**2, 0.0)), noise)
    coef: list = []
    g, _, _ = fit_height_field(xy, z, sig, use, cfg, tau0, basis=B, coef_out=coef,
                               start=start)
    rip = dataclasses.replace(rip, coef=np.asarray(coef))
    return dataclasses.replace(plain, grid=g, ripples=rip)


def _gain(rip) -> float:
    """The residual the field leaves over the one it was fitted to."""
    st = rip.stats
    return st["residual_after_mm"] / max(st["residual_before_mm"], 1e-9)


def with_ripples(base, P, sig, ground, use, xy, rcfg: RippleFitConfig,
                 tcfg: TerrainConfig, rounds: int = 2):
    """The smooth ground ``base`` with the ripples' field: its geometry from the height
    above the smooth ground or above a smoother one (the smooth surface follows long
    ripples in part), the smooth surface and the harmonics then fitted together, the
    geometry refined on the height above that surface (``rounds`` times); (model, report).
    """
    noise = float(np.median(sig[use])) if use.any() else 0.0
    smooth = (base.grid.smooth_mm if base.grid is not None and base.grid.smooth_mm
              else tcfg.smooth_mm)
    plain = dataclasses.replace(base, ripples=None)
    d_plain = plain.depth_mm(P)
    best, rep = None, {"used": False}
    for sm in (None, SMOOTHER * smooth):
        d_ref = d_plain if sm is None else refine_terrain(
            plain, P, sig, ground, tcfg, smooth_mm=sm, stat="ripples").depth_mm(P)
        # the geometry on an even subset (a few thousand points: the periodogram's peak
        # and the crests' shift are set long before); the harmonics on all, in _joint
        rip, r = fit_ripples(xy, -d_ref, use, noise,
                             dataclasses.replace(rcfg, max_points=rcfg.search_points),
                             gate=False, sigma=sig)
        # the one that explains more of its own ground's residual (above the smoother
        # ground a wave of metre-scale relief can be larger than short ripples)
        if rip is not None and (best is None or _gain(rip) < _gain(best)):
            best, rep = rip, r
    if best is None:
        return base, rep
    rip = best
    for i in range(rounds):
        model = _joint(plain, rip, P, sig, ground, xy, tcfg, smooth, d_plain)
        if i == rounds - 1:
            break
        height = -dataclasses.replace(model, ripples=None).depth_mm(P)
        got, _ = fit_ripples(xy, height, use, noise, rcfg, init=model.ripples, gate=False,
                             sigma=sig)
        rip = got if got is not None else model.ripples
    amp = model.ripples.amplitude_mm
    d1 = model.depth_mm(P)
    # judged where the field can be seen: the points whose sigma is at most a third of
    # its amplitude (far out, on a view to the horizon, the matcher's noise is larger than
    # the ripples)
    vis = use & (sig <= amp / VISIBLE)
    on = vis if vis.sum() >= MIN_VISIBLE else use
    s_plain, s1 = robust_scale(d_plain[on]), robust_scale(d1[on])
    # the joint fit's smooth surface alone (reported: ripples longer than the smooth
    # ground's smoothing are followed by the smooth ground in part, without the field as
    # well, so that the field lowers the ground's residual little)
    s_own = robust_scale(d1[on] - model.ripples(xy[on]))
    noise_on = float(np.median(sig[on]))
    rep = {**rep, "residual_smooth_mm": round(s_plain, 4),
           "residual_with_ripples_mm": round(s1, 4),
           "residual_own_smooth_mm": round(s_own, 4),
           "judged_on": (f"{int(on.sum())} points with sigma <= amplitude / {VISIBLE:g}"
                         if on is vis else f"all {int(on.sum())} points")}
    what = (f"the field ({amp:.2f} mm at {model.ripples.wavelength_mm:.0f} mm)")
    if s1 > rcfg.min_gain * s_plain:
        rep.update(used=False, reason=f"{what} lowers the ground's residual {s_plain:.2f} -> "
                   f"{s1:.2f} mm only ({rep['judged_on']})")
        return base, rep
    rep["judged_by"] = "the ground's residual"
    if amp < max(rcfg.min_amplitude_mm, rcfg.min_amplitude_noise * noise_on):
        rep.update(used=False, reason=f"{what} is within the noise ({noise_on:.2f} mm)")
        return base, rep
    rep["used"] = True
    return model, rep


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
    for _ in range(2):
        found = leave_out(det["cands"])[ys, xs]
        use = seen & ~found
        # (the second round searches the geometry again: kept from the first, whose ground
        # still held the ruts found only below ground plus ripples, a pothole pulled it off)
        got, rep = with_ripples(base, P, sig, ground & ~found, use, xy, rcfg, tcfg)
        if got.ripples is None:
            break
        model = got
        det = detect(model.depth_mm(P), inl & ~found)
    rep = dict(rep)
    if model.ripples is not None:
        rep = {**model.ripples.as_dict(), **rep}
    return model, det, rep


__all__ = ["ripple_ground", "with_ripples"]
