"""The viser explorer: panels, a disparity-channel slider, a depth-capped point cloud with
the camera frustum, per-pixel distributions on click, method comparison and PLY export.

The scene and the GUI are global (every browser tab sees and drives the same state); each
callback is guarded so an exception is logged and the server keeps serving. The world frame
is the OpenCV camera frame (x right, y down, z forward, metres), viser's frustum convention.
"""

from __future__ import annotations

import functools
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_viz.export import Cloud, depth_colours, write_cloud
from svs_viz.frames import GROUND_TRUTH, SVS, FrameResult
from svs_viz.panels import (
    disparity_panel,
    distribution_plot,
    entropy_panel,
    error_panel,
    net_pixel,
    prob_slice_panel,
)

log = logging.getLogger("svs_viz.viser")

COLOUR_MODES = ("RGB", "depth", "error")
FRUSTUM_PLANE_M = 1.0       # distance of the frustum's image plane from the camera
PICK_ANGLE_RAD = 0.01       # a cloud point within ~0.6 degrees of the click ray is picked
MAX_POINTS = 150_000        # cloud sent to the browser (float16 positions)
PANEL_WIDTH = 480           # panels are downscaled to this width before sending
GT_OVERLAY_RGB = (0, 220, 90)


def guarded(fn: Callable) -> Callable:
    """Run a GUI/scene callback; log an exception instead of letting it escape."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - a viewer callback must never take the server down
            if isinstance(e, SVSError):
                log.warning("%s: %s", fn.__name__, e)
            else:
                log.exception("callback %s failed", fn.__name__)
            self = args[0] if args and isinstance(args[0], Explorer) else None
            if self is not None:
                self.errors.append(f"{fn.__name__}: {e}")
                self._status(f"**error** in {fn.__name__}: {e}")
            return None

    return wrapper


def check_port_free(host: str, port: int) -> None:
    """SVSError with a suggestion when ``port`` on ``host`` is taken."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            raise SVSError(f"port {port} on {host} is in use; pass another, e.g. --port {port + 1}") from None


def start_server(host: str = "127.0.0.1", port: int = 8080):
    """A ViserServer bound to exactly ``host``:``port`` (viser itself would silently move on)."""
    import viser

    check_port_free(host, port)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    if server.get_port() != port:
        server.stop()
        raise SVSError(f"port {port} on {host} is in use; pass another, e.g. --port {port + 1}")
    return server


def _fit_width(image: np.ndarray, width: int = PANEL_WIDTH) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    if w <= width:
        return image
    return cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


@dataclass
class CloudData:
    """A method's full (uncapped) cloud at the browser's point budget."""

    points: np.ndarray      # (N, 3) float32 metres
    depth_m: np.ndarray     # (N,)
    rgb: np.ndarray         # (N, 3) uint8
    error_rgb: np.ndarray | None
    pixel_index: np.ndarray  # (N,) flat index into the (H, W) image


def cloud_data(result: FrameResult, method: str, max_points: int = MAX_POINTS,
               error_image: np.ndarray | None = None) -> CloudData:
    """Back-project ``method``'s depth (no cap: the slider caps later), every stride-th pixel."""
    from svs_model.geometry import point_cloud

    image = result.frame.image
    h, w = image.shape[:2]
    stride = max(1, math.ceil(math.sqrt(h * w / max_points)))
    depth = result.depth_m(method)
    pts, rgb, idx = point_cloud(depth, result.frame.camera, image, depth_cap_m=np.inf, stride=stride)
    err = None if error_image is None else error_image.reshape(-1, 3)[idx]
    return CloudData(pts, pts[:, 2].copy(), rgb, err, idx)


class Explorer:
    """State and GUI of one viser session.

    Args:
        server: a ``viser.ViserServer``.
        get_result: frame index -> FrameResult (the caller caches).
        num_frames: how many frames ``get_result`` serves.
        names: display names of the frames.
        out_dir: where the export button writes.
        depth_cap_m: initial (and maximum) depth cap.
    """

    def __init__(self, server, get_result: Callable[[int], FrameResult], num_frames: int,
                 names: list[str] | None = None, out_dir: Path = Path("svs_view_out"),
                 depth_cap_m: float = 80.0, max_points: int = MAX_POINTS):
        self.server = server
        self.get_result = get_result
        self.num_frames = num_frames
        self.names = names or [str(i) for i in range(num_frames)]
        self.out_dir = Path(out_dir)
        self.max_points = max_points
        self.errors: list[str] = []
        self.lock = threading.RLock()
        self.index = 0
        self.result = get_result(0)
        self.selected_pixel: tuple[int, int] | None = None
        self._clouds: dict[str, CloudData] = {}
        self.visible_points = 0
        self._build_gui(depth_cap_m)
        self._build_scene()
        self.show_frame(0)

    # ------------------------------------------------------------ construction
    def _build_gui(self, depth_cap_m: float) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=False)
        d = self.result.prediction.num_disparities
        with gui.add_folder("Frame"):
            self.frame_md = gui.add_markdown("")
            self.nav = gui.add_button_group("frame", ("previous", "next"),
                                            disabled=self.num_frames < 2)
            self.method = gui.add_dropdown("method", list(self.result.methods), initial_value=SVS)
        with gui.add_folder("Probability volume"):
            self.channel = gui.add_slider("disparity channel d", 0, d - 1, 1, d // 2,
                                          hint="shows P_d; magenta = pixels whose argmax is d")
            self.slice_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="P_d (magenta: argmax = d)")
        with gui.add_folder("Point cloud"):
            self.depth_cap = gui.add_slider("depth cap (m)", 1.0, float(depth_cap_m), 0.5,
                                            float(depth_cap_m))
            self.point_size = gui.add_slider("point size", 0.005, 0.2, 0.005, 0.04)
            self.colour_mode = gui.add_dropdown("colour", COLOUR_MODES, initial_value="RGB")
            self.overlay_gt = gui.add_checkbox("overlay ground truth (green)", False)
            self.export_button = gui.add_button("export cloud (PLY)", icon=None)
            self.export_md = gui.add_markdown("")
        with gui.add_folder("Pixel (click the cloud or the frustum image)"):
            self.pixel_md = gui.add_markdown("click a point to see P(d) of its pixel")
            self.pixel_plot = gui.add_image(distribution_plot(np.full(d, 1.0 / d)), label="P(d)")
        with gui.add_folder("Panels"):
            self.panels = {name: gui.add_image(np.zeros((8, 8, 3), np.uint8), label=label,
                                               format="jpeg", jpeg_quality=85)
                           for name, label in (("input", "input"),
                                               ("right", "synthetic right view"),
                                               ("disparity", "disparity"),
                                               ("error", "error (KITTI log colours)"),
                                               ("entropy", "entropy (uncertainty)"))}
        self.status_md = gui.add_markdown("")

        self.nav.on_click(self._on_nav)
        self.method.on_update(self._on_method)
        self.channel.on_update(self._on_channel)
        self.depth_cap.on_update(self._on_cloud_option)
        self.point_size.on_update(self._on_point_size)
        self.colour_mode.on_update(self._on_cloud_option)
        self.overlay_gt.on_update(self._on_cloud_option)
        self.export_button.on_click(self._on_export)

    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("-y")
        # look over the camera's shoulder down the road (OpenCV frame: -y is up, +z forward)
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = (0.0, -4.0, -8.0), (0.0, 0.0, 20.0), (0.0, -1.0, 0.0)
        scene.on_click()(self._on_scene_click)
        self.cloud_handle = None
        self.gt_handle = None
        self.frustum = None

    # ------------------------------------------------------------ updates
    def _status(self, text: str) -> None:
        self.status_md.content = text

    def show_frame(self, index: int) -> None:
        """Load frame ``index`` and redraw everything."""
        with self.lock:
            self.index = int(index) % self.num_frames
            self.result = self.get_result(self.index)
            self._clouds.clear()
            self.selected_pixel = None
            methods = self.result.methods
            self.method.options = methods
            if self.method.value not in methods:
                self.method.value = SVS
            h, w = self.result.frame.image.shape[:2]
            self.frame_md.content = (f"**{self.names[self.index]}**  ({self.index + 1}/{self.num_frames}, "
                                     f"{w}x{h}, D = {self.result.prediction.num_disparities})")
            self.panels["input"].image = _fit_width(self.result.frame.image)
            self.panels["right"].image = _fit_width(self.result.prediction.right_view)
            self.panels["entropy"].image = _fit_width(
                entropy_panel(self.result.entropy(), self.result.prediction.num_disparities))
            self._draw_frustum()
            self.update_method()
            self.update_slice()

    def _draw_frustum(self) -> None:
        cam = self.result.frame.camera
        fov = 2.0 * math.atan(cam.height / (2.0 * cam.fy))
        aspect = cam.width / cam.height
        self.frustum = self.server.scene.add_camera_frustum(
            "/camera", fov=fov, aspect=aspect, scale=1.0, color=(230, 60, 20),
            image=_fit_width(self.result.frame.image, 320), format="jpeg", jpeg_quality=80)
        self.frustum.scale = FRUSTUM_PLANE_M / self.frustum.compute_canonical_frustum_size()[2]

    def update_method(self) -> None:
        """Disparity + error panels and the cloud of the selected method."""
        with self.lock:
            res, method = self.result, self.method.value
            disp = res.disparities[method]
            self.panels["disparity"].image = _fit_width(
                disparity_panel(disp, res.max_disparity_px, res.valid[method]))
            has_err = GROUND_TRUTH in res.disparities and method != GROUND_TRUTH
            self.panels["error"].visible = has_err
            if has_err:
                self.panels["error"].image = _fit_width(self._error_image(method))
            self.update_cloud()

    def _error_image(self, method: str) -> np.ndarray:
        key = f"error:{method}"
        if key not in self.result._cache:
            f = self.result.frame
            self.result._cache[key] = error_panel(self.result.disparities[method], f.gt_disparity_px,
                                                  f.gt_valid)
        return self.result._cache[key]

    def _cloud(self, method: str) -> CloudData:
        if method not in self._clouds:
            err = (self._error_image(method)
                   if GROUND_TRUTH in self.result.disparities and method != GROUND_TRUTH else None)
            self._clouds[method] = cloud_data(self.result, method, self.max_points, err)
        return self._clouds[method]

    def current_cloud(self) -> Cloud:
        """The cloud as shown: selected method, capped, in the selected colours."""
        data = self._cloud(self.method.value)
        cap = float(self.depth_cap.value)
        keep = data.depth_m <= cap
        mode = self.colour_mode.value
        if mode == "depth":
            cols = depth_colours(data.depth_m[keep], cap)
        elif mode == "error" and data.error_rgb is not None:
            cols = data.error_rgb[keep]
        else:
            cols = data.rgb[keep]
        return Cloud(data.points[keep], cols, data.pixel_index[keep])

    def update_cloud(self) -> None:
        """Re-filter and recolour the cloud (depth cap, colour mode, GT overlay)."""
        with self.lock:
            cloud = self.current_cloud()
            self.visible_points = len(cloud)
            size = float(self.point_size.value)
            self.cloud_handle = self.server.scene.add_point_cloud(
                "/cloud", points=cloud.points, colors=cloud.colours, point_size=size,
                precision="float16", point_shape="rounded")
            show_gt = (self.overlay_gt.value and GROUND_TRUTH in self.result.disparities
                       and self.method.value != GROUND_TRUTH)
            if show_gt:
                gt = self._cloud(GROUND_TRUTH)
                keep = gt.depth_m <= float(self.depth_cap.value)
                self.gt_handle = self.server.scene.add_point_cloud(
                    "/cloud_gt", points=gt.points[keep], colors=GT_OVERLAY_RGB, point_size=size,
                    precision="float16", point_shape="rounded")
            elif self.gt_handle is not None:
                self.gt_handle.remove()
                self.gt_handle = None

    def update_slice(self) -> None:
        """P_d of the selected channel, winners in magenta."""
        with self.lock:
            pred = self.result.prediction
            self.slice_image.image = _fit_width(
                prob_slice_panel(pred.prob_volume, int(self.channel.value), argmax=self.result.argmax()))

    def select_pixel(self, u: int, v: int) -> None:
        """Show pixel (u, v)'s distribution over disparities (original-image pixels)."""
        with self.lock:
            res = self.result
            pred = res.prediction
            h, w = res.frame.image.shape[:2]
            net_wh = (pred.prob_volume.shape[2], pred.prob_volume.shape[1])
            un, vn = net_pixel(u, v, (w, h), net_wh)
            prob = pred.prob_volume[:, vn, un]
            expectation = float(pred.prob_disparity[vn, un])
            scale = net_wh[0] / w  # final disparity in VSN pixels, to share the plot's axis
            final_px = float(res.disparities[self.method.value][v, u])
            self.pixel_plot.image = distribution_plot(prob, expectation, final_px * scale)
            depth = float(res.depth_m(self.method.value)[v, u])
            self.pixel_md.content = (
                f"pixel (u={u}, v={v}) -> VSN ({un}, {vn}): argmax d = {int(prob.argmax())}, "
                f"E[d] = {expectation:.2f} (yellow), {self.method.value} = {final_px * scale:.2f} "
                f"VSN px (red) = {final_px:.1f} px, depth {depth:.1f} m")
            self.selected_pixel = (u, v)

    # ------------------------------------------------------------ picking
    def pick_pixel(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[int, int] | None:
        """The image pixel a click ray names: the frustum image if it hits it, else the
        nearest-to-camera cloud point within PICK_ANGLE_RAD of the ray."""
        o = np.asarray(ray_origin, np.float64)
        d = np.asarray(ray_direction, np.float64)
        d = d / max(np.linalg.norm(d), 1e-12)
        cam = self.result.frame.camera
        if abs(d[2]) > 1e-9:
            t = (FRUSTUM_PLANE_M - o[2]) / d[2]
            if t > 0:
                p = o + t * d
                half_h = FRUSTUM_PLANE_M * cam.height / (2.0 * cam.fy)
                half_w = half_h * cam.width / cam.height
                u = (p[0] / half_w * 0.5 + 0.5) * cam.width
                v = (p[1] / half_h * 0.5 + 0.5) * cam.height
                if 0 <= u < cam.width and 0 <= v < cam.height:
                    return int(u), int(v)
        cloud = self.current_cloud()
        if len(cloud) == 0:
            return None
        q = cloud.points.astype(np.float64) - o
        along = q @ d
        perp = np.linalg.norm(q - along[:, None] * d, axis=1)
        ok = (along > 0) & (perp < PICK_ANGLE_RAD * np.maximum(along, 1e-6))
        if not ok.any():
            return None
        i = np.flatnonzero(ok)[np.argmin(along[ok])]
        v, u = divmod(int(cloud.pixel_index[i]), cam.width)
        return u, v

    # ------------------------------------------------------------ callbacks
    @guarded
    def _on_nav(self, event) -> None:
        step = -1 if self.nav.value == "previous" else 1
        self.show_frame(self.index + step)

    @guarded
    def _on_method(self, _event) -> None:
        self.update_method()
        if self.selected_pixel is not None:
            self.select_pixel(*self.selected_pixel)

    @guarded
    def _on_channel(self, _event) -> None:
        self.update_slice()

    @guarded
    def _on_cloud_option(self, _event) -> None:
        self.update_cloud()

    @guarded
    def _on_point_size(self, _event) -> None:
        if self.cloud_handle is not None:
            self.cloud_handle.point_size = float(self.point_size.value)
        if self.gt_handle is not None:
            self.gt_handle.point_size = float(self.point_size.value)

    @guarded
    def _on_scene_click(self, event) -> None:
        picked = self.pick_pixel(event.ray_origin, event.ray_direction)
        if picked is not None:
            self.select_pixel(*picked)

    @guarded
    def _on_export(self, _event) -> None:
        self.export_md.content = f"wrote `{self.export()}`"

    def export(self) -> Path:
        """Write the cloud as shown (float32, full precision) to out_dir; returns the path."""
        with self.lock:
            slug = self.method.value.split(" ")[0].lower()
            path = self.out_dir / f"{self.names[self.index]}_{slug}_cap{self.depth_cap.value:g}m.ply"
            return write_cloud(path, self.current_cloud())


def serve_forever(server) -> None:
    """Block until Ctrl+C, then stop the server."""
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("stopping viser", file=sys.stderr)
    finally:
        server.stop()

