"""Readable maps: colour ranges fitted to the frame (percentiles) or fixed, a perceptual
colour map for disparity, auto-contrast for the P_d slice. Every map is (H, W, 3) uint8 RGB
and every legend keeps its units (metres, pixels of the input, probability)."""

from __future__ import annotations

import numpy as np

from svs_model.colormaps import colorize_disparity, colorize_scalar
from svs_viz.panels import (
    BEYOND_CAP_RGB,
    DEPTH_CMAP_FLOOR,
    NEAREST_DEPTH_M,
    NO_ESTIMATE_RGB,
    WINNER_RGB,
    _fmt,
    _nice_ticks,
    colour_bar,
)

RANGE_MODES = ("frame (2-98 %)", "fixed")
DISPARITY_CMAPS = ("plasma", "KITTI")     # plasma: perceptually uniform, colour-blind safe
PERCENTILES = (2.0, 98.0)
SKY_PERCENTILE = 98.0   # "hide sky and far": points beyond this percentile of depth


def depth_range_m(depth_m: np.ndarray, depth_cap_m: float, mode: str = RANGE_MODES[0],
                  ) -> tuple[float, float]:
    """(near, far) metres the depth colours span: the frame's 2nd and 98th percentile of
    finite depths within the cap, or the fixed NEAREST_DEPTH_M .. cap."""
    cap = float(depth_cap_m)
    fixed = (min(NEAREST_DEPTH_M, cap * 0.5), cap)
    if mode == "fixed":
        return fixed
    z = np.asarray(depth_m, np.float64)
    z = z[np.isfinite(z) & (z > 0) & (z <= cap)]
    if z.size < 16:
        return fixed
    near, far = (float(v) for v in np.percentile(z, PERCENTILES))
    if far < near * 1.05:   # a flat frame: keep a usable span
        near, far = near / 1.1, near * 1.2
    return max(near, 1e-3), far


def _inverse_range(near_m: float, far_m: float) -> tuple[float, float]:
    """(vmin, vmax) of inverse depth for magma, vmin lowered so 1 / far lands on
    DEPTH_CMAP_FLOOR (not on magma's near-black end)."""
    lo, hi = 1.0 / far_m, 1.0 / near_m
    return lo - DEPTH_CMAP_FLOOR / (1.0 - DEPTH_CMAP_FLOOR) * (hi - lo), hi


def depth_map(depth_m: np.ndarray, near_m: float, far_m: float, depth_cap_m: float) -> np.ndarray:
    """Inverse depth in magma from ``near_m`` (bright) to ``far_m`` (dark purple; farther
    but within the cap: clipped to it). Beyond the cap or +inf (the sky): BEYOND_CAP_RGB;
    no estimate (NaN, <= 0): black."""
    z = np.asarray(depth_m, np.float64)
    has = (np.isfinite(z) & (z > 0)) | (z == np.inf)
    ok = has & (z <= depth_cap_m)
    inv = np.where(ok, 1.0 / np.where(ok, z, 1.0), 0.0)
    vmin, vmax = _inverse_range(near_m, far_m)
    inv = np.clip(inv, 1.0 / far_m, vmax)
    out = colorize_scalar(inv, vmin=vmin, vmax=vmax, cmap="magma", valid=ok)
    out[has & ~ok] = BEYOND_CAP_RGB
    return out


def depth_map_legend(width: int, near_m: float, far_m: float, depth_cap_m: float) -> np.ndarray:
    """The depth colours' scale with ticks in metres (far on the left, as the ramp)."""
    vmin, vmax = _inverse_range(near_m, far_m)
    lo = 1.0 / far_m
    ramp = colorize_scalar(np.linspace(lo, vmax, 256)[None], vmin=vmin, vmax=vmax, cmap="magma")[0]
    ticks = []
    for z in (0.5, 1, 1.5, 2, 3, 5, 7, 10, 15, 20, 30, 40, 60, 80, 150, 300):
        if near_m <= z <= far_m:
            ticks.append(((1.0 / z - lo) / (vmax - lo), _fmt(z)))
    ticks += [(0.0, f"{far_m:.3g}"), (1.0, f"{near_m:.3g}")]
    ticks.sort()
    return colour_bar(width, ramp, ticks, "depth (m)",
                      ((BEYOND_CAP_RGB, f"> {depth_cap_m:g} m / sky"), (NO_ESTIMATE_RGB, "none")))


def disparity_range_px(disparity_px: np.ndarray, valid: np.ndarray, max_disp_px: float,
                       mode: str = RANGE_MODES[0]) -> float:
    """Top of the disparity colours: the frame's 98th percentile, or the model's maximum."""
    if mode == "fixed":
        return float(max_disp_px)
    d = np.asarray(disparity_px, np.float64)[np.asarray(valid, bool)]
    d = d[np.isfinite(d) & (d > 0)]
    if d.size < 16:
        return float(max_disp_px)
    return float(max(np.percentile(d, PERCENTILES[1]), 1.0))


def disparity_map(disparity_px: np.ndarray, top_px: float, valid: np.ndarray | None = None,
                  cmap: str = DISPARITY_CMAPS[0]) -> np.ndarray:
    """Disparity 0 .. ``top_px`` in ``cmap`` (plasma, or the KITTI devkit's false colours);
    pixels without an estimate black."""
    d = np.asarray(disparity_px, np.float32)
    ok = np.isfinite(d) if valid is None else (np.asarray(valid, bool) & np.isfinite(d))
    if cmap == "KITTI":
        return colorize_disparity(np.where(ok, d, -1.0), max_disp=top_px)
    return colorize_scalar(np.clip(d, 0, top_px), vmin=0.0, vmax=float(top_px), cmap=cmap, valid=ok)


def disparity_map_legend(width: int, top_px: float, cmap: str = DISPARITY_CMAPS[0]) -> np.ndarray:
    ramp = disparity_map(np.linspace(0, top_px, 256)[None], top_px, cmap=cmap)[0]
    ticks = [(t / top_px, _fmt(t)) for t in _nice_ticks(0, top_px)]
    return colour_bar(width, ramp, ticks, "disparity (px of the input)", ((NO_ESTIMATE_RGB, "none"),))


def prob_top(prob_slice: np.ndarray, auto: bool = True) -> float:
    """Top of the P_d colours: 1, or (auto-contrast) the slice's 99.5th percentile."""
    if not auto:
        return 1.0
    return float(np.clip(np.percentile(prob_slice, 99.5), 1e-3, 1.0))


def prob_slice_map(prob_volume: np.ndarray, channel: int, argmax: np.ndarray, top: float,
                   ) -> np.ndarray:
    """P_d of channel ``channel`` on 0 .. ``top`` (viridis), pixels whose argmax is d magenta.
    prob_volume: (D, h, w); argmax: (h, w). Returns (h, w, 3) uint8."""
    d = int(np.clip(channel, 0, prob_volume.shape[0] - 1))
    panel = colorize_scalar(np.minimum(prob_volume[d], top), vmin=0.0, vmax=top, cmap="viridis")
    panel[argmax == d] = WINNER_RGB
    return panel


def prob_slice_legend(width: int, top: float, channel_px: float) -> np.ndarray:
    ramp = colorize_scalar(np.linspace(0, top, 256)[None], vmin=0, vmax=top, cmap="viridis")[0]
    ticks = [(t / top, _fmt(t)) for t in _nice_ticks(0, top, 4)]
    title = f"P_d (d = {channel_px:.1f} px)" + (f", 0 .. {top:.2g}" if top < 1 else "")
    return colour_bar(width, ramp, ticks, title, ((WINNER_RGB, "argmax = d"),))


def sky_far_limit(depth_m: np.ndarray, depth_cap_m: float) -> float:
    """Depth (m) beyond which "hide sky and far" drops points: the SKY_PERCENTILE of the
    finite depths within the cap."""
    z = np.asarray(depth_m, np.float64)
    z = z[np.isfinite(z) & (z > 0) & (z <= depth_cap_m)]
    return float(np.percentile(z, SKY_PERCENTILE)) if z.size else float(depth_cap_m)
