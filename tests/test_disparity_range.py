"""The rectified rig owns the disparity range (lunarviz.stereo.rectification): its bounds
against the disparities its own projections give (calibrated, native with the offset at
infinity, projective), computed once per run, and the same bounds in every stage that
searches (coarse and fine dense passes, sparse features, the verdict's check)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import lunarviz.reconstruct as recon
import lunarviz.rutfinding.geometry as geometry
import lunarviz.stereo.features as features
import lunarviz.stereo.rectification as rectification
from lunarviz.errors import GeometryError
from lunarviz.reconstruct import ReconstructConfig, reconstruct
from lunarviz.stereo.dense import dense_match
from lunarviz.stereo.rectification import Rectification, projective_bounds
from lunarviz.stereo.rectify import rectify_calibrated
from tests.synth_stereo import small_rig


def _disparity_at(rect: Rectification, z_mm: float, y_mm: float = 200.0) -> float:
    """x_l - x_r of a point at depth ``z_mm`` in the rectified left frame, from P1 and P2."""
    R1 = np.eye(3) if rect.R1 is None else np.asarray(rect.R1)
    X = np.r_[R1.T @ np.array([-150.0, y_mm, z_mm]), 1.0]
    xl, xr = rect.P1 @ X, rect.P2 @ X
    return float(xl[0] / xl[2] - xr[0] / xr[2])


def _native_like(f=8581.0, baseline_mm=240.75, d_inf=-776.69, size=(1648, 1200)):
    """A rectification record laid out as the native (CAHVOR) one of the Mastcam-Z 63 mm pair:
    each camera centred on its own axis, so the points at infinity sit at ``d_inf`` (the real
    full-frame rig: f B = 2.066e6 px mm, d_inf = -776.69 px)."""
    w, h = size
    K1 = np.array([[f, 0, 0.5 * w], [0, f, 0.5 * h], [0, 0, 1.0]])
    K2 = K1.copy()
    K2[0, 2] -= d_inf
    P1 = np.hstack([K1, np.zeros((3, 1))])
    P2 = np.hstack([K2, K2 @ np.array([[-baseline_mm], [0.0], [0.0]])])
    z = np.zeros(5)
    return Rectification(mode="calibrated", metric=True, assumptions="", image_size=size,
                         rect_size=size, K1=K1, D1=z, K2=K2, D2=z, M1=K1, M2=K2, P1=P1, P2=P2,
                         Q=None, R1=np.eye(3), F=np.eye(3), baseline_mm=baseline_mm)


def test_calibrated_bounds_are_infinity_to_the_nearest_range():
    rect = rectify_calibrated(small_rig())
    assert rect.d_inf == pytest.approx(0.0, abs=1e-9)  # stereoRectify's zero-disparity layout
    lo, hi = rect.disparity_bounds
    assert lo == pytest.approx(-2.0, abs=1e-9)  # infinity, minus the noise margin
    assert hi == pytest.approx(_disparity_at(rect, 500.0), rel=1e-9)
    far = rect.looking_from(1000.0)
    assert far.disparity_bounds[1] == pytest.approx(_disparity_at(rect, 1000.0), rel=1e-9)
    assert far.disparity_bounds[1] == pytest.approx(hi / 2, rel=1e-9)
    assert rect.looking_from(rect.min_range_mm) is rect
    # never more than half the width above infinity, whatever the range
    assert rect.looking_from(1.0).disparity_bounds[1] == pytest.approx(
        0.5 * rect.rect_size[0], abs=1e-9)
    assert rect.focal_baseline == pytest.approx(_disparity_at(rect, 1.0), rel=1e-6)


def test_native_rig_offsets_infinity_and_keeps_500_px_disparities():
    rect = _native_like()
    assert rect.d_inf == pytest.approx(-776.69, abs=1e-9)
    assert _disparity_at(rect, 1e15) == pytest.approx(rect.d_inf, abs=1e-6)
    lo, hi = rect.looking_from(2550.0).disparity_bounds
    assert lo == pytest.approx(rect.d_inf - 2.0, abs=1e-9)
    assert hi == pytest.approx(_disparity_at(rect, 2550.0), rel=1e-9)
    # 2.6 m: 795 px from infinity (+18 px in this layout), inside the bounds
    d26 = _disparity_at(rect, 2600.0)
    assert d26 - rect.d_inf > 500 and lo < d26 < hi
    # the default 500 mm is capped at half the width above infinity (2.51 m on this rig)
    assert rect.disparity_bounds[1] == pytest.approx(rect.d_inf + 0.5 * 1648, abs=1e-9)
    # the sparse matcher searches the right image where those matches are (the old
    # [-2, 0.15 w] missed every one of them)
    mask = np.zeros((64, rect.rect_size[0]), bool)
    mask[20:40, 100:110] = True
    mr = features.right_search_mask(mask, lo, hi, 0)
    for z in (2600.0, 4000.0, 20000.0, 1e9):
        x_r = 105 - int(round(_disparity_at(rect, z)))
        assert mr[30, x_r], z
    assert not mr[30, :100 - math.ceil(hi) - 1].any()
    assert not mr[30, 110 - math.floor(lo) + 1:].any()


def test_projective_rigs_have_one_default():
    rect = dataclasses.replace(rectify_calibrated(small_rig()), metric=False,
                               baseline_mm=math.nan, mode="projective")
    w = rect.rect_size[0]
    assert rect.disparity_bounds == projective_bounds(w) == (-0.25 * w, 0.25 * w)
    assert rect.d_inf == 0.0 and math.isnan(rect.focal_baseline)
    # dense_match given no rig searches the same default
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (120, 320), dtype=np.uint8)
    right = np.roll(left, 30, axis=1)  # disparity -30 everywhere
    dm = dense_match(left, right)
    lo, hi = projective_bounds(320)
    assert lo - 16 <= dm.disparity_range[0] and dm.disparity_range[1] <= hi + 16
    d = dm.disparity[np.isfinite(dm.disparity)]
    assert d.size > 0.5 * left.size and np.median(np.abs(d + 30)) < 0.2


def test_sparse_features_search_the_rigs_bounds(monkeypatch):
    rect = rectify_calibrated(small_rig()).looking_from(800.0)
    seen = []

    def spy(mask, d_min, d_max, row_margin):
        seen.append((d_min, d_max))
        raise GeometryError("stop here")

    monkeypatch.setattr(features, "right_search_mask", spy)
    w, h = rect.image_size
    img = np.random.default_rng(1).integers(0, 255, (h, w), dtype=np.uint8)
    mask = np.zeros((h, w), bool)
    mask[h // 3:2 * h // 3, w // 3:2 * w // 3] = True
    with pytest.raises(GeometryError, match="stop here"):
        features.sparse_match(img, img, rect, mask)
    assert seen == [rect.disparity_bounds]


@pytest.fixture(scope="module")
def demo_small(tmp_path_factory):
    """The bundled demo at half size (906 x 680 of it, halved), its calibration scaled with
    it: a session that reconstructs in seconds without rendering one."""
    import cv2

    from lunarviz.calibration.rig import load_rig, save_rig
    from lunarviz.scenes.demo import bundled_demo_path

    src, root = bundled_demo_path(), tmp_path_factory.mktemp("demo_disp") / "s"
    root.mkdir()
    for name in ("left.png", "right.png"):
        img = cv2.imread(str(src / name), cv2.IMREAD_UNCHANGED)
        img = img[:img.shape[0] // 2 * 2, :img.shape[1] // 2 * 2]  # even sides: halved exactly
        cv2.imwrite(str(root / name), cv2.resize(img, None, fx=0.5, fy=0.5,
                                                 interpolation=cv2.INTER_AREA))
    rig = load_rig(src / "calibration.yaml")
    S = np.diag([0.5, 0.5, 1.0])
    S[:2, 2] = -0.25  # pixel centres: (u + 0.5) / 2 - 0.5
    w, h = rig.image_size
    save_rig(dataclasses.replace(rig, K1=S @ rig.K1, K2=S @ rig.K2,
                                 image_size=(w // 2, h // 2)), root / "calibration.yaml")
    return root


def test_computed_once_and_the_same_in_every_stage(demo_small, monkeypatch):
    calls = []
    real = rectification.rig_disparity_bounds

    def counted(rect):
        calls.append(rect)
        return real(rect)

    monkeypatch.setattr(rectification, "rig_disparity_bounds", counted)
    coarse, fine = [], []

    def spy(store, fn):
        def wrapped(*a, **kw):
            store.append(kw.get("bounds"))
            return fn(*a, **kw)
        return wrapped

    monkeypatch.setattr(geometry, "dense_match", spy(coarse, geometry.dense_match))
    monkeypatch.setattr(recon, "dense_match", spy(fine, recon.dense_match))
    rec = reconstruct(demo_small, ReconstructConfig(min_range_mm=900.0), write=False)
    assert len(calls) == 1
    rect = calls[0]
    assert rect.min_range_mm == 900.0
    lo, hi = rect.disparity_bounds
    # 900 mm in front of the rig, from its own projections
    assert hi == pytest.approx(_disparity_at(rect, 900.0), rel=1e-9)
    s = rec.report["rut"]["coarse"]["scale"]
    assert len(coarse) == 1 and coarse[0] == pytest.approx((lo * s, hi * s), rel=1e-3)
    assert fine == [(lo, hi)]
    assert rec.report["rut"]["coarse"]["disparity_bounds_px"] == [round(lo, 2), round(hi, 2)]
    assert rec.report["verdict_figures"]["rig_disparity_range_px"] == [lo, hi]
    assert rec.report["checks"]["disparity_range"]["status"] == "ok"
