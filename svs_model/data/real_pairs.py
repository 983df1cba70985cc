"""Plain folders of rectified stereo pairs without ground truth (``--data real-pairs``).

Every folder under each root that holds one of these layouts is a *sequence*:

| layout | left | right |
|---|---|---|
| Karlsruhe sequences | ``I1_NNNNNN.png`` | ``I2_NNNNNN.png`` (same folder) |
| KITTI raw | ``image_02/[data/]NAME`` | ``image_03/[data/]NAME`` |
| KITTI 2015 | ``image_2/NAME`` | ``image_3/NAME`` |
| KITTI 2012 | ``colored_0/NAME`` | ``colored_1/NAME`` |
| KITTI odometry (grey) | ``image_0/NAME`` | ``image_1/NAME`` |
| plain | ``left.png`` / ``left/NAME`` | ``right.png`` / ``right/NAME`` |

Grey images are replicated to three channels (``read_image_rgb``). The camera comes from a
``calib.txt`` / ``calib_cam_to_cam.txt`` / ``camera.json`` in the sequence folder or its
parent (Karlsruhe ``P1_roi``/``P2_roi`` or ``P1``/``P2``, KITTI ``P_rect_02``/``P2``), else
KITTI's default camera scaled to the image (``meta["camera_source"]`` says which).

Ground truth, where a KITTI 2015 training folder has it: a left image ``image_2/NAME`` with
``disp_occ_0/NAME`` beside its folder carries that sparse disparity (and ``obj_map/NAME``,
the foreground mask of D1-fg) as ``disparity_px`` / ``valid`` (``meta["gt"] = "kitti"``).

The held-out split is by frame range inside each sequence (its last frames, or an explicit
``hold_out`` range such as ``kitti2015_train:000107-000149``), never at random: neighbouring
frames of one drive are near-duplicates.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.camera import KITTI_SIZE_WH, Camera, kitti_default_camera
from svs_model.data.calib import camera_from_calib
from svs_model.data.checks import check_index, read_rectified_pair
from svs_model.data.eigen_split import eigen_test_frames, frame_of
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp")
# (left folder, right folder) pairs of the KITTI-style layouts, checked in this order.
FOLDER_PAIRS = (("image_02", "image_03"), ("image_2", "image_3"), ("colored_0", "colored_1"),
                ("image_0", "image_1"), ("left", "right"))
KARLSRUHE_LEFT = re.compile(r"^I1_(\d+)\.(png|jpg)$", re.I)


@dataclass(frozen=True)
class PairPaths:
    """One pair on disk: left / right image paths and the sequence it belongs to."""

    left: Path
    right: Path
    sequence: str


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def _pairs_in(folder: Path, sequence: str) -> list[PairPaths]:
    """Pairs of ``folder`` itself (one layout), [] when it holds none. A left image whose
    right view is missing is an error naming the file."""
    def match(lefts: list[Path], right_of) -> list[PairPaths]:
        out = []
        for left in lefts:
            right = right_of(left)
            if not right.is_file():
                raise SVSError(f"{left}: right view {right} is missing")
            out.append(PairPaths(left, right, sequence))
        return out

    names = {p.name for p in folder.iterdir()}
    karlsruhe = [p for p in _images(folder) if KARLSRUHE_LEFT.match(p.name)]
    if karlsruhe:
        return match(karlsruhe, lambda p: p.with_name("I2_" + p.name[3:]))
    for lname, rname in FOLDER_PAIRS:
        ldir, rdir = folder / lname, folder / rname
        if ldir.is_dir():
            if not rdir.is_dir():
                raise SVSError(f"{ldir}: the right-view folder {rdir} is missing")
            if (ldir / "data").is_dir():
                ldir, rdir = ldir / "data", rdir / "data"
            return match(_images(ldir), lambda p, rdir=rdir: rdir / p.name)
    for suffix in IMAGE_SUFFIXES:
        if f"left{suffix}" in names:
            return match([folder / f"left{suffix}"], lambda p: p.with_name("right" + p.suffix))
    return []


def discover_pairs(root: str | os.PathLike) -> list[PairPaths]:
    """Every pair under ``root`` (recursively), sorted by sequence then frame name."""
    root = Path(root)
    if not root.is_dir():
        raise SVSError(f"{root}: real-pairs folder not found")
    pairs: list[PairPaths] = []
    taken: set[Path] = set()
    for folder in sorted([root, *(p for p in root.rglob("*") if p.is_dir())]):
        if any(t in folder.parents for t in taken):
            continue  # the image folders of a layout already read
        found = _pairs_in(folder, folder.relative_to(root).as_posix() if folder != root else root.name)
        if found:
            pairs += found
            taken.add(folder)
    if not pairs:
        raise SVSError(f"{root}: no stereo pairs found (expected I1_/I2_, image_02/image_03, "
                       "image_2/image_3, colored_0/colored_1, left/right)")
    return pairs


def check_pair_files(pairs: list[PairPaths]) -> None:
    """Every pair's two headers and file ends (``check_image_file``: no pixels decoded) and
    the two sizes agree, before training starts: a corrupt pair among good ones would
    otherwise be found only when first sampled, perhaps hours in."""
    from svs_model.io_utils import check_image_file

    for p in pairs:
        left = check_image_file(p.left)
        right = check_image_file(p.right)
        if right != left:
            raise SVSError(f"{p.right}: size {right[0]}x{right[1]} differs from the left image "
                           f"{p.left.name} {left[0]}x{left[1]}")


def _calib_file(folder: Path) -> Path | None:
    for base in (folder, folder.parent):
        for name in ("calib.txt", "calib_cam_to_cam.txt", "camera.json"):
            if (base / name).is_file():
                return base / name
    return None


class ShortSequencesError(SVSError):
    """The ``val`` split is empty only because every sequence is too short to give one."""


KITTI_ASPECT_TOLERANCE = 0.05  # KITTI 2012 / 2015 / raw frames: 1224-1242 x 370-376 px


def has_known_camera(pair: PairPaths) -> bool:
    """Whether the pair's camera is known: a calibration file beside it, or KITTI's frame
    shape (then KITTI's default camera is right within a few per cent). A mono network
    learns disparity for a focal length and baseline, so pairs of unknown rigs cannot teach
    it (``known_camera`` stages leave them out)."""
    folder = pair.left.parent
    if _calib_file(folder) or (folder.name == "data" and _calib_file(folder.parent)):
        return True
    from svs_model.io_utils import image_header_size

    size = image_header_size(pair.left)
    kitti = KITTI_SIZE_WH[0] / KITTI_SIZE_WH[1]
    return size is not None and abs(size[0] / size[1] - kitti) <= KITTI_ASPECT_TOLERANCE * kitti


GT_FOLDERS = {"image_2": ("disp_occ_0", "obj_map")}  # left folder -> (disparity, foreground mask)


def gt_files(left: Path) -> tuple[Path, Path | None] | None:
    """(disparity PNG, foreground-mask PNG or None) of a left image that has ground truth."""
    folders = GT_FOLDERS.get(left.parent.name)
    if folders is None:
        return None
    disp = left.parent.parent / folders[0] / left.name
    if not disp.is_file():
        return None
    obj = left.parent.parent / folders[1] / left.name
    return disp, (obj if obj.is_file() else None)


@dataclass(frozen=True)
class FrameRange:
    """Frames ``first``..``last`` (by the number in the file name, inclusive) of every
    sequence whose folder path ends with ``sequence``: ``kitti2015_train:000107-000149``."""

    sequence: str
    first: int
    last: int

    @classmethod
    def parse(cls, spec: str) -> FrameRange:
        m = re.fullmatch(r"\s*([^:]+):(\d+)-(\d+)\s*", spec)
        if not m or int(m.group(2)) > int(m.group(3)):
            raise SVSError(f"hold-out range {spec!r} must read SEQUENCE:FIRST-LAST with FIRST <= LAST "
                           "(e.g. kitti2015_train:000107-000149)")
        return cls(m.group(1).strip("/"), int(m.group(2)), int(m.group(3)))

    def applies_to(self, sequence: str) -> bool:
        """Whether ``sequence`` (``<root name>/<folder>``) ends with the range's folder path,
        or lies under it."""
        parts, want = sequence.split("/"), self.sequence.split("/")
        return parts[-len(want):] == want or sequence.startswith(self.sequence + "/")

    def holds(self, left: Path) -> bool:
        m = re.search(r"(\d+)", left.stem)
        return m is not None and self.first <= int(m.group(1)) <= self.last

    def __str__(self) -> str:
        return f"{self.sequence}:{self.first:06d}-{self.last:06d}"


class RealPairsDataset:
    """Rectified pairs under one or more roots, as ``StereoSample`` without ground truth.

    Args:
        roots: folders searched recursively (see the module docstring for the layouts).
        split: ``"all"``, ``"train"`` or ``"val"``: ``val`` is the last ``val_fraction``
            of every sequence with at least ``min_val_sequence`` frames (frame range, not
            random), ``train`` the rest.
        known_camera: keep only pairs whose camera is known (``has_known_camera``).
        hold_out: frame ranges held out instead of the last ``val_fraction`` in the
            sequences they apply to (``FrameRange``, or its ``SEQ:FIRST-LAST`` text);
            with ``strict_hold_out`` a range that names no sequence here is an error.
    """

    def __init__(self, roots: str | os.PathLike | list, split: str = "all", val_fraction: float = 0.15,
                 min_val_sequence: int = 8, known_camera: bool = False,
                 hold_out: tuple[FrameRange | str, ...] = (), strict_hold_out: bool = True):
        if split not in ("all", "train", "val"):
            raise SVSError(f"real pairs: split must be all, train or val, got {split!r}")
        roots = [roots] if isinstance(roots, (str, os.PathLike)) else list(roots)
        by_seq: dict[str, list[PairPaths]] = {}
        test = eigen_test_frames()
        for root in roots:
            for p in discover_pairs(root):
                # never a KITTI Eigen test frame (eigen_split); with known_camera, known rigs only
                if frame_of(p.left) not in test and (not known_camera or has_known_camera(p)):
                    by_seq.setdefault(f"{Path(root).name}/{p.sequence}", []).append(p)
        self.pairs: list[PairPaths] = []
        self.sequences: list[str] = []  # "<root name>/<sequence>" of each pair
        ranges = [r if isinstance(r, FrameRange) else FrameRange.parse(r) for r in hold_out]
        used = set()
        for seq in sorted(by_seq):
            frames = by_seq[seq]
            mine = [r for r in ranges if r.applies_to(seq)]
            if mine:
                used.update(mine)
                val = [p for p in frames if any(r.holds(p.left) for r in mine)]
                train = [p for p in frames if p not in val]
            else:
                n_val = int(round(len(frames) * val_fraction)) if len(frames) >= min_val_sequence else 0
                train, val = frames[:len(frames) - n_val], frames[len(frames) - n_val:]
            chosen = {"all": frames, "train": train, "val": val}[split]
            self.pairs += chosen
            self.sequences += [seq] * len(chosen)
        unused = [str(r) for r in ranges if r not in used]
        if unused and strict_hold_out:
            raise SVSError(f"hold-out range {', '.join(unused)} names no sequence under "
                           f"{', '.join(map(str, roots))}")
        if not self.pairs:
            why = ""
            if split == "val" and by_seq:
                longest = max(len(frames) for frames in by_seq.values())
                why = (f": only sequences of at least {min_val_sequence} frames give val frames (their "
                       f"last {val_fraction:.0%}), and the longest here has {longest}")
            if known_camera:
                why += " (only pairs with a calibration file or KITTI's frame shape count here)"
            error = ShortSequencesError if split == "val" and by_seq else SVSError
            raise error(f"real pairs: the {split!r} split of {', '.join(map(str, roots))} is empty{why}")
        check_pair_files(self.pairs)
        self.ids = [f"{p.sequence}/{p.left.stem}" for p in self.pairs]
        self._cameras: dict[tuple[Path, int, int], tuple[Camera, str]] = {}

    def __len__(self) -> int:
        return len(self.pairs)

    def camera(self, index: int, width: int, height: int) -> tuple[Camera, str]:
        """(camera, where it came from) of pair ``index`` at ``width`` x ``height``."""
        folder = self.pairs[index].left.parent
        key = (folder, width, height)
        if key not in self._cameras:
            calib = _calib_file(folder) or (_calib_file(folder.parent) if folder.name == "data" else None)
            if calib is not None:
                self._cameras[key] = (camera_from_calib(calib, width, height), str(calib))
            else:
                self._cameras[key] = (kitti_default_camera(width, height), "kitti-default")
        return self._cameras[key]

    def __getitem__(self, index: int) -> StereoSample:
        index = check_index(index, len(self))
        p = self.pairs[index]
        left, right = read_rectified_pair(p.left, p.right)
        h, w = left.shape[:2]
        camera, camera_source = self.camera(index, w, h)
        sample = StereoSample(left=left, right=right, camera=camera, source_id=self.ids[index],
                              meta={"dataset": "real-pairs", "left_path": str(p.left),
                                    "right_path": str(p.right), "camera_source": camera_source})
        gt = gt_files(p.left)
        if gt is not None:
            from svs_model.data.kitti_stereo import read_obj_map
            from svs_model.io_utils import read_kitti_disparity

            disp, valid = read_kitti_disparity(gt[0])
            if disp.shape != (h, w):
                raise SVSError(f"{gt[0]}: ground truth is {disp.shape[1]}x{disp.shape[0]}, the image {w}x{h}")
            sample.disparity_px, sample.valid = np.where(valid, disp, 0).astype(np.float32), valid
            if gt[1] is not None:
                sample.obj_map = read_obj_map(gt[1], w, h)
            sample.meta.update(gt="kitti", gt_file=str(gt[0]))
        return sample
