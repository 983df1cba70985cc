"""Analytic ray casting for SVS-Synth: rays against planes, oriented boxes, vertical
cylinders and spheres, vectorised with numpy over whole ray grids.

A ray grid holds direction components ``dx, dy, dz`` as arrays broadcastable to its
(rows, cols) shape, e.g. a pinhole camera keeps dx as (1, W), dy as (H, 1) and dz as
(1, 1), so per-column quantities (a vertical cylinder's quadratic) cost W, not H * W.
Each primitive is cast only against the window of the grid its bounding corners cover.
Frames: the left camera's, OpenCV convention (x right, y down, z forward), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from svs_model.camera import Camera

EPS_T = 1e-3  # nearest accepted hit along a ray (metres along dz=1 rays)
Window = tuple[int, int, int, int]  # rows [r0, r1), cols [c0, c1)

_BOX_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                      dtype=np.float64)


def _lin(cx: float, cy: float, cz: float, x, y, z):
    """cx * x + cy * y + cz * z, skipping zero coefficients so broadcast shapes stay small."""
    out = None
    for c, a in ((cx, x), (cy, y), (cz, z)):
        if abs(c) > 1e-12:
            term = a if c == 1.0 else a * np.float32(c)
            out = term if out is None else out + term
    return np.zeros((1, 1), np.float32) if out is None else out


@dataclass(frozen=True)
class Plane:
    """Infinite plane ``normal . P = offset``; hits farther than ``max_t`` are dropped."""

    normal: np.ndarray
    offset: float
    max_t: float = np.inf

    def corners(self) -> None:
        return None  # unbounded: cast against the whole grid

    def intersect(self, o: np.ndarray, dx, dy, dz) -> np.ndarray:
        n = self.normal
        nd = _lin(n[0], n[1], n[2], dx, dy, dz)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(self.offset - float(n @ o)) / nd
        return np.where((t > EPS_T) & (t < self.max_t), t, np.float32(np.inf))

    def surface(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(normals (N,3), uv (N,2) metres in the plane, face (N,) int) at points (N,3)."""
        n = self.normal.astype(np.float32)
        a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
        a = (a / np.linalg.norm(a)).astype(np.float32)
        b = np.cross(n, a).astype(np.float32)
        uv = np.stack([p @ a, p @ b], axis=1)
        return np.broadcast_to(n, p.shape), uv, np.zeros(len(p), np.int8)


@dataclass(frozen=True)
class Box:
    """Oriented box: ``rotation`` (3,3) maps local to camera axes, ``half`` = half sizes."""

    center: np.ndarray
    rotation: np.ndarray
    half: np.ndarray

    def corners(self) -> np.ndarray:
        return (_BOX_SIGNS * self.half) @ self.rotation.T + self.center

    def intersect(self, o: np.ndarray, dx, dy, dz) -> np.ndarray:
        r = self.rotation
        o_local = r.T @ (o - self.center)
        t_near, t_far = None, None
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(3):
                inv = np.float32(1.0) / _lin(r[0, i], r[1, i], r[2, i], dx, dy, dz)
                t1 = np.float32(-self.half[i] - o_local[i]) * inv
                t2 = np.float32(self.half[i] - o_local[i]) * inv
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                t_near = lo if t_near is None else np.maximum(t_near, lo)
                t_far = hi if t_far is None else np.minimum(t_far, hi)
            return np.where((t_near <= t_far) & (t_near > EPS_T), t_near, np.float32(np.inf))

    def surface(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Face ids 0/1/2 = local x/y/z faces; uv = the two other local coordinates
        (for vertical faces: (horizontal, local y))."""
        local = ((p - self.center) @ self.rotation).astype(np.float32)
        face = np.argmax(np.abs(local) / self.half.astype(np.float32), axis=1).astype(np.int8)
        sign = np.sign(local[np.arange(len(p)), face]).astype(np.float32)
        normals = self.rotation.T.astype(np.float32)[face] * sign[:, None]
        u = np.where(face == 0, local[:, 2], local[:, 0])
        v = np.where(face == 1, local[:, 2], local[:, 1])
        return normals, np.stack([u, v], axis=1), face


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder (axis along camera y) at (x, z) = ``center_xz``, y in [y_top, y_bottom].
    Caps are not cast: every cylinder in the world reaches above the cameras."""

    center_xz: np.ndarray
    radius: float
    y_top: float
    y_bottom: float

    def corners(self) -> np.ndarray:
        cx, cz = self.center_xz
        r = self.radius
        return np.array([[cx + sx * r, y, cz + sz * r] for sx in (-1, 1)
                         for y in (self.y_top, self.y_bottom) for sz in (-1, 1)])

    def intersect(self, o: np.ndarray, dx, dy, dz) -> np.ndarray:
        ox, oz = o[0] - self.center_xz[0], o[2] - self.center_xz[1]
        a = dx * dx + dz * dz
        b = _lin(ox, 0.0, oz, dx, dy, dz)
        c = np.float32(ox * ox + oz * oz - self.radius ** 2)
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        y = np.float32(o[1]) + t * dy
        hit = (disc >= 0) & (t > EPS_T) & (y >= self.y_top) & (y <= self.y_bottom)
        return np.where(hit, t, np.float32(np.inf))

    def surface(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rx = (p[:, 0] - self.center_xz[0]).astype(np.float32)
        rz = (p[:, 2] - self.center_xz[1]).astype(np.float32)
        normals = np.stack([rx, np.zeros_like(rx), rz], axis=1) / np.float32(self.radius)
        uv = np.stack([np.arctan2(rx, -rz) * np.float32(self.radius), p[:, 1]], axis=1)  # seam at the back
        return normals, uv.astype(np.float32), np.zeros(len(p), np.int8)


@dataclass(frozen=True)
class Sphere:
    center: np.ndarray
    radius: float

    def corners(self) -> np.ndarray:
        return _BOX_SIGNS * self.radius + self.center

    def intersect(self, o: np.ndarray, dx, dy, dz) -> np.ndarray:
        oc = o - self.center
        a = dx * dx + dy * dy + dz * dz
        b = _lin(oc[0], oc[1], oc[2], dx, dy, dz)
        c = np.float32(oc @ oc - self.radius ** 2)
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        return np.where((disc >= 0) & (t > EPS_T), t, np.float32(np.inf))

    def surface(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rel = ((p - self.center) / self.radius).astype(np.float32)
        r = np.float32(self.radius)
        lon = np.arctan2(rel[:, 0], -rel[:, 2]) * r  # seam away from the cameras
        lat = np.arcsin(np.clip(rel[:, 1], -1, 1)) * r
        return rel, np.stack([lon, lat], axis=1), np.zeros(len(p), np.int8)


Primitive = Plane | Box | Cylinder | Sphere


def _crop(a: np.ndarray, win: Window) -> np.ndarray:
    r0, r1, c0, c1 = win
    rows = slice(r0, r1) if a.shape[0] > 1 else slice(None)
    cols = slice(c0, c1) if a.shape[1] > 1 else slice(None)
    return a[rows, cols]


class RayGrid:
    """Rays from one origin, directions (dx, dy, dz) broadcastable to ``shape``."""

    origin: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray
    shape: tuple[int, int]

    def window(self, corners: np.ndarray | None) -> Window | None:
        raise NotImplementedError

    def sub(self, win: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _crop(self.dx, win), _crop(self.dy, win), _crop(self.dz, win)

    def full_window(self) -> Window:
        return 0, self.shape[0], 0, self.shape[1]


class PinholeRays(RayGrid):
    """One ray per pixel centre of ``camera`` from ``origin``; the camera-frame direction
    has z = 1, so t is the depth Z (camera z).

    ``dx_map`` (H, W) replaces the per-column directions (used to aim each left pixel's
    ray from the right camera at its 3D point); ``col_slack`` widens windows to the right
    by that many columns, since such a ray at column u looks at right-image column <= u.
    ``pitch_rad`` (> 0 = looking down) tilts the camera about x: directions and origin are
    then in the level frame the world lives in (see ``synth.rig``). A pitch about x keeps
    dx per column and makes dy, dz per row, so the grids stay broadcastable.
    """

    def __init__(self, camera: Camera, origin, dx_map: np.ndarray | None = None,
                 col_slack: int = 0, pitch_rad: float = 0.0):
        self.camera = camera
        self.origin = np.asarray(origin, np.float64)
        h, w = camera.height, camera.width
        self.shape = (h, w)
        u = np.arange(w, dtype=np.float64)
        v = np.arange(h, dtype=np.float64)
        self.dx = (((u - camera.cx) / camera.fx)[None, :]).astype(np.float32)
        if dx_map is not None:
            self.dx = np.asarray(dx_map, np.float32)
        y_cam = ((v - camera.cy) / camera.fy)[:, None]
        self.pitch_rad = float(pitch_rad)
        if self.pitch_rad == 0.0:  # today's exact arithmetic (and the cheap (1, 1) dz)
            self.dy = y_cam.astype(np.float32)
            self.dz = np.ones((1, 1), np.float32)
            self._level_from_cam = None
        else:  # level <- camera: (x, y, 1) -> (x, c y + s, c - s y)
            c, s = np.cos(self.pitch_rad), np.sin(self.pitch_rad)
            self.dy = (c * y_cam + s).astype(np.float32)
            self.dz = (c - s * y_cam).astype(np.float32)
            self._level_from_cam = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])  # level <- camera
        self.col_slack = int(col_slack)

    def window(self, corners: np.ndarray | None) -> Window | None:
        h, w = self.shape
        if corners is None:
            return self.full_window()
        rel = corners - self.origin
        if self._level_from_cam is not None:
            rel = rel @ self._level_from_cam  # row vectors: camera = R^T @ level
        z = rel[:, 2]
        if (z <= EPS_T).all():
            return None
        if (z <= 0.05).any():  # straddles the image plane: projecting corners is not safe
            return self.full_window()
        cam = self.camera
        u = cam.fx * rel[:, 0] / z + cam.cx
        v = cam.fy * rel[:, 1] / z + cam.cy
        c0 = max(0, int(np.floor(u.min())))
        c1 = min(w, int(np.ceil(u.max())) + 1 + self.col_slack)
        r0 = max(0, int(np.floor(v.min())))
        r1 = min(h, int(np.ceil(v.max())) + 1)
        return (r0, r1, c0, c1) if (r0 < r1 and c0 < c1) else None


class LidarRays(RayGrid):
    """A spinning-LiDAR scan: rows = rings (elevation, descending), cols = azimuth steps
    (ascending, 0 = straight ahead, positive = left), unit directions so t is the range.

    Args:
        origin: LiDAR centre in the camera frame (3,).
        rot_velo_to_cam: (3,3) rotation from the LiDAR frame (x fwd, y left, z up).
        elevation_deg: (R,) descending. azimuth_deg: (C,) ascending, within (-90, 90).
    """

    def __init__(self, origin, rot_velo_to_cam: np.ndarray, elevation_deg: np.ndarray,
                 azimuth_deg: np.ndarray):
        self.origin = np.asarray(origin, np.float64)
        self.rot = np.asarray(rot_velo_to_cam, np.float64)
        self.elevation = np.radians(np.asarray(elevation_deg, np.float64))
        self.azimuth = np.radians(np.asarray(azimuth_deg, np.float64))
        ce, se = np.cos(self.elevation)[:, None], np.sin(self.elevation)[:, None]
        ca, sa = np.cos(self.azimuth)[None, :], np.sin(self.azimuth)[None, :]
        self.dir_velo = np.stack(np.broadcast_arrays(ce * ca, ce * sa, se), axis=-1)  # (R,C,3)
        d = self.dir_velo @ self.rot.T
        self.dx, self.dy, self.dz = (d[..., i].astype(np.float32) for i in range(3))
        self.shape = self.dx.shape

    def window(self, corners: np.ndarray | None) -> Window | None:
        if corners is None:
            return self.full_window()
        p = (corners - self.origin) @ self.rot  # into the LiDAR frame
        if (p[:, 0] <= 0.05).any():
            return None if (p[:, 0] <= 0).all() else self.full_window()
        rho = np.hypot(p[:, 0], p[:, 1])
        # elevation of a convex body peaks where it is nearest the axis, not at a corner:
        # bound it with the distance from the axis to the corners' xy box.
        gx = max(p[:, 0].min(), 0.0)
        gy = 0.0 if p[:, 1].min() <= 0 <= p[:, 1].max() else np.abs(p[:, 1]).min()
        rho_min = max(np.hypot(gx, gy), 1e-3)
        rho_max = rho.max()
        z_hi, z_lo = p[:, 2].max(), p[:, 2].min()
        el_hi = np.arctan2(z_hi, rho_min if z_hi > 0 else rho_max)
        el_lo = np.arctan2(z_lo, rho_min if z_lo < 0 else rho_max)
        az = np.arctan2(p[:, 1], p[:, 0])
        c0 = int(np.searchsorted(self.azimuth, az.min(), side="left")) - 1
        c1 = int(np.searchsorted(self.azimuth, az.max(), side="right")) + 1
        r0 = int(np.searchsorted(-self.elevation, -el_hi, side="left")) - 1
        r1 = int(np.searchsorted(-self.elevation, -el_lo, side="right")) + 1
        r0, c0 = max(r0, 0), max(c0, 0)
        r1, c1 = min(r1, self.shape[0]), min(c1, self.shape[1])
        return (r0, r1, c0, c1) if (r0 < r1 and c0 < c1) else None


def cast(rays: RayGrid, primitives: list) -> tuple[np.ndarray, np.ndarray, list]:
    """Nearest hit of every ray.

    Returns:
        t: (R, C) float32 ray parameter of the nearest hit (depth Z for dz=1 rays), inf = miss.
        ids: (R, C) int16 index into ``primitives`` of that hit, -1 = miss.
        windows: per primitive, the grid window it was cast against (None = not in view).
    """
    t_best = np.full(rays.shape, np.inf, np.float32)
    ids = np.full(rays.shape, -1, np.int16)
    windows: list[Window | None] = []
    for k, prim in enumerate(primitives):
        win = rays.window(prim.corners())
        windows.append(win)
        if win is None:
            continue
        r0, r1, c0, c1 = win
        t = np.broadcast_to(prim.intersect(rays.origin, *rays.sub(win)), (r1 - r0, c1 - c0))
        tb = t_best[r0:r1, c0:c1]
        closer = t < tb
        np.copyto(tb, t, where=closer)
        np.copyto(ids[r0:r1, c0:c1], np.int16(k), where=closer)
    return t_best, ids, windows
