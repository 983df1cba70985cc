"""What belongs to one visitor (a browser tab), and the server-wide stores every visitor
draws from with bounded memory: the uploads and the computed frames.

A visitor's uploads, current frame, pending right view, calibration and camera fields are
theirs alone; with ``shared_uploads`` a tab may also choose to list other tabs' uploads."""

from __future__ import annotations

import itertools
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from svs_model.camera import KITTI_SIZE_WH, Camera
from svs_model.errors import SVSError
from svs_viz.frames import Frame, FrameResult

MAX_UPLOADS_PER_VISITOR = 8
MAX_UPLOAD_STORE_BYTES = 600_000_000   # decoded upload images kept, all visitors together
RESULT_CACHE_SIZE = 8                  # computed frames kept (each holds its P volume)


@dataclass
class Upload:
    """One uploaded frame. key: unique on the server; owner: the client id that made it."""

    key: str
    owner: int
    frame: Frame
    notes: list[str]

    @property
    def nbytes(self) -> int:
        f = self.frame
        return int(f.image.nbytes + (0 if f.right is None else f.right.nbytes))


@dataclass
class VisitorState:
    """One tab's own state (the widgets' values live in the tab's own widgets)."""

    client_id: int
    model: str
    frame_key: str = ""
    pending_right: tuple[str, np.ndarray] | None = None    # (file name, (H, W, 3) uint8)
    calibration: tuple[str, bytes] | None = None           # (file name, its content)
    show_shared: bool = False
    messages: list[str] = field(default_factory=list)

    def clear_pending(self) -> None:
        """Forget the right view and calibration waiting for the next upload."""
        self.pending_right = None
        self.calibration = None


class UploadStore:
    """Every upload on the server, bounded per visitor (count) and overall (bytes).

    Without ``shared`` a visitor sees only their own uploads and they are dropped when the
    tab closes; with it, a tab may list everyone's and uploads outlive their tab until the
    byte budget needs their room (oldest first)."""

    def __init__(self, shared: bool = False, max_per_visitor: int = MAX_UPLOADS_PER_VISITOR,
                 max_bytes: int = MAX_UPLOAD_STORE_BYTES):
        self.shared = bool(shared)
        self.max_per_visitor = int(max_per_visitor)
        self.max_bytes = int(max_bytes)
        self._uploads: OrderedDict[str, Upload] = OrderedDict()
        self._ids = itertools.count(1)
        self._lock = threading.RLock()
        self.on_change: list[Callable[[], None]] = []

    @property
    def nbytes(self) -> int:
        return sum(u.nbytes for u in self._uploads.values())

    def __len__(self) -> int:
        return len(self._uploads)

    def add(self, owner: int, frame: Frame, notes: list[str], live_owners: set[int]) -> Upload:
        """Store ``frame`` for ``owner``; SVSError when the visitor has too many or the
        server has no room (uploads of closed tabs are dropped first)."""
        with self._lock:
            if len(self.of(owner)) >= self.max_per_visitor:
                raise SVSError(f"at most {self.max_per_visitor} uploads per tab; clear yours "
                               "(Upload > clear my uploads) to add more")
            upload = Upload(f"upload:{next(self._ids)}", owner, frame, notes)
            for key in [k for k, u in self._uploads.items() if u.owner not in live_owners]:
                if self.nbytes + upload.nbytes <= self.max_bytes:
                    break
                del self._uploads[key]
            if self.nbytes + upload.nbytes > self.max_bytes:
                raise SVSError(f"the server holds {self.nbytes / 1e6:.0f} MB of uploads, its "
                               "limit; clear some uploads or try a smaller image")
            self._uploads[upload.key] = upload
        for cb in list(self.on_change):
            cb()
        return upload

    def of(self, owner: int) -> list[Upload]:
        with self._lock:
            return [u for u in self._uploads.values() if u.owner == owner]

    def visible_to(self, owner: int, include_others: bool) -> list[Upload]:
        """The owner's uploads, then (shared mode, when asked) everyone else's."""
        with self._lock:
            mine = self.of(owner)
            if not (self.shared and include_others):
                return mine
            return mine + [u for u in self._uploads.values() if u.owner != owner]

    def get(self, key: str) -> Upload | None:
        return self._uploads.get(key)

    def clear(self, owner: int) -> int:
        """Remove the owner's uploads; returns how many."""
        with self._lock:
            keys = [k for k, u in self._uploads.items() if u.owner == owner]
            for k in keys:
                del self._uploads[k]
        if keys:
            for cb in list(self.on_change):
                cb()
        return len(keys)

    def clear_one(self, key: str) -> None:
        with self._lock:
            self._uploads.pop(key, None)

    def visitor_left(self, owner: int) -> None:
        """A tab closed: its uploads go, unless uploads are shared."""
        if not self.shared:
            self.clear(owner)


class ResultCache:
    """(model name, frame key) -> FrameResult, the last ``size`` kept; frames are computed
    one at a time (the model runs on the server's cores either way)."""

    def __init__(self, size: int = RESULT_CACHE_SIZE):
        self.size = max(1, int(size))
        self._items: OrderedDict[tuple[str, str], FrameResult] = OrderedDict()
        self._lock = threading.Lock()
        self._compute_lock = threading.Lock()
        self.computed = 0

    def __len__(self) -> int:
        return len(self._items)

    def put(self, key: tuple[str, str], result: FrameResult) -> None:
        with self._lock:
            self._items[key] = result
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def get(self, key: tuple[str, str], compute: Callable[[], FrameResult]) -> FrameResult:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        with self._compute_lock:
            with self._lock:
                if key in self._items:
                    return self._items[key]
            result = compute()
            self.computed += 1
        self.put(key, result)
        return result

    def drop_frame(self, frame_key: str) -> None:
        with self._lock:
            for k in [k for k in self._items if k[1] == frame_key]:
                del self._items[k]


def calibration_camera(name: str, content: bytes, scratch: Path, width: int = KITTI_SIZE_WH[0],
                       height: int = KITTI_SIZE_WH[1]) -> Camera:
    """The camera in an uploaded calibration file (KITTI calib, Middlebury calib.txt,
    camera.json) for a ``width`` x ``height`` image; SVSError naming the upload when it is
    unusable. The copy in ``scratch`` is removed before returning."""
    from svs_viz.explorer.uploads import MAX_CALIB_BYTES, validate_camera
    from svs_viz.frames import CameraSpec, resolve_camera

    if len(content) > MAX_CALIB_BYTES:
        raise SVSError(f"{name}: too large for a calibration file")
    suffix = Path(name).suffix.lower()
    path = Path(scratch) / f"calib-{threading.get_ident()}{suffix if suffix in ('.json', '.txt') else '.txt'}"
    path.write_bytes(content)
    try:
        camera = resolve_camera(CameraSpec(calib=path), width, height)
    except SVSError as e:
        raise SVSError(str(e).replace(str(path), name)) from None
    finally:
        path.unlink(missing_ok=True)
    validate_camera(camera.fx, camera.baseline_m)
    return camera
