"""Pinhole stereo camera: intrinsics of the left (reference) view plus the baseline."""

from __future__ import annotations

from dataclasses import dataclass, replace

# KITTI raw 2011_09_26 rectified camera 2 (shared/data/real/kitti_raw_calib): the default
# when a user gives no calibration. Values from P_rect_02; baseline = b3 - b2.
KITTI_SIZE_WH = (1242, 375)
KITTI_FX = 721.5377
KITTI_FY = 721.5377
KITTI_CX = 609.5593
KITTI_CY = 172.854
KITTI_BASELINE_M = 0.5327254
KITTI_CAMERA_HEIGHT_M = 1.65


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


def kitti_default_camera(width: int = KITTI_SIZE_WH[0], height: int = KITTI_SIZE_WH[1]) -> Camera:
    """KITTI's rectified left camera (2011_09_26) scaled to ``width`` x ``height``."""
    cam = Camera(KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY, KITTI_BASELINE_M, *KITTI_SIZE_WH)
    return cam if (width, height) == KITTI_SIZE_WH else cam.resized(width, height)
