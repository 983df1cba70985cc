"""One canonical camera for mono depth (docs/camera.md, "The canonical camera").

A mono network's disparity means something only for one camera: the same car is 20 px
wide through a 372 px lens and 31 px wide through a 645 px one. So the networks of a
canonical preset train and run in one camera: every image is rescaled so that its focal
length equals the canonical focal, and shifted so that its principal point lands on the
canonical principal point (crop or pad with zeros); the view synthesis network renders the
right view of the canonical baseline. The prediction is mapped back to the input's pixels,
and to metres with the input's own camera:

    x_frame = sx * x + tx,  sx = fx_canonical / fx,  tx = cx_canonical + pad_left - sx * cx
    depth_m = fx_canonical * B_net / disparity_frame_px
    disparity_input_px = fx * B / depth_m = disparity_frame_px / sx * B / B_net

(``B_net`` is the canonical baseline for mono predictions, the pair's own baseline for
stereo on a real right view.) The canonical camera is KITTI's rectified left camera scaled
to the network width, so KITTI frames pass through almost unchanged. At inference the frame
grows past the canonical window by whole multiples of 64 px (the SMN's stride) where the
input reaches beyond it, so a wide photo keeps all its pixels and the stride grid stays put.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from svs_model.camera import KITTI_BASELINE_M, KITTI_CX, KITTI_CY, KITTI_FX, KITTI_SIZE_WH, Camera
from svs_model.camera import (
    assumed_camera as assumed_camera,  # its old home: callers may import it here
)
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError

FRAME_MULTIPLE = 64  # the SMN's total stride: frames grow in whole strides
# Input pixels allowed to fall outside the frame before it grows (they get the nearest
# prediction): one KITTI row past the 640x192 window does not cost 64 more rows.
LOSS_TOLERANCE_PX = 4.0
MAX_FRAME_FACTOR = 3  # at most 3x the window per side: a bound on memory for odd cameras
CANONICAL_BASELINE_M = KITTI_BASELINE_M


def canonical_camera(width: int, height: int) -> Camera:
    """KITTI's rectified left camera (2011_09_26) scaled to ``width`` px wide, its top
    ``height`` rows: square pixels, the canonical baseline KITTI's."""
    s = width / KITTI_SIZE_WH[0]
    f = KITTI_FX * s
    return Camera(fx=f, fy=f, cx=(KITTI_CX + 0.5) * s - 0.5, cy=(KITTI_CY + 0.5) * s - 0.5,
                  baseline_m=CANONICAL_BASELINE_M, width=int(width), height=int(height))


@dataclass(frozen=True)
class CanonicalWarp:
    """The map from an input image's pixels to the network's frame: ``x_f = sx * x + tx``,
    ``y_f = sy * y + ty`` (pixel centres at integers). frame_wh: the frame's size;
    window_xy: where the canonical window's top-left sits in the frame; input_wh: the
    input's size."""

    sx: float
    sy: float
    tx: float
    ty: float
    frame_wh: tuple[int, int]
    window_xy: tuple[int, int]
    input_wh: tuple[int, int]

    @property
    def matrix(self) -> np.ndarray:
        """(2, 3) float64 affine matrix input -> frame (OpenCV's warpAffine form)."""
        return np.array([[self.sx, 0.0, self.tx], [0.0, self.sy, self.ty]])

    def scaled(self, factor: float) -> CanonicalWarp:
        """The same warp into the frame resized by ``factor`` (e.g. 0.5: the VSN's frame)."""
        fw, fh = self.frame_wh
        return replace(self, sx=self.sx * factor, sy=self.sy * factor,
                       tx=(self.tx + 0.5) * factor - 0.5, ty=(self.ty + 0.5) * factor - 0.5,
                       frame_wh=(round(fw * factor), round(fh * factor)),
                       window_xy=(round(self.window_xy[0] * factor), round(self.window_xy[1] * factor)))


def _grow(lost_px: float, multiple: int, limit: int) -> int:
    """Pixels to add on one side so at most LOSS_TOLERANCE_PX of the input stays outside."""
    if lost_px <= LOSS_TOLERANCE_PX:
        return 0
    return min(limit, multiple * math.ceil((lost_px - LOSS_TOLERANCE_PX) / multiple))


def canonical_warp(camera: Camera, canonical: Camera, extend: bool = False,
                   multiple: int = FRAME_MULTIPLE) -> CanonicalWarp:
    """The warp of an image taken with ``camera`` into ``canonical``'s window (``extend``:
    grown by whole ``multiple`` s, up to MAX_FRAME_FACTOR x the window per side, to cover the
    whole input)."""
    if not (camera.fx > 0 and camera.fy > 0 and math.isfinite(camera.fx) and math.isfinite(camera.fy)):
        raise SVSError(f"canonical camera: focal lengths must be finite and > 0, got {camera.fx}, {camera.fy}")
    w, h = camera.width, camera.height
    sx, sy = canonical.fx / camera.fx, canonical.fy / camera.fy
    tx, ty = canonical.cx - sx * camera.cx, canonical.cy - sy * camera.cy
    cw, ch = canonical.width, canonical.height
    left = right = top = bottom = 0
    if extend:
        # the input's outer pixel edges (-0.5 .. w - 0.5) in window coordinates
        x0, x1 = tx - 0.5 * sx, tx + (w - 0.5) * sx
        y0, y1 = ty - 0.5 * sy, ty + (h - 0.5) * sy
        limit_x, limit_y = MAX_FRAME_FACTOR * cw, MAX_FRAME_FACTOR * ch
        left, right = _grow(-0.5 - x0, multiple, limit_x), _grow(x1 - (cw - 0.5), multiple, limit_x)
        top, bottom = _grow(-0.5 - y0, multiple, limit_y), _grow(y1 - (ch - 0.5), multiple, limit_y)
    return CanonicalWarp(sx=sx, sy=sy, tx=tx + left, ty=ty + top, frame_wh=(cw + left + right, ch + top + bottom),
                         window_xy=(left, top), input_wh=(w, h))


def warp_image(image: np.ndarray, warp: CanonicalWarp) -> np.ndarray:
    """(H, W, C) uint8 input -> (h_f, w_f, C) uint8 frame, zeros outside the input.

    Shrinking goes through an area resize first (no aliasing), then the small remaining
    affine step with bilinear sampling."""
    h, w = image.shape[:2]
    if (w, h) != warp.input_wh:
        raise SVSError(f"canonical warp: image is {w}x{h}, the warp was made for {warp.input_wh[0]}x{warp.input_wh[1]}")
    src, m = image, warp.matrix
    if warp.sx < 0.9 or warp.sy < 0.9:
        rw, rh = max(1, round(w * warp.sx)), max(1, round(h * warp.sy))
        src = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA)
        ax, ay = rw / w, rh / h  # x = (x_r + 0.5) / ax - 0.5
        m = np.array([[warp.sx / ax, 0.0, warp.tx + warp.sx * (0.5 / ax - 0.5)],
                      [0.0, warp.sy / ay, warp.ty + warp.sy * (0.5 / ay - 0.5)]])
    out = cv2.warpAffine(src, m, warp.frame_wh, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)
    return out.reshape(warp.frame_wh[1], warp.frame_wh[0], *image.shape[2:])


def warp_nearest(a: np.ndarray, warp: CanonicalWarp) -> np.ndarray:
    """A label map (H, W) of any dtype -> (h_f, w_f), nearest sample, 0 / False outside."""
    dtype = a.dtype
    src = a.astype(np.uint8) if dtype == np.bool_ else a
    out = cv2.warpAffine(src, warp.matrix, warp.frame_wh, flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool) if dtype == np.bool_ else out


def coverage(warp: CanonicalWarp) -> np.ndarray:
    """(h_f, w_f) bool: frame pixels that hold input content (not padding)."""
    w, h = warp.input_wh
    return warp_nearest(np.ones((h, w), bool), warp)


def unwarp_map(frame_map: np.ndarray, warp: CanonicalWarp, linear: bool = True) -> np.ndarray:
    """(h_f, w_f) frame map -> (H, W) at the input's pixels (bilinear or nearest); input
    pixels past the frame take the nearest frame value."""
    fw, fh = warp.frame_wh
    if frame_map.shape[:2] != (fh, fw):
        raise SVSError(f"canonical warp: map is {frame_map.shape[1]}x{frame_map.shape[0]}, the frame {fw}x{fh}")
    flags = (cv2.INTER_LINEAR if linear else cv2.INTER_NEAREST) | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(np.ascontiguousarray(frame_map), warp.matrix, warp.input_wh, flags=flags,
                          borderMode=cv2.BORDER_REPLICATE)


def canonical_sample(sample: StereoSample, canonical: Camera) -> StereoSample:
    """A training sample seen through ``canonical`` (window size, no growth): both views
    warped, every label map warped nearest (disparities x sx: pixels of the frame, still for
    the pair's own baseline), the camera the canonical intrinsics with the pair's baseline.
    ``meta["coverage"]``: (h, w) bool, where the frame holds the input."""
    if sample.camera is None:
        raise SVSError(f"{sample.source_id or 'sample'}: a canonical-camera stage needs the pair's camera")
    cam = sample.camera
    if (cam.width, cam.height) != sample.size_wh:
        cam = cam.resized(*sample.size_wh)
    warp = canonical_warp(cam, canonical)
    out = replace(sample, left=warp_image(sample.left, warp),
                  right=None if sample.right is None else warp_image(sample.right, warp),
                  camera=replace(canonical, baseline_m=cam.baseline_m),
                  meta={**sample.meta, "coverage": coverage(warp), "canonical_scale": warp.sx})
    for name in ("disparity_px", "disparity_right_px", "valid", "depth_m", "noc_mask", "obj_map"):
        a = getattr(sample, name)
        if a is not None:
            a = warp_nearest(a, warp)
            setattr(out, name, a * np.float32(warp.sx) if name.startswith("disparity") else a)
    if out.valid is None and out.disparity_px is not None:
        out.valid = out.disparity_px > 0
    return out
