"""KITTI stereo benchmarks: 2015 (image_2/3, disp_occ_0, disp_noc_0, obj_map) and 2012
(colored_0/1, disp_occ, disp_noc), in two layouts:

- standard: root[/training]/image_2/000000_10.png, root[/training]/disp_occ_0/000000_10.png, ...
  with the camera from training/calib_cam_to_cam/000000.txt (2015) or calib/000000.txt (2012);
- per frame: root/000000_10/{image_2,image_3,disp_occ_0,...}.png (optional calib.txt or
  calib_cam_to_cam.txt, and velodyne.bin -> depth_m from the scan).

Disparity PNGs are 16-bit, value / 256 px, 0 = invalid. Without a calibration file the
camera is KITTI's default scaled to the image, flagged in ``meta["camera_source"]``."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import kitti_default_camera
from svs_model.data.calib import camera_from_calib, read_key_values, read_kitti_object_calib
from svs_model.data.checks import check_index, check_size, read_rectified_pair
from svs_model.data.kitti_raw import GT_DEPTH_AXES, read_velodyne, velodyne_depth
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.geometry import depth_to_disparity
from svs_model.io_utils import read_kitti_disparity

# (left, right, disp_occ, disp_noc, obj_map) names per benchmark
NAMES = {
    "kitti2015": ("image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map"),
    "kitti2012": ("colored_0", "colored_1", "disp_occ", "disp_noc", None),
}


@dataclass(frozen=True)
class KittiFrame:
    """Where one frame's files are (None = absent)."""

    frame: str
    dataset: str
    left: Path
    right: Path
    disp_occ: Path | None
    disp_noc: Path | None
    obj_map: Path | None
    calib: Path | None
    velodyne: Path | None


def _existing(p: Path) -> Path | None:
    return p if p.is_file() else None


def _standard_frames(base: Path, dataset: str) -> list[KittiFrame]:
    left_dir, right_dir, occ_dir, noc_dir, obj_dir = NAMES[dataset]
    names = sorted(p.name for p in (base / left_dir).glob("*.png"))
    if any(n.endswith("_10.png") for n in names):  # *_11 frames have no ground truth
        names = [n for n in names if n.endswith("_10.png")]
    frames = []
    for name in names:
        stem = Path(name).stem
        index = stem.split("_")[0]
        calib = (_existing(base / "calib_cam_to_cam" / f"{index}.txt")
                 or _existing(base / "calib" / f"{index}.txt")
                 or _existing(base / "calib" / f"{stem}.txt"))
        frames.append(KittiFrame(
            frame=stem, dataset=dataset, left=base / left_dir / name, right=base / right_dir / name,
            disp_occ=_existing(base / occ_dir / name), disp_noc=_existing(base / noc_dir / name),
            obj_map=_existing(base / obj_dir / name) if obj_dir else None, calib=calib,
            velodyne=_existing(base / "velodyne" / f"{stem}.bin")))
    return frames


def _per_frame(folder: Path, dataset: str) -> KittiFrame:
    left, right, occ, noc, obj = NAMES[dataset]
    return KittiFrame(
        frame=folder.name, dataset=dataset, left=folder / f"{left}.png", right=folder / f"{right}.png",
        disp_occ=_existing(folder / f"{occ}.png"), disp_noc=_existing(folder / f"{noc}.png"),
        obj_map=_existing(folder / f"{obj}.png") if obj else None,
        calib=_existing(folder / "calib_cam_to_cam.txt") or _existing(folder / "calib.txt"),
        velodyne=_existing(folder / "velodyne.bin"))


def _frame_dataset(folder: Path) -> str | None:
    for dataset, names in NAMES.items():
        if (folder / f"{names[0]}.png").is_file():
            return dataset
    return None


def _dataset_name(f: KittiFrame) -> str:
    # image_2 frames without stereo GT but with a scan are KITTI object / raw frames
    if f.dataset == "kitti2015" and f.disp_occ is None and f.velodyne is not None:
        return "kitti_object"
    return f.dataset


def find_kitti_frames(root: Path, split: str = "training") -> list[KittiFrame]:
    """Every frame under ``root`` in either layout, sorted by id."""
    for base in (root / split, root):
        for dataset, names in NAMES.items():
            if (base / names[0]).is_dir():
                return _standard_frames(base, dataset)
    if _frame_dataset(root):
        return [_per_frame(root, _frame_dataset(root))]  # type: ignore[arg-type]
    frames = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        dataset = _frame_dataset(sub)
        if dataset:
            frames.append(_per_frame(sub, dataset))
    return frames


class KittiStereoDataset:
    """KITTI 2015 / 2012 stereo frames (see the module docstring for the layouts).

    Samples: left/right (H, W, 3) uint8; disparity_px (H, W) float32 from disp_occ (0 =
    invalid) with ``valid``; noc_mask from disp_noc's valid pixels; obj_map (2015); camera.
    Frames with a velodyne.bin and an object-format calib also get ``depth_m`` (and, when
    there is no disparity map, disparity_px = fx * B / depth_m, on the ``gt_depth`` axis).
    """

    def __init__(self, root: str | os.PathLike, split: str = "training", gt_depth: str = "velo-x"):
        if gt_depth not in GT_DEPTH_AXES:
            raise SVSError(f"--gt-depth: expected one of {', '.join(GT_DEPTH_AXES)}, got {gt_depth!r}")
        self.gt_depth = gt_depth
        self.root = Path(root)
        if not self.root.is_dir():
            raise SVSError(f"{self.root}: KITTI stereo folder not found")
        self.frames = find_kitti_frames(self.root, split)
        if not self.frames:
            raise SVSError(f"{self.root}: no KITTI stereo frames (image_2/*.png, colored_0/*.png "
                           "or */image_2.png) found")
        self.ids = [f"{_dataset_name(f)}/{f.frame}" for f in self.frames]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> StereoSample:
        f = self.frames[check_index(index, len(self))]
        left, right = read_rectified_pair(f.left, f.right)
        h, w = left.shape[:2]
        meta = {"dataset": _dataset_name(f), "left_path": str(f.left)}
        if f.calib is not None:
            camera = camera_from_calib(f.calib, w, h)
            meta["camera_source"] = f"calib:{f.calib.name}"
        else:
            camera = kitti_default_camera(w, h)
            meta["camera_source"] = "kitti_default"
        sample = StereoSample(left=left, right=right, camera=camera, source_id=self.ids[index],
                              meta=meta)
        if f.disp_occ is not None:
            disp, valid = read_kitti_disparity(f.disp_occ)
            check_size(f.disp_occ, disp, w, h)
            sample.disparity_px, sample.valid = disp, valid
        if f.disp_noc is not None:
            _, noc_valid = read_kitti_disparity(f.disp_noc)
            check_size(f.disp_noc, noc_valid, w, h)
            sample.noc_mask = noc_valid
        if f.obj_map is not None:
            sample.obj_map = read_obj_map(f.obj_map, w, h)
        if f.velodyne is not None and f.calib is not None and "Tr_velo_to_cam" in read_key_values(f.calib):
            calib = read_kitti_object_calib(f.calib)
            points = read_velodyne(f.velodyne)
            sample.depth_m = velodyne_depth(points, calib, w, h, axis=self.gt_depth)
            sample.meta["velodyne_path"] = str(f.velodyne)
            sample.meta["gt_depth"] = self.gt_depth
            if sample.disparity_px is None:
                # f * B over the --gt-depth axis, as KittiRawDataset (the authors' labels)
                sample.valid = sample.depth_m > 0
                sample.disparity_px = depth_to_disparity(sample.depth_m, camera.fx, camera.baseline_m)
        return sample



def read_obj_map(path: Path, width: int, height: int) -> np.ndarray:
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise SVSError(f"{path}: cannot decode object map (unreadable or truncated)")
    if raw.ndim == 3:
        raw = raw[:, :, 0]
    check_size(path, raw, width, height)
    return (raw > 0).astype(np.uint8) if raw.dtype != np.uint8 else raw
