"""A verdict on every result: ok, doubtful or failed, each reason a measured figure against its
limit (issue 11, part 3).

The pipeline measures a handful of figures while it runs (how well the ground plane fits, how
much of the rut lies on no surface, whether the disparity search matches what the rig can see,
how many rut points there are, how many depths are outside the soil model's range or physically
impossible, whether the ground is where the camera pose says it should be) and hands them to
:func:`assess` as a plain dict. Each figure is checked against the limits of
:class:`VerdictLimits` (``[reconstruct.verdict]`` of session.toml); a figure that is missing or
None (or NaN) is not an error: its check is listed as ``not measured`` and decides nothing.

The verdict is the worst status of the checks:

* ``ok``: every measured figure is within its limits;
* ``doubtful``: a figure is past its doubtful limit: the numbers are written, but a person should
  look before using them;
* ``failed``: a figure is past its failed limit (or the reconstruction has no millimetres): the
  depths, states and hardnesses are not a measurement of a rut.

Zero ruts is a valid answer ("no rut in this pair"): the rut-point check is then ok.

Pure and headless: no I/O, no logging of its own; the CLI prints, the viewer shows a banner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OK, DOUBTFUL, FAILED, NOT_MEASURED = "ok", "doubtful", "failed", "not measured"
_RANK = {NOT_MEASURED: -1, OK: 0, DOUBTFUL: 1, FAILED: 2}
#: the colour of each verdict wherever one is drawn (the viewer's banner and traverse map, the
#: traverse plots): green ok, amber doubtful, red failed
VERDICT_COLOURS = {OK: "#2e7d32", DOUBTFUL: "#ffb300", FAILED: "#c62828"}


def verdict_rgb(verdict: str) -> tuple[int, int, int]:
    """:data:`VERDICT_COLOURS` of ``verdict`` as an (r, g, b) tuple of 0-255 ints."""
    h = VERDICT_COLOURS[verdict]
    return tuple(int(h[i:i + 2], 16) for i in (1, 3, 5))


@dataclass(frozen=True)
class VerdictLimits:
    """The limits of every check (``[reconstruct.verdict]`` of session.toml).

    "doubtful" limits flag a result a person should look at; "failed" limits flag one that is
    not a rut measurement at all. A check with only a doubtful limit never fails on its own.

    Attributes:
        ground_points_doubtful: fewer points offered to the plane fit is doubtful. 300 points
            put the plane's offset within ~sigma/17 of the truth (sigma/sqrt(n)), well under the
            depth noise; the demo's ground ring holds tens of thousands.
        ground_points_failed: fewer is failed: the pipeline's own minimum for a plane
            (``ReconstructConfig.min_ground_points``, 30).
        ground_inlier_doubtful: a lower share of the ground points within the RANSAC band of
            the fitted plane is doubtful. Undisturbed ground around a rut is a plane to within
            the noise, so nearly all of it is inlier (the demo: > 0.9); below 0.6 a large part
            of the "ground" is something else (rocks, the rut, sky mismatches).
        ground_inlier_failed: below 0.3 the plane is a minority model: it may not be the
            ground at all (Middlebury's Motorcycle gives such fits).
        ground_rms_sigma_factor, ground_rms_floor_mm: the ground points' RMS about the
            ground model (the plane, or the surface model on terrain that is not a plane:
            :mod:`lunarviz.ground.terrain`; a ground that is not a plane is no fault when
            the surface fits) is doubtful above ``factor x sigma + floor``, sigma being the
            matcher's own median depth sigma of the ground points (per pixel, never the
            terrain's relief). 3 sigma is the usual noise bound; the 0.5 mm floor is the
            micro-relief of undisturbed regolith (grains, clods) that no matcher removes and
            that is not a fault. Doubtful only: a rough ground blurs depths but does not make
            them wrong (the inlier band bounds the RMS anyway).
        no_surface_doubtful: a larger share of the rut mask on no surface (sky, black,
            saturated, textureless) is doubtful: a few percent at the mask's edges (dilation,
            wall shadows judged black) is normal, more is not.
        no_surface_failed: above a quarter the mask is not on a rut (issue 11: a mask a third of
            which lay in the sky matched the rut poorly).
        disparity_slack_px: the searched disparity range may overhang the rig's by this many
            pixels in all before it is doubtful: SGBM searches in steps of 16 px.
        disparity_failed_frac: the overhang is failed beyond this fraction of the rig's own
            range width (the search is then twice what the rig can see: the range was
            estimated from something that is not the surface, e.g. the sky), and so is a
            search that does not meet the rig's range at all.
        rut_points_doubtful: ruts found but fewer rut points is doubtful: a state histogram and
            the overlap rule's 10 neighbours per point need a few hundred points (the demo's
            rut has ~10^5).
        rut_points_failed: fewer is failed: nothing to judge a state on. (Zero ruts found is
            ok: "no rut in this pair".)
        outside_calibrated_doubtful: a larger share of rut depths outside the soil model's
            ``calibrated_depth_mm`` is doubtful: their hardness is an extrapolation of the
            penetrometer fits. A fifth leaves room for the rim points of a rut (depths near 0,
            half of them below it by noise). Doubtful only: the depths may well be right (a
            40 mm pothole); the hardness is flagged per point.
        implausible_doubtful: a larger share of physically impossible rut depths (see
            :func:`lunarviz.soil.implausible_depth`) is doubtful: they get no hardness, and a
            few are isolated mismatches.
        implausible_failed: above a tenth the matcher measured something that is not the
            ground (the road pair's -701 m to +16 m).
        implausible_depth_factor, rough_ground_mm: what is impossible: deeper than this factor
            times the upper end of the soil model's calibrated range (275 mm for the paper's),
            or above the ground plane by more than ``rough_ground_mm`` (stones and berms reach
            a few centimetres; 50 mm). Passed to :func:`lunarviz.soil.classify` and
            :func:`lunarviz.soil.implausible_depth` by the pipeline.
        tilt_doubtful_deg: a larger angle between the fitted ground normal and the one the
            camera pose predicts is doubtful. A rover's pose (mast pitch, IMU) is known to a
            degree or two and the ground ahead of the wheels is within ~10 deg of the ground
            under them on terrain a rover drives.
        tilt_failed_deg: beyond 25 deg (steeper than the slopes rovers are allowed on) the
            plane is a rock face, a wall or the background.
        camera_height_doubtful_mm: a camera height above the fitted plane outside this range
            is doubtful: 0.15 m (a camera that low sees no rut floor) to 4 m (above any rover
            mast, 1.5 m for the paper's rig and Yutu, ~2 m for Navcams, and lab gantries).
        camera_height_failed_mm: outside this range the plane cannot be the ground the rig
            stands on (2 cm to 20 m).
        usable_doubtful: a smaller share of the left image where stereo can work is doubtful:
            a rover view with sky keeps about half; a fifth is a view mostly of sky or shadow.
        usable_failed: below 5 % there is next to nothing to measure.
        detectable_doubtful: a smaller share of the measured surface (within the rut finder's
            range) where a rut can start is doubtful: the matcher's depth noise and the
            ground's robust scale about its model both within ``max_seed_sigma_mm`` (the
            second is what the finder gates on: ruts the model follows, or relief it does
            not, widen it). "No rut" there may only mean "none the rig could see" (a
            horizon view keeps ~0.6, the demo's 45 deg view 1.0).
        unmeasured_doubtful: more regions inside the ground that neither the dense pass nor
            its second, local pass (:mod:`lunarviz.stereo.infill`) could match is doubtful: a
            rut or a pothole there (often a shadowed one) is not measured, and "no rut" would
            be silent about it.
        dropped_doubtful_mm2: a coarse track the fine pass dropped because it could not
            match it (``lunarviz.rutfinding.dropped``, reason "unmatched") this large or
            larger is doubtful: a wheel rut may be there and is not measured (2500 mm^2: a
            wheel's width squared); so is a depression that large when no rut is kept (the
            answer would be a silent "no rut"). A depression dropped beside measured ruts (a
            far crater) and those the fine points refute ("shallow") are listed in
            ruts.json, not judged ...
        refuted_depth_factor: ... unless the coarse pass read a refuted track (with no rut
            kept, any refuted rut) at least this many times the detectable depth deep
            (median): two passes of one matcher that disagree that far beyond its noise are
            not a refutation (the fine pass's refitted ground may have followed the rut), and
            a "no rut" over it would be a false one: doubtful.
        epipolar_median_doubtful_px, epipolar_p95_doubtful_px: a pair rectified through its
            cameras' own models whose feature matches keep a larger vertical offset after the
            epipolar check (:mod:`lunarviz.stereo.epipolar`; median or 95th percentile of
            |row left - row right|) is doubtful: SGBM's block matching loses precision past a
            few tenths of a pixel, and the check's own target is 0.2 / 0.6 px.
        epipolar_median_failed_px, epipolar_p95_failed_px: beyond these the pair is not
            rectified (the check refines the pose above 0.5 px median): the matches along
            rows are not of the same points.
    """

    ground_points_doubtful: int = 300
    ground_points_failed: int = 30
    ground_inlier_doubtful: float = 0.60
    ground_inlier_failed: float = 0.30
    ground_rms_sigma_factor: float = 3.0
    ground_rms_floor_mm: float = 0.5
    no_surface_doubtful: float = 0.05
    no_surface_failed: float = 0.25
    disparity_slack_px: float = 16.0
    disparity_failed_frac: float = 1.0
    rut_points_doubtful: int = 200
    rut_points_failed: int = 10
    outside_calibrated_doubtful: float = 0.20
    implausible_doubtful: float = 0.01
    implausible_failed: float = 0.10
    implausible_depth_factor: float = 10.0
    rough_ground_mm: float = 50.0
    tilt_doubtful_deg: float = 10.0
    tilt_failed_deg: float = 25.0
    camera_height_doubtful_mm: tuple[float, float] = (150.0, 4000.0)
    camera_height_failed_mm: tuple[float, float] = (20.0, 20000.0)
    usable_doubtful: float = 0.20
    usable_failed: float = 0.05
    detectable_doubtful: float = 0.30
    unmeasured_doubtful: int = 0
    dropped_doubtful_mm2: float = 2500.0
    refuted_depth_factor: float = 3.0
    epipolar_median_doubtful_px: float = 0.2
    epipolar_p95_doubtful_px: float = 0.6
    epipolar_median_failed_px: float = 1.0
    epipolar_p95_failed_px: float = 2.0


@dataclass(frozen=True)
class Check:
    """One check: the measured figure, the limit it was compared with, the outcome.

    Attributes:
        name: short key (``ground_inlier_fraction``...).
        value: the measured figure (None when not measured).
        limit: the limit crossed (doubtful or failed), or the doubtful limit when ok; None
            when the check has no limit (not measured, metric).
        status: "ok", "doubtful", "failed" or "not measured".
        text: one sentence: the figure against its limit, and what it means.
    """

    name: str
    value: object
    limit: object
    status: str
    text: str

    def as_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "limit": self.limit,
                "status": self.status, "text": self.text}


@dataclass(frozen=True)
class Verdict:
    """The verdict on one result.

    Attributes:
        status: "ok", "doubtful" or "failed" (the worst of the checks).
        reasons: the checks that are doubtful or failed, worst first.
        checks: every check, in a fixed order (not measured ones included).
    """

    status: str
    reasons: tuple[Check, ...]
    checks: tuple[Check, ...]

    @property
    def reason_texts(self) -> list[str]:
        return [c.text for c in self.reasons]

    def as_dict(self) -> dict:
        """``{"verdict", "verdict_reasons", "checks"}``, merged into report.json."""
        return {"verdict": self.status, "verdict_reasons": self.reason_texts,
                "checks": {c.name: c.as_dict() for c in self.checks}}


def _num(v) -> float | None:
    """A finite-or-infinite float, or None for missing / None / NaN / not a number."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def _count(v: float):
    """A count as an int (JSON shows 5000, not 5000.0); infinities stay floats."""
    return int(v) if math.isfinite(v) else v


def _g(v: float) -> str:
    """A figure in a sentence: 3 significant digits, no exponent for everyday sizes."""
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v == int(v) and abs(v) < 1e6:
        return str(int(v))
    return f"{v:.3g}" if abs(v) < 1e-2 or abs(v) >= 1e3 else f"{v:.2f}"


def _not_measured(name: str, what: str) -> Check:
    return Check(name, None, None, NOT_MEASURED, f"{what}: not measured")


def _low(name, what, v, doubtful, failed, meaning, fmt=_g) -> Check:
    """A figure that must not be low: failed below ``failed``, doubtful below ``doubtful``."""
    if failed is not None and v < failed:
        return Check(name, v, failed, FAILED, f"{what} {fmt(v)} < {fmt(failed)}: {meaning}")
    if v < doubtful:
        return Check(name, v, doubtful, DOUBTFUL, f"{what} {fmt(v)} < {fmt(doubtful)}: {meaning}")
    return Check(name, v, doubtful, OK, f"{what} {fmt(v)} >= {fmt(doubtful)}")


def _high(name, what, v, doubtful, failed, meaning, fmt=_g) -> Check:
    """A figure that must not be high: failed above ``failed``, doubtful above ``doubtful``."""
    if failed is not None and v > failed:
        return Check(name, v, failed, FAILED, f"{what} {fmt(v)} > {fmt(failed)}: {meaning}")
    if v > doubtful:
        return Check(name, v, doubtful, DOUBTFUL, f"{what} {fmt(v)} > {fmt(doubtful)}: {meaning}")
    return Check(name, v, doubtful, OK, f"{what} {fmt(v)} <= {fmt(doubtful)}")


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %" if 0 < abs(v) < 0.1 else f"{100 * v:.0f} %"


def _range(r) -> tuple[float, float] | None:
    if r is None or isinstance(r, (str, bytes)):
        return None
    try:
        lo, hi = (_num(x) for x in r)
    except (TypeError, ValueError):
        return None
    if lo is None or hi is None:
        return None
    return (min(lo, hi), max(lo, hi))


def _check_metric(f: dict, lim: VerdictLimits) -> Check:
    m = f.get("metric")
    if m is None:
        return _not_measured("metric", "units")
    if not bool(m):
        why = f.get("uncalibrated_reason")
        return Check("metric", False, True, FAILED,
                     "projective reconstruction (no millimetres): no depth, state or hardness"
                     + (f" ({why})" if why else ""))
    return Check("metric", True, True, OK, "millimetres (calibrated or baseline-scaled)")


def _check_ground_points(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("ground_points"))
    if v is None:
        return _not_measured("ground_points", "ground points")
    return _low("ground_points", "ground points", _count(v), lim.ground_points_doubtful,
                lim.ground_points_failed, "too few for a trustworthy ground plane")


def _check_inliers(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("ground_inlier_fraction"))
    if v is None:
        return _not_measured("ground_inlier_fraction", "ground inlier fraction")
    return _low("ground_inlier_fraction", "ground inlier fraction", v, lim.ground_inlier_doubtful,
                lim.ground_inlier_failed, "the plane fit may not be on the ground",
                fmt=lambda x: f"{x:.2f}")


def _check_rms(f: dict, lim: VerdictLimits) -> Check:
    rms, sigma = _num(f.get("ground_rms_mm")), _num(f.get("ground_sigma_mm"))
    if rms is None or sigma is None:
        return _not_measured("ground_rms", "ground RMS against the predicted sigma")
    model = f.get("ground_model")
    about = f" about the {model}" if model in ("surface", "quadratic") else ""
    limit = lim.ground_rms_sigma_factor * sigma + lim.ground_rms_floor_mm
    what = (f"ground RMS{about} {rms:.2f} mm {'>' if rms > limit else '<='} {limit:.2f} mm "
            f"({lim.ground_rms_sigma_factor:g} x the matcher's sigma {sigma:.2f} mm + "
            f"{lim.ground_rms_floor_mm:g} mm)")
    if rms > limit:
        meaning = (": the ground is rougher than the noise even about the smooth surface "
                   "model" if about else ": the ground is rougher than the noise, or not a "
                   "plane (ground_model = \"auto\" or \"surface\" follows relief)")
        return Check("ground_rms", rms, limit, DOUBTFUL, what + meaning)
    return Check("ground_rms", rms, limit, OK, what)


def _check_no_surface(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("rut_no_surface_fraction"))
    if v is None:
        return _not_measured("rut_no_surface_fraction", "share of the rut on no surface")
    return _high("rut_no_surface_fraction", "share of the rut mask on no surface", v,
                 lim.no_surface_doubtful, lim.no_surface_failed,
                 "the rut mask lies partly on sky, black, saturated or textureless areas",
                 fmt=_pct)


def _check_disparity(f: dict, lim: VerdictLimits) -> Check:
    name = "disparity_range"
    s, r = _range(f.get("disparity_range_px")), _range(f.get("rig_disparity_range_px"))
    if s is None or r is None:
        return _not_measured(name, "disparity range against the rig's")
    inter = max(0.0, min(s[1], r[1]) - max(s[0], r[0]))
    over = (s[1] - s[0]) - inter
    rig_w = r[1] - r[0]
    failed = max(lim.disparity_slack_px, lim.disparity_failed_frac * rig_w)
    what = (f"disparity search {_g(s[0])} to {_g(s[1])} px against the rig's "
            f"{_g(r[0])} to {_g(r[1])} px")
    if inter <= 0 and s[1] > s[0]:
        return Check(name, over, 0.0, FAILED,
                     f"{what}: outside what the rig can see (the range was not estimated from "
                     "the surface)")
    if over > failed:
        return Check(name, over, failed, FAILED,
                     f"{what}: {_g(over)} px outside > {_g(failed)} px (the range was not "
                     "estimated from the surface)")
    if over > lim.disparity_slack_px:
        return Check(name, over, lim.disparity_slack_px, DOUBTFUL,
                     f"{what}: {_g(over)} px outside > {_g(lim.disparity_slack_px)} px (part of "
                     "the search is beyond what the rig can see)")
    return Check(name, over, lim.disparity_slack_px, OK,
                 f"{what}: {_g(over)} px outside <= {_g(lim.disparity_slack_px)} px")


def _check_rut_points(f: dict, lim: VerdictLimits) -> Check:
    name = "rut_points"
    n_ruts, v = _num(f.get("n_ruts")), _num(f.get("rut_points"))
    if n_ruts is not None and n_ruts == 0:
        return Check(name, _count(v or 0), None, OK, "no rut in this pair")
    if v is None:
        return _not_measured(name, "rut points")
    what = "rut points" if n_ruts is None else f"rut points ({_g(n_ruts)} ruts found)"
    return _low(name, what, _count(v), lim.rut_points_doubtful, lim.rut_points_failed,
                "too few to judge the soil on")


def _check_calibrated(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("depth_outside_calibrated_fraction"))
    if v is None:
        return _not_measured("depth_outside_calibrated_fraction",
                             "share of rut depths outside the soil model's calibrated range")
    return _high("depth_outside_calibrated_fraction",
                 "share of rut depths outside the soil model's calibrated range", v,
                 lim.outside_calibrated_doubtful, None,
                 "their hardness is an extrapolation of the penetrometer fits", fmt=_pct)


def _check_implausible(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("implausible_depth_fraction"))
    if v is None:
        return _not_measured("implausible_depth_fraction", "share of implausible rut depths")
    return _high("implausible_depth_fraction", "share of physically impossible rut depths", v,
                 lim.implausible_doubtful, lim.implausible_failed,
                 "the matcher measured something that is not the ground there (no hardness "
                 "given)", fmt=_pct)


def _check_tilt(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("plane_tilt_deg"))
    if v is None:
        return _not_measured("plane_tilt_deg", "ground tilt against the camera pose (no pose "
                             "known)")
    return _high("plane_tilt_deg", "ground plane tilt against the camera pose", abs(v),
                 lim.tilt_doubtful_deg, lim.tilt_failed_deg,
                 "the fitted plane is not where the pose puts the ground",
                 fmt=lambda x: f"{x:.1f} deg")


def _check_height(f: dict, lim: VerdictLimits) -> Check:
    name = "camera_height_mm"
    v = _num(f.get(name))
    if v is None:
        return _not_measured(name, "camera height above the ground plane")
    (d_lo, d_hi), (f_lo, f_hi) = lim.camera_height_doubtful_mm, lim.camera_height_failed_mm
    what = f"camera height above the ground plane {_g(round(v))} mm"
    meaning = "the plane is not the ground the rig stands on"
    if v < f_lo or v > f_hi:
        side = "<" if v < f_lo else ">"
        return Check(name, v, [f_lo, f_hi], FAILED,
                     f"{what} {side} {_g(f_lo if v < f_lo else f_hi)} mm: {meaning}")
    if v < d_lo or v > d_hi:
        side = "<" if v < d_lo else ">"
        return Check(name, v, [d_lo, d_hi], DOUBTFUL,
                     f"{what} {side} {_g(d_lo if v < d_lo else d_hi)} mm: implausible for a "
                     "rover or lab rig")
    return Check(name, v, [d_lo, d_hi], OK, f"{what} within {_g(d_lo)}-{_g(d_hi)} mm")


def _check_usable(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("usable_fraction"))
    if v is None:
        return _not_measured("usable_fraction", "usable share of the left image")
    return _low("usable_fraction", "usable share of the left image", v, lim.usable_doubtful,
                lim.usable_failed, "most of the view is sky, shadow, glare or blank", fmt=_pct)


def _check_detectable(f: dict, lim: VerdictLimits) -> Check:
    v = _num(f.get("detectable_fraction"))
    if v is None:
        return _not_measured("detectable_fraction", "share of the surface where a rut can be "
                             "told from the noise")
    depth = _num(f.get("min_detectable_depth_mm"))
    shallow = (f" (the shallowest rut the matcher's noise lets it tell there: {depth:.1f} mm)"
               if depth is not None else "")
    return _low("detectable_fraction", "share of the surface where a rut can be told from the "
                "noise" + shallow, v, lim.detectable_doubtful, None,
                "elsewhere the depth noise, or the ground's scatter about its model, hides "
                "ruts: 'no rut' may mean 'none the rig could see'", fmt=_pct)


def _check_unmeasured(f: dict, lim: VerdictLimits) -> Check:
    name = "unmeasured_regions"
    v = _num(f.get(name))
    what = "regions inside the ground that could not be matched"
    if v is None:
        return _not_measured(name, what)
    n = int(v)
    if n <= lim.unmeasured_doubtful:
        return Check(name, n, lim.unmeasured_doubtful, OK,
                     f"{n} {what} (<= {lim.unmeasured_doubtful})")
    sh = int(_num(f.get("unmeasured_shadowed")) or 0)
    tag = " (shadowed)" if sh == n else f" ({sh} shadowed)" if sh else ""
    area = _num(f.get("unmeasured_area_mm2"))
    size = (f"{_g(round(area))} mm^2 in all" if area is not None else
            f"{_g(round(_num(f.get('unmeasured_area_px')) or 0))} px in all")
    at = f.get("unmeasured_largest_uv")
    where = f", the largest around pixel ({at[0]:.0f}, {at[1]:.0f})" if at else ""
    return Check(name, n, lim.unmeasured_doubtful, DOUBTFUL,
                 f"{n} region{'s' if n != 1 else ''} inside the ground could not be matched"
                 f"{tag}: {size}{where}; a rut or a pothole there is not measured "
                 "(ruts.json lists them as unmeasured)")


# the dropped records the dropped check counts in its text but never judges: (reason, what
# one is, how it was left out)
_LISTED_DROPS = (("shallow", "", "more refuted by the fine points"),
                 ("below_noise", "rut", "within the matcher's noise not reported"),
                 ("narrow", "track", "narrower than the wheel not reported"),
                 ("open", "hollow", "open at the ends (valleys) not reported"))


def _check_dropped(f: dict, lim: VerdictLimits) -> Check:
    name = "dropped_unmatched_mm2"
    what = "largest coarse rut the fine pass dropped unmatched"
    v = _num(f.get(name))
    if v is None:
        return _not_measured(name, what)
    n = int(_num(f.get("dropped_unmatched")) or 0)
    judged = _num(f.get("dropped_judged_mm2")) or 0.0
    # a dropped hollow the coarse pass read >= refuted_depth_factor x the detectable depth
    # deep is no refutation (unless an unmatched one already makes the verdict doubtful)
    k = lim.refuted_depth_factor
    for key, text in (
            ("dropped_short", "the coarse pass saw a hollow {d:.1f} mm deep (max; {r:.1f} x the "
             "detectable depth) too elongated for a depression and too short for a track: 'no "
             "rut' may be wrong there (ruts.json lists it as dropped, 'short')"),
            ("dropped_refuted", "the coarse pass read a rut {d:.1f} mm deep (median; {r:.1f} x "
             "the detectable depth, >= {k} x) that the fine points refute: the passes disagree "
             "beyond the noise, a rut may be there (ruts.json lists it as dropped, 'shallow')")):
        deep, ratio = _num(f.get(f"{key}_depth_mm")), _num(f.get(f"{key}_ratio"))
        if judged < lim.dropped_doubtful_mm2 and ratio is not None and ratio >= k:
            return Check(f"{key}_ratio", ratio, k, DOUBTFUL, text.format(d=deep, r=ratio, k=_g(k)))
    refuted, listed = "", " (ruts.json lists them as dropped)" if n else ""
    for reason, noun, phrase in _LISTED_DROPS:  # counted, never judged
        c = int(_num(f.get(f"dropped_{reason}")) or 0)
        if c:
            refuted += f"; {c} {noun + ('s' if c != 1 else '') + ' ' if noun else ''}{phrase}"
            listed = " (ruts.json lists them as dropped)"
    if judged < lim.dropped_doubtful_mm2:
        return Check(name, v, lim.dropped_doubtful_mm2, OK,
                     f"{n} coarse rut{'s' if n != 1 else ''} dropped unmatched, the largest "
                     f"{_g(round(v))} mm^2 (a track >= {_g(lim.dropped_doubtful_mm2)} mm^2, or "
                     f"anything that large in a 'no rut' answer, is doubtful){refuted}{listed}")
    at = f.get("dropped_largest_uv")
    where = f" around pixel ({at[0]:.0f}, {at[1]:.0f})" if at else ""
    return Check(name, judged, lim.dropped_doubtful_mm2, DOUBTFUL,
                 f"{n} rut{'s' if n != 1 else ''} the coarse pass found could not be matched by "
                 f"the fine pass, the largest {_g(round(judged))} mm^2{where}: not measured, a "
                 f"rut may be there (ruts.json lists {'them' if n != 1 else 'it'} as dropped)"
                 f"{refuted}")


def _check_epipolar(f: dict, lim: VerdictLimits) -> Check:
    name = "epipolar_alignment"
    what = "vertical offset of feature matches after rectification"
    if not f.get("epipolar_native"):
        return _not_measured(name, what + " (no camera models: not checked)")
    med, p95 = _num(f.get("epipolar_median_px")), _num(f.get("epipolar_p95_px"))
    lims = [lim.epipolar_median_doubtful_px, lim.epipolar_p95_doubtful_px]
    n = _count(_num(f.get("epipolar_matches")) or 0)
    if med is None or p95 is None:
        if _num(f.get("epipolar_matches")) is None or n >= 15:
            return _not_measured(name, what)
        return Check(name, None, lims, DOUBTFUL,
                     f"epipolar check: only {n} feature matches after rectification (need 15): "
                     "the alignment of the pair through its models is not known")
    if f.get("epipolar_refined"):
        scale = _num(f.get("epipolar_right_scale"))
        mag = f", right magnification x {scale:.5f}" if scale not in (None, 1.0) else ""
        how = (f"right camera's pose refined from {_num(f.get('epipolar_before_median_px')):.2f}"
               f" / {_num(f.get('epipolar_before_p95_px')):.2f} px, turned "
               f"{_num(f.get('epipolar_rotation_deg')) or 0.0:.3f} deg, baseline direction "
               f"{_num(f.get('epipolar_baseline_deg')) or 0.0:.3f} deg{mag}")
    else:
        how = "the models' pose kept"
    text = f"{what} median {med:.2f} px, p95 {p95:.2f} px ({n} matches; {how})"
    fail = [lim.epipolar_median_failed_px, lim.epipolar_p95_failed_px]
    if med > fail[0] or p95 > fail[1]:
        return Check(name, [med, p95], fail, FAILED,
                     f"{text} > {_g(fail[0])} / {_g(fail[1])} px: the pair is not rectified, "
                     "the matches along rows are not of the same points")
    if med > lims[0] or p95 > lims[1]:
        return Check(name, [med, p95], lims, DOUBTFUL,
                     f"{text} > {_g(lims[0])} / {_g(lims[1])} px: the pair is still misaligned, "
                     "its depths are less precise than their sigma says")
    return Check(name, [med, p95], lims, OK, f"{text} <= {_g(lims[0])} / {_g(lims[1])} px")


CHECKS = (_check_metric, _check_usable, _check_ground_points, _check_inliers, _check_rms,
          _check_tilt, _check_height, _check_disparity, _check_no_surface, _check_rut_points,
          _check_calibrated, _check_implausible, _check_detectable, _check_unmeasured,
          _check_dropped, _check_epipolar)


# Figures in millimetres, ignored (not measured) in a projective reconstruction.
MM_FIGURES = ("ground_rms_mm", "ground_sigma_mm", "camera_height_mm",
              "depth_outside_calibrated_fraction", "implausible_depth_fraction",
              "unmeasured_area_mm2", "dropped_unmatched_mm2", "dropped_judged_mm2",
              "dropped_refuted_depth_mm", "dropped_refuted_ratio")


def assess(figures: dict, limits: VerdictLimits = VerdictLimits()) -> Verdict:
    """Judge one result from the figures the pipeline measured.

    Args:
        figures: measured figures (see the module docstring of :mod:`lunarviz.verdict` and
            issue 11): ``metric``, ``ground_points``, ``ground_inlier_fraction``,
            ``ground_rms_mm``, ``ground_sigma_mm``, ``rut_points``,
            ``rut_no_surface_fraction``, ``disparity_range_px``, ``rig_disparity_range_px``,
            ``depth_outside_calibrated_fraction``, ``implausible_depth_fraction``,
            ``plane_tilt_deg``, ``camera_height_mm``, ``usable_fraction``, ``n_ruts``,
            ``unmeasured_regions`` (with ``unmeasured_shadowed``, ``unmeasured_area_mm2``,
            ``unmeasured_area_px``, ``unmeasured_largest_uv``), ``uncalibrated_reason``, the
            epipolar check's (:func:`epipolar_figures`). Any
            may be missing or None: its check is then "not measured".
        limits: the limits.

    Returns:
        A :class:`Verdict`. With no figure measured at all it is doubtful ("nothing was
        measured"): an unchecked result is not an ok one.
    """
    figures = dict(figures or {})
    if figures.get("metric") is False:  # projective units: figures in mm mean nothing
        for key in MM_FIGURES:
            figures.pop(key, None)
    checks = tuple(fn(figures, limits) for fn in CHECKS)
    bad = [c for c in checks if c.status in (DOUBTFUL, FAILED)]
    bad.sort(key=lambda c: -_RANK[c.status])  # failed first, stable within a status
    if all(c.status == NOT_MEASURED for c in checks):
        none = Check("nothing_measured", None, None, DOUBTFUL,
                     "no figure was measured: the result was not assessed")
        return Verdict(DOUBTFUL, (none,), checks + (none,))
    status = max((c.status for c in checks), key=_RANK.__getitem__)
    return Verdict(status, tuple(bad), checks)


# --------------------------------------------------------------------------- figure helpers


def depth_figures(depth_mm, model=None, limits: VerdictLimits = VerdictLimits(),
                  state_code=None) -> dict:
    """``depth_outside_calibrated_fraction`` and ``implausible_depth_fraction`` of rut depths.

    Args:
        depth_mm: (n,) signed depths of the rut points, mm (NaN ones are left out: invalid,
            not implausible).
        model: the soil model (default: the paper's): its ``calibrated_depth_mm``.
        limits: ``implausible_depth_factor`` and ``rough_ground_mm``.
        state_code: (n,) the points' state codes (:attr:`lunarviz.soil.SoilResult.state_code`):
            each point is then judged against its own state's calibrated range
            (:meth:`lunarviz.soil.model.SoilModel.calibrated_mm`; both states' for a pair),
            as its hardness_extrapolated flag is; None: the model's range for all.

    Returns:
        The two figures (None each when no rut depth is finite).
    """
    from .soil.model import implausible_depth, load_model

    model = model or load_model()
    d = np.asarray(depth_mm, np.float64).ravel()
    finite = np.isfinite(d)
    d = d[finite]
    if d.size == 0:
        return {"depth_outside_calibrated_fraction": None, "implausible_depth_fraction": None}
    lo, hi = (np.full(d.shape, float(v)) for v in model.calibrated_depth_mm)
    if state_code is not None:
        code = np.asarray(state_code, np.int64).ravel()[finite]
        cal, S = model.calibration_table(), model.n_states
        one = (code >= 0) & (code < S)
        lo[one], hi[one] = cal[code[one], 0], cal[code[one], 1]
        for k, (i, j, _) in enumerate(model.overlaps):  # a pair: inside both states' ranges
            pc = code == S + k
            lo[pc], hi[pc] = max(cal[i, 0], cal[j, 0]), min(cal[i, 1], cal[j, 1])
    bad = implausible_depth(d, model, limits.rough_ground_mm, limits.implausible_depth_factor)
    return {"depth_outside_calibrated_fraction": float(np.mean((d < lo) | (d > hi))),
            "implausible_depth_fraction": float(np.mean(bad))}


def plane_figures(normal, offset_mm: float, expected_normal=None) -> dict:
    """``camera_height_mm`` and ``plane_tilt_deg`` of a ground plane ``normal . p + offset = 0``
    in the left-camera frame (the camera at the origin).

    Args:
        normal: (3,) plane normal (any length).
        offset_mm: plane offset, mm.
        expected_normal: (3,) the ground normal the camera pose predicts, or None (no pose:
            the tilt is not measured). Either sign: the angle between the two lines is taken.
    """
    n = np.asarray(normal, np.float64).ravel()
    norm = float(np.linalg.norm(n))
    if not norm or not math.isfinite(norm) or not math.isfinite(float(offset_mm)):
        return {"camera_height_mm": None, "plane_tilt_deg": None}
    tilt = None
    if expected_normal is not None:
        e = np.asarray(expected_normal, np.float64).ravel()
        cos = abs(float(n @ e)) / (norm * float(np.linalg.norm(e)))
        tilt = math.degrees(math.acos(min(1.0, cos)))
    return {"camera_height_mm": abs(float(offset_mm)) / norm, "plane_tilt_deg": tilt}


def dropped_figures(records: list, n_kept: int, detectable_mm: float | None = None) -> dict:
    """The verdict's figures of the coarse ruts the fine pass dropped
    (:func:`lunarviz.rutfinding.dropped.dropped_records`) beside the ``n_kept`` ruts the
    result reports: how many for each reason, the area of the largest unmatched one (0 when
    none) and of the largest one judged (an unmatched track; with no rut kept, any unmatched
    one: the answer would be a silent "no rut"), and the original-pixel centre of the
    judged one's outline (of the largest when none is judged). The tracks and compact hollows
    the coarse finder left unreported as noise (reason ``below_noise``), the tracks narrower
    than the wheel (``narrow``), and the hollows open at their ends (``open``), are counted on
    their own. Of the refuted ones (``shallow``) judged the same way, the deepest coarse
    median depth and, with ``detectable_mm`` (the matcher's detectable depth), its ratio to
    it; the same for the
    hollows the coarse finder could class as neither a track nor a depression (``short``),
    judged in a "no rut" answer, by their coarse maximum depth."""
    def judged_kind(r):  # a track, or anything when the answer is "no rut"
        return r.get("was") == "track" or n_kept == 0

    un = [r for r in records if r.get("reason") == "unmatched"]
    judged = [r for r in un if judged_kind(r)]
    refuted = [float((r.get("depth_mm_coarse") or {}).get("median") or 0.0) for r in records
               if r.get("reason") == "shallow" and judged_kind(r)]
    deep = max(refuted, default=None)

    def area(r):
        return float(r.get("area_mm2") or 0.0)

    # the hollows the coarse finder could class as neither (reason "short"), judged in a
    # "no rut" answer: the deepest (its coarse maximum)
    short = [float((r.get("depth_mm_coarse") or {}).get("max") or 0.0) for r in records
             if r.get("reason") == "short" and n_kept == 0]
    deep_short = max(short, default=None)
    big = max(judged or un, key=area, default=None)
    uv = None
    if big is not None and big.get("outline_uv"):
        uv = np.concatenate([np.asarray(p, float).reshape(-1, 2)
                             for p in big["outline_uv"]]).mean(axis=0).tolist()
    return {"dropped_unmatched": len(un),
            **{f"dropped_{reason}": sum(r.get("reason") == reason for r in records)
               for reason in ("shallow", "below_noise", "narrow", "open", "short")},
            "dropped_unmatched_mm2": max(map(area, un), default=0.0),
            "dropped_judged_mm2": max(map(area, judged), default=0.0),
            "dropped_largest_uv": uv, "dropped_refuted_depth_mm": deep,
            "dropped_refuted_ratio": (deep / detectable_mm if deep is not None
                                      and detectable_mm else None),
            "dropped_short_depth_mm": deep_short,
            "dropped_short_ratio": (deep_short / detectable_mm if deep_short is not None
                                    and detectable_mm else None)}


def epipolar_figures(check: dict | None, native: bool, matches: int | None = None) -> dict:
    """The epipolar check's figures for :func:`assess`.

    Args:
        check: :meth:`lunarviz.stereo.epipolar.EpipolarCheck.as_dict`, or None when it did
            not measure (too few matches, or no camera models).
        native: whether the pair was rectified through its cameras' own models (the check
            runs only then).
        matches: the matches found when ``check`` is None.
    """
    if not check:
        return {"epipolar_native": bool(native), "epipolar_matches": matches}
    return {"epipolar_native": bool(native), "epipolar_matches": check.get("n"),
            "epipolar_median_px": check.get("after_median_px"),
            "epipolar_p95_px": check.get("after_p95_px"),
            "epipolar_before_median_px": check.get("median_px"),
            "epipolar_before_p95_px": check.get("p95_px"),
            "epipolar_refined": bool(check.get("refined")),
            "epipolar_rotation_deg": check.get("rotation_deg"),
            "epipolar_baseline_deg": check.get("baseline_deg"),
            "epipolar_right_scale": check.get("right_scale")}
