"""No training reader hands out a KITTI Eigen test frame: ``open_kitti_raw_train`` and the
real-pairs reader drop them by drive and frame index, and ``--data kitti-raw`` trains on
f B / depth of the ``--gt-depth`` axis (Velodyne x by default, as the authors)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from _stereo_checks import write_fake_kitti_raw_drive
from test_readers import velo_points_for_pixels

from svs_model.data.eigen_split import PACKAGED_LIST, frame_of, packaged_test_frames
from svs_model.data.kitti_raw import read_split, velodyne_depth
from svs_model.data.real_pairs import RealPairsDataset
from svs_model.errors import SVSError
from svs_model.train.datasets import open_kitti_raw_train

SHARED_EIGEN = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "splits" / "eigen_test_files.txt"


def fake_tree(root: Path, frames: list[tuple[str, int, int]], points=None) -> None:
    """KITTI raw frames (date, drive, frame) under root, with no test list of their own."""
    for date, drive, frame in frames:
        write_fake_kitti_raw_drive(root, np.zeros((0, 4), np.float32) if points is None else points,
                                   date=date, drive=drive, frame=frame, seed=frame)
    (root / "eigen_test_files.txt").unlink()


def test_frame_of_reads_drive_and_index_only_when_the_path_says_them():
    assert frame_of("2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png") == \
        ("2011_09_26_drive_0002", 69)
    assert frame_of("x/2011_09_28_drive_0002/image_02/0000000003.jpg") == ("2011_09_28_drive_0002", 3)
    # a renamed copy of unknown drive, another dataset, a non-numeric name: no frame
    assert frame_of("kitti_raw_2011_09_28_unknown_drive/image_02/0000000000.png") is None
    assert frame_of("kitti2015/image_2/000000_10.png") is None
    assert frame_of("2011_09_26_drive_0002_sync/image_02/data/left.png") is None


def test_packaged_list_is_the_697_frame_eigen_test_split():
    frames = packaged_test_frames()
    assert len(frames) == 697 and len({d for d, _ in frames}) == 28
    assert ("2011_09_26_drive_0002", 69) in frames and ("2011_09_28_drive_0002", 0) in frames
    if not SHARED_EIGEN.is_file():
        pytest.skip("the shared Eigen list is not here")
    assert {frame_of(a) for a, _ in read_split(SHARED_EIGEN)} == set(frames)
    assert PACKAGED_LIST.is_file()


def test_open_kitti_raw_train_drops_every_eigen_test_frame(tmp_path):
    # frame 0 of 2011_09_26_drive_0002 is an Eigen test frame, frame 1 is not; the
    # 2000_01_01 drive is named a test drive by the folder's own splits/ list
    fake_tree(tmp_path, [("2011_09_26", 2, 0), ("2011_09_26", 2, 1), ("2000_01_01", 1, 0), ("2000_01_01", 1, 1)])
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "eigen_test_files.txt").write_text(
        "2000_01_01/2000_01_01_drive_0001_sync/image_02/data/0000000001.jpg "
        "2000_01_01/2000_01_01_drive_0001_sync/image_03/data/0000000001.jpg\n")
    ds = open_kitti_raw_train(tmp_path)
    assert sorted(ds[i].source_id for i in range(len(ds))) == \
        ["2000_01_01_drive_0001/0000000000", "2011_09_26_drive_0002/0000000001"]
    # a train list that names a test frame does not leak it either
    (tmp_path / "eigen_train_files.txt").write_text(
        "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000000.jpg "
        "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000000.jpg\n"
        "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000001.jpg "
        "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000001.jpg\n")
    ds = open_kitti_raw_train(tmp_path)
    assert [ds[i].source_id for i in range(len(ds))] == ["2011_09_26_drive_0002/0000000001"]
    # a list of test frames only is refused, not trained on
    (tmp_path / "eigen_train_files.txt").write_text(
        "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000000.jpg "
        "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000000.jpg\n")
    with pytest.raises(SVSError, match="Eigen test frame"):
        open_kitti_raw_train(tmp_path)


def test_kitti_raw_training_disparity_follows_gt_depth(tmp_path):
    probe = write_fake_kitti_raw_drive(tmp_path, np.zeros((0, 4), np.float32), drive=7)
    rng = np.random.default_rng(0)
    cols, rows = rng.integers(0, 1242, 40), rng.integers(0, 375, 40)
    pts = velo_points_for_pixels(cols, rows, rng.uniform(4, 50, 40), probe)
    info = write_fake_kitti_raw_drive(tmp_path, pts, drive=7)
    (tmp_path / "eigen_test_files.txt").unlink()
    for axis in ("velo-x", "cam-z"):
        s = open_kitti_raw_train(tmp_path, axis)[0]
        depth = velodyne_depth(pts, info, 1242, 375, axis=axis)
        hit = depth > 0
        np.testing.assert_allclose(s.depth_m, depth, rtol=1e-6)
        np.testing.assert_allclose(s.disparity_px[hit], s.camera.focal_baseline / depth[hit], rtol=1e-5)
        assert (s.disparity_px[~hit] == 0).all() and (s.valid == hit).all()
    default = open_kitti_raw_train(tmp_path)[0]
    assert default.meta["gt_depth"] == "velo-x"
    np.testing.assert_array_equal(default.disparity_px, open_kitti_raw_train(tmp_path, "velo-x")[0].disparity_px)
    # the two axes differ (Velodyne x is ~0.27 m more than camera 2's z), so the default matters
    x, z = velodyne_depth(pts, info, 1242, 375), velodyne_depth(pts, info, 1242, 375, axis="cam-z")
    assert np.abs(x - z)[z > 0].min() > 0.1


def test_real_pairs_drop_eigen_test_frames_named_by_their_path(tmp_path):
    img = np.full((64, 128, 3), 100, np.uint8)
    for drive, frames in (("2011_09_28_drive_0002_sync", (0, 1, 2, 3)), ("unknown_drive", (0, 3))):
        for cam in ("image_02", "image_03"):
            d = tmp_path / drive / cam / "data"
            d.mkdir(parents=True)
            for f in frames:
                cv2.imwrite(str(d / f"{f:010d}.png"), img)
    ids = RealPairsDataset(tmp_path).ids
    # frames 0 and 3 of 2011_09_28_drive_0002 are Eigen test frames; the unnamed drive is kept
    assert sorted(ids) == ["2011_09_28_drive_0002_sync/0000000001",
                           "2011_09_28_drive_0002_sync/0000000002",
                           "unknown_drive/0000000000", "unknown_drive/0000000003"]
