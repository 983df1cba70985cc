"""Camera geometry as small pure functions. Units: pixels, metres; OpenCV camera frame
(x right, y down, z forward). Work on numpy arrays or torch tensors where noted."""

from __future__ import annotations

import numpy as np

from svs_model.camera import Camera

EPS_DISPARITY_PX = 1e-6


def disparity_to_depth(disparity_px: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """depth_m = fx * baseline_m / disparity_px.

    Zero (or negative) disparity is a point at infinity, so it maps to depth +inf, as the
    authors' f*B/0 (``test_svs_end2end.m``); capping then sends it to the cap's maximum,
    never to the nearest depth. A NaN or +inf disparity (no usable estimate) gives NaN.

    Args:
        disparity_px: (...) disparity in pixels of the image ``fx`` refers to.
        fx: focal length in pixels. baseline_m: stereo baseline in metres.
    Returns:
        (...) float32 depth in metres (+inf where disparity <= 0, NaN where it is NaN / +inf).
    """
    disparity_px = np.asarray(disparity_px)
    out = np.empty(disparity_px.shape, np.float32)
    flat_in, flat_out = disparity_px.reshape(-1), out.reshape(-1)
    # float64 temporaries are ~36 bytes a pixel: blocks bound them (a 49 MP photo)
    for start in range(0, flat_in.size, DEPTH_BLOCK_PIXELS):
        d = flat_in[start:start + DEPTH_BLOCK_PIXELS].astype(np.float64)
        ok = np.isfinite(d) & (d > EPS_DISPARITY_PX)
        depth = np.where(np.isnan(d) | (d == np.inf), np.nan, np.inf)
        depth[ok] = fx * baseline_m / d[ok]
        flat_out[start:start + DEPTH_BLOCK_PIXELS] = depth
    return out


DEPTH_BLOCK_PIXELS = 1 << 18


def depth_to_disparity(depth_m: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """disparity_px = fx * baseline_m / depth_m; 0 where depth <= 0, inf -> 0 (sky)."""
    z = np.asarray(depth_m, dtype=np.float64)
    ok = np.isfinite(z) & (z > 0)
    disp = np.zeros(z.shape, dtype=np.float64)
    disp[ok] = fx * baseline_m / z[ok]
    return disp.astype(np.float32)


def resize_disparity(disparity_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize a disparity map (nearest, as the evaluation protocol does) and rescale its
    values by width_new / width_old, so it stays in pixels of the new image."""
    import cv2

    d = np.asarray(disparity_px, dtype=np.float32)
    scale = width / d.shape[1]
    # INTER_NEAREST_EXACT samples pixel centres (the convention of Camera.resized);
    # plain INTER_NEAREST is shifted by up to half a source pixel.
    out = cv2.resize(d, (int(width), int(height)), interpolation=cv2.INTER_NEAREST_EXACT)
    return out * np.float32(scale)


def resize_rgb(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize an (H, W, C) image: area filter when shrinking, bilinear when enlarging.
    The one image resize of training (augment) and inference (pipeline), so both agree."""
    import cv2

    if (image.shape[1], image.shape[0]) == (width, height):
        return image
    shrink = width < image.shape[1] or height < image.shape[0]
    return cv2.resize(image, (int(width), int(height)),
                      interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) pixel coordinates, each (H, W) float32, pixel centres at integers."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    return u, v


def backproject(depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """Back-project every pixel to a 3D point in the camera frame.

    Args:
        depth_m: (H, W) depth in metres (camera z). camera: intrinsics for an (H, W) image.
    Returns:
        (H, W, 3) float32 points (x right, y down, z forward), metres.
    """
    h, w = depth_m.shape
    if (w, h) != (camera.width, camera.height):
        camera = camera.resized(w, h)
    u, v = pixel_grid(h, w)
    z = np.asarray(depth_m, dtype=np.float32)
    x = (u - camera.cx) / camera.fx * z
    y = (v - camera.cy) / camera.fy * z
    return np.stack([x, y, z], axis=-1)


def point_cloud(depth_m: np.ndarray, camera: Camera, image_rgb: np.ndarray | None = None,
                depth_cap_m: float = 80.0, min_depth_m: float = 1e-3,
                stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coloured point cloud of the pixels whose depth lies in (min_depth_m, depth_cap_m].

    Args:
        depth_m: (H, W) metres. camera: intrinsics. image_rgb: (H, W, 3) uint8 or None.
        depth_cap_m: farthest depth kept (the sky and far clutter are dropped).
        stride: keep every ``stride``-th pixel in each direction (cheap downsampling).
    Returns:
        points (N, 3) float32 metres, colours (N, 3) uint8, pixel_index (N,) int64 flat
        indices into the (H, W) image so a point can be traced back to its pixel.
    """
    pts = backproject(depth_m, camera)
    h, w = depth_m.shape
    mask = np.isfinite(depth_m) & (depth_m > min_depth_m) & (depth_m <= depth_cap_m)
    if stride > 1:
        sub = np.zeros_like(mask)
        sub[::stride, ::stride] = True
        mask &= sub
    idx = np.flatnonzero(mask)
    colours = (image_rgb.reshape(-1, 3)[idx] if image_rgb is not None
               else np.full((idx.size, 3), 255, np.uint8))
    return pts.reshape(-1, 3)[idx], colours.astype(np.uint8), idx


def cap_depth(depth_m: np.ndarray, cap_m: float, min_m: float = 1e-3) -> np.ndarray:
    """Clamp depth to [min_m, cap_m] (the protocol clamps predictions to the cap)."""
    return np.clip(np.asarray(depth_m, dtype=np.float32), min_m, cap_m)
