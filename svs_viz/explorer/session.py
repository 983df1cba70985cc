"""One visitor's explorer: their widgets (``controls``), their own state (``state``), and
every update the widgets trigger. Nothing here is seen by another tab.

Each callback is guarded: an exception is logged and shown in the page, the server keeps
serving. Slow work (a frame, a checkpoint switch) shows the busy bar and says its time."""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np

from svs_viz.explorer import picking
from svs_viz.explorer.callbacks import Callbacks
from svs_viz.explorer.cloud import (
    CloudData,
    cloud_data,
    grid_extent,
    ground_height_m,
    scene_centre,
    view_pose,
)
from svs_viz.explorer.controls import build_controls
from svs_viz.explorer.downloads import make_download
from svs_viz.explorer.maps import (
    sky_far_limit,
)
from svs_viz.explorer.panels import MapsMixin
from svs_viz.explorer.scores import frame_scores
from svs_viz.explorer.state import VisitorState
from svs_viz.explorer.uploads_flow import UploadFlow
from svs_viz.export import Cloud, depth_colours, write_cloud
from svs_viz.frames import GROUND_TRUTH, SVS
from svs_viz.panels import (
    display_size,
    distribution_plot,
    entropy_legend,
    entropy_panel,
    error_legend,
    fit_panel,
    with_legend,
)

log = logging.getLogger("svs_viz.explorer")
PANEL_WIDTH = 640            # maps are sent at the input's aspect, at most this wide
GT_OVERLAY_RGB = (0, 220, 90)
GT_OVERLAY_EVERY = 3


class Session(MapsMixin, Callbacks, UploadFlow):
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
        self.visible_points = 0
        self._clouds: dict[str, CloudData] = {}
        self._base: dict[str, np.ndarray] = {}
        self.cloud_handle = self.gt_handle = self.frustum = self.grid = None
        self.marker = self.marker_ray = None
        self.scene.set_up_direction("-y")
        self.scene.on_click()(self.on_scene_click)
        first = app.frame_keys(self.state)[0]
        self.result = app.result(first, self.state.model)
        build_controls(self, depth_cap_m, self.result.prediction.num_disparities)
        self.show_frame(first)
        self.set_view("home")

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

    def _fit(self, image: np.ndarray, smooth: bool = False) -> np.ndarray:
        return fit_panel(image, self.display_wh, smooth=smooth)

    @contextlib.contextmanager
    def busy(self, what: str):
        """Show the busy bar while a slow update runs; time it into ``timings_ms``."""
        self.busy_bar_visible(True)
        self.status_md.content = f"{what} ..."
        t0 = time.perf_counter()
        try:
            yield
        finally:
            ms = (time.perf_counter() - t0) * 1e3
            self.timings_ms[what] = ms
            self.busy_bar_visible(False)
            self.status_md.content = f"{what}: {ms / 1e3:.2f} s" if ms > 1000 else f"{what}: {ms:.0f} ms"

    def busy_bar_visible(self, on: bool) -> None:
        if hasattr(self, "busy_bar"):
            self.busy_bar.visible = on

    def show_frame(self, key: str) -> None:
        """Load frame ``key`` (one of ``frame_keys``) with the visitor's checkpoint and
        redraw everything."""
        with self.lock, self.busy("frame"):
            self.state.frame_key = key
            self.result = self.app.result(key, self.state.model)
            self._clouds.clear()
            self._base.clear()
            self.selected_pixel = None
            self._remove_marker()
            self.refresh_frame_list()
            methods = self.result.methods
            self.method.options = methods
            if self.method.value not in methods:
                self.method.value = SVS
            w, h = self.image_wh
            pred = self.result.prediction
            self.frame_md.content = (f"**{self.app.frame_name(key)}** ({self.index + 1}/"
                                     f"{len(self.frame_keys)}, {w}x{h}, D = {pred.num_disparities})")
            self.note_md.content = "\n".join(f"- note: {n}" for n in self.app.notes(key, self.result))
            d = pred.num_disparities
            self._base["input"] = self._fit(self.result.frame.image, smooth=True)
            self._base["right"] = self._fit(pred.right_view, smooth=True)
            self.panels["right_real"].visible = self.result.frame.right is not None
            if self.result.frame.right is not None:
                self._base["right_real"] = self._fit(self.result.frame.right, smooth=True)
            self._base["entropy"] = with_legend(self._fit(entropy_panel(self.result.entropy(), d)),
                                                entropy_legend(self.display_wh[0], d))
            self.scores = frame_scores(self.result)
            self._draw_frustum()
            self.update_method()
            self.update_slice()
            self._send_panels()
            self._draw_grid()
            self.pixel_plot.image = _placeholder_plot()
            self.pixel_md.content = "no pixel picked yet: click the cloud or a map"
            self.pixel_table_md.content = ""

    def refresh_frame_list(self) -> None:
        """The frame dropdown lists this visitor's frames (their uploads, not others')."""
        names = [self.app.frame_name(k) for k in self.frame_keys]
        if list(self.frame_pick.options) != names:
            self.frame_pick.options = names
        name = self.app.frame_name(self.state.frame_key)
        if self.frame_pick.value != name:
            self.frame_pick.value = name

    def update_header(self) -> None:
        cam = self.result.frame.camera
        self.header_md.content = (
            "**svs: depth from one image** by single view stereo matching (a synthetic right "
            f"view, then stereo). Shown: the 3D points of **{self.app.frame_name(self.state.frame_key)}**"
            f" by **{self.method.value}**, checkpoint **{self.state.model}**; camera fx "
            f"{cam.fx:.1f} px, baseline {cam.baseline_m:.3f} m ({self.app.camera_source(self.state.frame_key)}).")

    def _draw_frustum(self) -> None:
        cam = self.result.frame.camera
        fov = 2.0 * math.atan(cam.height / (2.0 * cam.fy))
        self.frustum = self.scene.add_camera_frustum(
            "/camera", fov=fov, aspect=cam.width / cam.height, scale=1.0, color=(230, 60, 20),
            image=fit_panel(self.result.frame.image, display_size(self.image_wh, 320)),
            format="jpeg", jpeg_quality=80)
        self.frustum.scale = picking.FRUSTUM_PLANE_M / self.frustum.compute_canonical_frustum_size()[2]

    def _draw_grid(self) -> None:
        """A 1 m grid on the ground, ``ground_height_m`` below the camera."""
        data = self._cloud(self.method.value)
        if not self.grid_box.value:
            if self.grid is not None:
                self.grid.remove()
                self.grid = None
            return
        y = ground_height_m(data.points, data.pixel_index, *self.image_wh)
        width, depth, z = grid_extent(data.points)
        self.grid = self.scene.add_grid("/ground", width=width, height=depth, plane="xz",
                                        cell_size=1.0, section_size=5.0, position=(0.0, y, z),
                                        cell_color=(190, 190, 190), section_color=(130, 130, 130))

    def set_view(self, view: str) -> None:
        """Move this tab's camera to a named view (``cloud.VIEWS``)."""
        position, look_at, up = view_pose(view, scene_centre(self.current_cloud().points))
        camera = getattr(self.api, "camera", None)
        cams = [camera] if camera is not None else [c.camera for c in self.api.get_clients().values()]
        if camera is None:   # a server-wide session: new tabs start there too
            ic = self.api.initial_camera
            ic.position, ic.look_at, ic.up = position, look_at, up
        for cam in cams:
            cam.position, cam.look_at, cam.up_direction = position, look_at, up
        self.view_pose = (position, look_at, up)

    # ------------------------------------------------------------ cloud
    def _cloud(self, method: str) -> CloudData:
        if method not in self._clouds:
            for m in [m for m in self._clouds if m != GROUND_TRUTH]:   # one method's cloud
                del self._clouds[m]                                    # per tab (+ GT overlay)
            err = self._error_image(method) if self._has_error(method) else None
            self._clouds[method] = cloud_data(self.result, method, self.app.max_points, err)
        return self._clouds[method]

    def _far_limit(self) -> float:
        cap = float(self.depth_cap.value)
        if not self.hide_far.value:
            return cap
        return min(cap, sky_far_limit(self.result.depth_m(self.method.value), cap))

    def _keep(self, data: CloudData) -> np.ndarray:
        """Points passing the depth cap (and the sky/far switch), the flying-pixel filter
        and the entropy threshold."""
        keep = data.depth_m <= self._far_limit()
        if float(self.edge.value) > 0:
            keep &= data.gradient <= float(self.edge.value)
        if float(self.max_entropy.value) < float(self.max_entropy.max):
            keep &= data.entropy <= float(self.max_entropy.value)
        return keep

    def current_cloud(self) -> Cloud:
        """The cloud as shown: selected method, capped, filtered, in the selected colours."""
        data = self._cloud(self.method.value)
        keep = self._keep(data)
        mode = self.colour_mode.value
        if mode == "depth":
            cols = depth_colours(data.depth_m[keep], float(self.depth_cap.value))
        elif mode == "error" and data.error_rgb is not None:
            cols = data.error_rgb[keep]
        else:
            cols = data.rgb[keep]
        return Cloud(data.points[keep], cols, data.pixel_index[keep])

    def cloud_counts(self) -> dict[str, int]:
        """Points shown, and dropped by each rule (counted under the first that drops it)."""
        data = self._cloud(self.method.value)
        far = data.depth_m > self._far_limit()
        tau = float(self.edge.value)
        flying = ~far & (data.gradient > tau) if tau > 0 else np.zeros_like(far)
        uncertain = ~far & ~flying & (data.entropy > float(self.max_entropy.value))
        return {"shown": int(self._keep(data).sum()), "beyond cap": int(far.sum()),
                "flying": int(flying.sum()), "uncertain": int(uncertain.sum())}

    def update_cloud(self) -> None:
        """Re-filter and recolour the cloud (cap, filters, colour mode, GT overlay)."""
        from svs_viz.panels import depth_legend

        with self.lock:
            cloud = self.current_cloud()
            self.visible_points = len(cloud)
            size = float(self.point_size.value)
            self.cloud_handle = self.scene.add_point_cloud(
                "/cloud", points=cloud.points, colors=cloud.colours, point_size=size,
                precision="float16", point_shape="rounded")
            c = self.cloud_counts()
            self.cloud_md.content = (
                f"{c['shown']:,} points shown; not shown: {c['beyond cap']:,} beyond the cap, "
                f"far or sky (disparity 0 = infinitely far), {c['flying']:,} flying pixels, "
                f"{c['uncertain']:,} too uncertain")
            mode, cap = self.colour_mode.value, float(self.depth_cap.value)
            self.cloud_legend.visible = mode != "RGB"
            if mode == "depth":
                self.cloud_legend.image = depth_legend(PANEL_WIDTH // 2 + 60, cap)
            elif mode == "error":
                self.cloud_legend.image = error_legend(PANEL_WIDTH // 2 + 60)
            if self.overlay_gt.value and self._has_error(self.method.value):
                gt = self._cloud(GROUND_TRUTH)
                keep = np.flatnonzero(gt.depth_m <= cap)[::GT_OVERLAY_EVERY]
                self.gt_handle = self.scene.add_point_cloud(
                    "/cloud_gt", points=gt.points[keep], colors=GT_OVERLAY_RGB,
                    point_size=size * 0.6, precision="float16", point_shape="circle")
            elif self.gt_handle is not None:
                self.gt_handle.remove()
                self.gt_handle = None

    # ------------------------------------------------------------ picking
    def select_pixel(self, u: int, v: int) -> None:
        """Show pixel (u, v)'s P(d) (GT marked when known), every method's values there,
        and mark it in 3D and on every map."""
        with self.lock:
            res, pred = self.result, self.result.prediction
            w, h = self.image_wh
            u, v = int(np.clip(u, 0, w - 1)), int(np.clip(v, 0, h - 1))
            un, vn = pred.net_pixel(u, v)  # the canonical frame or the resized image
            px_per_channel = pred.px_per_channel
            expectation = float(pred.prob_disparity[vn, un]) * px_per_channel
            method = self.method.value
            final_px = float(res.disparities[method][v, u])
            gt_px = None
            if GROUND_TRUTH in res.disparities and res.valid[GROUND_TRUTH][v, u]:
                gt_px = float(res.disparities[GROUND_TRUTH][v, u])
            self.pixel_plot.image = distribution_plot(
                pred.prob_volume[:, vn, un], expectation, final_px, px_per_channel=px_per_channel,
                width=420, height=230, gt_px=gt_px)
            depth = float(res.depth_m(method)[v, u])
            ztxt = f"{depth:.2f} m" if np.isfinite(depth) else ("inf (sky)" if depth > 0 else "none")
            self.pixel_md.content = (f"pixel (u={u}, v={v}): {method} {final_px:.1f} px, depth {ztxt}; "
                                     "P(d) and every method: the P(d) tab")
            self.pixel_table_md.content = (
                f"argmax d = {int(pred.prob_volume[:, vn, un].argmax())} "
                f"(= {pred.prob_volume[:, vn, un].argmax() * px_per_channel:.1f} px), E[d] = "
                f"{expectation:.1f} px (yellow), {method} = {final_px:.1f} px (red)"
                + ("" if gt_px is None else f", ground truth {gt_px:.1f} px (green)")
                + "\n\n" + picking.pixel_table(res, u, v, method))
            self.selected_pixel = (u, v)
            self._draw_marker(u, v, depth)
            self._send_panels()

    def _remove_marker(self) -> None:
        for handle in (self.marker, self.marker_ray):
            if handle is not None:
                handle.remove()
        self.marker = self.marker_ray = None

    def _draw_marker(self, u: int, v: int, depth_m: float) -> None:
        self._remove_marker()
        if not (np.isfinite(depth_m) and depth_m > 0):
            return
        p = picking.point_of_pixel(self.result.frame.camera, u, v, depth_m)
        self.marker = self.scene.add_icosphere(
            "/pick", radius=float(np.clip(0.012 * depth_m, 0.03, 1.0)), color=(255, 40, 40),
            position=tuple(p))
        self.marker_ray = self.scene.add_line_segments(
            "/pick_ray", points=np.stack([np.zeros(3), p])[None].astype(np.float32),
            colors=(255, 40, 40), thickness=2.0, thickness_units="screen")

    def pick_pixel(self, ray_origin, ray_direction) -> tuple[int, int] | None:
        cloud = self.current_cloud()
        return picking.pick_pixel(self.result.frame.camera, cloud.points, cloud.pixel_index,
                                  ray_origin, ray_direction)

    # ------------------------------------------------------------ downloads
    def download(self, kind: str) -> tuple[str, bytes]:
        with self.lock:
            method = self.method.value
            name = self.app.frame_name(self.state.frame_key)
            ent = float(self.max_entropy.value)
            return make_download(kind, self.app.temp_dir / f"downloads-{self.state.client_id}",
                                 f"{name}_{method.split(' ')[0].lower()}", name, self.result, method,
                                 self.current_cloud(), float(self.depth_cap.value),
                                 float(self.edge.value),
                                 ent if ent < float(self.max_entropy.max) else None)

    def export(self) -> Path:
        """Write the cloud as shown (float32) to the app's out folder; returns the path."""
        with self.lock:
            slug = self.method.value.split(" ")[0].lower()
            name = self.app.frame_name(self.state.frame_key)
            path = self.app.out_dir / f"{name}_{slug}_cap{self.depth_cap.value:g}m.ply"
            return write_cloud(path, self.current_cloud())


def _placeholder_plot(width: int = 420, height: int = 230) -> np.ndarray:
    """What the P(d) chart shows before a click."""
    import cv2

    img = np.full((height, width, 3), 245, np.uint8)
    for i, line in enumerate(("click a point of the cloud, the camera image,",
                              "or any map to see its P(d)")):
        cv2.putText(img, line, (14, 100 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (90, 90, 90), 1,
                    cv2.LINE_AA)
    return img
