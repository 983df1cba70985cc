"""Point-cloud export round trips through open3d: count, coordinates, colours, voxels."""

from __future__ import annotations

import numpy as np
import pytest

from svs_model.camera import kitti_default_camera
from svs_model.errors import SVSError
from svs_viz.export import make_cloud, read_cloud, voxel_downsample, write_cloud


def scene(h: int = 60, w: int = 200, seed: int = 0):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(2.0, 120.0, (h, w)).astype(np.float32)
    depth[:5] = 0.0  # no depth
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return depth, kitti_default_camera(w, h), image


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_round_trip(tmp_path, suffix):
    depth, cam, image = scene()
    cloud = make_cloud(depth, cam, image, depth_cap_m=80.0)
    keep = (depth > 0) & (depth <= 80.0)
    assert len(cloud) == int(keep.sum())
    # independent back-projection of one pixel
    v, u = np.argwhere(keep)[7]
    i = np.flatnonzero(cloud.pixel_index == v * cam.width + u)[0]
    z = depth[v, u]
    np.testing.assert_allclose(cloud.points[i], [(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z],
                               rtol=1e-5)
    np.testing.assert_array_equal(cloud.colours[i], image[v, u])
    path = write_cloud(tmp_path / f"c{suffix}", cloud)
    pts, cols = read_cloud(path)
    assert len(pts) == len(cloud)
    np.testing.assert_allclose(pts, cloud.points, atol=1e-4)
    np.testing.assert_array_equal(cols, cloud.colours)
    assert [p.name for p in tmp_path.iterdir()] == [f"c{suffix}"]   # no temp left behind


def test_voxel_count_is_what_is_written(tmp_path):
    depth, cam, image = scene()
    cloud = make_cloud(depth, cam, image, depth_cap_m=80.0)
    down = voxel_downsample(cloud, 0.5)
    assert 0 < len(down) < len(cloud)
    pts, _ = read_cloud(write_cloud(tmp_path / "v.ply", down))
    assert len(pts) == len(down)
    # every voxel centroid lies within the cloud's bounds
    assert np.all(pts.min(0) >= cloud.points.min(0) - 1e-4)
    assert np.all(pts.max(0) <= cloud.points.max(0) + 1e-4)


def test_depth_colours_and_bad_options(tmp_path):
    depth, cam, image = scene()
    near_far = make_cloud(depth, cam, image, colour="depth")
    z = near_far.points[:, 2]
    near, far = np.argmin(z), np.argmax(z)
    assert near_far.colours[near].sum() > near_far.colours[far].sum()   # near = bright
    with pytest.raises(SVSError, match="--colour"):
        make_cloud(depth, cam, image, colour="pink")
    with pytest.raises(SVSError, match=r"\.ply or \.pcd"):
        write_cloud(tmp_path / "x.xyz", near_far)
    with pytest.raises(SVSError, match="empty"):
        write_cloud(tmp_path / "x.ply", make_cloud(np.zeros_like(depth), cam, image))
