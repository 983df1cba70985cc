"""Run a method (the SVS pipeline in one of its modes, or OpenCV BM / SGBM) over a dataset
and score its predictions with the paper's protocol (paper Sec. 4.1).

Scores are accumulated frame by frame (``ScoreAccumulator``), so a long test set never
holds more than one batch of images and predictions in memory, and one prediction can be
scored for several tables at once (``svs reproduce``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from svs_model.camera import KITTI_SIZE_WH, Camera
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.eval.baselines import METHODS as OPENCV_BASELINES
from svs_model.eval.depth_protocol import CAPS, GT_DEPTH_AXES, ZERO_DISPARITY_RULE  # noqa: F401  (re-exported)
from svs_model.eval.metrics import DEPTH_METRIC_KEYS
from svs_model.modes import MODES
from svs_model.runtime import PRECISIONS  # noqa: F401  (re-exported)
from svs_model.synth.scene import TEST_SEED_OFFSET as TEST_SEED_BASE

OPENCV_METHODS = OPENCV_BASELINES
NETWORK_METHODS = MODES
METHODS = (*NETWORK_METHODS, *OPENCV_METHODS)
DATASETS = ("synth", "kitti-eigen", "kitti2015", "sceneflow", "middlebury")
# Datasets whose ground truth is metric depth of a KITTI-like driving camera; the 0-80 m and
# 1-50 m caps mean nothing on Scene Flow's (fx=1050, B=1) or Middlebury's indoor scenes.
DEPTH_DATASETS = ("synth", "kitti-eigen", "kitti2015")
DEPTH_KEYS = DEPTH_METRIC_KEYS
STEREO_KEYS = ("d1_bg", "d1_fg", "d1_all", "epe")
CROPS = ("garg", "eigen", "none")
DEFAULT_SIZE_WH = KITTI_SIZE_WH


# ---------------------------------------------------------------------------------------
# Datasets
# ---------------------------------------------------------------------------------------

class SynthTestScenes:
    """``num`` fresh SVS-Synth test scenes rendered on demand from seeds seed, seed+1, ...

    Each item is a ``StereoSample`` (left, right, dense disparity and depth, obj_map,
    camera) at ``size_wh``; scenes are rendered lazily so a long set never sits in memory.
    """

    def __init__(self, num: int, seed: int = TEST_SEED_BASE, size_wh: tuple[int, int] = DEFAULT_SIZE_WH,
                 mode: str = "driving") -> None:
        if num < 1:
            raise SVSError(f"--num: need at least 1 scene, got {num}")
        self.num, self.seed, self.size_wh, self.mode = int(num), int(seed), size_wh, mode
        self.ids = [f"svs-synth/{self.seed + i}" for i in range(self.num)]

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, i: int) -> StereoSample:
        from svs_model.synth.scene import SynthOptions, render_scene, scene_to_sample

        if not 0 <= i < self.num:
            raise IndexError(i)
        # The GT is the exact dense depth; the simulated Velodyne sweep would only cost time.
        scene = render_scene(self.seed + i, width=self.size_wh[0], height=self.size_wh[1], mode=self.mode,
                             options=SynthOptions(lidar=False))
        sample = scene_to_sample(scene)
        sample.source_id = sample.source_id or self.ids[i]
        sample.meta.setdefault("dataset", "synth")
        return sample


class Subset:
    """The first ``num`` items of a dataset (``--num``)."""

    def __init__(self, dataset, num: int | None) -> None:
        self.dataset = dataset
        self.num = len(dataset) if num is None else min(int(num), len(dataset))
        self.ids = list(getattr(dataset, "ids", range(len(dataset))))[: self.num]

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, i: int) -> StereoSample:
        if not 0 <= i < self.num:
            raise IndexError(i)
        return self.dataset[i]


class IndexedSubset:
    """The items of a dataset at ``indices``, in that order (``--frames``)."""

    def __init__(self, dataset, indices: Sequence[int]) -> None:
        self.dataset, self.indices = dataset, list(indices)
        ids = list(getattr(dataset, "ids", range(len(dataset))))
        self.ids = [ids[i] for i in self.indices]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> StereoSample:
        return self.dataset[self.indices[i]]


def detect_synth_layout(root: Path) -> str:
    """Which ``svs synth`` layout a folder holds: ``kitti-raw``, ``kitti2015`` or ``sceneflow``."""
    if (root / "eigen_test_files.txt").is_file():
        return "kitti-raw"
    if (root / "training" / "image_2").is_dir() or (root / "image_2").is_dir():
        return "kitti2015"
    if (root / "frames_cleanpass").is_dir():
        return "sceneflow"
    raise SVSError(f"{root}: not an `svs synth` folder (expected eigen_test_files.txt, "
                   "training/image_2/ or frames_cleanpass/)")


def find_split_file(root: Path, split: Path | None) -> Path:
    """The Eigen test list: ``split`` if given, else ROOT/eigen_test_files.txt."""
    if split is not None:
        if not Path(split).is_file():
            raise SVSError(f"{split}: split file not found (--split)")
        return Path(split)
    for cand in (root / "eigen_test_files.txt", root / "splits" / "eigen_test_files.txt"):
        if cand.is_file():
            return cand
    raise SVSError(f"{root}: eigen_test_files.txt not found (give the Eigen list with --split)")


def parse_frame_range(spec: str) -> tuple[int, int]:
    """``FIRST-LAST`` (frame numbers, inclusive) -> (first, last)."""
    import re

    m = re.fullmatch(r"\s*(\d+)-(\d+)\s*", spec)
    if not m or int(m.group(1)) > int(m.group(2)):
        raise SVSError(f"--frames: expected FIRST-LAST frame numbers with FIRST <= LAST (e.g. 107-149), got {spec!r}")
    return int(m.group(1)), int(m.group(2))


def frames_in_range(dataset, first: int, last: int) -> list[int]:
    """Indices of the KITTI stereo frames whose number (``000107`` of ``000107_10``) is in range."""
    return [i for i, f in enumerate(dataset.frames) if first <= int(f.frame.split("_")[0]) <= last]


def open_dataset(name: str, root: Path | None, num: int | None = None, seed: int = TEST_SEED_BASE,
                 size_wh: tuple[int, int] = DEFAULT_SIZE_WH, split: Path | None = None,
                 gt_depth: str = "velo-x", frames: tuple[int, int] | None = None):
    """The evaluation set ``name`` as a sequence of ``StereoSample`` (first ``num`` items;
    ``frames``: KITTI stereo only, the frames numbered first..last, such as the KITTI 2015
    validation range of the real-photo training, README "Real photos").

    ``synth`` without a root renders ``num`` (default 40) fresh test scenes; with a root it
    reads any layout ``svs synth`` writes. The other names read their real-data layouts.
    gt_depth: the axis of LiDAR ground truth (``velo-x`` or ``cam-z``, see depth_protocol).
    """
    if name not in DATASETS:
        raise SVSError(f"--dataset: unknown value {name!r}; choose one of {', '.join(DATASETS)}")
    if name == "synth" and root is None:
        return SynthTestScenes(40 if num is None else num, seed=seed, size_wh=size_wh)
    if root is None:
        raise SVSError(f"--root: --dataset {name} needs the dataset folder")
    root = Path(root)
    if not root.is_dir():
        raise SVSError(f"{root}: dataset folder not found (--root)")
    if num is not None and num < 1:
        raise SVSError(f"--num: need at least 1 frame, got {num}")
    kind = name
    if name == "synth":
        layout = detect_synth_layout(root)
        kind = "kitti-eigen" if layout == "kitti-raw" else layout
    if kind == "kitti-eigen":
        from svs_model.data.kitti_raw import KittiRawDataset

        dataset = KittiRawDataset(root, find_split_file(root, split), gt_depth=gt_depth)
    elif kind == "kitti2015":
        from svs_model.data.kitti_stereo import KittiStereoDataset

        dataset = KittiStereoDataset(root, gt_depth=gt_depth)
        if frames is not None:
            keep = frames_in_range(dataset, *frames)
            if not keep:
                raise SVSError(f"{root}: no KITTI frames numbered {frames[0]}-{frames[1]} (--frames)")
            dataset = IndexedSubset(dataset, keep)
    elif frames is not None:
        raise SVSError(f"--frames applies to --dataset kitti2015 only, not {name}")
    elif kind == "sceneflow":
        from svs_model.data.sceneflow import SceneFlowDataset

        dataset = SceneFlowDataset(root)
    else:
        from svs_model.data.middlebury import MiddleburyDataset

        dataset = MiddleburyDataset(root)
    if len(dataset) == 0:
        raise SVSError(f"{root}: no frames found for --dataset {name}")
    return Subset(dataset, num)


# ---------------------------------------------------------------------------------------
# Predictions
# ---------------------------------------------------------------------------------------

@dataclass
class FramePrediction:
    """One method's output on one frame, in pixels of the original image (H x W).

    disparity_px: (H, W) float32; sparse methods already filled by the devkit's background
        interpolation (which leaves -1 on interior rows that had no estimate at all).
    density: share of the image's pixels holding a real estimate (1.0 for the networks).
    est_valid: (H, W) bool where a sparse method gave a real estimate, None = everywhere.
    right_view: (h, w, 3) uint8 synthetic right view (VSN resolution) or None.
    prob_disparity_px: (H, W) float32 VSN primitive disparity at the original resolution
        (only from ``svs``-mode pipeline runs), or None.
    """

    disparity_px: np.ndarray
    density: float = 1.0
    est_valid: np.ndarray | None = None
    right_view: np.ndarray | None = None
    prob_disparity_px: np.ndarray | None = None
    timings_ms: dict = field(default_factory=dict)


def require_right(sample: StereoSample, method: str) -> np.ndarray:
    if sample.right is None:
        raise SVSError(f"{sample.source_id or 'frame'}: --method {method} needs the right view, "
                       "the dataset has none")
    return sample.right


def predict_opencv(sample: StereoSample, method: str) -> FramePrediction:
    """OpenCV BM / SGBM on the true stereo pair, filled as the KITTI devkit fills a sparse
    submission (``interpolate_background``); ``est_valid`` keeps where it had estimates."""
    import time

    from svs_model.eval.baselines import opencv_disparity
    from svs_model.eval.stereo_protocol import interpolate_background

    t0 = time.perf_counter()
    raw = np.asarray(opencv_disparity(sample.left, require_right(sample, method), method=method), np.float32)
    est_valid = np.isfinite(raw) & (raw >= 0)
    filled, _ = interpolate_background(np.where(est_valid, raw, -1.0).astype(np.float32), est_valid)
    return FramePrediction(filled, density=float(est_valid.mean()), est_valid=est_valid,
                           timings_ms={method: (time.perf_counter() - t0) * 1000.0})


def primitive_disparity_at(prob_disparity_vsn: np.ndarray, width: int, height: int) -> np.ndarray:
    """The VSN's primitive disparity (h, w) in VSN pixels, resized (nearest) to width x height
    and rescaled to those pixels: the evaluation protocol applied to ``Prediction.prob_disparity``."""
    from svs_model.geometry import resize_disparity

    return resize_disparity(np.asarray(prob_disparity_vsn, np.float32), width, height)


def prediction_to_frame(pred, want_prob: bool) -> FramePrediction:
    """``svs_model.prediction.Prediction`` -> ``FramePrediction``."""
    # the VSN's expectation mapped back through the prediction's own warp (for a canonical
    # frame not a resize of the whole image)
    prob = pred.primitive_disparity_px() if want_prob else None
    disp = np.nan_to_num(np.asarray(pred.disparity_px, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return FramePrediction(np.maximum(disp, 0.0), 1.0, right_view=pred.right_view,
                           prob_disparity_px=prob, timings_ms=dict(pred.timings_ms))


def predict_network(pipeline, samples: Sequence[StereoSample], mode: str) -> list[FramePrediction]:
    """Run the pipeline over a batch of frames in ``mode``; uses the pipeline's batched
    entry point when it has one (``predict_batch``), else one frame at a time."""
    rights = [require_right(s, mode) if mode == "stereo_gt_right" else None for s in samples]
    batch_fn = getattr(pipeline, "predict_batch", None)
    if callable(batch_fn) and len(samples) > 1:
        preds = batch_fn([s.left for s in samples], rights=rights if mode == "stereo_gt_right" else None,
                         cameras=[s.camera for s in samples], mode=mode)
    else:
        preds = [pipeline.predict(s.left, right=r, camera=s.camera, mode=mode)
                 for s, r in zip(samples, rights, strict=True)]
    return [prediction_to_frame(p, want_prob=(mode == "svs")) for p in preds]


def iterate_batches(dataset, batch_size: int, progress: str | None = None) -> Iterator[list[StereoSample]]:
    """Yield lists of up to ``batch_size`` samples, with a tqdm bar on stderr when ``progress``."""
    from tqdm import tqdm

    n = len(dataset)
    bar = tqdm(total=n, desc=progress, unit="frame", leave=False, disable=progress is None,
               dynamic_ncols=True)
    try:
        for start in range(0, n, max(1, batch_size)):
            batch = [dataset[i] for i in range(start, min(n, start + max(1, batch_size)))]
            yield batch
            bar.update(len(batch))
    finally:
        bar.close()


# ---------------------------------------------------------------------------------------
# Scoring
# ---------------------------------------------------------------------------------------

def crop_arg(crop: str | None) -> str | None:
    return None if crop in (None, "none") else crop


def sample_camera(sample: StereoSample) -> Camera | None:
    """The sample's camera at its own image size (None when the dataset has none)."""
    cam = sample.camera
    if cam is None:
        return None
    w, h = sample.size_wh
    return cam if (cam.width, cam.height) == (w, h) else cam.resized(w, h)


def gt_depth_m(sample: StereoSample) -> np.ndarray | None:
    """(H, W) float32 ground-truth depth, 0 = none: the sample's depth (Velodyne for KITTI
    raw) or its disparity converted with its camera."""
    from svs_model.geometry import disparity_to_depth

    if sample.depth_m is not None:
        d = np.asarray(sample.depth_m, np.float32)
        return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
    cam = sample_camera(sample)
    if sample.disparity_px is None or cam is None:
        return None
    valid = gt_disparity_valid(sample)
    depth = disparity_to_depth(np.where(valid, sample.disparity_px, 0.0), cam.fx, cam.baseline_m)
    return np.where(valid, depth, 0.0).astype(np.float32)


def gt_disparity_valid(sample: StereoSample) -> np.ndarray:
    """(H, W) bool: pixels with a ground-truth disparity > 0."""
    d = np.asarray(sample.disparity_px, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if sample.valid is not None and sample.valid.shape == d.shape:
        valid &= sample.valid.astype(bool)
    return valid


def gt_depth_description(dataset_name: str, root: Path | None, gt_depth: str) -> str:
    """What the depth ground truth of an evaluation is, for its JSON."""
    if dataset_name == "synth" and root is None:
        return "dense rendered depth (camera z)"
    if dataset_name in ("kitti-eigen", "kitti2015") or (dataset_name == "synth" and root is not None):
        return gt_depth
    return "from disparity (camera z)"


def predicted_depth_m(disparity_px: np.ndarray, camera: Camera) -> np.ndarray:
    """depth = focal * baseline / disparity; zero disparity is +inf, which the protocol's
    clamp turns into the cap's maximum (the authors' rule, ``ZERO_DISPARITY_RULE``)."""
    from svs_model.geometry import disparity_to_depth

    return disparity_to_depth(disparity_px, camera.fx, camera.baseline_m)


def frame_depth_metrics(gt_m: np.ndarray, pred_m: np.ndarray, cap: int, crop: str | None) -> dict | None:
    """The seven metrics of one frame at ``cap`` (None when no GT pixel lies in range)."""
    from svs_model.eval.depth_protocol import depth_metrics

    min_d, max_d = CAPS[cap]
    if not ((gt_m > min_d) & (gt_m < max_d)).any():
        return None
    m = depth_metrics(gt_m, pred_m, min_d, max_d, crop=crop_arg(crop))
    if m is None or not all(np.isfinite(float(m[k])) for k in DEPTH_KEYS):
        return None
    return {k: float(m[k]) for k in DEPTH_KEYS}


def mean_depth_metrics(per_frame: list[dict]) -> dict:
    """Average per-image metrics over images (the protocol), plus ``n_frames``."""
    out = {k: (float(np.mean([m[k] for m in per_frame])) if per_frame else None) for k in DEPTH_KEYS}
    out["n_frames"] = len(per_frame)
    return out


class ScoreAccumulator:
    """Collect one method's scores frame by frame.

    Depth metrics are per image then averaged (paper Sec. 4.1); D1 counts and the EPE sum are
    summed over the pixels of all images, then divided (pixel-weighted, as KITTI's
    devkit). PSNR of the synthetic right view against the real one is averaged over images.
    """

    def __init__(self, caps: Sequence[int] = (80, 50), crop: str | None = "garg",
                 depth: bool = True, stereo: bool = True) -> None:
        self.caps, self.crop, self.depth, self.stereo = tuple(caps), crop, depth, stereo
        self.per_frame: dict[int, list[dict]] = {c: [] for c in self.caps}
        self.counts: list[dict] = []
        self.n_frames = 0
        self.psnr_values: list[float] = []

    def add(self, sample: StereoSample, frame: FramePrediction) -> None:
        """Score ``frame.disparity_px`` ((H, W), pixels of the original image)."""
        from svs_model.eval.metrics import d1_counts

        disp = frame.disparity_px
        if disp.shape != sample.left.shape[:2]:
            raise SVSError(f"{sample.source_id}: prediction is {disp.shape}, image is {sample.left.shape[:2]}")
        self.n_frames += 1
        cam = sample_camera(sample)
        if self.depth and cam is not None:
            gt = gt_depth_m(sample)
            if gt is not None:
                pred_m = predicted_depth_m(np.maximum(disp, 0.0), cam)
                for cap in self.caps:
                    m = frame_depth_metrics(gt, pred_m, cap, self.crop)
                    if m is not None:
                        self.per_frame[cap].append(m)
        if self.stereo and sample.disparity_px is not None:
            valid = gt_disparity_valid(sample)
            if valid.any():
                self.counts.append(d1_counts(disp, sample.disparity_px, valid, obj_map=sample.obj_map,
                                             est_valid=frame.est_valid))

    def add_psnr(self, sample: StereoSample, frame: FramePrediction) -> None:
        """PSNR (dB) of the synthetic right view against the real right view, both at VSN
        resolution (the real one area-resized to the synthetic view's size)."""
        if frame.right_view is None or sample.right is None:
            return
        self.psnr_values.append(right_view_psnr(frame.right_view, sample.right))

    def depth_result(self) -> dict:
        return {f"cap{c}": mean_depth_metrics(self.per_frame[c]) for c in self.caps}

    def stereo_result(self) -> dict:
        """d1_bg, d1_fg, d1_all (%), epe (px), n_pixels, density (% of GT pixels with a real
        estimate); None where not measurable (d1_bg / d1_fg need object maps)."""
        from svs_model.eval.metrics import d1_from_counts, sum_counts

        if not self.counts:
            return {**dict.fromkeys(STEREO_KEYS), "n_pixels": 0, "density": None}
        out = d1_from_counts(sum_counts(self.counts))
        return {k: (None if out.get(k) is None else float(out[k])) for k in (*STEREO_KEYS, "density")} | {
            "n_pixels": int(out["n_pixels"])}

    def psnr_result(self) -> float | None:
        return float(np.mean(self.psnr_values)) if self.psnr_values else None

    def result(self) -> dict:
        out = {}
        if self.depth:
            out.update(self.depth_result())
        if self.stereo:
            out.update(self.stereo_result())
        return out


def right_view_psnr(synthetic_rgb: np.ndarray, real_rgb: np.ndarray) -> float:
    """PSNR in dB of two uint8 RGB views at the synthetic view's size (h, w)."""
    import cv2

    from svs_model.eval.metrics import psnr

    h, w = synthetic_rgb.shape[:2]
    real = real_rgb if real_rgb.shape[:2] == (h, w) else cv2.resize(real_rgb, (w, h), interpolation=cv2.INTER_AREA)
    return float(psnr(synthetic_rgb, real))


# ---------------------------------------------------------------------------------------
# One method over one dataset (``svs eval``)
# ---------------------------------------------------------------------------------------

def method_predictions(method: str, pipeline, batch: list[StereoSample]) -> list[FramePrediction]:
    """Predictions of ``method`` for a batch of frames."""
    if method in OPENCV_METHODS:
        return [predict_opencv(s, method) for s in batch]
    if pipeline is None:
        raise SVSError(f"--method {method} needs a checkpoint (--checkpoint)")
    return predict_network(pipeline, batch, method)


def evaluate(dataset, method: str, pipeline=None, caps: Sequence[int] = (80, 50), crop: str | None = "garg",
             depth: bool = True, batch_size: int = 4, progress: str | None = None,
             on_frame: Callable[[StereoSample, FramePrediction], None] | None = None) -> dict:
    """Score ``method`` on every frame of ``dataset``.

    Returns the seven depth metrics per cap (``cap80`` / ``cap50``, each with ``n_frames``)
    when ``depth``, plus d1_bg / d1_fg / d1_all (%), epe (px), n_pixels and density, and
    ``psnr_db`` of the synthetic right view for ``svs`` / ``prob_disp``.
    """
    if method not in METHODS:
        raise SVSError(f"--method: unknown value {method!r}; choose one of {', '.join(METHODS)}")
    acc = ScoreAccumulator(caps, crop, depth=depth, stereo=True)
    for batch in iterate_batches(dataset, batch_size, progress):
        for sample, frame in zip(batch, method_predictions(method, pipeline, batch), strict=True):
            acc.add(sample, frame)
            if method in ("svs", "prob_disp"):
                acc.add_psnr(sample, frame)
            if on_frame is not None:
                on_frame(sample, frame)
    out = acc.result()
    out["n_frames"] = acc.n_frames
    if acc.psnr_values:
        out["psnr_db"] = acc.psnr_result()
    return out


# ---------------------------------------------------------------------------------------
# Loading the pipeline a method needs
# ---------------------------------------------------------------------------------------

def checkpoint_parts(name_or_folder: str) -> tuple[str, tuple[str, ...]]:
    """(stage, parts) stored in a checkpoint's config.json (no weights read)."""
    from svs_model.checkpoint import read_checkpoint_info, resolve_checkpoint

    info = read_checkpoint_info(resolve_checkpoint(name_or_folder))
    return str(info["stage"]), tuple(info["parts"])


def load_method_pipeline(method: str, checkpoint: str | None, vsn_from: str | None = None,
                         smn_from: str | None = None, preset: str | None = None, device: str = "cpu",
                         precision: str = "fp32", backend: str = "torch"):
    """The SVS pipeline for ``method``, refusing checkpoints that lack the parts it reads
    (e.g. a ``vsn``-stage checkpoint for ``--method svs``) or are of another preset."""
    from svs_model.pipeline import load_pipeline, require_parts

    require_parts(method, checkpoint, vsn_from, smn_from, option="--method", allow_none=False,
                  hint="give an e2e checkpoint, or --vsn-from / --smn-from")
    return load_pipeline(checkpoint, preset=preset, device=device, vsn_from=vsn_from, smn_from=smn_from,
                         precision=precision, backend=backend)


