"""The widget callbacks of a visitor's page: ``Callbacks`` reads its own tab's widgets and
updates only that tab; ``wire`` connects them. ``guarded`` keeps an exception in a
callback from reaching viser: it is logged in one line and shown in the page."""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable

from svs_model.errors import SVSError
from svs_viz.explorer.controls import Controls
from svs_viz.explorer.tab import Tab

log = logging.getLogger("svs_viz.explorer")


def guarded(fn: Callable) -> Callable:
    """Run a widget callback of an object with a ``session``; log an exception (SVSError:
    one line, else with its traceback) and show it in the tab instead of letting it escape."""

    @functools.wraps(fn)
    def wrapper(self, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except Exception as e:  # noqa: BLE001 - a viewer callback must never take the server down
            if isinstance(e, SVSError):
                log.warning("%s: %s", fn.__name__, e)
            else:
                log.exception("callback %s failed", fn.__name__)
            session = self.session
            session.errors.append(f"{fn.__name__}: {e}")
            session.ui.header.status_md.content = f"**error:** {e}" if isinstance(e, SVSError) \
                else f"**error** in {fn.__name__}: {e}"
            return None

    return wrapper


class Callbacks:
    """The callbacks of one session's widgets."""

    def __init__(self, session: Tab):
        self.session = session

    @guarded
    def on_nav(self, _event) -> None:
        s = self.session
        keys = s.frame_keys
        step = -1 if s.ui.frame.nav.value == "previous" else 1
        s.show_frame(keys[(s.index + step) % len(keys)])

    @guarded
    def on_frame_pick(self, _event) -> None:
        s = self.session
        keys = s.frame_keys
        names = [s.app.frame_name(k) for k in keys]
        value = s.ui.frame.frame_pick.value
        if value in names and names.index(value) != s.index:
            s.show_frame(keys[names.index(value)])

    @guarded
    def on_example(self, _event) -> None:
        s = self.session
        s.show_frame(s.app.example_key(s.ui.frame.examples.value))

    @guarded
    def on_model(self, _event) -> None:
        """Another checkpoint: re-run the current frame with it and say how long it took."""
        s = self.session
        name = s.ui.frame.model_pick.value
        if name == s.state.model:
            return
        t0 = time.perf_counter()
        previous = s.state.model
        s.state.model = name
        try:
            s.show_frame(s.state.frame_key, reframe=False)
        except Exception:
            s.state.model = previous
            s.ui.frame.model_pick.value = previous
            raise
        s.set_activity(f"checkpoint **{name}**: {s.app.frame_name(s.state.frame_key)} "
                       f"re-run in {time.perf_counter() - t0:.1f} s")

    @guarded
    def on_method(self, _event) -> None:
        s = self.session
        with s.busy("method"):
            s.update_method()
            s.draw_grid()
            if s.selected_pixel is not None:
                s.select_pixel(*s.selected_pixel, measure=False)
            else:
                s.maps.send_all()

    @guarded
    def on_view(self, _event) -> None:
        self.session.set_view(self.session.ui.view.view_buttons.value)

    @guarded
    def on_grid(self, _event) -> None:
        self.session.draw_grid()

    @guarded
    def on_pixel_text(self, _event) -> None:
        """Typed "u, v" (or "(u, v)")."""
        from svs_viz.explorer.picking import parse_pixel_field

        s = self.session
        text = s.ui.header.pixel_text.value
        if s.setting_pixel_field or not text.strip():
            return
        picked = parse_pixel_field(text, s.image_wh, s.display_wh)
        if picked is None:
            s.ui.header.pixel_md.content = (f"`{text}` names no pixel of the {s.image_wh[0]}x"
                                            f"{s.image_wh[1]} input (type u, v)")
            return
        s.select_pixel(*picked)

    @guarded
    def on_page_event(self, _event) -> None:
        """What the page script saw on a map: a click (a pick), a hover (the readout), a
        drag on the comparison (the wipe). Anything else is ignored."""
        from svs_viz.explorer.picking import parse_page_event, parse_pixel_field

        s = self.session
        kind, payload = parse_page_event(s.ui.header.page_events.value)
        if kind == "wipe":
            s.ui.maps.compare_pos.value = payload   # its callback redraws the wipe
        elif kind in ("panel", "hover"):
            picked = parse_pixel_field(payload, s.image_wh, s.display_wh)
            if picked is None:
                return
            if kind == "hover":
                s.ui.header.pixel_md.content = s.hover_text(*picked)
            else:
                s.show_pixel_field(*picked)
                s.select_pixel(*picked)

    @guarded
    def on_slice_option(self, _event) -> None:
        self.session.maps.update_slice()

    @guarded
    def on_depth_option(self, _event) -> None:
        s = self.session
        with s.lock:
            s.update_method()
            s.maps.send_all()

    @guarded
    def on_cloud_option(self, _event) -> None:
        self.session.update_cloud()

    @guarded
    def on_compare(self, _event) -> None:
        self.session.maps.update_compare()

    @guarded
    def on_point_size(self, _event) -> None:
        s = self.session
        size = float(s.ui.view.point_size.value)
        if s.handles.cloud is not None:
            s.handles.cloud.point_size = size
        if s.handles.gt is not None:
            s.handles.gt.point_size = size * 0.6

    @guarded
    def on_scene_click(self, event) -> None:
        s = self.session
        picked = s.pick_pixel(event.ray_origin, event.ray_direction)
        if picked is None:
            s.ui.header.pixel_md.content = ("nothing under the click: aim at a point of the cloud, "
                                            "at the image on the camera frustum, or click a map")
            return
        s.show_pixel_field(*picked)
        s.select_pixel(*picked)

    @guarded
    def on_measure_clear(self, _event) -> None:
        self.session.clear_measure()

    @guarded
    def on_measure_toggle(self, _event) -> None:
        s = self.session
        if s.ui.measure.measure_box.value:   # a new measurement; off keeps the last one shown
            s.clear_measure()
            s.ui.measure.measure_md.content = "click two points (3D view or maps)"

    @guarded
    def on_preset(self, _event) -> None:
        self.session.show_preset()

    @guarded
    def on_rerun_camera(self, _event) -> None:
        self.session.rerun_with_camera()

    @guarded
    def on_export(self, _event) -> None:
        s = self.session
        s.ui.download.export_md.content = f"wrote `{s.export()}` on the server"

    @guarded
    def on_download(self, kind: str, event) -> None:
        s = self.session
        with s.busy(f"download {kind}"):
            name, data = s.download(kind)
        client = getattr(event, "client", None)
        (client if client is not None else s.api).send_file_download(name, data, save_immediately=True)
        s.ui.download.export_md.content = f"sent `{name}` ({len(data) / 1e6:.2f} MB) to the browser"


def wire(ui: Controls, cb: Callbacks, uploads=None, scene=None) -> None:
    """Connect ``ui``'s widgets to ``cb`` (and the upload widgets to ``uploads``, an
    ``UploadFlow``; clicks in ``scene`` to the pick)."""
    f, v, m = ui.frame, ui.view, ui.maps
    f.nav.on_click(cb.on_nav)
    f.frame_pick.on_update(cb.on_frame_pick)
    if f.examples is not None:
        f.examples.on_click(cb.on_example)
    f.model_pick.on_update(cb.on_model)
    f.method.on_update(cb.on_method)
    v.view_buttons.on_click(cb.on_view)
    v.grid_box.on_update(cb.on_grid)
    ui.header.pixel_text.on_update(cb.on_pixel_text)
    ui.header.page_events.on_update(cb.on_page_event)
    m.channel.on_update(cb.on_slice_option)
    m.auto_contrast.on_update(cb.on_slice_option)
    v.depth_cap.on_update(cb.on_depth_option)
    m.range_mode.on_update(cb.on_depth_option)
    m.disp_cmap.on_update(cb.on_method)
    for w in (v.edge, v.max_entropy, v.colour_mode, v.overlay_gt, v.hide_far):
        w.on_update(cb.on_cloud_option)
    v.point_size.on_update(cb.on_point_size)
    ui.measure.measure_box.on_update(cb.on_measure_toggle)
    ui.measure.measure_clear.on_click(cb.on_measure_clear)
    ui.camera.preset.on_update(cb.on_preset)
    ui.camera.rerun.on_click(cb.on_rerun_camera)
    ui.download.export_button.on_click(cb.on_export)
    for kind, button in ui.download.download_buttons.items():
        button.on_click(functools.partial(cb.on_download, kind))
    for w in (m.compare_a, m.compare_b, m.compare_model, m.compare_layout, m.compare_pos):
        w.on_update(cb.on_compare)
    if scene is not None:
        scene.on_click()(cb.on_scene_click)
    if uploads is not None and ui.upload is not None:
        u = ui.upload
        u.upload_image.on_upload(uploads.on_upload_image)
        u.upload_right.on_upload(uploads.on_upload_right)
        u.upload_calib.on_upload(uploads.on_upload_calib)
        u.upload_gt.on_upload(uploads.on_upload_gt)
        u.clear_pending.on_click(uploads.on_clear_pending)
        u.clear_uploads.on_click(uploads.on_clear_uploads)
        if u.show_shared is not None:
            u.show_shared.on_update(uploads.on_show_shared)
