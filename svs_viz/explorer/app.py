"""The explorer server: what every tab draws from (the command line's frames, the example
scenes, the checkpoints, the uploads, the upload queue, the computed frames), and one
``Session`` per tab, made when it connects and dropped when it closes."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path

from svs_model.errors import SVSError
from svs_viz.explorer.cloud import MAX_POINTS
from svs_viz.explorer.models import ModelChoice
from svs_viz.explorer.notes import domain_notes
from svs_viz.explorer.protocol import guard_handlers, limit_uploads
from svs_viz.explorer.server import make_temp_dir
from svs_viz.explorer.state import ResultCache, UploadStore, VisitorState
from svs_viz.explorer.uploads import MAX_UPLOAD_BYTES, UploadQueue
from svs_viz.frames import CameraSpec, Frame, FrameResult, compute_methods

log = logging.getLogger("svs_viz.explorer")
MAX_SESSIONS = 16            # open tabs served at once (each holds its maps and clouds)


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
        self._reserved: set[int] = set()   # tabs counted while their page is being built
        self._examples = self._example_scenes() if examples else []
        self._example_frames: dict[str, Frame] = {}
        for i, res in (seed_results or {}).items():
            self.cache.put((models.initial, f"cli:{i}"), res)
        self.uploads.on_change.append(self._uploads_changed)
        self.uploads.on_remove.append(self.cache.drop_frame)   # an upload's results go with it
        guard_handlers(getattr(server, "_websock_server", None), 0)
        if per_tab:
            server.on_client_connect(self._connect)
            server.on_client_disconnect(self._disconnect)

    # ------------------------------------------------------------ tabs
    def _connect(self, client) -> None:
        from svs_viz.explorer.session import Session

        cid = client.client_id
        with self._lock:   # counted before the page is built: 30 tabs at once get 16 pages
            full = len(self.sessions) + len(self._reserved) >= self.max_sessions
            if not full:
                self._reserved.add(cid)
        if full:
            client.gui.add_markdown(f"**This explorer serves {self.max_sessions} tabs at once**; "
                                    "close one and reload this page.")
            return
        limit_uploads(client, MAX_UPLOAD_BYTES, lambda name, n: self._upload_refused(cid, name, n))
        guard_handlers(getattr(client, "_websock_connection", None), cid)
        try:
            session = Session(self, client, cid, self.depth_cap_m)
        except Exception:  # noqa: BLE001 - one tab's failure must not stop the server
            log.exception("could not build the page of tab %s", cid)
            return
        finally:
            with self._lock:
                self._reserved.discard(cid)
        with self._lock:
            self.sessions[cid] = session

    def _upload_refused(self, client_id: int, name: str, nbytes: int) -> None:
        """An upload passed the size limit on its way in: say so in its tab."""
        log.warning("tab %s: refused upload %r past %d MB", client_id, name[:80], MAX_UPLOAD_BYTES // 10**6)
        session = self.sessions.get(client_id)
        if session is not None and session.uploads is not None:
            session.uploads.refused(name, nbytes)

    def _disconnect(self, client) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()
        self.uploads.visitor_left(client.client_id)
        self._drop_unused_results()

    def _drop_unused_results(self) -> None:
        """Results of frames no open tab shows and that are not the command line's go, so
        closed tabs give their memory back."""
        shown = {s.state.frame_key for s in list(self.sessions.values())}
        self.cache.drop_where(lambda key: key[1] not in shown and not key[1].startswith("cli:"))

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

    def result(self, key: str, model: str, camera=None) -> FrameResult:
        """Every method of frame ``key`` with checkpoint ``model`` (cached, bounded);
        ``camera``: run it with this camera instead of the frame's own (the Camera tab)."""
        if camera is None:
            return self.cache.get((model, key),
                                  lambda: compute_methods(self.models.pipeline(model), self.frame(key)))
        import dataclasses

        def compute() -> FrameResult:
            frame = dataclasses.replace(self.frame(key), camera=camera)
            return compute_methods(self.models.pipeline(model), frame)

        return self.cache.get((model, key, tuple(camera.to_dict().values())), compute)

    def remove_upload(self, key: str) -> None:
        """Remove one upload and its computed results."""
        self.uploads.clear_one(key)

    def clear_uploads(self, owner: int) -> int:
        """Remove ``owner``'s uploads and their computed results; returns how many."""
        return self.uploads.clear(owner)

    def notes(self, key: str, result: FrameResult) -> list[str]:
        kind = key.partition(":")[0]
        if kind == "upload":
            upload = self.uploads.get(key)
            return upload.notes if upload is not None else []
        if kind == "example":
            return []
        h, w = result.frame.image.shape[:2]
        return domain_notes((w, h), result.frame.camera, self.camera_source(key)[0] == "assumed")

    def camera_source(self, key: str) -> tuple[str, str]:
        """(source, detail) of frame ``key``'s camera: calibration, flags, exif or assumed
        (``svs_model.camera.resolve_camera``'s names), and what it was."""
        kind = key.partition(":")[0]
        if kind == "example":
            return "calibration", "the rendered scene's own camera"
        if kind == "upload":
            upload = self.uploads.get(key)
            return upload.camera_source if upload is not None else ("assumed", "removed upload")
        if kind != "cli":
            return "assumed", "no frame"
        r = self.frame(key).camera_resolution
        if r.source == "calibration" and self.defaulted_camera and self.frame(key).resolved_camera is None:
            return "assumed", "no calibration: KITTI's camera scaled to the image"
        return r.source, r.detail
