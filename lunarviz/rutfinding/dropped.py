"""The candidates the finder does not report, as records (never a silent "no rut").

:func:`lunarviz.rutfinding.geometry.refine_ruts` redraws the coarse ruts from the fine points;
a coarse rut that keeps fewer than ``min_rut_points`` of them is dropped by the pipeline
(``lunarviz.reconstruct._refine_ruts``). :func:`dropped_records` says what was dropped and
why: ``ruts.json`` lists the records under ``dropped``, and the verdict judges the large ones
(:func:`lunarviz.verdict.dropped_figures`). The coarse finder itself does not report a track or a
compact hollow whose median depth is only a few times the matcher's own depth sigma there
(``RutFindConfig.min_track_snr``): :func:`below_noise_records` lists those (reason
``below_noise``); under the wide ruts' ground start it does not report a compact hollow
narrower than the envelope's closing: :func:`bridged_records` lists those (reason
``bridged``); with a wheel known, a track narrower than ``min_track_wheel_share`` of it:
:func:`narrow_records` (reason ``narrow``); a compact hollow whose floor is not below a
straightedge along its long axis (open at its ends: the sand between slabs):
:func:`open_records` (reason ``open``); a region deep enough for a depression but too
elongated for one and too short for a track: :func:`short_records` (reason ``short``);
:func:`joined` numbers the lists as one.
"""

from __future__ import annotations

import math

import numpy as np

# a dropped coarse rut is "unmatched" (the fine pass could not look) when the fine pass
# matched less than this share of the grid points its coarse outline holds, else "shallow"
UNMATCHED_SHARE = 0.3
# the reasons the coarse finder itself gives (the fine pass adds "unmatched" and "shallow")
COARSE_REASONS = ("below_noise", "bridged", "narrow", "open", "short")


def dropped_records(ruts, labels_r: np.ndarray, xy: np.ndarray, counts: np.ndarray,
                    stride: int, min_points: int) -> list[dict]:
    """Records of the coarse ruts fewer than ``min_points`` fine points confirm.

    Args:
        ruts: the coarse :class:`lunarviz.rutfinding.geometry.Rut` records (ids 1..).
        labels_r: (h, w) the coarse rut ids in full-resolution rectified left pixels (before
            the refinement redrew them).
        xy: (n, 2) the fine points' rectified left pixels (those the refinement saw).
        counts: (len(ruts) + 1,) fine points the refinement gave each coarse id.
        stride: the fine points' grid step (rectified px).
        min_points: fewest confirming points a rut keeps.

    Returns:
        One dict per dropped rut, ``kind = "dropped"``, ids 1..: ``was`` (track / depression),
        ``coarse_id``, ``reason`` (``"unmatched"``: the fine pass matched less than
        ``UNMATCHED_SHARE`` of the grid points inside its coarse outline, so it is not
        measured and a rut may be there; ``"shallow"``: the fine points there lie above the
        rut threshold, the coarse pass's noise), ``text`` (one line), ``area_mm2``,
        ``length_mm``, ``width_mm``, ``depth_mm_coarse``, ``n_px_coarse``,
        ``fine_points_confirming``, ``fine_points_inside``, ``fine_matched_share`` and the
        coarse ``outline_uv`` (original left pixels).
    """
    h, w = labels_r.shape
    xi = np.clip(np.round(xy[:, 0]).astype(np.int64), 0, w - 1)
    yi = np.clip(np.round(xy[:, 1]).astype(np.int64), 0, h - 1)
    inside = np.bincount(labels_r[yi, xi].clip(0), minlength=len(ruts) + 1)
    step = max(int(stride), 1)
    out = []
    for r in ruts:
        if counts[r.id] >= min_points:
            continue
        grid_pts = max(float((labels_r == r.id).sum()) / step**2, 1.0)
        share = min(float(inside[r.id]) / grid_pts, 1.0)
        why = "unmatched" if share < UNMATCHED_SHARE else "shallow"
        if why == "unmatched":
            text = (f"the fine pass matched {100 * share:.0f} % of it: not measured, a rut "
                    "may be there")
        else:
            text = (f"{int(inside[r.id])} fine points inside it, {int(counts[r.id])} below "
                    f"the rut threshold (need {min_points}): no rut at the fine pass's noise")
        out.append(_record(len(out) + 1, r.kind, int(r.id), why, text, r.area_mm2,
                           r.length_mm, r.width_mm, r.depth_mm, r.n_px, r.outline_uv,
                           fine_points_confirming=int(counts[r.id]),
                           fine_points_inside=int(inside[r.id]),
                           fine_matched_share=round(share, 3)))
    return out


def _record(i, was, coarse_id, reason, text, area, length, width, depth, n_px, outline,
            **extra) -> dict:
    """One dropped record: the fields every reason has, then ``extra`` (the reason's own
    figures), then the outline."""
    return {"id": i, "kind": "dropped", "was": was, "coarse_id": coarse_id, "reason": reason,
            "text": text, "area_mm2": round(float(area), 1),
            "length_mm": round(float(length), 1), "width_mm": round(float(width), 1),
            "depth_mm_coarse": {k: round(float(v), 3) for k, v in depth.items()},
            "n_px_coarse": int(n_px), **extra,
            "outline_uv": [np.round(np.asarray(p, float), 1).tolist() for p in outline]}


def _coarse_record(i: int, c: dict, was: str, reason: str, text: str, **extra) -> dict:
    """One record of a candidate the coarse finder itself left unreported (``coarse_id``
    None): its coarse figures from ``c``, then ``extra``, then its median range."""
    return _record(i, was, None, reason, text, c["area"], c["length"], c["width"], c["depth"],
                   c["n_px"], c["outline_uv"], **extra, range_mm=round(float(c["range_mm"]), 1))


def below_noise_records(tracks: list[dict], min_snr: float) -> list[dict]:
    """Records of the coarse tracks and compact hollows left unreported as noise.

    Args:
        tracks: one dict per such candidate, as the coarse finder measured it: ``kind``
            ("track" or "depression"), ``area``,
            ``length``, ``width`` (mm, mm^2), ``depth`` (median / p95 / max / mean, mm),
            ``n_px`` (coarse pixels), ``msig`` (the matcher's median depth sigma along it, mm),
            ``range_mm`` (median distance from the left camera) and ``outline_uv`` (original
            left pixels).
        min_snr: the rule's factor: a candidate shallower than ``min_snr`` x ``msig`` is
            noise.

    Returns:
        One dict per candidate, ``kind = "dropped"``, ids 1..: ``was`` (its kind), ``coarse_id``
        (None: it never was a reported rut), ``reason`` ("below_noise"), ``text`` (one line),
        ``area_mm2``, ``length_mm``, ``width_mm``, ``depth_mm_coarse``, ``n_px_coarse``,
        ``matcher_sigma_mm``, ``depth_over_sigma``, ``range_mm`` and ``outline_uv``.
    """
    out = []
    for c in tracks:
        d, ms = float(c["depth"]["median"]), float(c["msig"])
        snr = d / ms if ms > 0 else math.inf
        was = c.get("kind", "track")
        text = (f"a {'track' if was == 'track' else 'hollow'} {d:.2f} mm deep (median) at "
                f"{c['range_mm'] / 1000:.1f} m, {snr:.1f} x the matcher's depth sigma "
                f"{ms:.2f} mm there (need {min_snr:g} x): within the noise, not reported")
        out.append(_coarse_record(len(out) + 1, c, was, "below_noise", text,
                                  matcher_sigma_mm=round(ms, 3), depth_over_sigma=round(snr, 2)))
    return out


def narrow_records(tracks: list[dict], wheel_mm: float | None, share: float) -> list[dict]:
    """Records of the coarse tracks too narrow for the wheel that made the ruts.

    A rigid wheel sinks over its whole width, so its rut is about as wide as the wheel; a
    track narrower than ``share`` x ``wheel_mm`` is another groove (sand between slabs, a
    narrower wheel's rut) and is not reported as this wheel's.

    Args:
        tracks: one dict per such track, as the coarse finder measured it (``area``,
            ``length``, ``width``, ``depth``, ``n_px``, ``range_mm``, ``outline_uv``).
        wheel_mm: the wheel's width (mm).
        share: the rule's share of it.

    Returns:
        One dict per track, ``kind = "dropped"``: ``was`` ("track"), ``coarse_id`` (None),
        ``reason`` ("narrow"), ``text``, the coarse figures, ``wheel_width_mm``,
        ``range_mm`` and ``outline_uv``.
    """
    out = []
    for c in tracks:
        text = (f"a track {float(c['depth']['median']):.1f} mm deep (median), "
                f"{float(c['width']):.0f} mm wide, at {c['range_mm'] / 1000:.1f} m: narrower "
                f"than {share:g} x the {float(wheel_mm or 0):.0f} mm wheel (a rigid wheel's "
                "rut is as wide as it): not this wheel's rut, not reported")
        out.append(_coarse_record(len(out) + 1, c, "track", "narrow", text,
                                  wheel_width_mm=round(float(wheel_mm or 0), 1)))
    return out


def open_records(hollows: list[dict], share: float) -> list[dict]:
    """Records of the compact hollows open along their long axis.

    A smooth ground model over flat slabs dips where the sand between them widens, and the
    gap reads as a hollow below the model; along the gap the sand goes on at the floor's
    level (:func:`lunarviz.rutfinding.straightedge.lengthwise_dip`). A hollow whose floor
    lies less than ``share`` x its depth below a straightedge along its long axis is not
    reported as a depression.

    Args:
        hollows: one dict per such depression, as the coarse finder measured it (``area``,
            ``length``, ``width``, ``depth``, ``n_px``, ``dip``, ``range_mm``,
            ``outline_uv``).
        share: the rule's share of the depth.

    Returns:
        One dict per hollow, ``kind = "dropped"``: ``was`` ("depression"), ``coarse_id``
        (None), ``reason`` ("open"), ``text``, the coarse figures, ``lengthwise_dip_mm``,
        ``range_mm`` and ``outline_uv``.
    """
    out = []
    for c in hollows:
        d = float(c["depth"]["median"])
        text = (f"a hollow {d:.1f} mm deep (median below the ground model), "
                f"{float(c['length']):.0f} x {float(c['width']):.0f} mm, at "
                f"{c['range_mm'] / 1000:.1f} m: only {float(c['dip']):.1f} mm below a "
                f"straightedge along it (need {share:g} x its depth): open at its ends, a "
                "valley (the gap between higher ground), not reported")
        out.append(_coarse_record(len(out) + 1, c, "depression", "open", text,
                                  lengthwise_dip_mm=round(float(c["dip"]), 2)))
    return out


def bridged_records(hollows: list[dict], close_mm: float) -> list[dict]:
    """Records of the compact hollows the wide ruts' start left unclaimed.

    With wide wheels the ground model starts from an envelope that closes every valley
    narrower than ``close_mm`` (:func:`lunarviz.config.wheel_prior`); a compact depression
    narrower than that is there the gap between higher ground (sand between slabs or
    rocks) as much as a hollow in the ground, and is not reported.

    Args:
        hollows: one dict per such depression, as the coarse finder measured it (``area``,
            ``length``, ``width``, ``depth``, ``n_px``, ``range_mm``, ``outline_uv``).
        close_mm: the envelope's closing.

    Returns:
        One dict per hollow, ``kind = "dropped"``: ``was`` ("depression"), ``coarse_id``
        (None), ``reason`` ("bridged"), ``text``, the coarse figures, ``close_mm``,
        ``range_mm`` and ``outline_uv``.
    """
    out = []
    for c in hollows:
        text = (f"a hollow {float(c['depth']['median']):.1f} mm deep (median), "
                f"{float(c['width']):.0f} mm wide, at {c['range_mm'] / 1000:.1f} m: narrower "
                f"than the {close_mm:.0f} mm the wide ruts' ground start closes, so as much "
                "the gap between higher ground as a hollow in it: not reported")
        out.append(_coarse_record(len(out) + 1, c, "depression", "bridged", text,
                                  close_mm=round(float(close_mm), 1)))
    return out


def short_records(regions: list[dict], min_elongation: float) -> list[dict]:
    """Records of the regions deep enough for a depression but too elongated for one
    (length / width >= ``min_elongation``) and too short for a track (under the shortest
    track there, ``min_len``): a real pothole seen in a narrow strip of road grows into such a
    shape. Not reported, never silent.

    Args:
        regions: one dict per region, as the coarse finder measured it (``area``,
            ``length``, ``width``, ``depth``, ``n_px``, ``min_len``, ``range_mm``,
            ``outline_uv``).
        min_elongation: the finder's elongation of a track.

    Returns:
        One dict per region, ``kind = "dropped"``: ``was`` ("unclassified"), ``coarse_id``
        (None), ``reason`` ("short"), ``text``, the coarse figures, ``min_length_mm``,
        ``range_mm`` and ``outline_uv``.
    """
    out = []
    for c in regions:
        d = c["depth"]
        text = (f"a hollow {float(d['max']):.1f} mm deep (max), {float(c['length']):.0f} x "
                f"{float(c['width']):.0f} mm, at {c['range_mm'] / 1000:.1f} m: too elongated "
                f"for a depression (>= {min_elongation:g} x) and shorter than a track there "
                f"({float(c['min_len']):.0f} mm): not reported, a rut or a hollow may be there")
        out.append(_coarse_record(len(out) + 1, c, "unclassified", "short", text,
                                  min_length_mm=round(float(c["min_len"]), 1)))
    return out


def joined(*lists: list[dict]) -> list[dict]:
    """The records of several lists as one, ids renumbered 1.. in order."""
    return [{**r, "id": i} for i, r in enumerate((r for lst in lists for r in lst), start=1)]


__all__ = ["COARSE_REASONS", "UNMATCHED_SHARE", "below_noise_records", "bridged_records",
           "dropped_records", "joined", "narrow_records", "open_records", "short_records"]
