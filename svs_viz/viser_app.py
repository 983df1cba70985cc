"""The viser explorer: panels, a disparity-channel slider, a depth-capped point cloud with
the camera frustum, per-pixel distributions on click, method comparison and PLY export.

The scene and the GUI are global (every browser tab sees and drives the same state); each
callback is guarded so an exception is logged and the server keeps serving. The world frame
is the OpenCV camera frame (x right, y down, z forward, metres), viser's frustum convention.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_model.errors import SVSError
from svs_viz.clean import DEFAULT_EDGE_PX_PER_PX
from svs_viz.export import Cloud, depth_colours, depth_mesh, write_cloud, write_mesh
from svs_viz.frames import (
    GROUND_TRUTH,
    SVS,
    CameraSpec,
    Frame,
    FrameResult,
    compute_methods,
    resolve_camera,
)
from svs_viz.panels import (
    depth_legend,
    depth_panel,
    disparity_legend,
    disparity_panel,
    display_size,
    distribution_plot,
    entropy_legend,
    entropy_panel,
    error_legend,
    error_panel,
    fit_panel,
    net_pixel,
    prob_legend,
    prob_slice_panel,
    with_legend,
)

log = logging.getLogger("svs_viz.viser")

COLOUR_MODES = ("RGB", "depth", "error")
FRUSTUM_PLANE_M = 0.5       # distance of the frustum's image plane from the camera
PICK_ANGLE_RAD = 0.01       # a cloud point within ~0.6 degrees of the click ray is picked
MAX_POINTS = 150_000        # cloud sent to the browser (float16 positions)
PANEL_WIDTH = 640           # panels are sent at the input's aspect, at most this wide
GT_OVERLAY_RGB = (0, 220, 90)
GT_OVERLAY_EVERY = 3        # every 3rd GT point, smaller: the prediction shows between them
MAX_UPLOAD_BYTES = 40_000_000
MAX_UPLOAD_PIXELS = 16_000_000
MAX_UPLOADS = 32            # images kept per session (results: UPLOAD_KEEP at a time)
UPLOAD_KEEP = 4
TRAIN_SIZE_WH = (1242, 375)  # KITTI: what the shipped models were trained on
TRAIN_FX_PX = 721.5
DOWNLOADS = {
    "ply": "cloud as shown (PLY)",
    "glb": "mesh of the depth grid (GLB)",
    "disparity_png": "disparity (KITTI 16-bit PNG)",
    "depth_png": "depth (16-bit PNG, mm)",
    "depth_npy": "depth (.npy, metres)",
    "prob_npz": "probability volume (.npz)",
}
COMPARE_PAIRS = ("input | depth", "input | disparity", "synthetic | real right view",
                 "input | synthetic right view")
COMPARE_SOURCES = {"input | depth": ("input", "depth"), "input | disparity": ("input", "disparity"),
                   "synthetic | real right view": ("right", "right_real"),
                   "input | synthetic right view": ("input", "right")}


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


@dataclass
class CloudData:
    """A method's full (uncapped) cloud at the browser's point budget, with what the
    filters need per point."""

    points: np.ndarray      # (N, 3) float32 metres
    depth_m: np.ndarray     # (N,)
    rgb: np.ndarray         # (N, 3) uint8
    error_rgb: np.ndarray | None
    pixel_index: np.ndarray  # (N,) flat index into the (H, W) image
    gradient: np.ndarray    # (N,) disparity px per px (svs_viz.clean.disparity_gradient)
    entropy: np.ndarray     # (N,) nats, the pixel's entropy of P


def cloud_data(result: FrameResult, method: str, max_points: int = MAX_POINTS,
               error_image: np.ndarray | None = None) -> CloudData:
    """Back-project ``method``'s depth (no cap: the slider caps later), every stride-th
    pixel; pixels without a finite depth (no estimate, +inf) are never points."""
    from svs_model.geometry import point_cloud
    from svs_viz.clean import disparity_gradient, native_step, upsample_nearest

    image = result.frame.image
    h, w = image.shape[:2]
    stride = max(1, math.ceil(math.sqrt(h * w / max_points)))
    depth = result.depth_m(method)
    pts, rgb, idx = point_cloud(depth, result.frame.camera, image, depth_cap_m=np.inf, stride=stride)
    err = None if error_image is None else error_image.reshape(-1, 3)[idx]
    step = native_step(w, result.native_width(method))
    grad = disparity_gradient(result.disparities[method], result.valid[method], step)
    ent = upsample_nearest(result.entropy(), w, h)
    return CloudData(pts, pts[:, 2].copy(), rgb, err, idx, grad.reshape(-1)[idx],
                     ent.reshape(-1)[idx])


def decode_upload(name: str, content: bytes, what: str = "image") -> np.ndarray:
    """An uploaded file's bytes -> (H, W, 3) uint8 RGB, or SVSError saying what is wrong."""
    import cv2

    if len(content) == 0:
        raise SVSError(f"{name}: the {what} is empty")
    if len(content) > MAX_UPLOAD_BYTES:
        raise SVSError(f"{name}: {len(content) / 1e6:.0f} MB is too large for an upload "
                       f"(at most {MAX_UPLOAD_BYTES / 1e6:.0f} MB)")
    raw = np.frombuffer(content, np.uint8)
    # IMREAD_COLOR: grey and RGBA files become 3-channel BGR; 16-bit PNGs become 8-bit
    bgr = cv2.imdecode(raw, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SVSError(f"{name}: not a readable {what} (corrupt, or not PNG / JPEG / BMP / "
                       "TIFF / WebP)")
    h, w = bgr.shape[:2]
    if h * w > MAX_UPLOAD_PIXELS:
        raise SVSError(f"{name}: {w}x{h} is too large (at most {MAX_UPLOAD_PIXELS / 1e6:.0f} "
                       "megapixels)")
    if min(h, w) < 32:
        raise SVSError(f"{name}: {w}x{h} is too small (at least 32 px on each side)")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def domain_notes(frame: Frame, defaulted_camera: bool) -> list[str]:
    """Why predictions on ``frame`` may be poor: far from the training images' shape or
    camera (KITTI, 1242x375, fx 721 px), or a guessed camera."""
    h, w = frame.image.shape[:2]
    notes = []
    aspect, train_aspect = w / h, TRAIN_SIZE_WH[0] / TRAIN_SIZE_WH[1]
    if max(aspect / train_aspect, train_aspect / aspect) > 1.5:
        notes.append(f"aspect ratio {aspect:.2f} (the model was trained on {train_aspect:.2f}, "
                     "KITTI): the image is squashed to the network's size, expect poor depth")
    fx_kitti = frame.camera.fx * TRAIN_SIZE_WH[0] / w
    if not defaulted_camera and not 0.6 < fx_kitti / TRAIN_FX_PX < 1.6:
        notes.append(f"focal length {frame.camera.fx:.0f} px ({fx_kitti:.0f} px at KITTI's width, "
                     f"trained on {TRAIN_FX_PX:.0f}): disparities the model learnt do not fit")
    if defaulted_camera:
        notes.append(f"no calibration: KITTI's camera scaled to {w}x{h} is assumed; depth "
                     "in metres is only right for a KITTI-like camera (give fx and baseline)")
    return notes


def _crosshair(img: np.ndarray, u: float, v: float, image_wh: tuple[int, int]) -> np.ndarray:
    """A copy of display panel ``img`` with a cross-hair at input pixel (u, v)."""
    import cv2

    out = img.copy()
    x = int((u + 0.5) * img.shape[1] / image_wh[0])
    y = int((v + 0.5) * img.shape[0] / image_wh[1])
    for colour, t in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.line(out, (x - 9, y), (x - 3, y), colour, t)
        cv2.line(out, (x + 3, y), (x + 9, y), colour, t)
        cv2.line(out, (x, y - 9), (x, y - 3), colour, t)
        cv2.line(out, (x, y + 3), (x, y + 9), colour, t)
    return out


def wipe(a: np.ndarray, b: np.ndarray, position: float) -> np.ndarray:
    """``a`` left of column position * W, ``b`` right of it, a white divider between."""
    out = b.copy()
    x = int(round(np.clip(position, 0.0, 1.0) * a.shape[1]))
    out[:, :x] = a[:, :x]
    out[:, max(x - 1, 0):x + 1] = 255
    return out


def depth_png_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres -> uint16 millimetres; 0 = no depth in the format's range (no estimate,
    +inf / sky, or beyond 65.534 m)."""
    z = np.asarray(depth_m, np.float64)
    ok = np.isfinite(z) & (z > 0) & (z * 1000.0 < 65534.5)
    return np.where(ok, np.round(np.where(ok, z, 0) * 1000.0), 0).astype(np.uint16)


class Explorer:
    """State and GUI of one viser session.

    Args:
        server: a ``viser.ViserServer``.
        get_result: frame index -> FrameResult (the caller caches).
        num_frames: how many frames ``get_result`` serves.
        names: display names of the frames.
        out_dir: where the server-side export button writes.
        depth_cap_m: initial (and maximum) depth cap.
        pipeline: has ``predict`` (an SVSPipeline); with it the page takes uploads.
        camera_spec: the command line's camera, used for uploads without fx / baseline.
    """

    def __init__(self, server, get_result: Callable[[int], FrameResult], num_frames: int,
                 names: list[str] | None = None, out_dir: Path = Path("svs_view_out"),
                 depth_cap_m: float = 80.0, max_points: int = MAX_POINTS, pipeline=None,
                 camera_spec: CameraSpec | None = None):
        self.server = server
        self.get_result = get_result
        self.num_frames = num_frames
        self.names = list(names or [str(i) for i in range(num_frames)])
        self.out_dir = Path(out_dir)
        self.max_points = max_points
        self.pipeline = pipeline
        self.camera_spec = camera_spec or CameraSpec()
        self.uploads: list[Frame] = []
        self.upload_notes: list[list[str]] = []
        self._upload_results: OrderedDict[int, FrameResult] = OrderedDict()
        self.pending_right: tuple[str, np.ndarray] | None = None
        self.pending_calib: Path | None = None
        self._tmp = Path(tempfile.mkdtemp(prefix="svs-view-"))
        self.errors: list[str] = []
        self.lock = threading.RLock()
        self.index = 0
        self.result = get_result(0)
        self.selected_pixel: tuple[int, int] | None = None
        self._clouds: dict[str, CloudData] = {}
        self._base: dict[str, np.ndarray] = {}
        self.visible_points = 0
        self.timings_ms: dict[str, float] = {}
        self._build_gui(depth_cap_m)
        self._build_scene()
        self.show_frame(0)
        self.reset_view()

    # ------------------------------------------------------------ frames
    @property
    def frame_count(self) -> int:
        return self.num_frames + len(self.uploads)

    @property
    def frame_names(self) -> list[str]:
        return self.names + [f.name for f in self.uploads]

    def result_at(self, index: int) -> FrameResult:
        """Frame ``index``: the command line's, then the uploads (kept UPLOAD_KEEP at a time)."""
        if index < self.num_frames:
            return self.get_result(index)
        j = index - self.num_frames
        if j not in self._upload_results:
            while len(self._upload_results) >= UPLOAD_KEEP:
                self._upload_results.popitem(last=False)
            self._upload_results[j] = compute_methods(self.pipeline, self.uploads[j])
        self._upload_results.move_to_end(j)
        return self._upload_results[j]

    def notes_for(self, index: int) -> list[str]:
        if index >= self.num_frames:
            return self.upload_notes[index - self.num_frames]
        res = self.result_at(index)
        defaulted = not self.camera_spec.explicit and self.camera_spec.calib is None
        return domain_notes(res.frame, defaulted and res.frame.gt_disparity_px is None)

    # ------------------------------------------------------------ construction
    def _build_gui(self, depth_cap_m: float) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=False)
        d = self.result.prediction.num_disparities
        with gui.add_folder("Frame"):
            self.frame_md = gui.add_markdown("")
            self.frame_pick = gui.add_dropdown("frame", self.names or ["-"], initial_value=self.names[0])
            # never disabled: uploads add frames (and viser cannot disable button groups)
            self.nav = gui.add_button_group("frame", ("previous", "next"))
            self.method = gui.add_dropdown("method", list(self.result.methods), initial_value=SVS)
            self.busy = gui.add_progress_bar(100.0, animated=True, visible=False)
            self.note_md = gui.add_markdown("")
        if self.pipeline is not None:
            with gui.add_folder("Your image"):
                self.upload_md = gui.add_markdown(
                    "Upload a left image; optionally first its right view and a calibration "
                    "(KITTI calib, Middlebury calib.txt, camera.json), or type fx / baseline.")
                self.fx_text = gui.add_text("fx (px, optional)", "")
                self.baseline_text = gui.add_text("baseline (m, optional)", "")
                self.upload_right = gui.add_upload_button("right view (optional)", mime_type="image/*")
                self.upload_calib = gui.add_upload_button("calibration (optional)")
                self.upload_image = gui.add_upload_button("upload image", mime_type="image/*",
                                                          color="blue")
        with gui.add_folder("Point cloud"):
            self.depth_cap = gui.add_slider("depth cap (m)", 1.0, float(depth_cap_m), 0.5,
                                            float(depth_cap_m))
            self.edge = gui.add_slider("flying-pixel filter (px/px)", 0.0, 5.0, 0.05,
                                       DEFAULT_EDGE_PX_PER_PX,
                                       hint="drop points whose disparity changes faster than this "
                                            "per pixel (a depth edge the network blurred); 0 = off")
            log_d = float(np.log(d))
            self.max_entropy = gui.add_slider("max entropy (nats)", 0.0, round(log_d, 2), 0.01,
                                              round(log_d, 2),
                                              hint=f"hide uncertain pixels; log D = {log_d:.2f} keeps all")
            self.point_size = gui.add_slider("point size", 0.005, 0.2, 0.005, 0.04)
            self.colour_mode = gui.add_dropdown("colour", COLOUR_MODES, initial_value="RGB")
            self.overlay_gt = gui.add_checkbox("overlay ground truth (sparse green)", False)
            self.reset_button = gui.add_button("reset view")
            self.cloud_md = gui.add_markdown("")
            self.cloud_legend = gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png",
                                              visible=False)
        with gui.add_folder("Download"):
            self.download_buttons = {}
            for kind, label in DOWNLOADS.items():
                self.download_buttons[kind] = gui.add_button(label)
            self.export_button = gui.add_button("save cloud on the server (PLY)")
            self.export_md = gui.add_markdown("")
        with gui.add_folder("Pixel (click the cloud or the camera image)"):
            self.pixel_md = gui.add_markdown("no pixel picked yet")
            self.pixel_plot = gui.add_image(_placeholder_plot(), label="P(d)", format="png")
        self.status_md = gui.add_markdown("")

        self.panel_window = gui.add_panel()
        with self.panel_window.add_tab("Panels"):
            self.panels = {}
            for name, label in (("input", "input"), ("depth", "depth"),
                                ("disparity", "disparity"), ("error", "error (KITTI log colours)"),
                                ("right", "synthetic right view"), ("right_real", "real right view"),
                                ("entropy", "entropy (uncertainty)")):
                self.panels[name] = gui.add_image(np.zeros((8, 8, 3), np.uint8), label=label,
                                                  format="jpeg", jpeg_quality=88)
            self.channel = gui.add_slider("disparity channel d", 0, d - 1, 1, d // 2,
                                          hint="shows P_d; magenta = pixels whose argmax is d")
            self.slice_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="P_d",
                                             format="jpeg", jpeg_quality=88)
        with self.panel_window.add_tab("Compare"):
            self.compare_pair = gui.add_dropdown("compare", COMPARE_PAIRS, initial_value=COMPARE_PAIRS[0])
            self.compare_pos = gui.add_slider("wipe (left | right)", 0.0, 1.0, 0.01, 0.5)
            self.compare_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="",
                                               format="jpeg", jpeg_quality=88)
        self.panel_window.dock_left()
        self.panel_window.set_width(PANEL_WIDTH + 40)

        self.nav.on_click(self._on_nav)
        self.frame_pick.on_update(self._on_frame_pick)
        self.method.on_update(self._on_method)
        self.channel.on_update(self._on_channel)
        self.depth_cap.on_update(self._on_depth_cap)
        self.edge.on_update(self._on_cloud_option)
        self.max_entropy.on_update(self._on_cloud_option)
        self.point_size.on_update(self._on_point_size)
        self.colour_mode.on_update(self._on_cloud_option)
        self.overlay_gt.on_update(self._on_cloud_option)
        self.reset_button.on_click(self._on_reset)
        self.export_button.on_click(self._on_export)
        for kind, button in self.download_buttons.items():
            button.on_click(functools.partial(self._on_download, kind))
        self.compare_pair.on_update(self._on_compare)
        self.compare_pos.on_update(self._on_compare)
        if self.pipeline is not None:
            self.upload_image.on_upload(self._on_upload_image)
            self.upload_right.on_upload(self._on_upload_right)
            self.upload_calib.on_upload(self._on_upload_calib)

    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("-y")
        scene.on_click()(self._on_scene_click)
        self.cloud_handle = None
        self.gt_handle = None
        self.frustum = None
        self.marker = None
        self.marker_ray = None

    # ------------------------------------------------------------ updates
    def _status(self, text: str) -> None:
        self.status_md.content = text

    @contextlib.contextmanager
    def _busy(self, what: str):
        """Show the busy bar while a slow update runs; time it into ``timings_ms``."""
        self.busy.visible = True
        self._status(f"{what} ...")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            ms = (time.perf_counter() - t0) * 1e3
            self.timings_ms[what] = ms
            self.busy.visible = False
            self._status(f"{what}: {ms:.0f} ms")

    @property
    def image_wh(self) -> tuple[int, int]:
        h, w = self.result.frame.image.shape[:2]
        return w, h

    @property
    def display_wh(self) -> tuple[int, int]:
        return display_size(self.image_wh, PANEL_WIDTH)

    def _fit(self, image: np.ndarray, smooth: bool = False) -> np.ndarray:
        return fit_panel(image, self.display_wh, smooth=smooth)

    def show_frame(self, index: int) -> None:
        """Load frame ``index`` and redraw everything."""
        with self.lock, self._busy("frame"):
            self.index = int(index) % self.frame_count
            self.result = self.result_at(self.index)
            self._clouds.clear()
            self._base.clear()
            self.selected_pixel = None
            self._remove_marker()
            names = self.frame_names
            if list(self.frame_pick.options) != names:
                self.frame_pick.options = names
            if self.frame_pick.value != names[self.index]:
                self.frame_pick.value = names[self.index]
            methods = self.result.methods
            self.method.options = methods
            if self.method.value not in methods:
                self.method.value = SVS
            w, h = self.image_wh
            pred = self.result.prediction
            self.frame_md.content = (f"**{names[self.index]}**  ({self.index + 1}/{self.frame_count}, "
                                     f"{w}x{h}, D = {pred.num_disparities})")
            notes = self.notes_for(self.index)
            self.note_md.content = "\n".join(f"- note: {n}" for n in notes)
            d = pred.num_disparities
            self._base["input"] = self._fit(self.result.frame.image, smooth=True)
            self._base["right"] = self._fit(pred.right_view, smooth=True)
            self.panels["right_real"].visible = self.result.frame.right is not None
            if self.result.frame.right is not None:
                self._base["right_real"] = self._fit(self.result.frame.right, smooth=True)
            self._base["entropy"] = with_legend(
                self._fit(entropy_panel(self.result.entropy(), d)),
                entropy_legend(self.display_wh[0], d))
            self._draw_frustum()
            self.update_method()
            self.update_slice()
            self._send_panels()
            self.pixel_plot.image = _placeholder_plot()
            self.pixel_md.content = "no pixel picked yet"

    def _draw_frustum(self) -> None:
        cam = self.result.frame.camera
        fov = 2.0 * math.atan(cam.height / (2.0 * cam.fy))
        aspect = cam.width / cam.height
        self.frustum = self.server.scene.add_camera_frustum(
            "/camera", fov=fov, aspect=aspect, scale=1.0, color=(230, 60, 20),
            image=fit_panel(self.result.frame.image, display_size(self.image_wh, 320)),
            format="jpeg", jpeg_quality=80)
        self.frustum.scale = FRUSTUM_PLANE_M / self.frustum.compute_canonical_frustum_size()[2]

    def view_pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(position, look_at) of the home view: just behind and above the camera, looking
        at the cloud's median point (the orbit centre)."""
        pts = self.current_cloud().points
        centre = np.median(pts, axis=0) if len(pts) else np.array([0.0, 0.0, 10.0])
        centre = np.asarray(centre, np.float64)
        position = (0.0, -0.02 * centre[2] - 0.3, -0.08 * centre[2] - 0.8)
        return position, tuple(float(c) for c in centre)

    def reset_view(self) -> None:
        """Every client's camera (and new clients') to the home view."""
        position, look_at = self.view_pose()
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = position, look_at, (0.0, -1.0, 0.0)
        for client in self.server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = look_at
            client.camera.up_direction = (0.0, -1.0, 0.0)

    def _has_error(self, method: str) -> bool:
        return GROUND_TRUTH in self.result.disparities and method != GROUND_TRUTH

    def update_method(self) -> None:
        """Disparity, depth and error panels and the cloud of the selected method."""
        with self.lock:
            res, method = self.result, self.method.value
            wd = self.display_wh[0]
            disp = res.disparities[method]
            self._base["disparity"] = with_legend(
                self._fit(disparity_panel(disp, res.max_disparity_px, res.valid[method])),
                disparity_legend(wd, res.max_disparity_px))
            has_err = self._has_error(method)
            self.panels["error"].visible = has_err
            if has_err:
                self._base["error"] = with_legend(self._fit(self._error_image(method)),
                                                  error_legend(wd))
            # the colour list offers only what the cloud can show (no "error" without GT)
            modes = COLOUR_MODES if has_err else tuple(m for m in COLOUR_MODES if m != "error")
            if tuple(self.colour_mode.options) != modes:
                if self.colour_mode.value not in modes:
                    self.colour_mode.value = "RGB"
                self.colour_mode.options = modes
            self._update_depth_panel()
            self.update_cloud()

    def _update_depth_panel(self) -> None:
        method = self.method.value
        w, h = self.display_wh
        depth = fit_panel(self.result.depth_m(method), (w, h))   # nearest: keeps inf / NaN
        cap = float(self.depth_cap.value)
        self._base["depth"] = with_legend(depth_panel(depth, cap), depth_legend(w, cap))

    def _error_image(self, method: str) -> np.ndarray:
        key = f"error:{method}"
        if key not in self.result._cache:
            f = self.result.frame
            self.result._cache[key] = error_panel(self.result.disparities[method], f.gt_disparity_px,
                                                  f.gt_valid)
        return self.result._cache[key]

    def _cloud(self, method: str) -> CloudData:
        if method not in self._clouds:
            err = self._error_image(method) if self._has_error(method) else None
            self._clouds[method] = cloud_data(self.result, method, self.max_points, err)
        return self._clouds[method]

    def _keep(self, data: CloudData) -> np.ndarray:
        """Points passing the depth cap, the flying-pixel filter and the entropy threshold."""
        keep = data.depth_m <= float(self.depth_cap.value)
        tau = float(self.edge.value)
        if tau > 0:
            keep &= data.gradient <= tau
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
        """Points of the selected method: shown, and dropped by each rule (a point dropped by
        several rules counts under the first: cap, flying, uncertain)."""
        data = self._cloud(self.method.value)
        cap = data.depth_m > float(self.depth_cap.value)
        tau = float(self.edge.value)
        flying = ~cap & (data.gradient > tau) if tau > 0 else np.zeros_like(cap)
        uncertain = ~cap & ~flying & (data.entropy > float(self.max_entropy.value))
        return {"shown": int(self._keep(data).sum()), "beyond cap": int(cap.sum()),
                "flying": int(flying.sum()), "uncertain": int(uncertain.sum())}

    def update_cloud(self) -> None:
        """Re-filter and recolour the cloud (cap, filters, colour mode, GT overlay)."""
        with self.lock:
            cloud = self.current_cloud()
            self.visible_points = len(cloud)
            size = float(self.point_size.value)
            self.cloud_handle = self.server.scene.add_point_cloud(
                "/cloud", points=cloud.points, colors=cloud.colours, point_size=size,
                precision="float16", point_shape="rounded")
            c = self.cloud_counts()
            self.cloud_md.content = (
                f"{c['shown']:,} points shown; not shown: {c['beyond cap']:,} beyond the cap "
                f"or sky (disparity 0 = infinitely far), {c['flying']:,} flying pixels, "
                f"{c['uncertain']:,} too uncertain")
            mode, cap = self.colour_mode.value, float(self.depth_cap.value)
            self.cloud_legend.visible = mode != "RGB"
            if mode == "depth":
                self.cloud_legend.image = depth_legend(PANEL_WIDTH // 2 + 60, cap)
            elif mode == "error":
                self.cloud_legend.image = error_legend(PANEL_WIDTH // 2 + 60)
            show_gt = self.overlay_gt.value and self._has_error(self.method.value)
            if show_gt:
                gt = self._cloud(GROUND_TRUTH)
                keep = np.flatnonzero(gt.depth_m <= cap)[::GT_OVERLAY_EVERY]
                self.gt_handle = self.server.scene.add_point_cloud(
                    "/cloud_gt", points=gt.points[keep], colors=GT_OVERLAY_RGB,
                    point_size=size * 0.6, precision="float16", point_shape="circle")
            elif self.gt_handle is not None:
                self.gt_handle.remove()
                self.gt_handle = None

    def update_slice(self) -> None:
        """P_d of the selected channel at the input's aspect, winners in magenta."""
        with self.lock:
            pred = self.result.prediction
            ch = int(self.channel.value)
            panel = prob_slice_panel(pred.prob_volume, ch, argmax=self.result.argmax())
            channel_px = ch * self.image_wh[0] / pred.prob_volume.shape[2]
            self._base["prob_slice"] = with_legend(self._fit(panel),
                                                   prob_legend(self.display_wh[0], channel_px))
            self._send("prob_slice")

    def update_compare(self) -> None:
        """The wipe between the two panels the compare dropdown names."""
        pair = self.compare_pair.value
        a_name, b_name = COMPARE_SOURCES[pair]
        if b_name == "right_real" and "right_real" not in self._base:
            b_name = "right"
        a, b = self._base[a_name], self._base[b_name]
        # colour bars differ in height from photos: compare the image parts
        h = self.display_wh[1]
        self.compare_image.image = wipe(a[:h], b[:h], float(self.compare_pos.value))

    def _send(self, name: str) -> None:
        img = self._base.get(name)
        if img is None:
            return
        if self.selected_pixel is not None:
            img = _crosshair(img, *self.selected_pixel, self.image_wh)
        target = self.slice_image if name == "prob_slice" else self.panels[name]
        target.image = img

    def _send_panels(self) -> None:
        for name in self._base:
            self._send(name)
        self.update_compare()

    def pixel_table(self, u: int, v: int) -> str:
        """Markdown: every method's disparity (px of the input) and depth (m) at (u, v)."""
        res = self.result
        rows = ["| method | disparity (px) | depth (m) |", "|---|---:|---:|"]
        for m in res.methods:
            d = float(res.disparities[m][v, u])
            z = float(res.depth_m(m)[v, u])
            has = bool(res.valid[m][v, u])
            ztxt = "none" if np.isnan(z) else ("inf (sky)" if np.isinf(z) else f"{z:.2f}")
            dtxt = f"{d:.2f}" if has else "none"
            mark = " (shown)" if m == self.method.value else ""
            rows.append(f"| {m}{mark} | {dtxt} | {ztxt} |")
        return "\n".join(rows)

    def select_pixel(self, u: int, v: int) -> None:
        """Show pixel (u, v)'s distribution over disparities (input pixels) and mark it."""
        with self.lock:
            res = self.result
            pred = res.prediction
            w, h = self.image_wh
            u, v = int(np.clip(u, 0, w - 1)), int(np.clip(v, 0, h - 1))
            net_wh = (pred.prob_volume.shape[2], pred.prob_volume.shape[1])
            un, vn = net_pixel(u, v, (w, h), net_wh)
            prob = pred.prob_volume[:, vn, un]
            px_per_channel = w / net_wh[0]
            expectation = float(pred.prob_disparity[vn, un]) * px_per_channel
            final_px = float(res.disparities[self.method.value][v, u])
            self.pixel_plot.image = distribution_plot(prob, expectation, final_px,
                                                      px_per_channel=px_per_channel)
            depth = float(res.depth_m(self.method.value)[v, u])
            self.pixel_md.content = (
                f"pixel (u={u}, v={v}) of the {w}x{h} input: argmax d = {int(prob.argmax())} "
                f"(= {prob.argmax() * px_per_channel:.1f} px), E[d] = {expectation:.1f} px "
                f"(yellow), {self.method.value} = {final_px:.1f} px (red)\n\n"
                + self.pixel_table(u, v))
            self.selected_pixel = (u, v)
            self._draw_marker(u, v, depth)
            self._send_panels()

    def _remove_marker(self) -> None:
        for handle in (self.marker, self.marker_ray):
            if handle is not None:
                handle.remove()
        self.marker = self.marker_ray = None

    def _draw_marker(self, u: int, v: int, depth_m: float) -> None:
        """A sphere at the picked pixel's 3D point and the ray from the camera to it."""
        self._remove_marker()
        if not (np.isfinite(depth_m) and depth_m > 0):
            return
        cam = self.result.frame.camera
        p = np.array([(u - cam.cx) / cam.fx * depth_m, (v - cam.cy) / cam.fy * depth_m, depth_m])
        self.marker = self.server.scene.add_icosphere(
            "/pick", radius=float(np.clip(0.012 * depth_m, 0.03, 1.0)), color=(255, 40, 40),
            position=tuple(p))
        self.marker_ray = self.server.scene.add_line_segments(
            "/pick_ray", points=np.stack([np.zeros(3), p])[None].astype(np.float32),
            colors=(255, 40, 40), thickness=2.0, thickness_units="screen")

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

    # ------------------------------------------------------------ uploads
    def _upload_camera(self, width: int, height: int) -> tuple[Camera, bool]:
        """(camera, defaulted) of an upload: the uploaded calibration, else the fx / baseline
        fields, else the command line's camera (KITTI's scaled when it named none)."""
        from svs_model.camera import kitti_default_camera

        fx_txt, b_txt = self.fx_text.value.strip(), self.baseline_text.value.strip()
        if self.pending_calib is not None:
            return resolve_camera(CameraSpec(calib=self.pending_calib), width, height), False
        if fx_txt or b_txt:
            try:
                fx = float(fx_txt) if fx_txt else None
                baseline = float(b_txt) if b_txt else None
            except ValueError:
                raise SVSError(f"fx / baseline must be numbers, got {fx_txt!r} / {b_txt!r}") from None
            if fx is None or baseline is None or not (fx > 0 and baseline > 0
                                                       and math.isfinite(fx * baseline)):
                raise SVSError("give both fx (px, > 0) and baseline (m, > 0), or neither")
            return resolve_camera(CameraSpec(fx=fx, baseline_m=baseline), width, height), False
        if self.camera_spec.explicit or self.camera_spec.calib is not None:
            return resolve_camera(self.camera_spec, width, height), False
        return kitti_default_camera(width, height), True

    def add_upload(self, name: str, content: bytes) -> int:
        """Decode an uploaded image, predict every method on it and show it; returns its
        frame index. SVSError (nothing added) when the file is not a usable image."""
        with self.lock:
            image = decode_upload(name, content)
            h, w = image.shape[:2]
            camera, defaulted = self._upload_camera(w, h)
            right = None
            if self.pending_right is not None:
                right = fit_panel(self.pending_right[1], (w, h), smooth=True)
            stem = Path(name).stem or "upload"
            taken = set(self.frame_names)
            label = stem if stem not in taken else next(
                f"{stem} ({i})" for i in range(2, 10_000) if f"{stem} ({i})" not in taken)
            if len(self.uploads) >= MAX_UPLOADS:
                raise SVSError(f"at most {MAX_UPLOADS} uploads per session; restart the viewer "
                               "for more")
            frame = Frame(label, image, camera, right)
            t0 = time.perf_counter()
            self.uploads.append(frame)
            self.upload_notes.append(domain_notes(frame, defaulted))
            index = self.frame_count - 1
            try:
                self.result_at(index)
            except Exception:
                self.uploads.pop()
                self.upload_notes.pop()
                raise
            self.show_frame(index)
            self.reset_view()
            self.timings_ms["upload"] = (time.perf_counter() - t0) * 1e3
            self.pending_right = None
            return index

    def _upload_message(self, text: str, event=None, error: bool = False) -> None:
        self.upload_md.content = f"**error:** {text}" if error else text
        client = getattr(event, "client", None)
        if client is not None:
            client.add_notification("upload failed" if error else "upload", text,
                                    color="red" if error else None, auto_close_seconds=8.0)

    @guarded
    def _on_upload_image(self, event) -> None:
        f = self.upload_image.value
        try:
            t0 = time.perf_counter()
            index = self.add_upload(f.name, f.content)
        except SVSError as e:
            self._upload_message(str(e), event, error=True)
            return
        w, h = self.image_wh
        self._upload_message(f"`{f.name}` ({w}x{h}) is frame {index + 1}, ready in "
                             f"{time.perf_counter() - t0:.1f} s", event)

    @guarded
    def _on_upload_right(self, event) -> None:
        f = self.upload_right.value
        try:
            self.pending_right = (f.name, decode_upload(f.name, f.content, "right view"))
        except SVSError as e:
            self._upload_message(str(e), event, error=True)
            return
        self._upload_message(f"right view `{f.name}` will go with the next uploaded image", event)

    @guarded
    def _on_upload_calib(self, event) -> None:
        f = self.upload_calib.value
        if len(f.content) > 1_000_000:
            self._upload_message(f"{f.name}: too large for a calibration file", event, error=True)
            return
        suffix = Path(f.name).suffix.lower() if Path(f.name).suffix.lower() in (".json", ".txt") else ".txt"
        path = self._tmp / f"calib_{len(self.uploads)}{suffix}"
        path.write_bytes(f.content)
        try:   # read it now, so a bad file is reported now
            resolve_camera(CameraSpec(calib=path), 1242, 375)
        except SVSError as e:
            self._upload_message(str(e).replace(str(path), f.name), event, error=True)
            return
        self.pending_calib = path
        self._upload_message(f"calibration `{f.name}` is used for the uploads from now on", event)

    # ------------------------------------------------------------ downloads
    def _slug(self) -> str:
        return f"{self.frame_names[self.index]}_{self.method.value.split(' ')[0].lower()}"

    def download(self, kind: str) -> tuple[str, bytes]:
        """(file name, bytes) of a download: see DOWNLOADS. Files go through the same
        writers as the command line's, into a private temp folder, then into memory."""
        from svs_model.io_utils import save_npy, write_kitti_disparity

        with self.lock:
            res, method = self.result, self.method.value
            slug = self._slug()
            d = self._tmp / "downloads"
            d.mkdir(exist_ok=True)
            if kind == "ply":
                path = write_cloud(d / f"{slug}_cloud.ply", self.current_cloud())
            elif kind == "glb":
                keep = res.keep(method, float(self.edge.value), self._entropy_limit())
                mesh = depth_mesh(res.depth_m(method), res.frame.camera, res.frame.image,
                                  res.disparities[method], keep, float(self.depth_cap.value),
                                  float(self.edge.value), res.native_width(method))
                path = write_mesh(d / f"{slug}_mesh.glb", mesh)
            elif kind == "disparity_png":
                disp = np.where(res.valid[method], res.disparities[method], 0.0)
                path = d / f"{slug}_disparity_x256.png"
                write_kitti_disparity(path, disp)
            elif kind == "depth_png":
                import cv2

                path = d / f"{slug}_depth_mm.png"
                if not cv2.imwrite(str(path), depth_png_mm(res.depth_m(method))):
                    raise SVSError(f"{path}: cannot write the depth PNG")
            elif kind == "depth_npy":
                path = d / f"{slug}_depth_m.npy"
                save_npy(path, res.depth_m(method).astype(np.float32))
            elif kind == "prob_npz":
                pred = res.prediction
                path = d / f"{self.frame_names[self.index]}_prob_volume.npz"
                w = res.frame.image.shape[1]
                np.savez_compressed(
                    path, prob_volume=pred.prob_volume.astype(np.float16),
                    disparity_px_of_channel=(np.arange(pred.num_disparities)
                                             * w / pred.prob_volume.shape[2]).astype(np.float32),
                    image_size_wh=np.array(self.image_wh), fx_px=res.frame.camera.fx,
                    baseline_m=res.frame.camera.baseline_m)
            else:
                raise SVSError(f"unknown download {kind!r}")
            data = path.read_bytes()
            path.unlink()
            return path.name, data

    def _entropy_limit(self) -> float | None:
        v = float(self.max_entropy.value)
        return v if v < float(self.max_entropy.max) else None

    # ------------------------------------------------------------ callbacks
    @guarded
    def _on_nav(self, event) -> None:
        step = -1 if self.nav.value == "previous" else 1
        self.show_frame(self.index + step)

    @guarded
    def _on_frame_pick(self, _event) -> None:
        names = self.frame_names
        if self.frame_pick.value in names and names.index(self.frame_pick.value) != self.index:
            self.show_frame(names.index(self.frame_pick.value))

    @guarded
    def _on_method(self, _event) -> None:
        with self._busy("method"):
            self.update_method()
            if self.selected_pixel is not None:
                self.select_pixel(*self.selected_pixel)
            else:
                self._send_panels()

    @guarded
    def _on_channel(self, _event) -> None:
        self.update_slice()

    @guarded
    def _on_depth_cap(self, _event) -> None:
        with self.lock:
            self.update_cloud()
            self._update_depth_panel()
            self._send("depth")
            self.update_compare()

    @guarded
    def _on_cloud_option(self, _event) -> None:
        self.update_cloud()

    @guarded
    def _on_compare(self, _event) -> None:
        self.update_compare()

    @guarded
    def _on_reset(self, _event) -> None:
        self.reset_view()

    @guarded
    def _on_point_size(self, _event) -> None:
        if self.cloud_handle is not None:
            self.cloud_handle.point_size = float(self.point_size.value)
        if self.gt_handle is not None:
            self.gt_handle.point_size = float(self.point_size.value) * 0.6

    @guarded
    def _on_scene_click(self, event) -> None:
        picked = self.pick_pixel(event.ray_origin, event.ray_direction)
        if picked is None:
            self.pixel_md.content = ("nothing under the click: aim at a point of the cloud or "
                                     "at the image on the camera frustum")
            return
        self.select_pixel(*picked)

    @guarded
    def _on_export(self, _event) -> None:
        self.export_md.content = f"wrote `{self.export()}` on the server"

    @guarded
    def _on_download(self, kind: str, event) -> None:
        with self._busy(f"download {kind}"):
            name, data = self.download(kind)
        client = getattr(event, "client", None)
        target = client if client is not None else self.server
        target.send_file_download(name, data, save_immediately=True)
        self.export_md.content = f"sent `{name}` ({len(data) / 1e6:.2f} MB) to the browser"

    def export(self) -> Path:
        """Write the cloud as shown (float32, full precision) to out_dir; returns the path."""
        with self.lock:
            slug = self.method.value.split(" ")[0].lower()
            path = self.out_dir / f"{self.frame_names[self.index]}_{slug}_cap{self.depth_cap.value:g}m.ply"
            return write_cloud(path, self.current_cloud())


def _placeholder_plot(width: int = 360, height: int = 160) -> np.ndarray:
    """What the P(d) chart shows before a click (not the flat uniform bars)."""
    import cv2

    img = np.full((height, width, 3), 245, np.uint8)
    for i, line in enumerate(("click a point of the cloud, or the image",
                              "on the camera frustum, to see its P(d)")):
        cv2.putText(img, line, (14, 70 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (90, 90, 90), 1,
                    cv2.LINE_AA)
    return img


def serve_forever(server) -> None:
    """Block until Ctrl+C, then stop the server."""
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("stopping viser", file=sys.stderr)
    finally:
        server.stop()

