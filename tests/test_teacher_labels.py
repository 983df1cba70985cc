"""Teacher labels (``svs_model.data.teacher_labels``): file lookup, the left-right check,
flip-and-swap from the right-view map, and the SGBM fallback, on pairs made here."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from svs_model.data.augment import flip_swap, resize_sample
from svs_model.data.real_pairs import RealPairsDataset
from svs_model.data.teacher_labels import TeacherLabelledSource, teacher_files, teacher_labels
from svs_model.errors import SVSError
from svs_model.io_utils import write_kitti_disparity
from svs_model.train.datasets import open_real_pairs

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
W, H, D = 96, 48, 6


def _pair(root: Path, name: str, seed: int) -> Path:
    """A fronto-parallel textured pair at constant disparity D: left(x) = right(x - D)."""
    rng = np.random.default_rng(seed)
    wide = rng.integers(0, 255, (H, W + D, 3), dtype=np.uint8)
    wide = cv2.GaussianBlur(wide, (3, 3), 0)
    left, right = wide[:, :W], wide[:, D:]
    for folder, img in (("image_2", left), ("image_3", right)):
        (root / "seq" / folder).mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "seq" / folder / f"{name}.png"), img[..., ::-1])
    return root / "seq" / "image_2" / f"{name}.png"


def _teacher_maps(teacher: Path, name: str, occluded: tuple[slice, slice] | None = None) -> None:
    """Left / right maps at disparity D; ``occluded``: a left patch where the right map
    says something else (the left-right check must drop it)."""
    folder = teacher / "data" / "seq" / "image_2"
    folder.mkdir(parents=True, exist_ok=True)
    disp_l = np.full((H, W), float(D), np.float32)
    disp_r = np.full((H, W), float(D), np.float32)
    disp_r[:, 30:34] = 2.5 * D  # the right view's pixels 30..33, seen by left pixels 36..39
    write_kitti_disparity(folder / f"{name}_disp_left.png", disp_l)
    write_kitti_disparity(folder / f"{name}_disp_right.png", disp_r)


def test_lookup_by_path_tail_and_left_right_check(tmp_path):
    left = _pair(tmp_path / "data", "000000_10", 0)
    teacher = tmp_path / "teacher"
    _teacher_maps(teacher, "000000_10")
    files = teacher_files(left, teacher)
    assert files == (teacher / "data/seq/image_2/000000_10_disp_left.png",
                     teacher / "data/seq/image_2/000000_10_disp_right.png")
    assert teacher_files(left.with_name("000001_10.png"), teacher) is None
    disp, valid, disp_right = teacher_labels(*files, (W, H))
    # left pixel x reads the right map at x - D: the bad right columns 30..33 <- left 36..39
    bad = np.zeros((H, W), bool)
    bad[:, 36:40] = True
    assert not valid[bad].any()
    assert valid[~bad & (np.arange(W) >= D)[None]].all()  # x < D falls off the right view
    assert (disp[valid] == D).all() and (disp[~valid] == 0).all()
    # seen from the right: right pixel x reads the left map at x + D; columns 30..33 disagree
    assert (disp_right[:, 30:34] == 0).all() and (disp_right[:, :W - D][:, 40:] == D).all()


def test_flip_swap_takes_the_right_view_map(tmp_path):
    _pair(tmp_path / "data", "000000_10", 0)
    teacher = tmp_path / "teacher"
    _teacher_maps(teacher, "000000_10")
    src = TeacherLabelledSource(RealPairsDataset(tmp_path / "data"), teacher)
    s = src[0]
    assert s.meta["gt"] == "teacher" and s.disparity_right_px is not None
    f = flip_swap(s)
    assert np.array_equal(f.disparity_px, s.disparity_right_px[:, ::-1])
    assert np.array_equal(f.valid, f.disparity_px > 0)
    # the mirrored pair is a pair again: new left(x) = new right(x - d) where labelled
    ys, xs = np.nonzero(f.valid & (np.arange(W) >= D)[None])
    d = f.disparity_px[ys, xs].astype(int)
    assert len(xs) > W * H // 2
    assert np.abs(f.left[ys, xs].astype(int) - f.right[ys, xs - d].astype(int)).max() == 0
    # resizing scales both maps with the width
    half = resize_sample(s, W // 2, H // 2)
    assert np.allclose(half.disparity_right_px[half.disparity_right_px > 0], D / 2)


def test_sgbm_is_the_fallback_for_pairs_without_teacher_files(tmp_path):
    _pair(tmp_path / "data", "000000_10", 0)
    _pair(tmp_path / "data", "000001_10", 1)
    teacher = tmp_path / "teacher"
    _teacher_maps(teacher, "000000_10")
    ds = open_real_pairs(tmp_path / "data", "all", True, tmp_path / "cache", flip=True, teacher=teacher)
    by_id = {ds.ids[i]: ds[i] for i in range(len(ds))}
    assert by_id["seq/000000_10"].meta["gt"] == "teacher"
    assert by_id["seq/000000_10/flip-swap"].meta["gt"] == "teacher"
    assert by_id["seq/000001_10"].meta["gt"] == "sgbm-proxy"
    assert by_id["seq/000001_10/flip-swap"].meta["gt"] == "sgbm-proxy"
    assert by_id["seq/000001_10"].disparity_px.shape == (H, W)
    assert by_id["seq/000001_10"].disparity_right_px is None


def test_teacher_errors(tmp_path):
    left = _pair(tmp_path / "data", "000000_10", 0)
    with pytest.raises(SVSError, match="not found"):
        TeacherLabelledSource(RealPairsDataset(tmp_path / "data"), tmp_path / "nowhere")
    folder = tmp_path / "teacher" / "seq" / "image_2"
    folder.mkdir(parents=True)
    write_kitti_disparity(folder / "000000_10_disp_left.png", np.ones((H // 2, W), np.float32))
    with pytest.raises(SVSError, match="teacher map is"):
        teacher_labels(*teacher_files(left, tmp_path / "teacher"), (W, H))


@pytest.mark.skipif(not (SHARED / "teacher" / "hitnet_eth3d").is_dir(), reason="shared teacher maps absent")
def test_every_shared_pair_has_teacher_labels():
    roots = [SHARED / "real-train", SHARED / "real-val"]
    ds = RealPairsDataset(roots)
    from svs_model.train.provenance import teacher_record

    src = TeacherLabelledSource(ds, SHARED / "teacher" / "hitnet_eth3d")
    record = teacher_record(SHARED / "teacher" / "hitnet_eth3d", roots)
    assert record["pairs_labelled"] == record["pairs_total"] == len(ds)
    s = src[ds.ids.index("karlsruhe_2010_03_09_drive_0023/images/I1_000050")]  # a Karlsruhe frame: dense and mostly consistent
    assert s.valid.mean() > 0.7 and s.disparity_right_px is not None
