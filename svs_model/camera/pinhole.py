"""Pinhole stereo camera: intrinsics of the left (reference) view plus the baseline, and the
numbers a real one can have."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from svs_model.errors import SVSError

# KITTI raw 2011_09_26 rectified camera 2 (shared/data/real/kitti_raw_calib): the default
# when a user gives no calibration. Values from P_rect_02; baseline = b3 - b2.
KITTI_SIZE_WH = (1242, 375)
KITTI_FX = 721.5377
KITTI_FY = 721.5377
KITTI_CX = 609.5593
KITTI_CY = 172.854
KITTI_BASELINE_M = 0.5327254
KITTI_CAMERA_HEIGHT_M = 1.65

# What a real pinhole stereo rig can have, generously: a focal length of 0.01 px is a
# field of view within a hair of 180 degrees, 1e7 px a 0.01-degree telescope; a baseline of
# 1 micrometre to 1000 km. Inside these, depth = fx * baseline / disparity and the
# back-projected points stay normal float32 numbers (--fx 1e-300 --baseline 1e-300 gave a
# depth of exactly 0 and a division warning).
FOCAL_RANGE_PX = (1e-2, 1e7)
BASELINE_RANGE_M = (1e-6, 1e6)
FOCAL_BASELINE_RANGE = (1e-2, 1e7)  # px m: the depth in metres at a disparity of 1 px
# The principal point of a real camera lies in its image (a crop can move it out): at most
# this many image widths / heights outside the image. --cx 1e300 made the canonical warp's
# shift overflow into NaN disparity.
PRINCIPAL_POINT_MARGIN = 4.0
PRINCIPAL_POINT_LIMIT_PX = 1e7  # without the image size: no image is 2e6 px wide
OPTION_NAMES = {"fx": "--fx", "fy": "--fy", "cx": "--cx", "cy": "--cy", "baseline_m": "--baseline"}


@dataclass(frozen=True)
class Camera:
    """Rectified stereo camera of the left view, OpenCV convention (x right, y down, z forward).

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (pixel centres at integer coordinates).
        baseline_m: distance between the two optical centres in metres (> 0).
        width, height: image size in pixels the intrinsics refer to.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    width: int
    height: int

    def resized(self, width: int, height: int) -> Camera:
        """Intrinsics after resizing the whole image to ``width`` x ``height``.

        Uses the pixel-centre convention: u' + 0.5 = (u + 0.5) * sx.
        """
        sx = width / self.width
        sy = height / self.height
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=int(width),
            height=int(height),
        )

    def cropped(self, left: int, top: int, width: int, height: int) -> Camera:
        """Intrinsics of the window [top:top+height, left:left+width]."""
        return replace(self, cx=self.cx - left, cy=self.cy - top, width=int(width), height=int(height))

    @property
    def focal_baseline(self) -> float:
        """fx * baseline in pixel-metres: depth_m = focal_baseline / disparity_px."""
        return self.fx * self.baseline_m

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("fx", "fy", "cx", "cy", "baseline_m", "width", "height")}

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        return cls(**{k: d[k] for k in ("fx", "fy", "cx", "cy", "baseline_m", "width", "height")})


def _number(value, name: str, where: str) -> float:
    """``value`` as a float; SVSError when it is none (a string, a 400-digit integer)."""
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        text = str(value) if len(str(value)) <= 20 else f"{str(value)[:20]}... ({len(str(value))} characters)"
        raise SVSError(f"{where}{name} must be a number, got {text}") from None


def check_camera(fx: float, baseline_m: float, fy: float | None = None, cx: float | None = None,
                 cy: float | None = None, width: int | None = None, height: int | None = None,
                 source: str = "", names: dict[str, str] | None = None) -> None:
    """Refuse camera numbers that would make depth NaN, inf or 0: fx, fy (px) and baseline_m
    (m) finite, positive and within ``FOCAL_RANGE_PX`` / ``BASELINE_RANGE_M``, fx x baseline_m
    within ``FOCAL_BASELINE_RANGE``; cx, cy (px)
    finite and, when the image size is given, at most ``PRINCIPAL_POINT_MARGIN`` image
    sizes outside the image; width, height (px) >= 1. The one camera check of the CLI options, the
    calibration files and the explorer (None: not given, not checked).

    source: what the numbers came from, the message's prefix (a file name; "" for options).
    names: how to call each number in the message, e.g. ``OPTION_NAMES`` (--fx, --baseline).
    Raises SVSError naming the number, its value and the allowed range.
    """
    names = names or {}
    where = f"{source}: " if source else ""
    for key, value, unit, (lo, hi) in (("fx", fx, "px", FOCAL_RANGE_PX), ("fy", fy, "px", FOCAL_RANGE_PX),
                                       ("baseline_m", baseline_m, "m", BASELINE_RANGE_M)):
        if value is None:
            continue
        name = names.get(key, key)
        v = _number(value, name, where)
        if not (math.isfinite(v) and v > 0):
            raise SVSError(f"{where}{name} must be a finite positive number, got {v:g}")
        if not lo <= v <= hi:
            what = "focal length" if unit == "px" else "baseline"
            effect = "round to 0" if v < lo else "overflow"
            raise SVSError(f"{where}{name} {v:g} {unit} is not a plausible {what} (expected "
                           f"{lo:g} to {hi:g} {unit}): depth and 3-D points would {effect}")
    if fx is not None and baseline_m is not None:
        product, (lo, hi) = _number(fx, "fx", where) * _number(baseline_m, "baseline", where), FOCAL_BASELINE_RANGE
        if not lo <= product <= hi:
            raise SVSError(f"{where}{names.get('fx', 'fx')} x {names.get('baseline_m', 'baseline')} = {product:g} "
                           f"px m is not plausible (expected {lo:g} to {hi:g}): depth at a disparity of 1 px "
                           f"would be {product:g} m")
    if (width is not None and width < 1) or (height is not None and height < 1):
        raise SVSError(f"{where}image size must be positive, got {width}x{height}")
    for key, value, size in (("cx", cx, width), ("cy", cy, height)):
        if value is None:
            continue
        v = _number(value, names.get(key, key), where)
        if not math.isfinite(v):
            raise SVSError(f"{where}{names.get(key, key)} must be finite, got {value}")
        if size is None and abs(v) > PRINCIPAL_POINT_LIMIT_PX:
            raise SVSError(f"{where}{names.get(key, key)} {v:g} px is not a plausible principal point "
                           f"(expected at most {PRINCIPAL_POINT_LIMIT_PX:g} px from the image's corner)")
        if size is not None and not -PRINCIPAL_POINT_MARGIN * size <= v <= (1 + PRINCIPAL_POINT_MARGIN) * size:
            lo, hi = -PRINCIPAL_POINT_MARGIN * size, (1 + PRINCIPAL_POINT_MARGIN) * size
            raise SVSError(f"{where}{names.get(key, key)} {v:g} px is not a plausible principal point "
                           f"for an image {size} px {'wide' if key == 'cx' else 'high'} (expected "
                           f"{lo:g} to {hi:g} px: at most {PRINCIPAL_POINT_MARGIN:g} image sizes outside it)")


def kitti_default_camera(width: int = KITTI_SIZE_WH[0], height: int = KITTI_SIZE_WH[1]) -> Camera:
    """KITTI's rectified left camera (2011_09_26) scaled to ``width`` x ``height``."""
    cam = Camera(KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY, KITTI_BASELINE_M, *KITTI_SIZE_WH)
    return cam if (width, height) == KITTI_SIZE_WH else cam.resized(width, height)
