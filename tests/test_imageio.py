"""lunarviz.imageio.read_image: conversions with exact expected pixels, refusals by message."""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "robustness"))
import inputs as I  # noqa: E402, N812

from lunarviz.errors import CalibrationError, InputError  # noqa: E402
from lunarviz.imageio import MAX_PIXELS, read_image, to_gray_u8  # noqa: E402


def test_12bit_in_16_is_shifted_by_its_highest_bit(tmp_path):
    g = np.array([[0, 16, 2048, 4095]], np.uint16).repeat(3, 0)  # 12-bit sensor values
    cv2.imwrite(str(tmp_path / "a.png"), g)
    out = read_image(tmp_path / "a.png", "left", mode="gray")
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out[0], [0, 1, 128, 255])  # >> 4, not >> 8 (0, 0, 8, 15)
    full = np.array([[0, 256, 65535]], np.uint16)
    cv2.imwrite(str(tmp_path / "b.png"), full)
    np.testing.assert_array_equal(read_image(tmp_path / "b.png", "x", "gray")[0], [0, 1, 255])


def test_grey_converter_keeps_12_bits_in_16_and_agrees_with_read_image(tmp_path):
    """The one grey converter: a 12-bit image in 16 bits is shifted by 4 (256 levels, not the
    16 that a division by 257 left), exactly as read_image converts the same file; colour goes
    through cv2.cvtColor after the shift, as read_image does."""
    g = np.array([[0, 16, 2048, 4095]], np.uint16).repeat(3, 0)
    np.testing.assert_array_equal(to_gray_u8(g)[0], [0, 1, 128, 255])
    ramp = (np.arange(4096, dtype=np.uint16).reshape(64, 64))
    assert len(np.unique(to_gray_u8(ramp))) == 256  # / 257 gave 16 levels
    cv2.imwrite(str(tmp_path / "r.png"), ramp)
    np.testing.assert_array_equal(to_gray_u8(ramp), read_image(tmp_path / "r.png", "x", "gray"))
    rgb16 = (I.noise(5, 7, 3, seed=5).astype(np.uint16) << 4)  # 12-bit colour
    cv2.imwrite(str(tmp_path / "c.png"), rgb16)
    np.testing.assert_array_equal(to_gray_u8(rgb16), read_image(tmp_path / "c.png", "x", "gray"))
    np.testing.assert_array_equal(
        to_gray_u8(rgb16), cv2.cvtColor((rgb16 >> 4).astype(np.uint8), cv2.COLOR_BGR2GRAY))


def test_grey_converter_on_8_bit_float_and_bad_shapes():
    """8-bit grey comes back as it is (the demo's pixels are untouched), colour and BGRA are
    OpenCV's grey, a single channel is squeezed, floats are scaled by their maximum; anything
    else is refused with the shape. Every stage uses this one function."""
    g = I.noise(5, 7, seed=6)
    assert to_gray_u8(g) is g
    bgr = I.noise(5, 7, 3, seed=7)
    np.testing.assert_array_equal(to_gray_u8(bgr), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    bgra = np.dstack([bgr, np.full((5, 7), 9, np.uint8)])
    np.testing.assert_array_equal(to_gray_u8(bgra), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    np.testing.assert_array_equal(to_gray_u8(g[:, :, None]), g)
    np.testing.assert_array_equal(to_gray_u8(np.array([[0.0, 0.25, 0.5]])), [[0, 128, 255]])
    for bad in (np.zeros((4, 4, 2), np.uint8), np.zeros((0, 3), np.uint8), np.zeros(5)):
        with pytest.raises(InputError, match=r"grey or colour image.*shape"):
            to_gray_u8(bad)
    import lunarviz.rutfinding.image as rut_image
    import lunarviz.rutfinding.surface as surface
    import lunarviz.stereo.dense as dense
    import lunarviz.stereo.features as features

    for mod in (rut_image, surface, dense, features):
        assert mod.to_gray_u8 is to_gray_u8, mod.__name__
    assert not hasattr(dense, "to_grey")


def test_colour_alpha_and_grey_conversions(tmp_path):
    bgr = I.noise(5, 7, 3, seed=3)
    bgra = np.dstack([bgr, np.full((5, 7), 9, np.uint8)])
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    np.testing.assert_array_equal(read_image(tmp_path / "a.png", "x"), bgr)  # alpha dropped
    np.testing.assert_array_equal(
        read_image(tmp_path / "a.png", "x", "gray"), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    g = I.noise(5, 7, seed=4)
    cv2.imwrite(str(tmp_path / "g.png"), g)
    c = read_image(tmp_path / "g.png", "x", "color")
    assert c.shape == (5, 7, 3) and all((c[..., k] == g).all() for k in range(3))


def test_huge_header_is_refused_without_allocating(tmp_path):
    I.huge_png(tmp_path / "h.png", 60000, 60000)
    I.huge_png(tmp_path / "m.png", 9000, 9000)  # 81 Mpx: under Pillow's bomb limit, over ours
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    with pytest.raises(InputError, match=r"h\.png: left image header claims 3600 Mpx"):
        read_image(tmp_path / "h.png", "left")
    with pytest.raises(CalibrationError, match=r"m\.png: .* 9000x9000 pixels, more than"):
        read_image(tmp_path / "m.png", "calibration", error=CalibrationError)
    assert time.perf_counter() - t < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 200_000  # kB
    assert 9000 * 9000 > MAX_PIXELS


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: None, "left image not found"),
        (lambda p: p.write_bytes(b""), "left image is empty"),
        (lambda p: p.write_text("hello"), "not an image file"),
        (lambda p: I.truncate(I.write_png(p, I.noise())), "left image is truncated"),
        (lambda p: I.corrupt(I.write_png(p, I.noise(seed=2))), "left image is"),
    ],
    ids=["missing", "empty", "text", "truncated", "corrupt"],
)
def test_refusals_name_the_file(tmp_path, capfd, make, message):
    p = tmp_path / "left.png"
    make(p)
    with pytest.raises(InputError, match=message) as e:
        read_image(p, "left")
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    assert capfd.readouterr().err == ""  # no decoder chatter on the terminal


def test_float_rgb_tiff_pillow_lacks_is_read_by_opencv(tmp_path):
    a = (np.arange(20 * 30 * 3, dtype=np.float32).reshape(20, 30, 3) / (20 * 30 * 3 - 1))
    cv2.imwrite(str(tmp_path / "f.tif"), a)
    out = read_image(tmp_path / "f.tif", "left")
    assert out.shape == (20, 30, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, np.round(a * 255).astype(np.uint8))  # max -> 255
