"""Inputs of the explorer: which frames to show, their camera, and every method's disparity.

A frame source is an image file, a folder of images, or a KITTI raw drive folder
(``drive/image_02/data`` with ``image_03/data`` beside it). Right views and ground truth
pair with the left images by file stem. Units: pixels for disparity, metres for depth.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from svs_model.camera import Camera, ResolvedCamera, exif_focal_35mm
from svs_model.camera import resolve_camera as resolve_any_camera
from svs_model.errors import SVSError
from svs_model.geometry import depth_to_disparity, disparity_to_depth, resize_disparity
from svs_model.io_utils import (
    IMAGE_SUFFIXES,
    list_images,
    load_npy,
    read_image_rgb,
    read_kitti_disparity,
    read_pfm,
)
from svs_model.prediction import Prediction

GT_SUFFIXES = (".png", ".pfm", ".npy", ".bin")

# Method names as the viewers show them, in dropdown order.
SVS = "SVS"
PRIMITIVE = "primitive disparity"
STEREO = "stereo (real right view)"
SGBM = "OpenCV SGBM"
GROUND_TRUTH = "ground truth"
METHODS = (SVS, PRIMITIVE, STEREO, SGBM, GROUND_TRUTH)
HOLEY_METHODS = (SGBM, GROUND_TRUTH)   # pixels without an estimate, not "infinitely far"


@dataclass(frozen=True)
class FrameSource:
    """Paths of one frame: the left image, and optionally its right view, GT and calibration."""

    left: Path
    right: Path | None = None
    gt: Path | None = None
    calib: Path | None = None

    @property
    def name(self) -> str:
        return self.left.stem


@dataclass(frozen=True)
class CameraSpec:
    """How the user named the camera: a calibration file, explicit intrinsics, or nothing."""

    calib: Path | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    baseline_m: float | None = None

    @property
    def explicit(self) -> bool:
        return any(v is not None for v in (self.fx, self.fy, self.cx, self.cy, self.baseline_m))


@dataclass
class Frame:
    """One loaded frame. image/right: (H, W, 3) uint8; gt_disparity_px/gt_valid: (H, W);
    gt_depth_m: (H, W) metres, 0 = none, when the GT has its own depth (rendered scenes);
    resolved_camera: ``camera`` with its source (``svs_model.camera.resolve_camera``; None:
    a camera given as such, which counts as a calibration)."""

    name: str
    image: np.ndarray
    camera: Camera
    right: np.ndarray | None = None
    gt_disparity_px: np.ndarray | None = None
    gt_valid: np.ndarray | None = None
    gt_depth_m: np.ndarray | None = None
    resolved_camera: ResolvedCamera | None = None

    @property
    def camera_resolution(self) -> ResolvedCamera:
        """``resolved_camera``, or ``camera`` labelled as a calibration."""
        return self.resolved_camera or ResolvedCamera(self.camera, "calibration", "camera given with the frame")


@dataclass
class FrameResult:
    """Every available method's output for one frame.

    disparities: method name -> (H, W) float32 px in original-image pixels.
    valid: method name -> (H, W) bool (pixels with an estimate / a GT measurement).
    """

    frame: Frame
    prediction: Prediction
    disparities: dict[str, np.ndarray] = field(default_factory=dict)
    valid: dict[str, np.ndarray] = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    def entropy(self) -> np.ndarray:
        """(h, w) float32 entropy of P in nats, computed once."""
        if "entropy" not in self._cache:
            self._cache["entropy"] = self.prediction.entropy()
        return self._cache["entropy"]

    def argmax(self) -> np.ndarray:
        """(h, w) int64 winning disparity channel, computed once."""
        if "argmax" not in self._cache:
            self._cache["argmax"] = self.prediction.prob_volume.argmax(axis=0)
        return self._cache["argmax"]

    @property
    def max_disparity_px(self) -> float:
        """Largest disparity the VSN can express, in original-image pixels: (D-1) x the
        disparity of one channel step (W / w_net for a resized image)."""
        pred = self.prediction
        return float((pred.num_disparities - 1) * pred.px_per_channel)

    @property
    def methods(self) -> list[str]:
        return [m for m in METHODS if m in self.disparities]

    def depth_m(self, method: str = SVS) -> np.ndarray:
        """(H, W) float32 metres of ``method``: +inf where a network says disparity <= 0
        (beyond any depth: the sky), NaN where a method with holes (SGBM, GT) has none."""
        cam = self.frame.camera
        disp = self.disparities[method]
        depth = disparity_to_depth(disp, cam.fx, cam.baseline_m)
        invalid = ~self.valid[method] | ~(np.isfinite(depth) & (depth > 0))
        depth[invalid] = np.nan if method in HOLEY_METHODS else np.inf
        return depth

    def native_width(self, method: str) -> int | None:
        """Columns of the network output ``method``'s disparity was upsampled (nearest)
        from; None for full-resolution maps (SGBM, GT)."""
        pred = self.prediction  # the image's width seen at the VSN frame's scale
        w_vsn = max(1, round(self.frame.image.shape[1] * pred.net_warp.sx))
        if method == PRIMITIVE:
            return w_vsn
        if method in (SVS, STEREO):
            return 2 * w_vsn   # the SMN runs at twice the VSN size
        return None

    def keep(self, method: str, edge_threshold: float, max_entropy_nats: float | None = None,
             ) -> np.ndarray:
        """(H, W) bool pixels of ``method`` worth a 3D point (``svs_viz.clean.keep_mask``)."""
        from svs_viz.clean import keep_mask

        entropy = None if max_entropy_nats is None else self.entropy()
        return keep_mask(self.depth_m(method), self.disparities[method], self.valid[method],
                         edge_threshold, self.native_width(method), entropy, max_entropy_nats)


# ---------------------------------------------------------------- discovering inputs

def _is_kitti_drive(folder: Path) -> bool:
    return (folder / "image_02" / "data").is_dir()


def _match_by_stem(stem: str, where: Path | None, suffixes: tuple[str, ...]) -> Path | None:
    if where is None:
        return None
    for s in suffixes:
        p = where / f"{stem}{s}"
        if p.is_file():
            return p
    return None


def discover_frames(inputs: Path, right: Path | None = None, gt: Path | None = None) -> list[FrameSource]:
    """Frame sources of an image, a folder of images or a KITTI raw drive folder.

    Args:
        inputs: image file, folder of images, or KITTI drive (``image_02/data`` inside).
        right: right image (for one image) or folder of right images (matched by stem).
        gt: GT file (for one image) or folder of GT files (matched by stem; .png KITTI
            16-bit disparity, .pfm disparity, .npy depth in metres).
    Returns:
        Sources in name order. Non-image files in a folder are skipped with a warning.
    """
    inputs = Path(inputs)
    if inputs.is_file():
        if inputs.suffix.lower() not in IMAGE_SUFFIXES:
            raise SVSError(f"{inputs}: not an image (expected one of {', '.join(IMAGE_SUFFIXES)})")
        if right is not None and right.is_dir():
            raise SVSError(f"{right}: --right must be an image when the input is one image")
        if gt is not None and gt.is_dir():
            raise SVSError(f"{gt}: --gt must be a file when the input is one image")
        return [FrameSource(inputs, right, gt)]
    if not inputs.exists():
        raise SVSError(f"{inputs}: input not found (give an image, a folder or a KITTI drive)")
    calib = None
    if _is_kitti_drive(inputs):
        left_dir = inputs / "image_02" / "data"
        if right is None and (inputs / "image_03" / "data").is_dir():
            right = inputs / "image_03" / "data"
        date_calib = inputs.parent / "calib_cam_to_cam.txt"
        calib = date_calib if date_calib.is_file() else None
        if gt is None and (inputs / "velodyne_points" / "data").is_dir():
            gt = inputs / "velodyne_points" / "data"   # the drive's own LiDAR scans
    else:
        left_dir = inputs
    for opt, p in (("--right", right), ("--gt", gt)):
        if p is not None and not p.is_dir():
            raise SVSError(f"{p}: {opt} must be a folder when the input is a folder")
    return [FrameSource(p, _match_by_stem(p.stem, right, IMAGE_SUFFIXES),
                        _match_by_stem(p.stem, gt, GT_SUFFIXES), calib)
            for p in list_images(left_dir)]


# ---------------------------------------------------------------- camera

_NOTICED: set[str] = set()


def _default_notice(resolved: ResolvedCamera) -> None:
    line = resolved.summary()
    if line not in _NOTICED:
        _NOTICED.add(line)
        print(f"note: {line}" + (" (depth in metres assumes a KITTI-like camera; give --calib or "
                                  "--fx/--baseline)" if resolved.assumed else ""), file=sys.stderr)


def resolve_frame_camera(spec: CameraSpec, width: int, height: int, auto_calib: Path | None = None,
                         exif_focal_35mm_mm: float | None = None,
                         notice: Callable[[ResolvedCamera], None] | None = _default_notice) -> ResolvedCamera:
    """The camera of a ``width`` x ``height`` frame (``svs_model.camera.resolve_camera``):
    --calib, else --fx.. , else a calibration found beside the input (KITTI drives), else
    the photo's EXIF focal length, else the documented default; ``notice`` hears of every
    camera not from a file (once per camera)."""
    calib = spec.calib if spec.calib is not None or spec.explicit else auto_calib
    resolved = resolve_any_camera(width, height, calib=calib, fx=spec.fx, fy=spec.fy, cx=spec.cx,
                                  cy=spec.cy, baseline_m=spec.baseline_m, exif_focal_35mm=exif_focal_35mm_mm)
    if notice is not None and resolved.source in ("exif", "assumed"):
        notice(resolved)
    return resolved


def resolve_camera(spec: CameraSpec, width: int, height: int, auto_calib: Path | None = None,
                   notice: Callable[[ResolvedCamera], None] | None = _default_notice) -> Camera:
    """The Camera of ``resolve_frame_camera`` (the old entry point of the explorer's uploads)."""
    return resolve_frame_camera(spec, width, height, auto_calib, notice=notice).camera


# ---------------------------------------------------------------- loading

def lidar_calib(calib: Path) -> dict:
    """The projection of a KITTI Velodyne scan: an object-format calib.txt (P2, R0_rect,
    Tr_velo_to_cam), a KITTI raw calib_cam_to_cam.txt (calib_velo_to_cam.txt beside it) or
    the date folder holding both."""
    from svs_model.data.calib import read_key_values, read_kitti_object_calib, read_kitti_raw_calib

    calib = Path(calib)
    if calib.is_file() and "Tr_velo_to_cam" in read_key_values(calib):
        return read_kitti_object_calib(calib)
    return read_kitti_raw_calib(calib)


def lidar_gt(scan: Path, calib: Path, camera: Camera, width: int, height: int,
             ) -> tuple[np.ndarray, np.ndarray]:
    """(disparity px (H, W) float32, valid (H, W) bool) of a KITTI Velodyne scan (.bin)
    projected into the rectified left image with ``calib`` (``lidar_calib``): each point's
    camera-2 z (the depth a disparity stands for), converted with ``camera``'s fx x
    baseline. The calibration's image size (``S_rect_02``, else the camera's) must be the
    image's; else SVSError."""
    from svs_model.data.kitti_raw import read_velodyne, velodyne_depth

    cal = lidar_calib(calib)
    size = cal.get("image_size_wh") or (width, height)
    if tuple(size) != (width, height):
        raise SVSError(f"{calib}: the calibration is for {size[0]}x{size[1]} images, the image "
                       f"is {width}x{height}")
    depth = velodyne_depth(read_velodyne(scan), cal, width, height, axis="cam-z")
    valid = depth > 0
    if not valid.any():
        raise SVSError(f"{scan}: no LiDAR point falls inside the {width}x{height} image with "
                       f"{Path(calib).name} (another frame's scan or calibration?)")
    disp = np.where(valid, camera.fx * camera.baseline_m / np.where(valid, depth, 1.0), 0.0)
    return disp.astype(np.float32), valid


def read_gt(path: Path, camera: Camera, width: int, height: int,
            calib: Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth as disparity in pixels of a ``width`` x ``height`` image.

    .png: KITTI 16-bit disparity; .pfm: disparity (inf/NaN/<=0 = unknown); .npy: depth in
    metres (converted with ``camera``); .bin: a KITTI Velodyne scan, projected with
    ``calib`` (``lidar_gt``). Returns (disparity_px (H, W) float32, valid (H, W) bool).
    """
    suffix = path.suffix.lower()
    if suffix == ".bin":
        if calib is None:
            raise SVSError(f"{path}: a Velodyne scan needs its KITTI calibration (--calib, or a "
                           "KITTI raw drive folder)")
        return lidar_gt(path, calib, camera, width, height)
    if suffix == ".png":
        disp, valid = read_kitti_disparity(path)
    elif suffix == ".pfm":
        disp = read_pfm(path)
        if disp.ndim == 3:
            disp = disp[:, :, 0]
        valid = np.isfinite(disp) & (disp > 0)
        disp = np.where(valid, disp, 0).astype(np.float32)
    elif suffix == ".npy":
        depth = load_npy(path).astype(np.float32)
        if depth.ndim != 2:
            raise SVSError(f"{path}: depth .npy must be (H, W) metres, got shape {depth.shape}")
        cam = camera if (depth.shape[1], depth.shape[0]) == (camera.width, camera.height) \
            else camera.resized(depth.shape[1], depth.shape[0])
        disp = depth_to_disparity(depth, cam.fx, cam.baseline_m)
        valid = disp > 0
    else:
        raise SVSError(f"{path}: ground truth must be .png (KITTI disparity), .pfm, .npy (depth m) "
                       "or .bin (KITTI Velodyne, with its calibration)")
    if disp.shape != (height, width):
        print(f"warning: {path}: ground truth is {disp.shape[1]}x{disp.shape[0]}, the image "
              f"{width}x{height}; resized (nearest, disparity scaled by the width ratio)",
              file=sys.stderr)
        valid = resize_disparity(valid.astype(np.float32), width, height) > 0
        disp = resize_disparity(disp, width, height) * valid
    return disp.astype(np.float32), valid


def load_frame(source: FrameSource, camera_spec: CameraSpec) -> Frame:
    """Read one frame's images, camera and GT. A right view of another size than the left is
    refused (as ``svs predict`` does): resizing it would change the disparities it gives."""
    from svs_model.pipeline import check_image

    image = check_image(read_image_rgb(source.left), str(source.left))  # names the file
    h, w = image.shape[:2]
    right = None
    if source.right is not None:
        right = check_image(read_image_rgb(source.right), str(source.right))
        if right.shape[:2] != (h, w):
            raise SVSError(f"{source.right}: right view is {right.shape[1]}x{right.shape[0]}, the left "
                           f"{source.left} is {w}x{h}: give a rectified pair of one size")
    resolved = resolve_frame_camera(camera_spec, w, h, source.calib, exif_focal_35mm(source.left))
    gt = valid = None
    if source.gt is not None:
        gt, valid = read_gt(source.gt, resolved.camera, w, h, source.calib or camera_spec.calib)
    return Frame(source.name, image, resolved.camera, right, gt, valid, resolved_camera=resolved)


# ---------------------------------------------------------------- running the methods

def open_pipeline(checkpoint: str | None, backend: str = "torch", precision: str = "fp32",
                  device: str = "cpu"):
    """``svs_model.load_pipeline`` with a hint on how to get the shipped checkpoint.

    checkpoint: a folder or shipped name (None: the shipped default); backend: torch |
    onnxruntime | openvino; precision: fp32 | bf16; device: a torch device (``SVSPipeline``)."""
    from svs_model import load_pipeline
    from svs_model.pipeline import require_parts

    try:
        # the viewers always run svs mode: a stage checkpoint would show random-weight output
        require_parts("svs", checkpoint, option="the viewers run mode", hint="give an e2e checkpoint")
        # a user checkpoint brings its own preset; the default is the shipped tiny one
        if checkpoint:
            return load_pipeline(checkpoint, preset=None, backend=backend, precision=precision,
                                 device=device)
        return load_pipeline(backend=backend, precision=precision, device=device)
    except SVSError as e:
        raise SVSError(f"{e} (omit --checkpoint to use the shipped default, or see "
                       "svs_model/weights/README.md; `svs train` makes new ones)") from None


def sgbm_disparity(left: np.ndarray, right: np.ndarray) -> np.ndarray | None:
    """OpenCV SGBM disparity (< 0 = no estimate) when the baselines module is installed."""
    try:
        from svs_model.eval.baselines import opencv_disparity
    except ModuleNotFoundError:
        return None
    return opencv_disparity(left, right, method="sgbm")


def compute_methods(pipeline, frame: Frame, with_stereo: bool = True) -> FrameResult:
    """Run SVS on ``frame`` and derive every method the frame allows.

    SVS and its primitive disparity always; stereo on the real right view and OpenCV SGBM
    when the frame has a right view (``with_stereo``); the ground truth when given.
    """
    camera = frame.camera_resolution
    pred = pipeline.predict(frame.image, camera=camera, mode="svs")
    res = FrameResult(frame, pred)
    res.disparities[SVS] = pred.disparity_px.astype(np.float32)
    res.disparities[PRIMITIVE] = pred.primitive_disparity_px()
    if frame.right is not None and with_stereo:
        stereo = pipeline.predict(frame.image, right=frame.right, camera=camera, mode="stereo_gt_right")
        res.disparities[STEREO] = stereo.disparity_px.astype(np.float32)
        sgbm = sgbm_disparity(frame.image, frame.right)
        if sgbm is not None:
            res.disparities[SGBM] = np.maximum(sgbm, 0).astype(np.float32)
            res.valid[SGBM] = sgbm > 0
    if frame.gt_disparity_px is not None:
        res.disparities[GROUND_TRUTH] = frame.gt_disparity_px
        res.valid[GROUND_TRUTH] = frame.gt_valid
    for m, d in res.disparities.items():
        res.valid.setdefault(m, np.isfinite(d) & (d > 0))
    return res


class FrameResults:
    """Frame index -> FrameResult, loading and predicting on demand, keeping the last few.

    Args:
        sources: the frames. pipeline: has ``predict`` (an SVSPipeline).
        camera_spec: how to get each frame's camera. keep: results kept in memory.
    """

    def __init__(self, sources: list[FrameSource], pipeline, camera_spec: CameraSpec = CameraSpec(),
                 keep: int = 4):
        self.sources = sources
        self.pipeline = pipeline
        self.camera_spec = camera_spec
        self.keep = keep
        self._cache: dict[int, FrameResult] = {}

    def __len__(self) -> int:
        return len(self.sources)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sources]

    def __call__(self, index: int) -> FrameResult:
        if index not in self._cache:
            if len(self._cache) >= self.keep:
                self._cache.pop(next(iter(self._cache)))
            frame = load_frame(self.sources[index], self.camera_spec)
            self._cache[index] = compute_methods(self.pipeline, frame)
        return self._cache[index]

    def iter_results(self, skip_bad: bool = True):
        """Every frame in order; with ``skip_bad`` an unreadable frame is skipped with a warning."""
        for i in range(len(self.sources)):
            try:
                yield self(i)
            except SVSError as e:
                if not skip_bad:
                    raise
                print(f"warning: {e}; skipped", file=sys.stderr)
