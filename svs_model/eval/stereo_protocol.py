"""The KITTI stereo evaluation protocol (paper Sec. 4.1), as the KITTI 2015 devkit runs it.

For every frame:

1. The estimate must have the GT's size (the devkit stops on "Wrong file size").
2. Pixels without an estimate (negative, or 0 in a KITTI 16-bit PNG) are filled with the
   devkit's ``interpolateBackground``: in each row, an interior run of missing pixels
   takes the smaller (farther) of the two valid disparities that bound it, a run touching
   the left / right border takes the one neighbour it has; then, per column, rows above
   the first / below the last non-empty row copy that row. Interior rows with no
   estimate at all stay empty and are scored with disparity -1, as in the devkit.
3. On the GT-valid pixels: a pixel is wrong when |d - d*| > 3 px AND |d - d*| / d* > 5 %.
   Counts are kept for background (obj_map == 0), foreground and all pixels, with the
   sum of |d - d*| for the EPE and the number of GT pixels that had a real estimate.

The set's result sums the counts over all frames, THEN divides (pixel-weighted, unlike
the per-image depth metrics). D1 values and the density are PERCENT (0..100); EPE is px.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_model.eval.metrics import d1_counts, d1_from_counts, sum_counts

INVALID_DISPARITY = -1.0

# GT file names, tried in this order: KITTI 2015, then KITTI 2012.
GT_DISPARITY_NAMES = ("disp_occ_0", "disp_occ")
OBJ_MAP_NAME = "obj_map"

GtFrame = tuple[np.ndarray, np.ndarray, "np.ndarray | None"]


def interpolate_background(disp: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The KITTI devkit's ``DisparityImage::interpolateBackground``, vectorised.

    Args:
        disp: (H, W) disparity in px. valid: (H, W) bool, where ``disp`` is a real estimate.
    Returns:
        filled: (H, W) float32 (``INVALID_DISPARITY`` where still empty).
        filled_valid: (H, W) bool (False only on interior rows that had no estimate, or
        everywhere if the image had none).
    """
    d = np.asarray(disp, np.float32)
    valid = np.asarray(valid, bool)
    if d.ndim != 2 or d.shape != valid.shape:
        raise SVSError(f"interpolate_background: expected matching (H, W) arrays, "
                       f"got {d.shape} and {valid.shape}")
    h, w = d.shape
    cols = np.broadcast_to(np.arange(w), (h, w))
    rows = np.arange(h)[:, None]
    # nearest valid column to the left / right of each pixel (-1 / w when none)
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    has_left, has_right = left >= 0, right < w
    d_left = d[rows, np.clip(left, 0, w - 1)]
    d_right = d[rows, np.clip(right, 0, w - 1)]
    row_filled = np.where(has_left & has_right, np.minimum(d_left, d_right),
                          np.where(has_left, d_left, d_right))
    row_filled = np.where(valid, d, row_filled)
    row_has = valid.any(axis=1)          # after the row pass a row is all or nothing
    out = np.where(row_has[:, None], row_filled, np.float32(INVALID_DISPARITY))
    if row_has.any():
        first, last = np.flatnonzero(row_has)[[0, -1]]
        out[:first] = out[first]
        out[last + 1:] = out[last]
        row_has[:first] = True
        row_has[last + 1:] = True
    filled_valid = np.broadcast_to(row_has[:, None], (h, w)).copy()
    return out.astype(np.float32), filled_valid


def frame_counts(disp_est: np.ndarray, disp_gt: np.ndarray, valid: np.ndarray,
                 obj_map: np.ndarray | None = None) -> dict[str, float]:
    """Steps 1-3 for one frame. ``disp_est`` (H, W) px, negative = no estimate."""
    est = np.asarray(disp_est, np.float32)
    if est.shape != np.shape(disp_gt):
        raise SVSError(f"prediction is {est.shape[::-1]} (w, h), ground truth "
                       f"{np.shape(disp_gt)[::-1]}")
    if not np.isfinite(est).all():
        raise SVSError("prediction contains NaN or inf values")
    est_valid = est >= 0
    filled, _ = interpolate_background(est, est_valid)
    return d1_counts(filled, disp_gt, valid, obj_map=obj_map, est_valid=est_valid)


def evaluate_stereo_frames(preds: Mapping[str, np.ndarray],
                           gts: Mapping[str, GtFrame]) -> dict[str, float | None]:
    """The protocol over a set.

    Args:
        preds: frame id -> (H, W) float disparity in px, negative = no estimate.
        gts: frame id -> (disp_gt (H, W) px, valid (H, W) bool, obj_map (H, W) or None).
    Returns:
        d1_bg, d1_fg, d1_all (PERCENT of GT pixels that are D1 outliers; d1_bg / d1_fg
        are None unless every frame has an object map), epe (px), n_pixels (GT pixels),
        density (PERCENT of GT pixels with a real estimate).
    """
    from svs_model.eval.depth_protocol import check_frame_ids

    check_frame_ids(preds, gts)
    per_frame = []
    for frame_id in sorted(gts):
        disp_gt, valid, obj_map = gts[frame_id]
        try:
            per_frame.append(frame_counts(preds[frame_id], disp_gt, valid, obj_map))
        except SVSError as e:
            raise SVSError(f"frame {frame_id!r}: {e}") from None
    return d1_from_counts(sum_counts(per_frame))


# ---------------------------------------------------------------- files

def read_disparity_prediction(path: str | os.PathLike) -> np.ndarray:
    """One predicted disparity: KITTI 16-bit PNG (value / 256, 0 = none) or .npy (px,
    negative = none). Returns (H, W) float32 with -1 where there is no estimate."""
    from svs_model.io_utils import load_npy, read_kitti_disparity

    path = Path(path)
    if path.suffix.lower() == ".png":
        disp, valid = read_kitti_disparity(path)
        return np.where(valid, disp, np.float32(INVALID_DISPARITY)).astype(np.float32)
    a = load_npy(path)
    if a.ndim != 2 or a.size == 0 or not (np.issubdtype(a.dtype, np.integer)
                                          or np.issubdtype(a.dtype, np.floating)):
        raise SVSError(f"{path}: expected an (H, W) real-valued disparity array, "
                       f"got {a.dtype} {a.shape}")
    if not np.isfinite(a).all():
        raise SVSError(f"{path}: contains NaN or inf values")
    return np.where(a >= 0, a, INVALID_DISPARITY).astype(np.float32)


def load_prediction_folder(folder: str | os.PathLike) -> dict[str, np.ndarray]:
    """Folder of ``<frame id>.png`` / ``<frame id>.npy`` files -> {frame id: disparity}."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SVSError(f"{folder}: prediction folder not found")
    files: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in (".png", ".npy"):
            if p.stem in files:
                raise SVSError(f"{folder}: frame {p.stem!r} has both "
                               f"{files[p.stem].name} and {p.name}")
            files[p.stem] = p
    if not files:
        raise SVSError(f"{folder}: no .png or .npy disparity files")
    return {frame_id: read_disparity_prediction(p) for frame_id, p in files.items()}


def _read_obj_map(path: Path) -> np.ndarray:
    import cv2

    obj = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if obj is None or obj.ndim != 2:
        raise SVSError(f"{path}: cannot decode object map (single-channel PNG expected)")
    return obj


def load_kitti_gt_folder(root: str | os.PathLike) -> dict[str, GtFrame]:
    """KITTI 2015 / 2012 training ground truth -> {frame id: (disp, valid, obj_map)}.

    Layouts: ``root[/training]/disp_occ_0/<id>.png`` (+ ``obj_map/<id>.png``) for 2015,
    ``root[/training]/disp_occ/<id>.png`` for 2012, or one folder per frame
    ``root/<id>/disp_occ_0.png`` (or ``disp_occ.png``, + ``obj_map.png``).
    """
    from svs_model.io_utils import read_kitti_disparity

    root = Path(root)
    if not root.is_dir():
        raise SVSError(f"{root}: ground-truth folder not found")
    for base in (root, root / "training"):
        for name in GT_DISPARITY_NAMES:
            disp_dir = base / name
            if disp_dir.is_dir():
                files = sorted(disp_dir.glob("*.png"))
                if not files:
                    raise SVSError(f"{disp_dir}: no ground-truth PNGs")
                out: dict[str, GtFrame] = {}
                for f in files:
                    disp, valid = read_kitti_disparity(f)
                    obj_path = base / OBJ_MAP_NAME / f.name
                    obj = _read_obj_map(obj_path) if obj_path.is_file() else None
                    out[f.stem] = (disp, valid, obj)
                return out
    out = {}
    for frame_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for name in GT_DISPARITY_NAMES:
            f = frame_dir / f"{name}.png"
            if f.is_file():
                disp, valid = read_kitti_disparity(f)
                obj_path = frame_dir / f"{OBJ_MAP_NAME}.png"
                obj = _read_obj_map(obj_path) if obj_path.is_file() else None
                out[frame_dir.name] = (disp, valid, obj)
                break
    if not out:
        raise SVSError(f"{root}: no KITTI ground truth (expected disp_occ_0/ or disp_occ/ "
                       f"folders, or <frame id>/disp_occ_0.png)")
    return out
