"""The one record every reader returns, so later stages speak one language."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from svs_model.camera import Camera


@dataclass
class StereoSample:
    """One rectified stereo frame with whatever ground truth its dataset has.

    Attributes:
        left: (H, W, 3) uint8 RGB, the reference view.
        right: (H, W, 3) uint8 RGB or None.
        disparity_px: (H, W) float32 left-view disparity in pixels of this image, or None.
            Invalid pixels hold 0 and are False in ``valid``.
        valid: (H, W) bool mask of ``disparity_px`` (or of ``depth_m`` when only depth exists).
        depth_m: (H, W) float32 depth in metres (camera z), 0 = no measurement, or None.
        noc_mask: (H, W) bool, True where the pixel is visible in both views, or None.
        obj_map: (H, W) uint8, 0 = background, > 0 = foreground object (KITTI 2015), or None.
        disparity_right_px: (H, W) float32 disparity of the right view (x_left = x_right + d),
            0 = none, or None; a teacher's second map, which flip-and-swap turns into the
            mirrored pair's left-view labels.
        camera: the left camera and baseline, or None when the dataset has no calibration.
        source_id: a stable id, e.g. ``kitti2015/000000_10`` or ``2011_09_26_drive_0002/0000000069``.
        meta: free-form extras (dataset name, paths).
    """

    left: np.ndarray
    right: np.ndarray | None = None
    disparity_px: np.ndarray | None = None
    valid: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    noc_mask: np.ndarray | None = None
    obj_map: np.ndarray | None = None
    disparity_right_px: np.ndarray | None = None
    camera: Camera | None = None
    source_id: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def size_wh(self) -> tuple[int, int]:
        return int(self.left.shape[1]), int(self.left.shape[0])
