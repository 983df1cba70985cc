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
from svs_model.geometry import resize_rgb

FRAME_MULTIPLE = 64  # the SMN's total stride: frames grow in whole strides
# Input pixels allowed to fall outside the frame before it grows (they get the nearest
# prediction): one KITTI row past the 640x192 window does not cost 64 more rows.
LOSS_TOLERANCE_PX = 4.0
MAX_FRAME_FACTOR = 3  # at most 3x the window per side: a bound on memory for odd cameras
# Cameras the canonical frame cannot serve (docs/camera.md, "Cameras refused"): --fx 1 put
# 0.01 % of a photo into a 4480x1344 frame (1.6 GB, 40 s), --fx 1e6 shrank it below a pixel.
MIN_KEPT_SHARE = 0.5        # at least half of the photo's area must land inside the frame
MIN_FOOTPRINT_PX = 32       # and span at least this many frame pixels each way (check_image's minimum)
MAX_FRAME_PIXELS = 4_000_000  # the SMN frame's area: about 16 times a 640x192 window's memory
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
    def is_resize(self) -> bool:
        """True when the warp is a plain resize of the whole input onto the whole frame
        (scale, no shift beyond the pixel-centre convention)."""
        (w, h), (fw, fh) = self.input_wh, self.frame_wh
        return (self.window_xy == (0, 0) and math.isclose(self.sx * w, fw) and math.isclose(self.sy * h, fh)
                and math.isclose(self.tx, 0.5 * self.sx - 0.5, abs_tol=1e-9)
                and math.isclose(self.ty, 0.5 * self.sy - 0.5, abs_tol=1e-9))

    def kept_share(self) -> float:
        """Fraction (0..1) of the input's area that lands inside the frame."""
        (w, h), (fw, fh) = self.input_wh, self.frame_wh
        x0, x1 = self.tx - 0.5 * self.sx, self.tx + (w - 0.5) * self.sx
        y0, y1 = self.ty - 0.5 * self.sy, self.ty + (h - 0.5) * self.sy
        kept_x = max(0.0, min(x1, fw - 0.5) - max(x0, -0.5)) / (x1 - x0)
        kept_y = max(0.0, min(y1, fh - 0.5) - max(y0, -0.5)) / (y1 - y0)
        return kept_x * kept_y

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
    if not math.isfinite(lost_px):  # math.ceil(inf) raises OverflowError
        return limit
    return min(limit, multiple * math.ceil((lost_px - LOSS_TOLERANCE_PX) / multiple))


def resize_warp(input_wh: tuple[int, int], frame_wh: tuple[int, int]) -> CanonicalWarp:
    """The whole ``input_wh`` image resized onto the whole ``frame_wh`` frame (the ``tiny``
    presets' warp): ``x_f + 0.5 = (x + 0.5) * fw / w``."""
    (w, h), (fw, fh) = input_wh, frame_wh
    sx, sy = fw / w, fh / h
    return CanonicalWarp(sx=sx, sy=sy, tx=0.5 * sx - 0.5, ty=0.5 * sy - 0.5, frame_wh=(int(fw), int(fh)),
                         window_xy=(0, 0), input_wh=(int(w), int(h)))


def check_warp(warp: CanonicalWarp, what: str = "camera") -> CanonicalWarp:
    """Refuse a warp the networks cannot use: less than ``MIN_KEPT_SHARE`` of the input in
    the frame, a footprint under ``MIN_FOOTPRINT_PX`` a side, or a frame above
    ``MAX_FRAME_PIXELS``. SVSError naming ``what`` and the numbers; returns ``warp``."""
    (w, h), (fw, fh) = warp.input_wh, warp.frame_wh
    values = (warp.sx, warp.sy, warp.tx, warp.ty)
    if not all(math.isfinite(v) for v in values) or warp.sx <= 0 or warp.sy <= 0:
        raise SVSError(f"{what}: the canonical warp is not finite (scale {warp.sx:g} x {warp.sy:g})")
    foot_w, foot_h = w * warp.sx, h * warp.sy
    share = warp.kept_share()
    hint = "check fx, fy, cx, cy (pixels of the image as given)"
    if foot_w < MIN_FOOTPRINT_PX or foot_h < MIN_FOOTPRINT_PX:
        raise SVSError(f"{what}: the photo would shrink to {foot_w:.3g}x{foot_h:.3g} px in the network's "
                       f"canonical frame (at least {MIN_FOOTPRINT_PX} px a side needed): {hint}")
    if share < MIN_KEPT_SHARE:
        raise SVSError(f"{what}: only {100 * share:.3g} % of the photo would reach the network's canonical "
                       f"frame (at least {100 * MIN_KEPT_SHARE:g} % needed): {hint}")
    if fw * fh > MAX_FRAME_PIXELS:
        raise SVSError(f"{what}: the canonical frame would be {fw}x{fh} px, above the "
                       f"{MAX_FRAME_PIXELS / 1e6:g} MP bound: {hint}")
    return warp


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
    if not all(math.isfinite(v) for v in (sx, sy, tx, ty)):
        raise SVSError(f"canonical camera: the warp of fx {camera.fx:g}, cx {camera.cx:g}, cy {camera.cy:g} "
                       "is not finite")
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
    if warp.is_resize:  # cv2.resize is this map exactly (area filter when shrinking)
        return resize_rgb(image, *warp.frame_wh)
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


def unwarp_map(frame_map: np.ndarray, warp: CanonicalWarp, linear: bool = False) -> np.ndarray:
    """(h_f, w_f) frame map -> (H, W) at the input's pixels, nearest (the protocol's
    interpolation, docs/method.md) or bilinear; input pixels past the frame take the
    nearest frame value. A plain resize is ``cv2.resize`` (INTER_NEAREST_EXACT: pixel
    centres, as ``geometry.resize_disparity``)."""
    fw, fh = warp.frame_wh
    if frame_map.shape[:2] != (fh, fw):
        raise SVSError(f"canonical warp: map is {frame_map.shape[1]}x{frame_map.shape[0]}, the frame {fw}x{fh}")
    if warp.is_resize:
        return cv2.resize(np.ascontiguousarray(frame_map), warp.input_wh,
                          interpolation=cv2.INTER_LINEAR if linear else cv2.INTER_NEAREST_EXACT)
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
