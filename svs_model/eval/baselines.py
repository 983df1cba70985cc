"""OpenCV block matching (BM) and semi-global matching (SGBM) as stereo baselines (the
paper's "OCV-BM" row), with parameters chosen from the frame width."""

from __future__ import annotations

import math

import numpy as np

from svs_model.errors import SVSError

METHODS = ("bm", "sgbm")


def default_num_disparities(width: int) -> int:
    """Disparity search range: width / 8 rounded up to a multiple of 16 (OpenCV needs
    that), at least 16. KITTI's 1242 px gives 160 px, enough for objects beyond ~2.5 m."""
    return max(16, int(math.ceil(width / 8.0 / 16.0)) * 16)


def _block_size_bm(width: int) -> int:
    # about width / 80 (15 px at KITTI width), odd, within StereoBM's 5..255
    size = int(round(width / 80.0)) | 1
    return int(np.clip(size, 5, 21))


def _block_size_sgbm(width: int) -> int:
    # SGBM's smoothness terms carry most of the regularisation; small windows suffice
    return 5 if width >= 640 else 3


def opencv_disparity(left_rgb: np.ndarray, right_rgb: np.ndarray, method: str = "sgbm",
                     num_disparities: int | None = None) -> np.ndarray:
    """Disparity of the left view by OpenCV stereo matching.

    Args:
        left_rgb, right_rgb: (H, W, 3) uint8 RGB, rectified.
        method: "bm" (StereoBM on greyscale, x-Sobel prefilter) or "sgbm" (StereoSGBM,
            3-way mode, on colour, P1 = 8*3*bs^2, P2 = 32*3*bs^2).
        num_disparities: search range in px (rounded up to a multiple of 16); default
            ``default_num_disparities(W)``.
    Returns:
        (H, W) float32 disparity in px of the left image; -1 where there is no estimate
        (every value < 0 means "no estimate").
    """
    import cv2

    left, right = np.asarray(left_rgb), np.asarray(right_rgb)
    for name, img in (("left", left), ("right", right)):
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise SVSError(f"opencv_disparity: {name} image must be (H, W, 3) uint8, "
                           f"got {img.dtype} {img.shape}")
    if left.shape != right.shape:
        raise SVSError(f"opencv_disparity: left {left.shape} and right {right.shape} differ")
    if method not in METHODS:
        raise SVSError(f"opencv_disparity: method must be one of {METHODS}, got {method!r}")
    h, w = left.shape[:2]
    nd = default_num_disparities(w) if num_disparities is None else \
        max(16, int(math.ceil(num_disparities / 16.0)) * 16)
    if nd >= w:
        raise SVSError(f"opencv_disparity: num_disparities {nd} must be below the width {w}")

    if method == "bm":
        bs = _block_size_bm(w)
        matcher = cv2.StereoBM_create(numDisparities=nd, blockSize=bs)
        matcher.setPreFilterType(cv2.STEREO_BM_PREFILTER_XSOBEL)
        matcher.setPreFilterSize(9)
        matcher.setPreFilterCap(31)
        matcher.setTextureThreshold(10)
        matcher.setUniquenessRatio(15)
        matcher.setSpeckleWindowSize(100)
        matcher.setSpeckleRange(32)  # StereoBM: in 1/16 px, so 2 px
        matcher.setDisp12MaxDiff(1)
        raw = matcher.compute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY),
                              cv2.cvtColor(right, cv2.COLOR_RGB2GRAY))
    else:
        bs = _block_size_sgbm(w)
        matcher = cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=nd, blockSize=bs,
            P1=8 * 3 * bs * bs, P2=32 * 3 * bs * bs, disp12MaxDiff=1, preFilterCap=63,
            uniquenessRatio=10, speckleWindowSize=100,
            speckleRange=2,  # StereoSGBM multiplies it by 16 itself: 2 px
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        raw = matcher.compute(left, right)
    # OpenCV returns 16 x disparity; (minDisparity - 1) * 16 = -16 marks "no estimate"
    disp = raw.astype(np.float32) / 16.0
    disp[raw < 0] = -1.0
    return disp
