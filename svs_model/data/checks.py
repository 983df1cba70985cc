"""Small input checks shared by the readers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from svs_model.errors import SVSError


def check_size(path: Path, array: np.ndarray, width: int, height: int) -> None:
    """SVSError naming ``path`` when ``array`` is not (height, width, ...)."""
    if array.shape[:2] != (height, width):
        raise SVSError(f"{path}: size {array.shape[1]}x{array.shape[0]} differs from the left "
                       f"image {width}x{height}")


def check_index(index: int, length: int) -> int:
    """``index`` (negative counts from the end) as 0..length-1; IndexError outside."""
    if not -length <= index < length:
        raise IndexError(index)
    return index % length


def read_rectified_pair(left_path: Path, right_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) (H, W, 3) uint8 RGB of one rectified pair; SVSError naming the file
    when one is missing or unreadable, or when the two sizes differ."""
    from svs_model.io_utils import read_image_rgb, require_file

    left = read_image_rgb(require_file(left_path, "left image"))
    right = read_image_rgb(require_file(right_path, "right image"))
    check_size(right_path, right, left.shape[1], left.shape[0])
    return left, right
