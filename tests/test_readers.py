"""Dataset readers and calibration: against the real frames in ../shared/data/real (skipped
when absent) and against fake folders written here (KITTI raw drive, KITTI 2015 standard
layout, Scene Flow official layout)."""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np
import pytest
from _stereo_checks import warp_ratio, warp_right_to_left, write_fake_kitti_raw_drive

from svs_model.data import (
    KittiRawDataset,
    KittiStereoDataset,
    MiddleburyDataset,
    SceneFlowDataset,
    StereoSample,
)
from svs_model.data.calib import (
    camera_from_calib,
    kitti_focal_baseline,
    read_kitti_object_calib,
    read_kitti_raw_calib,
    read_middlebury_calib,
)
from svs_model.data.kitti_raw import read_split, read_velodyne, velodyne_depth
from svs_model.errors import SVSError
from svs_model.io_utils import write_kitti_disparity, write_pfm

# ---------------------------------------------------------------- reference implementations


def monodepth_depth_map(velo: np.ndarray, calib: dict, width: int, height: int,
                        vel_depth: bool = False) -> np.ndarray:
    """monodepth2's generate_depth_map, transcribed loop by loop (the independent reference);
    vel_depth=True is what its export_gt_depth.py uses for the Eigen split."""
    velo = velo[velo[:, 0] >= 0, :].astype(np.float64).copy()
    velo[:, 3] = 1.0
    p_velo2im = calib["P_rect_02"] @ calib["R_rect_00"] @ calib["Tr_velo_to_cam"]
    pts = (p_velo2im @ velo.T).T
    pts[:, :2] = pts[:, :2] / pts[:, 2][..., None]
    if vel_depth:
        pts[:, 2] = velo[:, 0]
    pts[:, 0] = np.round(pts[:, 0]) - 1
    pts[:, 1] = np.round(pts[:, 1]) - 1
    ok = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] < width) & (pts[:, 1] < height)
    pts = pts[ok]
    depth = np.zeros((height, width))
    depth[pts[:, 1].astype(int), pts[:, 0].astype(int)] = pts[:, 2]
    inds = pts[:, 1].astype(int) * width + pts[:, 0].astype(int)
    for dd in [i for i, c in Counter(inds).items() if c > 1]:
        sel = np.where(inds == dd)[0]
        depth[int(pts[sel[0], 1]), int(pts[sel[0], 0])] = pts[sel, 2].min()
    depth[depth < 0] = 0
    return depth


def velo_points_for_pixels(cols, rows, depths, info: dict, jitter: float = 0.0, rng=None) -> np.ndarray:
    """Velodyne points that land (the convention of docs/method.md, "Evaluation") on pixel (col, row) at camera-2 depth z."""
    p2 = info["P_rect_02"]
    k = p2[:, :3]
    u = np.asarray(cols, float) + 1  # pixel = round(u) - 1
    v = np.asarray(rows, float) + 1
    if jitter:
        u = u + rng.uniform(-jitter, jitter, u.shape)
        v = v + rng.uniform(-jitter, jitter, v.shape)
    z = np.asarray(depths, float)
    x2 = (np.linalg.inv(k) @ np.stack([u * z, v * z, z])).T  # camera 2 frame
    x0 = x2 - np.linalg.inv(k) @ p2[:, 3]  # rectified camera 0 frame
    cam0 = (info["R_rect_00"][:3, :3].T @ x0.T).T
    tr = info["Tr_velo_to_cam"]
    velo = (tr[:3, :3].T @ (cam0 - tr[:3, 3]).T).T
    return np.hstack([velo, np.ones((len(velo), 1))]).astype(np.float32)


# ---------------------------------------------------------------- calibration (real files)


def test_raw_calib_known_values(real_data):
    calib = read_kitti_raw_calib(real_data / "kitti_raw_calib" / "2011_09_26")
    focal, baseline = kitti_focal_baseline(calib)
    assert focal == pytest.approx(721.5377)
    assert baseline == pytest.approx(0.54, abs=0.01)
    assert baseline == pytest.approx(339.5242 / 721.5377 + 44.85728 / 721.5377, rel=1e-9)
    assert calib["image_size_wh"] == (1242, 375)
    assert calib["P_rect_02"].shape == (3, 4) and calib["R_rect_00"].shape == (4, 4)
    np.testing.assert_array_equal(calib["R_rect_00"][3], [0, 0, 0, 1])
    np.testing.assert_allclose(calib["Tr_velo_to_cam"][:3, 3], [-4.069766e-03, -7.631618e-02, -2.717806e-01])
    # the cam_to_cam file alone is accepted too (velo file found beside it)
    same = read_kitti_raw_calib(real_data / "kitti_raw_calib" / "2011_09_26" / "calib_cam_to_cam.txt")
    np.testing.assert_array_equal(same["Tr_velo_to_cam"], calib["Tr_velo_to_cam"])


def test_object_calib_known_values(real_data):
    calib = read_kitti_object_calib(real_data / "kitti_stereo_velodyne" / "balcilar_0000000001" / "calib.txt")
    focal, baseline = kitti_focal_baseline(calib)
    assert focal == pytest.approx(721.5377)
    assert baseline == pytest.approx(0.5327, abs=1e-4)
    assert calib["Tr_velo_to_cam"].shape == (4, 4) and calib["image_size_wh"] is None


def test_camera_from_calib_all_formats(real_data):
    raw = camera_from_calib(real_data / "kitti_raw_calib" / "2011_09_26")
    assert (raw.fx, raw.cx, raw.cy, raw.width) == pytest.approx((721.5377, 609.5593, 172.854, 1242))
    half = camera_from_calib(real_data / "kitti_raw_calib" / "2011_09_26", 621, 187)
    assert half.fx == pytest.approx(721.5377 / 2) and half.baseline_m == raw.baseline_m
    obj_txt = real_data / "kitti_stereo_velodyne" / "balcilar_0000000001" / "calib.txt"
    assert camera_from_calib(obj_txt, 1242, 375).focal_baseline == pytest.approx(721.5377 * 0.53272, rel=1e-4)
    with pytest.raises(SVSError, match="width and height"):
        camera_from_calib(obj_txt)
    mb_txt = real_data / "middlebury2014Q" / "Motorcycle" / "calib.txt"
    mb = camera_from_calib(mb_txt)
    assert (mb.fx, mb.cx, mb.cy, mb.baseline_m, mb.width, mb.height) == pytest.approx(
        (999.421, 294.182, 252.932, 0.193001, 741, 497))
    info = read_middlebury_calib(mb_txt)
    assert (info["doffs"], info["ndisp"]) == (pytest.approx(32.778), 70)
    assert info["cam1"][0, 2] - info["cam0"][0, 2] == pytest.approx(info["doffs"], abs=1e-3)


def test_eigen_split_parsing(real_data):
    pairs = read_split(real_data / "splits" / "eigen_test_files.txt")
    assert len(pairs) == 697
    assert pairs[0] == ("2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.jpg",
                        "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000069.jpg")
    for left, right in pairs:
        assert "/image_02/" in left and left.replace("/image_02/", "/image_03/") == right


def test_split_formats_and_errors(tmp_path):
    f = tmp_path / "s.txt"
    f.write_text("2011_09_26/2011_09_26_drive_0001_sync 12 r\n\n")
    assert read_split(f) == [("2011_09_26/2011_09_26_drive_0001_sync/image_03/data/0000000012.jpg",
                              "2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000012.jpg")]
    f.write_text("a.jpg b.jpg\nonly_one_token\n")
    with pytest.raises(SVSError, match=r"s\.txt:2"):
        read_split(f)
    with pytest.raises(SVSError, match="not found"):
        read_split(tmp_path / "none.txt")


# ---------------------------------------------------------------- warp checks on real GT


@pytest.mark.parametrize("dataset_cls, folder", [
    (KittiStereoDataset, "kitti2015"),
    (KittiStereoDataset, "kitti2012"),
    (SceneFlowDataset, "sceneflow"),
    (MiddleburyDataset, "middlebury2014Q"),
])
def test_gt_disparity_warps_right_onto_left(real_data, dataset_cls, folder):
    ds = dataset_cls(real_data / folder)
    assert len(ds) == len(ds.ids) >= 1
    for i in range(len(ds)):
        s = ds[i]
        assert isinstance(s, StereoSample) and s.source_id == ds.ids[i]
        h, w = s.left.shape[:2]
        assert s.right.shape == (h, w, 3) and s.disparity_px.shape == s.valid.shape == (h, w)
        assert s.disparity_px.dtype == np.float32 and (s.disparity_px[~s.valid] == 0).all()
        assert (s.camera.width, s.camera.height) == (w, h)
        err_gt, err_shift = warp_ratio(s.left, s.right, s.disparity_px, s.valid)
        assert err_gt < 0.7 * err_shift, (s.source_id, err_gt, err_shift)


def test_kitti_camera_source_flag(real_data):
    s = KittiStereoDataset(real_data / "kitti2015")[0]
    assert s.source_id == "kitti2015/000000_10" and s.meta["camera_source"] == "kitti_default"
    s12 = KittiStereoDataset(real_data / "kitti2012")[0]
    assert s12.source_id == "kitti2012/000000_10" and s12.camera.width == 1226


def test_noc_masks_mark_occlusions(real_data):
    # occluded pixels cannot be explained by the warp: their error is far higher
    for s in (SceneFlowDataset(real_data / "sceneflow")[2], MiddleburyDataset(real_data / "middlebury2014Q")[0]):
        assert s.noc_mask is not None
        warped, inside = warp_right_to_left(s.right, s.disparity_px)
        err = np.abs(s.left.astype(np.float32) - warped).mean(-1)
        noc, occ = s.valid & inside & s.noc_mask, s.valid & inside & ~s.noc_mask
        assert err[noc].mean() * 3 < err[occ].mean()


def test_middlebury_depth_uses_doffs(real_data):
    s = MiddleburyDataset(real_data / "middlebury2014Q")[0]
    assert s.source_id == "middlebury/Motorcycle"
    ys, xs = np.nonzero(s.valid)
    y, x = ys[1000], xs[1000]
    expected = 0.193001 * 999.421 / (s.disparity_px[y, x] + 32.778)
    assert s.depth_m[y, x] == pytest.approx(expected, rel=1e-5)
    assert (s.depth_m[~s.valid] == 0).all() and not s.valid.all()  # inf -> unknown


def test_velodyne_depth_agrees_with_sgbm(real_data):
    s = KittiStereoDataset(real_data / "kitti_stereo_velodyne")[0]
    assert s.depth_m is not None and s.meta["camera_source"] == "calib:calib.txt"
    grey_l = cv2.cvtColor(s.left, cv2.COLOR_RGB2GRAY)
    grey_r = cv2.cvtColor(s.right, cv2.COLOR_RGB2GRAY)
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=5, P1=8 * 25,
                                 P2=32 * 25, uniquenessRatio=10, speckleWindowSize=100,
                                 speckleRange=2, disp12MaxDiff=1, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(grey_l, grey_r).astype(np.float32) / 16.0
    both = (disp > 0) & (s.depth_m > 0)
    assert both.sum() > 5000
    stereo_depth = s.camera.focal_baseline / disp[both]
    rel = (stereo_depth - s.depth_m[both]) / s.depth_m[both]
    assert np.median(np.abs(rel)) < 0.05
    assert abs(np.median(rel)) < 0.03  # no scale bias: the baseline and the projection agree


def test_velodyne_depth_matches_monodepth_on_real_scan(real_data):
    frame = real_data / "kitti_stereo_velodyne" / "balcilar_0000000001"
    calib = read_kitti_object_calib(frame / "calib.txt")
    pts = read_velodyne(frame / "velodyne.bin")
    assert pts.shape[1] == 4 and pts.dtype == np.float32 and len(pts) > 100000
    ours = velodyne_depth(pts, calib, 1242, 375)  # default: Velodyne x, as the authors
    np.testing.assert_allclose(ours, monodepth_depth_map(pts, calib, 1242, 375, vel_depth=True),
                               rtol=1e-5, atol=1e-5)
    assert 15000 < (ours > 0).sum() < 25000
    cam_z = velodyne_depth(pts, calib, 1242, 375, axis="cam-z")
    np.testing.assert_allclose(cam_z, monodepth_depth_map(pts, calib, 1242, 375), rtol=1e-5, atol=1e-5)
    both = (ours > 0) & (cam_z > 0)
    # the LiDAR sits ~0.27 m behind camera 2 on KITTI's rig: Velodyne x exceeds camera z
    assert 0.2 < float(np.mean(ours[both] - cam_z[both])) < 0.35
    with pytest.raises(SVSError, match="--gt-depth"):
        velodyne_depth(pts, calib, 1242, 375, axis="z")


# ---------------------------------------------------------------- fake KITTI raw drive


def test_velodyne_depth_on_constructed_points(tmp_path, rng):
    info = write_fake_kitti_raw_drive(tmp_path, np.zeros((0, 4), np.float32))
    cols = np.array([0, 10, 600, 1241, 300, 300, 700])
    rows = np.array([0, 20, 170, 374, 100, 100, 200])
    depths = np.array([5.0, 12.0, 33.0, 70.0, 20.0, 10.0, 8.0])  # (300, 100) twice: nearest wins
    pts = velo_points_for_pixels(cols, rows, depths, info, jitter=0.4, rng=rng)
    # points that must not count: beyond the right border, and one behind the lidar (x < 0)
    # whose projection would clear pixel (700, 200) if the x >= 0 rule were missing
    outside = velo_points_for_pixels([1242, 5], [10, 375], [9.0, 9.0], info)
    behind = velo_points_for_pixels([700], [200], [-5.0], info)
    assert behind[0, 0] < 0
    all_pts = np.vstack([pts, outside, behind])
    depth = velodyne_depth(all_pts, info, 1242, 375, axis="cam-z")
    assert depth.dtype == np.float32 and depth.shape == (375, 1242)
    expected = {(0, 0): 5.0, (20, 10): 12.0, (170, 600): 33.0, (374, 1241): 70.0, (100, 300): 10.0,
                (200, 700): 8.0}
    for (r, c), z in expected.items():
        assert depth[r, c] == pytest.approx(z, rel=1e-5)
    assert (depth > 0).sum() == len(expected)
    np.testing.assert_allclose(depth, monodepth_depth_map(all_pts, info, 1242, 375), rtol=1e-6)
    # velo-x writes each kept point's Velodyne x (the nearest by that axis on a collision)
    velo_x = velodyne_depth(all_pts, info, 1242, 375)
    np.testing.assert_allclose(velo_x, monodepth_depth_map(all_pts, info, 1242, 375, vel_depth=True),
                               rtol=1e-6)
    assert velo_x[0, 0] == pytest.approx(float(pts[0, 0]), rel=1e-5)


def test_kitti_raw_dataset_fake_drive(tmp_path, rng):
    probe = write_fake_kitti_raw_drive(tmp_path, np.zeros((0, 4), np.float32))
    cols, rows = rng.integers(0, 1242, 50), rng.integers(0, 375, 50)
    depths = rng.uniform(3, 60, 50)
    pts = velo_points_for_pixels(cols, rows, depths, probe)
    info = write_fake_kitti_raw_drive(tmp_path, pts)  # list names .jpg, the files are .png
    ds = KittiRawDataset(tmp_path, info["split"], gt_depth="cam-z")
    assert len(ds) == 1 and ds.ids == ["2000_01_01_drive_0001/0000000000"]
    s = ds[0]
    assert s.left.shape == s.right.shape == (375, 1242, 3)
    assert s.camera.fx == pytest.approx(721.5377) and s.camera.baseline_m == pytest.approx(0.53272, rel=1e-4)
    expected = np.full((375, 1242), np.inf)
    np.minimum.at(expected, (rows, cols), depths)
    hit = np.isfinite(expected)
    np.testing.assert_allclose(s.depth_m[hit], expected[hit], rtol=1e-5)
    assert (s.depth_m[~hit] == 0).all()
    np.testing.assert_array_equal(s.valid, s.depth_m > 0)
    np.testing.assert_allclose(s.disparity_px[hit], s.camera.focal_baseline / expected[hit], rtol=1e-5)
    # the default axis is Velodyne x, for depth_m and for disparity (f B / Velodyne x, the
    # authors' transformation_svs_end2end.m)
    sx = KittiRawDataset(tmp_path, info["split"])[0]
    assert sx.meta["gt_depth"] == "velo-x" and s.meta["gt_depth"] == "cam-z"
    np.testing.assert_allclose(sx.depth_m, velodyne_depth(pts, info, 1242, 375), rtol=1e-6)
    np.testing.assert_allclose(sx.disparity_px[sx.valid], sx.camera.focal_baseline / sx.depth_m[sx.valid], rtol=1e-6)
    assert (sx.disparity_px[hit] < s.disparity_px[hit]).all()  # Velodyne x is farther than camera 2's z
    # without a split file every frame of every drive is listed
    assert KittiRawDataset(tmp_path).ids == ds.ids
    with pytest.raises(IndexError):
        ds[1]


def test_kitti_raw_dataset_scaled_copy(tmp_path, rng):
    # a drive stored at half size (calib written for that size) keeps depth and halves disparity
    info = write_fake_kitti_raw_drive(tmp_path, np.zeros((0, 4), np.float32), size_wh=(621, 188))
    pts = velo_points_for_pixels([100, 400], [50, 150], [10.0, 25.0], info)
    info = write_fake_kitti_raw_drive(tmp_path, pts, size_wh=(621, 188))
    s = KittiRawDataset(tmp_path, info["split"], gt_depth="cam-z")[0]
    assert s.depth_m[50, 100] == pytest.approx(10.0, rel=1e-5)
    assert s.disparity_px[50, 100] == pytest.approx(721.5377 / 2 * 0.53272 / 10.0, rel=1e-3)


def test_kitti_raw_errors(tmp_path):
    info = write_fake_kitti_raw_drive(tmp_path, np.zeros((3, 4), np.float32))
    with pytest.raises(SVSError, match="not found"):
        KittiRawDataset(tmp_path / "nope", info["split"])
    info["velodyne"].write_bytes(b"\0" * 17)
    with pytest.raises(SVSError, match=r"0000000000\.bin.*multiple of 16"):
        KittiRawDataset(tmp_path, info["split"])[0]
    info["velodyne"].unlink()
    with pytest.raises(SVSError, match="Velodyne scan not found"):
        KittiRawDataset(tmp_path, info["split"])[0]
    assert KittiRawDataset(tmp_path, info["split"], with_depth=False)[0].depth_m is None
    cam_file = info["date_dir"] / "calib_cam_to_cam.txt"
    cam_file.write_text("\n".join(x for x in cam_file.read_text().splitlines()
                                  if not x.startswith("P_rect_03")))
    with pytest.raises(SVSError, match=r"calib_cam_to_cam\.txt.*'P_rect_03'"):
        KittiRawDataset(tmp_path, info["split"], with_depth=False)[0]
    left = info["drive_dir"] / "image_02" / "data" / "0000000000.png"
    left.write_bytes(b"\x89PNG broken")
    with pytest.raises(SVSError, match=r"image_02/data/0000000000\.png"):
        KittiRawDataset(tmp_path, info["split"], with_depth=False)[0]
    left.unlink()
    with pytest.raises(SVSError, match="image not found"):
        KittiRawDataset(tmp_path, info["split"], with_depth=False)[0]


def test_calib_errors(tmp_path):
    bad = tmp_path / "calib.txt"
    bad.write_text("P2: 1 2 3\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(SVSError, match=r"calib\.txt.*'P2'.*3 values"):
        read_kitti_object_calib(bad)
    bad.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(SVSError, match="'R0_rect' is missing"):
        read_kitti_object_calib(bad)
    bad.write_text("cam0=[1 0 2; 0 1 3; 0 0 1]\nbaseline=100\nwidth=4\nheight=3\nndisp=8\n")
    with pytest.raises(SVSError, match="'doffs' is missing"):
        read_middlebury_calib(bad)
    bad.write_text("foo: 1\n")
    with pytest.raises(SVSError, match="unknown calibration format"):
        camera_from_calib(bad)
    (tmp_path / "camera.json").write_text('{"fx": 1}')
    with pytest.raises(SVSError, match="'fy' is missing"):
        camera_from_calib(tmp_path / "camera.json")


# ---------------------------------------------------------------- fake standard layouts


def _shifted_pair(rng, w=96, h=40, d=6):
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + d, 3)).astype(np.float32), (0, 0), 1.5)
    tex = np.clip(tex * 3 - 255, 0, 255).astype(np.uint8)
    return tex[:, :w].copy(), tex[:, d:d + w].copy()  # right(x - d) == left(x)


def test_kitti2015_standard_layout(tmp_path, rng):
    train = tmp_path / "training"
    left, right = _shifted_pair(rng)
    for sub in ("image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map", "calib_cam_to_cam"):
        (train / sub).mkdir(parents=True)
    for name in ("000000_10.png", "000000_11.png"):
        cv2.imwrite(str(train / "image_2" / name), left[:, :, ::-1])
        cv2.imwrite(str(train / "image_3" / name), right[:, :, ::-1])
    disp = np.full((40, 96), 6.0, np.float32)
    disp[:, :6] = 0
    write_kitti_disparity(train / "disp_occ_0" / "000000_10.png", disp)
    disp_noc = disp.copy()
    disp_noc[:, 50:60] = 0
    write_kitti_disparity(train / "disp_noc_0" / "000000_10.png", disp_noc)
    obj = np.zeros((40, 96), np.uint8)
    obj[10:20, 30:40] = 1
    cv2.imwrite(str(train / "obj_map" / "000000_10.png"), obj)
    p2 = "100 0 48 10 0 100 20 0 0 0 1 0"
    p3 = "100 0 48 -40 0 100 20 0 0 0 1 0"  # baseline 0.5
    (train / "calib_cam_to_cam" / "000000.txt").write_text(
        f"S_rect_02: 96 40\nP_rect_02: {p2}\nP_rect_03: {p3}\nR_rect_00: 1 0 0 0 1 0 0 0 1\n")
    ds = KittiStereoDataset(tmp_path)
    assert ds.ids == ["kitti2015/000000_10"]  # the _11 frame has no GT and is not listed
    s = ds[0]
    assert s.meta["camera_source"] == "calib:000000.txt"
    assert (s.camera.fx, s.camera.baseline_m, s.camera.cx) == pytest.approx((100, 0.5, 48))
    np.testing.assert_array_equal(s.valid, disp > 0)
    np.testing.assert_array_equal(s.noc_mask, disp_noc > 0)
    np.testing.assert_array_equal(s.obj_map, obj)
    assert warp_ratio(s.left, s.right, s.disparity_px, s.valid)[0] < 1.0
    write_kitti_disparity(train / "disp_occ_0" / "000000_10.png", np.ones((20, 96)))
    with pytest.raises(SVSError, match=r"disp_occ_0/000000_10\.png.*96x20"):
        ds[0]


def test_sceneflow_official_layout_and_camera_json(tmp_path, rng):
    left, right = _shifted_pair(rng, d=9)
    frames = tmp_path / "frames_cleanpass" / "TRAIN" / "A" / "0000"
    for side, img in (("left", left), ("right", right)):
        (frames / side).mkdir(parents=True)
        cv2.imwrite(str(frames / side / "0006.png"), img[:, :, ::-1])
    disp = np.full((40, 96), 9.0, np.float32)
    write_pfm(tmp_path / "disparity" / "TRAIN" / "A" / "0000" / "left" / "0006.pfm", disp,
              little_endian=False)
    ds = SceneFlowDataset(tmp_path)
    assert ds.ids == ["sceneflow/TRAIN/A/0000/0006"]
    s = ds[0]
    assert s.meta["camera_source"] == "flyingthings_default" and s.camera.fx == 1050.0
    np.testing.assert_array_equal(s.disparity_px, disp)
    assert warp_ratio(s.left, s.right, s.disparity_px, s.valid)[0] < 1.0
    with pytest.raises(SVSError, match="no Scene Flow pairs"):
        SceneFlowDataset(tmp_path, subset="TEST")
    (tmp_path / "camera.json").write_text(
        '{"fx": 80.0, "fy": 80.0, "cx": 47.5, "cy": 19.5, "baseline_m": 0.3, "width": 96, "height": 40}')
    s = SceneFlowDataset(tmp_path)[0]
    assert s.meta["camera_source"] == "camera.json"
    assert (s.camera.fx, s.camera.baseline_m) == (80.0, 0.3)
    (frames / "right" / "0006.png").write_bytes(b"garbage")
    with pytest.raises(SVSError, match=r"right/0006\.png"):
        SceneFlowDataset(tmp_path)[0]


def test_missing_folders_raise(tmp_path):
    for cls in (KittiStereoDataset, SceneFlowDataset, MiddleburyDataset):
        with pytest.raises(SVSError, match="not found"):
            cls(tmp_path / "absent")
        with pytest.raises(SVSError, match=str(tmp_path.name)):
            cls(tmp_path)  # exists but holds no frames


def test_middlebury_missing_calib_key(tmp_path, rng):
    scene = tmp_path / "Toy"
    scene.mkdir()
    left, right = _shifted_pair(rng)
    cv2.imwrite(str(scene / "im0.png"), left)
    cv2.imwrite(str(scene / "im1.png"), right)
    (scene / "calib.txt").write_text("cam0=[100 0 48; 0 100 20; 0 0 1]\ndoffs=0\nwidth=96\nheight=40\nndisp=16\n")
    with pytest.raises(SVSError, match=r"Toy/calib\.txt.*'baseline'"):
        MiddleburyDataset(tmp_path)[0]
    (scene / "calib.txt").write_text("cam0=[100 0 48; 0 100 20; 0 0 1]\ndoffs=2\nbaseline=150\n"
                                     "width=96\nheight=40\nndisp=16\n")
    disp = np.full((40, 96), 6.0, np.float32)
    disp[0, 0] = np.inf
    write_pfm(scene / "disp0GT.pfm", disp)
    s = MiddleburyDataset(tmp_path)[0]
    assert not s.valid[0, 0] and s.disparity_px[0, 0] == 0
    assert s.depth_m[5, 5] == pytest.approx(0.15 * 100 / 8.0)


def test_camera_from_options_defaults_and_conflicts(tmp_path):
    from svs_model.data.calib import camera_from_options

    assert camera_from_options(640, 192) is None
    cam = camera_from_options(640, 192, fx=500.0, baseline_m=0.5)
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.baseline_m) == (500.0, 500.0, 319.5, 95.5, 0.5)
    cam = camera_from_options(640, 192, fx=500.0, fy=510.0, cx=300.0, cy=90.0, baseline_m=0.3)
    assert (cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (510.0, 300.0, 90.0, 640, 192)
    with pytest.raises(SVSError, match="must be given together"):
        camera_from_options(640, 192, fx=500.0)
    with pytest.raises(SVSError, match="must be positive"):
        camera_from_options(640, 192, fx=-1.0, baseline_m=0.5)
    with pytest.raises(SVSError, match="not both"):
        camera_from_options(640, 192, calib=tmp_path / "calib.txt", fx=500.0, baseline_m=0.5)


def test_shared_pair_reading_and_index_checks(tmp_path):
    from svs_model.data.checks import check_index, read_rectified_pair
    from svs_model.io_utils import write_image_rgb

    assert check_index(-1, 3) == 2 and check_index(0, 3) == 0
    for bad in (3, -4):
        with pytest.raises(IndexError):
            check_index(bad, 3)
    left = np.zeros((4, 6, 3), np.uint8)
    write_image_rgb(tmp_path / "l.png", left)
    write_image_rgb(tmp_path / "r.png", left[:, :5])
    with pytest.raises(SVSError, match=r"r\.png: size 5x4 differs from the left image 6x4"):
        read_rectified_pair(tmp_path / "l.png", tmp_path / "r.png")
    with pytest.raises(SVSError, match="right image"):
        read_rectified_pair(tmp_path / "l.png", tmp_path / "missing.png")
    write_image_rgb(tmp_path / "r.png", left + 7)
    got_left, got_right = read_rectified_pair(tmp_path / "l.png", tmp_path / "r.png")
    assert (got_right == 7).all() and got_left.shape == (4, 6, 3)
