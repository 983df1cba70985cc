"""Error measures for depth, disparity and synthesised views, as small pure functions.

Depth metrics work on 1D arrays that are already masked (the protocol that builds the
mask lives in ``svs_model.eval.depth_protocol``; ``depth_metrics`` is re-exported here).
Disparity measures follow the KITTI 2015 devkit (``evaluate_scene_flow.cpp``,
``io_disp.h``): D1 counts a pixel as wrong when its error is > 3 px AND > 5 % of the
ground truth. D1 values returned here are PERCENT (0..100), as on the KITTI leaderboard.
"""

from __future__ import annotations

import numpy as np

from svs_model.errors import SVSError

D1_ABS_THRESH_PX = 3.0
D1_REL_THRESH = 0.05

# KITTI devkit log_colormap.h: (n_err low, n_err high, R, G, B), where
# n_err = min(err / 3 px, err / (5 % of gt)): < 1 means "correct" under the D1 rule.
# In units of the D1 threshold the bands start at 0, 0.1875/3 ... i.e. 0, 1/16 ... 16.
KITTI_ERROR_LUT = np.array([
    [0.0, 0.0625, 49, 54, 149],
    [0.0625, 0.125, 69, 117, 180],
    [0.125, 0.25, 116, 173, 209],
    [0.25, 0.5, 171, 217, 233],
    [0.5, 1.0, 224, 243, 248],
    [1.0, 2.0, 254, 224, 144],
    [2.0, 4.0, 253, 174, 97],
    [4.0, 8.0, 244, 109, 67],
    [8.0, 16.0, 215, 48, 39],
    [16.0, 1e9, 165, 0, 38],
], dtype=np.float64)


# ---------------------------------------------------------------- depth (metres)

# The names of the seven depth metrics, in the order every table prints them: the one list
# (``depth_errors`` returns these keys; the protocol, ``svs eval`` and ``svs eval-depth`` use it).
DEPTH_METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")

def depth_errors(gt_m: np.ndarray, pred_m: np.ndarray) -> dict[str, float]:
    """The seven standard depth metrics (Eigen et al.; monodepth2's ``compute_errors``).

    Args:
        gt_m, pred_m: (N,) depth in metres of the pixels that count, both > 0.
    Returns:
        abs_rel, sq_rel, rmse (m), rmse_log, a1, a2, a3 (fractions in [0, 1]).
    """
    gt = np.asarray(gt_m, dtype=np.float64).ravel()
    pred = np.asarray(pred_m, dtype=np.float64).ravel()
    if gt.shape != pred.shape:
        raise SVSError(f"depth_errors: gt has {gt.size} values, prediction {pred.size}")
    if gt.size == 0:
        raise SVSError("depth_errors: no pixels to evaluate (empty mask)")
    if (gt <= 0).any() or (pred <= 0).any():
        raise SVSError("depth_errors: depths must be > 0 (mask and clamp first)")
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25 ** 2)),
        "a3": float(np.mean(thresh < 1.25 ** 3)),
    }


# ---------------------------------------------------------------- disparity (pixels)

def _check_same_shape(name: str, *arrays: np.ndarray) -> None:
    shapes = {np.shape(a) for a in arrays if a is not None}
    if len(shapes) != 1:
        raise SVSError(f"{name}: arrays differ in shape {sorted(shapes)}")


def d1_outliers(disp_est: np.ndarray, disp_gt: np.ndarray) -> np.ndarray:
    """(...) bool: |d - d*| > 3 px AND |d - d*| / |d*| > 5 % (KITTI 2015 D1 rule)."""
    err = np.abs(np.asarray(disp_est, np.float64) - np.asarray(disp_gt, np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = err / np.abs(np.asarray(disp_gt, np.float64))
    return (err > D1_ABS_THRESH_PX) & (rel > D1_REL_THRESH)


def d1_counts(disp_est: np.ndarray, disp_gt: np.ndarray, valid: np.ndarray,
              obj_map: np.ndarray | None = None,
              est_valid: np.ndarray | None = None) -> dict[str, float]:
    """Per-image error counts, to be summed over a set (D1 is pixel-weighted).

    Args:
        disp_est: (H, W) estimated disparity in px (already filled if it was sparse).
        disp_gt: (H, W) ground-truth disparity in px. valid: (H, W) bool GT mask.
        obj_map: (H, W) int object map (0 = background) or None.
        est_valid: (H, W) bool, where the method gave a real estimate (for the density);
            None = everywhere.
    Returns:
        err_all, px_all, abs_err_sum (px, for EPE), px_est (GT pixels with a real
        estimate); with obj_map also err_bg, px_bg, err_fg, px_fg.
    """
    _check_same_shape("d1_counts", disp_est, disp_gt, valid, obj_map, est_valid)
    valid = np.asarray(valid, bool)
    wrong = d1_outliers(disp_est, disp_gt) & valid
    abs_err = np.abs(np.asarray(disp_est, np.float64) - np.asarray(disp_gt, np.float64))
    est = valid if est_valid is None else (valid & np.asarray(est_valid, bool))
    counts: dict[str, float] = {
        "err_all": int(wrong.sum()),
        "px_all": int(valid.sum()),
        "abs_err_sum": float(abs_err[valid].sum()),
        "px_est": int(est.sum()),
    }
    if obj_map is not None:
        bg = np.asarray(obj_map) == 0
        counts.update(err_bg=int((wrong & bg).sum()), px_bg=int((valid & bg).sum()),
                      err_fg=int((wrong & ~bg).sum()), px_fg=int((valid & ~bg).sum()))
    return counts


def sum_counts(per_image: list[dict[str, float]]) -> dict[str, float]:
    """Sum ``d1_counts`` over images; bg/fg keys survive only if every image has them."""
    if not per_image:
        raise SVSError("sum_counts: no images")
    keys = set.intersection(*(set(c) for c in per_image))
    return {k: sum(c[k] for c in per_image) for k in sorted(keys)}


def _percent(num: float, den: float) -> float | None:
    return 100.0 * num / den if den > 0 else None


def d1_from_counts(counts: dict[str, float]) -> dict[str, float | None]:
    """D1-bg / D1-fg / D1-all in PERCENT, EPE in px, density in PERCENT, n_pixels.

    d1_bg / d1_fg are None without object maps (or without pixels of that class).
    """
    return {
        "d1_bg": _percent(counts["err_bg"], counts["px_bg"]) if "px_bg" in counts else None,
        "d1_fg": _percent(counts["err_fg"], counts["px_fg"]) if "px_fg" in counts else None,
        "d1_all": _percent(counts["err_all"], counts["px_all"]),
        "epe": counts["abs_err_sum"] / counts["px_all"] if counts["px_all"] > 0 else None,
        "n_pixels": int(counts["px_all"]),
        "density": _percent(counts["px_est"], counts["px_all"]),
    }


def d1_all(disp_est: np.ndarray, disp_gt: np.ndarray, valid: np.ndarray) -> float:
    """D1-all of one image in PERCENT."""
    c = d1_counts(disp_est, disp_gt, valid)
    if c["px_all"] == 0:
        raise SVSError("d1_all: no valid ground-truth pixels")
    return 100.0 * c["err_all"] / c["px_all"]


def epe(disp_est: np.ndarray, disp_gt: np.ndarray, valid: np.ndarray) -> float:
    """End-point error: mean |d - d*| in px over the valid GT pixels."""
    _check_same_shape("epe", disp_est, disp_gt, valid)
    valid = np.asarray(valid, bool)
    if not valid.any():
        raise SVSError("epe: no valid ground-truth pixels")
    diff = np.asarray(disp_est, np.float64)[valid] - np.asarray(disp_gt, np.float64)[valid]
    return float(np.mean(np.abs(diff)))


# ---------------------------------------------------------------- synthesised views

def _to_unit_float(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if not np.issubdtype(a.dtype, np.floating):
        raise SVSError(f"psnr: images must be uint8 or float in [0, 1], got {a.dtype}")
    return a.astype(np.float64)


def psnr(image_a: np.ndarray, image_b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio in dB, peak = 1 (uint8 inputs are divided by 255).

    Args:
        image_a, image_b: (H, W) or (H, W, C), uint8 or float in [0, 1] (may mix).
        mask: (H, W) bool of the pixels that count (all channels), or None for all.
    Returns:
        10 log10(1 / MSE); inf for identical images.
    """
    a, b = _to_unit_float(image_a), _to_unit_float(image_b)
    if a.shape != b.shape:
        raise SVSError(f"psnr: images differ in shape {a.shape} vs {b.shape}")
    sq = (a - b) ** 2
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != a.shape[:2]:
            raise SVSError(f"psnr: mask {mask.shape} does not match image {a.shape[:2]}")
        if not mask.any():
            raise SVSError("psnr: mask selects no pixels")
        sq = sq[mask]
    mse = float(np.mean(sq))
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(1.0 / mse))


# ---------------------------------------------------------------- error image

def disp_error_image(disp_est: np.ndarray, disp_gt: np.ndarray, valid: np.ndarray,
                     valid_noc: np.ndarray | None = None) -> np.ndarray:
    """The KITTI devkit's log-colour disparity error image (``errorImage``, log_colors).

    Blue = correct, red = wrong; n_err = min(err / 3, 20 * err / d*) picks the band of
    ``KITTI_ERROR_LUT`` (n_err >= 1 is a D1 outlier). As in the devkit, pixels valid in
    ``valid`` but not in ``valid_noc`` (occluded) are drawn at half brightness, each
    interior GT pixel paints its 3x3 neighbourhood in raster order (later pixels win),
    the border row/column pixels are not drawn themselves, and pixels without GT are black.

    Args:
        disp_est, disp_gt: (H, W) px. valid: (H, W) bool (the occ GT).
        valid_noc: (H, W) bool non-occluded GT, or None (= ``valid``: nothing dimmed).
    Returns:
        (H, W, 3) uint8 RGB.
    """
    _check_same_shape("disp_error_image", disp_est, disp_gt, valid, valid_noc)
    est = np.asarray(disp_est, np.float32)
    gt = np.asarray(disp_gt, np.float32)
    valid = np.asarray(valid, bool)
    noc = valid if valid_noc is None else np.asarray(valid_noc, bool)
    h, w = gt.shape
    err = np.abs(est - gt)
    with np.errstate(divide="ignore", invalid="ignore"):
        n_err = np.minimum(err / 3.0, 20.0 * err / np.abs(gt))
    colour = np.zeros((h, w, 3), np.uint8)
    for lo, hi, r, g, b in KITTI_ERROR_LUT:
        colour[(n_err >= lo) & (n_err < hi)] = (r, g, b)
    dim = valid & ~noc
    colour[dim] = (colour[dim].astype(np.float64) * 0.5).astype(np.uint8)  # uint8 *= 0.5

    # Only interior pixels paint; emulate the raster-order overwrite by applying the
    # 3x3 offsets from the earliest-written source neighbour to the latest.
    painter = np.zeros((h, w), bool)
    painter[1:h - 1, 1:w - 1] = valid[1:h - 1, 1:w - 1]
    out = np.zeros((h, w, 3), np.uint8)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            # source (v + dv, u + du) paints target (v, u)
            src_v = slice(max(dv, 0), h + min(dv, 0))
            src_u = slice(max(du, 0), w + min(du, 0))
            dst_v = slice(max(-dv, 0), h + min(-dv, 0))
            dst_u = slice(max(-du, 0), w + min(-du, 0))
            sel = painter[src_v, src_u]
            out[dst_v, dst_u][sel] = colour[src_v, src_u][sel]
    return out
