"""Panel images of one frame, as small pure functions: every panel is (H, W, 3) uint8 RGB.

Colour ranges are fixed by the caller (max disparity, depth cap, log D) so a sequence of
frames is drawn on one scale."""

from __future__ import annotations

import numpy as np

from svs_model.colormaps import colorize_disparity, colorize_scalar
from svs_model.eval.metrics import disp_error_image

WINNER_RGB = (255, 0, 255)  # magenta: where argmax_d P == the selected channel
NEAREST_DEPTH_M = 2.0       # bright end of the fixed depth colour scale


def disparity_panel(disparity_px: np.ndarray, max_disp_px: float,
                    valid: np.ndarray | None = None) -> np.ndarray:
    """KITTI false colours on a fixed scale 0..max_disp_px; pixels without an estimate black."""
    d = np.asarray(disparity_px, np.float32)
    if valid is not None:
        d = np.where(valid, d, -1.0)
    return colorize_disparity(d, max_disp=max_disp_px)


def depth_panel(depth_m: np.ndarray, depth_cap_m: float) -> np.ndarray:
    """Inverse depth (near = bright) on the fixed scale [NEAREST_DEPTH_M, depth_cap_m];
    beyond the cap and without depth: black."""
    z = np.asarray(depth_m, np.float64)
    ok = np.isfinite(z) & (z > 0) & (z <= depth_cap_m)
    inv = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    return colorize_scalar(inv, vmin=1.0 / depth_cap_m, vmax=1.0 / NEAREST_DEPTH_M,
                           cmap="magma", valid=ok)


def entropy_panel(entropy_nats: np.ndarray, num_disparities: int) -> np.ndarray:
    """Per-pixel entropy of P on [0, log D] (dark = certain, bright = uniform)."""
    return colorize_scalar(entropy_nats, vmin=0.0, vmax=float(np.log(num_disparities)),
                           cmap="inferno")


def prob_slice_panel(prob_volume: np.ndarray, channel: int, highlight_winner: bool = True,
                     argmax: np.ndarray | None = None) -> np.ndarray:
    """P_d of one channel d on [0, 1] (viridis), with the pixels whose argmax is d in magenta.

    Args:
        prob_volume: (D, h, w) softmax. channel: d in 0..D-1.
        argmax: (h, w) precomputed argmax over d (saves a pass over the volume per call).
    Returns:
        (h, w, 3) uint8 RGB.
    """
    d = int(np.clip(channel, 0, prob_volume.shape[0] - 1))
    panel = colorize_scalar(prob_volume[d], vmin=0.0, vmax=1.0, cmap="viridis")
    if highlight_winner:
        winner = (prob_volume.argmax(axis=0) if argmax is None else argmax) == d
        panel[winner] = WINNER_RGB
    return panel


def error_panel(disparity_px: np.ndarray, gt_disparity_px: np.ndarray,
                gt_valid: np.ndarray) -> np.ndarray:
    """The KITTI devkit's log-colour error map (blue = right, red = wrong, black = no GT)."""
    return disp_error_image(disparity_px, gt_disparity_px, gt_valid)


def net_pixel(u: float, v: float, image_wh: tuple[int, int], net_wh: tuple[int, int]) -> tuple[int, int]:
    """The VSN pixel (column, row) under original-image pixel (u, v) (pixel-centre convention)."""
    (w_img, h_img), (w_net, h_net) = image_wh, net_wh
    un = int(round((u + 0.5) * w_net / w_img - 0.5))
    vn = int(round((v + 0.5) * h_net / h_img - 0.5))
    return int(np.clip(un, 0, w_net - 1)), int(np.clip(vn, 0, h_net - 1))


def distribution_plot(prob: np.ndarray, expectation_px: float | None = None,
                      final_px: float | None = None, width: int = 360,
                      height: int = 160) -> np.ndarray:
    """Bar plot of one pixel's distribution over disparities.

    Drawn with cv2 (a few rectangles and lines) so the server needs no plotting library.

    Args:
        prob: (D,) P_d of the pixel. expectation_px: sum_d d P_d (yellow line).
        final_px: the final disparity in the same VSN pixels (red line).
    Returns:
        (height, width, 3) uint8 RGB.
    """
    import cv2

    p = np.asarray(prob, np.float64)
    n = p.size
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 28, width - 6, 8, height - 22
    pmax = max(float(p.max()), 1e-6)
    bar_w = (right - left) / n
    for d in range(n):
        x0 = int(left + d * bar_w)
        x1 = max(int(left + (d + 1) * bar_w) - 1, x0)
        y0 = int(bottom - (bottom - top) * p[d] / pmax)
        cv2.rectangle(img, (x0, y0), (x1, bottom), (60, 110, 200), thickness=-1)
    cv2.line(img, (left, bottom), (right, bottom), (0, 0, 0), 1)
    for d in (0, n // 2, n - 1):
        x = int(left + (d + 0.5) * bar_w)
        cv2.putText(img, str(d), (x - 6, height - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    cv2.putText(img, f"{pmax:.2f}", (1, top + 8), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 0, 0), 1)
    for value, colour in ((expectation_px, (230, 160, 0)), (final_px, (220, 0, 0))):
        if value is not None and np.isfinite(value):
            x = int(left + (float(value) + 0.5) * bar_w)
            cv2.line(img, (x, top), (x, bottom), colour, 2)
    return img


def frame_panels(result, max_disp_px: float, depth_cap_m: float, channel: int,
                 method: str | None = None) -> dict[str, np.ndarray]:
    """Every panel of a ``frames.FrameResult``: name -> (., ., 3) uint8 RGB."""
    from svs_viz.frames import GROUND_TRUTH, PRIMITIVE, SVS

    pred = result.prediction
    method = method or SVS
    panels = {
        "input": result.frame.image,
        "right_synthetic": pred.right_view,
        "disparity_primitive": disparity_panel(result.disparities[PRIMITIVE], max_disp_px),
        "disparity_final": disparity_panel(result.disparities[method], max_disp_px,
                                           result.valid[method]),
        "depth": depth_panel(result.depth_m(method), depth_cap_m),
        "entropy": entropy_panel(result.entropy(), pred.num_disparities),
        "prob_slice": prob_slice_panel(pred.prob_volume, channel, argmax=result.argmax()),
    }
    if result.frame.right is not None:
        panels["right_real"] = result.frame.right
    if GROUND_TRUTH in result.disparities and method != GROUND_TRUTH:
        panels["error"] = error_panel(result.disparities[method], result.frame.gt_disparity_px,
                                      result.frame.gt_valid)
    return panels
