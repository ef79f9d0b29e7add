"""CPU ray casting of the synthetic ground (Open3D ``RaycastingScene``) and of chessboards.

Camera model: OpenCV pinhole + distortion (k1, k2, p1, p2, k3); pixel (u, v) = (column, row)
with integer values at pixel centres, as ``cv2.projectPoints`` returns them. The ray of a
(distorted) pixel position is found with ``cv2.undistortPoints`` iterated to convergence, so a
ray hit projects back onto its pixel with ``cv2.projectPoints`` to ~1e-6 px.

Shading: each pixel averages ``ss x ss`` stratified sub-pixel rays (a box filter over the
pixel). Per sub-ray: the first hit on the height-field mesh, a shadow ray toward the sun
(``test_occlusions``), a smooth normal from the interpolated height gradient, the albedo from
the mip pyramid at the level of the ray's footprint, and Lambert's law with a small ambient
term. A ray that hits nothing sees the sky (:meth:`~lunarviz.scenes.scene.Scene.sky_radiance`:
black, or a smooth bright sky). Sensor: Gaussian read noise plus shot noise, 8-bit
quantisation.

Ground truth is at pixel centres: :meth:`Renderer.cast_pixels` casts the single ray through
the centre of each pixel; its hit is the pixel's 3D point and depth.
"""

from __future__ import annotations

import functools
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from ..progress import bar
from .scene import Scene
from .terrain import depression_weight

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)


@functools.lru_cache(maxsize=8)
def _undistort_table(K_bytes: bytes, D_bytes: bytes, size: tuple[int, int]) -> np.ndarray:
    """(h + 2, w + 2, 2) float32: exact undistorted minus pinhole normalised coordinates at
    pixel positions -1..w, -1..h (entry [v + 1, u + 1])."""
    K = np.frombuffer(K_bytes).reshape(3, 3)
    D = np.frombuffer(D_bytes)
    w, h = size
    V, U = np.meshgrid(np.arange(-1, h + 1, dtype=np.float64),
                       np.arange(-1, w + 1, dtype=np.float64), indexing="ij")
    pts = np.stack([U.ravel(), V.ravel()], 1).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pts, K, D, criteria=UNDISTORT_CRITERIA).reshape(h + 2, w + 2, 2)
    y = (V - K[1, 2]) / K[1, 1]
    x = (U - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return (xy - np.stack([x, y], axis=-1)).astype(np.float32)


@dataclass(frozen=True)
class Camera:
    """One camera looking at the ground.

    Attributes:
        K: (3, 3) camera matrix, pixels.
        D: (5,) OpenCV distortion (k1, k2, p1, p2, k3).
        R_cam_ground: (3, 3) rotation G -> camera frame: ``X_cam = R (X_g - C)``.
        C_ground: (3,) camera centre in G, mm.
        size: (width, height) in pixels.
    """

    K: np.ndarray
    D: np.ndarray
    R_cam_ground: np.ndarray
    C_ground: np.ndarray
    size: tuple[int, int]

    def normalized(self, u, v, exact: bool = True) -> np.ndarray:
        """(n, 2) undistorted normalised coordinates of pixel positions (u, v).

        ``exact``: ``cv2.undistortPoints`` iterated to convergence for every point; otherwise
        (shading sub-rays) a bilinear lookup in a per-pixel table of the exact values
        (error ~1e-5 px, much faster).
        """
        u = np.ravel(u).astype(np.float64)
        v = np.ravel(v).astype(np.float64)
        K = self.K
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        xy = np.stack([x, y], axis=1)
        if not np.any(self.D != 0):
            return xy
        if exact:
            pts = np.stack([u, v], axis=1).reshape(-1, 1, 2)
            return cv2.undistortPoints(pts, K, self.D, criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
        from .scene import _remap

        lut = _undistort_table(K.tobytes(), self.D.tobytes(), tuple(self.size))
        return xy + _remap(lut, u + 1.0, v + 1.0, cv2.BORDER_REPLICATE).astype(np.float64)

    def ray_directions(self, u, v, exact: bool = True) -> np.ndarray:
        """(n, 3) float64 unit ray directions in G for pixel positions (u, v) (n,)."""
        xy = self.normalized(u, v, exact)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ self.R_cam_ground  # (R^T d^T)^T

    def to_camera(self, P_ground) -> np.ndarray:
        """(n, 3) G points -> camera frame."""
        return (np.asarray(P_ground, np.float64) - self.C_ground) @ self.R_cam_ground.T

    def project(self, P_ground) -> np.ndarray:
        """(n, 2) pixel positions of G points, by ``cv2.projectPoints``."""
        rvec, _ = cv2.Rodrigues(self.R_cam_ground)
        tvec = -self.R_cam_ground @ self.C_ground
        uv, _ = cv2.projectPoints(np.asarray(P_ground, np.float64).reshape(-1, 1, 3), rvec,
                                  tvec, self.K, self.D)
        return uv.reshape(-1, 2)


@dataclass(frozen=True)
class Hits:
    """First hits of rays. n rays.

    Attributes:
        points_ground: (n, 3) float64 hit points in G, mm (NaN where no hit).
        t_mm: (n,) distance along the unit ray (inf where no hit).
        valid: (n,) bool.
    """

    points_ground: np.ndarray
    t_mm: np.ndarray
    valid: np.ndarray


class Renderer:
    """Ray casts a :class:`~lunarviz.scenes.scene.Scene` (the mesh is built once)."""

    def __init__(self, scene: Scene, nthreads: int = 0):
        import open3d as o3d

        self._o3d = o3d
        self.scene = scene
        self.nthreads = nthreads
        V, F = scene.mesh()
        self._rc = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
        self._rc.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
        # Build the BVH now (Open3D commits lazily on the first query), before threads query.
        self._cast(np.array([0.0, 0.0, 1e6]), np.array([[0.0, 0.0, -1.0]]))

    def _cast(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        out = self._rc.cast_rays(self._o3d.core.Tensor(rays), nthreads=self.nthreads)
        return out["t_hit"].numpy()

    def cast(self, camera: Camera, u, v) -> Hits:
        """First hits of the rays through pixel positions (u, v) (any shape, flattened)."""
        d = camera.ray_directions(u, v)
        t = self._cast(camera.C_ground, d).astype(np.float64)
        valid = np.isfinite(t)
        P = camera.C_ground + np.where(valid, t, np.nan)[:, None] * d
        return Hits(points_ground=P, t_mm=t, valid=valid)

    def cast_pixels(self, camera: Camera, rows: slice | None = None) -> Hits:
        """Hits of the rays through every pixel centre (row-major, ``rows`` of the image)."""
        w, h = camera.size
        r = np.arange(h)[rows] if rows is not None else np.arange(h)
        V, U = np.meshgrid(r.astype(np.float64), np.arange(w, dtype=np.float64), indexing="ij")
        return self.cast(camera, U, V)

    def sunlit(self, P_ground: np.ndarray) -> np.ndarray:
        """(n,) bool: the G points (on the surface) receive direct sunlight: the shading
        normal faces the sun and a ray toward it from just above the point hits nothing (as
        :meth:`shade` decides it)."""
        P = np.asarray(P_ground, np.float64).reshape(-1, 3)
        ok = np.isfinite(P).all(axis=1)
        out = np.zeros(len(P), bool)
        idx = np.flatnonzero(ok)
        if not len(idx):
            return out
        sc = self.scene
        n = sc.normals_at(P[idx, 0], P[idx, 1]).astype(np.float64)
        sun = sc.sun_ground
        facing = n @ sun > 0
        idx, n = idx[facing], n[facing]
        rays = np.empty((len(idx), 6), np.float32)
        rays[:, :3] = P[idx] + 0.02 * n
        rays[:, 3:] = sun
        occ = self._rc.test_occlusions(self._o3d.core.Tensor(rays), tnear=0.01,
                                       nthreads=self.nthreads).numpy()
        out[idx] = ~occ
        return out

    def shade(self, camera: Camera, u, v, ss_footprint: float = 1.0,
              nthreads: int | None = None) -> np.ndarray:
        """(n,) float32 linear radiance (1 = albedo-1 surface facing the sun) of the rays
        through pixel positions (u, v).

        ``ss_footprint`` is the sub-ray spacing in pixels (1/ss), for the mip level. Float32
        throughout (hit points to ~0.5 um): this is shading, the truth goes through
        :meth:`cast`.
        """
        sc = self.scene
        cfg = sc.config
        o3c = self._o3d.core
        nthreads = self.nthreads if nthreads is None else nthreads
        xy = camera.normalized(u, v, exact=False).astype(np.float32)
        n_rays = len(xy)
        Rgc = camera.R_cam_ground.T.astype(np.float32)  # camera -> G
        C = camera.C_ground.astype(np.float32)
        x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
        # Direction columns (not unit: Open3D's t_hit is in units of |d|).
        d = [x * Rgc[k, 0] + y * Rgc[k, 1] + Rgc[k, 2] for k in range(3)]
        rays = np.empty((n_rays, 6), np.float32)
        for k in range(3):
            rays[:, k] = C[k]
            rays[:, 3 + k] = d[k]
        t = self._rc.cast_rays(o3c.Tensor(rays), nthreads=nthreads)["t_hit"].numpy()
        valid = np.isfinite(t)
        t = np.where(valid, t, np.float32(0.0))
        P = [C[k] + t * d[k] for k in range(3)]
        n = sc.normals_at(P[0], P[1])
        sun = sc.sun_ground.astype(np.float32)
        cos_i = n[:, 0] * sun[0] + n[:, 1] * sun[1] + n[:, 2] * sun[2]
        lit = np.flatnonzero((cos_i > 0) & valid)
        # Shadow rays from just above the surface toward the sun (only where it faces the sun).
        srays = np.empty((len(lit), 6), np.float32)
        for k in range(3):
            srays[:, k] = P[k][lit] + np.float32(0.02) * n[lit, k]
            srays[:, 3 + k] = sun[k]
        occ = self._rc.test_occlusions(o3c.Tensor(srays), tnear=0.01,
                                       nthreads=nthreads).numpy()
        direct = np.zeros(n_rays, np.float32)
        direct[lit] = np.where(occ, np.float32(0.0), cos_i[lit])
        # Mip level from the sub-ray footprint on the ground: range / f per pixel, stretched by
        # the obliquity of the ray to the ground.
        f = 0.5 * (camera.K[0, 0] + camera.K[1, 1])
        dn = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        cos_v = np.maximum(np.abs(d[2]) / dn, np.float32(0.05))
        fp_mm = (t * dn) * np.float32(ss_footprint / f) / np.sqrt(cos_v)
        lev = np.log2(np.maximum(fp_mm / np.float32(cfg.texel_mm), np.float32(1e-6)))
        alb = sc.albedo_at(P[0], P[1], lev)
        ambient = np.float32(cfg.ambient)
        if cfg.depression != "none" and cfg.depression_ambient != 1.0:
            # A deep depression's floor sees less of the sky and the surrounding terrain.
            w = depression_weight(cfg, P[0], P[1])
            ambient = (cfg.ambient * (1.0 - (1.0 - cfg.depression_ambient) * w)).astype(
                np.float32)
        L = alb * (ambient + direct)
        out = np.where(valid, L, np.float32(0.0))
        if cfg.sky != "black" and not valid.all():
            miss = np.flatnonzero(~valid)
            out[miss] = sc.sky_radiance(np.stack([d[k][miss] for k in range(3)], axis=1))
        return out

    def render(
        self,
        camera: Camera,
        ss: int = 2,
        chunk_rays: int = 1_000_000,
        desc: str = "render",
        pbar=None,
        workers: int | None = None,
    ) -> np.ndarray:
        """(h, w) float32 linear radiance image, ``ss x ss`` rays per pixel (box filter).

        Row blocks are shaded by ``workers`` threads (default: one per core; numpy, OpenCV and
        Embree release the GIL), each block independent, so the result does not depend on
        the number of workers.
        """
        w, h = camera.size
        offs = (np.arange(ss) + 0.5) / ss - 0.5
        rows_per = max(1, chunk_rays // (w * ss * ss))
        img = np.empty((h, w), np.float32)
        workers = workers or os.cpu_count() or 1
        nthreads = self.nthreads if workers == 1 else 1

        def block(r0: int) -> int:
            r1 = min(h, r0 + rows_per)
            vv = (np.arange(r0, r1, dtype=np.float64)[:, None] + offs[None, :]).ravel()
            uu = (np.arange(w, dtype=np.float64)[:, None] + offs[None, :]).ravel()
            V, U = np.meshgrid(vv, uu, indexing="ij")  # (rows*ss, w*ss)
            L = self.shade(camera, U, V, ss_footprint=1.0 / ss, nthreads=nthreads)
            img[r0:r1] = L.reshape(r1 - r0, ss, w, ss).mean(axis=(1, 3))
            return r1 - r0

        own = pbar is None
        pb = bar(h, desc, unit="row") if own else pbar
        try:
            with ThreadPoolExecutor(max_workers=workers) as ex:
                for done in ex.map(block, range(0, h, rows_per)):
                    pb.update(done)
        finally:
            if own:
                pb.close()
        return img


def expose(
    radiance: np.ndarray,
    rng: np.random.Generator,
    gain: float,
    read_noise_dn: float = 1.0,
    electrons_per_dn: float = 40.0,
) -> np.ndarray:
    """Radiance -> 8-bit image: ``gain`` DN per radiance unit, shot noise (``electrons_per_dn``
    electrons per DN, Poisson approximated as Gaussian) and Gaussian read noise."""
    dn = radiance.astype(np.float64) * gain
    sigma = np.sqrt(read_noise_dn**2 + np.maximum(dn, 0.0) / electrons_per_dn)
    dn = dn + sigma * rng.standard_normal(dn.shape)
    return np.clip(np.rint(dn), 0, 255).astype(np.uint8)


def render_chessboard(
    camera: Camera,
    R_cam_board: np.ndarray,
    t_cam_board: np.ndarray,
    squares: tuple[int, int],
    square_mm: float,
    ss: int = 4,
    border_squares: float = 1.0,
    background: float = 0.35,
    chunk_rays: int = 2_000_000,
) -> np.ndarray:
    """(h, w) float32 radiance of a chessboard (``squares`` = (cols, rows) of squares of
    ``square_mm``) with a white border, posed ``X_cam = R X_board + t`` (board frame: origin
    at the first inner corner, x along the columns, y along the rows, z into the board).

    The board is a plane, so each sub-ray's board coordinates follow in closed form from the
    plane's homography ``(x, y, 1) ~ [r1 r2 t] (xb, yb, 1)`` (x, y: undistorted normalised
    coordinates) instead of through the ray caster. Each pixel averages ``ss x ss`` sub-rays.
    """
    w, h = camera.size
    cols, rows = squares
    R = np.asarray(R_cam_board, np.float64)
    t = np.asarray(t_cam_board, np.float64).reshape(3)
    Hinv = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))
    shade = 0.75 + 0.25 * abs(R[2, 2])  # Lambert-ish, constant over the board
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    img = np.empty((h, w), np.float32)
    rows_per = max(1, chunk_rays // (w * ss * ss))
    # Board frame: inner corners at 0..cols-2, 0..rows-2 squares; squares span -1..cols-1.
    x_lo, x_hi = (-1 - border_squares) * square_mm, (cols - 1 + border_squares) * square_mm
    y_lo, y_hi = (-1 - border_squares) * square_mm, (rows - 1 + border_squares) * square_mm
    for r0 in range(0, h, rows_per):
        r1 = min(h, r0 + rows_per)
        vv = (np.arange(r0, r1, dtype=np.float64)[:, None] + offs[None, :]).ravel()
        uu = (np.arange(w, dtype=np.float64)[:, None] + offs[None, :]).ravel()
        V, U = np.meshgrid(vv, uu, indexing="ij")
        xy = camera.normalized(U, V, exact=False)
        x, y = xy[:, 0], xy[:, 1]
        wz = Hinv[2, 0] * x + Hinv[2, 1] * y + Hinv[2, 2]
        xb = (Hinv[0, 0] * x + Hinv[0, 1] * y + Hinv[0, 2]) / wz
        yb = (Hinv[1, 0] * x + Hinv[1, 1] * y + Hinv[1, 2]) / wz
        on = (wz > 0) & (xb >= x_lo) & (xb <= x_hi) & (yb >= y_lo) & (yb <= y_hi)
        i = np.floor(xb / square_mm) + 1
        j = np.floor(yb / square_mm) + 1
        inside = (i >= 0) & (i < cols) & (j >= 0) & (j < rows)
        black = inside & ((i + j) % 2 == 0)
        L = np.where(on, np.where(black, 0.06, 0.9) * shade, background)
        img[r0:r1] = L.reshape(r1 - r0, ss, w, ss).mean(axis=(1, 3))
    return img


def look_at_rotation(forward: np.ndarray, right_hint: np.ndarray) -> np.ndarray:
    """Rows x, y, z of a camera frame with z = ``forward`` and x close to ``right_hint``."""
    z = np.asarray(forward, np.float64)
    z = z / np.linalg.norm(z)
    x = np.asarray(right_hint, np.float64)
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def rotation(rvec) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector (radians)."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    return R


def deg(x: float) -> float:
    return math.radians(x)
