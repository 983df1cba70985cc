"""A visitor's 2D maps: depth and disparity ranged to the frame or fixed, the error against
GT, P_d with auto-contrast, the comparison (a wipe or side by side, of any two maps and
optionally another checkpoint), the geometry views; each with its colour bar in metres or
pixels, the picked pixel's cross-hair and the measured segment."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from svs_viz.explorer import picking
from svs_viz.explorer.controls import COMPARE_KEYS, SAME_CHECKPOINT
from svs_viz.explorer.maps import (
    depth_map,
    depth_map_legend,
    depth_range_m,
    disparity_map,
    disparity_map_legend,
    disparity_range_px,
    prob_slice_legend,
    prob_slice_map,
    prob_top,
)
from svs_viz.explorer.tab import Tab
from svs_viz.frames import GROUND_TRUTH, FrameResult
from svs_viz.panels import (
    display_size,
    entropy_legend,
    entropy_panel,
    error_legend,
    error_panel,
    fit_panel,
    with_legend,
)

PANEL_WIDTH = 640            # maps are sent at the input's aspect, at most this wide


@dataclass(frozen=True)
class MapStyle:
    """How the maps are coloured: the range mode, the disparity colour map, the depth cap."""

    range_mode: str
    cmap: str
    depth_cap_m: float


def has_error(result: FrameResult, method: str) -> bool:
    return GROUND_TRUTH in result.disparities and method != GROUND_TRUTH


def error_image(result: FrameResult, method: str) -> np.ndarray:
    """(H, W, 3) uint8 KITTI error colours of ``method`` against the GT (computed once)."""
    key = f"error:{method}"
    if key not in result._cache:
        f = result.frame
        result._cache[key] = error_panel(result.disparities[method], f.gt_disparity_px, f.gt_valid)
    return result._cache[key]


def method_maps(result: FrameResult, method: str, style: MapStyle) -> dict[str, np.ndarray]:
    """The method-dependent maps of ``result`` at display size, with colour bars:
    disparity, depth and (with GT) error."""
    wd, hd = display_wh = display_size(result.frame.image.shape[1::-1], PANEL_WIDTH)
    top = disparity_range_px(result.disparities[method], result.valid[method],
                             result.max_disparity_px, style.range_mode)
    out = {"disparity": with_legend(
        fit_panel(disparity_map(result.disparities[method], top, result.valid[method], style.cmap),
                  display_wh), disparity_map_legend(wd, top, style.cmap))}
    if has_error(result, method):
        out["error"] = with_legend(fit_panel(error_image(result, method), display_wh), error_legend(wd))
    depth_m = result.depth_m(method)
    near, far = depth_range_m(depth_m, style.depth_cap_m, style.range_mode)
    depth = fit_panel(depth_m, (wd, hd))   # nearest: keeps inf / NaN
    out["depth"] = with_legend(depth_map(depth, near, far, style.depth_cap_m),
                               depth_map_legend(wd, near, far, style.depth_cap_m))
    return out


def frame_maps(result: FrameResult) -> dict[str, np.ndarray]:
    """The method-independent maps of ``result`` at display size: input, views, entropy."""
    display_wh = display_size(result.frame.image.shape[1::-1], PANEL_WIDTH)
    pred, d = result.prediction, result.prediction.num_disparities
    out = {"input": fit_panel(result.frame.image, display_wh, smooth=True),
           "right": fit_panel(pred.right_view, display_wh, smooth=True),
           "entropy": with_legend(fit_panel(entropy_panel(result.entropy(), d), display_wh),
                                  entropy_legend(display_wh[0], d))}
    if result.frame.right is not None:
        out["right_real"] = fit_panel(result.frame.right, display_wh, smooth=True)
    return out


class MapPanels:
    """The maps of one session: what was rendered (``base``, by panel name) and what is sent."""

    def __init__(self, session: Tab):
        self.session = session
        self.base: dict[str, np.ndarray] = {}

    @property
    def style(self) -> MapStyle:
        ui = self.session.ui
        return MapStyle(ui.maps.range_mode.value, ui.maps.disp_cmap.value, float(ui.view.depth_cap.value))

    def load_frame(self, result: FrameResult) -> None:
        """Render the method-independent maps of a new frame."""
        self.base.clear()
        self.base.update(frame_maps(result))
        self.session.ui.maps.panels["right_real"].visible = result.frame.right is not None

    def update_method(self, result: FrameResult, method: str) -> None:
        self.base.pop("error", None)
        self.base.update(method_maps(result, method, self.style))
        self.session.ui.maps.panels["error"].visible = "error" in self.base

    def update_slice(self) -> None:
        """P_d of the selected channel (auto-contrast: on 0 .. its 99.5th percentile)."""
        s = self.session
        with s.lock:
            pred, m = s.result.prediction, s.ui.maps
            ch = int(m.channel.value)
            top = prob_top(pred.prob_volume[min(ch, pred.num_disparities - 1)], m.auto_contrast.value)
            panel = prob_slice_map(pred.prob_volume, ch, s.result.argmax(), top)
            channel_px = ch * pred.px_per_channel
            self.base["prob_slice"] = with_legend(fit_panel(panel, s.display_wh),
                                                  prob_slice_legend(s.display_wh[0], top, channel_px))
            self.send("prob_slice")

    def _compare_side(self, name: str, model: str | None) -> np.ndarray:
        """A map for the comparison: this view's, or ``model``'s of the same frame."""
        s = self.session
        key = COMPARE_KEYS[name]
        if model is None:
            img = self.base.get(key)
            return img if img is not None else self.base["input"]
        other = s.app.result(s.state.frame_key, model, s.camera_override)
        maps = frame_maps(other) | method_maps(other, s.ui.frame.method.value
                                               if s.ui.frame.method.value in other.disparities
                                               else "SVS", self.style)
        return maps.get(key, maps["input"])

    def update_compare(self) -> None:
        """The wipe (left of the line: map A; right: map B) or A and B side by side; B may
        come from another checkpoint."""
        import cv2

        s = self.session
        m = s.ui.maps
        h = s.display_wh[1]   # colour bars differ in height from photos: the image parts
        other = None if m.compare_model.value == SAME_CHECKPOINT else m.compare_model.value
        a = self._compare_side(m.compare_a.value, None)[:h]
        b = self._compare_side(m.compare_b.value, other)[:h]
        if m.compare_layout.value == "side by side":
            half = (a.shape[1] // 2, h // 2)
            out = np.full((h // 2 + 18, a.shape[1], 3), 255, np.uint8)
            out[:half[1], :half[0]] = cv2.resize(a, half, interpolation=cv2.INTER_AREA)
            out[:half[1], half[0]:2 * half[0]] = cv2.resize(b, half, interpolation=cv2.INTER_AREA)
            for x, text in ((4, f"{m.compare_a.value} ({s.state.model})"),
                            (half[0] + 4, f"{m.compare_b.value} ({other or s.state.model})")):
                cv2.putText(out, text[:48], (x, h // 2 + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.36,
                            (40, 40, 40), 1, cv2.LINE_AA)
        else:
            out = b.copy()
            x = int(round(np.clip(float(m.compare_pos.value), 0.0, 1.0) * a.shape[1]))
            out[:, :x] = a[:, :x]
            out[:, max(x - 1, 0):x + 1] = 255
        m.compare_image.image = out

    def send(self, name: str) -> None:
        s = self.session
        img = self.base.get(name)
        if img is None:
            return
        if s.selected_pixel is not None:
            img = picking.crosshair(img, *s.selected_pixel, s.image_wh)
        if len(s.measure_pixels) == 2:
            img = picking.segment(img, s.measure_pixels[0], s.measure_pixels[1], s.image_wh)
        m = s.ui.maps
        (m.slice_image if name == "prob_slice" else m.panels[name]).image = img

    def send_all(self) -> None:
        for name in list(self.base):
            self.send(name)
        self.update_compare()
