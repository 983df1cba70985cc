"""Point clouds to disk through open3d (.ply / .pcd): metres in the camera frame (OpenCV:
x right, y down, z forward), colours from the input image or a depth colour map."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_model.errors import SVSError
from svs_model.geometry import point_cloud
from svs_model.io_utils import atomic_path
from svs_viz.panels import depth_panel

CLOUD_SUFFIXES = (".ply", ".pcd")
COLOUR_MODES = ("rgb", "depth")


@dataclass
class Cloud:
    """points (N, 3) float32 metres; colours (N, 3) uint8; pixel_index (N,) flat image index."""

    points: np.ndarray
    colours: np.ndarray
    pixel_index: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def depth_colours(depth_m: np.ndarray, depth_cap_m: float) -> np.ndarray:
    """(N,) depths -> (N, 3) uint8 on the panels' fixed inverse-depth scale."""
    return depth_panel(np.asarray(depth_m, np.float32)[:, None], depth_cap_m)[:, 0]


def make_cloud(depth_m: np.ndarray, camera: Camera, image_rgb: np.ndarray,
               depth_cap_m: float = 80.0, colour: str = "rgb", stride: int = 1) -> Cloud:
    """Back-project ``depth_m`` (H, W) into a coloured cloud of the pixels within the cap."""
    if colour not in COLOUR_MODES:
        raise SVSError(f"--colour must be one of {', '.join(COLOUR_MODES)}, got {colour!r}")
    if depth_cap_m <= 0:
        raise SVSError(f"--depth-cap must be positive, got {depth_cap_m}")
    pts, cols, idx = point_cloud(depth_m, camera, image_rgb, depth_cap_m=depth_cap_m, stride=stride)
    if colour == "depth":
        cols = depth_colours(pts[:, 2], depth_cap_m)
    return Cloud(pts, cols, idx)


MIN_VOXEL_M = 1e-6  # smaller is no downsampling at all, and open3d may not index it


def voxel_downsample(cloud: Cloud, voxel_m: float) -> Cloud:
    """open3d's voxel grid filter: points and colours averaged per voxel (the output points
    stand for several pixels, so their pixel index is -1)."""
    if not np.isfinite(voxel_m) or voxel_m < 0:
        raise SVSError(f"--voxel: expected a finite size >= 0 m, got {voxel_m}")
    if voxel_m == 0 or len(cloud) == 0:
        return cloud
    # open3d indexes voxels with 32-bit ints and throws past that; say it as an option error
    extent = float((cloud.points.max(axis=0) - cloud.points.min(axis=0)).max())
    if voxel_m * 2**30 < extent:  # 2x margin under open3d's int32 bound
        raise SVSError(f"--voxel: {voxel_m:g} m is too small for a cloud {extent:.3g} m across; use "
                       f"at least {extent / 2**30:.2g} m, or 0 to keep every point")
    down = _to_o3d(cloud).voxel_down_sample(float(voxel_m))
    pts = np.asarray(down.points, dtype=np.float32)
    cols = np.clip(np.round(np.asarray(down.colors) * 255.0), 0, 255).astype(np.uint8)
    return Cloud(pts, cols, np.full(len(pts), -1, np.int64))


def _to_o3d(cloud: Cloud):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud.points.astype(np.float64))
    pcd.colors = o3d.utility.Vector3dVector(cloud.colours.astype(np.float64) / 255.0)
    return pcd


def write_cloud(path: str | os.PathLike, cloud: Cloud) -> Path:
    """Write ``cloud`` as binary .ply or .pcd, atomically. Returns the path."""
    import open3d as o3d

    path = Path(path)
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise SVSError(f"{path}: --out must end in .ply or .pcd")
    if len(cloud) == 0:
        raise SVSError(f"{path}: the cloud is empty (no pixel within the depth cap)")
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), _to_o3d(cloud), write_ascii=False):
            raise SVSError(f"{path}: open3d could not write the cloud")
    return path


def read_cloud(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a cloud back: points (N, 3) float64 metres, colours (N, 3) uint8."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: point cloud not found")
    pcd = o3d.io.read_point_cloud(str(path))
    cols = np.clip(np.round(np.asarray(pcd.colors) * 255.0), 0, 255).astype(np.uint8)
    return np.asarray(pcd.points), cols
