"""A visitor's uploads, from the button to a new frame of theirs: the right view, the
calibration and the LiDAR scan wait (shown, clearable) for the next image; the image joins
the server's upload queue with its own bytes; the queued job checks, predicts and shows it."""

from __future__ import annotations

import time

from svs_model.errors import SVSError
from svs_viz.explorer.callbacks import guarded
from svs_viz.explorer.notes import domain_notes
from svs_viz.explorer.state import calibration_camera, lidar_ground_truth
from svs_viz.explorer.tab import Tab
from svs_viz.explorer.upload_camera import resolve_upload_camera
from svs_viz.explorer.uploads import check_right_size, decode_upload, parse_camera_fields
from svs_viz.frames import Frame


class UploadFlow:
    """The upload widgets' callbacks and the queued job of one session."""

    def __init__(self, session: Tab):
        self.session = session
        self.ui = session.ui.upload

    def _message(self, text: str, event=None, error: bool = False) -> None:
        self.ui.upload_md.content = f"**error:** {text}" if error else text
        client = getattr(event, "client", None)
        if client is not None:
            client.add_notification("upload failed" if error else "upload", text,
                                    color="red" if error else None, auto_close_seconds=8.0)

    def refused(self, name: str, nbytes: int) -> None:
        """The server refused an upload on its way in (past the size limit)."""
        from svs_viz.explorer.uploads import MAX_UPLOAD_BYTES

        self._message(f"{name}: {nbytes / 1e6:.0f} MB received and more to come; an upload is at most "
                      f"{MAX_UPLOAD_BYTES / 1e6:.0f} MB: refused, nothing kept", error=True)

    def show_pending(self) -> None:
        st = self.session.state
        parts = []
        if st.pending_right is not None:
            h, w = st.pending_right[1].shape[:2]
            parts.append(f"right view `{st.pending_right[0]}` ({w}x{h})")
        if st.calibration is not None:
            parts.append(f"calibration `{st.calibration[0]}`")
        if st.pending_lidar is not None:
            parts.append(f"LiDAR scan `{st.pending_lidar[0]}`")
        self.ui.pending_md.content = ("waiting for your next image: " + ", ".join(parts)) if parts \
            else "nothing waiting for your next image"

    def upload_camera(self, width: int, height: int, content: bytes | None = None):
        """The ResolvedCamera of this visitor's next upload: their calibration, else their
        fx / baseline fields, else the command line's camera, else the photo's EXIF focal
        length, else the assumed camera."""
        s = self.session
        st = s.state
        typed = parse_camera_fields(self.ui.fx_text.value, self.ui.baseline_text.value)
        return resolve_upload_camera(width, height, st.calibration, typed, s.app.camera_spec,
                                     content, s.app.temp_dir)

    def add_upload(self, name: str, content: bytes) -> str:
        """Check, predict and show an uploaded image (in the upload queue's thread); returns
        its frame key. SVSError (nothing added, nothing cleared) when it is not usable."""
        s, app = self.session, self.session.app
        image = decode_upload(name, content, app.temp_dir)
        h, w = image.shape[:2]
        resolved = self.upload_camera(w, h, content)
        camera = resolved.camera
        right = None
        if s.state.pending_right is not None:
            right_name, right = s.state.pending_right
            check_right_size(right_name, right, name, image)
        gt = valid = None
        if s.state.pending_lidar is not None:
            if s.state.calibration is None:
                raise SVSError("a LiDAR scan needs its KITTI calibration (calib.txt or "
                               "calib_cam_to_cam.txt with calib_velo_to_cam.txt): upload it first")
            gt, valid = lidar_ground_truth(s.state.pending_lidar, s.state.calibration, camera,
                                           app.temp_dir)
        stem = name.rsplit("/", 1)[-1].rsplit(".", 1)[0] or "upload"
        taken = {app.frame_name(k) for k in s.frame_keys}
        label = stem if stem not in taken else next(
            f"{stem} ({i})" for i in range(2, 10_000) if f"{stem} ({i})" not in taken)
        frame = Frame(label, image, camera, right, gt, valid)
        notes = domain_notes((w, h), camera, resolved.source == "assumed")
        upload = app.uploads.add(s.state.client_id, frame, notes, app.live_clients(),
                                 camera_source=(resolved.source, resolved.detail))
        try:
            app.result(upload.key, s.state.model)
        except Exception:
            app.remove_upload(upload.key)
            raise
        s.state.clear_pending()   # the right view, calibration and scan went with this image
        self.show_pending()
        s.show_frame(upload.key)
        return upload.key

    def queue_upload(self, name: str, content: bytes, event=None) -> None:
        """Put the image on the server's upload queue (its own name and bytes, read from its
        own event); the job reports back to this tab."""
        s = self.session

        def job() -> None:
            t0 = time.perf_counter()
            try:
                self.add_upload(name, content)
            except SVSError as e:
                self._message(str(e), event, error=True)
                return
            w, h = s.image_wh
            self._message(f"`{name}` ({w}x{h}) is frame {s.index + 1}, ready in "
                          f"{time.perf_counter() - t0:.1f} s", event)

        try:
            ahead = s.app.queue.submit(job)
        except SVSError as e:
            self._message(str(e), event, error=True)
            return
        self.ui.upload_md.content = f"`{name}` queued" + (f" ({ahead} ahead of it)" if ahead else "")

    @guarded
    def on_upload_image(self, event) -> None:
        f = event.target.value   # this tab's own button: its own file
        self.queue_upload(f.name, f.content, event)

    @guarded
    def on_upload_right(self, event) -> None:
        f = event.target.value
        s = self.session
        try:
            s.state.pending_right = (f.name, decode_upload(f.name, f.content, s.app.temp_dir,
                                                           "right view"))
        except SVSError as e:
            self._message(str(e), event, error=True)
            return
        self.show_pending()
        self._message(f"right view `{f.name}` will go with your next image", event)

    @guarded
    def on_upload_calib(self, event) -> None:
        f = event.target.value
        s = self.session
        try:
            calibration_camera(f.name, f.content, s.app.temp_dir)   # a bad file: now
        except SVSError as e:
            self._message(str(e), event, error=True)
            return
        s.state.calibration = (f.name, bytes(f.content))
        self.show_pending()
        self._message(f"calibration `{f.name}` will go with your next image", event)

    @guarded
    def on_upload_gt(self, event) -> None:
        from svs_viz.explorer.state import check_lidar_bytes

        f = event.target.value
        s = self.session
        try:
            check_lidar_bytes(f.name, f.content)
        except SVSError as e:
            self._message(str(e), event, error=True)
            return
        s.state.pending_lidar = (f.name, bytes(f.content))
        self.show_pending()
        self._message(f"LiDAR scan `{f.name}` will go with your next image (with its calibration)",
                      event)

    @guarded
    def on_clear_pending(self, _event) -> None:
        self.session.state.clear_pending()
        self.show_pending()

    @guarded
    def on_clear_uploads(self, _event) -> None:
        s = self.session
        n = s.app.clear_uploads(s.state.client_id)
        if s.state.frame_key not in s.frame_keys:
            s.show_frame(s.frame_keys[0])
        else:
            s.refresh_frame_list()
        self.ui.upload_md.content = f"removed {n} upload(s) of yours"

    @guarded
    def on_show_shared(self, _event) -> None:
        s = self.session
        s.state.show_shared = bool(self.ui.show_shared.value)
        s.refresh_frame_list()
