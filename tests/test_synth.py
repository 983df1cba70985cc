"""SVS-Synth: the ground truth is exact, deterministic, and untouched by the imperfections."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from svs_model.camera import KITTI_BASELINE_M, KITTI_FX
from svs_model.errors import SVSError
from svs_model.io_utils import read_image_rgb, read_kitti_disparity, read_pfm
from svs_model.synth.scene import SynthOptions, render_scene, scene_to_sample
from svs_model.synth.write import (
    RAW_DATE,
    RAW_DRIVE,
    SPLIT_FILE,
    kitti_calibration,
    scene_seed,
    write_dataset,
)

W, H = 320, 96
EXACT = SynthOptions.exact()


@pytest.fixture(scope="module")
def exact_scenes() -> dict:
    return {mode: [render_scene(seed, W, H, mode, EXACT) for seed in (0, 1, 2)]
            for mode in ("driving", "flying")}


def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return u, v


def _warp_error(scene, extra_shift_px: float = 0.0) -> np.ndarray:
    """|left - right sampled at (u - d - shift, v)| per pixel (mean over RGB)."""
    u, v = _grid(*scene.disparity_left.shape)
    warped = cv2.remap(scene.right.astype(np.float32), u - scene.disparity_left - extra_shift_px, v,
                       cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.abs(warped - scene.left.astype(np.float32)).mean(axis=2)


def _visible(scene) -> np.ndarray:
    return np.isfinite(scene.depth_left) & ~scene.occluded_left


def test_shapes_dtypes_and_camera(exact_scenes):
    for mode, scenes in exact_scenes.items():
        s = scenes[0]
        assert s.left.shape == s.right.shape == (H, W, 3) and s.left.dtype == np.uint8
        for a in (s.disparity_left, s.disparity_right, s.depth_left, s.depth_right):
            assert a.shape == (H, W) and a.dtype == np.float32
        assert s.occluded_left.dtype == bool and s.obj_map.dtype == np.uint8
        assert s.lidar_points.ndim == 2 and s.lidar_points.shape[1] == 4
        assert s.lidar_points.dtype == np.float32 and s.tr_velo_to_cam.shape == (4, 4)
        assert (s.camera.width, s.camera.height) == (W, H)
        assert s.camera.fx * s.camera.baseline_m == pytest.approx(KITTI_FX * W / 1242 * KITTI_BASELINE_M, rel=1e-6)
        assert mode == s.mode


def test_depth_and_disparity_agree_with_fb_over_z(exact_scenes):
    for scenes in exact_scenes.values():
        for s in scenes:
            fb = s.camera.focal_baseline
            for disp, depth in ((s.disparity_left, s.depth_left), (s.disparity_right, s.depth_right)):
                finite = np.isfinite(depth)
                assert finite.mean() > 0.5
                np.testing.assert_allclose(disp[finite] * depth[finite], fb, rtol=1e-5)
                assert (disp[~finite] == 0).all() and (depth[finite] > 0).all()


def test_driving_sky_is_infinite_and_ground_is_the_road_plane(exact_scenes):
    for s in exact_scenes["driving"]:
        assert np.isinf(s.depth_left[0]).any(), "the top row should see some sky"
        # the bottom row is the road 1.65 m below the camera: y = Z (v - cy) / fy
        v = H - 1
        y = s.depth_left[v] * (v - s.camera.cy) / s.camera.fy
        assert np.median(y) == pytest.approx(1.65, abs=1e-3)


def test_warping_right_with_disparity_reproduces_left(exact_scenes):
    for scenes in exact_scenes.values():
        for s in scenes:
            vis = _visible(s)
            exact = _warp_error(s)[vis]
            plus, minus = _warp_error(s, 1.0)[vis], _warp_error(s, -1.0)[vis]
            assert np.median(exact) < 1.0, "non-occluded pixels reproduce to rendering noise"
            assert exact.mean() < 0.45 * min(plus.mean(), minus.mean())
            assert np.median(exact) < 0.5 * min(np.median(plus), np.median(minus))


def test_left_and_right_ground_truth_are_consistent(exact_scenes):
    """Each visible left pixel finds the same disparity in the right view at u - d."""
    for scenes in exact_scenes.values():
        for s in scenes:
            u, v = _grid(H, W)
            d_r = cv2.remap(s.disparity_right, u - s.disparity_left, v, cv2.INTER_LINEAR)
            vis = _visible(s)
            agree = np.abs(d_r - s.disparity_left)[vis] < 0.05
            assert agree.mean() > 0.95


def test_occlusion_mask(exact_scenes):
    for scenes in exact_scenes.values():
        for s in scenes:
            occ = s.occluded_left
            assert 0.01 < occ.mean() < 0.5
            u, _v = _grid(H, W)
            finite = np.isfinite(s.depth_left)
            out_of_view = finite & (u - s.disparity_left < 0)
            assert occ[out_of_view].all() and out_of_view.any()
            # in view but occluded: the right view sees something nearer there
            inside = occ & ~out_of_view
            if inside.sum() > 20:
                rows, cols = np.nonzero(inside)
                ur = np.clip(np.round(cols - s.disparity_left[rows, cols]).astype(int), 0, W - 1)
                nearer = s.disparity_right[rows, ur] > s.disparity_left[rows, cols] + 0.25
                assert nearer.mean() > 0.8
            assert not occ[~finite].any(), "sky is seen by both cameras"


def test_lidar_projects_onto_the_depth_map(exact_scenes):
    for s in exact_scenes["driving"]:
        calib = kitti_calibration(s.camera, s.tr_velo_to_cam)
        rect = np.eye(4)
        rect[:3, :3] = calib["R_rect_00"]
        proj = calib["P_rect_02"] @ rect @ calib["Tr_velo_to_cam"]
        pts = s.lidar_points[s.lidar_points[:, 0] >= 0].astype(np.float64)
        assert len(pts) > 20000
        uvz = np.hstack([pts[:, :3], np.ones((len(pts), 1))]) @ proj.T
        z = uvz[:, 2]
        u, v = uvz[:, 0] / z, uvz[:, 1] / z
        inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1) & (z > 0)
        assert inside.sum() > 1000
        # disparity is affine across a planar surface in the image, so bilinear sampling
        # at the continuous projection is exact away from edges
        d_map = map_coordinates(s.disparity_left, [v[inside], u[inside]], order=1)
        d_lidar = s.camera.focal_baseline / z[inside]
        err = np.abs(d_map - d_lidar)
        assert np.median(err) < 1e-3
        assert (err < 0.05).mean() > 0.85
        # the rest: edges, and points the LiDAR (8 cm higher, 27 cm behind) sees past an
        # object's silhouette that hides them from the camera: farther, never nearer
        far = (err > 0.05) & (d_lidar < d_map)
        assert far.sum() > 0.5 * (err > 0.05).sum()
        # the road is 1.73 m below the LiDAR
        ground = pts[(pts[:, 2] < -1.5) & (np.hypot(pts[:, 0], pts[:, 1]) < 15)]
        assert np.median(ground[:, 2]) == pytest.approx(-1.73, abs=0.05)
        assert ((s.lidar_points[:, 3] >= 0) & (s.lidar_points[:, 3] <= 1)).all()


def test_deterministic_by_seed():
    a = render_scene(7, W, H, "driving")
    b = render_scene(7, W, H, "driving")
    c = render_scene(8, W, H, "driving")
    for f in ("left", "right", "disparity_left", "depth_right", "occluded_left", "obj_map", "lidar_points"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.left, c.left)
    assert not np.array_equal(a.disparity_left, c.disparity_left)


def test_imperfections_change_images_not_ground_truth(exact_scenes):
    clean = exact_scenes["driving"][0]
    real = render_scene(0, W, H, "driving")
    for f in ("disparity_left", "disparity_right", "depth_left", "depth_right", "occluded_left",
              "obj_map", "lidar_points"):
        np.testing.assert_array_equal(getattr(real, f), getattr(clean, f))
    assert np.abs(real.left.astype(float) - clean.left).mean() > 1.0
    # the real pair matches worse than the ideal one under the same (exact) disparity
    vis = _visible(clean)
    assert _warp_error(real)[vis].mean() > _warp_error(clean)[vis].mean()
    defaults = SynthOptions()
    for knob in ("noise_sigma", "gain_diff", "exposure_offset", "blur_sigma", "low_texture", "reflective"):
        one = render_scene(0, W, H, "driving",
                           dataclasses.replace(EXACT, **{knob: getattr(defaults, knob)}, lidar=False))
        assert not np.array_equal(one.left, clean.left) or not np.array_equal(one.right, clean.right), knob
        np.testing.assert_array_equal(one.disparity_left, clean.disparity_left)


def test_reflections_differ_between_views_on_cars():
    scenes = [(render_scene(s, W, H, "driving", dataclasses.replace(EXACT, reflective=r, lidar=False)))
              for s in (0, 1) for r in (False, True)]
    for off, on in zip(scenes[0::2], scenes[1::2], strict=True):
        cars = _visible(off) & (off.obj_map > 0)
        assert cars.sum() > 100
        assert _warp_error(on)[cars].mean() > 1.2 * _warp_error(off)[cars].mean()


def test_flying_mode_spans_driving_disparities(exact_scenes):
    for s in exact_scenes["flying"]:
        assert np.isfinite(s.depth_left).all(), "the background plane covers the view"
        assert (s.obj_map > 0).mean() > 0.1
        assert 0.04 * W < s.disparity_left.max() < 0.12 * W
        assert s.disparity_left.min() > 0
    drive_max = max(s.disparity_left.max() for s in exact_scenes["driving"])
    assert 0.04 * W < drive_max < 0.2 * W


def test_obj_map_marks_cars(exact_scenes):
    scenes = exact_scenes["driving"]
    assert any((s.obj_map > 0).sum() > 50 for s in scenes)
    for s in scenes:
        assert np.isfinite(s.depth_left[s.obj_map > 0]).all()


def test_scene_to_sample(exact_scenes):
    s = exact_scenes["driving"][0]
    sample = scene_to_sample(s)
    assert sample.size_wh == (W, H)
    np.testing.assert_array_equal(sample.valid, np.isfinite(s.depth_left))
    assert (sample.depth_m[~sample.valid] == 0).all() and (sample.disparity_px[~sample.valid] == 0).all()
    np.testing.assert_array_equal(sample.noc_mask, sample.valid & ~s.occluded_left)
    assert sample.camera == s.camera and sample.source_id == "synth/driving/0"


def test_bad_arguments_raise_svserror(tmp_path):
    with pytest.raises(SVSError, match="mode"):
        render_scene(0, W, H, "underwater")
    with pytest.raises(SVSError, match="width"):
        render_scene(0, 8, H)
    with pytest.raises(SVSError, match="layout"):
        write_dataset(tmp_path, 1, 0, (W, H), layout="kitti2012")
    with pytest.raises(SVSError, match="num"):
        write_dataset(tmp_path, 0, 0, (W, H))


def _parse_kitti_txt(path: Path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        try:
            out[key] = np.array([float(x) for x in value.split()])
        except ValueError:
            out[key] = value.strip()
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("synth")
    out = {}
    for layout in ("kitti-raw", "kitti2015", "sceneflow"):
        out[layout] = (root / layout, write_dataset(root / layout, 2, 3, (W, H), layout=layout, progress=False))
    return out


def test_write_kitti_raw_layout(written):
    root, lefts = written["kitti-raw"]
    drive = root / RAW_DATE / RAW_DRIVE
    assert lefts[1] == drive / "image_02" / "data" / "0000000001.png"
    scene = render_scene(scene_seed(3, 1), W, H, "driving")
    np.testing.assert_array_equal(read_image_rgb(lefts[1]), scene.left)
    np.testing.assert_array_equal(read_image_rgb(drive / "image_03" / "data" / "0000000001.png"), scene.right)
    velo = np.fromfile(drive / "velodyne_points" / "data" / "0000000001.bin", np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(velo, scene.lidar_points)
    cam = _parse_kitti_txt(root / RAW_DATE / "calib_cam_to_cam.txt")
    for key in ("S_rect_00", "R_rect_00", "P_rect_00", "P_rect_01", "P_rect_02", "P_rect_03", "K_02", "D_03"):
        assert key in cam
    p2, p3 = cam["P_rect_02"].reshape(3, 4), cam["P_rect_03"].reshape(3, 4)
    assert p2[0, 0] == pytest.approx(scene.camera.fx, rel=1e-6)
    assert p3[0, 3] / -p3[0, 0] - p2[0, 3] / -p2[0, 0] == pytest.approx(scene.camera.baseline_m, rel=1e-6)
    np.testing.assert_allclose(cam["S_rect_02"], [W, H])
    velo_txt = _parse_kitti_txt(root / RAW_DATE / "calib_velo_to_cam.txt")
    tr = np.eye(4)
    tr[:3, :3], tr[:3, 3] = velo_txt["R"].reshape(3, 3), velo_txt["T"]
    rect = np.eye(4)
    rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    np.testing.assert_allclose(rect @ tr, scene.tr_velo_to_cam, atol=2e-6)
    lines = (root / SPLIT_FILE).read_text().splitlines()
    assert lines[0] == (f"{RAW_DATE}/{RAW_DRIVE}/image_02/data/0000000000.jpg "
                        f"{RAW_DATE}/{RAW_DRIVE}/image_03/data/0000000000.jpg")
    assert len(lines) == 2


def test_write_kitti2015_layout(written):
    root, lefts = written["kitti2015"]
    base = root / "training"
    scene = render_scene(scene_seed(3, 0), W, H, "driving")
    assert lefts[0] == base / "image_2" / "000000_10.png"
    occ, occ_valid = read_kitti_disparity(base / "disp_occ_0" / "000000_10.png")
    noc, noc_valid = read_kitti_disparity(base / "disp_noc_0" / "000000_10.png")
    sky = ~np.isfinite(scene.depth_left)
    assert not occ_valid[sky].any()
    assert np.abs(occ - scene.disparity_left)[occ_valid].max() <= 1 / 512 + 1e-6
    assert (noc_valid <= occ_valid).all() and not noc_valid[scene.occluded_left].any()
    assert (occ_valid & ~noc_valid).sum() > 0
    obj = cv2.imread(str(base / "obj_map" / "000000_10.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(obj, scene.obj_map)
    cam = _parse_kitti_txt(base / "calib_cam_to_cam" / "000000.txt")
    assert cam["P_rect_02"][0] == pytest.approx(scene.camera.fx, rel=1e-6)


def test_write_sceneflow_layout(written):
    root, lefts = written["sceneflow"]
    scene = render_scene(scene_seed(3, 1), W, H, "flying")
    assert lefts[1] == root / "frames_cleanpass" / "TRAIN" / "A" / "0000" / "left" / "0001.png"
    disp = read_pfm(root / "disparity" / "TRAIN" / "A" / "0000" / "left" / "0001.pfm")
    np.testing.assert_array_equal(disp, scene.disparity_left)
    disp_r = read_pfm(root / "disparity" / "TRAIN" / "A" / "0000" / "right" / "0001.pfm")
    np.testing.assert_array_equal(disp_r, scene.disparity_right)
    cam = json.loads((root / "camera.json").read_text())
    assert cam["fx"] == pytest.approx(scene.camera.fx) and cam["baseline_m"] == pytest.approx(KITTI_BASELINE_M)


def test_written_layouts_load_through_the_readers(written):
    from svs_model.data import kitti_raw, kitti_stereo, sceneflow

    root, _ = written["kitti-raw"]
    raw = kitti_raw.KittiRawDataset(root, root / SPLIT_FILE, gt_depth="cam-z")  # camera z: the rendered depth
    assert len(raw) == 2
    scene = render_scene(scene_seed(3, 0), W, H, "driving")
    sample = raw[0]
    np.testing.assert_array_equal(sample.left, scene.left)
    assert sample.camera.fx == pytest.approx(scene.camera.fx, rel=1e-5)
    assert sample.camera.baseline_m == pytest.approx(scene.camera.baseline_m, rel=1e-5)
    # the reader uses monodepth's round(u) - 1 pixel convention: compare one pixel down-right
    rows, cols = np.nonzero(sample.depth_m[:-1, :-1] > 0)
    assert len(rows) > 1000
    gt = scene.depth_left[rows + 1, cols + 1]
    seen = np.isfinite(gt)
    assert seen.mean() > 0.95
    rel = np.abs(sample.depth_m[rows, cols] - gt)[seen] / gt[seen]
    assert np.median(rel) < 0.03

    root, _ = written["kitti2015"]
    stereo = kitti_stereo.KittiStereoDataset(root)
    assert len(stereo) == 2
    sample = stereo[0]
    np.testing.assert_array_equal(sample.right, scene.right)
    np.testing.assert_array_equal(sample.obj_map > 0, scene.obj_map > 0)
    assert np.abs(sample.disparity_px - scene.disparity_left)[sample.valid].max() <= 1 / 512 + 1e-6
    assert not sample.noc_mask[scene.occluded_left].any()
    assert sample.camera.focal_baseline == pytest.approx(scene.camera.focal_baseline, rel=1e-5)

    root, _ = written["sceneflow"]
    flying = sceneflow.SceneFlowDataset(root)
    assert len(flying) == 2
    scene = render_scene(scene_seed(3, 0), W, H, "flying")
    sample = flying[0]
    np.testing.assert_array_equal(sample.disparity_px, scene.disparity_left)
    assert sample.camera == scene.camera


def test_cli_synth_writes_and_reports_bad_input(tmp_path):
    from typer.testing import CliRunner

    from svs_model.cli.main import app

    out = tmp_path / "k15"
    result = CliRunner().invoke(app, ["synth", "--out", str(out), "--num", "1", "--size", "64x32",
                                      "--layout", "kitti2015", "--clean"])
    assert result.exit_code == 0, result.output
    assert read_image_rgb(out / "training" / "image_2" / "000000_10.png").shape == (32, 64, 3)
    svs = Path(sys.executable).with_name("svs")
    for args, word in ((["--size", "64by32"], "--size"), (["--layout", "middlebury"], "layout")):
        proc = subprocess.run([str(svs), "synth", "--out", str(tmp_path / "bad"), *args],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2
        assert proc.stderr.strip().startswith("error:") and word in proc.stderr
        assert "Traceback" not in proc.stderr
