"""Proxy disparity labels from classic stereo, for real pairs without ground truth.

OpenCV SGBM with a left-right consistency check and speckle filtering, as in Tonioni et
al. 2017 ("Unsupervised adaptation for deep stereo") and Watson et al. 2019 ("Depth
Hints"): a pixel is kept only where the left and right disparity maps agree within
``lr_tolerance_px``; the rest is invalid (sparse ground truth).

Labels are computed once per pair at a working width (the SMN's input width by default,
where the networks are trained) and cached on disk as ``.npz`` keyed by the pair's bytes
and the parameters; a cache entry that cannot be read or does not match is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.io_utils import atomic_path

PROXY_CACHE_VERSION = 1


@dataclass(frozen=True)
class ProxyOptions:
    """SGBM proxy parameters. work_width: width the pair is matched at (px);
    num_disparities: SGBM's range at that width (multiple of 16); lr_tolerance_px: the
    largest left-right disagreement kept; speckle_*: OpenCV's speckle filter."""

    work_width: int = 640
    num_disparities: int = 64
    block_size: int = 5
    lr_tolerance_px: float = 1.0
    speckle_window: int = 100
    speckle_range: int = 2
    min_disparity_px: float = 1.0


def _sgbm(num_disparities: int, block_size: int, speckle_window: int, speckle_range: int):
    channels = 3
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disparities, blockSize=block_size,
        P1=8 * channels * block_size ** 2, P2=32 * channels * block_size ** 2,
        disp12MaxDiff=-1, uniquenessRatio=10, speckleWindowSize=speckle_window,
        speckleRange=speckle_range, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def lr_consistent(disp_left: np.ndarray, disp_right: np.ndarray, tolerance_px: float) -> np.ndarray:
    """(H, W) bool: where the left disparity d at x agrees with the right disparity at
    x - d within ``tolerance_px`` (both (H, W) px, invalid <= 0)."""
    h, w = disp_left.shape
    xs = np.arange(w, dtype=np.float32)[None].repeat(h, 0)
    xr = np.round(xs - disp_left).astype(np.int64)
    inside = (xr >= 0) & (disp_left > 0)
    rows = np.arange(h)[:, None].repeat(w, 1)
    d_r = np.where(inside, disp_right[rows, np.clip(xr, 0, w - 1)], -1.0)
    return inside & (d_r > 0) & (np.abs(disp_left - d_r) <= tolerance_px)


def sgbm_proxy(left_rgb: np.ndarray, right_rgb: np.ndarray,
               options: ProxyOptions = ProxyOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Sparse proxy disparity of a rectified pair.

    Args:
        left_rgb, right_rgb: (H, W, 3) uint8.
    Returns:
        disparity_px (H, W) float32 in pixels of the input image (0 where invalid) and
        valid (H, W) bool.
    """
    if left_rgb.shape != right_rgb.shape:
        raise SVSError(f"proxy labels: left {left_rgb.shape} and right {right_rgb.shape} differ")
    h, w = left_rgb.shape[:2]
    ww = min(options.work_width, w)
    wh = max(16, round(h * ww / w))
    small_l = cv2.resize(left_rgb, (ww, wh), interpolation=cv2.INTER_AREA)
    small_r = cv2.resize(right_rgb, (ww, wh), interpolation=cv2.INTER_AREA)
    sgbm = _sgbm(options.num_disparities, options.block_size, options.speckle_window, options.speckle_range)
    disp_l = sgbm.compute(small_l[..., ::-1], small_r[..., ::-1]).astype(np.float32) / 16.0
    # The right view's disparity: match the mirrored pair, then mirror back.
    disp_r = sgbm.compute(np.ascontiguousarray(small_r[:, ::-1, ::-1]),
                          np.ascontiguousarray(small_l[:, ::-1, ::-1])).astype(np.float32)[:, ::-1] / 16.0
    valid = lr_consistent(disp_l, np.ascontiguousarray(disp_r), options.lr_tolerance_px)
    valid &= disp_l >= options.min_disparity_px
    # Nearest upsampling keeps the map sparse; values scale with the width.
    disp_full = cv2.resize(np.where(valid, disp_l, 0).astype(np.float32), (w, h),
                           interpolation=cv2.INTER_NEAREST_EXACT) * np.float32(w / ww)
    valid_full = cv2.resize(valid.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST_EXACT) > 0
    return np.where(valid_full, disp_full, 0).astype(np.float32), valid_full


def _cache_key(left: np.ndarray, right: np.ndarray, options: ProxyOptions) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"v": PROXY_CACHE_VERSION, **asdict(options)}, sort_keys=True).encode())
    for a in (left, right):
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:32]


def cached_proxy(left: np.ndarray, right: np.ndarray, cache_dir: Path | None,
                 options: ProxyOptions = ProxyOptions()) -> tuple[np.ndarray, np.ndarray]:
    """``sgbm_proxy`` through an on-disk cache (None: no cache). An entry that cannot be
    read, or whose shape does not match the pair, is recomputed and rewritten."""
    if cache_dir is None:
        return sgbm_proxy(left, right, options)
    path = Path(cache_dir) / f"{_cache_key(left, right, options)}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                disp, valid = z["disparity_px"].astype(np.float32), z["valid"].astype(bool)
            if disp.shape == left.shape[:2] and valid.shape == disp.shape and np.isfinite(disp).all():
                return disp, valid
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error):
            pass  # corrupt entry (a truncated .npz is a BadZipFile): rebuilt below
    disp, valid = sgbm_proxy(left, right, options)
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, disparity_px=disp.astype(np.float16), valid=valid)
    return disp.astype(np.float16).astype(np.float32), valid


class ProxyLabelledSource:
    """A source of pairs without GT, with SGBM proxy labels as sparse ``disparity_px`` /
    ``valid`` (``meta["gt"] = "sgbm-proxy"``). A sample that already carries labels (a
    teacher's, ``TeacherLabelledSource``) passes through: SGBM is the fallback."""

    def __init__(self, source, cache_dir: Path | None, options: ProxyOptions = ProxyOptions()):
        self.source, self.cache_dir, self.options = source, cache_dir, options
        self.ids = list(source.ids)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> StereoSample:
        s = self.source[index]
        if s.disparity_px is not None:
            return s
        if s.right is None:
            raise SVSError(f"{s.source_id or index}: proxy labels need a right view")
        disp, valid = cached_proxy(s.left, s.right, self.cache_dir, self.options)
        return replace(s, disparity_px=disp, valid=valid, meta={**s.meta, "gt": "sgbm-proxy"})
