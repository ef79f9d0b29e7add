"""Issue 5: `--distort` scenes are measured as well as undistorted ones once the rig is calibrated.

The chain a user runs: render chessboards of the (distorted) demo rig, `calibrate` them, put the
calibration beside a `--distort` scene of the same rig, `reconstruct`. The bounds are the ones
the undistorted scene of the same seed meets (seed 3, scale 0.5, rut mask from the truth:
median 0.21 mm, p95 0.80 mm, normal 0.005 deg, worst segment 0.70 mm); scale 0.5 doubles the
full-scale errors. A control run that ignores the distortion shows the calibration matters.

Why distorted scenes were worse (median 0.59, p95 2.16, worst segment 2.9 mm): the rectified
images were resampled with OpenCV's INTER_CUBIC (Keys, a = -0.75), which does not reproduce a
linear ramp: it moves the image content by up to +-0.033 px depending on the sampling phase of
the rectification map (measured as the refinement sees the demo texture). The left and right
maps have different phases, so the disparity of a region is biased by the difference: up to
0.05 px on the far segments (2.8 mm at 3.3 m). The phases are fixed by the rig, so the pattern
was the same for every seed (and present, smaller, in undistorted scenes too). Images rendered
directly in the rectified geometry, or rectified with Lanczos4, have no such bias.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lunarviz.calibration.calibrate import calibrate_folder
from lunarviz.scenes.demo import make_chessboards, make_demo
from lunarviz.scenes.evaluate import evaluate
from lunarviz.reconstruct import ReconstructConfig, reconstruct
from lunarviz.calibration.rig import load_rig, save_rig

CFG = ReconstructConfig(rut_mask_file="ground_truth/rut_mask.png")


@pytest.fixture(scope="module")
def distorted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("distort")
    # 3 x 3 rays per pixel (4 x 4 cost 23 s of CPU, 3 x 3 15 s): the calibration's errors
    # against the true rig, k1/k2 0.0026 (0.0005 at 4 x 4; 0.0064 at 2 x 2, over the 0.005
    # bound), focal 7e-5 relative, baseline 0.005 mm
    make_chessboards(tmp / "boards", views=12, scale=0.5, distort=True, ss=3, seed=5)
    cal = calibrate_folder(tmp / "boards")
    root = tmp / "scene"
    make_demo(root, seed=3, scale=0.5, distort=True)
    true_rig = load_rig(root / "calibration.yaml")
    save_rig(cal.rig, root / "calibration.yaml")  # the user's calibration, not the truth
    return root, cal.rig, true_rig


def _evaluate(root):
    rec = reconstruct(root, CFG, write=False)
    return evaluate(rec.uv, rec.depth_mm, root, rec.plane.normal, rec.soil.state_code)


@pytest.fixture(scope="module")
def calibrated_eval(distorted):
    """The distorted scene reconstructed with the user's calibration, against its truth (once:
    the bounds test and the control both read it)."""
    return _evaluate(distorted[0])


def test_the_scene_is_distorted_and_the_calibration_found_it(distorted):
    _, cal, true = distorted
    assert abs(true.D1[0]) > 0.05  # k1 of the demo's lens: ~6 px at the corners at this scale
    np.testing.assert_allclose(cal.D1[:2], true.D1[:2], atol=0.005)
    np.testing.assert_allclose(cal.K1[:2, :2], true.K1[:2, :2], rtol=5e-4)
    assert abs(cal.baseline_mm - true.baseline_mm) < 0.1


def test_distorted_scene_after_calibration_is_as_good(calibrated_eval):
    ev = calibrated_eval
    print({k: v for k, v in ev.items() if k != "segments"})
    # measured with the user's calibration (the undistorted scene; before the Lanczos fix),
    # after the dense refinement's window-25 change:
    assert ev["n_floor"] > 5000  # 9780
    assert ev["median_abs_mm"] < 0.4  # 0.25 (0.21; 0.59)
    assert ev["p95_abs_mm"] < 1.5  # 0.86 (0.80; 2.16)
    assert abs(ev["bias_mm"]) < 0.2  # 0.04 (0.0004; 0.10)
    assert ev["normal_error_deg"] < 0.05  # 0.014, from the calibration (0.005; 0.035)
    # every segment (median over its rut floor): 0.71 (0.70; 2.88, R7 at 3.3 m). Other seeds
    # with the true rig: 0.72-1.27 distorted, 0.53-0.95 undistorted (before: 2.2-3.0, 1.0-1.4)
    assert ev["segment_max_abs_error_mm"] < 1.1
    assert ev["state_agreement"] > 0.95  # 0.997


def test_ignoring_the_distortion_is_measurably_worse(distorted, calibrated_eval, tmp_path):
    """Control: the same images with D = 0 in the calibration file — the test above can fail."""
    root, cal, _ = distorted
    import shutil

    wrong = tmp_path / "nodist"
    shutil.copytree(root, wrong, ignore=shutil.ignore_patterns("output"))
    save_rig(dataclasses.replace(cal, D1=np.zeros(5), D2=np.zeros(5)), wrong / "calibration.yaml")
    good, bad = calibrated_eval, _evaluate(wrong)
    print("with D", good["median_abs_mm"], good["normal_error_deg"],
          "D = 0", bad["median_abs_mm"], bad["normal_error_deg"])
    assert bad["median_abs_mm"] > 2 * good["median_abs_mm"] or \
        bad["normal_error_deg"] > 10 * good["normal_error_deg"]


def _content_shift(img: np.ndarray, p: float, interpolation: int) -> float:
    """Shift (px, along x) of the image content when ``img`` is resampled at x + p with
    ``cv2.remap(interpolation)``, against a near-exact interpolator (scipy quintic spline),
    as the dense refinement sees it (high-passed, lightly blurred, Lucas-Kanade step)."""
    import cv2
    from scipy import ndimage

    h, w = img.shape
    Y, X = np.mgrid[20:h - 20, 20:w - 20].astype(np.float64)

    def prep(a):
        a = a.astype(np.float32)
        return cv2.GaussianBlur(a - cv2.GaussianBlur(a, (0, 0), 4.0), (0, 0), 0.7)

    ref = prep(ndimage.map_coordinates(img.astype(np.float64), [Y, X + p], order=5))
    got = prep(cv2.remap(img.astype(np.float32), (X + p).astype(np.float32),
                         Y.astype(np.float32), interpolation))
    gx = cv2.Sobel(ref, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    return float((gx * (got - ref)).sum() / (gx * gx).sum())


def test_rectification_does_not_move_the_image_content(distorted, monkeypatch):
    """The root cause above, pinned: the interpolation reconstruct rectifies the matched
    images with must not shift sub-pixel content (INTER_CUBIC does, by 0.03 px at phase 1/4)."""
    import cv2

    from lunarviz import reconstruct as rc
    from lunarviz.stereo.rectify import Rectification

    root, cal, _ = distorted
    left = cv2.imread(str(root / "left.png"), cv2.IMREAD_GRAYSCALE)
    used = []
    orig = Rectification.rectify_image

    def spy(self, image, side="left", interpolation=cv2.INTER_LINEAR):
        if image.ndim == 2:  # the grey images that are matched
            used.append(interpolation)
        return orig(self, image, side, interpolation)

    monkeypatch.setattr(Rectification, "rectify_image", spy)
    colour = cv2.cvtColor(left, cv2.COLOR_GRAY2BGR)  # so the colour copy (display) is told apart
    rc._rectify_stage(colour, colour, cal, CFG)
    assert used, "reconstruct no longer rectifies through Rectification.rectify_image"
    patch = left[200:420, 300:700]
    cubic = _content_shift(patch, 0.25, cv2.INTER_CUBIC)
    print("INTER_CUBIC shift at phase 1/4:", cubic)
    assert abs(cubic) > 0.02  # the test can tell a biased interpolation (measured 0.032)
    for interp in set(used):
        for p in (0.125, 0.25, 0.375):
            shift = _content_shift(patch, p, interp)
            assert abs(shift) < 0.005, (interp, p, shift)  # Lanczos4: <= 0.002
