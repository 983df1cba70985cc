"""Plain rectified pair folders (``--data real-pairs``): layouts, cameras, splits, errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from svs_model.data.calib import camera_from_calib
from svs_model.data.real_pairs import RealPairsDataset, discover_pairs
from svs_model.errors import SVSError

REAL_TRAIN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real-train"


def _png(path: Path, w: int = 64, h: int = 40, grey: bool = False, value: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(value)
    img = rng.integers(0, 255, (h, w) if grey else (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(path), img)


def _layouts(root: Path) -> None:
    for i in range(10):
        _png(root / "karlsruhe" / "images" / f"I1_{i:06d}.png", grey=True, value=i)
        _png(root / "karlsruhe" / "images" / f"I2_{i:06d}.png", grey=True, value=100 + i)
    (root / "karlsruhe" / "calib.txt").write_text(
        "P1_roi: 6.452401e+02 0 6.359587e+02 0 0 6.452401e+02 1.941291e+02 0 0 0 1 0\n"
        "P2_roi: 6.452401e+02 0 6.359587e+02 -3.682632e+02 0 6.452401e+02 1.941291e+02 0 0 0 1 0\n")
    for name in ("0000000000.png", "0000000001.png"):
        _png(root / "raw" / "image_02" / "data" / name)
        _png(root / "raw" / "image_03" / "data" / name)
    _png(root / "k15" / "image_2" / "000000_10.png")
    _png(root / "k15" / "image_3" / "000000_10.png")
    _png(root / "k12" / "colored_0" / "000000_10.png")
    _png(root / "k12" / "colored_1" / "000000_10.png")
    _png(root / "odo" / "left.png", grey=True)
    _png(root / "odo" / "right.png", grey=True)


def test_every_layout_is_found_and_grey_becomes_rgb(tmp_path):
    _layouts(tmp_path)
    pairs = discover_pairs(tmp_path)
    assert len(pairs) == 10 + 2 + 1 + 1 + 1
    assert {p.sequence for p in pairs} == {"karlsruhe/images", "raw", "k15", "k12", "odo"}
    for p in pairs:
        assert p.right.is_file() and p.left != p.right
    ds = RealPairsDataset(tmp_path)
    s = ds[ds.ids.index("odo/left")]
    assert s.left.shape == (40, 64, 3) and s.right.shape == (40, 64, 3)
    assert (s.left[..., 0] == s.left[..., 1]).all()  # grey replicated
    assert s.disparity_px is None and s.meta["camera_source"] == "kitti-default"


def test_karlsruhe_camera_from_roi_projections(tmp_path):
    _layouts(tmp_path)
    ds = RealPairsDataset(tmp_path)
    s = ds[ds.ids.index("karlsruhe/images/I1_000003")]
    cam = s.camera
    assert cam.fx == pytest.approx(645.2401) and cam.cx == pytest.approx(635.9587)
    assert cam.cy == pytest.approx(194.1291)
    assert cam.baseline_m == pytest.approx(368.2632 / 645.2401)
    assert s.meta["camera_source"].endswith("calib.txt")


def test_held_out_split_is_the_last_frames_of_long_sequences(tmp_path):
    _layouts(tmp_path)
    train, val = RealPairsDataset(tmp_path, "train"), RealPairsDataset(tmp_path, "val")
    all_ids = RealPairsDataset(tmp_path).ids
    assert sorted(train.ids + val.ids) == sorted(all_ids)
    # 10 Karlsruhe frames: 15 % -> the last 2 (a frame range, not a random draw); short
    # sequences stay whole in train
    assert val.ids == ["karlsruhe/images/I1_000008", "karlsruhe/images/I1_000009"]


def test_missing_right_view_names_the_file(tmp_path):
    _png(tmp_path / "images" / "I1_000000.png")
    with pytest.raises(SVSError, match="I1_000000.png: right view .*I2_000000.png is missing"):
        discover_pairs(tmp_path)
    _png(tmp_path / "b" / "image_2" / "x.png")
    with pytest.raises(SVSError, match="right-view folder"):
        discover_pairs(tmp_path / "b")


def test_unequal_sizes_and_unreadable_files_name_the_file(tmp_path):
    _png(tmp_path / "left.png", w=64)
    _png(tmp_path / "right.png", w=60)
    with pytest.raises(SVSError, match="right.png: size 60x40 differs"):
        RealPairsDataset(tmp_path)[0]
    (tmp_path / "right.png").write_bytes(b"not a png")
    with pytest.raises(SVSError, match="right.png: cannot decode"):
        RealPairsDataset(tmp_path)[0]


def test_empty_folder_and_bad_calib(tmp_path):
    with pytest.raises(SVSError, match="no stereo pairs"):
        discover_pairs(tmp_path)
    calib = tmp_path / "calib.txt"
    calib.write_text("P1: 0 0 0 0 0 0 0 0 0 0 1 0\nP2: 0 0 0 0 0 0 0 0 0 0 1 0\n")
    with pytest.raises(SVSError, match="fx must be a finite positive number"):
        camera_from_calib(calib, 64, 40)


@pytest.mark.skipif(not REAL_TRAIN.is_dir(), reason="../shared/data/real-train not present")
def test_shared_real_train_folder():
    ds = RealPairsDataset(REAL_TRAIN)
    # 112 Karlsruhe + 4 KITTI raw + 2 + 5 KITTI 2015 + 2 KITTI 2012 + 3 SID + 1 demo pair
    assert len(ds) == 129
    val = RealPairsDataset(REAL_TRAIN, "val")
    assert all(i.startswith("karlsruhe") for i in val.ids)


def test_known_camera_keeps_calibrated_and_kitti_shaped_pairs(tmp_path):
    _layouts(tmp_path)  # karlsruhe (calib.txt), raw / k15 / k12 / odo: 64x40, no calibration
    _png(tmp_path / "kitti_like" / "image_2" / "000000_10.png", w=1242, h=375)
    _png(tmp_path / "kitti_like" / "image_3" / "000000_10.png", w=1242, h=375)
    every = RealPairsDataset(tmp_path)
    known = RealPairsDataset(tmp_path, known_camera=True)
    assert len(every) == 16
    assert {i.split("/")[0] for i in known.ids} == {"karlsruhe", "kitti_like"} and len(known) == 11
    with pytest.raises(SVSError, match="calibration file or KITTI's frame shape"):
        RealPairsDataset(tmp_path / "odo", known_camera=True)
