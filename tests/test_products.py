"""lunarviz.products on real Mars 2020 products (tests/data/m20_stereo_pds_sol709_711: crops of
the sol 709/711 Mastcam-Z and Navcam RAD products, README there) and on PDS4 / detached-label /
VICAR layouts of the same bytes. Truth: the pixels of the crop, the values printed in the
original labels (quoted below), and the Bayer pattern the label names."""

from __future__ import annotations

import numpy as np
import pds_inputs as P
import pytest

from lunarviz.errors import InputError, SessionError
from lunarviz.products import CFA_CODES, frame_id, is_product, read_product

# verbatim from the full-frame ZL0_0711_..._0630LMA01.IMG label (Mastcam-Z left, 63 mm)
ZL_A = np.array([0.719771, -0.0831109, 0.68923])
ZL_H = np.array([1816.56, 8426.39, 423.269])
ZL_V = np.array([-5481.99, 909.436, 6564.17])
ZL_C = [0.836443, 0.428735, -1.96188]
ZL_ROVER_Q = [0.734655, -0.0189704, 0.0529462, -0.676106]
ZL_ROVER_OFFSET = [254.136, -335.623, -42.4607]
RAD_SCALING = (2.585608854e-06, 0.001201077714)
# NLMV0709_... (Navcam left): CAHVORE, its R and the site frame
NL_R = [1.736e-06, 0.0501396, -0.0171254]
NL_SITE_OFFSET = [293.64166, 90.393745, -6.4170032]


@pytest.fixture(scope="module")
def zl():
    return read_product(P.ZL, "left")


def _pattern(img: np.ndarray) -> float:
    """Strength of a 2x2 pattern: |mean of the image modulated by (-1)^x| over the mean."""
    g = img.astype(np.float64)[8:-8, 8:-8]
    sign = np.where(np.arange(g.shape[1]) % 2, -1.0, 1.0)[None, :]
    return float(abs((g * sign).mean()) / g.mean())


def test_mastcamz_pixels_scaling_and_bits(zl):
    assert zl.standard == "PDS3" and zl.frame_id == "LEFT"
    assert zl.dn.dtype == np.uint16 and zl.dn.shape == (512, 1024) and zl.size == (1024, 512)
    # RAD product: the label scales DN to radiance; pixels carry it in float32
    assert zl.scaling == RAD_SCALING
    assert zl.pixels.dtype == np.float32
    np.testing.assert_allclose(zl.pixels, zl.dn * RAD_SCALING[0] + RAD_SCALING[1], rtol=1e-6)
    # the label keeps its EDR's 12-bit SAMPLE_BIT_MASK, but the RAD samples use 15 bits
    assert zl.mask_bits == 12
    assert int(zl.dn.max()) >= 4096 and zl.bits == int(zl.dn.max()).bit_length() == 15


def test_mastcamz_demosaic_matches_the_labels_cfa(zl):
    assert zl.bayer_method == "RAW_BAYER" and zl.cfa == "RGGB" and zl.mosaic
    rgb = zl.demosaiced
    assert rgb.shape == (512, 1024, 3) and rgb.dtype == np.uint16
    raw = zl.dn
    # bilinear demosaicing keeps each sample at its own site (inside the 1-site border OpenCV
    # extrapolates): R at (even, even), B at (odd, odd), G between, in BGR order; the other
    # OpenCV codes (off by one) put them elsewhere
    inner = (slice(1, -1), slice(1, -1))
    assert np.array_equal(rgb[0::2, 0::2, 2][inner], raw[0::2, 0::2][inner])
    assert np.array_equal(rgb[1::2, 1::2, 0][inner], raw[1::2, 1::2][inner])
    assert np.array_equal(rgb[0::2, 1::2, 1][inner], raw[0::2, 1::2][inner])
    # Mars is red: the red channel is the brightest, blue the darkest
    means = rgb.reshape(-1, 3).mean(0)
    assert means[2] > 1.4 * means[1] > 1.4 * means[0]
    # the raw mosaic has a strong 2x2 pattern; the demosaiced grey none
    import cv2

    grey = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY)
    assert _pattern(raw) > 0.1
    assert _pattern(grey) < 0.005
    # the wrong (usual-naming) code swaps red and blue: the test above would catch it
    wrong = cv2.cvtColor(raw, cv2.COLOR_BayerRG2BGR)
    assert wrong.reshape(-1, 3).mean(0)[0] > wrong.reshape(-1, 3).mean(0)[2]
    assert CFA_CODES["RGGB"] == getattr(cv2, "COLOR_BayerRGGB2BGR", CFA_CODES["RGGB"])


def test_mastcamz_camera_model_and_rover_frame(zl):
    cm = zl.camera_model
    assert cm["MODEL_TYPE"] == "CAHVOR"
    assert cm["MODEL_COMPONENT_ID"] == ["C", "A", "H", "V", "O", "R"]
    assert cm["MODEL_COMPONENT_1"] == ZL_C and cm["MODEL_COMPONENT_2"] == list(ZL_A)
    # the crop's model: H' = H - x0 A, V' = V - y0 A (README), to the 9 digits written
    x0, y0 = P.ZCAM_CROP
    np.testing.assert_allclose(cm["MODEL_COMPONENT_3"], ZL_H - x0 * ZL_A, atol=1e-5)
    np.testing.assert_allclose(cm["MODEL_COMPONENT_4"], ZL_V - y0 * ZL_A, atol=1e-5)
    assert cm["REFERENCE_COORD_SYSTEM_NAME"] == "ROVER_NAV_FRAME"
    assert cm["REFERENCE_COORD_SYSTEM_INDEX"] == [33, 2864, 12]
    assert isinstance(cm, dict) and all(not hasattr(v, "getall") for v in cm.values())
    rover = zl.rover_frame
    assert rover["ORIGIN_ROTATION_QUATERNION"] == ZL_ROVER_Q
    assert rover["ORIGIN_OFFSET_VECTOR"] == ZL_ROVER_OFFSET
    assert rover["REFERENCE_COORD_SYSTEM_NAME"] == "SITE_FRAME"
    assert zl.site_frame is None  # this RAD label has no SITE_COORDINATE_SYSTEM group


def test_navcam_cahvore_not_a_mosaic():
    nl = read_product(P.NL)
    assert nl.dn.shape == (480, 1024) and nl.dn.dtype == np.uint16
    assert nl.bayer_method == "AVERAGED" and not nl.mosaic and nl.image() is nl.dn
    assert nl.mask_bits == 15 and nl.bits == 15 and nl.scaling is None
    cm = nl.camera_model
    assert cm["MODEL_TYPE"] == "CAHVORE" and cm["MODEL_COMPONENT_6"] == NL_R
    assert cm["MODEL_COMPONENT_8"] == 2 and cm["MODEL_COMPONENT_9"] == 0.0  # linearity
    assert nl.site_frame["ORIGIN_OFFSET_VECTOR"] == NL_SITE_OFFSET
    assert frame_id(P.NL) == "LEFT" and frame_id(P.NR) == "RIGHT"


def test_detached_label_reads_the_same(zl, tmp_path):
    lbl = P.detached(P.ZL, tmp_path / "det")
    d = read_product(lbl)
    assert d.standard == "PDS3" and np.array_equal(d.dn, zl.dn)
    assert d.camera_model == zl.camera_model and d.scaling == zl.scaling and d.mosaic
    # the data file named beside its detached label: the label is found
    assert np.array_equal(read_product(lbl.with_suffix(".IMG")).dn, zl.dn)


def test_pds4_label_reads_the_same(zl, tmp_path):
    xml = P.pds4(P.ZL, tmp_path / "p4")
    q = read_product(xml)
    assert q.standard == "PDS4" and q.dn.dtype == np.uint16 and np.array_equal(q.dn, zl.dn)
    assert q.scaling == RAD_SCALING and q.mosaic and q.cfa == "RGGB"
    assert np.array_equal(q.demosaiced, zl.demosaiced)
    for k in ("MODEL_TYPE", *(f"MODEL_COMPONENT_{i}" for i in range(1, 7)),
              "REFERENCE_COORD_SYSTEM_NAME", "REFERENCE_COORD_SYSTEM_INDEX"):
        assert q.camera_model[k] == zl.camera_model[k], k
    assert q.rover_frame["ORIGIN_ROTATION_QUATERNION"] == ZL_ROVER_Q
    assert q.rover_frame["REFERENCE_COORD_SYSTEM_NAME"] == "SITE_FRAME"
    # a decoded (already demosaiced) CFA is no mosaic
    assert not read_product(P.pds4(P.ZL, tmp_path / "dec", cfa_state="Decoded")).mosaic


def test_pds4_cahvore_linearity(tmp_path):
    q = read_product(P.pds4(P.NL, tmp_path / "n"))
    assert q.camera_model["MODEL_TYPE"] == "CAHVORE"
    assert q.camera_model["MODEL_COMPONENT_8"] == 2 and q.camera_model["MODEL_COMPONENT_9"] == 0
    assert q.camera_model["MODEL_COMPONENT_7"] == read_product(P.NL).camera_model[
        "MODEL_COMPONENT_7"]


def test_vicar_file_reads_the_same(zl, tmp_path):
    v = read_product(P.vicar_file(P.ZL, tmp_path / "zl.VIC"))
    assert v.standard == "VICAR" and v.dn.dtype == np.uint16 and np.array_equal(v.dn, zl.dn)
    assert v.mask_bits == 12 and v.bayer_method == "RAW_BAYER" and v.cfa == "RGGB"
    assert np.array_equal(v.demosaiced, zl.demosaiced)
    for k in ("MODEL_TYPE", *(f"MODEL_COMPONENT_{i}" for i in range(1, 7))):
        assert v.camera_model[k] == zl.camera_model[k], k
    assert v.rover_frame["ORIGIN_ROTATION_QUATERNION"] == ZL_ROVER_Q
    # the VICAR header inside this RAD product is its EDR's: no radiance scaling in it
    assert v.scaling is None and v.pixels is v.dn
    # a VICAR file named .IMG is recognised by its first bytes (rms-vicar takes ~1.5 s per
    # label: not read a second time here)
    from lunarviz.products import _is_vicar

    assert _is_vicar(P.vicar_file(P.ZL, tmp_path / "zl.IMG")) and not _is_vicar(P.ZL)


def test_odd_crop_shifts_the_bayer_pattern(zl, tmp_path):
    """A crop starting on an odd sample: the label's FIRST_LINE_SAMPLE says so and the
    demosaiced image is the full one's, shifted (interior: the borders are interpolated)."""
    odd = read_product(P.crop(P.ZL, tmp_path / "odd.IMG", 1, 1, 1000, 500))
    assert odd.cfa == "BGGR"  # one line and one sample on from RGGB
    assert np.array_equal(odd.dn, zl.dn[1:501, 1:1001])
    assert np.array_equal(odd.demosaiced[2:-2, 2:-2], zl.demosaiced[3:499, 3:999])
    assert np.allclose(np.array(odd.camera_model["MODEL_COMPONENT_3"]),
                       np.array(zl.camera_model["MODEL_COMPONENT_3"]) - ZL_A, atol=1e-5)


def test_is_product():
    assert all(is_product(p) for p in ("a.IMG", "a.img", "a.xml", "a.LBL", "b.VIC"))
    assert not any(is_product(p) for p in ("a.png", "a.tif", "a.jpg"))


# ------------------------------------------------------------------------------- refusals


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("make, words", [
    (lambda t: P.truncated(P.ZL, t / "cut.IMG"), ("truncated", "bytes short")),
    (lambda t: P.pointer_past_end(P.ZL, t / "far.IMG"), ("^IMAGE points to byte", "past the end")),
    (lambda t: _write(t / "text.IMG", b"not a product\n"), ("no IMAGE object",)),
    (lambda t: _write(t / "empty.IMG", b""), ("empty",)),
    (lambda t: t / "missing.IMG", ("not found",)),
    (lambda t: P.truncated(P.vicar_file(P.ZL, t / "v.VIC"), t / "vcut.VIC"), ("truncated",)),
    (lambda t: (P.pds4(P.ZL, t / "p4"), (t / "p4" / P.ZL.name).unlink(),
                t / "p4" / (P.ZL.stem + ".xml"))[2], ("cannot be read",)),
    (lambda t: _write(t / "bad.xml", b"<Product_Observational><oops"), ("bad.xml",)),
])
def test_refusals_are_one_line_naming_the_file(make, words, tmp_path):
    path = make(tmp_path)
    with pytest.raises(SessionError) as e:
        read_product(path, "left", error=SessionError)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    for w in words:
        assert w in msg, msg


def test_missing_model_group_is_none(tmp_path):
    p = read_product(P.without_camera_model(P.ZL, tmp_path / "nomodel.IMG"))
    assert p.camera_model is None and p.rover_frame is not None and p.mosaic


def test_mosaic_without_known_cfa_is_refused(tmp_path):
    bad = P.with_label_value(P.ZL, tmp_path / "cfa.IMG", "CFA_TYPE", "BAYER_XYZW")
    with pytest.raises(InputError, match="CFA_TYPE"):
        read_product(bad)
