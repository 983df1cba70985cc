"""Uploaded files made safe, and the queue that runs them one at a time.

An upload is checked the way the command line checks a file: it is written to the
visitor's private temp folder and read with ``svs_model.io_utils.read_image_rgb``, which
reads the size from the header before any pixel is decoded (a 20000x20000 PNG "bomb" is
refused in milliseconds). The explorer's own, lower limits (bytes, pixels) come first."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from svs_model.camera import check_camera
from svs_model.errors import SVSError

MAX_UPLOAD_BYTES = 40_000_000
MAX_UPLOAD_PIXELS = 16_000_000
MIN_SIDE_PX = 32
MAX_CALIB_BYTES = 1_000_000
MAX_QUEUED = 16          # uploads waiting, server-wide; more are refused, not buffered

def validate_camera(fx: float, baseline: float) -> None:
    """SVSError with the reason when fx (px) or the baseline (m) cannot give a usable depth
    (``svs_model.camera.check_camera``, the CLI's check: fx = baseline = 1e-300 would give
    depth 0 everywhere)."""
    check_camera(fx, baseline, names={"baseline_m": "baseline"})


def parse_camera_fields(fx_text: str, baseline_text: str) -> tuple[float, float] | None:
    """(fx px, baseline m) typed in the page, None when both are empty; SVSError otherwise."""
    fx_text, baseline_text = fx_text.strip(), baseline_text.strip()
    if not fx_text and not baseline_text:
        return None
    if not fx_text or not baseline_text:
        raise SVSError("give both fx (px) and baseline (m), or neither")
    try:
        fx, baseline = float(fx_text), float(baseline_text)
    except ValueError:
        raise SVSError(f"fx / baseline must be numbers, got {fx_text!r} / {baseline_text!r}") from None
    validate_camera(fx, baseline)
    return fx, baseline


def _check_bytes(name: str, content: bytes, what: str) -> None:
    if len(content) == 0:
        raise SVSError(f"{name}: the {what} is empty")
    if len(content) > MAX_UPLOAD_BYTES:
        raise SVSError(f"{name}: {len(content) / 1e6:.0f} MB is too large for an upload "
                       f"(at most {MAX_UPLOAD_BYTES / 1e6:.0f} MB)")


def decode_upload(name: str, content: bytes, scratch: Path, what: str = "image") -> np.ndarray:
    """An uploaded image's bytes -> (H, W, 3) uint8 RGB, or SVSError saying what is wrong.

    The size comes from the header (``io_utils.image_header_size``) before any decoding;
    then the command line's reader decodes it (``io_utils.read_image_rgb``: truncated
    JPEGs, float images and files above its own limit refused). ``scratch``: a private
    folder; the temporary copy is removed before returning."""
    from svs_model.io_utils import image_header_size, read_image_rgb

    _check_bytes(name, content, what)
    suffix = Path(name).suffix.lower()
    path = Path(scratch) / f"upload-{threading.get_ident()}-{id(content)}{suffix if len(suffix) < 8 else ''}"
    path.write_bytes(content)
    try:
        size = image_header_size(path)
        if size is not None:
            w, h = size
            if w * h > MAX_UPLOAD_PIXELS:
                raise SVSError(f"{name}: {w}x{h} ({w * h / 1e6:.0f} MP) is too large (at most "
                               f"{MAX_UPLOAD_PIXELS / 1e6:.0f} megapixels); nothing was decoded")
        try:
            image = read_image_rgb(path)
        except SVSError as e:
            text = str(e).replace(str(path), name)
            if "cannot decode" in text:
                text = (f"{name}: not a readable {what} (corrupt, or not PNG / JPEG / BMP / "
                        "TIFF / WebP)")
            raise SVSError(text) from None
    finally:
        path.unlink(missing_ok=True)
    h, w = image.shape[:2]
    if h * w > MAX_UPLOAD_PIXELS:   # a format PIL cannot read the header of
        raise SVSError(f"{name}: {w}x{h} is too large (at most {MAX_UPLOAD_PIXELS / 1e6:.0f} "
                       "megapixels)")
    if min(h, w) < MIN_SIDE_PX:
        raise SVSError(f"{name}: {w}x{h} is too small (at least {MIN_SIDE_PX} px on each side)")
    return image


def check_right_size(right_name: str, right: np.ndarray, left_name: str, left: np.ndarray) -> None:
    """The command line's rule (``svs_model.data.checks.check_size``): a right view must be
    the left image's size; it is never resized."""
    from svs_model.data.checks import check_size

    h, w = left.shape[:2]
    try:
        check_size(Path(right_name), right, w, h)
    except SVSError as e:
        raise SVSError(f"{e} ({left_name}); upload a right view of the same size, or clear it") from None


class UploadQueue:
    """One worker thread runs the upload jobs in the order they came, one at a time (the
    model is not run for two uploads at once, whatever the number of tabs).

    Each job is a closure over its own file (name and bytes read from its own event),
    never a shared widget value."""

    def __init__(self, max_queued: int = MAX_QUEUED):
        self._queue: queue.Queue = queue.Queue()
        self._max = int(max_queued)
        self._lock = threading.Lock()
        self._waiting = 0
        self.done = 0
        self._thread = threading.Thread(target=self._run, name="svs-upload-queue", daemon=True)
        self._thread.start()

    @property
    def waiting(self) -> int:
        """Jobs queued or running."""
        return self._waiting

    def submit(self, job: Callable[[], None]) -> int:
        """Queue ``job``; returns how many jobs are ahead of it. SVSError when full."""
        with self._lock:
            if self._waiting >= self._max:
                raise SVSError(f"the server is busy with {self._waiting} uploads; try again "
                               "in a minute")
            ahead = self._waiting
            self._waiting += 1
        self._queue.put(job)
        return ahead

    def join(self, timeout_s: float = 60.0) -> bool:
        """Wait until every queued job has run (tests, shutdown); False on timeout."""
        import time

        t0 = time.monotonic()
        while self._waiting and time.monotonic() - t0 < timeout_s:
            time.sleep(0.02)
        return self._waiting == 0

    def _run(self) -> None:
        import logging

        while True:
            job = self._queue.get()
            try:
                job()
            except Exception:  # noqa: BLE001 - one bad job must not stop the queue
                logging.getLogger("svs_viz.explorer").exception("upload job failed")
            finally:
                with self._lock:
                    self._waiting -= 1
                    self.done += 1
