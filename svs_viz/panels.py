"""Panel images of one frame, as small pure functions: every panel is (H, W, 3) uint8 RGB.

Colour ranges are fixed by the caller (max disparity, depth cap, log D) so a sequence of
frames is drawn on one scale."""

from __future__ import annotations

import numpy as np

from svs_model.colormaps import colorize_disparity, colorize_scalar
from svs_model.eval.metrics import disp_error_image

WINNER_RGB = (255, 0, 255)  # magenta: where argmax_d P == the selected channel
NEAREST_DEPTH_M = 2.0       # bright end of the fixed depth colour scale
# magma's darkest 15 % is near black; the far end of the depth scale starts above it so far
# surfaces stay visible against "no estimate" (black)
DEPTH_CMAP_FLOOR = 0.15
BEYOND_CAP_RGB = (176, 196, 222)   # light steel blue: beyond the depth cap, or the sky (+inf)
NO_ESTIMATE_RGB = (0, 0, 0)
LEGEND_HEIGHT = 40
GT_MARK_RGB = (0, 170, 70)  # the ground-truth disparity in the P(d) plot


def disparity_panel(disparity_px: np.ndarray, max_disp_px: float,
                    valid: np.ndarray | None = None) -> np.ndarray:
    """KITTI false colours on a fixed scale 0..max_disp_px; pixels without an estimate black."""
    d = np.asarray(disparity_px, np.float32)
    if valid is not None:
        d = np.where(valid, d, -1.0)
    return colorize_disparity(d, max_disp=max_disp_px)


def _depth_range(depth_cap_m: float) -> tuple[float, float]:
    """(vmin, vmax) of inverse depth handed to magma, vmin lowered so 1 / cap lands on
    DEPTH_CMAP_FLOOR of the colour map rather than on its black end."""
    far, near = 1.0 / depth_cap_m, 1.0 / min(NEAREST_DEPTH_M, depth_cap_m * 0.5)
    return far - DEPTH_CMAP_FLOOR / (1.0 - DEPTH_CMAP_FLOOR) * (near - far), near


def depth_panel(depth_m: np.ndarray, depth_cap_m: float) -> np.ndarray:
    """Inverse depth (near = bright) on the fixed scale [NEAREST_DEPTH_M, depth_cap_m], the
    far end dark purple, not black. Beyond the cap or +inf (the sky): BEYOND_CAP_RGB;
    no estimate (NaN, <= 0): black."""
    z = np.asarray(depth_m, np.float64)
    has = (np.isfinite(z) & (z > 0)) | (z == np.inf)
    ok = has & (z <= depth_cap_m)
    inv = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    vmin, vmax = _depth_range(depth_cap_m)
    out = colorize_scalar(inv, vmin=vmin, vmax=vmax, cmap="magma", valid=ok)
    out[has & ~ok] = BEYOND_CAP_RGB
    return out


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
                      height: int = 170, px_per_channel: float = 1.0,
                      gt_px: float | None = None) -> np.ndarray:
    """Bar plot of one pixel's distribution over disparities, the axis in px of the input.

    Drawn with cv2 (a few rectangles and lines) so the server needs no plotting library.

    Args:
        prob: (D,) P_d of the pixel; channel d is disparity d * ``px_per_channel`` px of
            the input. expectation_px: sum_d d P_d in input px (yellow line).
        final_px: the final disparity in input px (red line).
        gt_px: the ground-truth disparity in input px (green dashed line), when known.
    Returns:
        (height, width, 3) uint8 RGB.
    """
    import cv2

    p = np.asarray(prob, np.float64)
    n = p.size
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 30, width - 8, 8, height - 34
    pmax = max(float(p.max()), 1e-6)
    bar_w = (right - left) / n
    for d in range(n):
        x0 = int(left + d * bar_w)
        x1 = max(int(left + (d + 1) * bar_w) - 1, x0)
        y0 = int(bottom - (bottom - top) * p[d] / pmax)
        cv2.rectangle(img, (x0, y0), (x1, bottom), (60, 110, 200), thickness=-1)
    cv2.line(img, (left, bottom), (right, bottom), (0, 0, 0), 1)
    for d in (0, n // 4, n // 2, 3 * n // 4, n - 1):
        x = int(left + (d + 0.5) * bar_w)
        label = f"{d * px_per_channel:.0f}"
        cv2.putText(img, label, (x - 4 * len(label), bottom + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "disparity (px of the input)", (left, height - 6), cv2.FONT_HERSHEY_SIMPLEX,
                0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{pmax:.2f}", (1, top + 8), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 0, 0), 1)
    for value, colour in ((expectation_px, (230, 160, 0)), (final_px, (220, 0, 0))):
        if value is not None and np.isfinite(value):
            x = int(left + (float(value) / px_per_channel + 0.5) * bar_w)
            cv2.line(img, (x, top), (x, bottom), colour, 2)
    if gt_px is not None and np.isfinite(gt_px):
        x = int(np.clip(left + (float(gt_px) / px_per_channel + 0.5) * bar_w, left, right))
        for y in range(top, bottom, 8):   # dashed, so it reads apart from the red line
            cv2.line(img, (x, y), (x, min(y + 4, bottom)), GT_MARK_RGB, 2)
        cv2.putText(img, "GT", (min(x + 3, right - 16), top + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    GT_MARK_RGB, 1, cv2.LINE_AA)
    return img


# ---------------------------------------------------------------- sizes and legends

def fit_panel(image: np.ndarray, size_wh: tuple[int, int], smooth: bool = False) -> np.ndarray:
    """Resize a panel to ``size_wh``: area filter when shrinking; when enlarging, nearest
    (maps: one network pixel stays one block) or bilinear (``smooth``: photos)."""
    import cv2

    w, h = int(size_wh[0]), int(size_wh[1])
    if image.shape[1] == w and image.shape[0] == h:
        return image
    if image.shape[1] > w and image.shape[0] > h:
        interp = cv2.INTER_AREA
    else:
        interp = cv2.INTER_LINEAR if smooth else cv2.INTER_NEAREST_EXACT
    return cv2.resize(image, (w, h), interpolation=interp)


def display_size(image_wh: tuple[int, int], max_width: int) -> tuple[int, int]:
    """(w, h) with the input's aspect and at most ``max_width`` columns."""
    w, h = image_wh
    if w <= max_width:
        return int(w), int(h)
    return int(max_width), max(1, round(h * max_width / w))


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float = 0.36,
          colour: tuple[int, int, int] = (20, 20, 20)) -> None:
    import cv2

    cv2.putText(img, text, (int(x), int(y)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1,
                cv2.LINE_AA)


def _text_width(text: str, scale: float = 0.36) -> int:
    import cv2

    return cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]


def colour_bar(width: int, colours: np.ndarray, ticks: list[tuple[float, str]], title: str,
               swatches: tuple[tuple[tuple[int, int, int], str], ...] = ()) -> np.ndarray:
    """A legend strip (LEGEND_HEIGHT, width, 3) uint8: ``title`` and ``swatches`` (colour,
    meaning) on top, the colour ramp ``colours`` (N, 3) uint8 (low to high, left to right)
    below, ``ticks`` (position 0..1 along the ramp, label) under it."""
    import cv2

    width = max(int(width), 60)
    img = np.full((LEGEND_HEIGHT, width, 3), 255, np.uint8)
    x0, x1 = 6, width - 6
    ramp = cv2.resize(np.asarray(colours, np.uint8)[None], (x1 - x0, 9),
                      interpolation=cv2.INTER_NEAREST)
    img[15:24, x0:x1] = ramp
    cv2.rectangle(img, (x0 - 1, 14), (x1, 24), (90, 90, 90), 1)
    _text(img, title, x0, 11)
    x = x0 + _text_width(title) + 10
    for rgb, meaning in swatches:
        if x + 12 + _text_width(meaning) > width:
            break
        cv2.rectangle(img, (x, 3), (x + 9, 11), tuple(int(c) for c in rgb), -1)
        cv2.rectangle(img, (x, 3), (x + 9, 11), (90, 90, 90), 1)
        _text(img, meaning, x + 12, 11)
        x += 12 + _text_width(meaning) + 10
    last_right = -10
    for pos, label in ticks:
        tx = x0 + pos * (x1 - x0 - 1)
        cv2.line(img, (int(tx), 24), (int(tx), 27), (60, 60, 60), 1)
        tw = _text_width(label)
        left = int(np.clip(tx - tw / 2, 0, width - tw))
        if left > last_right + 4:   # drop a label that would overlap its neighbour
            _text(img, label, left, 37)
            last_right = left + tw
    return img


def with_legend(panel: np.ndarray, legend: np.ndarray) -> np.ndarray:
    """``panel`` with ``legend`` below it (the legend is drawn at the panel's width)."""
    if legend.shape[1] != panel.shape[1]:
        legend = fit_panel(legend, (panel.shape[1], legend.shape[0]))
    return np.vstack([panel, legend])


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo
    if span <= 0:
        return [lo]
    raw = span / max(n, 1)
    mag = 10 ** np.floor(np.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=raw)
    first = np.ceil(lo / step) * step
    return [float(t) for t in np.arange(first, hi + step * 1e-6, step)]


def _fmt(v: float) -> str:
    return f"{v:g}" if abs(v) >= 1 or v == 0 else f"{v:.2g}"


def disparity_legend(width: int, max_disp_px: float) -> np.ndarray:
    """KITTI false colours 0 .. ``max_disp_px`` (px of the input)."""
    ramp = colorize_disparity(np.linspace(0, max_disp_px, 256)[None], max_disp=max_disp_px)[0]
    ticks = [(t / max_disp_px, _fmt(t)) for t in _nice_ticks(0, max_disp_px)]
    return colour_bar(width, ramp, ticks, "disparity (px of the input)",
                      ((NO_ESTIMATE_RGB, "none"),))


def depth_legend(width: int, depth_cap_m: float) -> np.ndarray:
    """The depth panels' inverse-depth scale with ticks in metres, and the two special
    colours: beyond the cap (the sky, +inf, included) and no estimate."""
    vmin, vmax = _depth_range(depth_cap_m)
    far = 1.0 / depth_cap_m
    inv = np.linspace(far, vmax, 256)
    ramp = colorize_scalar(inv[None], vmin=vmin, vmax=vmax, cmap="magma")[0]
    candidates = (1, 1.5, 2, 3, 5, 10, 20, 40, 80, 150, 300)
    ticks = [((1.0 / z - far) / (vmax - far), _fmt(z)) for z in candidates
             if 1.0 / vmax <= z <= depth_cap_m]
    if all(abs(z - depth_cap_m) > 1e-6 for z in candidates):
        ticks.append((0.0, _fmt(depth_cap_m)))
    ticks.sort()
    return colour_bar(width, ramp, ticks, "depth (m)",
                      ((BEYOND_CAP_RGB, f"> {depth_cap_m:g} m / sky"), (NO_ESTIMATE_RGB, "none")))


def entropy_legend(width: int, num_disparities: int) -> np.ndarray:
    """0 .. log D nats (log D: P uniform over the D disparities)."""
    top = float(np.log(num_disparities))
    ramp = colorize_scalar(np.linspace(0, top, 256)[None], vmin=0, vmax=top, cmap="inferno")[0]
    ticks = [(t / top, _fmt(t)) for t in _nice_ticks(0, top, 4)]
    ticks.append((1.0, f"log {num_disparities}"))
    return colour_bar(width, ramp, ticks, "entropy of P (nats)")


def prob_legend(width: int, channel_px: float | None = None) -> np.ndarray:
    """P_d on 0 .. 1 and the magenta of the pixels whose argmax is d."""
    ramp = colorize_scalar(np.linspace(0, 1, 256)[None], vmin=0, vmax=1, cmap="viridis")[0]
    title = "P_d" if channel_px is None else f"P_d (d = {channel_px:.1f} px)"
    return colour_bar(width, ramp, [(t, _fmt(t)) for t in (0, 0.25, 0.5, 0.75, 1.0)], title,
                      ((WINNER_RGB, "argmax = d"),))


def error_legend(width: int) -> np.ndarray:
    """The KITTI devkit's error bands: n_err = min(err / 3 px, err / (5 % of d)); n_err >= 1
    is a D1 outlier."""
    from svs_model.eval.metrics import KITTI_ERROR_LUT

    ramp = np.repeat(KITTI_ERROR_LUT[:, 2:5].astype(np.uint8), 8, axis=0)
    n = len(KITTI_ERROR_LUT)
    ticks = [(i / n, _fmt(float(KITTI_ERROR_LUT[i, 0]))) for i in range(1, n)]
    return colour_bar(width, ramp, ticks, "error / D1 tolerance (>= 1: outlier)",
                      ((NO_ESTIMATE_RGB, "no GT"),))


def frame_panels(result, max_disp_px: float, depth_cap_m: float, channel: int,
                 method: str | None = None) -> dict[str, np.ndarray]:
    """Every panel of a ``frames.FrameResult`` at the input's size, the colour-mapped ones
    with their colour bar below: name -> (., W, 3) uint8 RGB."""
    from svs_viz.frames import GROUND_TRUTH, PRIMITIVE, SVS

    pred = result.prediction
    method = method or SVS
    h, w = result.frame.image.shape[:2]
    size = (w, h)
    d = pred.num_disparities
    channel_px = channel * pred.px_per_channel  # the warp's scale and baseline ratio
    disp_legend = disparity_legend(w, max_disp_px)
    panels = {
        "input": result.frame.image,
        "right_synthetic": fit_panel(pred.right_view, size, smooth=True),
        "disparity_primitive": with_legend(
            disparity_panel(result.disparities[PRIMITIVE], max_disp_px), disp_legend),
        "disparity_final": with_legend(
            disparity_panel(result.disparities[method], max_disp_px, result.valid[method]),
            disp_legend),
        "depth": with_legend(depth_panel(result.depth_m(method), depth_cap_m),
                             depth_legend(w, depth_cap_m)),
        "entropy": with_legend(fit_panel(entropy_panel(result.entropy(), d), size),
                               entropy_legend(w, d)),
        "prob_slice": with_legend(
            fit_panel(prob_slice_panel(pred.prob_volume, channel, argmax=result.argmax()), size),
            prob_legend(w, channel_px)),
    }
    if result.frame.right is not None:
        panels["right_real"] = result.frame.right
    if GROUND_TRUTH in result.disparities and method != GROUND_TRUTH:
        panels["error"] = with_legend(
            error_panel(result.disparities[method], result.frame.gt_disparity_px,
                        result.frame.gt_valid), error_legend(w))
    return panels
