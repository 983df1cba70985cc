"""A visitor's uploads, from the button to a new frame of theirs: the right view and the
calibration wait (shown, clearable) for the next image; the image joins the server's
upload queue with its own bytes; the queued job checks, predicts and shows it."""

from __future__ import annotations

import time

from svs_model.canonical import assumed_camera
from svs_model.errors import SVSError
from svs_viz.explorer.callbacks import guarded
from svs_viz.explorer.state import calibration_camera
from svs_viz.explorer.uploads import (
    check_right_size,
    decode_upload,
    parse_camera_fields,
    validate_camera,
)
from svs_viz.frames import Frame, resolve_camera


class UploadFlow:
    """Mixed into ``Session``: the upload widgets' callbacks and the queued job."""

    def _upload_message(self, text: str, event=None, error: bool = False) -> None:
        self.upload_md.content = f"**error:** {text}" if error else text
        client = getattr(event, "client", None)
        if client is not None:
            client.add_notification("upload failed" if error else "upload", text,
                                    color="red" if error else None, auto_close_seconds=8.0)

    def _show_pending(self) -> None:
        st = self.state
        parts = []
        if st.pending_right is not None:
            h, w = st.pending_right[1].shape[:2]
            parts.append(f"right view `{st.pending_right[0]}` ({w}x{h})")
        if st.calibration is not None:
            parts.append(f"calibration `{st.calibration[0]}`")
        self.pending_md.content = ("waiting for your next image: " + ", ".join(parts)) if parts \
            else "nothing waiting for your next image"

    def upload_camera(self, width: int, height: int):
        """(camera, defaulted) of this visitor's next upload: their calibration, else their
        fx / baseline fields, else the command line's camera (KITTI's scaled when none)."""
        st = self.state
        if st.calibration is not None:
            return calibration_camera(*st.calibration, self.app.temp_dir, width, height), False
        typed = parse_camera_fields(self.fx_text.value, self.baseline_text.value)
        if typed is not None:
            from svs_viz.frames import CameraSpec

            return resolve_camera(CameraSpec(fx=typed[0], baseline_m=typed[1]), width, height), False
        spec = self.app.camera_spec
        if spec.explicit or spec.calib is not None:
            camera = resolve_camera(spec, width, height)
            validate_camera(camera.fx, camera.baseline_m)
            return camera, False
        return assumed_camera(width, height), True

    def add_upload(self, name: str, content: bytes) -> str:
        """Check, predict and show an uploaded image (in the upload queue's thread); returns
        its frame key. SVSError (nothing added, nothing cleared) when it is not usable."""
        from svs_viz.explorer.app import domain_notes

        image = decode_upload(name, content, self.app.temp_dir)
        h, w = image.shape[:2]
        camera, defaulted = self.upload_camera(w, h)
        right = None
        if self.state.pending_right is not None:
            right_name, right = self.state.pending_right
            check_right_size(right_name, right, name, image)
        stem = name.rsplit("/", 1)[-1].rsplit(".", 1)[0] or "upload"
        taken = {self.app.frame_name(k) for k in self.frame_keys}
        label = stem if stem not in taken else next(
            f"{stem} ({i})" for i in range(2, 10_000) if f"{stem} ({i})" not in taken)
        frame = Frame(label, image, camera, right)
        upload = self.app.uploads.add(self.state.client_id, frame, domain_notes(frame, defaulted),
                                      self.app.live_clients())
        try:
            self.app.result(upload.key, self.state.model)
        except Exception:
            self.app.uploads.clear_one(upload.key)
            raise
        self.state.clear_pending()   # the right view and calibration went with this image
        self._show_pending()
        self.show_frame(upload.key)
        self.set_view("home")
        return upload.key

    def queue_upload(self, name: str, content: bytes, event=None) -> None:
        """Put the image on the server's upload queue (its own name and bytes, read from its
        own event); the job reports back to this tab."""

        def job() -> None:
            t0 = time.perf_counter()
            try:
                self.add_upload(name, content)
            except SVSError as e:
                self._upload_message(str(e), event, error=True)
                return
            w, h = self.image_wh
            self._upload_message(f"`{name}` ({w}x{h}) is frame {self.index + 1}, ready in "
                                 f"{time.perf_counter() - t0:.1f} s", event)

        try:
            ahead = self.app.queue.submit(job)
        except SVSError as e:
            self._upload_message(str(e), event, error=True)
            return
        self.upload_md.content = f"`{name}` queued" + (f" ({ahead} ahead of it)" if ahead else "")

    @guarded
    def on_upload_image(self, event) -> None:
        f = event.target.value   # this tab's own button: its own file
        self.queue_upload(f.name, f.content, event)

    @guarded
    def on_upload_right(self, event) -> None:
        f = event.target.value
        try:
            self.state.pending_right = (f.name, decode_upload(f.name, f.content, self.app.temp_dir,
                                                              "right view"))
        except SVSError as e:
            self._upload_message(str(e), event, error=True)
            return
        self._show_pending()
        self._upload_message(f"right view `{f.name}` will go with your next image", event)

    @guarded
    def on_upload_calib(self, event) -> None:
        f = event.target.value
        try:
            calibration_camera(f.name, f.content, self.app.temp_dir)   # a bad file: now
        except SVSError as e:
            self._upload_message(str(e), event, error=True)
            return
        self.state.calibration = (f.name, bytes(f.content))
        self._show_pending()
        self._upload_message(f"calibration `{f.name}` will go with your next image", event)

    @guarded
    def on_clear_pending(self, _event) -> None:
        self.state.clear_pending()
        self._show_pending()

    @guarded
    def on_clear_uploads(self, _event) -> None:
        n = self.app.uploads.clear(self.state.client_id)
        if self.state.frame_key not in self.frame_keys:
            self.show_frame(self.frame_keys[0])
        else:
            self.refresh_frame_list()
        self.upload_md.content = f"removed {n} upload(s) of yours"

    @guarded
    def on_show_shared(self, _event) -> None:
        self.state.show_shared = bool(self.show_shared.value)
        self.refresh_frame_list()
