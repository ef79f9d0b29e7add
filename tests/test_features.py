"""Sparse matching on a synthetic textured ground plane (exact disparity truth)."""

from __future__ import annotations

import numpy as np
import pytest
from synth_stereo import plane_points, render, small_rig, texture

from lunarviz.errors import GeometryError, InputError
from lunarviz.stereo.features import FeatureConfig, sparse_match, surf_available
from lunarviz.stereo.rectify import rectify_calibrated
from lunarviz.rutfinding.config import margin


@pytest.fixture(scope="module")
def scene():
    rig = small_rig()
    tex = texture()
    left, right = render(rig, "left", tex), render(rig, "right", tex)
    rect = rectify_calibrated(rig)
    rut = np.zeros(left.shape, bool)
    rut[250:420, 300:520] = True  # a stand-in rut mask, in original left pixels
    return rig, left, right, rect, rut


def _true_xr(rig, rect, uv_left):
    X = plane_points(rig, uv_left)
    p = np.column_stack([X, np.ones(len(X))]) @ rect.P2.T
    return p[:, 0] / p[:, 2]


def test_sparse_matches_are_on_the_mask_row_aligned_and_subpixel(scene):
    rig, left, right, rect, rut = scene
    region = rut | margin(rut, 40)
    m = sparse_match(left, right, rect, region, FeatureConfig(), rng=0)
    assert len(m) > 300, m.counts
    # every match satisfies the rectified-row constraint, and the refined right point is on the
    # left point's row
    tol = FeatureConfig().epipolar_tol_px
    assert np.all(np.abs(m.dy) <= tol)
    assert np.array_equal(m.rect_right[:, 1], m.rect_left[:, 1])
    # original-left pixels are consistent with the rectified ones and lie on the mask (+1 px)
    assert np.abs(rect.to_rectified(m.uv_left) - m.rect_left).max() < 1e-3
    iu = np.round(m.uv_left).astype(int)
    near = region | margin(region, 2)
    assert near[iu[:, 1], iu[:, 0]].all()
    # disparity against the plane truth: slanted LK refinement, ~0.013 px here
    err = m.rect_right[:, 0] - _true_xr(rig, rect, m.uv_left)
    med, p95, bias = np.median(np.abs(err)), np.percentile(np.abs(err), 95), np.median(err)
    print(f"sparse lk: n={len(m)} median |err| {med:.4f} px, p95 {p95:.4f}, bias {bias:+.4f}")
    assert med < 0.025 and p95 < 0.08 and abs(bias) < 0.01
    # the refinement must beat the detector's own positions (~0.04 px)
    raw = sparse_match(left, right, rect, region, FeatureConfig(refine="none"), rng=0)
    err_raw = raw.rect_right[:, 0] - _true_xr(rig, rect, raw.uv_left)
    assert np.median(np.abs(err_raw)) > 1.5 * med


@pytest.mark.parametrize("detector", ["orb", "akaze", "auto"])
def test_other_detectors(scene, detector):
    rig, left, right, rect, rut = scene
    m = sparse_match(left, right, rect, rut | margin(rut, 40), FeatureConfig(detector=detector))
    assert len(m) > 50, m.counts
    assert m.detector == ("surf" if detector == "auto" and surf_available() else
                          "sift" if detector == "auto" else detector)
    err = m.rect_right[:, 0] - _true_xr(rig, rect, m.uv_left)
    assert np.median(np.abs(err)) < 0.05


def test_surf_absent_is_a_clear_error(scene):
    rig, left, right, rect, rut = scene
    if surf_available():
        pytest.skip("this OpenCV has SURF")
    with pytest.raises(InputError, match="SURF"):
        sparse_match(left, right, rect, rut, FeatureConfig(detector="surf"))


def test_no_features_is_a_geometry_error(scene):
    rig, left, right, rect, rut = scene
    flat = np.full_like(left, 120)
    with pytest.raises(GeometryError, match="no features"):
        sparse_match(flat, flat, rect, rut)


def test_half_scale_detection_keeps_the_precision(scene):
    rig, left, right, rect, rut = scene
    region = rut | margin(rut, 40)
    m = sparse_match(left, right, rect, region, FeatureConfig(detect_scale=0.5), rng=0)
    assert len(m) > 100, m.counts
    err = m.rect_right[:, 0] - _true_xr(rig, rect, m.uv_left)
    assert np.median(np.abs(err)) < 0.025
    assert np.all(np.abs(m.dy) <= 2 * FeatureConfig().epipolar_tol_px)


def test_right_search_mask_covers_the_disparity_range():
    from lunarviz.stereo.features import right_search_mask

    m = np.zeros((5, 40), bool)
    m[2, 20] = True
    out = right_search_mask(m, 3, 7, 1)
    assert out[2, 13:18].all() and not out[2, 12] and not out[2, 18]
    assert out[1, 15] and out[3, 15] and not out[0, 15]


def test_sparse_matching_on_the_real_navcam_pair_after_weak_rectification():
    """Real Curiosity Navcam pair, projective (no calibration): every match obeys the rectified
    row constraint; the median |dy| of the feature matches is well below the raw pair's ~2.4 px;
    the original pixels map back onto the rectified ones exactly."""
    from pathlib import Path

    import cv2

    from lunarviz.stereo.rectify import rectify

    d = Path(__file__).resolve().parent / "data" / "msl_navcam_stereo_sol1431"
    name = "B_524534514EDR_F0562034NCAM00280M_.jpeg"
    left = cv2.imread(str(d / f"NL{name}"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(d / f"NR{name}"), cv2.IMREAD_GRAYSCALE)
    assert left is not None and right is not None, f"Navcam pair not found in {d}"
    rect = rectify(left, right, None, rng=0)
    region = np.zeros(left.shape, bool)
    region[600:950, 100:900] = True  # the regolith and rocks below the outcrop
    m = sparse_match(left, right, rect, region, FeatureConfig(), rng=0)
    assert len(m) > 500, m.counts
    assert np.all(np.abs(m.dy) <= FeatureConfig().epipolar_tol_px)
    assert np.median(np.abs(m.dy)) < 0.25
    assert np.median(m.ncc) > 0.9
    assert np.abs(rect.to_rectified(m.uv_left) - m.rect_left).max() < 1e-6
    assert np.abs(rect.to_rectified(m.uv_right, "right") - m.rect_right).max() < 1e-6
