"""The viewer's rut panel lists what ruts.json holds that is not a rut (rocks, unmeasured
regions, dropped candidates), each with why (lunarviz.viewer.data.set_aside_of,
lunarviz.viewer.panels.set_aside_lines)."""

from __future__ import annotations

from types import SimpleNamespace

from lunarviz.viewer.data import set_aside_of
from lunarviz.viewer.panels import SET_ASIDE_SHOWN, rut_markdown, set_aside_lines

DOC = {
    "ruts": [],
    "dropped": [{"id": 1, "kind": "dropped", "was": "track", "reason": "below_noise",
                 "text": "a track 4.91 mm deep (median) at 3.9 m, 1.8 x the matcher's depth "
                         "sigma 2.77 mm there (need 3 x): within the noise, not reported"}],
    "rocks": [{"id": 1, "kind": "rock", "height_mm": 54.7, "area_mm2": 74500.0,
               "extent_mm": 471.0}, "not a record"],
    "unmeasured": [{"id": 1, "kind": "unmeasured", "area_mm2": 5150.0, "shadowed": True}],
}


def test_rocks_unmeasured_and_dropped_are_listed_in_that_order_with_their_figures():
    recs = set_aside_of(DOC)
    assert [d["kind"] for d in recs] == ["rock", "unmeasured", "dropped"]
    text = rut_markdown(None, SimpleNamespace(ruts=(), ground_model="surface", set_aside=recs))
    lines = text.splitlines()
    assert lines[0] == "_No rut in this pair._ Ground model: surface."
    assert lines[2:] == [
        "Also in ruts.json (not ruts):",
        "- rock 1: 55 mm high, 745 cm², 471 mm across (not ground, not a rut)",
        "- unmeasured 1: 52 cm², in shadow: no pass could match it, a rut may be there",
        "- set aside 1 (a track, below_noise): a track 4.91 mm deep (median) at 3.9 m, 1.8 x "
        "the matcher&#x27;s depth sigma 2.77 mm there (need 3 x): within the noise, not "
        "reported"]


def test_nothing_set_aside_leaves_the_panel_as_it_was_and_many_are_counted():
    ns = SimpleNamespace(ruts=(), ground_model=None, set_aside=())
    assert rut_markdown(None, ns) == "_No rut in this pair._"
    assert set_aside_of(None) == () and set_aside_of({"rocks": "x"}) == ()
    many = tuple({"id": i, "kind": "rock", "height_mm": 30, "area_mm2": 900, "extent_mm": 40}
                 for i in range(1, SET_ASIDE_SHOWN + 4))
    rows = set_aside_lines(many)
    assert len(rows) == SET_ASIDE_SHOWN + 1 and rows[-1] == "- ... and 3 more (ruts.json)"
