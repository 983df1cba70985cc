"""The page's camera presets: KITTI's camera, a phone's 26 mm-equivalent lens, a custom
horizontal field of view or fx. Each gives square pixels, the principal point at the image
centre and the typed baseline; the visitor re-runs the frame with it."""

from __future__ import annotations

import math

from svs_model.camera import KITTI_BASELINE_M, KITTI_FX, KITTI_SIZE_WH, Camera, check_camera

FULL_FRAME_WIDTH_MM = 36.0   # a 35 mm-equivalent focal length is relative to this width
PHONE_FOCAL_35MM = 26.0      # a phone's main camera, as phones state it
PRESETS = {
    "the frame's camera": "as resolved when the frame was loaded",
    "KITTI": "fx 721.5 px at 1242 px wide (81.2 degrees across)",
    "phone (26 mm equivalent)": "69.4 degrees across",
    "custom field of view": "the field below",
    "custom fx": "the fx below",
}


def fx_of_fov(width_px: int, fov_deg: float) -> float:
    """fx (px) of a camera ``width_px`` wide whose horizontal field of view is ``fov_deg``."""
    return width_px / 2.0 / math.tan(math.radians(fov_deg) / 2.0)


def fov_of_fx(width_px: int, fx_px: float) -> float:
    """Horizontal field of view (degrees) of fx (px) across ``width_px``."""
    return math.degrees(2.0 * math.atan(width_px / 2.0 / fx_px))


def preset_fx(preset: str, width_px: int, fov_deg: float, fx_px: float) -> float:
    """fx (px) of ``preset`` (a key of PRESETS but the first) for an image ``width_px`` wide."""
    if preset == "KITTI":
        return KITTI_FX * width_px / KITTI_SIZE_WH[0]
    if preset == "phone (26 mm equivalent)":
        return width_px * PHONE_FOCAL_35MM / FULL_FRAME_WIDTH_MM
    if preset == "custom field of view":
        return fx_of_fov(width_px, fov_deg)
    if preset == "custom fx":
        return float(fx_px)
    raise ValueError(f"unknown camera preset {preset!r}")


def preset_camera(preset: str, width: int, height: int, fov_deg: float, fx_px: float,
                  baseline_m: float = KITTI_BASELINE_M) -> Camera:
    """The camera of ``preset`` for a ``width`` x ``height`` image; SVSError (the CLI's
    camera check) when the numbers cannot give a usable depth."""
    if preset == "custom field of view" and not 0.0 < float(fov_deg) < 180.0:
        from svs_model.errors import SVSError

        raise SVSError(f"field of view must lie between 0 and 180 degrees, got {fov_deg:g}")
    fx = preset_fx(preset, width, fov_deg, fx_px)
    check_camera(fx, baseline_m, names={"baseline_m": "baseline"})
    return Camera(fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, baseline_m=float(baseline_m),
                  width=int(width), height=int(height))
