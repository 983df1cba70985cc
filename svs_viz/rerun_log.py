"""Log SVS frames to rerun (rerun-sdk 0.41): one frame per step of the ``frame`` timeline.

Entity layout (all under the recording root):
    input, right/synthetic, right/real            rr.Image
    prob_volume                                   rr.Tensor (disparity, height, width), float16
    disparity/primitive, disparity/final, error   rr.Image, fixed colour range across frames
    depth                                         rr.DepthImage(meter=1, depth_range=(0, cap))
    entropy                                       rr.Image (0 .. log D)
    metrics/<name>/<method>                       rr.Scalars (D1-all %, AbsRel) when GT is given
    metrics/table                                 rr.TextDocument (markdown): this frame's metrics
    world                                         rr.ViewCoordinates.RDF (OpenCV camera frame)
    world/camera                                  rr.Transform3D (the camera at the origin)
    world/camera/image                            rr.Pinhole + rr.Image (the frustum)
    world/camera/source                           rr.TextDocument: where the camera came from
                                                  (calibration / flags / exif / assumed) and its numbers
    world/points                                  rr.Points3D capped at the depth cap
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_model.geometry import disparity_to_depth, point_cloud
from svs_model.io_utils import atomic_path
from svs_model.signals import exit_on_signals as _exit_on_signals
from svs_viz.frames import GROUND_TRUTH, PRIMITIVE, SVS, FrameResult
from svs_viz.panels import disparity_panel, entropy_panel, error_panel

APP_ID = "svs"
METHOD_SLUGS = {SVS: "svs", PRIMITIVE: "primitive", "stereo (real right view)": "stereo",
                "OpenCV SGBM": "sgbm"}


@dataclass(frozen=True)
class LogSettings:
    """What to log and how small.

    depth_cap_m: farthest depth in the cloud and the depth colour range.
    max_disp_px: top of the disparity colour range (None: (D-1) * W / w_net of the first frame).
    volume_stride: spatial subsampling of the probability volume (2 = quarter the pixels;
        the tensor view only needs to pick channels). point_stride: of the cloud.
    """

    depth_cap_m: float = 80.0
    max_disp_px: float | None = None
    volume_stride: int = 2
    point_stride: int = 2


GT_POINTS_RGB = (0, 220, 90)


def blueprint(has_gt: bool = True, has_right: bool = True, several_frames: bool = True):
    """Default layout: 2D panels on the left, tensor + 3D + metrics on the right. The
    metrics are a table of the frame shown; curves over frames only with several frames."""
    import rerun as rr
    import rerun.blueprint as rrb

    views_2d = [rrb.Spatial2DView(origin="input", name="input"),
                rrb.Spatial2DView(origin="right/synthetic", name="synthetic right view")]
    if has_right:
        views_2d.append(rrb.Spatial2DView(origin="right/real", name="real right view"))
    views_2d += [rrb.Spatial2DView(origin="disparity/primitive", name="primitive disparity"),
                 rrb.Spatial2DView(origin="disparity/final", name="final disparity"),
                 rrb.Spatial2DView(origin="depth", name="depth (m)"),
                 rrb.Spatial2DView(origin="entropy", name="entropy (uncertainty)")]
    if has_gt:
        views_2d.append(rrb.Spatial2DView(origin="error", name="error (KITTI log colours)"))
    right_col = [rrb.Spatial3DView(origin="world", name="point cloud"),
                 # the slice is (height, width) and fills the view keeping its aspect, so the
                 # dimension labels sit beside it rather than over it
                 rrb.TensorView(origin="prob_volume", name="probability volume P_d",
                                slice_selection=rrb.archetypes.TensorSliceSelection(
                                    width=2, height=1,
                                    indices=[rr.encodings.TensorDimensionIndexSelection(0, 0)]),
                                view_fit=rrb.archetypes.TensorViewFit("FillKeepAspectRatio"))]
    if has_gt:
        table = rrb.TextDocumentView(origin="metrics/table", name="metrics of this frame")
        if several_frames:
            right_col.append(rrb.Horizontal(
                table, rrb.TimeSeriesView(origin="metrics/d1_all", name="D1-all %"),
                rrb.TimeSeriesView(origin="metrics/abs_rel", name="AbsRel")))
        else:
            right_col.append(table)
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Grid(*views_2d, grid_columns=2),
                       rrb.Vertical(*right_col, row_shares=[3, 2, 1][:len(right_col)]),
                       column_shares=[3, 2]),
        collapse_panels=True)


def _pinhole(camera):
    import rerun as rr

    return rr.Pinhole(image_from_camera=[[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1]],
                      resolution=[camera.width, camera.height], camera_xyz=rr.ViewCoordinates.RDF,
                      image_plane_distance=1.0)


def frame_metrics(result: FrameResult, depth_cap_m: float) -> dict[str, dict[str, float]]:
    """D1-all (%) and AbsRel of every predicted method against the GT: name -> method -> value."""
    from svs_model.eval.depth_protocol import depth_metrics
    from svs_model.eval.metrics import d1_all

    if GROUND_TRUTH not in result.disparities:
        return {}
    gt, valid = result.frame.gt_disparity_px, result.frame.gt_valid
    cam = result.frame.camera
    gt_depth = np.where(valid, disparity_to_depth(gt, cam.fx, cam.baseline_m), 0.0)
    out: dict[str, dict[str, float]] = {"d1_all": {}, "abs_rel": {}}
    if not valid.any():
        return {}
    for method, disp in result.disparities.items():
        if method == GROUND_TRUTH:
            continue
        slug = METHOD_SLUGS.get(method, method)
        out["d1_all"][slug] = d1_all(disp, gt, valid)
        # the protocol clamps: no estimate (NaN) counts as the nearest depth, +inf as the cap
        pred_depth = np.clip(np.nan_to_num(result.depth_m(method), nan=1e-3), 1e-3, depth_cap_m)
        if ((gt_depth > 1e-3) & (gt_depth < depth_cap_m)).any():
            out["abs_rel"][slug] = depth_metrics(gt_depth, pred_depth, 1e-3, depth_cap_m,
                                                 crop=None)["abs_rel"]
    return out


def metrics_markdown(metrics: dict[str, dict[str, float]]) -> str:
    """``frame_metrics`` as a markdown table: one row per method."""
    methods = list(dict.fromkeys(m for per in metrics.values() for m in per))
    rows = ["| method | D1-all % | AbsRel |", "|---|---:|---:|"]
    for m in methods:
        d1 = metrics.get("d1_all", {}).get(m)
        ar = metrics.get("abs_rel", {}).get(m)
        rows.append(f"| {m} | {'-' if d1 is None else f'{d1:.2f}'} | "
                    f"{'-' if ar is None else f'{ar:.3f}'} |")
    return "\n".join(rows)


def log_frame(rec, index: int, result: FrameResult, settings: LogSettings) -> None:
    """Log every layer of one frame at ``frame`` = ``index`` into recording ``rec``."""
    import rerun as rr

    rec.set_time("frame", sequence=index)
    pred, frame = result.prediction, result.frame
    max_disp = settings.max_disp_px or result.max_disparity_px
    rec.log("input", rr.Image(frame.image))
    rec.log("right/synthetic", rr.Image(pred.right_view))
    if frame.right is not None:
        rec.log("right/real", rr.Image(frame.right))
    s = max(1, settings.volume_stride)
    volume = np.ascontiguousarray(pred.prob_volume[:, ::s, ::s], dtype=np.float16)
    rec.log("prob_volume", rr.Tensor(volume, dim_names=("disparity", "height", "width"),
                                     value_range=(0.0, 1.0)))
    rec.log("disparity/primitive", rr.Image(disparity_panel(result.disparities[PRIMITIVE], max_disp)))
    rec.log("disparity/final", rr.Image(disparity_panel(result.disparities[SVS], max_disp)))
    depth = result.depth_m(SVS)
    rec.log("depth", rr.DepthImage(np.where(depth <= settings.depth_cap_m, depth, 0).astype(np.float32),
                                   meter=1.0, depth_range=(0.0, settings.depth_cap_m)))
    rec.log("entropy", rr.Image(entropy_panel(result.entropy(), pred.num_disparities)))
    if GROUND_TRUTH in result.disparities:
        rec.log("error", rr.Image(error_panel(result.disparities[SVS], frame.gt_disparity_px,
                                              frame.gt_valid)))
        metrics = frame_metrics(result, settings.depth_cap_m)
        for name, per_method in metrics.items():
            for slug, value in per_method.items():
                rec.log(f"metrics/{name}/{slug}", rr.Scalars(value))
        if metrics:
            rec.log("metrics/table", rr.TextDocument(metrics_markdown(metrics),
                                                     media_type=rr.MediaType.MARKDOWN))
    rec.log("world/camera/image", _pinhole(frame.camera), rr.Image(frame.image))
    rec.log("world/camera/source", rr.TextDocument(frame.camera_resolution.summary()))
    pts, cols, _ = point_cloud(depth, frame.camera, frame.image, depth_cap_m=settings.depth_cap_m,
                               stride=settings.point_stride)
    rec.log("world/points", rr.Points3D(pts, colors=cols, radii=rr.Radius.ui_points(1.5)))
    if GROUND_TRUTH in result.disparities:
        # the ground truth as its own entity: LiDAR (or GT disparity) points, green
        gt_depth = result.depth_m(GROUND_TRUTH)
        gpts, _, _ = point_cloud(np.where(np.isfinite(gt_depth), gt_depth, 0.0), frame.camera,
                                 frame.image, depth_cap_m=settings.depth_cap_m, stride=1)
        rec.log("world/ground_truth", rr.Points3D(gpts, colors=GT_POINTS_RGB,
                                                  radii=rr.Radius.ui_points(2.0)))


def _log_static(rec) -> None:
    import rerun as rr

    rec.log("world", rr.ViewCoordinates.RDF, static=True)
    rec.log("world/camera", rr.Transform3D(translation=[0.0, 0.0, 0.0]), static=True)


def new_recording(recording_id: str | None = None):
    import rerun as rr

    return rr.RecordingStream(APP_ID, recording_id=recording_id)


RRD_FLUSH_TIMEOUT_S = 600.0  # rerun's flush can wait forever once its file writer has died


def _rerun_write_failure(failure: Exception | None, native_lines: list[str]) -> OSError | None:
    """The OSError behind a failed .rrd write, from rerun's own log lines ("Failed to write:
    No space left on device (os error 28)"), else from its exception; None when it wrote."""
    import errno
    import re

    sink_lines = [line for line in native_lines if "re_log_encoding" in line or "re_sdk" in line]
    for line in sink_lines:
        m = re.search(r"\(os error (\d+)\)", line)
        if m:
            code = int(m.group(1))
            return OSError(code, os.strerror(code))
    if failure is not None or sink_lines:
        return OSError(errno.EIO, f"rerun could not write the recording: {failure or sink_lines[0]}")
    return None


def write_rrd(results: Iterable[FrameResult], out: str | os.PathLike,
              settings: LogSettings = LogSettings(), has_gt: bool = True,
              has_right: bool = True, several_frames: bool = True) -> Path:
    """Log ``results`` (frame 0, 1, ...) into ``out`` (.rrd), atomically. Returns ``out``.
    A failed write (a full disk) is one SVSError naming ``out``: rerun's file writer runs in
    its own thread and reports on the native stderr, which is held for the write (other
    lines are passed on after it)."""
    from svs_model.io_utils import captured_native_stderr

    out = Path(out)
    if out.suffix != ".rrd":
        raise SVSError(f"{out}: --rrd output must end in .rrd")
    with atomic_path(out) as tmp:
        native: list[str] = []
        failure = None
        try:
            with captured_native_stderr() as native:
                rec = new_recording()
                rec.save(tmp, default_blueprint=blueprint(has_gt, has_right, several_frames))
                _log_static(rec)
                n = 0
                for i, result in enumerate(results):
                    log_frame(rec, i, result, settings)
                    n += 1
                try:
                    rec.flush(timeout_sec=RRD_FLUSH_TIMEOUT_S)
                    rec.disconnect()
                except RuntimeError as e:  # "File-writer thread shut down prematurely"
                    failure = e
                    with contextlib.suppress(RuntimeError):
                        rec.disconnect()  # rerun says it failed now, inside the capture
        finally:
            for line in native:
                if "re_log_encoding" not in line and "re_sdk" not in line:
                    print(line, file=sys.stderr)
        error = _rerun_write_failure(failure, native)
        if error is not None:
            raise error  # atomic_path: one line naming ``out``, the temp file removed
        if n == 0:
            raise SVSError(f"{out}: no frames to log")
    return out


def spawn_viewer(results: Iterable[FrameResult], settings: LogSettings = LogSettings(),
                 has_gt: bool = True, has_right: bool = True, several_frames: bool = True) -> None:
    """Stream ``results`` to a native rerun viewer started for the purpose."""
    rec = new_recording()
    rec.spawn(default_blueprint=blueprint(has_gt, has_right, several_frames))
    _log_static(rec)
    for i, result in enumerate(results):
        log_frame(rec, i, result, settings)
    rec.flush()


def port_is_free(host: str, port: int) -> bool:
    """Whether a server could listen on ``port`` now. SO_REUSEADDR, as servers set it:
    connections of a server just stopped linger in TIME_WAIT and must not count."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def check_ports_free(host: str, web_port: int, grpc_port: int) -> None:
    """SVSError naming the port when either of the two is taken (or they are the same)."""
    if web_port == grpc_port:
        raise SVSError(f"--web-port and --grpc-port must differ (both are {web_port})")
    for what, option, port in (("--web-port", "--web-port", web_port), ("gRPC", "--grpc-port", grpc_port)):
        if not port_is_free(host, port):
            other = port + 10 if port + 10 <= 65535 else port - 10
            raise SVSError(f"port {port} ({what}) on {host} is in use; pick another "
                           f"(e.g. {option} {other})")


def exit_on_signals(signals: tuple[str, ...] = ("SIGTERM", "SIGHUP")) -> contextlib.AbstractContextManager:
    """Within the block, SIGTERM / SIGHUP raise ``SystemExit(128 + signal number)`` (143 /
    129), so ``finally`` blocks and atexit handlers run: a plain SIGTERM would end the
    process without them and leave the viewer child and the temp folder behind. SIGINT
    already raises KeyboardInterrupt (exit 130). Main thread only; other threads no-op."""
    return _exit_on_signals(signals)


def serve_rrd(rrd: Path, host: str = "127.0.0.1", web_port: int = 9090, grpc_port: int = 9876,
              wait: bool = True) -> subprocess.Popen:
    """Serve ``rrd`` in rerun's web viewer on ``host`` (the rerun CLI binds both its HTTP and
    gRPC ports there). Blocks until Ctrl+C / SIGTERM / SIGHUP when ``wait`` (the viewer is
    stopped on every way out and the interrupt propagates: exit 130 / 143 / 129); returns
    the process otherwise."""
    check_ports_free(host, web_port, grpc_port)
    cmd = [*rerun_command(), "--serve-web", "--bind", host,
           "--web-viewer-port", str(web_port), "--port", str(grpc_port), str(rrd)]
    env = dict(os.environ, RERUN_ANALYTICS="false")
    # A session of its own (Ctrl+C in the terminal reaches us, and we stop it: a plain
    # terminate() of a `python -m rerun` wrapper would leave its viewer child running), and
    # it dies with us even on SIGKILL (the parent-death signal).
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=die_with_parent(os.getpid()))
    url = (f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{grpc_port}%2Fproxy")
    print(f"rerun web viewer: {url}  (Ctrl+C to stop)", file=sys.stderr)
    if not wait:
        return proc
    with exit_on_signals():
        try:
            proc.wait()
        finally:
            stop_server(proc)
    if proc.returncode not in (0, -15):
        err = (proc.stderr.read() if proc.stderr else b"").decode(errors="replace").strip()
        last = err.splitlines()[-1] if err else f"exit code {proc.returncode}"
        raise SVSError(f"rerun's web viewer stopped by itself ({last})")
    return proc


def stop_server(proc: subprocess.Popen) -> None:
    """Stop a server started by :func:`serve_rrd`, the viewer binary it spawned included."""
    import signal

    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def rerun_command() -> list[str]:
    """The rerun viewer binary itself (one process, so the parent-death signal reaches the
    server), else ``python -m rerun`` (a wrapper that runs the binary as its child)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        binary = Path(folder) / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file() and os.access(binary, os.X_OK):
            return [str(binary)]
    return [sys.executable, "-m", "rerun"]


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int):
    """A ``preexec_fn`` for Popen that makes the child get SIGTERM when the parent dies,
    however it dies (SIGKILL included): prctl(PR_SET_PDEATHSIG) on Linux; None elsewhere
    (the child then lives on after a SIGKILL, as any child would)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None

    def preexec() -> None:
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before the prctl: go now
            os._exit(1)

    return preexec


# The watchdog of a temp folder: a tiny process that waits for the end of a pipe from its
# parent (the pipe ends when the parent exits, even on SIGKILL, where no atexit or finally
# runs) and then removes the folder. Its own session: Ctrl+C in the terminal is not for it.
_WATCHDOG = """
import shutil, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGHUP, signal.SIG_IGN)
sys.stdin.buffer.read()
shutil.rmtree(sys.argv[1], ignore_errors=True)
"""
_watchdogs: list[subprocess.Popen] = []  # their pipes stay open as long as this process lives


def remove_when_this_process_ends(folder: Path) -> None:
    """Remove ``folder`` when this process ends, on every way out: atexit for a normal
    exit, a watchdog process for the rest (SIGKILL, a crash of the interpreter)."""
    import atexit

    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    try:
        _watchdogs.append(subprocess.Popen([sys.executable, "-I", "-c", _WATCHDOG, str(folder)],
                                           stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL, start_new_session=True))
    except OSError as e:  # no watchdog: atexit still covers every exit but a SIGKILL
        print(f"warning: cannot start the clean-up watchdog of {folder} ({e.strerror})", file=sys.stderr)


def temp_rrd_dir() -> Path:
    """A private temp folder for an .rrd that only lives while it is served: removed when
    this process ends, however it ends (see ``remove_when_this_process_ends``)."""
    d = Path(tempfile.mkdtemp(prefix="svs-rrd-"))
    remove_when_this_process_ends(d)
    return d
