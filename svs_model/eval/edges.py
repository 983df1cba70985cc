"""Disparity error at object edges: does a map have object boundaries, or soft blobs?

A network that paints smooth depth scores a fair EPE overall but smears every object
into its background; the error concentrates in a thin band around object boundaries. The
band is taken from KITTI 2015's ``obj_map`` (the foreground objects' masks): every pixel
within ``radius_px`` of a pixel whose 4-neighbourhood holds another label. Scores are over
ground-truth pixels only (KITTI's ``disp_occ_0`` convention: 0 = no ground truth).
"""

from __future__ import annotations

import cv2
import numpy as np

EDGE_RADIUS_PX = 3
D1_ABS_PX, D1_REL = 3.0, 0.05  # KITTI's outlier rule: > 3 px and > 5 % of the true value


def boundary_band(obj_map: np.ndarray, radius_px: int = EDGE_RADIUS_PX) -> np.ndarray:
    """(H, W) object-label map (0 = background, k > 0 = object k) -> (H, W) bool, True
    within ``radius_px`` (Chebyshev distance) of an edge pixel, a pixel whose 4-neighbourhood
    holds another label (both sides of a boundary are edge pixels)."""
    labels = np.asarray(obj_map)
    edge = np.zeros(labels.shape, bool)
    dx = labels[:, 1:] != labels[:, :-1]
    dy = labels[1:, :] != labels[:-1, :]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    if radius_px <= 0:
        return edge
    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
    return cv2.dilate(edge.astype(np.uint8), kernel) > 0


def edge_error_counts(pred_px: np.ndarray, gt_px: np.ndarray, obj_map: np.ndarray,
                      radius_px: int = EDGE_RADIUS_PX) -> dict[str, float]:
    """Sums for one frame, to be added over a set (pixel-weighted, like KITTI's D1).

    pred_px, gt_px: (H, W) disparity in pixels of the image (gt 0 = none); obj_map (H, W).
    Returns n / abs-error sum / outliers, inside the band (``edge_*``) and outside (``flat_*``).
    """
    valid = gt_px > 0
    band = boundary_band(obj_map, radius_px)
    err = np.abs(pred_px.astype(np.float64) - gt_px)
    out = (err > D1_ABS_PX) & (err > D1_REL * gt_px)
    counts = {}
    for name, mask in (("edge", valid & band), ("flat", valid & ~band)):
        counts[f"{name}_n"] = float(mask.sum())
        counts[f"{name}_abs_sum"] = float(err[mask].sum())
        counts[f"{name}_outliers"] = float(out[mask].sum())
    return counts


def edge_scores(counts: list[dict[str, float]]) -> dict[str, float | None]:
    """EPE (px) and D1 (percent) in the band and outside it, over frames' ``edge_error_counts``."""
    total = {k: sum(c[k] for c in counts) for k in counts[0]} if counts else {}
    scores: dict[str, float | None] = {}
    for name in ("edge", "flat"):
        n = total.get(f"{name}_n", 0.0)
        scores[f"epe_{name}_px"] = total[f"{name}_abs_sum"] / n if n else None
        scores[f"d1_{name}_pct"] = 100.0 * total[f"{name}_outliers"] / n if n else None
        scores[f"n_{name}"] = int(n)
    return scores
