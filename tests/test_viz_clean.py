"""Clean clouds and meshes: the flying-pixel filter on two synthetic planes, meshes that
never bridge a depth step, +inf depth never becomes a point, colour bars on file panels."""

from __future__ import annotations

import numpy as np
import pytest

from svs_model.camera import kitti_default_camera
from svs_viz.clean import disparity_gradient, flying_pixels, keep_mask, native_step
from svs_viz.export import depth_mesh, make_cloud, read_cloud, write_cloud, write_mesh

H, W = 120, 400
NEAR_PX, FAR_PX = 40.0, 10.0     # two fronto-parallel planes: ~9.6 m and ~38.5 m
RAMP = slice(196, 204)           # the network's blur between them: flying pixels


def two_planes():
    cam = kitti_default_camera(W, H)
    disp = np.full((H, W), NEAR_PX, np.float32)
    disp[:, RAMP.stop:] = FAR_PX
    disp[:, RAMP] = np.linspace(NEAR_PX, FAR_PX, RAMP.stop - RAMP.start + 2)[1:-1]
    depth = (cam.fx * cam.baseline_m / disp).astype(np.float32)
    return cam, disp, depth


def test_flying_pixel_filter_removes_the_ramp_and_keeps_the_planes():
    cam, disp, depth = two_planes()
    flying = flying_pixels(disp, threshold_px_per_px=1.0)
    assert flying[:, RAMP].all()                       # every in-between pixel goes
    planes = np.ones((H, W), bool)
    planes[:, RAMP] = False
    # at most the one column each side that touches the ramp goes with it
    assert flying[planes].sum() <= 2 * H
    assert flying[:, : RAMP.start - 1].sum() == 0 and flying[:, RAMP.stop + 1:].sum() == 0
    cloud = make_cloud(depth, cam, np.zeros((H, W, 3), np.uint8), keep=~flying)
    z = cloud.points[:, 2]
    near_z, far_z = depth[0, 0], depth[0, -1]
    between = (z > near_z * 1.01) & (z < far_z * 0.99)
    assert between.sum() == 0                          # no point floats between the planes
    assert np.isclose(z, near_z).sum() >= (RAMP.start - 1) * H
    assert np.isclose(z, far_z).sum() >= (W - RAMP.stop - 1) * H
    # unfiltered, the ramp is there
    raw = make_cloud(depth, cam, np.zeros((H, W, 3), np.uint8))
    assert ((raw.points[:, 2] > near_z * 1.01) & (raw.points[:, 2] < far_z * 0.99)).sum() == 8 * H


def test_a_slanted_plane_is_not_flying():
    """KITTI's road: disparity grows 0.32 px per row at any depth; the filter keeps it."""
    rows = np.arange(H, dtype=np.float32)[:, None]
    disp = np.repeat(np.maximum(rows - 40, 0) * 0.32, W, axis=1).astype(np.float32)
    assert not flying_pixels(disp, disp > 0, 1.0).any()
    assert flying_pixels(disp, disp > 0, 0.2).any()    # a stricter threshold cuts it
    assert not flying_pixels(disp, disp > 0, 0.0).any()  # 0 = off


def test_nearest_upsampling_steps_are_not_edges():
    small = np.repeat(np.linspace(5, 20, 50, dtype=np.float32)[None], 10, axis=0)  # 0.3 px/px
    big = np.repeat(np.repeat(small, 4, axis=0), 4, axis=1) * 4   # nearest x4: 0.3 px/px, steps 1.2
    assert native_step(200, 50) == 4
    assert disparity_gradient(big, step=1).max() > 1.0            # the steps, read naively
    assert not flying_pixels(big, threshold_px_per_px=1.0, native_width=50).any()


def test_keep_mask_drops_inf_nan_and_uncertain():
    cam, disp, depth = two_planes()
    depth = depth.copy()
    depth[:10] = np.inf      # disparity 0: beyond any depth (the sky)
    depth[10:20] = np.nan    # no estimate
    entropy = np.zeros((H // 4, W // 4), np.float32)
    entropy[-5:] = 3.0       # the bottom 20 rows are uncertain
    keep = keep_mask(depth, disp, edge_threshold=1.0, entropy_nats=entropy, max_entropy_nats=1.0)
    assert not keep[:20].any() and not keep[-20:].any() and keep[30:90, :150].all()
    cloud = make_cloud(depth, cam, np.zeros((H, W, 3), np.uint8), keep=keep)
    assert np.isfinite(cloud.points).all() and (cloud.points[:, 2] > 1).all()


def test_inf_depth_is_never_a_point_at_the_camera(tmp_path):
    cam, _, depth = two_planes()
    depth = depth.copy()
    depth[:, :50] = np.inf
    cloud = make_cloud(depth, cam, np.zeros((H, W, 3), np.uint8))
    assert len(cloud) == H * (W - 50)
    assert np.isfinite(cloud.points).all() and np.linalg.norm(cloud.points, axis=1).min() > 1.0
    pts, _ = read_cloud(write_cloud(tmp_path / "c.ply", cloud))
    assert len(pts) == len(cloud)


def test_mesh_has_no_triangle_across_the_step(tmp_path):
    trimesh = pytest.importorskip("trimesh")   # viser depends on it
    cam, disp, depth = two_planes()
    image = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    keep = keep_mask(depth, disp, edge_threshold=1.0)
    mesh = depth_mesh(depth, cam, image, disp, keep, edge_threshold=1.0)
    near_z, far_z = depth[0, 0], depth[0, -1]
    tz = mesh.vertices[mesh.triangles][:, :, 2]
    assert len(mesh) > 0
    assert not ((tz.max(1) > near_z * 1.01) & (tz.min(1) < far_z * 0.99)).any()
    # both planes are meshed: full grids of two triangles per cell, minus the ramp's band
    assert (np.isclose(tz, near_z).all(1)).sum() >= 2 * (H - 1) * (RAMP.start - 2)
    assert (np.isclose(tz, far_z).all(1)).sum() >= 2 * (H - 1) * (W - RAMP.stop - 2)
    # triangles face the camera: normals point towards -z (OpenCV frame)
    v = mesh.vertices[mesh.triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (n[:, 2] < 0).all()
    # the same step without the pixel filter (grid steps over the ramp): still no bridge
    coarse = depth_mesh(depth, cam, image, disp, None, edge_threshold=1.0, max_vertices=2000)
    tz = coarse.vertices[coarse.triangles][:, :, 2]
    assert not ((tz.max(1) > near_z * 1.01) & (tz.min(1) < far_z * 0.99)).any()
    # open3d writes it; a glTF reader reads the same triangles, vertex colours and the
    # glTF axes (y up, camera looking down -z)
    path = write_mesh(tmp_path / "m.glb", mesh)
    scene = trimesh.load(path)
    g = next(iter(scene.geometry.values()))
    assert g.faces.shape == mesh.triangles.shape and g.vertices.shape == mesh.vertices.shape
    np.testing.assert_allclose(g.vertices, mesh.vertices * [1, -1, -1], atol=1e-4)
    assert g.visual.kind == "vertex"
    assert [p.name for p in tmp_path.iterdir()] == ["m.glb"]


def test_file_panels_have_colour_bars():
    from viz_fakes import FakePipeline, textured_image

    from svs_viz.frames import Frame, compute_methods
    from svs_viz.panels import LEGEND_HEIGHT, frame_panels

    img = textured_image(96, 320)
    res = compute_methods(FakePipeline((160, 48), 17),
                          Frame("f", img, kitti_default_camera(320, 96), right=img))
    panels = frame_panels(res, res.max_disparity_px, 80.0, 8)
    for name in ("disparity_primitive", "disparity_final", "depth", "entropy", "prob_slice"):
        p = panels[name]
        assert p.shape == (96 + LEGEND_HEIGHT, 320, 3), name
        legend = p[96:]
        assert (legend == 255).mean() > 0.3 and legend.std() > 20, name   # white strip + ramp
    for name in ("input", "right_synthetic", "right_real"):
        assert panels[name].shape == (96, 320, 3), name   # photos at the input's size, no bar
