"""Dense disparity labels from a pretrained stereo teacher, for real pairs without ground truth.

A teacher folder mirrors the data tree: the label of the pair whose left image is
``.../<seq>/image_2/000000_10.png`` is ``TEACHER/.../<seq>/image_2/000000_10_disp_left.png``
(the left view's disparity) plus ``..._disp_right.png`` (the right view's, made by running
the teacher on the mirrored, swapped pair). Both are KITTI 16-bit PNGs (value / 256 px of the
original image, 0 = no estimate). The file is found by the longest tail of the left image's
path that exists under the teacher folder, so the teacher and the data may sit anywhere.

A left-right check between the two maps is the confidence mask: a left pixel x with
disparity d is kept where the right map at x - d agrees within ``lr_tolerance_px``
(occlusions and teacher failures disagree). Pairs without teacher files keep no labels here
(``ProxyLabelledSource`` then falls back to SGBM proxies for them).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from svs_model.data.proxy_labels import lr_consistent
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.io_utils import read_kitti_disparity

LEFT_SUFFIX, RIGHT_SUFFIX = "_disp_left.png", "_disp_right.png"


@dataclass(frozen=True)
class TeacherOptions:
    """lr_tolerance_px: the largest left-right disagreement kept, in pixels of the original
    image (the teacher's maps are quantised to 1/16 px; 1 px is SGBM's proxy tolerance).
    min_disparity_px: smaller values (sky, the far distance) are dropped as unreliable."""

    lr_tolerance_px: float = 1.0
    min_disparity_px: float = 0.5


def teacher_files(left_path: str | os.PathLike, teacher_root: str | os.PathLike) -> tuple[Path, Path] | None:
    """(left-view file, right-view file) of the pair whose left image is ``left_path``, or
    None when the teacher folder has no left-view file for it. The right-view file may be
    missing (then only the left map exists and no left-right check is possible)."""
    path = Path(left_path).with_suffix("")
    parts = path.parts[1:] if path.is_absolute() else path.parts  # no anchor: root / "/x" is "/x"
    root = Path(teacher_root)
    for k in range(len(parts)):  # longest tail first
        tail = Path(*parts[k:])
        left = root / (str(tail) + LEFT_SUFFIX)
        if left.is_file():
            return left, root / (str(tail) + RIGHT_SUFFIX)
    return None


def teacher_labels(left_file: Path, right_file: Path | None, size_wh: tuple[int, int],
                   options: TeacherOptions = TeacherOptions()) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read a pair's teacher maps and check them against each other.

    Returns:
        disparity_px (H, W) float32 of the left view, 0 where not kept;
        valid (H, W) bool (left-right consistent and >= min_disparity_px; without a right
        file every estimate >= min_disparity_px);
        disparity_right_px (H, W) float32 of the right view, 0 where it fails the check seen
        from the right (for flip-and-swap), or None without a right file.
    """
    disp_l, valid_l = read_kitti_disparity(left_file)
    w, h = size_wh
    if disp_l.shape != (h, w):
        raise SVSError(f"{left_file}: teacher map is {disp_l.shape[1]}x{disp_l.shape[0]}, the image {w}x{h}")
    keep_l = valid_l & (disp_l >= options.min_disparity_px)
    if right_file is None or not right_file.is_file():
        return np.where(keep_l, disp_l, 0).astype(np.float32), keep_l, None
    disp_r, valid_r = read_kitti_disparity(right_file)
    if disp_r.shape != disp_l.shape:
        raise SVSError(f"{right_file}: teacher map is {disp_r.shape[1]}x{disp_r.shape[0]}, the image {w}x{h}")
    keep_l &= lr_consistent(disp_l, disp_r, options.lr_tolerance_px)
    # Seen from the right view: pixel x with disparity d sits at x + d in the left view.
    # The same check on the mirrored maps (mirroring turns x + d into x' - d).
    keep_r = valid_r & (disp_r >= options.min_disparity_px)
    keep_r &= lr_consistent(np.ascontiguousarray(disp_r[:, ::-1]), np.ascontiguousarray(disp_l[:, ::-1]),
                            options.lr_tolerance_px)[:, ::-1]
    return (np.where(keep_l, disp_l, 0).astype(np.float32), keep_l,
            np.where(keep_r, disp_r, 0).astype(np.float32))


def merge_labels(gt_px: np.ndarray, gt_valid: np.ndarray, teacher_px: np.ndarray,
                 teacher_valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) disparity px and valid: the ground truth wherever it is valid, the teacher's
    estimate at the other pixels where the teacher passed its checks."""
    gt_valid = gt_valid.astype(bool)
    disp = np.where(gt_valid, gt_px, np.where(teacher_valid, teacher_px, 0)).astype(np.float32)
    return disp, gt_valid | teacher_valid.astype(bool)


class TeacherLabelledSource:
    """A source of real pairs (samples with ``meta["left_path"]``), with the teacher's dense
    labels as ``disparity_px`` / ``valid`` and the right view's map as
    ``disparity_right_px`` wherever the teacher folder has them (``meta["gt"] = "teacher"``).
    A pair that carries ground truth keeps it where it is valid, with the teacher's labels
    filling the other pixels (``merge_labels``; ``meta["gt"] = "kitti+teacher"``).
    Pairs without teacher files pass through with what they carry."""

    def __init__(self, source, teacher_root: str | os.PathLike, options: TeacherOptions = TeacherOptions()):
        root = Path(teacher_root)
        if not root.is_dir():
            raise SVSError(f"{root}: teacher-label folder not found")
        self.source, self.root, self.options = source, root, options
        self.ids = list(source.ids)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> StereoSample:
        s = self.source[index]
        left_path = s.meta.get("left_path")
        files = None if left_path is None else teacher_files(left_path, self.root)
        if files is None:
            return s
        disp, valid, disp_right = teacher_labels(files[0], files[1], s.size_wh, self.options)
        if s.disparity_px is not None and s.valid is not None:
            # ground truth where it exists (sparse, like the paper's LiDAR), the teacher elsewhere
            disp, valid = merge_labels(s.disparity_px, s.valid, disp, valid)
            gt = f"{s.meta.get('gt', 'gt')}+teacher"
        else:
            gt = "teacher"
        return replace(s, disparity_px=disp, valid=valid, disparity_right_px=disp_right,
                       meta={**s.meta, "gt": gt, "teacher_file": str(files[0])})
