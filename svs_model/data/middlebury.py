"""Middlebury 2014 scenes: root/<Scene>/{im0.png, im1.png, disp0GT.pfm, calib.txt[, mask0nocc.png]}
(or root itself is one scene). disp0GT holds inf where the disparity is unknown; depth is
baseline * f / (d + doffs) (doffs: the principal points' x offset, in calib.txt)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from svs_model.camera import Camera
from svs_model.data.calib import read_middlebury_calib
from svs_model.data.checks import check_index, check_size, read_rectified_pair
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.io_utils import read_pfm


def middlebury_depth(disparity_px: np.ndarray, valid: np.ndarray, focal_px: float,
                     baseline_m: float, doffs_px: float) -> np.ndarray:
    """(H, W) float32 depth in metres = baseline * f / (d + doffs), 0 where not valid."""
    d = np.asarray(disparity_px, dtype=np.float64) + doffs_px
    ok = valid & (d > 0)
    depth = np.zeros(d.shape)
    depth[ok] = baseline_m * focal_px / d[ok]
    return depth.astype(np.float32)


class MiddleburyDataset:
    """Middlebury 2014 scenes: left/right uint8, disparity_px (0 and not ``valid`` where the
    file says inf), depth_m, noc_mask (mask0nocc == 255) and camera from calib.txt
    (``meta["doffs"]``: depth needs d + doffs, not the camera's fx * B / d alone)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        if not self.root.is_dir():
            raise SVSError(f"{self.root}: Middlebury folder not found")
        if (self.root / "im0.png").is_file():
            self.scenes = [self.root]
        else:
            self.scenes = [p for p in sorted(self.root.iterdir()) if (p / "im0.png").is_file()]
        if not self.scenes:
            raise SVSError(f"{self.root}: no Middlebury scenes (*/im0.png) found")
        self.ids = [f"middlebury/{p.name}" for p in self.scenes]

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> StereoSample:
        scene = self.scenes[check_index(index, len(self))]
        left, right = read_rectified_pair(scene / "im0.png", scene / "im1.png")
        h, w = left.shape[:2]
        calib_path = scene / "calib.txt"
        calib = read_middlebury_calib(calib_path)
        if (calib["width"], calib["height"]) != (w, h):
            raise SVSError(f"{calib_path}: calibration is for {calib['width']}x{calib['height']}, "
                           f"the images are {w}x{h}")
        k = calib["cam0"]
        camera = Camera(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                        baseline_m=calib["baseline_m"], width=w, height=h)
        sample = StereoSample(left=left, right=right, camera=camera, source_id=self.ids[index],
                              meta={"dataset": "middlebury", "left_path": str(scene / "im0.png"),
                                    "camera_source": "calib", "doffs": calib["doffs"],
                                    "ndisp": calib["ndisp"]})
        disp_path = scene / "disp0GT.pfm"
        if disp_path.is_file():
            disp = read_pfm(disp_path)
            if disp.ndim == 3:
                disp = disp[:, :, 0]
            check_size(disp_path, disp, w, h)
            valid = np.isfinite(disp) & (disp > 0)
            sample.disparity_px = np.where(valid, disp, 0).astype(np.float32)
            sample.valid = valid
            sample.depth_m = middlebury_depth(disp, valid, camera.fx, camera.baseline_m,
                                              calib["doffs"])
        mask_path = scene / "mask0nocc.png"
        if mask_path.is_file():
            mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
            if mask is None:
                raise SVSError(f"{mask_path}: cannot decode mask")
            check_size(mask_path, mask, w, h)
            sample.noc_mask = mask == 255  # 128 = occluded, 0 = unknown
        return sample
