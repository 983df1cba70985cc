"""The KITTI depth evaluation protocol (paper Sec. 4.1), written out once, like
monodepth2's ``evaluate_depth.py``.

For every frame, in this order:

1. A prediction of another size is resized to the GT size first. Inputs here are DEPTH
   in metres, so they are resized with nearest neighbour and their values are kept
   (depth does not scale with the image width; the disparity path of the model instead
   resizes disparity nearest and multiplies it by W_orig / W_net, see
   ``geometry.resize_disparity``, before converting to depth).
2. The mask is ``gt > min_depth & gt < max_depth`` with the cap's bounds:
   cap 80 -> (0.001, 80) m, cap 50 -> (1, 50) m (``CAPS``).
3. The mask is intersected with the crop (rows first, then columns; each bound is
   ``int(fraction * size)`` as monodepth2's ``astype(np.int32)``):
   Garg  [0.40810811 h, 0.99189189 h, 0.03594771 w, 0.96405229 w],
   Eigen [0.3324324 h, 0.91351351 h, 0.0359477 w, 0.96405229 w], or none.
4. Optional median scaling (off by default: SVS predicts metric depth):
   pred *= median(gt[mask]) / median(pred[mask]).
5. Predictions are clamped to [min_depth, max_depth]. A zero (or negative) predicted
   disparity is depth +inf (f*B/0, ``geometry.disparity_to_depth``), which the clamp
   turns into max_depth, as the authors' ``test_svs_end2end.m`` / ``calError.m`` do: a
   missing estimate scores as the farthest depth, never as the nearest.
6. The seven metrics (``metrics.depth_errors``) are computed on the masked pixels.

The set's result is the MEAN OVER IMAGES of the per-image metrics (not pixel-weighted).

LiDAR ground truth (KITTI raw, the Eigen split) takes the depth of a Velodyne point as
its Velodyne x coordinate (forward), as the authors' ``prepareTest.m``
(``velo_img(:,3) = velo(:,1)``) and monodepth2's ``generate_depth_map(...,
vel_depth=True)`` do: ``velo-x``, the default. ``cam-z`` takes the point's z in the
rectified left camera instead (the geometric depth of the image). On KITTI the two
differ by the offset between the LiDAR and the camera (x is ~0.27 m larger), which moves
AbsRel by a few hundredths: compare only results that used the same axis (every result
JSON says which, ``gt_depth``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from svs_model.errors import SVSError
from svs_model.eval.metrics import DEPTH_METRIC_KEYS, depth_errors

CAPS: dict[int, tuple[float, float]] = {80: (1e-3, 80.0), 50: (1.0, 50.0)}
# How zero disparity scores (step 5), recorded in every depth result's JSON.
ZERO_DISPARITY_RULE = "disparity <= 0 -> depth +inf -> clamped to the cap's maximum"
GT_DEPTH_AXES = ("velo-x", "cam-z")

# (top, bottom, left, right) as fractions of (h, h, w, w)
CROPS: dict[str, tuple[float, float, float, float]] = {
    "garg": (0.40810811, 0.99189189, 0.03594771, 0.96405229),
    "eigen": (0.3324324, 0.91351351, 0.0359477, 0.96405229),
}

METRIC_KEYS = DEPTH_METRIC_KEYS


def crop_mask(height: int, width: int, crop: str | None) -> np.ndarray:
    """(H, W) bool: True inside the named crop ("garg", "eigen"), everywhere for None/"none"."""
    if crop is None or crop == "none":
        return np.ones((height, width), bool)
    if crop not in CROPS:
        raise SVSError(f"crop: expected one of garg, eigen, none, got {crop!r}")
    top, bottom, left, right = CROPS[crop]
    rows = (int(top * height), int(bottom * height))
    cols = (int(left * width), int(right * width))
    mask = np.zeros((height, width), bool)
    mask[rows[0]:rows[1], cols[0]:cols[1]] = True
    return mask


def resize_depth_nearest(depth_m: np.ndarray, height: int, width: int) -> np.ndarray:
    """(h, w) depth in metres -> (height, width), nearest neighbour, values unchanged."""
    import cv2

    d = np.asarray(depth_m, np.float32)
    if d.shape == (height, width):
        return d
    # pixel centres, as geometry.resize_disparity (plain INTER_NEAREST shifts by half a pixel)
    return cv2.resize(d, (int(width), int(height)), interpolation=cv2.INTER_NEAREST_EXACT)


def depth_metrics(gt_m: np.ndarray, pred_m: np.ndarray, min_depth: float, max_depth: float,
                  crop: str | None = "garg", median_scaling: bool = False) -> dict[str, float]:
    """Steps 1-6 of the protocol for one image.

    Args:
        gt_m: (H, W) ground-truth depth in metres, 0 (or anything outside the cap) = none.
        pred_m: (h, w) predicted depth in metres; resized (nearest) to (H, W) if needed.
        min_depth, max_depth: the cap (see ``CAPS``). crop: "garg", "eigen" or None.
        median_scaling: scale the prediction by median(gt) / median(pred) over the mask.
    Returns:
        abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3, plus n_valid (pixels used) and
        median_ratio (1.0 without median scaling).
    """
    gt = np.asarray(gt_m, np.float64)
    if gt.ndim != 2:
        raise SVSError(f"ground truth must be an (H, W) depth map, got shape {gt.shape}")
    pred = np.asarray(pred_m, np.float32)
    if pred.ndim != 2:
        raise SVSError(f"prediction must be an (H, W) depth map, got shape {pred.shape}")
    h, w = gt.shape
    pred = resize_depth_nearest(pred, h, w).astype(np.float64)                    # 1
    with np.errstate(invalid="ignore"):
        mask = (gt > min_depth) & (gt < max_depth)                                # 2
    mask &= crop_mask(h, w, crop)                                                 # 3
    if not mask.any():
        raise SVSError("no ground-truth pixels inside the cap and crop")
    gt_v, pred_v = gt[mask], pred[mask]
    ratio = 1.0
    if median_scaling:                                                            # 4
        ratio = float(np.median(gt_v) / np.median(pred_v[np.isfinite(pred_v)]))
        pred_v = pred_v * ratio
    pred_v = np.clip(pred_v, min_depth, max_depth)                                # 5
    out: dict[str, float] = dict(depth_errors(gt_v, pred_v))                      # 6
    out["n_valid"] = int(mask.sum())
    out["median_ratio"] = ratio
    return out


def evaluate_depth_frames(preds: Mapping[str, np.ndarray], gts: Mapping[str, np.ndarray],
                          cap: int = 80, crop: str | None = "garg",
                          median_scaling: bool = False) -> dict[str, float]:
    """The protocol over a set: per image, then the mean over images.

    Args:
        preds: frame id -> (h, w) predicted depth in metres (+inf allowed, no NaN).
        gts: frame id -> (H, W) ground-truth depth in metres (0 = no measurement).
        cap: 80 (0.001-80 m) or 50 (1-50 m). crop: "garg", "eigen" or None / "none".
    Returns:
        abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3 (means over images), n_frames.
    """
    if cap not in CAPS:
        raise SVSError(f"cap: expected 80 or 50, got {cap!r}")
    min_depth, max_depth = CAPS[cap]
    check_frame_ids(preds, gts)
    per_image = []
    for frame_id in sorted(gts):
        pred = check_depth_array(f"prediction {frame_id!r}", preds[frame_id])
        # +inf is what zero disparity means (step 5); NaN or -inf is no depth at all
        if np.isnan(pred).any() or np.isneginf(pred).any():
            raise SVSError(f"prediction {frame_id!r}: contains NaN or -inf values "
                           "(+inf is allowed: zero disparity, scored as the cap's maximum)")
        if (pred < 0).any():
            raise SVSError(f"prediction {frame_id!r}: {int((pred < 0).sum())} negative depths (min "
                           f"{float(pred.min()):g} m); depth in metres is >= 0")
        gt = check_depth_array(f"ground truth {frame_id!r}", gts[frame_id])
        if (gt < 0).any():
            raise SVSError(f"ground truth {frame_id!r}: {int((gt < 0).sum())} negative depths (min "
                           f"{float(np.nanmin(gt)):g} m); depth in metres is >= 0, 0 = no measurement")
        try:
            per_image.append(depth_metrics(gts[frame_id], pred, min_depth, max_depth,
                                           crop=crop, median_scaling=median_scaling))
        except SVSError as e:
            raise SVSError(f"frame {frame_id!r}: {e}") from None
    result: dict[str, float] = {k: float(np.mean([m[k] for m in per_image]))
                                for k in METRIC_KEYS}
    result["n_frames"] = len(per_image)
    return result


def check_depth_array(name: str, array: np.ndarray) -> np.ndarray:
    """Return ``array`` if it is a non-empty (H, W) real-valued array, else SVSError."""
    a = np.asarray(array)
    if a.ndim != 2 or a.size == 0:
        raise SVSError(f"{name}: expected an (H, W) depth map, got shape {a.shape}")
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise SVSError(f"{name}: expected a real-valued depth map, got dtype {a.dtype}")
    return a


def check_frame_ids(preds: dict, gts: dict) -> None:
    """Predictions and ground truth must hold the same, non-empty set of frame ids."""
    missing_pred = sorted(set(gts) - set(preds))
    missing_gt = sorted(set(preds) - set(gts))
    if missing_pred or missing_gt:
        raise SVSError(describe_missing_ids(missing_pred, missing_gt))
    if not gts:
        raise SVSError("no frames to evaluate")


def describe_missing_ids(missing_pred: list[str], missing_gt: list[str]) -> str:
    def show(ids: list[str]) -> str:
        head = ", ".join(ids[:5])
        return head + (f" ... ({len(ids)} in all)" if len(ids) > 5 else "")

    parts = []
    if missing_pred:
        parts.append(f"no prediction for frame id(s) {show(missing_pred)}")
    if missing_gt:
        parts.append(f"no ground truth for frame id(s) {show(missing_gt)}")
    return "frame ids differ: " + "; ".join(parts)
