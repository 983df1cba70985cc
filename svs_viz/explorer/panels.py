"""A visitor's 2D maps (mixed into ``Session``): depth and disparity ranged to the frame or
fixed, the error against GT, P_d with auto-contrast, the wipe; each with its colour bar in
metres or pixels, and the picked pixel's cross-hair."""

from __future__ import annotations

import numpy as np

from svs_viz.explorer import picking
from svs_viz.explorer.controls import COLOUR_MODES, COMPARE_SOURCES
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
from svs_viz.explorer.scores import scores_markdown
from svs_viz.frames import GROUND_TRUTH
from svs_viz.panels import error_legend, error_panel, fit_panel, with_legend


class MapsMixin:
    """Mixed into ``Session``."""

    def _has_error(self, method: str) -> bool:
        return GROUND_TRUTH in self.result.disparities and method != GROUND_TRUTH

    def update_method(self) -> None:
        """Disparity, depth and error maps, the scores and the cloud of the selected method."""
        with self.lock:
            res, method = self.result, self.method.value
            wd = self.display_wh[0]
            top = disparity_range_px(res.disparities[method], res.valid[method],
                                     res.max_disparity_px, self.range_mode.value)
            cmap = self.disp_cmap.value
            self._base["disparity"] = with_legend(
                self._fit(disparity_map(res.disparities[method], top, res.valid[method], cmap)),
                disparity_map_legend(wd, top, cmap))
            has_err = self._has_error(method)
            self.panels["error"].visible = has_err
            if has_err:
                self._base["error"] = with_legend(self._fit(self._error_image(method)), error_legend(wd))
            modes = COLOUR_MODES if has_err else tuple(m for m in COLOUR_MODES if m != "error")
            if tuple(self.colour_mode.options) != modes:
                if self.colour_mode.value not in modes:
                    self.colour_mode.value = "RGB"
                self.colour_mode.options = modes
            self.scores_md.content = scores_markdown(self.scores, method)
            self.update_header()
            self._update_depth_panel()
            self.update_cloud()

    def depth_range(self) -> tuple[float, float]:
        return depth_range_m(self.result.depth_m(self.method.value), float(self.depth_cap.value),
                             self.range_mode.value)

    def _update_depth_panel(self) -> None:
        w, h = self.display_wh
        depth = fit_panel(self.result.depth_m(self.method.value), (w, h))   # nearest: keeps inf / NaN
        cap = float(self.depth_cap.value)
        near, far = self.depth_range()
        self._base["depth"] = with_legend(depth_map(depth, near, far, cap),
                                          depth_map_legend(w, near, far, cap))

    def _error_image(self, method: str) -> np.ndarray:
        key = f"error:{method}"
        if key not in self.result._cache:
            f = self.result.frame
            self.result._cache[key] = error_panel(self.result.disparities[method],
                                                  f.gt_disparity_px, f.gt_valid)
        return self.result._cache[key]

    def update_slice(self) -> None:
        """P_d of the selected channel (auto-contrast: on 0 .. its 99.5th percentile)."""
        with self.lock:
            pred = self.result.prediction
            ch = int(self.channel.value)
            top = prob_top(pred.prob_volume[min(ch, pred.num_disparities - 1)], self.auto_contrast.value)
            panel = prob_slice_map(pred.prob_volume, ch, self.result.argmax(), top)
            channel_px = ch * pred.px_per_channel
            self._base["prob_slice"] = with_legend(self._fit(panel),
                                                   prob_slice_legend(self.display_wh[0], top, channel_px))
            self._send("prob_slice")

    def update_compare(self) -> None:
        a_name, b_name = COMPARE_SOURCES[self.compare_pair.value]
        if b_name == "right_real" and "right_real" not in self._base:
            b_name = "right"
        a, b = self._base[a_name], self._base[b_name]
        h = self.display_wh[1]   # colour bars differ in height from photos: the image parts
        out = b[:h].copy()
        x = int(round(np.clip(float(self.compare_pos.value), 0.0, 1.0) * a.shape[1]))
        out[:, :x] = a[:h, :x]
        out[:, max(x - 1, 0):x + 1] = 255
        self.compare_image.image = out

    def _send(self, name: str) -> None:
        img = self._base.get(name)
        if img is None:
            return
        if self.selected_pixel is not None:
            img = picking.crosshair(img, *self.selected_pixel, self.image_wh)
        (self.slice_image if name == "prob_slice" else self.panels[name]).image = img

    def _send_panels(self) -> None:
        for name in self._base:
            self._send(name)
        self.update_compare()

