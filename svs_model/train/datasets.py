"""Training data: sources of StereoSamples (the readers, SVS-Synth on the fly or from an
on-disk scene cache) and the torch Datasets of the three stages, which augment
(svs_model.data.augment) and turn samples into tensors.

Seeds. SVS-Synth scene ``i`` of a training set is ``render_scene(seed=i)``. Held-out
validation scenes start at ``VAL_SEED_OFFSET`` and evaluation's test scenes at
``TEST_SEED_OFFSET`` (the eval helper renders seed 10_000_000 + k): training seeds stay
below both, so no test scene is ever trained on.

Keys. The loop's sampler hands ``(index, (seed, epoch))``; the sample's augmentation draws
from ``numpy.random.default_rng([seed, epoch, index])``, which makes the data a pure
function of the key (exact resume, any number of workers). A plain int key (validation)
means no augmentation.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from svs_model.camera import KITTI_SIZE_WH, Camera
from svs_model.data.augment import (
    PAPER_E2E_WH,
    PAPER_VSN_BASE_SCALE,
    PAPER_VSN_WH,
    e2e_augment,
    flip_swap,
    photometric_augment,
    random_crop,
    resize_nearest,
    resize_sample,
    smn_augment,
    vsn_augment,
)
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.io_utils import atomic_path
from svs_model.synth.scene import TEST_SEED_OFFSET, VAL_SEED_OFFSET  # noqa: F401  (re-exported)

SYNTH_MODES = {"synth-driving": "driving", "synth-flying": "flying"}
SPARSE_DATA = ("kitti-raw", "kitti2015", "real-pairs")
CACHE_VERSION = 1

Key = int | tuple[int, tuple[int, int]]


def key_rng(key: Key) -> tuple[int, np.random.Generator | None]:
    """(index, augmentation rng or None) of a dataset key."""
    if isinstance(key, (tuple, list)):
        index, (seed, epoch) = key
        return int(index), np.random.default_rng([int(seed), int(epoch), int(index)])
    return int(key), None


def check_train_seeds(first: int, count: int) -> None:
    """Training scene seeds must stay below the validation and test ranges."""
    if first < 0 or first + count > VAL_SEED_OFFSET:
        raise SVSError(f"training scene seeds {first}..{first + count - 1} must lie in "
                       f"0..{VAL_SEED_OFFSET - 1} (validation starts at {VAL_SEED_OFFSET}, "
                       f"test scenes at {TEST_SEED_OFFSET})")


# ----------------------------------------------------------------------------- SVS-Synth cache


def scene_cache_path(cache_dir: Path, mode: str, seed: int, size_wh: tuple[int, int], rig: str = "kitti") -> Path:
    kind = mode if rig == "kitti" else f"{mode}-{rig}"  # KITTI-rig caches keep their names
    return Path(cache_dir) / f"{kind}_{size_wh[0]}x{size_wh[1]}_v{CACHE_VERSION}" / f"{seed:08d}.npz"


def _camera_array(cam: Camera) -> np.ndarray:
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.baseline_m, cam.width, cam.height], np.float64)


def _camera_from_array(a: np.ndarray) -> Camera:
    fx, fy, cx, cy, b, w, h = (float(x) for x in a)
    return Camera(fx, fy, cx, cy, b, int(w), int(h))


def render_sample(mode: str, seed: int, size_wh: tuple[int, int], rig: str = "kitti") -> StereoSample:
    """One SVS-Synth scene as a StereoSample (dense disparity; the sky is invalid). rig:
    ``kitti`` (KITTI's camera) or ``varied`` (a rig drawn per scene, ``synth.rig``)."""
    from svs_model.synth.scene import SynthOptions, render_scene, scene_to_sample

    # No Velodyne sweep: training uses the dense disparity.
    scene = render_scene(seed, width=size_wh[0], height=size_wh[1], mode=mode,
                         options=SynthOptions(lidar=False, rig=rig))
    sample = scene_to_sample(scene)
    sample.meta = {**sample.meta, "dataset": f"synth-{mode}", "seed": seed, "rig": rig}
    return sample


def write_scene_npz(path: Path, sample: StereoSample) -> None:
    """left, right (H, W, 3) uint8; disparity_px (H, W) float32; valid, noc_mask (H, W)
    bool; obj_map (H, W) uint8; camera (7,) float64 — written atomically, no pickles."""
    h, w = sample.left.shape[:2]
    arrays = {"left": sample.left, "right": sample.right, "disparity_px": sample.disparity_px,
              "camera": _camera_array(sample.camera)}
    for name in ("valid", "noc_mask", "obj_map"):
        value = getattr(sample, name)
        if value is not None:
            arrays[name] = value
    if sample.valid is None:
        arrays["valid"] = np.ones((h, w), bool)
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, **arrays)


def read_scene_npz(path: Path, source_id: str = "") -> StereoSample:
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise SVSError(f"{path}: cannot read cached scene ({e}); delete it to re-render") from None
    return StereoSample(left=a["left"], right=a["right"], disparity_px=a["disparity_px"],
                        valid=a.get("valid"), noc_mask=a.get("noc_mask"), obj_map=a.get("obj_map"),
                        camera=_camera_from_array(a["camera"]), source_id=source_id,
                        meta={"dataset": "synth-cache", "path": str(path)})


def _render_to_cache(args: tuple[str, int, tuple[int, int], str, str]) -> str:
    mode, seed, size_wh, cache_dir, rig = args
    path = scene_cache_path(Path(cache_dir), mode, seed, size_wh, rig)
    if not path.is_file():
        write_scene_npz(path, render_sample(mode, seed, size_wh, rig))
    return str(path)


def render_cache(cache_dir: Path, mode: str, seeds: Sequence[int], size_wh: tuple[int, int],
                 workers: int | None = None, progress: bool = True, rig: str = "kitti") -> list[Path]:
    """Render the missing scenes of ``seeds`` into ``cache_dir`` (one npz each), in parallel.

    workers: processes (default: the CPU count). Spawned, not forked, so the parent's torch
    thread pool is not inherited half-initialised.
    """
    from tqdm import tqdm

    todo = [s for s in seeds if not scene_cache_path(cache_dir, mode, s, size_wh, rig).is_file()]
    if todo:
        workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
        jobs = [(mode, s, tuple(size_wh), str(cache_dir), rig) for s in todo]
        bar = tqdm(total=len(todo), desc=f"render {mode} {size_wh[0]}x{size_wh[1]}", unit="scene",
                   disable=not progress)
        if workers == 1:
            for job in jobs:
                _render_to_cache(job)
                bar.update(1)
        else:
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                for _ in pool.map(_render_to_cache, jobs, chunksize=4):
                    bar.update(1)
        bar.close()
    return [scene_cache_path(cache_dir, mode, s, size_wh, rig) for s in seeds]


class SynthSource:
    """SVS-Synth scenes ``first_seed .. first_seed + num - 1`` as StereoSamples.

    With ``cache_dir`` each scene is read from (or rendered once into) its npz; without it
    every access renders (the CPU cost sits in the DataLoader workers).
    """

    def __init__(self, mode: str, num: int, size_wh: tuple[int, int], first_seed: int = 0,
                 cache_dir: Path | None = None, rig: str = "kitti"):
        if mode not in ("driving", "flying"):
            raise SVSError(f"SVS-Synth mode must be driving or flying, got {mode!r}")
        if num < 1:
            raise SVSError(f"SVS-Synth: need at least one scene, got {num}")
        if rig not in ("kitti", "varied"):
            raise SVSError(f"SVS-Synth rig must be kitti or varied, got {rig!r}")
        self.mode, self.num, self.size_wh, self.first_seed = mode, num, tuple(size_wh), first_seed
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.rig = rig
        tag = "" if rig == "kitti" else f"-{rig}"
        self.ids = [f"synth-{mode}{tag}/{first_seed + i}" for i in range(num)]

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, index: int) -> StereoSample:
        if not 0 <= index < self.num:
            raise IndexError(index)
        seed = self.first_seed + index
        if self.cache_dir is None:
            return render_sample(self.mode, seed, self.size_wh, self.rig)
        path = scene_cache_path(self.cache_dir, self.mode, seed, self.size_wh, self.rig)
        if not path.is_file():
            write_scene_npz(path, render_sample(self.mode, seed, self.size_wh, self.rig))
        return read_scene_npz(path, self.ids[index])

    def prerender(self, workers: int | None = None, progress: bool = True) -> None:
        if self.cache_dir is not None:
            render_cache(self.cache_dir, self.mode, range(self.first_seed, self.first_seed + self.num),
                         self.size_wh, workers, progress, self.rig)


class SubsetSource:
    """Some indices of a source (keeps ``.ids``)."""

    def __init__(self, source, indices: Sequence[int]):
        self.source, self.indices = source, list(indices)
        self.ids = [source.ids[i] for i in self.indices]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> StereoSample:
        return self.source[self.indices[index]]


# ----------------------------------------------------------------------------- disk readers


def _kitti_raw_train_split(root: Path) -> Path | None:
    for name in ("eigen_train_files.txt", "train_files.txt", "splits/eigen_train_files.txt"):
        if (root / name).is_file():
            return root / name
    return None


def open_kitti_raw_train(root: Path, gt_depth: str = "velo-x"):
    """KITTI raw training frames: the Eigen train list in ROOT when present, else every
    frame under ROOT, less every Eigen test frame (the packaged 697 and those of ROOT's own
    ``eigen_test_files.txt`` or ``splits/eigen_test_files.txt``), matched by drive and frame
    index, so a hand-made train list cannot leak test frames either.
    gt_depth: the LiDAR depth axis (``velo-x`` | ``cam-z``) of both the depth and the
    disparity (f B / depth) the networks train on."""
    from svs_model.data.eigen_split import check_not_all_test, eigen_test_frames, keep_indices
    from svs_model.data.kitti_raw import KittiRawDataset

    split = _kitti_raw_train_split(root)
    ds = KittiRawDataset(root, split, gt_depth=gt_depth)
    keep = keep_indices([a for a, _ in ds.pairs], eigen_test_frames(root))
    check_not_all_test(len(keep), len(ds), str(split or root))
    return ds if len(keep) == len(ds) else SubsetSource(ds, keep)


class ConcatSource:
    """Several sources as one index space (``.ids`` concatenated); ``repeats[i]`` lists
    source i that many times, which sets the mix of real and synthetic batches."""

    def __init__(self, sources: Sequence, repeats: Sequence[int] | None = None):
        repeats = list(repeats) if repeats is not None else [1] * len(sources)
        self.parts = [(src, r) for src, r in zip(sources, repeats, strict=True) if r > 0 and len(src)]
        if not self.parts:
            raise SVSError("mixed training data: every source is empty")
        self.ids = [i for src, r in self.parts for _ in range(r) for i in src.ids]
        self.sources = [src for src, _ in self.parts]

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: int) -> StereoSample:
        if not 0 <= index < len(self):
            raise IndexError(index)
        for src, r in self.parts:
            if index < r * len(src):
                return src[index % len(src)]
            index -= r * len(src)
        raise IndexError(index)


def sample_nbytes(s: StereoSample) -> int:
    """Bytes held by a sample's arrays."""
    return sum(a.nbytes for a in vars(s).values() if isinstance(a, np.ndarray))


class MemoryCachedSource:
    """A source whose samples are kept in memory after their first read, up to
    ``budget_bytes`` (then the rest are read from disk each time). Decoding two PNGs and
    the labels' (a teacher's two maps, their left-right check, ground truth) costs ~0.1-0.2 s
    a pair on one core, more than a training step's compute; a few hundred real pairs fit
    in a few GB. Samples handed out are shared: consumers must not write into their arrays
    (the augmentations make new ones)."""

    def __init__(self, source, budget_bytes: int):
        self.source, self.budget_bytes = source, int(budget_bytes)
        self.ids = list(source.ids)
        self._cache: dict[int, StereoSample] = {}
        self.cached_bytes = 0

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> StereoSample:
        hit = self._cache.get(index)
        if hit is not None:
            return hit
        s = self.source[index]
        size = sample_nbytes(s)
        if self.cached_bytes + size <= self.budget_bytes:
            self._cache[index] = s
            self.cached_bytes += size
        return s


def real_roots(root) -> list[Path]:
    """``--root`` of ``--data real-pairs``: one folder or several."""
    roots = [root] if isinstance(root, (str, os.PathLike)) else list(root or [])
    if not roots:
        raise SVSError("--data real-pairs needs --root DIR (one or more folders of rectified pairs)")
    return [Path(r) for r in roots]


class FlipSwapSource:
    """A source of pairs twice over: index ``i < n`` is pair i, ``i >= n`` is pair i - n
    mirrored with its views swapped (monodepth's flip-and-swap): the mirrored right view
    becomes a left view, so a real pair trains the stereo network on both of its views.
    Ground truth is dropped from the mirrored copies (proxy labels are made for them anew)."""

    def __init__(self, source):
        self.source = source
        self.ids = [*source.ids, *(f"{i}/flip-swap" for i in source.ids)]

    def __len__(self) -> int:
        return 2 * len(self.source)

    def __getitem__(self, index: int) -> StereoSample:
        n = len(self.source)
        if not 0 <= index < 2 * n:
            raise IndexError(index)
        return self.source[index] if index < n else flip_swap(self.source[index - n])


def sqrt_balanced_indices(groups: Sequence[str]) -> list[int]:
    """Indices 0..n-1, those of group g listed round(sqrt(n_max / n_g)) times, where n_g is
    the group's size and n_max the largest group's: square-root resampling, so that one long
    sequence does not drown the few pairs of other rigs, nor do single pairs dominate."""
    sizes = Counter(groups)
    n_max = max(sizes.values(), default=0)
    return [i for i, g in enumerate(groups) for _ in range(max(1, round((n_max / sizes[g]) ** 0.5)))]


def open_real_pairs(root, split: str, labels: bool, cache_dir: Path | None, flip: bool = False,
                    balance: bool = False, teacher: Path | None = None, known_camera: bool = False,
                    hold_out: tuple[str, ...] = (), memory_cache_gb: float = 0.0):
    """Real rectified pairs (train / val frame ranges). With ``labels`` (the SMN and e2e
    stages) each pair gets the teacher's dense labels when ``teacher`` has them
    (``TeacherLabelledSource``), else SGBM proxies; ``flip`` adds each pair's flip-and-swap
    copy (its labels from the teacher's right-view map, or its own proxies); ``balance``
    resamples the sequences by ``sqrt_balanced_indices``; ``known_camera`` keeps only pairs
    whose camera is known (``has_known_camera``: the mono stages); ``hold_out``: frame ranges
    held out instead of each sequence's last frames (``FrameRange``); ``memory_cache_gb``:
    keep up to that many GB of decoded, labelled pairs in memory (``MemoryCachedSource``)."""
    from svs_model.data.real_pairs import RealPairsDataset

    # a recipe's range may name a folder this run does not train on (its other sets still hold out)
    pairs = ds = RealPairsDataset(real_roots(root), split=split, known_camera=known_camera, hold_out=hold_out,
                                  strict_hold_out=False)
    if teacher is not None:
        from svs_model.data.teacher_labels import TeacherLabelledSource

        ds = TeacherLabelledSource(pairs, teacher)
    if memory_cache_gb > 0:
        ds = MemoryCachedSource(ds, int(memory_cache_gb * 2**30))
    if balance:
        ds = SubsetSource(ds, sqrt_balanced_indices(pairs.sequences))
    if flip:
        ds = FlipSwapSource(ds)
    if not labels:
        return ds
    from svs_model.data.proxy_labels import ProxyLabelledSource

    return ProxyLabelledSource(ds, cache_dir)


def open_source(data: str, root: str | os.PathLike | None, size_wh: tuple[int, int], num_scenes: int = 200,
                gt_depth: str = "velo-x"):
    """The training samples of ``--data`` (SVS-Synth renders at ``size_wh``; ROOT is then the
    scene cache, optional)."""
    if data in SYNTH_MODES:
        check_train_seeds(0, num_scenes)
        return SynthSource(SYNTH_MODES[data], num_scenes, size_wh, 0, Path(root) if root else None)
    if root is None:
        raise SVSError(f"--data {data} needs --root DIR (the dataset folder)")
    root = Path(root)
    if not root.is_dir():
        raise SVSError(f"{root}: --root folder not found")
    if data == "kitti-raw":
        return open_kitti_raw_train(root, gt_depth)
    if data == "kitti2015":
        from svs_model.data.kitti_stereo import KittiStereoDataset

        return KittiStereoDataset(root, gt_depth=gt_depth)
    if data == "sceneflow":
        from svs_model.data.sceneflow import SceneFlowDataset

        return SceneFlowDataset(root)
    raise SVSError(f"unknown --data {data!r}; choose one of synth-driving, synth-flying, kitti-raw, "
                   "kitti2015, sceneflow")


def open_val_source(data: str, train_source, root, size_wh: tuple[int, int], num: int):
    """(train source, held-out source, truly held out?). At most a quarter of the training set
    size is held out. SVS-Synth holds out other scenes (seeds from VAL_SEED_OFFSET); a disk
    dataset its last samples (too small a set validates on its training samples)."""
    held = min(num, len(train_source) // 4)
    if data in SYNTH_MODES:
        cache = Path(root) if root else None
        return train_source, SynthSource(SYNTH_MODES[data], max(1, held), size_wh, VAL_SEED_OFFSET, cache), True
    n = len(train_source)
    if held < 1:
        return train_source, train_source, False
    return SubsetSource(train_source, range(n - held)), SubsetSource(train_source, range(n - held, n)), True


# ----------------------------------------------------------------------------- tensors


def image_tensor(img: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255.0)


def disparity_tensors(sample: StereoSample) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, H, W) float32 disparity px (0 = none) and (1, H, W) bool valid."""
    if sample.disparity_px is None:
        raise SVSError(f"{sample.source_id or 'sample'}: no ground-truth disparity for SMN training")
    disp = np.nan_to_num(sample.disparity_px.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    valid = np.isfinite(sample.disparity_px) if sample.valid is None else sample.valid.astype(bool)
    return torch.from_numpy(disp)[None], torch.from_numpy(np.ascontiguousarray(valid))[None]


def _vsn_base_scale(src_w: int, out_w: int) -> float:
    """The paper's 1/1.9 (1242 -> ~654 for a 640 crop), for a source of any width."""
    return PAPER_VSN_BASE_SCALE * (KITTI_SIZE_WH[0] / PAPER_VSN_WH[0]) * out_w / src_w


def _e2e_base_scale(src_w: int, out_w: int) -> float:
    """The paper's 1.0 for 1242 -> 1280-wide crops, for a source of any width."""
    return (out_w / PAPER_E2E_WH[0]) * (KITTI_SIZE_WH[0] / src_w)


def stereo_sample(source, key: Key, what: str) -> tuple[StereoSample, np.random.Generator | None]:
    """The sample a sampler key names, and its augmentation RNG (None: no augmentation)."""
    index, rng = key_rng(key)
    s = source[index]
    if s.right is None:
        raise SVSError(f"{s.source_id or index}: {what} needs a right view")
    return s, rng


def canonical_view(s: StereoSample, rng: np.random.Generator | None, canonical: Camera,
                   fov_crop: float = 0.0, photometric: float = 0.0) -> StereoSample:
    """A sample seen through the canonical camera (``svs_model.canonical``). Augmented
    (``rng``): with probability ``fov_crop`` a random window of 50-100 % of each side is cut
    from the photo first, with its own intrinsics, as a narrower camera would see it (then
    padded around in the frame); photometric changes of ``photometric`` strength."""
    from svs_model.canonical import canonical_sample

    if rng is not None and fov_crop > 0 and rng.random() < fov_crop:
        w, h = s.size_wh
        s = random_crop(s, rng, max(32, int(w * rng.uniform(0.5, 1.0))), max(32, int(h * rng.uniform(0.5, 1.0))))
    s = canonical_sample(s, canonical)
    if rng is not None and photometric > 0:
        cov = s.meta["coverage"]
        s = photometric_augment(s, rng, strength=photometric)
        s.left[~cov], s.right[~cov] = 0, 0  # the padding stays black, as at inference
    return s


def canonical_tensors(s: StereoSample, size_wh: tuple[int, int]) -> dict:
    """A canonical sample's labels at ``size_wh``: disparity (1, h, w) px of that size for
    the canonical baseline (the pair's own divided by its baseline ratio), valid (1, h, w),
    coverage (1, h, w) bool, baseline_ratio () = pair baseline / canonical baseline."""
    from svs_model.canonical import CANONICAL_BASELINE_M

    ratio = float(s.camera.baseline_m) / CANONICAL_BASELINE_M
    if s.size_wh != tuple(size_wh):
        s = resize_sample(replace(s, right=None, disparity_right_px=None), *size_wh)
    cov = resize_nearest(s.meta["coverage"], *size_wh)
    if s.disparity_px is None:
        disp = torch.zeros(1, size_wh[1], size_wh[0])
        valid = torch.zeros(1, size_wh[1], size_wh[0], dtype=torch.bool)
    else:
        disp, valid = disparity_tensors(s)
        disp = disp / ratio
    return {"disparity": disp, "valid": valid & torch.from_numpy(cov)[None],
            "coverage": torch.from_numpy(np.ascontiguousarray(cov))[None],
            "baseline_ratio": torch.tensor(ratio, dtype=torch.float32)}


class VSNTrainSet(Dataset):
    """VSN stage: {"left", "right"} (3, h, w) float in [0, 1] at the VSN size (docs/method.md, "Training")."""

    def __init__(self, source, vsn_wh: tuple[int, int], crop_jitter: float = 0.0,
                 canonical: Camera | None = None, fov_crop: float = 0.0, photometric: float = 0.0):
        self.source, self.vsn_wh, self.crop_jitter = source, tuple(vsn_wh), crop_jitter
        # canonical: the canonical camera at the SMN size; the VSN sees its frame downscaled,
        # plus labels, coverage and baseline ratio (``canonical_tensors``)
        self.canonical, self.fov_crop, self.photometric = canonical, fov_crop, photometric

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, key: Key) -> dict:
        s, rng = stereo_sample(self.source, key, "VSN training")
        if self.canonical is not None:
            s = canonical_view(s, rng, self.canonical, self.fov_crop, self.photometric)
            # one resize to the VSN size for both the views and the labels
            small = resize_sample(replace(s, depth_m=None, noc_mask=None, obj_map=None, disparity_right_px=None),
                                  *self.vsn_wh)
            return {"left": image_tensor(small.left), "right": image_tensor(small.right),
                    **canonical_tensors(small, self.vsn_wh)}
        if rng is None:
            s = resize_sample(s, *self.vsn_wh)
        else:
            s = vsn_augment(s, rng, out_wh=self.vsn_wh, base_scale=_vsn_base_scale(s.size_wh[0], self.vsn_wh[0]),
                            crop_jitter=self.crop_jitter)
        return {"left": image_tensor(s.left), "right": image_tensor(s.right)}


class _CanonicalFrames:
    """A source's samples seen through the canonical camera (``canonical_view``, no augmentation)."""

    def __init__(self, source, canonical: Camera):
        self.source, self.canonical, self.ids = source, canonical, list(source.ids)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> StereoSample:
        s = self.source[index]
        return s if s.right is None else canonical_view(s, None, self.canonical)


class SMNTrainSet(Dataset):
    """SMN stage: {"left", "right"} (3, H, W) in [0, 1], {"disparity"} (1, H, W) px,
    {"valid"} (1, H, W) bool, at the SMN size.

    fit: resize the frame so it just covers the crop first (KITTI, SVS-Synth: the SMN then
    sees the field of view it sees at test time); False keeps the native scale and crops
    (DispNet's Scene Flow crops).
    """

    def __init__(self, source, smn_wh: tuple[int, int], fit: bool = True,
                 crop_wh: tuple[int, int] | None = None, photometric: float = 0.0,
                 canonical: Camera | None = None, cache_bytes: int = 0):
        self.source, self.smn_wh, self.fit = source, tuple(smn_wh), fit
        # canonical: the frame before cropping is the same at every epoch; keep up to
        # cache_bytes of them (the warp costs more than the step's crop and colour changes)
        self._frames = MemoryCachedSource(_CanonicalFrames(source, canonical), cache_bytes) \
            if canonical is not None and cache_bytes > 0 else None
        self.canonical = canonical  # the canonical camera at the SMN size (then crops of its frame)
        # crop_wh: train on random crops of the SMN-size frame (fully convolutional: the
        # same disparity scale as at test time, more steps per minute).
        self.crop_wh = tuple(crop_wh) if crop_wh else self.smn_wh
        self.photometric = photometric

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, key: Key) -> dict:
        if self._frames is not None:
            s, rng = stereo_sample(self._frames, key, "SMN training")
        else:
            s, rng = stereo_sample(self.source, key, "SMN training")
        w, h = s.size_wh
        if self.canonical is not None:
            if self._frames is None:
                s = canonical_view(s, None, self.canonical)
            if rng is not None:
                s = random_crop(s, rng, *self.crop_wh)
                if self.photometric > 0:
                    s = photometric_augment(s, rng, strength=self.photometric)
        elif rng is None:
            s = resize_sample(s, *self.smn_wh)
        else:
            scale = max(self.smn_wh[0] / w, self.smn_wh[1] / h) if self.fit else 1.0
            s = smn_augment(s, rng, out_wh=self.crop_wh, scale=scale)
            if self.photometric > 0:
                s = photometric_augment(s, rng, strength=self.photometric)
        disp, valid = disparity_tensors(s)
        return {"left": image_tensor(s.left), "right": image_tensor(s.right), "disparity": disp, "valid": valid,
                "exact_gt": torch.tensor(s.meta.get("gt") != "sgbm-proxy")}


class E2ETrainSet(Dataset):
    """e2e stage (paper Sec. 3.4): the SMN-size crop and its 2x downscale for the VSN.

    Returns left_smn (3, H, W), left_vsn / right_vsn (3, h, w) in [0, 1] (right_vsn is the
    VSN loss target), disparity (1, H, W) px of the SMN input, valid (1, H, W) bool.
    """

    def __init__(self, source, vsn_wh: tuple[int, int], smn_wh: tuple[int, int], crop_jitter: float = 0.0,
                 canonical: Camera | None = None, fov_crop: float = 0.0, photometric: float = 0.0):
        self.source, self.vsn_wh, self.smn_wh = source, tuple(vsn_wh), tuple(smn_wh)
        self.crop_jitter = crop_jitter
        self.canonical, self.fov_crop, self.photometric = canonical, fov_crop, photometric

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, key: Key) -> dict:
        s, rng = stereo_sample(self.source, key, "end-to-end training")
        if self.canonical is not None:
            # SMN-size labels for the canonical baseline: the SMN matches the synthetic view
            s = canonical_view(s, rng, self.canonical, self.fov_crop, self.photometric)
            labels = canonical_tensors(s, self.smn_wh)
            small = resize_sample(replace(s, disparity_px=None, valid=None, depth_m=None, noc_mask=None,
                                          obj_map=None, disparity_right_px=None), *self.vsn_wh)
            return {"left_smn": image_tensor(s.left), "right_smn": image_tensor(s.right),
                    "left_vsn": image_tensor(small.left), "right_vsn": image_tensor(small.right),
                    "coverage_vsn": torch.from_numpy(resize_nearest(s.meta["coverage"], *self.vsn_wh))[None],
                    **labels}
        if rng is None:
            s = resize_sample(s, *self.smn_wh)
        else:
            s = e2e_augment(s, rng, out_wh=self.smn_wh, base_scale=_e2e_base_scale(s.size_wh[0], self.smn_wh[0]),
                            crop_jitter=self.crop_jitter)
        small = resize_sample(replace(s, disparity_px=None, valid=None, depth_m=None, noc_mask=None,
                                      obj_map=None), *self.vsn_wh)
        disp, valid = disparity_tensors(s)
        return {"left_smn": image_tensor(s.left), "right_smn": image_tensor(s.right),
                "left_vsn": image_tensor(small.left), "right_vsn": image_tensor(small.right),
                "disparity": disp, "valid": valid}


def stage_dataset(stage: str, source, vsn_wh: tuple[int, int], smn_wh: tuple[int, int], data: str,
                  crop_wh: tuple[int, int] | None = None, photometric: float = 0.0,
                  crop_jitter: float = 0.0, canonical: Camera | None = None, fov_crop: float = 0.0,
                  memory_cache_gb: float = 0.0) -> Dataset:
    """The torch Dataset of ``stage``. canonical: the canonical camera at the SMN size for a
    canonical preset (None: the whole-frame resize of the other presets)."""
    if stage == "vsn":
        return VSNTrainSet(source, vsn_wh, crop_jitter, canonical, fov_crop, photometric)
    if stage == "smn":
        return SMNTrainSet(source, smn_wh, fit=data != "sceneflow", crop_wh=crop_wh, photometric=photometric,
                           canonical=canonical, cache_bytes=int(memory_cache_gb * 2**30))
    if stage == "e2e":
        return E2ETrainSet(source, vsn_wh, smn_wh, crop_jitter, canonical, fov_crop, photometric)
    raise SVSError(f"unknown stage {stage!r}; choose vsn, smn or e2e")
