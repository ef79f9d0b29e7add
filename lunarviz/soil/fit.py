"""Fit a soil model from cone-penetrometer readings, the way the paper got eqs. 4-8.

Readings are a CSV with columns ``state, depth_mm, hardness_kgcm2`` (other columns are
ignored). Per state, one least-squares polynomial y(h) is fitted to the readings plus the
surface point (0 mm, 0 kg/cm^2) the paper adds ("we consider the rutting surface depth to be
0 mm, and the hardness value of the rutting surface is 0"). The degree is given, or chosen by
leave-one-out cross-validation among 2-4: the smallest degree whose LOO RMSE is within 5 % of
the best (so noise-free cubic data gives a cubic, not a quartic that fits equally well).

The depth-to-state table (judgment conditions) is not in the readings: it is taken from a base
model (the paper's by default) and only the polynomials are replaced. States without readings
keep the base's polynomial and the depths it was calibrated over; each fitted state is
calibrated from the surface (0 mm) to its own deepest reading, so a
model fitted from one state's readings does not claim the others' fits are backed to that
depth (``calibrated_depth_mm`` per state, :attr:`lunarviz.soil.model.SoilModel.state_calibrated_mm`).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import ReadingsError
from .model import SoilModel, load_model, model_from_dict

REQUIRED_COLUMNS = ("state", "depth_mm", "hardness_kgcm2")
DEGREES = (2, 3, 4)


@dataclass(frozen=True)
class StateFit:
    """One state's fit.

    Attributes:
        state: state name.
        degree: polynomial degree.
        coefficients: (degree + 1,) ascending powers.
        depth_mm, hardness_kgcm2: (m,) the points fitted (surface point included).
        residuals_kgcm2: (m,) observed - fitted.
        r2: coefficient of determination.
        rmse_kgcm2: RMS residual.
        loo_rmse_kgcm2: {degree: leave-one-out RMSE} for the degrees tried.
    """

    state: str
    degree: int
    coefficients: np.ndarray
    depth_mm: np.ndarray
    hardness_kgcm2: np.ndarray
    residuals_kgcm2: np.ndarray
    r2: float
    rmse_kgcm2: float
    loo_rmse_kgcm2: dict


def read_readings(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read a readings CSV into {state: (depth_mm, hardness_kgcm2)}."""
    path = Path(path)
    if not path.is_file():
        raise ReadingsError(f"{path}: readings file not found")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ReadingsError(f"{path}: not a UTF-8 text file (bad encoding)") from None
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        hint = ""
        if len(header) == 1 and any(sep in header[0] for sep in ";\t|"):
            sep = next(sep for sep in ";\t|" if sep in header[0])
            hint = f"; the header is separated by {sep!r}, expected commas"
        raise ReadingsError(
            f"{path}: missing column(s) {', '.join(missing)} (need {', '.join(REQUIRED_COLUMNS)}"
            f"{hint})"
        )
    reader.fieldnames = header
    out: dict[str, tuple[list, list]] = {}
    for line, row in enumerate(reader, start=2):
        state = (row.get("state") or "").strip()
        try:
            h = float(row["depth_mm"])
            y = float(row["hardness_kgcm2"])
        except (TypeError, ValueError):
            raise ReadingsError(f"{path}:{line}: depth_mm/hardness_kgcm2 is not a number") from None
        if not state:
            raise ReadingsError(f"{path}:{line}: empty state")
        if not (math.isfinite(h) and math.isfinite(y)) or h < 0:
            raise ReadingsError(f"{path}:{line}: depth must be finite and >= 0, hardness finite")
        out.setdefault(state, ([], []))
        out[state][0].append(h)
        out[state][1].append(y)
    if not out:
        raise ReadingsError(f"{path}: no readings")
    return {s: (np.asarray(h), np.asarray(y)) for s, (h, y) in out.items()}


def _loo_rmse(h: np.ndarray, y: np.ndarray, degree: int) -> float:
    """Leave-one-out RMSE of a least-squares polynomial (hat-matrix shortcut, exact for LSQ)."""
    V = np.vander(h, degree + 1, increasing=True)
    H = V @ np.linalg.pinv(V)
    resid = y - H @ y
    lev = np.clip(1 - np.diag(H), 1e-12, None)
    return float(np.sqrt(np.mean((resid / lev) ** 2)))


def fit_state(
    state: str,
    depth_mm,
    hardness_kgcm2,
    degree: int | None = None,
    surface_point: bool = True,
) -> StateFit:
    """Fit one state's polynomial; ``degree=None`` chooses it by leave-one-out CV (2-4)."""
    h = np.asarray(depth_mm, dtype=np.float64)
    y = np.asarray(hardness_kgcm2, dtype=np.float64)
    if surface_point and not np.any(h == 0):
        h, y = np.concatenate([[0.0], h]), np.concatenate([[0.0], y])
    loo: dict[int, float] = {}
    if degree is None:
        for dg in DEGREES:
            if len(h) >= dg + 2:  # LOO needs one spare point
                loo[dg] = _loo_rmse(h, y, dg)
        if not loo:
            raise ReadingsError(
                f"state {state!r}: {len(h)} points (surface included) are too few to choose a "
                "degree; give --degree"
            )
        best = min(loo.values())
        degree = min(dg for dg, e in loo.items() if e <= best * 1.05 + 1e-12)
    if len(np.unique(h)) < degree + 1:
        raise ReadingsError(
            f"state {state!r}: {len(np.unique(h))} distinct depths cannot fix a degree-{degree} "
            "polynomial"
        )
    coef = np.polynomial.polynomial.polyfit(h, y, degree)
    fitted = np.polynomial.polynomial.polyval(h, coef)
    resid = y - fitted
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else 1.0
    return StateFit(
        state=state,
        degree=int(degree),
        coefficients=coef,
        depth_mm=h,
        hardness_kgcm2=y,
        residuals_kgcm2=resid,
        r2=r2,
        rmse_kgcm2=float(np.sqrt(np.mean(resid**2))),
        loo_rmse_kgcm2=loo,
    )


def fit_model(
    readings: dict[str, tuple[np.ndarray, np.ndarray]],
    base: SoilModel | None = None,
    degree: int | None = None,
    surface_point: bool = True,
    name: str = "fitted",
    source: str = "<readings>",
) -> tuple[SoilModel, list[StateFit]]:
    """Fit every state of ``base`` that has readings; states without readings keep their
    polynomial and calibrated depths (:func:`kept_states` names them). Each fitted state's
    calibrated depths run from 0 mm to its own deepest reading."""
    base = base or load_model()
    unknown = [s for s in readings if s not in base.state_names]
    if unknown:
        raise ReadingsError(
            f"{source}: unknown state(s) {', '.join(unknown)} "
            f"(the base model has: {', '.join(base.state_names)})"
        )
    try:
        fits = [
            fit_state(s, *readings[s], degree=degree, surface_point=surface_point)
            for s in base.state_names
            if s in readings
        ]
    except ReadingsError as e:
        raise ReadingsError(f"{source}: {e}") from None
    by_state = {f.state: f for f in fits}
    data = model_to_dict(base)
    data["name"] = name
    kept = kept_states(base, readings)
    data["description"] = (f"fitted by lunarviz fit-soil from {source}"
                           + (f"; kept from {base.name}: {', '.join(kept)}" if kept else ""))
    cal = base.calibration_table()
    for k, st in enumerate(data["states"]):
        f = by_state.get(st["name"])
        if f is not None:
            st["coefficients"] = [float(c) for c in f.coefficients]
            st["calibrated_depth_mm"] = [0.0, float(f.depth_mm.max())]  # from the surface
        else:
            st["calibrated_depth_mm"] = [float(v) for v in cal[k]]
    every = [st["calibrated_depth_mm"] for st in data["states"]]
    data["calibrated_depth_mm"] = [min(c[0] for c in every), max(c[1] for c in every)]
    if all(c == every[0] for c in every):  # one range for all: no per-state key needed
        data["calibrated_depth_mm"] = every[0]
        for st in data["states"]:
            del st["calibrated_depth_mm"]
    return model_from_dict(data, source=source), fits


def kept_states(base: SoilModel, readings) -> list[str]:
    """The states of ``base`` without readings: :func:`fit_model` keeps their fits."""
    return [s for s in base.state_names if s not in readings]


def model_to_dict(model: SoilModel) -> dict:
    """The TOML structure of a model (inverse of :func:`lunarviz.soil.model_from_dict`)."""
    states = []
    for i, name in enumerate(model.state_names):
        st = {
            "name": name,
            "label": model.labels[i],
            "depth_range_mm": [float(v) for v in model.depth_ranges_mm[i]],
            "letter": model.letters[i],
            "coefficients": [float(c) for c in model.coefficients[i]],
        }
        if model.state_calibrated_mm is not None:
            st["calibrated_depth_mm"] = [float(v) for v in model.state_calibrated_mm[i]]
        if model.overlap_letters[i] != model.letters[i]:
            st["overlap_letter"] = model.overlap_letters[i]
        states.append(st)
    return {
        "name": model.name,
        "description": model.description,
        "calibrated_depth_mm": [float(v) for v in model.calibrated_depth_mm],
        "states": states,
        "overlaps": [
            {"states": [model.state_names[i], model.state_names[j]], "letter": letter}
            for i, j, letter in model.overlaps
        ],
    }


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v))
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def model_to_toml(model: SoilModel, fits: list[StateFit] | None = None) -> str:
    """Serialise a model as TOML (tomllib reads it back to the same model)."""
    d = model_to_dict(model)
    lines = ["# lunarviz soil model; coefficients in ascending powers of depth (mm), kg/cm^2"]
    for key in ("name", "description", "calibrated_depth_mm"):
        lines.append(f"{key} = {_toml_value(d[key])}")
    fit_by = {f.state: f for f in fits or []}
    for st in d["states"]:
        lines.append("")
        lines.append("[[states]]")
        if st["name"] in fit_by:
            f = fit_by[st["name"]]
            lines.append(
                f"# fit: degree {f.degree}, R^2 {f.r2:.6f}, RMSE {f.rmse_kgcm2:.3g} kg/cm^2, "
                f"{len(f.depth_mm)} points"
            )
        for key, value in st.items():
            lines.append(f"{key} = {_toml_value(value)}")
    for ov in d["overlaps"]:
        lines.append("")
        lines.append("[[overlaps]]")
        for key, value in ov.items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def save_model(model: SoilModel, path: str | Path, fits: list[StateFit] | None = None) -> Path:
    """Write a model as TOML, atomically."""
    return atomic.write_text(path, model_to_toml(model, fits))
