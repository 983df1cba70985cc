"""Numbers of the scene: the distance between two picked points, and the ground plane
(camera height above it, pitch of the camera against it) fitted to a cloud by RANSAC.

Frame: the OpenCV camera frame (x right, y down, z forward, metres); the ground lies at
+y below the camera."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GROUND_ROWS = 0.45          # candidates: points seen in the image's lower 45 % ...
GROUND_MAX_DEPTH_M = 40.0   # ... nearer than this (farther road is noisy) ...
GROUND_MIN_BELOW_M = 0.2    # ... and at least this far below the camera's optical axis
GROUND_TILT_DEG = 30.0      # a plane tilted more than this from level is not the ground
GROUND_THRESHOLD_M = 0.08   # RANSAC inlier distance
GROUND_MIN_INLIERS = 0.3    # share of candidates a plane must hold to be called the ground
MAX_CANDIDATES = 60_000


@dataclass(frozen=True)
class GroundPlane:
    """normal: (3,) unit, pointing up (towards -y); offset_m: n . p + offset_m = 0 on the plane.

    height_m: the camera centre's distance above the plane; pitch_deg: the optical axis'
    angle below the plane (positive = the camera looks down at the ground); roll_deg: the
    x axis' tilt against it; inlier_share: the RANSAC inliers' share of the candidates."""

    normal: tuple[float, float, float]
    offset_m: float
    height_m: float
    pitch_deg: float
    roll_deg: float
    inlier_share: float
    candidates: int

    def text(self) -> str:
        return (f"ground plane: camera {self.height_m:.2f} m above, pitch {self.pitch_deg:+.1f}°, "
                f"roll {self.roll_deg:+.1f}° (RANSAC, {100 * self.inlier_share:.0f} % inliers of "
                f"{self.candidates:,} points)")


def ground_candidates(points: np.ndarray, pixel_index: np.ndarray, width: int, height: int,
                      ) -> np.ndarray:
    """(K, 3) points that may be road: low in the image, near, below the camera."""
    rows = np.asarray(pixel_index) // max(int(width), 1)
    p = np.asarray(points, np.float64)
    keep = ((rows >= (1.0 - GROUND_ROWS) * height) & np.isfinite(p).all(axis=1)
            & (p[:, 2] > 0) & (p[:, 2] <= GROUND_MAX_DEPTH_M) & (p[:, 1] >= GROUND_MIN_BELOW_M))
    return p[keep]


def fit_ground(points: np.ndarray, threshold_m: float = GROUND_THRESHOLD_M, seed: int = 0,
               iterations: int = 500) -> GroundPlane | None:
    """RANSAC plane through ``points`` (K, 3) metres (``ground_candidates``), refined by least
    squares on its inliers; None when fewer than 50 points, no plane within
    GROUND_TILT_DEG of level, or under GROUND_MIN_INLIERS of the points on it.

    Hand-written (30 lines) rather than open3d's ``segment_plane``: the ground must be a
    plane near level, which the sampling rejects early, and numpy's seeded generator makes
    the fit reproducible."""
    p = np.asarray(points, np.float64)
    if len(p) < 50:
        return None
    rng = np.random.default_rng(seed)
    if len(p) > MAX_CANDIDATES:
        p = p[rng.choice(len(p), MAX_CANDIDATES, replace=False)]
    cos_tilt = math.cos(math.radians(GROUND_TILT_DEG))
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        if n[1] > 0:
            n = -n                      # point up (-y)
        if -n[1] < cos_tilt:
            continue
        count = int((np.abs(p @ n - n @ a) < threshold_m).sum())
        if count > best_count:
            best, best_count = (n, a), count
    if best is None or best_count < GROUND_MIN_INLIERS * len(p):
        return None
    n, a = best
    inliers = p[np.abs(p @ n - n @ a) < threshold_m]
    centre = inliers.mean(axis=0)
    _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
    n = vt[2] if vt[2][1] < 0 else -vt[2]
    offset = -float(n @ centre)
    share = float((np.abs(p @ n + offset) < threshold_m).mean())
    return plane_numbers(n, offset, share, len(points))


def plane_numbers(normal: np.ndarray, offset_m: float, share: float, candidates: int) -> GroundPlane:
    """GroundPlane of the plane n . p + offset = 0 (n unit, up): height is |offset| (the camera
    sits at the origin); pitch is the optical axis' (+z) angle below the plane."""
    n = np.asarray(normal, np.float64)
    pitch = math.degrees(math.asin(float(np.clip(-n[2], -1.0, 1.0))))   # +: looks down
    roll = math.degrees(math.asin(float(np.clip(n[0], -1.0, 1.0))))
    return GroundPlane(tuple(float(v) for v in n), float(offset_m), abs(float(offset_m)), pitch,
                       roll, float(share), int(candidates))


def distance_m(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance of two 3D points (m)."""
    return float(np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64)))


def quaternion_y_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) rotating +y onto unit ``direction`` (for viser's xz grid)."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(y, d)
    s, c = np.linalg.norm(axis), float(y @ d)
    if s < 1e-9:
        return (1.0, 0.0, 0.0, 0.0) if c > 0 else (0.0, 1.0, 0.0, 0.0)
    half = math.atan2(s, c) / 2.0
    axis = axis / s * math.sin(half)
    return (math.cos(half), float(axis[0]), float(axis[1]), float(axis[2]))
