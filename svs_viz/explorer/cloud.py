"""The cloud and the camera around it: a method's back-projected points with what the
filters need per point, the ground grid, and the home / top / side / front views.

World frame: the OpenCV camera frame (x right, y down, z forward, metres), viser's
frustum convention; "up" on screen is -y."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from svs_model.camera import KITTI_CAMERA_HEIGHT_M
from svs_viz.frames import FrameResult

MAX_POINTS = 150_000        # cloud sent to the browser (float16 positions)
VIEWS = ("home", "top", "side", "front")
UP = (0.0, -1.0, 0.0)


@dataclass
class CloudData:
    """A method's full (uncapped) cloud at the browser's point budget, with what the
    filters need per point."""

    points: np.ndarray      # (N, 3) float32 metres
    depth_m: np.ndarray     # (N,)
    rgb: np.ndarray         # (N, 3) uint8
    error_rgb: np.ndarray | None
    pixel_index: np.ndarray  # (N,) flat index into the (H, W) image
    gradient: np.ndarray    # (N,) disparity px per px (svs_viz.clean.disparity_gradient)
    entropy: np.ndarray     # (N,) nats, the pixel's entropy of P


def cloud_data(result: FrameResult, method: str, max_points: int = MAX_POINTS,
               error_image: np.ndarray | None = None) -> CloudData:
    """Back-project ``method``'s depth (no cap: the slider caps later), every stride-th
    pixel; pixels without a finite depth (no estimate, +inf) are never points."""
    from svs_model.geometry import point_cloud
    from svs_viz.clean import disparity_gradient, native_step, upsample_nearest

    image = result.frame.image
    h, w = image.shape[:2]
    stride = max(1, math.ceil(math.sqrt(h * w / max_points)))
    depth = result.depth_m(method)
    pts, rgb, idx = point_cloud(depth, result.frame.camera, image, depth_cap_m=np.inf, stride=stride)
    err = None if error_image is None else error_image.reshape(-1, 3)[idx]
    step = native_step(w, result.native_width(method))
    grad = disparity_gradient(result.disparities[method], result.valid[method], step)
    ent = upsample_nearest(result.entropy(), w, h)
    return CloudData(pts, pts[:, 2].copy(), rgb, err, idx, grad.reshape(-1)[idx],
                     ent.reshape(-1)[idx])


def ground_height_m(points: np.ndarray, pixel_index: np.ndarray, width: int, height: int) -> float:
    """How far below the camera the ground lies (m, +y): the median y of the points seen in
    the image's bottom tenth (the road, in a driving frame), KITTI's 1.65 m when those
    points do not look like a floor below the camera."""
    if len(points):
        rows = pixel_index // max(width, 1)
        low = points[rows >= 0.9 * height]
        if len(low) >= 20:
            y = float(np.median(low[:, 1]))
            if 0.3 <= y <= 5.0:
                return y
    return KITTI_CAMERA_HEIGHT_M


def scene_centre(points: np.ndarray) -> np.ndarray:
    """The orbit centre: the cloud's median point (10 m ahead when there is no cloud)."""
    if len(points) == 0:
        return np.array([0.0, 0.0, 10.0])
    return np.median(np.asarray(points, np.float64), axis=0)


def view_pose(view: str, centre: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...],
                                                      tuple[float, ...]]:
    """(position, look_at, up) in metres of a named view of a scene centred at ``centre``.

    home: raised three-quarter, behind-left of the camera and above it, so the scene's
    shape shows (not the photo); top: from above, forward pointing up the screen; side:
    from the left; front: from just behind the camera, the photo's viewpoint."""
    c = np.asarray(centre, np.float64)
    r = float(max(np.linalg.norm(c), 2.0))
    offsets = {"home": (-0.55 * r, -0.65 * r, -1.05 * r), "top": (0.0, -1.7 * r, -0.02 * r),
               "side": (-1.6 * r, -0.15 * r, 0.0), "front": (0.0, -0.05 * r, -c[2] - 0.1 * r)}
    if view not in offsets:
        raise ValueError(f"unknown view {view!r}; one of {', '.join(VIEWS)}")
    position = c + np.asarray(offsets[view])
    up = (0.0, 0.0, 1.0) if view == "top" else UP
    return (tuple(float(v) for v in position), tuple(float(v) for v in c), up)


def grid_extent(points: np.ndarray) -> tuple[float, float, float]:
    """(width x, depth z, centre z) of the ground grid: the cloud's 95 % footprint, whole
    metres, at least 10 m."""
    if len(points) == 0:
        return 20.0, 40.0, 20.0
    x = np.percentile(np.abs(points[:, 0]), 95)
    z1 = np.percentile(points[:, 2], 95)
    width = float(max(10.0, math.ceil(2 * x)))
    depth = float(max(10.0, math.ceil(z1)))
    return width, depth, depth / 2.0
