"""The rover's frame: the rig a pair of rover products carries in its labels, and the ground,
the ruts and the camera expressed in the frame the labels' camera models are given in.

A rover product's camera model (``GEOMETRIC_CAMERA_MODEL``: C, A, H, V ...) is given in the
rover's navigation frame (Mars 2020: ``ROVER_NAV_FRAME``, x forward, y right, z down, its origin
on the ground under the rover when it stands on flat ground; C in metres). A session with no
calibration file whose two inputs carry such models takes its rig from them
(:func:`rig_from_products`); lunarviz reconstructs in the left-camera frame, and
``rig.models_to_left()`` (``rig.R_left`` and the left model's centre) maps the models' frame
into it. :func:`rover_figures` maps the other way: the fitted ground plane (``plane_rover``),
each rut's centreline, the left camera's centre, and the camera height above the fitted
ground next to the height the frame itself gives (``-C_z``, in a z-down frame whose origin
is on the ground).

Written here (no library knows these frames): the label groups read through
:mod:`lunarviz.products` and the models through
:func:`lunarviz.calibration.camera_models.from_label`; the rig is
:func:`lunarviz.calibration.importer.rig_from_models`'s.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from .errors import InputError

log = logging.getLogger(__name__)


def rig_from_products(left: Path, right: Path, size: tuple[int, int]):
    """The rig of a session without a calibration file, from its products' camera models.

    Args:
        left, right: the session's inputs (files of any kind: only rover products carry
            models, :func:`lunarviz.products.is_product`).
        size: (width, height) of the images (the models are for the products' own pixels).

    Returns:
        (rig, None) when both are products whose labels hold a camera model group (a
        :class:`lunarviz.calibration.rig.StereoRig` holding the two native models, rectified
        through them); (None, reason) when a label has no ``GEOMETRIC_CAMERA_MODEL`` (one
        sentence naming it: the pair runs uncalibrated); (None, None) when the inputs are
        not both products.

    Raises:
        CalibrationError: a label's model group cannot be read (a missing component, an
            unknown type or linearity type) or the two models' frames differ: one line
            naming the file.
        InputError: a product cannot be read (as the pipeline's image reader says it).
    """
    from .calibration import camera_models as cm
    from .calibration.importer import rig_from_models
    from .products import is_product, read_product

    paths = (Path(left), Path(right))
    if not all(is_product(p) for p in paths):
        return None, None
    groups = []
    for p, what in zip(paths, ("left", "right")):
        groups.append(read_product(p, what, InputError).camera_model)
    missing = [p.name for p, g in zip(paths, groups) if not g]
    if missing:
        return None, (f"{' and '.join(missing)}: no GEOMETRIC_CAMERA_MODEL group in the label "
                      f"and no calibration file: the pair is matched uncalibrated (projective, "
                      f"no millimetres)")
    models = [cm.from_label(g, tuple(size), where=str(p)) for p, g in zip(paths, groups)]
    rig, _, notes = rig_from_models(models[0], models[1], tuple(size),
                                            source=f"{paths[0]} + {paths[1]}")
    for n in notes:
        log.info("%s", n)
    return rig, None


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def left_to_rover(rig) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): a point ``p`` of the left-camera frame (mm) is ``R @ p + t`` in the models'
    frame (mm); the inverse of ``rig.models_to_left()``. Raises CalibrationError without
    models."""
    M = np.asarray(rig.models_to_left(), float)  # X_left_mm = 1000 R_left (X_m - C)
    R = M[:3, :3] / 1000.0  # R_left
    C_mm = 1000.0 * np.asarray(rig.models[0].center, float)
    return R.T, C_mm


def rover_figures(rig, plane=None, ruts=()) -> dict | None:
    """The ground, the ruts and the camera in the rover frame (report.json's ``rover_frame``).

    Args:
        rig: the session's :class:`~lunarviz.calibration.rig.StereoRig`; None or one without
            camera models gives None (no rover frame known).
        plane: the fitted ground :class:`~lunarviz.ground.plane.Plane` (left-camera frame,
            normal toward the camera), or None (not metric, no fit).
        ruts: the :class:`~lunarviz.rutfinding.geometry.Rut` records (``centreline_mm`` in
            the left-camera frame).

    Returns:
        ``{"frame", "camera_centre_mm", "camera_height_frame_mm", "plane_rover",
        "camera_height_mm", "camera_height_ratio", "plane_tilt_deg", "ruts"}``: the frame's
        name (the models'), the left camera's centre in it (mm), ``-C_z`` (the camera's height
        in a z-down frame whose origin is on the ground), the plane ``normal . p + offset_mm
        = 0`` in it (unit normal toward the camera, mm), the camera's distance above the
        fitted plane, its ratio to ``-C_z``, the angle between the plane's normal and the
        frame's up (-z), and per rut ``{"id", "centreline_mm"}`` in the frame. Plane figures
        are None without a plane.
    """
    if rig is None or getattr(rig, "models", None) is None or getattr(rig, "R_left", None) is None:
        return None
    R, C = left_to_rover(rig)
    frame = rig.models[0].frame
    out: dict = {"frame": frame, "camera_centre_mm": [round(float(v), 2) for v in C],
                 "camera_height_frame_mm": round(-float(C[2]), 2), "plane_rover": None,
                 "camera_height_mm": None, "camera_height_ratio": None, "plane_tilt_deg": None}
    if plane is not None:
        n_left = _unit(np.asarray(plane.normal, float))
        d_left = float(plane.offset_mm) / float(np.linalg.norm(plane.normal))
        n = R @ n_left
        d = d_left - float(n @ C)
        height = float(n @ C + d)  # the camera's signed distance above the plane (= d_left)
        out["plane_rover"] = {
            "normal": [round(float(v), 6) for v in n], "offset_mm": round(d, 2),
            "equation": "normal . p + offset_mm = 0, p in mm in the rover frame (the camera "
                        "models' frame); normal toward the camera"}
        out["camera_height_mm"] = round(height, 2)
        if -C[2] > 0:
            out["camera_height_ratio"] = round(height / -float(C[2]), 5)
        out["plane_tilt_deg"] = round(math.degrees(math.acos(min(1.0, abs(float(n[2]))))), 3)
    out["ruts"] = [{"id": int(r.id),
                    "centreline_mm": np.round(np.asarray(r.centreline_mm, float).reshape(-1, 3)
                                              @ R.T + C, 2).tolist()}
                   for r in ruts]
    return out


def rover_up_in_left(rig) -> np.ndarray | None:
    """(3,) the rover frame's up (-z: z points down) in the left-camera frame, or None without
    models: the ground normal the rover's pose predicts (the verdict's tilt check)."""
    if rig is None or getattr(rig, "models", None) is None or getattr(rig, "R_left", None) is None:
        return None
    return np.asarray(rig.R_left, float) @ np.array([0.0, 0.0, -1.0])


def epipolar_line(rect) -> tuple[int, str] | None:
    """(logging level, one line) on the epipolar check of a rectification through the
    cameras' own models, or None for any other rectification: a pair still misaligned after
    the check (past the verdict's doubtful limits) or one the check could not measure is a
    warning, so that no misaligned pair is matched silently."""
    from .verdict import VerdictLimits

    if getattr(rect, "native", None) is None:
        return None
    chk = rect.epipolar
    if chk is None:
        n = rect.stats.get("epipolar_matches", 0)
        return logging.WARNING, (f"epipolar check: only {n} feature matches after "
                                 f"rectification (need 15): the pair's alignment is not known")
    lim = VerdictLimits()
    how = (f"right camera's pose refined from {chk.median_px:.2f} / {chk.p95_px:.2f} px"
           if chk.refined else "the models' pose kept")
    line = (f"epipolar check: vertical offset of {chk.n} feature matches median "
            f"{chk.after_median_px:.2f} px, p95 {chk.after_p95_px:.2f} px ({how})")
    bad = (chk.after_median_px > lim.epipolar_median_doubtful_px
           or chk.after_p95_px > lim.epipolar_p95_doubtful_px)
    return (logging.WARNING, line + ": still misaligned") if bad else (logging.INFO, line)


def report_fields(rect, rig, plane, ruts, uncalibrated: str | None,
                  calibration: Path | None) -> dict:
    """report.json's ``calibration`` (``source``: the file, "labels" of the products, or
    "none"; ``note``: why a pair of products runs uncalibrated), ``epipolar`` (the check's
    :meth:`~lunarviz.stereo.epipolar.EpipolarCheck.as_dict`, ``{"matches": n}`` when too few
    matches measured it, None without camera models) and ``rover_frame``
    (:func:`rover_figures`)."""
    if calibration is not None:
        source = f"file: {Path(calibration).name}"
    else:
        source = "labels" if rig is not None and rig.native else "none"
    epi = None
    if getattr(rect, "native", None) is not None:
        epi = (rect.epipolar.as_dict() if rect.epipolar is not None
               else {"matches": int(rect.stats.get("epipolar_matches", 0))})
    return {"calibration": {"source": source, "note": uncalibrated}, "epipolar": epi,
            "rover_frame": rover_figures(rig, plane, ruts)}


__all__ = ["epipolar_line", "left_to_rover", "report_fields", "rig_from_products",
           "rover_figures", "rover_up_in_left"]
