"""What the viewer shows: one :class:`ViewerData` record per opened cloud, and its builders.

Three sources end in the same record:

* a session folder: ``output/`` (reconstructed first when missing or stale, through
  :func:`lunarviz.reconstruct.reconstruct`, which skips when the outputs are fresh), read back
  from ``cloud.ply`` + ``ground.json``; the calibration gives the camera frustums;
* a point-cloud file (.ply/.pcd, e.g. a LiDAR scan of a rut): read with Open3D and measured
  with :func:`lunarviz.ground.measure.measure` (ground plane by RANSAC over all points, depth, state,
  hardness) exactly as the pipeline measures stereo points;
* a :class:`~lunarviz.ground.measure.Measurement` made in memory (tests, benchmarks).

A session also brings what its report.json judged (the verdict and its reasons, shown as a
banner) and, when ``output/ruts.json`` exists, the ruts found (a list to pick from, each with
its centreline); cloud.ply's optional ``rut_id`` property colours points by rut.

Frame and units: the left-camera frame (or the scanner's frame), millimetres.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputError, SessionError
from ..ground.measure import Measurement, measure
from ..ground.plane import Plane
from ..output import CLOUD, EXPORTS_DIR, GROUND, OUTPUT_DIR, REPORT, RUTS, read_output
from ..soil.model import SoilModel, load_model

log = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".ply", ".pcd")


@dataclass(frozen=True)
class CameraPose:
    """A camera to draw as a frustum.

    Attributes:
        name: label ("left", "right").
        R_world_cam: (3, 3) rotation camera -> data frame (OpenCV axes: z forward, y down).
        centre_mm: (3,) optical centre in the data frame, mm.
        fov_y_rad: vertical field of view.
        aspect: image width / height.
        image: (h, w, 3) uint8 RGB thumbnail of the camera's image, or None.
    """

    name: str
    R_world_cam: np.ndarray
    centre_mm: np.ndarray
    fov_y_rad: float
    aspect: float
    image: np.ndarray | None = None


@dataclass(frozen=True)
class RutRecord:
    """One rut of ``output/ruts.json``.

    Attributes:
        id: rut id (1, 2, ...; cloud.ply's ``rut_id``, 0 = no rut).
        kind: "track" or "depression".
        outline_uv: closed outline polygons, each (m, 2), in the original left image, px.
        centreline_mm: (k, 3) centreline polyline, left-camera frame, mm (one point for a
            depression).
        width_mm, length_mm, area_mm2: size (NaN when not given).
        depth_median_mm, depth_p95_mm, depth_max_mm: depth statistics of the measured points
            (NaN when not given).
        n_points: points of the rut.
        pair: id of the parallel track paired with it (None: not paired).
        state, state_probability: the rut's most probable soil state and its probability
            (ruts.json "state", :func:`lunarviz.soil.state_probability.rut_state`; "" / NaN
            when not given).
        k_eq, k_eq_n, k_eq_soil: the track's Bekker stiffness (kPa/m^n), the n it is given in
            and the best-matching simulant (:mod:`lunarviz.terramechanics.soils`; NaN / "" when
            the session has no [rover] wheel with a load).
        slip, slip_sigma, slip_reason: the track's wheel slip from its grouser imprints
            (:mod:`lunarviz.terramechanics.slip`; NaN and why when not given).
    """

    id: int
    kind: str
    outline_uv: tuple[np.ndarray, ...]
    centreline_mm: np.ndarray
    width_mm: float = float("nan")
    length_mm: float = float("nan")
    area_mm2: float = float("nan")
    depth_median_mm: float = float("nan")
    depth_p95_mm: float = float("nan")
    depth_max_mm: float = float("nan")
    n_points: int = 0
    pair: int | None = None
    state: str = ""
    state_probability: float = float("nan")
    k_eq: float = float("nan")
    k_eq_n: float = float("nan")
    k_eq_soil: str = ""
    slip: float = float("nan")
    slip_sigma: float = float("nan")
    slip_reason: str = ""


@dataclass(frozen=True)
class ViewerData:
    """Per-point record of n points, S states of ``model``.

    Attributes:
        points_mm: (n, 3) float64 points, mm.
        rgb: (n, 3) uint8 colour (grey when the source has none).
        uv: (n, 2) float64 pixel in the original left image (NaN for clouds).
        depth_mm: (n,) signed depth below the ground plane (positive in the rut).
        sigma_depth_mm: (n,) one-sigma depth uncertainty (NaN when unknown).
        state_code: (n,) int16 ``SoilResult.state_code`` (-1 invalid).
        condition: (n,) '<U1' judgment-condition letter ('' where invalid).
        hardness_kgcm2: (n,) mean hardness over the assigned states.
        hardness_lo_kgcm2, hardness_hi_kgcm2: (n,) lowest / highest of the two.
        state_hardness_kgcm2: (n, S) hardness per assigned state, NaN elsewhere.
        flags: (n,) uint16 ``soil.FLAG_NAMES`` bitmask.
        in_rut: (n,) bool, rut points.
        floor: (n,) bool, rut-floor points: the overlap rule's neighbour candidates, as in the
            pipeline (``lunarviz.ground.measure.floor_mask``; ``in_rut`` = 2 in cloud.ply).
        rim: (n,) bool or None, the rim class (``in_rut`` = 3 in cloud.ply): matched in the gap
            between the rut and its ground ring, neither rut nor plane-fit ground.
        xy_mm: (n, 2) in-plane coordinates (the 200 mm circle lives here).
        plane: the ground plane.
        model: the soil model the states refer to.
        cameras: cameras to draw.
        source: what was opened (for titles and messages).
        exports_dir: where exports are written (``session/output/exports``).
        radius_mm, n_neighbours: the overlap rule's circle and sample size.
        seed: seed of the viewer's random draws (the overlap rule's neighbours).
        verdict: report.json's ``{"verdict", "verdict_reasons", "checks"}`` (None: no
            report, or one written before verdicts).
        ruts: the ruts of ``output/ruts.json`` (empty without it).
        ground_model: ruts.json's ``ground_model`` ("plane", "quadratic"; None without it).
        set_aside: ruts.json's records that are not ruts, as written (:func:`set_aside_of`):
            the rocks, the unmeasured regions and the dropped candidates.
        rut_id: (n,) uint8 rut id per point, 0 = none (None: cloud.ply has no ``rut_id``).
        state_columns: cloud.ply's state-probability columns (``p_<state>``,
            ``state_most_probable``, ``state_probability``, ``hardness_d*``), or None (an
            older cloud, or a measured one: :func:`lunarviz.viewer.confidence.state_columns`
            computes them).
        context: ``output/surface.ply``'s columns (the whole surface around the cloud,
            :mod:`lunarviz.ground.context`; drawn by :mod:`lunarviz.viewer.context`), or None.
    """

    points_mm: np.ndarray
    rgb: np.ndarray
    uv: np.ndarray
    depth_mm: np.ndarray
    sigma_depth_mm: np.ndarray
    state_code: np.ndarray
    condition: np.ndarray
    hardness_kgcm2: np.ndarray
    hardness_lo_kgcm2: np.ndarray
    hardness_hi_kgcm2: np.ndarray
    state_hardness_kgcm2: np.ndarray
    flags: np.ndarray
    in_rut: np.ndarray
    floor: np.ndarray
    xy_mm: np.ndarray
    plane: Plane
    model: SoilModel
    cameras: tuple[CameraPose, ...]
    source: str
    exports_dir: Path
    radius_mm: float = 200.0
    n_neighbours: int = 10
    seed: int = 0
    verdict: dict | None = None
    ruts: tuple[RutRecord, ...] = ()
    ground_model: str | None = None
    set_aside: tuple[dict, ...] = field(default=(), compare=False, repr=False)
    rut_id: np.ndarray | None = None
    state_columns: dict | None = field(default=None, compare=False, repr=False)
    rim: np.ndarray | None = None
    context: dict | None = field(default=None, compare=False, repr=False)

    def __len__(self) -> int:
        return int(self.points_mm.shape[0])

    def rut(self, rut_id: int) -> RutRecord | None:
        """The rut with this id, or None."""
        return next((r for r in self.ruts if r.id == int(rut_id)), None)

    @property
    def slip_per_point(self) -> np.ndarray:
        """(n,) each point's wheel slip: its track's (ruts.json ``slip``); NaN off the ruts
        and on tracks whose imprints were not resolved."""
        out = np.full(len(self), np.nan)
        if self.rut_id is None:
            return out
        ids = np.asarray(self.rut_id).astype(np.int64)
        for r in self.ruts:
            if np.isfinite(r.slip):
                out[ids == r.id] = r.slip
        return out

    def states_of(self, i: int) -> list[str]:
        """State names of point ``i`` (looser first; two for conditions (i)/(j))."""
        c = int(self.state_code[i])
        if c < 0:
            return []
        return self.model.code_names[c].split("+")

    def plane_point(self, xy_mm) -> np.ndarray:
        """(m, 3) points on the ground plane at in-plane coordinates ``xy_mm`` (m, 2)."""
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        e1, e2 = self.plane.basis()
        n = self.plane.normal
        return -self.plane.offset_mm * n + xy[:, :1] * e1 + xy[:, 1:] * e2


def _state_hardness(model: SoilModel, code: np.ndarray, depth: np.ndarray, mean, lo, hi):
    """(n, S) hardness per state from the PLY's mean/lo/hi columns.

    cloud.ply stores the mean, lowest and highest hardness, not which of two states gave which.
    The two polynomials are evaluated at the point's depth and the stored lo/hi are handed out
    in that order (within an overlap band, 0.5-1.5 mm wide, the order does not change).
    """
    n, S = len(code), model.n_states
    out = np.full((n, S), np.nan)
    single = (code >= 0) & (code < S)
    out[np.flatnonzero(single), code[single]] = mean[single]
    for k, (i, j, _) in enumerate(model.overlaps):
        sel = np.flatnonzero(code == S + k)
        if not len(sel):
            continue
        yi = model.hardness_kgcm2(i, depth[sel])
        yj = model.hardness_kgcm2(j, depth[sel])
        i_low = yi <= yj
        out[sel, i] = np.where(i_low, lo[sel], hi[sel])
        out[sel, j] = np.where(i_low, hi[sel], lo[sel])
    return out


def from_measurement(
    meas: Measurement,
    rgb=None,
    uv=None,
    sigma_depth_mm=None,
    source: str = "<memory>",
    exports_dir: str | Path = "exports",
    cameras: tuple[CameraPose, ...] = (),
    radius_mm: float = 200.0,
    n_neighbours: int = 10,
    seed: int = 0,
) -> ViewerData:
    """A :class:`ViewerData` from a measurement (plus optional colour, pixels, sigma)."""
    n = len(meas.depth_mm)
    s = meas.soil
    rgb = np.full((n, 3), 170, np.uint8) if rgb is None else np.asarray(rgb, np.uint8)
    return ViewerData(
        points_mm=np.asarray(meas.points_mm, np.float64),
        rgb=rgb.reshape(n, 3),
        uv=np.full((n, 2), np.nan) if uv is None else np.asarray(uv, np.float64),
        depth_mm=np.asarray(meas.depth_mm, np.float64),
        sigma_depth_mm=np.full(n, np.nan) if sigma_depth_mm is None
        else np.asarray(sigma_depth_mm, np.float64),
        state_code=s.state_code.astype(np.int16),
        condition=np.asarray(s.condition, "<U1"),
        hardness_kgcm2=s.hardness_mean_kgcm2,
        hardness_lo_kgcm2=s.hardness_lo_kgcm2,
        hardness_hi_kgcm2=s.hardness_hi_kgcm2,
        state_hardness_kgcm2=np.asarray(s.hardness_kgcm2, np.float64),
        flags=s.flags.astype(np.uint16),
        in_rut=np.asarray(meas.rut_mask, bool),
        floor=np.asarray(meas.neighbour_mask, bool),
        xy_mm=np.asarray(meas.xy_mm, np.float64),
        plane=meas.plane,
        model=s.model,
        cameras=tuple(cameras),
        source=source,
        exports_dir=Path(exports_dir),
        radius_mm=radius_mm,
        n_neighbours=n_neighbours,
        seed=seed,
    )


def load_cloud_file(path: str | Path, units: str = "mm", model: SoilModel | None = None,
                    seed: int = 0) -> ViewerData:
    """Read a .ply/.pcd point cloud (Open3D) and measure it: ground, depth, state, hardness.

    Args:
        path: the cloud file.
        units: "mm" or "m" (a LiDAR scan in metres is scaled to mm).
        model: soil model (default: the paper's).
        seed: RANSAC and overlap-rule seed.

    Raises:
        InputError: unreadable or empty cloud, unknown suffix.
    """
    import open3d as o3d

    path = Path(path)
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise InputError(f"{path}: expected a session folder or a .ply/.pcd point cloud")
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.suffix.lower() == ".ply":
        from ..cloud_io import check_ply

        check_ply(path)
    pcd = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pcd.points, dtype=np.float64)
    if len(pts) == 0:
        raise InputError(f"{path}: empty point cloud (no points Open3D can read)")
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        raise InputError(f"{path}: {len(pts)} finite points: too few for a ground plane")
    if units not in ("mm", "m"):
        raise InputError(f"units {units!r}: expected mm or m")
    if units == "m":
        pts = pts * 1000.0
    rgb = None
    if pcd.has_colors() and len(pcd.colors) == len(pcd.points):
        col = np.asarray(pcd.colors)
        col = col[np.isfinite(np.asarray(pcd.points)).all(axis=1)]
        rgb = np.clip(np.round(col * 255), 0, 255).astype(np.uint8)
    # A scanner at the origin looks at the ground: orient the normal toward it.
    try:
        meas = measure(pts, model=model, rng=seed)
    except GeometryError as e:
        raise GeometryError(f"{path}: {e}") from None
    return from_measurement(meas, rgb=rgb, source=str(path),
                            exports_dir=path.parent / OUTPUT_DIR / EXPORTS_DIR, seed=seed)


def load_verdict(report_path: str | Path) -> dict | None:
    """The verdict of a report.json: ``{"verdict", "verdict_reasons", "checks"}``, or None when
    the file is missing, unreadable or has no verdict (a report from before verdicts)."""
    path = Path(report_path)
    out = read_output(path.parent, cloud=False)
    if REPORT in out.unreadable:
        log.warning("%s: unreadable, no verdict shown (%s)", path, out.unreadable[REPORT])
    return verdict_of(out.report)


def verdict_of(rep: dict | None) -> dict | None:
    """The verdict of a parsed report.json (:func:`load_verdict`), None without one."""
    status = rep.get("verdict") if isinstance(rep, dict) else None
    if status not in ("ok", "doubtful", "failed"):
        return None
    reasons = rep.get("verdict_reasons") or []
    checks = rep.get("checks") if isinstance(rep.get("checks"), dict) else {}
    return {"verdict": status, "verdict_reasons": [str(r) for r in reasons], "checks": checks}


def as_float(v) -> float:
    """``v`` as a float, NaN when it is none (None, text, a list)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _array(v, cols: int) -> np.ndarray:
    a = np.asarray(v if v is not None else [], dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, cols))
    return a.reshape(-1, cols)


def _polygons(v) -> tuple[np.ndarray, ...]:
    """Outline polygons from ``[[u, v], ...]`` (one) or ``[[[u, v], ...], ...]`` (several)."""
    if not v:
        return ()
    first = v[0]
    if isinstance(first, (list, tuple)) and first and isinstance(first[0], (list, tuple)):
        return tuple(_array(p, 2) for p in v)
    return (_array(v, 2),)


def load_ruts(path: str | Path) -> tuple[tuple[RutRecord, ...], str | None]:
    """The ruts of an ``output/ruts.json`` and its ground model; ((), None) without the file.

    Format: ``{"ruts": [{"id", "kind", "outline_uv": [[u, v], ...] (or a list of such
    polygons), "centreline_mm": [[x, y, z], ...], "width_mm", "length_mm", "area_mm2",
    "depth_mm": {"median", "p95", "max"} (or null), "n_points", "pair"}], "ground_model":
    "plane" | "quadratic"}``; other keys are ignored.

    Raises:
        SessionError: the file exists but is not that format (named, with what was wrong).
    """
    path = Path(path)
    out = read_output(path.parent, cloud=False)
    out.check(RUTS)
    return ruts_of(out.ruts, path)


def ruts_of(doc: dict | None, path: Path) -> tuple[tuple[RutRecord, ...], str | None]:
    """:func:`load_ruts` of a parsed ruts.json (``path`` names it in errors)."""
    if doc is None:
        return (), None
    if not isinstance(doc, dict) or not isinstance(doc.get("ruts", []), list):
        raise SessionError(f"{path}: expected {{\"ruts\": [...], \"ground_model\": ...}}")
    out = []
    for k, r in enumerate(doc.get("ruts", [])):
        try:
            depth = r.get("depth_mm") or {}
            out.append(RutRecord(
                id=int(r["id"]), kind=str(r.get("kind", "track")),
                outline_uv=_polygons(r.get("outline_uv")),
                centreline_mm=_array(r.get("centreline_mm"), 3),
                width_mm=as_float(r.get("width_mm")), length_mm=as_float(r.get("length_mm")),
                area_mm2=as_float(r.get("area_mm2")),
                depth_median_mm=as_float(depth.get("median")),
                depth_p95_mm=as_float(depth.get("p95")), depth_max_mm=as_float(depth.get("max")),
                n_points=int(r.get("n_points") or 0),
                pair=int(r["pair"]) if r.get("pair") is not None else None,
                **_rut_state(r.get("state")), **_rut_k_eq(r), slip=as_float(r.get("slip")),
                slip_sigma=as_float(r.get("slip_sigma")),
                slip_reason=str(r.get("slip_reason") or "")))
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            raise SessionError(f"{path}: ruts[{k}] is malformed ({type(e).__name__}: {e})") \
                from None
    gm = doc.get("ground_model")
    return tuple(out), (str(gm) if gm is not None else None)


SET_ASIDE_KEYS = ("rocks", "unmeasured", "dropped")


def set_aside_of(doc: dict | None) -> tuple[dict, ...]:
    """ruts.json's records that are not ruts (``rocks``, ``unmeasured``, ``dropped``, in that
    order; each a dict with its ``kind``), skipping what is not a dict; () without them."""
    if not isinstance(doc, dict):
        return ()
    return tuple(r for k in SET_ASIDE_KEYS if isinstance(doc.get(k), list)
                 for r in doc[k] if isinstance(r, dict))


def _rut_state(st) -> dict:
    """RutRecord's state fields from ruts.json's "state" (absent in older files)."""
    if not isinstance(st, dict) or not st.get("most_probable"):
        return {}
    return {"state": str(st["most_probable"]), "state_probability": as_float(st.get("probability"))}


def _rut_k_eq(r: dict) -> dict:
    """RutRecord's Bekker fields from a ruts.json rut (absent without a [rover] wheel)."""
    if r.get("k_eq") is None:
        return {}
    first = (r.get("simulants") or [{}])[0]  # the most alike, also when n is given
    best = str(first.get("soil") or r.get("k_eq_n_from") or "")
    if best and first.get("verified") is False:  # the catalogue's set is a stand-in
        best += ", a stand-in Bekker set"
    return {"k_eq": as_float(r["k_eq"]), "k_eq_n": as_float(r.get("k_eq_n")), "k_eq_soil": best}


def _thumbnail(path: Path | None, width: int = 320) -> np.ndarray | None:
    """RGB thumbnail of an image file (None when unreadable: the frustum is drawn bare)."""
    import cv2

    if path is None:
        return None
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        return None
    h, w = img.shape[:2]
    img = cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img[:, :, ::-1])


def _cameras_from_rig(calibration: Path | None, images=(None, None)) -> tuple[CameraPose, ...]:
    if calibration is None:
        return ()
    from ..calibration.importer import load_calibration
    from ..calibration.rig import load_rig
    from ..errors import CalibrationError
    from ..session import Session

    try:  # lunarviz's own file
        rig = load_rig(calibration)
    except CalibrationError:  # every other one-file format, sized by the left image's header
        left = Session(Path(calibration).parent, images[0], images[1], calibration)
        rig = load_calibration(calibration, left.left_size() if images[0] is not None else None)
    w, h = rig.image_size
    cams = []
    for (name, K, R, C), img in zip((
        ("left", rig.K1, np.eye(3), np.zeros(3)),
        # X_right = R X_left + T: the right camera's centre is -R^T T, its axes R^T.
        ("right", rig.K2, rig.R.T, -rig.R.T @ np.asarray(rig.T, float).ravel()),
    ), images):
        fov = 2.0 * np.arctan2(h / 2.0, float(K[1, 1]))
        cams.append(CameraPose(name, np.asarray(R, float), np.asarray(C, float), float(fov), w / h,
                               _thumbnail(img)))
    return tuple(cams)


def load_session_output(session, model: SoilModel | None = None) -> ViewerData:
    """Read ``session/output/`` (cloud.ply, ground.json; report.json's verdict and ruts.json
    when present) into a :class:`ViewerData`.

    Raises:
        SessionError: output missing, projective (no mm), or state codes that do not match
            the soil model.
    """
    out = read_output(session, need=(CLOUD, GROUND), surface=True)
    ply_path, ground_path = out.path(CLOUD), out.path(GROUND)
    if out.plane is None:
        raise SessionError(f"{ground_path}: projective reconstruction (no ground plane in mm): "
                           "the viewer needs a calibrated or baseline-scaled session")
    ply = out.cloud
    missing = [k for k in ("x", "y", "z", "depth_mm", "state", "flags") if k not in ply]
    if missing:
        raise SessionError(f"{ply_path}: lacks the properties {', '.join(missing)}")
    pts = out.points_mm
    n = len(pts)
    if n == 0:
        raise SessionError(f"{ply_path}: empty point cloud")
    model = model or load_model()
    names = out.state_names
    expect = dict(enumerate(model.code_names))
    if names and any(names.get(k) != v for k, v in expect.items()):
        raise SessionError(f"{ply_path}: its state codes ({names}) do not match the soil "
                           f"model {model.name!r}")
    plane = dataclasses.replace(out.plane, inliers=np.zeros(n, bool))
    col = out.column

    depth = col("depth_mm")
    code = col("state", np.int16, -1)
    mean, lo, hi = col("hardness_kgcm2"), col("hardness_lo_kgcm2"), col("hardness_hi_kgcm2")
    cond_codes = col("condition", np.uint8, 0)
    condition = np.where(cond_codes > 0, cond_codes.view("S1").astype("<U1"), "").astype("<U1")
    rgb = (np.column_stack([ply["red"], ply["green"], ply["blue"]]).astype(np.uint8)
           if "red" in ply else np.full((n, 3), 170, np.uint8))
    cfg = {}
    try:
        from ..reconstruct import output_config

        c = output_config(session)  # the settings the outputs were made with
        cfg = {"radius_mm": c.radius_mm, "n_neighbours": c.n_neighbours, "seed": c.seed}
    except Exception as e:  # the session's own parameters are a nicety, not a requirement
        log.info("session parameters not read: %s", e)
    if REPORT in out.unreadable:
        log.warning("%s: unreadable, no verdict shown (%s)", out.path(REPORT),
                    out.unreadable[REPORT])
    out.check(RUTS)
    ruts, ground_model = ruts_of(out.ruts, out.path(RUTS))
    return ViewerData(
        points_mm=pts, rgb=rgb,
        uv=np.column_stack([col("u"), col("v")]),
        depth_mm=depth, sigma_depth_mm=col("sigma_depth_mm"),
        state_code=code, condition=condition,
        hardness_kgcm2=mean, hardness_lo_kgcm2=lo, hardness_hi_kgcm2=hi,
        state_hardness_kgcm2=_state_hardness(model, code, depth, mean, lo, hi),
        flags=col("flags", np.uint16, 0),
        in_rut=np.isin(col("in_rut", np.uint8, 0), (1, 2)),
        floor=col("in_rut", np.uint8, 0) == 2,
        rim=col("in_rut", np.uint8, 0) == 3,  # matched in the gap: neither rut nor ground
        xy_mm=plane.to_plane_xy(pts), plane=plane, model=model,
        cameras=_cameras_from_rig(session.calibration, (session.left, session.right)),
        source=str(session.root), exports_dir=session.exports,
        verdict=verdict_of(out.report), ruts=ruts, ground_model=ground_model,
        set_aside=set_aside_of(out.ruts),
        rut_id=ply["rut_id"].astype(np.uint8) if "rut_id" in ply else None,
        state_columns=_state_columns(ply, model), context=out.surface or None, **cfg,
    )


def _state_columns(ply: dict, model: SoilModel) -> dict | None:
    """cloud.ply's state-probability columns for ``model``, or None (an older cloud)."""
    from ..soil.state_probability import column_name

    names = [column_name(s) for s in model.state_names]
    keys = names + ["state_most_probable", "state_probability", "hardness_dlo_kgcm2",
                    "hardness_dhi_kgcm2"]
    if not all(k in ply for k in keys):
        return None
    return {k: ply[k] for k in keys}


def open_session_data(path: str | Path, reconstruct_if_stale: bool = True) -> ViewerData:
    """Open a session folder for viewing, reconstructing first when output/ is missing or
    stale (progress bars on stderr), with the settings the outputs were made with
    (:func:`lunarviz.reconstruct.output_config`: a ``--method sparse`` result stays sparse)."""
    from ..session import open_session

    session = open_session(path)
    model = None
    if reconstruct_if_stale:
        from ..reconstruct import output_config, reconstruct

        cfg = output_config(session)
        reconstruct(session, cfg, write=True)  # skips (reads back) when fresh
        model = load_model(cfg.soil_model)
    return load_session_output(session, model=model)


def open_any(path: str | Path | None, units: str = "mm") -> ViewerData:
    """``lunarviz serve`` input: None (the bundled demo), a session folder or a cloud file."""
    if path is None:
        from ..scenes.demo import bundled_demo_path

        demo = bundled_demo_path()
        if not demo.is_dir():
            raise SessionError(f"{demo}: the bundled demo session is missing "
                               "(make one with 'lunarviz demo OUT_DIR' and serve OUT_DIR)")
        return open_session_data(demo)
    path = Path(path)
    if path.is_dir():
        return open_session_data(path)
    if path.suffix.lower() in CLOUD_SUFFIXES:
        return load_cloud_file(path, units=units)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    raise InputError(f"{path}: expected a session folder or a .ply/.pcd point cloud")
