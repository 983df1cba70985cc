"""The explorer server: what every tab draws from (the command line's frames, the example
scenes, the checkpoints, the uploads, the upload queue, the computed frames), and one
``Session`` per tab, made when it connects and dropped when it closes."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path

from svs_model.camera import KITTI_FX, KITTI_SIZE_WH
from svs_model.errors import SVSError
from svs_viz.explorer.cloud import MAX_POINTS
from svs_viz.explorer.models import ModelChoice
from svs_viz.explorer.server import make_temp_dir
from svs_viz.explorer.state import ResultCache, UploadStore, VisitorState
from svs_viz.explorer.uploads import UploadQueue
from svs_viz.frames import CameraSpec, Frame, FrameResult, compute_methods

log = logging.getLogger("svs_viz.explorer")
TRAIN_SIZE_WH = KITTI_SIZE_WH  # KITTI: what the shipped models were trained on
TRAIN_FX_PX = KITTI_FX
MAX_SESSIONS = 16            # open tabs served at once (each holds its maps and clouds)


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


class ExplorerApp:
    """The server side of the explorer.

    Args:
        server: a ``viser.ViserServer``.
        get_frame: frame index -> Frame of the command line's frames (0 .. len(names) - 1).
        names: their display names.
        models: the checkpoints offered (``ModelChoice``).
        seed_results: index -> FrameResult already computed with ``models.initial``.
        camera_spec: the command line's camera (frames and uploads without their own).
        shared_uploads: tabs may list each other's uploads (off: each tab sees its own).
        examples: offer the demo's SVS-Synth scenes one click away.
        per_tab: one Session per connecting tab (False: none; call ``server_session``).
    """

    def __init__(self, server, get_frame: Callable[[int], Frame], names: list[str],
                 models: ModelChoice, out_dir: Path = Path("svs_view_out"),
                 depth_cap_m: float = 80.0, max_points: int = MAX_POINTS,
                 seed_results: dict[int, FrameResult] | None = None,
                 camera_spec: CameraSpec | None = None, shared_uploads: bool = False,
                 examples: bool = True, can_upload: bool = True, per_tab: bool = True,
                 max_sessions: int = MAX_SESSIONS, defaulted_camera: bool | None = None):
        self.server = server
        self.get_frame = get_frame
        self.names = list(names)
        self.models = models
        self.out_dir = Path(out_dir)
        self.depth_cap_m = float(depth_cap_m)
        self.max_points = int(max_points)
        self.camera_spec = camera_spec or CameraSpec()
        self.defaulted_camera = (not self.camera_spec.explicit and self.camera_spec.calib is None
                                 if defaulted_camera is None else defaulted_camera)
        self.can_upload = bool(can_upload)
        self.uploads = UploadStore(shared=shared_uploads)
        self.queue = UploadQueue()
        self.cache = ResultCache()
        self.temp_dir = make_temp_dir()
        self.max_sessions = int(max_sessions)
        self.sessions: dict[int, object] = {}
        self._lock = threading.Lock()
        self._examples = self._example_scenes() if examples else []
        self._example_frames: dict[str, Frame] = {}
        for i, res in (seed_results or {}).items():
            self.cache.put((models.initial, f"cli:{i}"), res)
        self.uploads.on_change.append(self._uploads_changed)
        if per_tab:
            server.on_client_connect(self._connect)
            server.on_client_disconnect(self._disconnect)

    # ------------------------------------------------------------ tabs
    def _connect(self, client) -> None:
        from svs_viz.explorer.session import Session

        with self._lock:
            full = len(self.sessions) >= self.max_sessions
        if full:
            client.gui.add_markdown(f"**This explorer serves {self.max_sessions} tabs at once**; "
                                    "close one and reload this page.")
            return
        try:
            session = Session(self, client, client.client_id, self.depth_cap_m)
        except Exception:  # noqa: BLE001 - one tab's failure must not stop the server
            log.exception("could not build the page of tab %s", client.client_id)
            return
        with self._lock:
            self.sessions[client.client_id] = session

    def _disconnect(self, client) -> None:
        with self._lock:
            self.sessions.pop(client.client_id, None)
        self.uploads.visitor_left(client.client_id)

    def server_session(self):
        """A Session on the server-wide widgets (every tab sees it): scripts and tests."""
        from svs_viz.explorer.session import Session

        session = Session(self, self.server, 0, self.depth_cap_m)
        self.sessions[0] = session
        return session

    def live_clients(self) -> set[int]:
        return set(self.sessions)

    def _uploads_changed(self) -> None:
        for s in list(self.sessions.values()):
            if s.state.show_shared:
                s.refresh_frame_list()

    # ------------------------------------------------------------ frames
    @staticmethod
    def _example_scenes() -> list[tuple[int, str]]:
        from svs_viz.demo import DEMO_SCENES

        return list(DEMO_SCENES)

    def example_labels(self) -> list[str]:
        return [f"{mode} {seed}" for seed, mode in self._examples]

    def example_key(self, label: str) -> str:
        return f"example:{self.example_labels().index(label)}"

    def frame_keys(self, state: VisitorState) -> list[str]:
        """The frames a visitor can see: the command line's, the examples, their uploads
        (and, when shared and asked for, other tabs')."""
        keys = [f"cli:{i}" for i in range(len(self.names))]
        keys += [f"example:{j}" for j in range(len(self._examples))]
        keys += [u.key for u in self.uploads.visible_to(state.client_id, state.show_shared)]
        return keys

    def frame_name(self, key: str) -> str:
        kind, _, rest = key.partition(":")
        if kind == "cli":
            return self.names[int(rest)]
        if kind == "example":
            seed, mode = self._examples[int(rest)]
            return f"example synth_{mode}_{seed:03d}"
        upload = self.uploads.get(key)
        return upload.frame.name if upload is not None else "(removed upload)"

    def frame(self, key: str) -> Frame:
        kind, _, rest = key.partition(":")
        if kind == "cli":
            return self.get_frame(int(rest))
        if kind == "example":
            if key not in self._example_frames:
                from svs_viz.demo import demo_frames

                self._example_frames[key] = demo_frames([self._examples[int(rest)]])[0]
            return self._example_frames[key]
        upload = self.uploads.get(key)
        if upload is None:
            raise SVSError("that upload was removed (cleared, or its tab closed)")
        return upload.frame

    def result(self, key: str, model: str) -> FrameResult:
        """Every method of frame ``key`` with checkpoint ``model`` (cached, bounded)."""
        return self.cache.get((model, key),
                              lambda: compute_methods(self.models.pipeline(model), self.frame(key)))

    def notes(self, key: str, result: FrameResult) -> list[str]:
        kind = key.partition(":")[0]
        if kind == "upload":
            upload = self.uploads.get(key)
            return upload.notes if upload is not None else []
        if kind == "example":
            return []
        return domain_notes(result.frame, self.defaulted_camera and result.frame.gt_disparity_px is None)

    def camera_source(self, key: str) -> str:
        kind = key.partition(":")[0]
        if kind == "example":
            return "the rendered scene's camera"
        if kind == "upload":
            return "your upload's camera"
        if self.camera_spec.calib is not None:
            return f"from {self.camera_spec.calib.name}"
        if self.camera_spec.explicit:
            return "from --fx / --baseline"
        return "KITTI's camera scaled to the image" if self.defaulted_camera else "from the frame's calibration"
