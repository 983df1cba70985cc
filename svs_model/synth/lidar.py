"""A simulated Velodyne HDL-64E for SVS-Synth: 64 rings from +2 to -24.8 degrees, mounted
as on KITTI's car (level, 0.08 m above and 0.27 m behind the left camera: 1.73 m above the
road on KITTI's rig), cast against the same primitives as the cameras so its points land
exactly on the rendered depth. The sweep is cast in the level frame the world lives in; a
pitched camera only changes ``tr_velo_to_cam``."""

from __future__ import annotations

import numpy as np

from svs_model.synth.raycast import LidarRays, cast
from svs_model.synth.render import reflectance
from svs_model.synth.world import World

# HDL-64E: upper block +2 .. -8.33 deg in 1/3 deg, lower block -8.83 .. -24.8 deg.
RING_ELEVATION_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])
AZIMUTH_STEP_DEG = 0.09
AZIMUTH_HALF_RANGE_DEG = 50.0  # the front sector the cameras see (KITTI GT keeps x >= 0 only)
MAX_RANGE_M = 120.0
# Velodyne -> left camera: axes x fwd/y left/z up -> x right/y down/z fwd, with a small
# mounting tilt, origin 0.08 m above and 0.27 m behind the camera (cf. KITTI's T).
_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
_TILT_X, _TILT_Y = np.radians(0.4), np.radians(-0.25)
_RX = np.array([[1, 0, 0], [0, np.cos(_TILT_X), -np.sin(_TILT_X)], [0, np.sin(_TILT_X), np.cos(_TILT_X)]])
_RY = np.array([[np.cos(_TILT_Y), 0, np.sin(_TILT_Y)], [0, 1, 0], [-np.sin(_TILT_Y), 0, np.cos(_TILT_Y)]])
VELO_ORIGIN_IN_CAM = np.array([0.0, -0.08, -0.27])


def tr_velo_to_cam(level_from_cam: np.ndarray | None = None) -> np.ndarray:
    """(4,4) float64 rigid transform from the Velodyne frame to the left camera frame.

    ``level_from_cam``: (3,3) rotation of a pitched camera (``Rig.rotation``); None = a
    level camera, where the camera frame is the level frame.
    """
    tr = np.eye(4)
    tr[:3, :3] = _RX @ _RY @ _AXES
    tr[:3, 3] = VELO_ORIGIN_IN_CAM
    if level_from_cam is not None:
        cam_from_level = np.eye(4)
        cam_from_level[:3, :3] = np.asarray(level_from_cam, np.float64).T
        tr = cam_from_level @ tr
    return tr


def scan(world: World, azimuth_step_deg: float = AZIMUTH_STEP_DEG,
         azimuth_half_range_deg: float = AZIMUTH_HALF_RANGE_DEG) -> np.ndarray:
    """One sweep of the front sector, azimuths within +-``azimuth_half_range_deg``.

    Returns:
        (N, 4) float32 points in the Velodyne frame: x, y, z (metres), reflectance in [0, 1].
        Rays that hit nothing within MAX_RANGE_M (sky) give no point.
    """
    tr = tr_velo_to_cam()  # the level frame: where the world's primitives are
    azimuth = np.arange(-azimuth_half_range_deg, azimuth_half_range_deg, azimuth_step_deg)
    rays = LidarRays(tr[:3, 3], tr[:3, :3], RING_ELEVATION_DEG, azimuth)
    t, ids, _windows = cast(rays, world.primitives)
    hit = t <= MAX_RANGE_M
    refl = reflectance(world, ids)
    xyz = rays.dir_velo[hit] * t[hit][:, None]
    return np.concatenate([xyz, refl[hit][:, None]], axis=1).astype(np.float32)
