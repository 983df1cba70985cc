"""One visitor's explorer, composed of typed parts: its widgets (``controls.Controls``), its
own state (``state.VisitorState``), its maps (``panels.MapPanels``), its uploads
(``uploads_flow.UploadFlow``) and its callbacks (``callbacks.Callbacks``). Nothing here is
seen by another tab.

Each callback is guarded: an exception is logged and shown in the page, the server keeps
serving. Slow work (a frame, a checkpoint switch) shows the busy bar and says its time."""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_viz.explorer import picking
from svs_viz.explorer.callbacks import Callbacks, wire
from svs_viz.explorer.camera_presets import fov_of_fx, preset_camera
from svs_viz.explorer.cloud import CloudData, cloud_data, grid_extent, scene_centre, view_pose
from svs_viz.explorer.controls import Controls, build_controls
from svs_viz.explorer.downloads import make_download
from svs_viz.explorer.geometry_views import bev_image, error_by_distance_plot, side_image
from svs_viz.explorer.maps import sky_far_limit
from svs_viz.explorer.measure import (
    GroundPlane,
    distance_m,
    fit_ground,
    ground_candidates,
    quaternion_y_to,
)
from svs_viz.explorer.notes import indoor_note
from svs_viz.explorer.panels import PANEL_WIDTH, MapPanels, error_image, has_error
from svs_viz.explorer.scores import frame_scores, scores_markdown
from svs_viz.explorer.state import VisitorState
from svs_viz.explorer.uploads_flow import UploadFlow
from svs_viz.export import Cloud, depth_colours, write_cloud
from svs_viz.frames import GROUND_TRUTH, SVS
from svs_viz.panels import display_size, distribution_plot, error_legend, fit_panel

log = logging.getLogger("svs_viz.explorer")
GT_OVERLAY_RGB = (0, 220, 90)
GT_OVERLAY_EVERY = 3
MEASURE_RGB = (255, 200, 0)


@dataclass
class SceneHandles:
    """What this tab drew in its 3D scene (None: not drawn)."""

    cloud: object = None
    gt: object = None
    frustum: object = None
    grid: object = None
    marker: object = None
    marker_ray: object = None
    measure: object = None


class Session:
    """The explorer of one browser tab.

    Args:
        app: the ``ExplorerApp`` (frames, checkpoints, uploads, queue shared by all tabs).
        api: the tab's ``viser.ClientHandle`` (or the ``ViserServer`` itself in tests: then
            its widgets are server-wide).
        client_id: whose uploads are whose.
    """

    def __init__(self, app, api, client_id: int, depth_cap_m: float = 80.0):
        self.app = app
        self.api = api
        self.gui, self.scene = api.gui, api.scene
        self.state = VisitorState(client_id, app.models.initial)
        self.lock = threading.RLock()
        self.errors: list[str] = []
        self.timings_ms: dict[str, float] = {}
        self.selected_pixel: tuple[int, int] | None = None
        self.measure_pixels: list[tuple[int, int]] = []
        self.camera_override: Camera | None = None
        self.ground: GroundPlane | None = None
        self.visible_points = 0
        self.view_pose = None
        self.activity = ""
        self.setting_pixel_field = False
        self.handles = SceneHandles()
        self._clouds: dict[str, CloudData] = {}
        self.scene.set_up_direction("-y")
        first = app.frame_keys(self.state)[0]
        self.result = app.result(first, self.state.model)
        self.ui: Controls = build_controls(
            self.gui, app.example_labels(), app.models.names, self.state.model, app.can_upload,
            app.uploads.shared, depth_cap_m, self.result.prediction.num_disparities)
        self.maps = MapPanels(self)
        self.uploads = UploadFlow(self) if self.ui.upload is not None else None
        self.callbacks = Callbacks(self)
        wire(self.ui, self.callbacks, self.uploads, self.scene)
        self.show_frame(first)
        self._reframe_when_the_camera_reports()

    # ------------------------------------------------------------ frames
    @property
    def frame_keys(self) -> list[str]:
        return self.app.frame_keys(self.state)

    @property
    def index(self) -> int:
        keys = self.frame_keys
        return keys.index(self.state.frame_key) if self.state.frame_key in keys else 0

    @property
    def image_wh(self) -> tuple[int, int]:
        h, w = self.result.frame.image.shape[:2]
        return w, h

    @property
    def display_wh(self) -> tuple[int, int]:
        return display_size(self.image_wh, PANEL_WIDTH)

    @property
    def method(self) -> str:
        return self.ui.frame.method.value

    @contextlib.contextmanager
    def busy(self, what: str):
        """Show the busy bar while a slow update runs; time it into ``timings_ms``."""
        self.ui.frame.busy_bar.visible = True
        self.set_activity(f"{what} ...")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            ms = (time.perf_counter() - t0) * 1e3
            self.timings_ms[what] = ms
            self.ui.frame.busy_bar.visible = False
            self.set_activity(f"{what}: {ms / 1e3:.2f} s" if ms > 1000 else f"{what}: {ms:.0f} ms")

    def set_activity(self, text: str) -> None:
        self.activity = text
        self.render_status()

    def status_lines(self) -> list[str]:
        """The status line's parts: the last action, the camera (a warning when assumed),
        the notes on the frame (far from the training data), the ground plane, the measure."""
        lines = [self.activity] if self.activity else []
        if not self.state.frame_key:   # the first frame is being loaded
            return lines
        source, detail = self.camera_source()
        if source == "assumed":
            lines.append(f"**warning: camera assumed** ({detail}): depth in metres is only right "
                         "for such a camera; give a calibration or fx (Camera or Upload tab)")
        else:
            lines.append(f"camera: {source} ({detail})")
        lines += [f"**note:** {n}" for n in self.notes()]
        if self.ground is not None:
            lines.append(self.ground.text())
        else:
            lines.append("no ground plane found (no level road in view): no ground grid")
        if len(self.measure_pixels) == 2:
            lines.append(self.ui.measure.measure_md.content.split("\n")[0])
        return lines

    def render_status(self) -> None:
        self.ui.header.status_md.content = " · ".join(self.status_lines())

    def camera_source(self) -> tuple[str, str]:
        """(source, detail) of the camera the shown frame used."""
        if self.camera_override is not None:
            c = self.camera_override
            return "flags", (f"Camera tab, {self.ui.camera.preset.value}: fx {c.fx:.1f} px, baseline "
                             f"{c.baseline_m:.3f} m")
        return self.app.camera_source(self.state.frame_key)

    def notes(self) -> list[str]:
        notes = [n for n in self.app.notes(self.state.frame_key, self.result)
                 if "no calibration" not in n]   # the camera line says it
        indoor = indoor_note(self.result.depth_m(SVS))
        return notes + ([indoor] if indoor else [])

    def show_frame(self, key: str, reframe: bool = True) -> None:
        """Load frame ``key`` (one of ``frame_keys``) with the visitor's checkpoint and
        redraw everything; ``reframe``: move the 3D camera to the home view of its cloud."""
        with self.lock, self.busy("frame"):
            if key != self.state.frame_key:
                self.camera_override = None
            self.state.frame_key = key
            self.result = self.app.result(key, self.state.model, self.camera_override)
            self._clouds.clear()
            self.selected_pixel = None
            self.measure_pixels = []
            self._remove_marker()
            self._remove_measure()
            self.refresh_frame_list()
            methods = self.result.methods
            f = self.ui.frame
            f.method.options = methods
            if f.method.value not in methods:
                f.method.value = SVS
            w, h = self.image_wh
            pred = self.result.prediction
            f.frame_md.content = (f"**{self.app.frame_name(key)}** ({self.index + 1}/"
                                  f"{len(self.frame_keys)}, {w}x{h}, D = {pred.num_disparities})")
            f.note_md.content = "\n".join(f"- note: {n}" for n in self.notes())
            self.maps.load_frame(self.result)
            self.scores = frame_scores(self.result)
            self._draw_frustum()
            self.update_method()
            self.maps.update_slice()
            self.maps.send_all()
            self.show_camera()
            self.ui.maps.pixel_plot.image = _placeholder_plot()
            self.ui.header.pixel_md.content = "no pixel picked yet: click the cloud or a map"
            self.ui.maps.pixel_table_md.content = ""
            self.show_pixel_field_text("")
            if reframe:
                self.set_view("home")

    def refresh_frame_list(self) -> None:
        """The frame dropdown lists this visitor's frames (their uploads, not others')."""
        pick = self.ui.frame.frame_pick
        names = [self.app.frame_name(k) for k in self.frame_keys]
        if list(pick.options) != names:
            pick.options = names
        name = self.app.frame_name(self.state.frame_key)
        if pick.value != name:
            pick.value = name

    def update_header(self) -> None:
        cam = self.result.frame.camera
        source, _ = self.camera_source()
        self.ui.header.header_md.content = (
            f"**svs: depth from one image** (single view stereo matching): "
            f"**{self.app.frame_name(self.state.frame_key)}** by **{self.method}**, checkpoint "
            f"**{self.state.model}**; fx {cam.fx:.1f} px, baseline {cam.baseline_m:.3f} m ({source})")

    def _draw_frustum(self) -> None:
        cam = self.result.frame.camera
        fov = 2.0 * math.atan(cam.height / (2.0 * cam.fy))
        self.handles.frustum = self.scene.add_camera_frustum(
            "/camera", fov=fov, aspect=cam.width / cam.height, scale=1.0, color=(230, 60, 20),
            image=fit_panel(self.result.frame.image, display_size(self.image_wh, 320)),
            format="jpeg", jpeg_quality=80)
        self.handles.frustum.scale = picking.FRUSTUM_PLANE_M / self.handles.frustum.compute_canonical_frustum_size()[2]

    def fit_ground(self) -> None:
        """The ground plane of the shown method's cloud (``measure.fit_ground``)."""
        data = self._cloud(self.method)
        w, h = self.image_wh
        self.ground = None if indoor_note(self.result.depth_m(SVS)) else \
            fit_ground(ground_candidates(data.points, data.pixel_index, w, h))

    def draw_grid(self) -> None:
        """A 1 m grid on the fitted ground plane; none without one (indoor, no road)."""
        if self.handles.grid is not None:
            self.handles.grid.remove()
            self.handles.grid = None
        if not self.ui.view.grid_box.value or self.ground is None:
            return
        g = self.ground
        n = np.asarray(g.normal)
        width, depth, z = grid_extent(self._cloud(self.method).points)
        # the plane's point below (0, ?, z): n . p + d = 0
        y = -(g.offset_m + n[2] * z) / n[1]
        self.handles.grid = self.scene.add_grid(
            "/ground", width=width, height=depth, plane="xz", cell_size=1.0, section_size=5.0,
            position=(0.0, float(y), float(z)), wxyz=quaternion_y_to(-n),
            cell_color=(190, 190, 190), section_color=(130, 130, 130))

    def set_view(self, view: str) -> None:
        """Move this tab's camera to a named view (``cloud.VIEWS``); the frustum's photo is
        hidden in the front view, where it would cover the scene."""
        position, look_at, up = view_pose(view, scene_centre(self.current_cloud().points))
        camera = getattr(self.api, "camera", None)
        cams = [camera] if camera is not None else [c.camera for c in self.api.get_clients().values()]
        if camera is None:   # a server-wide session: new tabs start there too
            ic = self.api.initial_camera
            ic.position, ic.look_at, ic.up = position, look_at, up
        for cam in cams:
            cam.position, cam.look_at, cam.up_direction = position, look_at, up
        if self.handles.frustum is not None:
            self.handles.frustum.visible = view != "front"
        self.view_pose = (position, look_at, up)

    def _reframe_when_the_camera_reports(self) -> None:
        """The browser's first camera message can override a pose set before it: set the
        home view again once, when the tab's camera first reports."""
        camera = getattr(self.api, "camera", None)
        if camera is None or not hasattr(camera, "on_update"):
            return
        done = []

        def once(_camera) -> None:
            if not done:
                done.append(True)
                with contextlib.suppress(Exception):
                    pose = self.view_pose
                    if pose is not None:
                        camera.position, camera.look_at, camera.up_direction = pose

        camera.on_update(once)

    # ------------------------------------------------------------ cloud
    def _cloud(self, method: str) -> CloudData:
        if method not in self._clouds:
            for m in [m for m in self._clouds if m != GROUND_TRUTH]:   # one method's cloud
                del self._clouds[m]                                    # per tab (+ GT overlay)
            err = error_image(self.result, method) if has_error(self.result, method) else None
            self._clouds[method] = cloud_data(self.result, method, self.app.max_points, err)
        return self._clouds[method]

    def _far_limit(self) -> float:
        v = self.ui.view
        cap = float(v.depth_cap.value)
        if not v.hide_far.value:
            return cap
        return min(cap, sky_far_limit(self.result.depth_m(self.method), cap))

    def _keep(self, data: CloudData) -> np.ndarray:
        """Points passing the depth cap (and the sky/far switch), the flying-pixel filter
        and the entropy threshold."""
        v = self.ui.view
        keep = data.depth_m <= self._far_limit()
        if float(v.edge.value) > 0:
            keep &= data.gradient <= float(v.edge.value)
        if float(v.max_entropy.value) < float(v.max_entropy.max):
            keep &= data.entropy <= float(v.max_entropy.value)
        return keep

    def current_cloud(self) -> Cloud:
        """The cloud as shown: selected method, capped, filtered, in the selected colours."""
        data = self._cloud(self.method)
        keep = self._keep(data)
        mode = self.ui.view.colour_mode.value
        if mode == "depth":
            cols = depth_colours(data.depth_m[keep], float(self.ui.view.depth_cap.value))
        elif mode == "error" and data.error_rgb is not None:
            cols = data.error_rgb[keep]
        else:
            cols = data.rgb[keep]
        return Cloud(data.points[keep], cols, data.pixel_index[keep])

    def cloud_counts(self) -> dict[str, int]:
        """Points shown, and dropped by each rule (counted under the first that drops it)."""
        v = self.ui.view
        data = self._cloud(self.method)
        far = data.depth_m > self._far_limit()
        tau = float(v.edge.value)
        flying = ~far & (data.gradient > tau) if tau > 0 else np.zeros_like(far)
        uncertain = ~far & ~flying & (data.entropy > float(v.max_entropy.value))
        return {"shown": int(self._keep(data).sum()), "beyond cap": int(far.sum()),
                "flying": int(flying.sum()), "uncertain": int(uncertain.sum())}

    def update_method(self) -> None:
        """Disparity, depth and error maps, the scores, the ground plane, the geometry
        views and the cloud of the selected method."""
        from svs_viz.explorer.controls import COLOUR_MODES

        with self.lock:
            method = self.method
            self.maps.update_method(self.result, method)
            modes = COLOUR_MODES if has_error(self.result, method) else \
                tuple(m for m in COLOUR_MODES if m != "error")
            cm = self.ui.view.colour_mode
            if tuple(cm.options) != modes:
                if cm.value not in modes:
                    cm.value = "RGB"
                cm.options = modes
            self.ui.frame.scores_md.content = scores_markdown(self.scores, method)
            self.fit_ground()
            self.update_header()
            self.update_cloud()
            self.draw_grid()
            self.update_geometry_views()
            self.render_status()

    def update_geometry_views(self) -> None:
        """The side and bird's-eye views of the shown cloud, and the error-by-distance plot."""
        m = self.ui.maps
        cloud = self.current_cloud()
        gt = self._cloud(GROUND_TRUTH).points if GROUND_TRUTH in self.result.disparities else None
        cap = float(self.ui.view.depth_cap.value)
        m.side_view.image = side_image(cloud.points, cloud.colours, cap, self.ground, gt)
        m.bev_view.image = bev_image(cloud.points, cap, gt)
        m.error_plot.image = error_by_distance_plot(self.scores)

    def update_cloud(self) -> None:
        """Re-filter and recolour the cloud (cap, filters, colour mode, GT overlay)."""
        from svs_viz.panels import depth_legend

        with self.lock:
            v = self.ui.view
            cloud = self.current_cloud()
            self.visible_points = len(cloud)
            size = float(v.point_size.value)
            self.handles.cloud = self.scene.add_point_cloud(
                "/cloud", points=cloud.points, colors=cloud.colours, point_size=size,
                precision="float16", point_shape="rounded")
            c = self.cloud_counts()
            v.cloud_md.content = (
                f"{c['shown']:,} points shown; not shown: {c['beyond cap']:,} beyond the cap, "
                f"far or sky (disparity 0 = infinitely far), {c['flying']:,} flying pixels, "
                f"{c['uncertain']:,} too uncertain")
            mode, cap = v.colour_mode.value, float(v.depth_cap.value)
            v.cloud_legend.visible = mode != "RGB"
            if mode == "depth":
                v.cloud_legend.image = depth_legend(PANEL_WIDTH // 2 + 60, cap)
            elif mode == "error":
                v.cloud_legend.image = error_legend(PANEL_WIDTH // 2 + 60)
            if v.overlay_gt.value and has_error(self.result, self.method):
                gt = self._cloud(GROUND_TRUTH)
                keep = np.flatnonzero(gt.depth_m <= cap)[::GT_OVERLAY_EVERY]
                self.handles.gt = self.scene.add_point_cloud(
                    "/cloud_gt", points=gt.points[keep], colors=GT_OVERLAY_RGB,
                    point_size=size * 0.6, precision="float16", point_shape="circle")
            elif self.handles.gt is not None:
                self.handles.gt.remove()
                self.handles.gt = None

    # ------------------------------------------------------------ picking and measuring
    def pixel_point(self, u: int, v: int) -> tuple[float, np.ndarray | None]:
        """(depth m, 3D point or None) of pixel (u, v) by the shown method."""
        depth = float(self.result.depth_m(self.method)[v, u])
        if not (np.isfinite(depth) and depth > 0):
            return depth, None
        return depth, picking.point_of_pixel(self.result.frame.camera, u, v, depth)

    def select_pixel(self, u: int, v: int, measure: bool = True) -> None:
        """Show pixel (u, v)'s P(d) (GT marked when known), every method's values there,
        and mark it in 3D and on every map; with *measure* on, it is also a measured end."""
        with self.lock:
            res, pred = self.result, self.result.prediction
            w, h = self.image_wh
            u, v = int(np.clip(u, 0, w - 1)), int(np.clip(v, 0, h - 1))
            un, vn = pred.net_pixel(u, v)  # the canonical frame or the resized image
            px_per_channel = pred.px_per_channel
            expectation = float(pred.prob_disparity[vn, un]) * px_per_channel
            method = self.method
            final_px = float(res.disparities[method][v, u])
            gt_px = None
            if GROUND_TRUTH in res.disparities and res.valid[GROUND_TRUTH][v, u]:
                gt_px = float(res.disparities[GROUND_TRUTH][v, u])
            self.ui.maps.pixel_plot.image = distribution_plot(
                pred.prob_volume[:, vn, un], expectation, final_px, px_per_channel=px_per_channel,
                width=420, height=230, gt_px=gt_px)
            depth, point = self.pixel_point(u, v)
            self.ui.header.pixel_md.content = (f"pixel (u={u}, v={v}): {method} {final_px:.1f} px, "
                                               f"depth {_depth_text(depth)}"
                                               + ("" if point is None else
                                                  " at ({:.2f}, {:.2f}, {:.2f}) m".format(*point))
                                               + "; P(d) and every method: the P(d) tab")
            self.ui.maps.pixel_table_md.content = (
                f"argmax d = {int(pred.prob_volume[:, vn, un].argmax())} "
                f"(= {pred.prob_volume[:, vn, un].argmax() * px_per_channel:.1f} px), E[d] = "
                f"{expectation:.1f} px (yellow), {method} = {final_px:.1f} px (red)"
                + ("" if gt_px is None else f", ground truth {gt_px:.1f} px (green)")
                + "\n\n" + picking.pixel_table(res, u, v, method))
            self.selected_pixel = (u, v)
            self._draw_marker(u, v, depth)
            if measure and self.ui.measure.measure_box.value:
                self.add_measure_point(u, v)
            self.maps.send_all()

    def show_pixel_field(self, u: int, v: int) -> None:
        """Write "u, v" into the pixel field (without picking again)."""
        self.setting_pixel_field = True
        try:
            self.ui.header.pixel_text.value = f"{u}, {v}"
        finally:
            self.setting_pixel_field = False

    def show_pixel_field_text(self, text: str) -> None:
        self.setting_pixel_field = True
        try:
            self.ui.header.pixel_text.value = text
        finally:
            self.setting_pixel_field = False

    def hover_text(self, u: int, v: int) -> str:
        """The hover readout of pixel (u, v): the shown method's disparity and depth."""
        res = self.result
        w, h = self.image_wh
        u, v = int(np.clip(u, 0, w - 1)), int(np.clip(v, 0, h - 1))
        depth, _ = self.pixel_point(u, v)
        return (f"hover (u={u}, v={v}): {self.method} {float(res.disparities[self.method][v, u]):.1f} px, "
                f"depth {_depth_text(depth)}")

    def add_measure_point(self, u: int, v: int) -> None:
        """The next end of the measured segment (a third click starts a new one)."""
        if len(self.measure_pixels) == 2:
            self.measure_pixels = []
        self.measure_pixels.append((u, v))
        md = self.ui.measure.measure_md
        if len(self.measure_pixels) == 1:
            d, _ = self.pixel_point(u, v)
            md.content = f"A = pixel ({u}, {v}), depth {_depth_text(d)}; click the second point"
            self._remove_measure()
            return
        (ua, va), (ub, vb) = self.measure_pixels
        (da, pa), (db, pb) = self.pixel_point(ua, va), self.pixel_point(ub, vb)
        if pa is None or pb is None:
            md.content = "one of the points has no depth (sky or no estimate): pick another"
            self.measure_pixels = self.measure_pixels[:1] if pa is not None else []
            return
        dist = distance_m(pa, pb)
        self.measure_distance_m = dist
        md.content = (f"distance **{dist:.2f} m** between A ({ua}, {va}) at {da:.2f} m and "
                      f"B ({ub}, {vb}) at {db:.2f} m ({self.method})\n\n"
                      f"A = ({pa[0]:.2f}, {pa[1]:.2f}, {pa[2]:.2f}) m, B = ({pb[0]:.2f}, {pb[1]:.2f}, "
                      f"{pb[2]:.2f}) m, camera frame (x right, y down, z ahead)")
        self._remove_measure()
        self.handles.measure = self.scene.add_line_segments(
            "/measure", points=np.stack([pa, pb])[None].astype(np.float32), colors=MEASURE_RGB,
            thickness=4.0, thickness_units="screen")
        self.render_status()

    def clear_measure(self) -> None:
        self.measure_pixels = []
        self._remove_measure()
        self.maps.send_all()
        self.render_status()

    def _remove_measure(self) -> None:
        if self.handles.measure is not None:
            self.handles.measure.remove()
            self.handles.measure = None

    def _remove_marker(self) -> None:
        for name in ("marker", "marker_ray"):
            handle = getattr(self.handles, name)
            if handle is not None:
                handle.remove()
            setattr(self.handles, name, None)

    def _draw_marker(self, u: int, v: int, depth_m: float) -> None:
        self._remove_marker()
        if not (np.isfinite(depth_m) and depth_m > 0):
            return
        p = picking.point_of_pixel(self.result.frame.camera, u, v, depth_m)
        self.handles.marker = self.scene.add_icosphere(
            "/pick", radius=float(np.clip(0.012 * depth_m, 0.03, 1.0)), color=(255, 40, 40),
            position=tuple(p))
        self.handles.marker_ray = self.scene.add_line_segments(
            "/pick_ray", points=np.stack([np.zeros(3), p])[None].astype(np.float32),
            colors=(255, 40, 40), thickness=2.0, thickness_units="screen")

    def pick_pixel(self, ray_origin, ray_direction) -> tuple[int, int] | None:
        cloud = self.current_cloud()
        return picking.pick_pixel(self.result.frame.camera, cloud.points, cloud.pixel_index,
                                  ray_origin, ray_direction)

    # ------------------------------------------------------------ camera
    def show_camera(self) -> None:
        """The Camera tab: the camera the frame used, and its numbers in the fields."""
        c, cam = self.ui.camera, self.result.frame.camera
        source, detail = self.camera_source()
        c.camera_md.content = (f"this frame's camera: fx {cam.fx:.1f} px, fy {cam.fy:.1f} px, "
                               f"cx {cam.cx:.1f}, cy {cam.cy:.1f}, baseline {cam.baseline_m:.3f} m, "
                               f"{cam.width}x{cam.height} ({fov_of_fx(cam.width, cam.fx):.1f} deg "
                               f"across); source: {source} ({detail})")
        c.fx_px.value = round(float(cam.fx), 2)
        c.fov_deg.value = round(fov_of_fx(cam.width, cam.fx), 2)
        c.baseline_m.value = round(float(cam.baseline_m), 4)

    def show_preset(self) -> None:
        """Fill the fields with the chosen preset's numbers (re-run takes them)."""
        c = self.ui.camera
        if c.preset.value == "the frame's camera":
            self.show_camera()
            return
        w, h = self.image_wh
        cam = preset_camera(c.preset.value, w, h, float(c.fov_deg.value), float(c.fx_px.value),
                            float(c.baseline_m.value))
        c.fx_px.value = round(cam.fx, 2)
        c.fov_deg.value = round(fov_of_fx(w, cam.fx), 2)

    def rerun_with_camera(self) -> None:
        """Re-run the shown frame with the Camera tab's preset and fields."""
        c = self.ui.camera
        w, h = self.image_wh
        if c.preset.value == "the frame's camera":
            self.camera_override = None
        else:
            self.camera_override = preset_camera(c.preset.value, w, h, float(c.fov_deg.value),
                                                 float(c.fx_px.value), float(c.baseline_m.value))
        key = self.state.frame_key
        self.show_frame(key, reframe=True)

    # ------------------------------------------------------------ downloads
    def download(self, kind: str) -> tuple[str, bytes]:
        with self.lock:
            v = self.ui.view
            method = self.method
            name = self.app.frame_name(self.state.frame_key)
            ent = float(v.max_entropy.value)
            source, detail = self.camera_source()
            return make_download(kind, self.app.temp_dir / f"downloads-{self.state.client_id}",
                                 f"{name}_{method.split(' ')[0].lower()}", name, self.result, method,
                                 self.current_cloud(), float(v.depth_cap.value), float(v.edge.value),
                                 ent if ent < float(v.max_entropy.max) else None,
                                 camera_source=(source, detail), scores=self.scores,
                                 ground=self.ground)

    def export(self) -> Path:
        """Write the cloud as shown (float32) to the app's out folder; returns the path."""
        with self.lock:
            slug = self.method.split(" ")[0].lower()
            name = self.app.frame_name(self.state.frame_key)
            from svs_model.camera import ResolvedCamera, intrinsics_path, write_intrinsics_json

            path = self.app.out_dir / f"{name}_{slug}_cap{self.ui.view.depth_cap.value:g}m.ply"
            write_cloud(path, self.current_cloud())
            write_intrinsics_json(intrinsics_path(path), ResolvedCamera(self.result.frame.camera,
                                                                         *self.camera_source()))
            return path

    def close(self) -> None:
        """The tab closed: forget its results (the server's cache drops what only it used)."""
        self._clouds.clear()


def _depth_text(depth: float) -> str:
    return f"{depth:.2f} m" if np.isfinite(depth) else ("inf (sky)" if depth > 0 else "none")


def _placeholder_plot(width: int = 420, height: int = 230) -> np.ndarray:
    """What the P(d) chart shows before a click."""
    import cv2

    img = np.full((height, width, 3), 245, np.uint8)
    for i, line in enumerate(("click a point of the cloud, the camera image,",
                              "or any map to see its P(d)")):
        cv2.putText(img, line, (14, 100 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (90, 90, 90), 1,
                    cv2.LINE_AA)
    return img
