"""Triangulation: vectorised DLT vs OpenCV, sigma_Z = Z^2 sigma_d / (f B), reprojection bound."""

from __future__ import annotations

import numpy as np

from lunarviz.stereo.rectify import rectify_calibrated
from lunarviz.calibration.rig import make_rig
from lunarviz.stereo.triangulate import triangulate, triangulate_cv, triangulate_disparity


def _rig():
    K = np.array([[2200.0, 0, 1296], [0, 2200.0, 972], [0, 0, 1]])
    R = np.eye(3)
    return make_rig(K, np.zeros(5), K, np.zeros(5), R, [-100.0, 0.0, 0.0], (2592, 1944))


def test_dlt_matches_opencv_and_truth():
    rect = rectify_calibrated(_rig())
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-500, 500, 500), rng.uniform(-300, 300, 500),
                         rng.uniform(1500, 2600, 500)])

    def proj(P):
        h = X @ P[:, :3].T + P[:, 3]
        return h[:, :2] / h[:, 2:]

    a, b = proj(rect.P1), proj(rect.P2)
    tri = triangulate(rect.P1, rect.P2, a, b, sigma_d_px=0.05, R1=rect.R1)
    assert np.abs(tri.points_mm - X).max() < 1e-6
    assert np.abs(triangulate_cv(rect.P1, rect.P2, a, b) - X).max() < 1e-6
    assert tri.keep.all() and tri.reproj_px.max() < 1e-6
    # closed form sigma_Z = Z^2 sigma_d / (f B) agrees with the finite difference
    fb = 2200.0 * 100.0
    assert np.allclose(tri.sigma_z_mm, X[:, 2] ** 2 * 0.05 / fb, rtol=1e-9)
    assert np.allclose(np.abs(tri.ray_shift_mm[:, 2]), tri.sigma_z_mm, rtol=1e-3)
    # ~20 mm of range per pixel at 2.1 m (docs/design.md, "Accuracy physics")
    z21 = 2100.0**2 * 1.0 / fb
    assert 19.0 < z21 < 21.0
    # along a 45-deg normal the sigma shrinks by |n.P|/Z
    n = np.array([0.0, -np.sqrt(0.5), -np.sqrt(0.5)])
    s_n = tri.sigma_along_mm(n)
    assert np.allclose(s_n, np.abs(X @ n) / X[:, 2] * tri.sigma_z_mm, rtol=1e-3)


def test_reprojection_bound_drops_and_counts():
    rect = rectify_calibrated(_rig())
    x = np.array([1000.0, 1100.0, 1200.0])
    y = np.array([900.0, 950.0, 1000.0])
    d = np.array([100.0, 105.0, 110.0])
    a = np.column_stack([x, y])
    b = np.column_stack([x - d, y])
    b[1, 1] += 5.0  # off the epipolar row by 5 px
    tri = triangulate(rect.P1, rect.P2, a, b, max_reproj_px=1.0, R1=rect.R1)
    assert tri.keep.tolist() == [True, False, True]
    assert tri.n_dropped_reproj == 1
    td = triangulate_disparity(rect.P1, rect.P2, x, y, d, R1=rect.R1)
    assert td.keep.all()
    assert np.allclose(td.z_mm, 2200.0 * 100.0 / d, rtol=1e-9)
