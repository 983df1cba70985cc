"""Point clouds (.ply / .pcd) and depth-grid meshes (.glb) to disk through open3d.

Clouds are metres in the camera frame (OpenCV: x right, y down, z forward), colours from
the input image or a depth colour map. Meshes triangulate neighbouring pixels of the depth
grid, never across a depth discontinuity, and are written in glTF's axes (x right, y up,
z towards the viewer: the OpenCV frame turned 180 degrees about x), so a glTF viewer opens
them as the camera saw the scene."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_model.errors import SVSError
from svs_model.geometry import point_cloud
from svs_model.io_utils import atomic_path, captured_native_stderr
from svs_viz.panels import depth_panel

CLOUD_SUFFIXES = (".ply", ".pcd")
MESH_SUFFIXES = (".glb",)
COLOUR_MODES = ("rgb", "depth")
MAX_MESH_VERTICES = 250_000   # the grid is subsampled to stay under this (a ~10 MB .glb)
OPENCV_TO_GLTF = np.array([1.0, -1.0, -1.0], np.float32)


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
               depth_cap_m: float = 80.0, colour: str = "rgb", stride: int = 1,
               keep: np.ndarray | None = None) -> Cloud:
    """Back-project ``depth_m`` (H, W) into a coloured cloud of the pixels within the cap
    (and in ``keep``, (H, W) bool, when given). Pixels without a finite positive depth
    (0, NaN, +inf = beyond any depth) are never points."""
    if colour not in COLOUR_MODES:
        raise SVSError(f"--colour must be one of {', '.join(COLOUR_MODES)}, got {colour!r}")
    if depth_cap_m <= 0:
        raise SVSError(f"--depth-cap must be positive, got {depth_cap_m}")
    if keep is not None:
        depth_m = np.where(keep, depth_m, np.nan)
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
    pcd = _to_o3d(cloud)
    with atomic_path(path) as tmp:
        # RPly prints a line per failed value on a full disk: captured, the check below
        # says it in one line
        with captured_native_stderr():
            ok = o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False)
        # open3d returns True after a failed write (a full disk leaves a truncated .ply, a
        # 0-byte .pcd): check the file itself before it is renamed into place
        _check_written(path, tmp, ok, "cloud")
        with captured_native_stderr():
            back = o3d.io.read_point_cloud(str(tmp))
        # a truncated .ply reads back with the header's count of points, zeros after the
        # break: compare the values, not the count
        same = (len(back.points) == len(cloud) and len(back.colors) == len(cloud)
                and np.array_equal(np.asarray(back.points), np.asarray(pcd.points))
                and np.array_equal(np.round(np.asarray(back.colors) * 255.0), cloud.colours.astype(np.float64)))
        if not same:
            raise SVSError(f"{path}: the written cloud does not read back as written "
                           f"({_disk_hint(path) or 'a damaged file'})")
    return path


GLB_COMPONENTS = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}


def read_glb(path: str | os.PathLike) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The first mesh primitive of a binary glTF: positions (N, 3) float32 and triangles
    (M, 3) int32, or (None, None) when the file is not a complete .glb (truncated, a
    length that disagrees with the header, a buffer shorter than its views). Reads the
    buffer from the BIN chunk (``svs_viz.glb``) or, as open3d writes it, from a base64 data URI."""
    import base64
    import json
    import struct

    try:
        data = Path(path).read_bytes()
        magic, _version, length = struct.unpack_from("<4sII", data, 0)
        if magic != b"glTF" or length != len(data):
            return None, None
        json_len, json_type = struct.unpack_from("<II", data, 12)
        if json_type != 0x4E4F534A:  # "JSON"
            return None, None
        gltf = json.loads(data[20:20 + json_len])
        buffer = gltf["buffers"][0]
        if "uri" in buffer:
            blob = base64.b64decode(buffer["uri"].split(",", 1)[1], validate=True)
        else:
            at = 20 + json_len
            bin_len, _ = struct.unpack_from("<II", data, at)
            blob = data[at + 8:at + 8 + bin_len]
        if len(blob) != buffer["byteLength"]:
            return None, None

        def accessor(index: int) -> np.ndarray:
            acc = gltf["accessors"][index]
            view = gltf["bufferViews"][acc["bufferView"]]
            dtype = np.dtype(GLB_COMPONENTS[acc["componentType"]])
            width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]
            start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            stride = view.get("byteStride", dtype.itemsize * width)
            if start + stride * (acc["count"] - 1) + dtype.itemsize * width > len(blob):
                return None
            rows = np.lib.stride_tricks.as_strided(
                np.frombuffer(blob, np.uint8, offset=start), (acc["count"], dtype.itemsize * width),
                (stride, 1), writeable=False)
            return np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], width)

        prim = gltf["meshes"][0]["primitives"][0]
        positions, indices = accessor(prim["attributes"]["POSITION"]), accessor(prim["indices"])
    except (OSError, ValueError, KeyError, IndexError, TypeError, struct.error):
        return None, None
    if positions is None or indices is None or indices.size % 3:
        return None, None
    return positions.astype(np.float32), indices.reshape(-1, 3).astype(np.int32)


def _check_written(path: Path, tmp: Path, ok: bool, what: str) -> None:
    """SVSError unless the writer said yes and left a non-empty file at ``tmp``."""
    size = tmp.stat().st_size if tmp.is_file() else 0
    if not ok or size == 0:
        raise SVSError(f"{path}: open3d could not write the {what} "
                       f"({_disk_hint(path) or ('an empty file' if ok else 'the writer failed')})")


def _disk_hint(path: Path) -> str:
    """"no space left on device" when the disk under ``path`` is full, else ""."""
    import shutil

    try:
        return "no space left on device" if shutil.disk_usage(path.parent).free < 1 << 16 else ""
    except OSError:
        return ""


def read_cloud(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a cloud back: points (N, 3) float64 metres, colours (N, 3) uint8."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: point cloud not found")
    pcd = o3d.io.read_point_cloud(str(path))
    cols = np.clip(np.round(np.asarray(pcd.colors) * 255.0), 0, 255).astype(np.uint8)
    return np.asarray(pcd.points), cols


@dataclass
class Mesh:
    """A triangulated depth grid. vertices (N, 3) float32 metres, OpenCV camera frame;
    colours (N, 3) uint8 (the pixels' colours); triangles (M, 3) int32 vertex indices,
    wound counter-clockwise seen from the camera; pixel_index (N,) flat image index."""

    vertices: np.ndarray
    colours: np.ndarray
    triangles: np.ndarray
    pixel_index: np.ndarray

    def __len__(self) -> int:
        return int(self.triangles.shape[0])


def mesh_stride(height: int, width: int, max_vertices: int = MAX_MESH_VERTICES) -> int:
    """Grid step in px that keeps a (height, width) grid under ``max_vertices``."""
    import math

    return max(1, math.ceil(math.sqrt(height * width / max(max_vertices, 1))))


def depth_mesh(depth_m: np.ndarray, camera: Camera, image_rgb: np.ndarray,
               disparity_px: np.ndarray, keep: np.ndarray | None = None,
               depth_cap_m: float = 80.0, edge_threshold: float = 1.0,
               native_width: int | None = None,
               max_vertices: int = MAX_MESH_VERTICES) -> Mesh:
    """Triangulate the depth grid: each cell of 2 x 2 neighbouring grid pixels gives two
    triangles, and a triangle is kept only when its three pixels have a depth within
    (0, ``depth_cap_m``], lie in ``keep`` and differ in disparity by at most what a surface
    with ``edge_threshold`` px/px of disparity gradient allows (so no triangle spans a
    depth discontinuity, even where the grid steps over the flying pixels between).

    Args:
        depth_m, disparity_px: (H, W) metres and px of the same method. keep: (H, W) bool.
        edge_threshold: px of disparity per px (<= 0: the default of ``svs_viz.clean``,
            a mesh never bridges a discontinuity).
        native_width: columns of the network output the disparity was upsampled from.
    Returns:
        The mesh of the kept triangles (only the vertices they use).
    """
    from svs_model.geometry import backproject
    from svs_viz.clean import DEFAULT_EDGE_PX_PER_PX, native_step

    if depth_cap_m <= 0:
        raise SVSError(f"--depth-cap must be positive, got {depth_cap_m}")
    z = np.asarray(depth_m, np.float32)
    h, w = z.shape
    s = mesh_stride(h, w, max_vertices)
    ok = np.isfinite(z) & (z > 0) & (z <= depth_cap_m)
    if keep is not None:
        ok &= np.asarray(keep, bool)
    tau = edge_threshold if edge_threshold > 0 else DEFAULT_EDGE_PX_PER_PX
    # a diagonal neighbour is s px away on both axes; the native step covers upsampling steps
    jump = tau * 2 * max(s, native_step(w, native_width))
    vs, us = np.arange(0, h, s), np.arange(0, w, s)
    grid_ok = ok[np.ix_(vs, us)]
    grid_d = np.asarray(disparity_px, np.float32)[np.ix_(vs, us)]
    gh, gw = grid_ok.shape
    ids = np.arange(gh * gw).reshape(gh, gw)
    a, b = ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel()     # top-left, top-right
    c, e = ids[1:, :-1].ravel(), ids[1:, 1:].ravel()       # bottom-left, bottom-right
    # (a, c, b): counter-clockwise as the camera sees it (v grows downwards)
    tris = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, e], 1)])
    flat_ok, flat_d = grid_ok.ravel(), grid_d.ravel()
    t_ok = flat_ok[tris].all(axis=1)
    td = flat_d[tris]
    t_ok &= (td.max(axis=1) - td.min(axis=1)) <= jump
    tris = tris[t_ok]
    used = np.unique(tris)
    remap = np.full(gh * gw, -1, np.int64)
    remap[used] = np.arange(used.size)
    gv, gu = np.divmod(used, gw)
    pix = vs[gv] * w + us[gu]
    pts = backproject(z, camera).reshape(-1, 3)[pix]
    cols = np.asarray(image_rgb, np.uint8).reshape(-1, 3)[pix]
    return Mesh(pts.astype(np.float32), cols, remap[tris].astype(np.int32), pix.astype(np.int64))


def write_mesh(path: str | os.PathLike, mesh: Mesh) -> Path:
    """Write ``mesh`` as a binary glTF (.glb, BIN chunk: ``svs_viz.glb``), atomically, in
    glTF's axes (see the module docstring), per-vertex colours and normals. Returns the path."""
    import open3d as o3d

    from svs_viz.glb import glb_bytes

    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SVSError(f"{path}: a mesh is written as .glb")
    if len(mesh) == 0:
        raise SVSError(f"{path}: the mesh is empty (no pixel within the depth cap)")
    vertices = (mesh.vertices * OPENCV_TO_GLTF).astype(np.float32)
    m = o3d.geometry.TriangleMesh()   # open3d computes the area-weighted vertex normals
    m.vertices = o3d.utility.Vector3dVector(vertices.astype(np.float64))
    m.triangles = o3d.utility.Vector3iVector(mesh.triangles.astype(np.int32))
    m.compute_vertex_normals()
    data = glb_bytes(vertices, mesh.triangles, mesh.colours, np.asarray(m.vertex_normals))
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)   # an OSError (a full disk) is atomic_path's one-line error
        positions, triangles = read_glb(tmp)
        same = (positions is not None and positions.shape == (len(mesh.vertices), 3)
                and triangles.shape == mesh.triangles.shape
                and np.array_equal(triangles, mesh.triangles)
                and np.array_equal(positions, vertices))
        if not same:
            raise SVSError(f"{path}: the written mesh does not read back as written "
                           f"({_disk_hint(path) or 'a damaged file'})")
    return path
