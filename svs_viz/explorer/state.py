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
    camera_source: tuple[str, str] = ("assumed", "")   # (source, detail): upload_camera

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
    pending_lidar: tuple[str, bytes] | None = None         # (file name, a Velodyne .bin)
    show_shared: bool = False
    messages: list[str] = field(default_factory=list)

    def clear_pending(self) -> None:
        """Forget the right view, calibration and LiDAR scan waiting for the next upload."""
        self.pending_right = None
        self.calibration = None
        self.pending_lidar = None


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
        self.on_remove: list[Callable[[str], None]] = []   # key of each upload removed

    def _removed(self, key: str) -> None:
        for cb in list(self.on_remove):
            cb(key)

    @property
    def nbytes(self) -> int:
        return sum(u.nbytes for u in self._uploads.values())

    def __len__(self) -> int:
        return len(self._uploads)

    def add(self, owner: int, frame: Frame, notes: list[str], live_owners: set[int],
            camera_source: tuple[str, str] = ("assumed", "")) -> Upload:
        """Store ``frame`` for ``owner``; SVSError when the visitor has too many or the
        server has no room (uploads of closed tabs are dropped first)."""
        with self._lock:
            if len(self.of(owner)) >= self.max_per_visitor:
                raise SVSError(f"at most {self.max_per_visitor} uploads per tab; clear yours "
                               "(Upload > clear my uploads) to add more")
            upload = Upload(f"upload:{next(self._ids)}", owner, frame, notes, camera_source)
            for key in [k for k, u in self._uploads.items() if u.owner not in live_owners]:
                if self.nbytes + upload.nbytes <= self.max_bytes:
                    break
                del self._uploads[key]
                self._removed(key)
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
                self._removed(k)
        if keys:
            for cb in list(self.on_change):
                cb()
        return len(keys)

    def clear_one(self, key: str) -> None:
        with self._lock:
            if self._uploads.pop(key, None) is not None:
                self._removed(key)

    def visitor_left(self, owner: int) -> None:
        """A tab closed: its uploads go, unless uploads are shared."""
        if not self.shared:
            self.clear(owner)


class ResultCache:
    """(model name, frame key[, camera]) -> FrameResult, the last ``size`` kept; frames are
    computed one at a time (the model runs on the server's cores either way). A frame's
    results go when its upload is removed (``drop_frame``)."""

    def __init__(self, size: int = RESULT_CACHE_SIZE):
        self.size = max(1, int(size))
        self._items: OrderedDict[tuple[str, str], FrameResult] = OrderedDict()
        self._lock = threading.Lock()
        self._compute_lock = threading.Lock()
        self.computed = 0

    def __len__(self) -> int:
        return len(self._items)

    def put(self, key: tuple, result: FrameResult) -> None:
        with self._lock:
            self._items[key] = result
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def get(self, key: tuple, compute: Callable[[], FrameResult]) -> FrameResult:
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
        """Forget every result of frame ``frame_key`` (any checkpoint, any camera)."""
        self.drop_where(lambda key: key[1] == frame_key)

    def drop_where(self, rule: Callable[[tuple], bool]) -> None:
        with self._lock:
            for k in [k for k in self._items if rule(k)]:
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


MAX_LIDAR_BYTES = 8_000_000   # a KITTI scan is ~2 MB (120k points x 16 bytes)


def check_lidar_bytes(name: str, content: bytes) -> None:
    """SVSError unless ``content`` can be a KITTI Velodyne scan (float32 x, y, z, r rows)."""
    if not Path(name).suffix.lower() == ".bin":
        raise SVSError(f"{name}: LiDAR ground truth is a KITTI Velodyne .bin")
    if len(content) == 0 or len(content) % 16:
        raise SVSError(f"{name}: {len(content)} bytes is not a Velodyne scan (16 bytes per point)")
    if len(content) > MAX_LIDAR_BYTES:
        raise SVSError(f"{name}: {len(content) / 1e6:.0f} MB is too large for a Velodyne scan "
                       f"(at most {MAX_LIDAR_BYTES / 1e6:.0f} MB)")


def lidar_ground_truth(lidar: tuple[str, bytes], calibration: tuple[str, bytes], camera: Camera,
                       scratch: Path) -> tuple[np.ndarray, np.ndarray]:
    """(disparity px (H, W) float32, valid (H, W) bool) of an uploaded Velodyne scan projected
    with its uploaded KITTI calibration (``svs_viz.frames.lidar_gt``); SVSError naming the
    files when they do not fit."""
    from svs_viz.frames import lidar_gt

    name, content = lidar
    check_lidar_bytes(name, content)
    cname, ccontent = calibration
    tag = threading.get_ident()
    scan = Path(scratch) / f"lidar-{tag}.bin"
    calib = Path(scratch) / f"lidar-calib-{tag}.txt"
    scan.write_bytes(content)
    calib.write_bytes(ccontent)
    try:
        return lidar_gt(scan, calib, camera, camera.width, camera.height)
    except SVSError as e:
        raise SVSError(str(e).replace(str(scan), name).replace(str(calib), cname)) from None
    finally:
        scan.unlink(missing_ok=True)
        calib.unlink(missing_ok=True)
