"""A rut pair carved into the real Mastcam-Z crop (lunarviz.scenes.inject): the carving is
exact where it must be (h = 0 gives the real right product back, byte for byte; the product
stays a valid PDS3 RAD with its label and Bayer pattern), and the matcher measures the carved
floor h below the real surface. Whether the finder then reports the two tracks is the open
gap (issue 20): an xfail(strict) test, so that it turns into a failure to look at once the
finder does.

Data: tests/data/m20_stereo_pds_sol709_711 (the cropped products) and
tests/data/m20_carved_rut/surface_mastcamz_crop.npz (the real surface, from a reconstruction
of the unmodified crop: make_surface.py there).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lunarviz.output import read_output
from lunarviz.products import read_product
from lunarviz.reconstruct import reconstruct
from lunarviz.scenes import inject as inj

DATA = Path(__file__).parent / "data"
CROPS = DATA / "m20_stereo_pds_sol709_711"
LEFT = CROPS / "ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG"
RIGHT = CROPS / "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG"
SURFACE = DATA / "m20_carved_rut" / "surface_mastcamz_crop.npz"

#: a toy rover's pair across the crop's ~0.29 x 0.19 m of sand (the surface's ground frame)
H_MM = 20.0


def rut(h: float) -> inj.RutPair:
    return inj.RutPair(depth_mm=h, wheel_width_mm=50.0, track_width_mm=100.0, wall_mm=10.0,
                       centre_mm=(190.0, 1795.0), heading_deg=90.0)


@pytest.fixture(scope="module")
def pair():
    return inj.load_pair(LEFT, RIGHT)


@pytest.fixture(scope="module")
def surface():
    return inj.HeightField.load(SURFACE)


def _carve(pair, surface, h):
    return inj.carve(pair["left_model"], pair["right_model"], pair["size"], pair["right_dn"],
                     surface, rut(h), pair["to_models"], pair["cfa"])


def test_no_carve_gives_the_real_right_image_back(pair, surface):
    c = _carve(pair, surface, 0.0)
    assert pair["cfa"]  # a raw RGGB mosaic: warped per phase plane
    assert np.array_equal(c.right_dn, pair["right_dn"])
    assert c.right_dn.dtype == pair["right_dn"].dtype
    assert not (c.depth_mm > 0).any() and not c.track_ids.any()


@pytest.fixture(scope="module")
def carved(tmp_path_factory, pair, surface):
    folder = tmp_path_factory.mktemp("carved") / "session"
    c = inj.inject(surface, LEFT, RIGHT, rut(H_MM), folder,
                   extra={"min_track_length_mm": 150.0}, pair=pair)
    reconstruct(folder, write=True, force=True)
    return folder, c, read_output(folder / "output")


def test_carved_session_is_a_valid_product_pair(carved, pair):
    folder, c, _ = carved
    # the truth: two tracks, floor at h, in the crop's left pixels
    assert set(np.unique(c.track_ids)) == {0, 1, 2}
    assert np.nanmax(c.depth_mm) == pytest.approx(H_MM)
    for k in (1, 2):
        assert (c.track_ids == k).sum() > 20_000
    left = read_product(folder / LEFT.name)
    right = read_product(folder / RIGHT.name)
    orig = read_product(RIGHT)
    assert LEFT.read_bytes() == (folder / LEFT.name).read_bytes()
    assert np.array_equal(right.dn, c.right_dn)
    assert right.camera_model == orig.camera_model and right.cfa == orig.cfa == "RGGB"
    assert right.label == orig.label and left.size == right.size
    # only the rut's neighbourhood changed, and it did change
    changed = right.dn != orig.dn
    moved = np.abs(c.delta_right).max(axis=2) > 0
    assert changed.sum() > 20_000
    near = cv2.dilate(moved.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    assert not (changed & ~near).any()
    assert "track_width_mm = 100.0" in (folder / "session.toml").read_text()


def test_the_matcher_measures_the_carved_floor(carved, surface):
    """The carved reconstruction's points: on the truth floor h below the real surface, as
    much as beside the rut they are on it (docs/measured.md; the carve off: ~0)."""
    _, c, out = carved
    cl = out.cloud
    P = np.column_stack([cl["x"], cl["y"], cl["z"]]).astype(float)
    g1, g2, hz = surface.ground(P)
    rel = hz - surface.height(g1, g2)
    H, W = c.depth_mm.shape
    u = np.clip(np.round(cl["u"]).astype(int), 0, W - 1)
    v = np.clip(np.round(cl["v"]).astype(int), 0, H - 1)
    d = np.nan_to_num(c.depth_mm[v, u])
    floor, beside = d >= H_MM - 1e-6, d == 0
    assert floor.sum() > 2000
    drop = float(np.median(rel[floor]) - np.median(rel[beside]))
    assert drop == pytest.approx(-H_MM, abs=2.0)


@pytest.mark.xfail(strict=True, reason="issue 20: the ground model follows a carved rut pair "
                   "on real sand and the rut threshold's noise includes the ruts "
                   "(docs/measured.md, 'A rut carved into a real pair')")
def test_the_finder_reports_both_carved_tracks(carved):
    _, c, out = carved
    s = inj.score(out, c)
    assert s["found"] == 2 and not s["phantoms"]
    for t in s["tracks"]:
        assert abs(t["depth_error_mm"]) <= 3.0


def test_a_missed_carved_rut_is_no_confident_no_rut(carved):
    """Until the finder reports the carved pair, its answer must not be an ok "no rut": the
    verdict's detectable share is where a rut can start (the ground's scatter about its model,
    which the ruts it follows widen, within the seed bound), not where the matcher alone
    could tell one."""
    _, c, out = carved
    s = inj.score(out, c)
    noise = out.report["rut"]["noise"]
    assert noise["detectable_fraction"] <= min(noise["matcher_detectable_fraction"],
                                               noise["relief_detectable_fraction"])
    assert s["found"] == 2 or out.report["verdict"] != "ok", (s["found"], noise)
