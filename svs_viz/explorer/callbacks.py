"""The widget callbacks of a visitor's page (mixed into ``Session``): each reads its own
tab's widgets and updates only that tab. ``guarded`` keeps an exception in a callback from
reaching viser: it is logged and shown in the page."""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

from svs_model.errors import SVSError

log = logging.getLogger("svs_viz.explorer")


def guarded(fn: Callable) -> Callable:
    """Run a widget callback; log an exception and show it instead of letting it escape."""

    @functools.wraps(fn)
    def wrapper(self, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except Exception as e:  # noqa: BLE001 - a viewer callback must never take the server down
            if isinstance(e, SVSError):
                log.warning("%s: %s", fn.__name__, e)
            else:
                log.exception("callback %s failed", fn.__name__)
            self.errors.append(f"{fn.__name__}: {e}")
            self.status_md.content = f"**error** in {fn.__name__}: {e}"
            return None

    return wrapper


class Callbacks:
    """Mixed into ``Session``."""

    @guarded
    def on_nav(self, _event) -> None:
        keys = self.frame_keys
        step = -1 if self.nav.value == "previous" else 1
        self.show_frame(keys[(self.index + step) % len(keys)])

    @guarded
    def on_frame_pick(self, _event) -> None:
        keys = self.frame_keys
        names = [self.app.frame_name(k) for k in keys]
        if self.frame_pick.value in names and names.index(self.frame_pick.value) != self.index:
            self.show_frame(keys[names.index(self.frame_pick.value)])

    @guarded
    def on_example(self, _event) -> None:
        self.show_frame(self.app.example_key(self.examples.value))
        self.set_view("home")

    @guarded
    def on_model(self, _event) -> None:
        """Another checkpoint: re-run the current frame with it and say how long it took."""
        import time

        name = self.model_pick.value
        if name == self.state.model:
            return
        t0 = time.perf_counter()
        previous = self.state.model
        self.state.model = name
        try:
            self.show_frame(self.state.frame_key)
        except Exception:
            self.state.model = previous
            self.model_pick.value = previous
            raise
        self.status_md.content = (f"checkpoint **{name}**: {self.app.frame_name(self.state.frame_key)} "
                                  f"re-run in {time.perf_counter() - t0:.1f} s")

    @guarded
    def on_method(self, _event) -> None:
        with self.busy("method"):
            self.update_method()
            self._draw_grid()
            if self.selected_pixel is not None:
                self.select_pixel(*self.selected_pixel)
            else:
                self._send_panels()

    @guarded
    def on_view(self, _event) -> None:
        self.set_view(self.view_buttons.value)

    @guarded
    def on_grid(self, _event) -> None:
        self._draw_grid()

    @guarded
    def on_pixel_text(self, _event) -> None:
        """Typed "u, v" or a click on a map (the page script writes it here)."""
        from svs_viz.explorer.picking import parse_pixel_field

        text = self.pixel_text.value
        if not text.strip():
            return
        picked = parse_pixel_field(text, self.image_wh, self.display_wh)
        if picked is None:
            if not text.startswith("panel:"):
                self.pixel_md.content = f"`{text}` names no pixel of the {self.image_wh[0]}x" \
                                        f"{self.image_wh[1]} input (type u, v)"
            return
        self.select_pixel(*picked)

    @guarded
    def on_slice_option(self, _event) -> None:
        self.update_slice()

    @guarded
    def on_depth_option(self, _event) -> None:
        with self.lock:
            self.update_method()
            self._send_panels()

    @guarded
    def on_cloud_option(self, _event) -> None:
        self.update_cloud()

    @guarded
    def on_compare(self, _event) -> None:
        self.update_compare()

    @guarded
    def on_point_size(self, _event) -> None:
        if self.cloud_handle is not None:
            self.cloud_handle.point_size = float(self.point_size.value)
        if self.gt_handle is not None:
            self.gt_handle.point_size = float(self.point_size.value) * 0.6

    @guarded
    def on_scene_click(self, event) -> None:
        picked = self.pick_pixel(event.ray_origin, event.ray_direction)
        if picked is None:
            self.pixel_md.content = ("nothing under the click: aim at a point of the cloud, "
                                     "at the image on the camera frustum, or click a map")
            return
        self.select_pixel(*picked)

    @guarded
    def on_export(self, _event) -> None:
        self.export_md.content = f"wrote `{self.export()}` on the server"

    @guarded
    def on_download(self, kind: str, event) -> None:
        with self.busy(f"download {kind}"):
            name, data = self.download(kind)
        client = getattr(event, "client", None)
        (client if client is not None else self.api).send_file_download(name, data, save_immediately=True)
        self.export_md.content = f"sent `{name}` ({len(data) / 1e6:.2f} MB) to the browser"
