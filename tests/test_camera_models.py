"""lunarviz.calibration.camera_models: projection and rays of CAHV, CAHVOR, CAHVORE (all
linearity types) and OpenCV's pinhole, against OpenCV where a model coincides with one of
OpenCV's, against the published formulas written out independently (bisection, scalar), and
round trips over the whole frame of the real Mars 2020 models.

The real models are copied from the labels of the full-size products that
tests/data/m20_stereo_pds_sol709_711 was cropped from (GEOMETRIC_CAMERA_MODEL groups, MODEL_COMPONENT_1..9, verbatim) into tests/m20_models.py.
"""

from __future__ import annotations

import math

import cv2
import m20_models as m20
import numpy as np
import pytest

from lunarviz.calibration import camera_models as cm
from lunarviz.errors import CalibrationError

MCZ_L63, MCZ_R110, NAV_L = m20.MCZ63_L, m20.MCZ110_R, m20.NAV_L
MCZ_SIZE, NAV_SIZE = m20.MCZ_SIZE, m20.NAV_SIZE


def _frame_grid(size, n=(41, 31)):
    """Pixels over the whole frame, its outer edges (-0.5 .. w - 0.5) included."""
    w, h = size
    xs, ys = np.meshgrid(np.linspace(-0.5, w - 0.5, n[0]), np.linspace(-0.5, h - 0.5, n[1]))
    return np.column_stack([xs.ravel(), ys.ravel()])


def _round_trip_px(model, size, ranges=(0.3, 1.0, 2.5, 10.0, 1e4)):
    px = _frame_grid(size)
    o, d = model.rays(px)
    assert np.all(np.isfinite(d)) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    return max(float(np.max(np.abs(model.project(o + r * d) - px))) for r in ranges)


# ------------------------------------------------------------------------- real models


@pytest.mark.parametrize("group,size", [
    (g, size) for left, right, size in m20.PAIRS.values() for g in (left, right)],
    ids=[f"{k}_{s}" for k in m20.PAIRS for s in ("left", "right")])
def test_real_models_round_trip_whole_frame(group, size):
    m = cm.from_label(group, size)
    assert m.kind == group["MODEL_TYPE"]
    # pixel -> ray -> point at range -> pixel, corners included (target: 1e-3 px)
    assert _round_trip_px(m, size) < 1e-6
    # point -> pixel -> ray: the point lies on its pixel's ray
    px = _frame_grid(size, (17, 13))
    o, d = m.rays(px)
    P = o + 3.0 * d + np.random.default_rng(0).normal(0, 1e-3, (len(px), 3))
    q = m.project(P)
    o2, d2 = m.rays(q)
    off = np.linalg.norm(np.cross(P - o2, d2), axis=1)
    assert off.max() < 1e-9  # metres


def test_navcam_is_fisheye_and_nearly_central():
    m = cm.from_label(NAV_L, NAV_SIZE)
    assert isinstance(m, cm.CAHVORE) and m.linearity == 0.0 and m.mtype == 2
    assert not m.central
    o, d = m.rays(_frame_grid(NAV_SIZE, (5, 5)))
    # the entrance pupil moves by s(theta) along O; E is ~1e-8 m for this camera
    s = (o - m.C) @ m.O
    assert np.allclose(o - m.C, s[:, None] * m.O, atol=1e-15)
    assert np.abs(s).max() < 1e-7
    # a fisheye: the corner rays are > 55 deg off the axis (a pinhole of this focal length
    # would see 48 deg at the corner)
    ang = np.degrees(np.arccos(np.clip(d @ m.O, -1, 1)))
    assert ang.max() > 55
    assert math.degrees(math.atan(math.hypot(640, 480) / m.hs)) < 48


def test_label_frame_and_component_ids():
    m = cm.from_label(MCZ_L63, MCZ_SIZE)
    assert m.frame == "ROVER_NAV_FRAME (33,2864,12)" and m.size == MCZ_SIZE
    np.testing.assert_allclose(m.C, MCZ_L63["MODEL_COMPONENT_1"])
    # components named out of order by MODEL_COMPONENT_ID are placed by name
    g = dict(MCZ_L63, MODEL_COMPONENT_ID=("A", "C", "H", "V", "O", "R"),
             MODEL_COMPONENT_1=MCZ_L63["MODEL_COMPONENT_2"],
             MODEL_COMPONENT_2=MCZ_L63["MODEL_COMPONENT_1"])
    np.testing.assert_allclose(cm.from_label(g).C, m.C)


def test_label_group_text_parser():
    text = """GROUP = GEOMETRIC_CAMERA_MODEL
  MODEL_TYPE                      = CAHVORE
  MODEL_COMPONENT_ID              = ("C","A","H","V","O","R","E")
  MODEL_COMPONENT_1               = (0.946142,0.346313,-1.89647)
  MODEL_COMPONENT_2               = (0.833361,0.00929845,0.552666)
  MODEL_COMPONENT_3               = (533.63,745.615,355.864)
  MODEL_COMPONENT_4               = (-4.25495,2.73897,884.46)
  MODEL_COMPONENT_5               = (0.83329,0.0107144,0.552747)
  MODEL_COMPONENT_6               = (1.736e-06,0.0501396,-0.0171254)
  MODEL_COMPONENT_7               = (-8.0e-09,1.0e-08,
                                     -2.9e-08)
  MODEL_COMPONENT_8               = 2.0
  MODEL_COMPONENT_9               = 0.0
  REFERENCE_COORD_SYSTEM_NAME     = "ROVER_NAV_FRAME"
END_GROUP = GEOMETRIC_CAMERA_MODEL
"""
    g = cm.label_group(text)
    a, b = cm.from_label(g), cm.from_label(NAV_L)
    for k in "CAHVORE":
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.frame == "ROVER_NAV_FRAME" and a.mtype == 2
    assert cm.label_group("GROUP = OTHER\nEND_GROUP = OTHER") is None


@pytest.mark.parametrize("change,msg", [
    ({"MODEL_TYPE": "CAHVQ"}, "not supported"),
    ({"MODEL_COMPONENT_8": 4.0}, "linearity type 4"),
    ({"MODEL_COMPONENT_8": "x"}, "not numbers"),
    ({"MODEL_COMPONENT_7": None}, "without MODEL_COMPONENT_7 \\(E\\)"),
    ({"MODEL_COMPONENT_2": (0.8, 0.0, 0.0)}, "not a unit vector"),
    ({"MODEL_COMPONENT_3": (1.0, float("nan"), 2.0)}, "NaN"),
    ({"MODEL_COMPONENT_5": (1.0, 2.0)}, "expected 3"),
])
def test_label_errors_are_calibration_errors(change, msg):
    g = {k: v for k, v in dict(NAV_L, **change).items() if v is not None}
    with pytest.raises(CalibrationError, match=msg):
        cm.from_label(g, where="NLMV.IMG")


def test_m20_metadata():
    meta = {"camera_model_type": "CAHVORE", "dimension": "(1288,968)", "site": 32,
            "drive": 604, "camera_model_component_list":
            "(0.950849,0.349753,-1.89429);(0.824195,0.0290508,0.565575);"
            "(2041.2,3032.24,1457.62);(-71.0941,9.0217,3538);(0.824089,0.0304646,0.565654);"
            "(0.000001736,0.0501396,-0.0171254);(-0.000000008,0.00000001,-0.000000029);2;0.0"}
    m = cm.from_m20_metadata(meta)
    assert m.kind == "CAHVORE" and m.linearity == 0.0 and m.size == (1288, 968)
    assert _round_trip_px(m, (4 * 1288, 4 * 968)) < 1e-6  # the model's own (sensor) grid


# ------------------------------------------------------------------ against OpenCV


def _synthetic_axes(f=(800.0, 790.0), c=(330.0, 250.5), rvec=(0.1, -0.2, 0.05)):
    """A CAHV whose camera frame is R (model -> camera): H = fx e1 + cx A, V = fy e2 + cy A."""
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    e1, e2, a = R
    C = np.array([0.3, -0.2, 1.1])
    K = np.array([[f[0], 0, c[0]], [0, f[1], c[1]], [0, 0, 1.0]])
    return C, a, f[0] * e1 + c[0] * a, f[1] * e2 + c[1] * a, K, R


def _points(C, R, n=400, half_angle_deg=40.0, seed=1):
    rng = np.random.default_rng(seed)
    th = np.radians(rng.uniform(0, half_angle_deg, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    d_cam = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    return C + (d_cam * rng.uniform(0.5, 20, (n, 1))) @ R


def test_cahv_is_opencv_pinhole():
    C, A, H, V, K, R = _synthetic_axes()
    m = cm.make_model("CAHV", dict(C=C, A=A, H=H, V=V))
    P = _points(C, R)
    ref, _ = cv2.projectPoints(((P - C) @ R.T).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K,
                               None)
    np.testing.assert_allclose(m.project(P), ref.reshape(-1, 2), atol=1e-9)
    K2, R2, skew = m.pinhole()
    np.testing.assert_allclose(K2, K, atol=1e-9)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    assert abs(skew) < 1e-9
    ph = cm.Pinhole(K, np.zeros(5), R, C)
    np.testing.assert_allclose(ph.project(P), m.project(P), atol=1e-9)


def test_cahvor_with_o_along_a_is_opencv_radial():
    # O = A and r0 = 0: P' = P + (r1 tau + r2 tau^2) lambda is OpenCV's k1, k2 (tau = r^2)
    C, A, H, V, K, R = _synthetic_axes()
    r = np.array([0.0, -0.21, 0.05])
    m = cm.make_model("CAHVOR", dict(C=C, A=A, H=H, V=V, O=A, R=r))
    P = _points(C, R, half_angle_deg=30)
    D = np.array([r[1], r[2], 0, 0, 0])
    ref, _ = cv2.projectPoints(((P - C) @ R.T).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(m.project(P), ref.reshape(-1, 2), atol=1e-8)
    ph = cm.Pinhole(K, D, R, C)
    px = m.project(P)
    np.testing.assert_allclose(m.rays(px)[1], ph.rays(px)[1], atol=1e-10)


def test_cahvore_fisheye_with_o_along_a_is_opencv_fisheye():
    # L = 0, E = 0, O = A, r0 = 0: chi' = theta (1 + r1 theta^2 + r2 theta^4), OpenCV's
    # equidistant fisheye with k1 = r1, k2 = r2
    C, A, H, V, K, R = _synthetic_axes(f=(400.0, 400.0), c=(640.0, 480.0))
    r = np.array([0.0, 0.05, -0.017])
    m = cm.make_model("CAHVORE", dict(C=C, A=A, H=H, V=V, O=A, R=r, E=np.zeros(3), mtype=2))
    P = _points(C, R, half_angle_deg=85)
    ref, _ = cv2.fisheye.projectPoints(((P - C) @ R.T).reshape(-1, 1, 3), np.zeros(3),
                                       np.zeros(3), K, np.array([r[1], r[2], 0.0, 0.0]))
    np.testing.assert_allclose(m.project(P), ref.reshape(-1, 2), atol=1e-8)
    # and beyond 90 deg off the axis, which OpenCV's fisheye does not model: equidistant
    # r = f theta_d, theta_d = theta (1 + k1 theta^2 + k2 theta^4), written out
    X = np.array([[0.9, 0.0, -0.2], [0.0, -0.8, -0.3]])
    th = np.arctan2(np.hypot(X[:, 0], X[:, 1]), X[:, 2])
    thd = th * (1 + r[1] * th ** 2 + r[2] * th ** 4)
    phi = np.arctan2(X[:, 1], X[:, 0])
    ref2 = np.column_stack([640 + 400 * thd * np.cos(phi), 480 + 400 * thd * np.sin(phi)])
    assert np.all(th > np.pi / 2)
    np.testing.assert_allclose(m.project(C + X @ R), ref2, atol=1e-8)


# ------------------------------------------- against the formulas, written out (scalar)


def _reference_cahvore(P, C, A, H, V, O, R, E, L):  # noqa: E741
    """Gennery 2006 for one point: theta by bisection on the pupil-shift equation, then
    chi(theta), the radial terms and CAHV (independent of the module's Newton solvers)."""
    d = np.asarray(P, float) - C
    zeta = d @ O
    lv = d - zeta * O
    lam = np.linalg.norm(lv)

    def g(t):
        s = (t / math.sin(t) - 1) * (E[0] + E[1] * t * t + E[2] * t ** 4) if t > 0 else 0.0
        return (zeta - s) * math.sin(t) - lam * math.cos(t)

    lo, hi = 0.0, math.pi - 1e-9
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(mid) < 0 else (lo, mid)
    t = 0.5 * (lo + hi)
    chi = math.tan(L * t) / L if L > 0 else (math.sin(L * t) / L if L < 0 else t)
    chip = chi * (1 + R[0] + R[1] * chi ** 2 + R[2] * chi ** 4)
    q = O + chip * lv / lam
    return np.array([q @ H / (q @ A), q @ V / (q @ A)])


@pytest.mark.parametrize("mtype,mparm", [(1, 0.0), (2, 0.0), (3, 0.6), (3, -0.4)],
                         ids=["perspective", "fisheye", "general+", "general-"])
def test_cahvore_all_linearity_types_against_formula(mtype, mparm):
    C, A, H, V, K, R = _synthetic_axes(f=(500.0, 505.0), c=(640.0, 480.0))
    O = A + 0.02 * R[0] - 0.01 * R[1]  # noqa: E741 (optical axis off the pointing axis)
    O = O / np.linalg.norm(O)  # noqa: E741
    r = np.array([0.001, 0.04, -0.01])
    E = np.array([0.01, -0.02, 0.005])  # an entrance pupil moving by centimetres
    m = cm.make_model("CAHVORE", dict(C=C, A=A, H=H, V=V, O=O, R=r, E=E, mtype=mtype,
                                      mparm=mparm))
    L = m.linearity
    assert L == {1: 1.0, 2: 0.0, 3: mparm}[mtype]
    P = _points(C, R, n=60, half_angle_deg=50)
    got = m.project(P)
    ref = np.array([_reference_cahvore(p, C, A, H, V, O, r, E, L) for p in P])
    np.testing.assert_allclose(got, ref, atol=1e-7)
    # rays: from C + s(theta) O, and back through project
    assert not m.central
    assert _round_trip_px(m, (1280, 960)) < 1e-6
    o, d = m.rays(got)
    off = np.linalg.norm(np.cross(P - o, d), axis=1)
    assert off.max() < 1e-9


def test_cahvore_perspective_without_e_is_cahvor():
    a = cm.from_label(MCZ_L63)
    b = cm.make_model("CAHVORE", dict(C=a.C, A=a.A, H=a.H, V=a.V, O=a.O, R=a.R, E=np.zeros(3),
                                      mtype=1))
    assert b.central
    P = a.rays(_frame_grid(MCZ_SIZE, (9, 7)))[1] * 3.0 + a.C
    np.testing.assert_allclose(b.project(P), a.project(P), atol=1e-9)


# ------------------------------------------------------------------- the rest


def test_points_out_of_view_are_nan():
    m = cm.from_label(MCZ_L63)
    behind = m.C - 2.0 * m.A
    assert np.all(np.isnan(m.project(behind[None])))
    g = dict(NAV_L, MODEL_COMPONENT_8=1.0)  # a perspective CAHVORE sees < 90 deg
    p = cm.from_label(g)
    side = p.C + np.cross(p.O, [0, 0, 1.0])  # 90 deg off the axis
    assert np.all(np.isnan(p.project(side[None])))


@pytest.mark.parametrize("group", [MCZ_L63, NAV_L], ids=["cahvor", "cahvore"])
def test_moved_and_rotated(group):
    m = cm.from_label(group)
    R = cv2.Rodrigues(np.array([0.3, -0.1, 0.2]))[0]
    t = np.array([1.0, -2.0, 0.5])
    P = m.rays(_frame_grid(MCZ_SIZE if m.kind == "CAHVOR" else NAV_SIZE, (9, 7)))[1] * 4 + m.C
    np.testing.assert_allclose(m.moved(R, t).project(P @ R.T + t), m.project(P), atol=1e-8)
    # turned about its own centre: the centre stays, the axis turns
    small = cv2.Rodrigues(np.array([0.0, 0.0, 1e-3]))[0]
    r = m.rotated(small)
    np.testing.assert_allclose(r.C, m.C, atol=1e-15)
    np.testing.assert_allclose(r.A, small @ m.A)
    d = cm.from_dict(m.as_dict())
    np.testing.assert_array_equal(d.project(P), m.project(P))


def test_pinhole_round_trip_and_moved():
    C, A, H, V, K, R = _synthetic_axes()
    ph = cm.Pinhole(K, np.array([-0.2, 0.05, 1e-3, -5e-4, 0.0]), R, C, (660, 500))
    px = _frame_grid((660, 500))
    o, d = ph.rays(px)
    np.testing.assert_allclose(ph.project(o + 2.0 * d), px, atol=1e-6)
    Rw = cv2.Rodrigues(np.array([0.1, 0.2, -0.3]))[0]
    tw = np.array([0.5, 0.1, -0.2])
    P = o + 2.0 * d
    np.testing.assert_allclose(ph.moved(Rw, tw).project(P @ Rw.T + tw), ph.project(P),
                               atol=1e-9)


@pytest.mark.parametrize("group", [MCZ_L63, NAV_L], ids=["cahvor", "cahvore"])
def test_with_pixels_crop_and_block_average(group):
    m = cm.from_label(group)
    P = m.rays(_frame_grid((1280, 960), (9, 7)))[1] * 3 + m.C
    q = m.project(P)
    crop = m.with_pixels(1.0, -100.0, 1.0, -40.0, size=(400, 300))
    np.testing.assert_allclose(crop.project(P), q - [100.0, 40.0], atol=1e-9)
    k = 4  # pixel i of the block average covers original pixels k i .. k i + k - 1
    dec = m.with_pixels(1 / k, (1 / k - 1) / 2)
    np.testing.assert_allclose(dec.project(P), (q - (k - 1) / 2) / k, atol=1e-9)
    assert crop.size == (400, 300)
