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
