"""geometry + camera: disparity <-> depth against hand values, back-projection inverted by
projection, and intrinsics that stay consistent with an actual image resize / crop."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from svs_model.camera import Camera, kitti_default_camera
from svs_model.geometry import (
    backproject,
    cap_depth,
    depth_to_disparity,
    disparity_to_depth,
    point_cloud,
    resize_disparity,
)

CAM = Camera(fx=720.0, fy=700.0, cx=300.25, cy=90.5, baseline_m=0.5, width=620, height=190)


def project(points: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) camera points -> pixel (u, v)."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy


def test_disparity_to_depth_hand_values():
    # 720 px * 0.5 m = 360 px m: 36 px -> 10 m, 72 px -> 5 m, 360 px -> 1 m
    d = np.array([36.0, 72.0, 360.0, 0.0, -2.0, np.nan, np.inf])
    z = disparity_to_depth(d, fx=720.0, baseline_m=0.5)
    np.testing.assert_allclose(z[:3], [10.0, 5.0, 1.0], rtol=1e-6)
    # zero / negative disparity is a point at infinity (the authors' f*B/0); NaN and +inf
    # disparity are no estimate
    assert np.isposinf(z[3:5]).all() and np.isnan(z[5:]).all() and z.dtype == np.float32


def test_depth_to_disparity_hand_values_and_inverse(rng):
    z = np.array([10.0, 5.0, 0.0, np.inf, -1.0])
    np.testing.assert_allclose(depth_to_disparity(z, 720.0, 0.5), [36.0, 72.0, 0, 0, 0], rtol=1e-6)
    d = rng.uniform(1, 100, 50)
    back = depth_to_disparity(disparity_to_depth(d, 721.5377, 0.5327), 721.5377, 0.5327)
    np.testing.assert_allclose(back, d, rtol=1e-5)


def test_focal_baseline_and_kitti_default():
    assert CAM.focal_baseline == pytest.approx(360.0)
    full = kitti_default_camera()
    half = kitti_default_camera(621, 187)
    assert (full.width, full.height) == (1242, 375)
    assert half.fx == pytest.approx(full.fx / 2)
    # depth from disparity does not depend on the image size once both are scaled
    assert half.focal_baseline / (40.0 / 2) == pytest.approx(full.focal_baseline / 40.0)


def test_backproject_then_project_recovers_pixels(rng):
    depth = rng.uniform(1.0, 80.0, (CAM.height, CAM.width)).astype(np.float32)
    pts = backproject(depth, CAM)
    assert pts.shape == (CAM.height, CAM.width, 3)
    np.testing.assert_array_equal(pts[..., 2], depth)
    u, v = project(pts.astype(np.float64), CAM)
    vv, uu = np.mgrid[0:CAM.height, 0:CAM.width]
    np.testing.assert_allclose(u, uu, atol=1e-3)
    np.testing.assert_allclose(v, vv, atol=1e-3)
    # the principal point back-projects onto the optical axis
    assert abs(pts[90, 300, 0]) == pytest.approx(0.25 / 720 * depth[90, 300], rel=1e-4)


def test_backproject_scales_camera_to_depth_size(rng):
    depth = rng.uniform(1, 50, (95, 310)).astype(np.float32)
    np.testing.assert_allclose(backproject(depth, CAM), backproject(depth, CAM.resized(310, 95)))


def test_resized_keeps_projection_consistent(rng):
    pts = np.stack([rng.uniform(-5, 5, 20), rng.uniform(-1, 2, 20), rng.uniform(4, 60, 20)], -1)
    for w, h in ((310, 95), (1280, 384), (640, 192)):
        small = CAM.resized(w, h)
        u0, v0 = project(pts, CAM)
        u1, v1 = project(pts, small)
        sx, sy = w / CAM.width, h / CAM.height
        np.testing.assert_allclose(u1 + 0.5, (u0 + 0.5) * sx, rtol=1e-9)
        np.testing.assert_allclose(v1 + 0.5, (v0 + 0.5) * sy, rtol=1e-9)
    # crop: a pixel moves by the window's corner
    c = CAM.cropped(left=20, top=10, width=100, height=50)
    u0, v0 = project(pts, CAM)
    u2, v2 = project(pts, c)
    np.testing.assert_allclose(u2, u0 - 20)
    np.testing.assert_allclose(v2, v0 - 10)
    assert (c.width, c.height) == (100, 50)


def test_resized_matches_cv2_resize_of_a_blob():
    # a bright Gaussian spot at a projected point must land where the resized camera says
    cam = Camera(500.0, 500.0, 160.0, 100.0, 0.5, 320, 200)
    u, v = 201.3, 77.6
    vv, uu = np.mgrid[0:200, 0:320].astype(np.float64)
    img = np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * 3.0**2))
    for w, h in ((160, 100), (480, 300), (200, 130)):
        out = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
        vs, us = np.mgrid[0:h, 0:w]
        cu, cv = (out * us).sum() / out.sum(), (out * vs).sum() / out.sum()
        small = cam.resized(w, h)
        # the same 3D ray: x/z = (u - cx) / fx
        ray_x, ray_y = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
        assert cu == pytest.approx(small.fx * ray_x + small.cx, abs=0.05)
        assert cv == pytest.approx(small.fy * ray_y + small.cy, abs=0.05)


def test_resize_disparity_scales_values_and_keeps_sparse(rng):
    d = np.zeros((40, 100), np.float32)
    idx = rng.choice(d.size, 200, replace=False)
    d.flat[idx] = rng.uniform(5, 50, 200)
    for w, h in ((50, 20), (230, 92)):
        out = resize_disparity(d, w, h)
        assert out.shape == (h, w)
        nz = out[out > 0]
        expected = set(np.round(d.flat[idx] * (w / 100), 4))
        assert set(np.round(nz, 4)) <= expected  # picked values, never blended with zeros
    # a constant map scales exactly by the width ratio
    np.testing.assert_allclose(resize_disparity(np.full((10, 20), 8.0), 30, 10), 12.0)


def test_point_cloud_filters_and_traces_pixels(rng):
    depth = rng.uniform(0.5, 120, (CAM.height, CAM.width)).astype(np.float32)
    depth[0, 0] = np.inf
    img = rng.integers(0, 256, (CAM.height, CAM.width, 3), dtype=np.uint8)
    pts, cols, idx = point_cloud(depth, CAM, img, depth_cap_m=80.0)
    flat = depth.ravel()
    assert (flat[idx] <= 80).all() and ((flat > 80) | ~np.isfinite(flat)).sum() == flat.size - idx.size
    np.testing.assert_array_equal(cols, img.reshape(-1, 3)[idx])
    np.testing.assert_allclose(pts, backproject(depth, CAM).reshape(-1, 3)[idx])
    _, _, idx2 = point_cloud(depth, CAM, stride=4)
    rows, colsx = np.unravel_index(idx2, depth.shape)
    assert (rows % 4 == 0).all() and (colsx % 4 == 0).all()


def test_cap_depth():
    np.testing.assert_allclose(cap_depth(np.array([0.0, 50.0, 90.0]), 80.0), [1e-3, 50.0, 80.0])
