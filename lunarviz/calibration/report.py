"""The calibration report: ``report.json`` and PNG figures, drawn with OpenCV (no matplotlib).

Files written by :func:`write_report` into the report folder:

- ``report.json``: every number of :class:`~lunarviz.calibration.calibrate.Calibration` (see
  :func:`report_dict`).
- ``per_view_errors.png``: RMS reprojection error per view (left, right, pair); the top panel is
  the first fit with the outlier threshold and the rejected views in red, the bottom panel the
  final fit.
- ``coverage_left.png``, ``coverage_right.png``: how many views' boards covered each part of
  the image, over one of the views, with the corner count of each grid cell.
- ``rectified_pair.png``: the view of median error, rectified, with epipolar lines and the
  rectified corners (left: green, right: magenta).
- ``flatness.png`` (with ``--check``): mean and max point-to-plane distance per view.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from .. import atomic
from .calibrate import INTRINSIC_NAMES, Calibration, read_gray

FONT = cv2.FONT_HERSHEY_SIMPLEX
BLUE, ORANGE, GREEN, RED = (200, 120, 30), (30, 140, 240), (60, 170, 60), (40, 40, 220)
GREY, BLACK, WHITE = (160, 160, 160), (30, 30, 30), (255, 255, 255)


def _f(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _named(names, values) -> dict:
    return {str(n): _f(v) for n, v in zip(names, values, strict=True)}


def report_dict(cal: Calibration) -> dict:
    """The JSON-ready summary of a calibration (numbers in px, degrees and board units)."""
    rig, names = cal.rig, list(cal.views)
    unit = "mm" if cal.board.square_mm != 1.0 else "square"

    def camera(fit, K, D):
        return {
            "K": K.tolist(),
            "D": D.tolist(),
            "rms_px": fit.rms_px,
            "mono_K": fit.K.tolist(),
            "mono_D": fit.D.tolist(),
            "std": {k: _f(v) for k, v in zip(INTRINSIC_NAMES, fit.std, strict=False)},
            "std_about": "standard deviations from the camera's own calibration "
            "(calibrateCameraExtended)",
            "per_view_rms_px": _named(names, fit.per_view_rms_px),
        }

    st = cal.structural
    R_rl = rig.R.T
    t_rl = -rig.R.T @ rig.T
    out = {
        "created_by": rig.meta.get("created_by"),
        "units": f"lengths in {unit}s of the board (square = {cal.board.square_mm:g}), pixels, "
        "degrees; R, T: X_right = R X_left + T",
        "board": {
            "squares": list(cal.board.squares),
            "inner_corners": list(cal.board.inner),
            "square_mm": cal.board.square_mm,
        },
        "image_size": list(cal.image_size),
        "views_used": names,
        "rejection_rule": cal.rejection_rule,
        "rejected": [{"view": n, "reason": r} for n, r in cal.rejected],
        "skipped": [{"view": n, "reason": r} for n, r in cal.skipped],
        "initial_fit": {k: v for k, v in cal.initial.items() if not k.startswith("_")},
        "left": camera(cal.left, rig.K1, rig.D1),
        "right": camera(cal.right, rig.K2, rig.D2),
        "stereo": {
            "R": rig.R.tolist(),
            "T": rig.T.tolist(),
            "baseline": rig.baseline_mm,
            "rms_px": cal.stereo.rms_px,
            "flags": int(cal.stereo.flags),
            "intrinsics": "refined jointly by stereoCalibrate, started from the mono fits"
            if cal.joint
            else "fixed from each camera's own calibration (CALIB_FIX_INTRINSIC)",
            "fixed_intrinsics_step": {
                "rms_px": cal.stereo_fixed.rms_px,
                "T": cal.stereo_fixed.T.tolist(),
                "baseline": float(np.linalg.norm(cal.stereo_fixed.T)),
            },
            "per_view_rms_px": {
                n: {"left": _f(a), "right": _f(b), "pair": _f(c)}
                for n, (a, b), c in zip(
                    names, cal.stereo.per_view_rms_px, cal.stereo.pair_view_rms_px, strict=True
                )
            },
        },
        "structural_eq2": {
            "about": "paper eq. 2, right camera into left camera: R = R1 R2^-1, "
            "t = t1 - R1 R2^-1 t2, from each view's two mono poses; compared with "
            "stereoCalibrate",
            "R_right_to_left": R_rl.tolist(),
            "t_right_to_left": t_rl.tolist(),
            "per_view": {
                n: {"rot_diff_deg": _f(a), "t_diff": _f(b), "T": t.tolist()}
                for n, a, b, t in zip(names, st.rot_diff_deg, st.t_diff_mm, st.T, strict=True)
            },
            "consensus_T": st.T_median.tolist(),
            "consensus_rot_diff_deg": st.mean_rot_diff_deg,
            "consensus_t_diff": st.mean_t_diff_mm,
            "max_rot_diff_deg": _f(st.rot_diff_deg.max()),
            "max_t_diff": _f(st.t_diff_mm.max()),
        },
        "rectification": {
            "residual": "y_left - y_right of matched corners after stereoRectify"
            if cal.rectification.vertical
            else "x_left - x_right (stacked rig)",
            "rms_px": cal.rectification.rms_px,
            "mean_abs_px": cal.rectification.mean_abs_px,
            "max_px": cal.rectification.max_px,
            "per_view_rms_px": _named(names, cal.rectification.per_view_rms_px),
            "per_view_max_px": _named(names, cal.rectification.per_view_max_px),
        },
        "coverage": {
            side: {
                "cell_fraction": cov.cell_fraction,
                "area_fraction": cov.area_fraction,
                "grid_counts": cov.grid_counts.tolist(),
            }
            for side, cov in (("left", cal.coverage_left), ("right", cal.coverage_right))
        },
        "check": None,
        "warnings": list(cal.warnings),
    }
    if cal.check is not None:
        c = cal.check
        out["check"] = {
            "about": "paper's system-error test: every corner triangulated, one plane per view",
            "plane_fitter": c.plane_fitter,
            "mean_distance": c.mean_mm,
            "max_distance": c.max_mm,
            "square_measured_mean": c.square_mean_mm,
            "square_measured_std": c.square_std_mm,
            "square_nominal": c.nominal_square_mm,
            "square_error_percent": 100.0 * (c.square_mean_mm / c.nominal_square_mm - 1.0),
            "per_view": {
                n: {"mean_distance": _f(a), "max_distance": _f(b), "square": _f(s)}
                for n, a, b, s in zip(
                    names, c.per_view_mean_mm, c.per_view_max_mm, c.square_mm, strict=True
                )
            },
        }
    return out


# --------------------------------------------------------------------------------------------
# Figures (hand-drawn with cv2: a bar chart is a few rectangles; matplotlib is not a dependency)
# --------------------------------------------------------------------------------------------


def _text(img, s, org, scale=0.45, color=BLACK, thick=1):
    cv2.putText(img, s, (int(org[0]), int(org[1])), FONT, scale, color, thick, cv2.LINE_AA)


def _bar_panel(title, names, series, colors, labels, hlines=(), marked=(), height=300):
    """One bar chart: ``series`` (k, n) values, grouped per view."""
    series = np.asarray(series, float)
    k, n = series.shape
    group = max(24, 10 * k + 8)
    left, right, top, bottom = 60, 20, 40, 60
    w = left + right + group * n
    w = max(w, 520, int(left + 8.5 * len(title)))
    img = np.full((height, w, 3), 255, np.uint8)
    vmax = max([float(np.nanmax(series))] + [v for v, _, _ in hlines]) * 1.1 or 1.0
    plot_h = height - top - bottom

    def y(v):
        return int(top + plot_h * (1 - v / vmax))

    for t in np.linspace(0, vmax, 5):
        cv2.line(img, (left, y(t)), (w - right, y(t)), (230, 230, 230), 1)
        _text(img, f"{t:.2f}", (5, y(t) + 4), 0.38)
    for i, name in enumerate(names):
        x0 = left + i * group + 4
        for j in range(k):
            v = series[j, i]
            if np.isfinite(v):
                cv2.rectangle(img, (x0 + 10 * j, y(v)), (x0 + 10 * j + 8, y(0)), colors[j], -1)
        col = RED if name in marked else BLACK
        org = (x0, height - bottom + 14 + 12 * (i % 3))
        _text(img, str(name)[:8], org, 0.35, col)
        if name in marked:
            cv2.rectangle(img, (x0 - 2, top), (x0 + 10 * k, y(0)), RED, 1)
    for v, color, label in hlines:
        cv2.line(img, (left, y(v)), (w - right, y(v)), color, 1, cv2.LINE_AA)
        _text(img, label, (w - right - 8 * len(label) - 10, y(v) - 4), 0.38, color)
    cv2.line(img, (left, top), (left, y(0)), BLACK, 1)
    cv2.line(img, (left, y(0)), (w - right, y(0)), BLACK, 1)
    _text(img, title, (left, 22), 0.5)
    lx = left
    for label, color in zip(labels, colors, strict=True):
        cv2.rectangle(img, (lx, height - 16), (lx + 10, height - 6), color, -1)
        _text(img, label, (lx + 14, height - 6), 0.4)
        lx += 14 + 9 * len(label) + 16
    return img


def _vstack(imgs):
    w = max(i.shape[1] for i in imgs)
    padded = [
        cv2.copyMakeBorder(i, 0, 0, 0, w - i.shape[1], cv2.BORDER_CONSTANT, value=WHITE)
        for i in imgs
    ]
    return np.vstack(padded)


def per_view_figure(cal: Calibration) -> np.ndarray:
    """Bars of per-view RMS (px): first fit with threshold and rejected views, then final."""
    colors, labels = (BLUE, ORANGE, GREEN), ("left", "right", "pair")
    panels = []
    ini = cal.initial
    rejected = {n for n, _ in cal.rejected}
    if "_names" in ini:
        s = np.array([ini["_left_per_view"], ini["_right_per_view"], ini["_pair_per_view"]])
        med = float(np.median(s[2]))
        mad = 1.4826 * float(np.median(np.abs(s[2] - med)))
        thr = max(med + 3 * mad, 2 * med)
        panels.append(
            _bar_panel(
                f"first fit, {len(ini['_names'])} views: RMS per view (px); "
                f"rejected in red ({len(rejected)})",
                ini["_names"],
                s,
                colors,
                labels,
                hlines=[(med, GREY, "pair median"), (thr, RED, "pair threshold")],
                marked=rejected,
            )
        )
    s = np.array(
        [cal.left.per_view_rms_px, cal.right.per_view_rms_px, cal.stereo.pair_view_rms_px]
    )
    panels.append(
        _bar_panel(
            f"final fit, {len(cal.views)} views: left {cal.left.rms_px:.3f}, right "
            f"{cal.right.rms_px:.3f}, stereo {cal.stereo.rms_px:.3f} px",
            cal.views,
            s,
            colors,
            labels,
            hlines=[(cal.stereo.rms_px, GREY, "stereo RMS")],
        )
    )
    return _vstack(panels)


def coverage_figure(cal: Calibration, side: str) -> np.ndarray:
    """Heat map of board outlines (views per pixel) over the first view, with cell counts."""
    cov = cal.coverage_left if side == "left" else cal.coverage_right
    w, h = cal.image_size
    out_w = min(960, w)
    s = out_w / w
    out_h = round(h * s)
    path = getattr(cal.corners[0].pair, side)
    try:
        base = cv2.resize(read_gray(path), (out_w, out_h), interpolation=cv2.INTER_AREA)
    except Exception:  # the figure must not fail on an unreadable picture
        base = np.full((out_h, out_w), 128, np.uint8)
    heat = cv2.resize(cov.heat.astype(np.float32), (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    hmax = max(1.0, float(heat.max()))
    color = cv2.applyColorMap((255 * heat / hmax).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    color[heat == 0] = (0, 0, 0)
    img = cv2.addWeighted(cv2.cvtColor(base, cv2.COLOR_GRAY2BGR), 0.45, color, 0.55, 0)
    rows, cols = cov.grid_counts.shape
    for r in range(rows):
        for c in range(cols):
            x0, y0 = int(c * out_w / cols), int(r * out_h / rows)
            x1, y1 = int((c + 1) * out_w / cols), int((r + 1) * out_h / rows)
            n = int(cov.grid_counts[r, c])
            cv2.rectangle(img, (x0, y0), (x1, y1), (200, 200, 200) if n else RED, 1)
            _text(img, str(n), (x0 + 4, y0 + 16), 0.45, WHITE if n else RED)
    bar = np.full((62, out_w, 3), 255, np.uint8)
    _text(
        bar,
        f"{side} camera: board seen in {100 * cov.cell_fraction:.0f}% of the cells, "
        f"{100 * cov.area_fraction:.0f}% of the area",
        (6, 18),
        0.45,
    )
    _text(bar, "colour = views per pixel, numbers = corners per cell", (6, 36), 0.42)
    ramp = cv2.applyColorMap(
        np.tile(np.linspace(0, 255, 256).astype(np.uint8), (10, 1)), cv2.COLORMAP_VIRIDIS
    )
    bar[44:54, 6:262] = ramp
    _text(bar, f"1 ... {hmax:.0f} views", (270, 54), 0.38)
    return np.vstack([bar, img])


def rectified_figure(cal: Calibration) -> np.ndarray:
    """The view of median pair error, rectified, with epipolar lines and corners."""
    rig, rect = cal.rig, cal.rectification
    i = int(np.argsort(cal.stereo.pair_view_rms_px)[len(cal.views) // 2])
    pc = cal.corners[i]
    size = tuple(cal.image_size)
    imgs = []
    for path, K, D, R1, P1, pts in (
        (pc.pair.left, rig.K1, rig.D1, rect.R1, rect.P1, pc.left),
        (pc.pair.right, rig.K2, rig.D2, rect.R2, rect.P2, pc.right),
    ):
        m1, m2 = cv2.initUndistortRectifyMap(K, D, R1, P1, size, cv2.CV_32FC1)
        img = cv2.cvtColor(cv2.remap(read_gray(path), m1, m2, cv2.INTER_LINEAR), cv2.COLOR_GRAY2BGR)
        up = cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), K, D, R=R1, P=P1)
        imgs.append((img, up.reshape(-1, 2)))
    (a, pa), (b, pb) = imgs
    if rect.vertical:
        canvas = np.hstack([a, b])
        off = np.array([size[0], 0])
    else:
        canvas = np.vstack([a, b])
        off = np.array([0, size[1]])
    step = max(8, size[1 if rect.vertical else 0] // 20)
    for v in range(step // 2, size[1 if rect.vertical else 0], step):
        if rect.vertical:
            cv2.line(canvas, (0, v), (canvas.shape[1] - 1, v), GREEN, 1, cv2.LINE_AA)
        else:
            cv2.line(canvas, (v, 0), (v, canvas.shape[0] - 1), GREEN, 1, cv2.LINE_AA)
    r = max(2, size[0] // 300)
    for p in pa:
        cv2.circle(canvas, tuple(np.round(p).astype(int)), r, (0, 220, 0), -1, cv2.LINE_AA)
    for p in pb:
        cv2.circle(canvas, tuple(np.round(p + off).astype(int)), r, (220, 0, 220), -1, cv2.LINE_AA)
    s = min(1.0, 1600 / canvas.shape[1])
    if s < 1:
        canvas = cv2.resize(canvas, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    bar = np.full((28, canvas.shape[1], 3), 255, np.uint8)
    _text(
        bar,
        f"view {pc.name} rectified; residual across epipolar lines: this view RMS "
        f"{rect.per_view_rms_px[i]:.3f} px, all views RMS {rect.rms_px:.3f} / max "
        f"{rect.max_px:.3f} px",
        (6, 19),
        0.45,
    )
    return np.vstack([bar, canvas])


def flatness_figure(cal: Calibration) -> np.ndarray:
    c = cal.check
    unit = "mm" if cal.board.square_mm != 1.0 else "sq"
    return _bar_panel(
        f"system check: point-to-plane distance per view ({unit}); mean {c.mean_mm:.4f}, max "
        f"{c.max_mm:.4f}; square {c.square_mean_mm:.4f} vs {c.nominal_square_mm:g}",
        cal.views,
        np.array([c.per_view_mean_mm, c.per_view_max_mm]),
        (BLUE, ORANGE),
        ("mean", "max"),
        hlines=[(c.mean_mm, GREY, "mean")],
    )


def _png(path: Path, img: np.ndarray) -> Path:
    with atomic.atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"{path}: could not write PNG")
    return path


def write_report(cal: Calibration, out_dir: str | Path) -> list[Path]:
    """Write report.json and the figures into ``out_dir``; returns the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = report_dict(cal)
    figures = {
        "per_view_errors.png": per_view_figure(cal),
        "coverage_left.png": coverage_figure(cal, "left"),
        "coverage_right.png": coverage_figure(cal, "right"),
        "rectified_pair.png": rectified_figure(cal),
    }
    if cal.check is not None:
        figures["flatness.png"] = flatness_figure(cal)
    data["figures"] = sorted(figures)
    written = [atomic.write_text(out / "report.json", json.dumps(data, indent=2) + "\n")]
    written += [_png(out / name, img) for name, img in figures.items()]
    return written
