"""Why predictions on a frame may be poor: far from the training images' shape or camera
(KITTI: ``svs_model.camera.KITTI_SIZE_WH``, ``KITTI_FX``), or a scene unlike a street
(indoor: everything near). The status line shows them."""

from __future__ import annotations

import numpy as np

from svs_model.camera import KITTI_FX, KITTI_SIZE_WH, Camera

INDOOR_P90_M = 12.0   # 90 % of a street frame's pixels lie beyond this on KITTI; a room's within


def domain_notes(image_wh: tuple[int, int], camera: Camera, assumed: bool) -> list[str]:
    """Notes on a ``image_wh`` frame with ``camera`` (``assumed``: not the photo's own)."""
    w, h = image_wh
    notes = []
    aspect, train_aspect = w / h, KITTI_SIZE_WH[0] / KITTI_SIZE_WH[1]
    if max(aspect / train_aspect, train_aspect / aspect) > 1.5:
        notes.append(f"aspect ratio {aspect:.2f} (the model was trained on {train_aspect:.2f}, "
                     "KITTI): far from the training images, expect poorer depth")
    fx_kitti = camera.fx * KITTI_SIZE_WH[0] / w
    if not assumed and not 0.6 < fx_kitti / KITTI_FX < 1.6:
        notes.append(f"focal length {camera.fx:.0f} px ({fx_kitti:.0f} px at KITTI's width, "
                     f"trained on {KITTI_FX:.0f}): disparities the model learnt do not fit")
    return notes


def indoor_note(depth_m: np.ndarray) -> str | None:
    """A note when the predicted scene looks indoor (90 % of its finite depths within
    INDOOR_P90_M), None for a street-like one. The model was trained on streets."""
    z = np.asarray(depth_m, np.float32)
    z = z[np.isfinite(z) & (z > 0)]
    if z.size < 100:
        return None
    p90 = float(np.percentile(z, 90))
    if p90 >= INDOOR_P90_M:
        return None
    return (f"looks indoor (90 % of the depths within {p90:.1f} m): the model was trained on "
            "streets (KITTI), expect poorer depth; no ground grid")
