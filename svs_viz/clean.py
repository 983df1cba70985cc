"""Cleaning a depth map before it becomes a cloud or a mesh: flying pixels and uncertainty.

Flying pixels are the points a network smears along the viewing ray between a near object
and the background. They are found in disparity, not depth: every plane of the scene is an
affine function of (u, v) in disparity, with a gradient of at most B / r px per pixel (B the
baseline, r the plane's distance from the camera centre: 0.32 px/px for KITTI's road seen
from 1.65 m), whatever its depth and whatever the image resolution. A disparity ramp much
steeper than that is a discontinuity the network blurred, so its pixels are dropped.
Units: disparity in px of the image it is given in; entropy in nats.
"""

from __future__ import annotations

import math

import numpy as np

DEFAULT_EDGE_PX_PER_PX = 1.0   # planes nearer than B / 1.0 (0.54 m for KITTI) would be cut


def native_step(width: int, native_width: int | None) -> int:
    """Pixel step of the gradient on a map upsampled (nearest) from ``native_width`` columns:
    one native pixel, so the steps of the upsampling are not read as edges."""
    if not native_width or native_width >= width:
        return 1
    return max(1, math.ceil(width / native_width))


def disparity_gradient(disparity_px: np.ndarray, valid: np.ndarray | None = None,
                       step: int = 1) -> np.ndarray:
    """Largest one-sided disparity change per pixel to the 4 neighbours ``step`` px away.

    Args:
        disparity_px: (H, W) px. valid: (H, W) bool, pixels with an estimate (pairs with an
            invalid end are not compared). step: neighbour distance in px.
    Returns:
        (H, W) float32 px per px (0 where no valid neighbour).
    """
    d = np.asarray(disparity_px, np.float32)
    ok = np.isfinite(d) if valid is None else (np.asarray(valid, bool) & np.isfinite(d))
    d = np.where(ok, d, 0.0).astype(np.float32)
    k = max(1, int(step))
    grad = np.zeros(d.shape, np.float32)
    for axis in (0, 1):
        n = d.shape[axis]
        if n <= k:
            continue
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(0, n - k), slice(k, n)
        lo, hi = tuple(lo), tuple(hi)
        both = ok[lo] & ok[hi]
        diff = np.where(both, np.abs(d[hi] - d[lo]) / k, 0.0).astype(np.float32)
        # each difference belongs to both of its ends
        np.maximum(grad[lo], diff, out=grad[lo])
        np.maximum(grad[hi], diff, out=grad[hi])
    return grad


def flying_pixels(disparity_px: np.ndarray, valid: np.ndarray | None = None,
                  threshold_px_per_px: float = DEFAULT_EDGE_PX_PER_PX,
                  native_width: int | None = None) -> np.ndarray:
    """(H, W) bool: pixels on a disparity ramp steeper than ``threshold_px_per_px``.

    ``native_width``: columns of the network output the map was upsampled from (None for
    full-resolution maps such as GT or SGBM). A threshold <= 0 turns the filter off.
    """
    d = np.asarray(disparity_px)
    if threshold_px_per_px <= 0:
        return np.zeros(d.shape, bool)
    step = native_step(d.shape[1], native_width)
    return disparity_gradient(d, valid, step) > float(threshold_px_per_px)


def upsample_nearest(values: np.ndarray, width: int, height: int) -> np.ndarray:
    """(h, w) map -> (height, width) by nearest pixel centres (no value rescaling)."""
    import cv2

    a = np.asarray(values)
    if a.shape == (height, width):
        return a
    return cv2.resize(a.astype(np.float32), (int(width), int(height)),
                      interpolation=cv2.INTER_NEAREST_EXACT)


def keep_mask(depth_m: np.ndarray, disparity_px: np.ndarray, valid: np.ndarray | None = None,
              edge_threshold: float = DEFAULT_EDGE_PX_PER_PX, native_width: int | None = None,
              entropy_nats: np.ndarray | None = None,
              max_entropy_nats: float | None = None) -> np.ndarray:
    """(H, W) bool of the pixels worth a 3D point: finite positive depth, not a flying pixel,
    and (when ``max_entropy_nats`` is given) P no more spread than that (``entropy_nats`` at
    any resolution, upsampled nearest)."""
    z = np.asarray(depth_m)
    keep = np.isfinite(z) & (z > 0)
    if valid is not None:
        keep &= np.asarray(valid, bool)
    keep &= ~flying_pixels(disparity_px, valid, edge_threshold, native_width)
    if entropy_nats is not None and max_entropy_nats is not None:
        h, w = z.shape
        keep &= upsample_nearest(entropy_nats, w, h) <= float(max_entropy_nats)
    return keep
