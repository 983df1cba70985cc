"""Scene Flow (FlyingThings3D, Monkaa, Driving): PNG pairs with dense PFM disparity.

Layouts:
- the official one: root/frames_cleanpass/TRAIN/A/0000/{left,right}/0000.png with
  root/disparity/TRAIN/A/0000/left/0000.pfm (any depth of folders between the two roots);
- one folder per pair: root/<pair>/{left.png, right.png, disp_left.pfm[, occ_left.png]}.

The camera is FlyingThings3D's (fx = fy = 1050 px, principal point at the centre, baseline
1 scene unit) unless root/camera.json exists (SVS-Synth writes its own camera there)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_model.data.calib import read_camera_json
from svs_model.data.checks import check_index, check_size, read_rectified_pair
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.io_utils import read_pfm

FLYINGTHINGS_FOCAL_PX = 1050.0
FLYINGTHINGS_BASELINE = 1.0


def flyingthings_camera(width: int, height: int) -> Camera:
    """FlyingThings3D's virtual camera (the baseline is 1 scene unit, not metres)."""
    return Camera(fx=FLYINGTHINGS_FOCAL_PX, fy=FLYINGTHINGS_FOCAL_PX, cx=(width - 1) / 2,
                  cy=(height - 1) / 2, baseline_m=FLYINGTHINGS_BASELINE, width=width, height=height)


@dataclass(frozen=True)
class SceneFlowPair:
    pair_id: str
    left: Path
    right: Path
    disparity: Path | None
    occlusion: Path | None


def _official_pairs(root: Path, pass_name: str, subset: str | None) -> list[SceneFlowPair]:
    frames_root = root / f"frames_{pass_name}"
    pairs = []
    for left in sorted(frames_root.rglob("left/*.png")):
        rel = left.relative_to(frames_root)
        if subset is not None and subset not in rel.parts:
            continue
        right = frames_root / Path(*rel.parts[:-2]) / "right" / rel.name
        disp = root / "disparity" / rel.with_suffix(".pfm")
        pair_id = "/".join((*rel.parts[:-2], rel.stem))
        pairs.append(SceneFlowPair(pair_id, left, right, disp if disp.is_file() else None, None))
    return pairs


def _folder_pair(folder: Path, pair_id: str) -> SceneFlowPair:
    disp, occ = folder / "disp_left.pfm", folder / "occ_left.png"
    return SceneFlowPair(pair_id, folder / "left.png", folder / "right.png",
                         disp if disp.is_file() else None, occ if occ.is_file() else None)


def find_sceneflow_pairs(root: Path, pass_name: str = "cleanpass",
                         subset: str | None = None) -> list[SceneFlowPair]:
    """Pairs under ``root`` in either layout. ``subset`` ("TRAIN", "TEST") filters the official one."""
    if (root / f"frames_{pass_name}").is_dir():
        return _official_pairs(root, pass_name, subset)
    if (root / "left.png").is_file():
        return [_folder_pair(root, root.name)]
    return [_folder_pair(sub, sub.name) for sub in sorted(p for p in root.iterdir() if p.is_dir())
            if (sub / "left.png").is_file()]


class SceneFlowDataset:
    """Scene Flow pairs: left/right (H, W, 3) uint8, disparity_px (H, W) float32 (dense;
    ``valid`` = finite and > 0), noc_mask from occ_left.png when present, camera."""

    def __init__(self, root: str | os.PathLike, pass_name: str = "cleanpass",
                 subset: str | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise SVSError(f"{self.root}: Scene Flow folder not found")
        self.pairs = find_sceneflow_pairs(self.root, pass_name, subset)
        if not self.pairs:
            raise SVSError(f"{self.root}: no Scene Flow pairs (frames_{pass_name}/**/left/*.png or "
                           "*/left.png) found")
        self.ids = [f"sceneflow/{p.pair_id}" for p in self.pairs]
        camera_json = self.root / "camera.json"
        self._camera = read_camera_json(camera_json) if camera_json.is_file() else None

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> StereoSample:
        p = self.pairs[check_index(index, len(self))]
        left, right = read_rectified_pair(p.left, p.right)
        h, w = left.shape[:2]
        if self._camera is not None:
            camera = self._camera
            if (camera.width, camera.height) != (w, h):
                camera = camera.resized(w, h)
            source = "camera.json"
        else:
            camera, source = flyingthings_camera(w, h), "flyingthings_default"
        sample = StereoSample(left=left, right=right, camera=camera, source_id=self.ids[index],
                              meta={"dataset": "sceneflow", "left_path": str(p.left),
                                    "camera_source": source})
        if p.disparity is not None:
            disp = read_pfm(p.disparity)
            if disp.ndim == 3:
                disp = disp[:, :, 0]
            check_size(p.disparity, disp, w, h)
            valid = np.isfinite(disp) & (disp > 0)
            sample.disparity_px = np.where(valid, disp, 0).astype(np.float32)
            sample.valid = valid
        if p.occlusion is not None:
            import cv2

            occ = cv2.imread(str(p.occlusion), cv2.IMREAD_GRAYSCALE)
            if occ is None:
                raise SVSError(f"{p.occlusion}: cannot decode occlusion mask")
            check_size(p.occlusion, occ, w, h)
            sample.noc_mask = occ == 0  # 255 = occluded in the right view
        return sample
