"""Colour maps for disparity, depth and scalar maps. Every function returns (H, W, 3)
uint8 RGB; pixels without a value are black."""

from __future__ import annotations

import numpy as np

from svs_model.errors import SVSError

# KITTI devkit io_disp.h writeFalseColors: (R, G, B, bin weight) knots, black -> white.
KITTI_DISP_MAP = np.array([
    [0, 0, 0, 114], [0, 0, 1, 185], [1, 0, 0, 114], [1, 0, 1, 174],
    [0, 1, 0, 114], [0, 1, 1, 185], [1, 1, 0, 114], [1, 1, 1, 0],
], dtype=np.float64)

CMAP_NAMES = ("magma", "inferno", "plasma", "viridis", "cividis", "turbo", "jet", "bone", "hot")


def colorize_disparity(disp_px: np.ndarray, max_disp: float | None = None) -> np.ndarray:
    """The KITTI devkit's disparity false colours (``DisparityImage::writeColor``).

    Args:
        disp_px: (H, W) disparity in px; negative / NaN = none (drawn black, like 0).
        max_disp: disparity drawn white; None or <= 1 -> max(max disparity, 1) as the devkit.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    disp_px = np.asarray(disp_px)
    if disp_px.ndim != 2:
        raise SVSError(f"colorize_disparity: expected (H, W), got {disp_px.shape}")
    if max_disp is None or max_disp <= 1.0:
        finite = disp_px[np.isfinite(disp_px)] if disp_px.size else disp_px
        max_disp = max(float(finite.max()) if finite.size else 0.0, 1.0)
    # ~100 bytes of float64 temporaries per pixel: blocks of rows bound the memory (a 49 MP
    # photo's colours took 5 GB in one piece)
    rows = max(1, COLOUR_BLOCK_PIXELS // max(1, disp_px.shape[1]))
    out = np.empty((*disp_px.shape, 3), np.uint8)
    for top in range(0, disp_px.shape[0], rows):
        out[top:top + rows] = _kitti_colours(disp_px[top:top + rows], max_disp)
    return out


COLOUR_BLOCK_PIXELS = 1 << 18


def _kitti_colours(disp_px: np.ndarray, max_disp: float) -> np.ndarray:
    """``colorize_disparity`` of one block of rows, for a given ``max_disp``."""
    d = np.nan_to_num(np.asarray(disp_px, np.float64), nan=-1.0, posinf=-1.0, neginf=-1.0)
    knots = KITTI_DISP_MAP
    total = knots[:, 3].sum()
    weights = total / knots[:7, 3]
    cumsum = np.concatenate([[0.0], np.cumsum(knots[:7, 3] / total)])
    val = np.clip(d / max_disp, 0.0, 1.0)
    # bin i: first i with val < cumsum[i + 1]; values at 1.0 fall in the last bin (6)
    i = np.minimum(np.searchsorted(cumsum[1:], val, side="right"), 6)
    wgt = (1.0 - (val - cumsum[i]) * weights[i])[..., None]
    rgb = (wgt * knots[i, :3] + (1.0 - wgt) * knots[i + 1, :3]) * 255.0
    return np.clip(rgb, 0, 255).astype(np.uint8)  # the devkit truncates, as astype does


def _cv2_cmap(name: str) -> int:
    import cv2

    if name not in CMAP_NAMES:
        raise SVSError(f"colour map: expected one of {', '.join(CMAP_NAMES)}, got {name!r}")
    return getattr(cv2, f"COLORMAP_{name.upper()}")


def colorize_scalar(x: np.ndarray, vmin: float | None = None, vmax: float | None = None,
                    cmap: str = "viridis", valid: np.ndarray | None = None) -> np.ndarray:
    """Map a scalar image (entropy, error, confidence) through an OpenCV colour map.

    Args:
        x: (H, W) values; NaN / inf = none. vmin, vmax: the range mapped to the colour
            map's ends (default: min / max of the finite, valid values).
        cmap: one of ``CMAP_NAMES``. valid: (H, W) bool of the pixels to draw, or None.
    Returns:
        (H, W, 3) uint8 RGB, black where not drawn.
    """
    import cv2

    a = np.asarray(x, np.float64)
    if a.ndim != 2:
        raise SVSError(f"colorize_scalar: expected (H, W), got {a.shape}")
    ok = np.isfinite(a) if valid is None else (np.isfinite(a) & np.asarray(valid, bool))
    lo = vmin if vmin is not None else (float(a[ok].min()) if ok.any() else 0.0)
    hi = vmax if vmax is not None else (float(a[ok].max()) if ok.any() else 1.0)
    scale = hi - lo if hi > lo else 1.0
    norm = np.clip((np.where(ok, a, lo) - lo) / scale, 0.0, 1.0)
    bgr = cv2.applyColorMap(np.round(norm * 255.0).astype(np.uint8), _cv2_cmap(cmap))
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    rgb[~ok] = 0
    return rgb


def colorize_depth(depth_m: np.ndarray, max_depth_m: float | None = 80.0,
                   cmap: str = "magma", percentile: float = 95.0) -> np.ndarray:
    """Depth shown as inverse depth (near = bright), as monodepth2 shows disparity.

    Args:
        depth_m: (H, W) metres; <= 0, NaN or inf = none (black). Depths beyond
            ``max_depth_m`` are drawn as the far end.
        cmap: one of ``CMAP_NAMES``. percentile: inverse depth mapped to the bright end
            (robust to a few very near pixels).
    Returns:
        (H, W, 3) uint8 RGB.
    """
    z = np.asarray(depth_m, np.float64)
    if z.ndim != 2:
        raise SVSError(f"colorize_depth: expected (H, W), got {z.shape}")
    ok = np.isfinite(z) & (z > 0)
    inv = np.zeros_like(z)
    inv[ok] = 1.0 / (np.minimum(z[ok], max_depth_m) if max_depth_m else z[ok])
    if not ok.any():
        return np.zeros(z.shape + (3,), np.uint8)
    vmax = float(np.percentile(inv[ok], percentile))
    vmin = 1.0 / max_depth_m if max_depth_m else float(inv[ok].min())
    return colorize_scalar(inv, vmin=vmin, vmax=max(vmax, vmin + 1e-9), cmap=cmap, valid=ok)
