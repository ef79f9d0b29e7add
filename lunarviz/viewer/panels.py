"""Text of the viewer's report panels, headless: the verdict banner and the rut list.

The banner tops the GUI panel when the session's report.json has a verdict (green ok, amber
doubtful, red failed), with its reasons, each a measured figure against its limit, and every
check in a collapsible list. The rut list names each rut of ``output/ruts.json``; a chosen rut
shows its numbers (the app draws its centreline). With no rut chosen the panel also lists what
ruts.json holds that is not a rut (:func:`set_aside_lines`): the rocks, the regions no pass
could match and the candidates dropped, each with why.
"""

from __future__ import annotations

import html

import numpy as np

from ..verdict import DOUBTFUL, FAILED, OK, VERDICT_COLOURS
from .data import RutRecord, ViewerData, as_float

# (background, text) colours of the banner per verdict: the verdict's own colour, and a text
# colour readable on it
BANNER_COLOURS = {
    OK: (VERDICT_COLOURS[OK], "#ffffff"),
    DOUBTFUL: (VERDICT_COLOURS[DOUBTFUL], "#000000"),
    FAILED: (VERDICT_COLOURS[FAILED], "#ffffff"),
}
BANNER_TITLES = {
    "ok": "verdict: ok",
    "doubtful": "verdict: doubtful — look before you use these numbers",
    "failed": "verdict: failed — these are not measurements of a rut",
}
NO_RUT = "-"


def banner_html(verdict: dict | None) -> str | None:
    """The verdict banner (HTML), or None without a verdict."""
    if not verdict or verdict.get("verdict") not in BANNER_COLOURS:
        return None
    status = verdict["verdict"]
    bg, fg = BANNER_COLOURS[status]
    reasons = "".join(f"<li>{html.escape(str(r))}</li>"
                      for r in verdict.get("verdict_reasons") or [])
    checks = verdict.get("checks") or {}
    rows = "".join(
        f"<li><b>{html.escape(str(c.get('status', '')))}</b>: "
        f"{html.escape(str(c.get('text', name)))}</li>"
        for name, c in checks.items() if isinstance(c, dict))
    more = (f'<details style="margin-top:4px"><summary>all {len(checks)} checks</summary>'
            f'<ul style="margin:2px 0 0 0;padding-left:18px">{rows}</ul></details>'
            if rows else "")
    body = f'<ul style="margin:4px 0 0 0;padding-left:18px">{reasons}</ul>' if reasons else ""
    return (f'<div class="lunarviz-verdict lunarviz-verdict-{status}" style="background:{bg};'
            f'color:{fg};padding:6px 8px;border-radius:4px;font-size:12px">'
            f'<b>{html.escape(BANNER_TITLES[status])}</b>{body}{more}</div>')


def _mm(v: float, nd: int = 1) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def rut_label(r: RutRecord) -> str:
    """One line per rut in the list: id, kind, median depth, most probable state (with its
    probability) when ruts.json gives it."""
    state = (f", {r.state.replace('_', ' ')} {r.state_probability:.2f}"
             if r.state and np.isfinite(r.state_probability) else "")
    k_eq = (f", k_eq {r.k_eq:.0f} kPa/m^{r.k_eq_n:g} ({r.k_eq_soil})"
            if np.isfinite(r.k_eq) else "")
    slip = f", slip {r.slip:+.2f}" if np.isfinite(r.slip) else ""
    return f"{r.id}: {r.kind}, median {_mm(r.depth_median_mm, 2)} mm{state}{k_eq}{slip}"


def rut_options(data: ViewerData) -> tuple[str, ...]:
    """Dropdown options: NO_RUT, then one label per rut."""
    return (NO_RUT,) + tuple(rut_label(r) for r in data.ruts)


def rut_of_option(data: ViewerData, option: str) -> RutRecord | None:
    """The rut a dropdown option names (None for NO_RUT or an unknown label)."""
    return next((r for r in data.ruts if rut_label(r) == option), None)


#: most records :func:`set_aside_lines` lists one by one (the rest are counted)
SET_ASIDE_SHOWN = 8


def _set_aside_line(d: dict) -> str:
    kind, i = str(d.get("kind", "")), d.get("id", "?")
    if kind == "rock":
        return (f"rock {i}: {_mm(as_float(d.get('height_mm')), 0)} mm high, "
                f"{_mm(as_float(d.get('area_mm2')) / 100.0, 0)} cm², "
                f"{_mm(as_float(d.get('extent_mm')), 0)} mm across (not ground, not a rut)")
    if kind == "unmeasured":
        where = ", in shadow" if d.get("shadowed") else ""
        return (f"unmeasured {i}: {_mm(as_float(d.get('area_mm2')) / 100.0, 0)} cm²{where}: no "
                "pass could match it, a rut may be there")
    if kind == "dropped":
        return (f"set aside {i} (a {d.get('was', 'rut')}, {d.get('reason', '?')}): "
                f"{d.get('text', '')}")
    return f"{kind} {i}"


def set_aside_lines(records) -> list[str]:
    """One markdown bullet per record of ruts.json that is not a rut (rocks, unmeasured
    regions, dropped candidates), at most ``SET_ASIDE_SHOWN``, then how many more."""
    rows = [f"- {html.escape(_set_aside_line(d))}" for d in records[:SET_ASIDE_SHOWN]]
    if len(records) > SET_ASIDE_SHOWN:
        rows.append(f"- ... and {len(records) - SET_ASIDE_SHOWN} more (ruts.json)")
    return rows


def rut_markdown(r: RutRecord | None, data: ViewerData) -> str:
    """The chosen rut's numbers; with none chosen, how many ruts and what else ruts.json
    holds."""
    if r is None:
        n = len(data.ruts)
        gm = f" Ground model: {data.ground_model}." if data.ground_model else ""
        head = (f"_{n} rut{'s' if n != 1 else ''} found; choose one to see its numbers and "
                f"centreline._{gm}" if n else "_No rut in this pair._" + gm)
        rest = set_aside_lines(tuple(getattr(data, "set_aside", ())))
        return "\n".join([head, "", "Also in ruts.json (not ruts):", *rest]) if rest else head
    return "\n".join([
        f"**Rut {r.id}** ({r.kind})",
        "",
        f"- depth: median **{_mm(r.depth_median_mm, 2)} mm**, p95 {_mm(r.depth_p95_mm, 2)} mm, "
        f"max {_mm(r.depth_max_mm, 2)} mm",
        f"- width {_mm(r.width_mm)} mm, length {_mm(r.length_mm)} mm, "
        f"area {_mm(r.area_mm2 / 100.0, 1)} cm²",
        (f"- most probable state: **{r.state.replace('_', ' ')}** "
         f"(probability {r.state_probability:.2f}, from the median depth and its sigma)"
         if r.state and np.isfinite(r.state_probability) else "- most probable state: n/a"),
        (f"- soil stiffness (Bekker): **k_eq {r.k_eq:.0f} kPa/m^{r.k_eq_n:g}**, most like "
         f"{r.k_eq_soil} (ruts.json: interval, simulant ranking)" if np.isfinite(r.k_eq)
         else "- soil stiffness (Bekker): n/a (no [rover] wheel with a load)"),
        (f"- wheel slip: **{r.slip:+.3f} ± {_mm(r.slip_sigma, 3)}** (grouser imprints)"
         if np.isfinite(r.slip) else
         f"- wheel slip: n/a ({r.slip_reason})" if r.slip_reason else "- wheel slip: n/a"),
        f"- {r.n_points} points; centreline of {len(r.centreline_mm)} vertices"
        + (f"; paired with rut {r.pair}" if r.pair is not None else ""),
    ])
