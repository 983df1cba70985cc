"""Which KITTI raw frames are Eigen test frames, so that no training reader uses them.

A frame is named by its drive (``2011_09_26_drive_0002``) and its frame index (the image's
number). The package ships the 697 test frames (``eigen_test_frames.txt``); a dataset
folder's own ``eigen_test_files.txt`` adds to them. A path names a frame only when it holds
``<date>_drive_<NNNN>`` and its file name is a number: other paths (renamed copies, other
datasets) cannot be matched and are kept.
"""

from __future__ import annotations

import os
import re
from functools import cache
from pathlib import Path

from svs_model.errors import SVSError

Frame = tuple[str, int]  # (drive, frame index)

PACKAGED_LIST = Path(__file__).with_name("eigen_test_frames.txt")
_DRIVE = re.compile(r"(\d{4}_\d{2}_\d{2}_drive_\d{4})(?:_sync)?$")


def frame_of(path: str | os.PathLike) -> Frame | None:
    """(drive, frame index) of a KITTI raw image path, or None when the path does not say.

    ``2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png`` ->
    ``("2011_09_26_drive_0002", 69)``: the nearest enclosing folder named like a drive.
    """
    p = Path(path)
    if not p.stem.isdigit():
        return None
    for parent in p.parents:
        m = _DRIVE.match(parent.name)
        if m:
            return m.group(1), int(p.stem)
    return None


@cache
def packaged_test_frames() -> frozenset[Frame]:
    """The Eigen test frames shipped with the package (697)."""
    frames = set()
    for line in PACKAGED_LIST.read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#"):
            drive, index = line.split()
            frames.add((drive, int(index)))
    return frozenset(frames)


def read_eigen_list(list_file: str | os.PathLike) -> set[Frame]:
    """The frames of an Eigen-style list (``left right`` or ``drive N l|r`` lines); lines
    whose path names no frame are skipped."""
    from svs_model.data.kitti_raw import read_split

    frames = set()
    for left, _ in read_split(list_file):
        f = frame_of(left)
        if f is not None:
            frames.add(f)
    return frames


def eigen_lists_in(root: Path) -> list[Path]:
    """The Eigen test lists a dataset folder carries (``eigen_test_files.txt`` in it or in
    its ``splits/``)."""
    return [p for p in (root / "eigen_test_files.txt", root / "splits" / "eigen_test_files.txt") if p.is_file()]


def eigen_test_frames(root: Path | None = None) -> set[Frame]:
    """The packaged test frames plus those of ``root``'s own test lists."""
    frames = set(packaged_test_frames())
    for lst in eigen_lists_in(root) if root is not None else []:
        frames |= read_eigen_list(lst)
    return frames


def keep_indices(paths: list[str] | list[Path], frames: set[Frame] | frozenset[Frame]) -> list[int]:
    """Indices of the ``paths`` that are not test frames."""
    return [i for i, p in enumerate(paths) if frame_of(p) not in frames]


def check_not_all_test(kept: int, total: int, where: str) -> None:
    """SVSError when every one of ``total`` frames is a test frame."""
    if total and not kept:
        raise SVSError(f"{where}: every frame is an Eigen test frame; training on them would "
                       "leak the test set")
