"""Real photos, take 3 (preset ``mobile2``): the matching SMN (MobileNetV2 features, the
correlation's soft-argmin), ground truth beside teacher labels, frame-range hold-out, the
odometry grey-pair calibration, in-memory caches and ``svs eval --frames``; on data made here."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from svs_model.config import SMNConfig, get_preset
from svs_model.data.calib import camera_from_calib
from svs_model.data.real_pairs import FrameRange, RealPairsDataset
from svs_model.errors import SVSError
from svs_model.io_utils import write_kitti_disparity
from svs_model.networks.dispnet import DispFullNet
from svs_model.networks.mobilenet import MobileNetV2Encoder
from svs_model.ops import correlation1d
from svs_model.train.datasets import MemoryCachedSource, open_real_pairs
from svs_model.train.teacher_labels import TeacherLabelledSource, merge_labels

W, H, D = 96, 48, 6
IMAGENET = (Path(__file__).resolve().parents[1] / ".." / "shared" / "weights" / "mobilenet_v2_imagenet"
            / "tf2_mobilenet_v2_1.0_224_ptq.tflite")


def _kitti2015_folder(root: Path, frames: list[int], gt: bool = True) -> None:
    """A KITTI 2015 training layout at constant disparity D, GT on the lower half only."""
    rng = np.random.default_rng(0)
    for f in frames:
        wide = cv2.GaussianBlur(rng.integers(0, 255, (H, W + D, 3), dtype=np.uint8), (3, 3), 0)
        name = f"{f:06d}_10.png"
        for folder, img in (("image_2", wide[:, :W]), ("image_3", wide[:, D:])):
            (root / folder).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / folder / name), img)
        if gt:
            disp = np.zeros((H, W), np.float32)
            disp[H // 2:] = D + 0.25  # a value the teacher (exactly D) does not have
            (root / "disp_occ_0").mkdir(exist_ok=True)
            (root / "obj_map").mkdir(exist_ok=True)
            write_kitti_disparity(root / "disp_occ_0" / name, disp)
            obj = np.zeros((H, W), np.uint8)
            obj[H // 2:, :20] = 1
            cv2.imwrite(str(root / "obj_map" / name), obj)


def test_frame_range_parse_and_hold_out_split(tmp_path):
    _kitti2015_folder(tmp_path / "data" / "kitti2015_train", [1, 2, 5, 7, 9, 12])
    rng = FrameRange.parse("kitti2015_train:000005-9")
    assert (rng.first, rng.last) == (5, 9) and str(rng) == "kitti2015_train:000005-000009"
    for bad in ("kitti2015_train", "x:9-5", "x:a-b"):
        with pytest.raises(SVSError, match="SEQUENCE:FIRST-LAST"):
            FrameRange.parse(bad)
    val = RealPairsDataset(tmp_path / "data", split="val", hold_out=("kitti2015_train:5-9",))
    train = RealPairsDataset(tmp_path / "data", split="train", hold_out=("kitti2015_train:5-9",))
    assert [p.left.name for p in val.pairs] == ["000005_10.png", "000007_10.png", "000009_10.png"]
    # the range replaces the last-15 % rule for that sequence: every other frame trains
    assert [p.left.name for p in train.pairs] == ["000001_10.png", "000002_10.png", "000012_10.png"]
    with pytest.raises(SVSError, match="names no sequence"):
        RealPairsDataset(tmp_path / "data", split="val", hold_out=("kitti2012:5-9",))
    # lenient for recipes whose range names a folder this run does not use
    lenient = RealPairsDataset(tmp_path / "data", split="train", hold_out=("kitti2012:5-9",), strict_hold_out=False)
    assert len(lenient) == 6  # under 8 frames: no last-15 % held out, all train


def test_ground_truth_rides_with_the_pair_and_wins_over_the_teacher(tmp_path):
    root = tmp_path / "data" / "kitti2015_train"
    _kitti2015_folder(root, [3])
    s = RealPairsDataset(tmp_path / "data")[0]
    assert s.meta["gt"] == "kitti"
    assert s.valid[H // 2:].all() and not s.valid[:H // 2].any()
    assert np.allclose(s.disparity_px[H // 2:], D + 0.25, atol=1 / 256)
    assert s.obj_map[H // 2:, :20].all() and s.obj_map.sum() == (H - H // 2) * 20
    teacher = tmp_path / "teacher" / "kitti2015_train" / "image_2"
    teacher.mkdir(parents=True)
    full = np.full((H, W), float(D), np.float32)
    write_kitti_disparity(teacher / "000003_10_disp_left.png", full)
    write_kitti_disparity(teacher / "000003_10_disp_right.png", full)
    t = TeacherLabelledSource(RealPairsDataset(tmp_path / "data"), tmp_path / "teacher")[0]
    assert t.meta["gt"] == "kitti+teacher"
    lower, upper = t.disparity_px[H // 2:], t.disparity_px[:H // 2, D:]
    assert np.allclose(lower, D + 0.25, atol=1 / 256)  # ground truth where it exists
    assert np.allclose(upper, D) and t.valid[:H // 2, D:].all()  # the teacher in between


def test_merge_labels_by_hand():
    gt = np.array([[5.0, 0.0, 0.0]], np.float32)
    gt_valid = np.array([[True, False, False]])
    teacher = np.array([[4.0, 3.0, 2.0]], np.float32)
    teacher_valid = np.array([[True, True, False]])
    disp, valid = merge_labels(gt, gt_valid, teacher, teacher_valid)
    assert disp.tolist() == [[5.0, 3.0, 0.0]] and valid.tolist() == [[True, True, False]]


def test_odometry_grey_pair_calibration_p0_p1(tmp_path):
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: 707.0912 0 601.8873 0 0 707.0912 183.1104 0 0 0 1 0\n"
                     "P1: 707.0912 0 601.8873 -379.8145 0 707.0912 183.1104 0 0 0 1 0\n")
    cam = camera_from_calib(calib, 1226, 370)
    assert cam.fx == pytest.approx(707.0912) and cam.cx == pytest.approx(601.8873)
    assert cam.baseline_m == pytest.approx(379.8145 / 707.0912)


def test_memory_cache_reads_each_sample_once_within_its_budget():
    class Counting:
        ids = ["a", "b", "c"]

        def __init__(self):
            self.reads = 0

        def __len__(self):
            return 3

        def __getitem__(self, i):
            from svs_model.data.sample import StereoSample

            self.reads += 1
            return StereoSample(left=np.zeros((4, 4, 3), np.uint8), right=np.zeros((4, 4, 3), np.uint8))

    src = Counting()
    cached = MemoryCachedSource(src, budget_bytes=2 * 96)  # room for two samples of 96 bytes
    for _ in range(3):
        for i in range(3):
            cached[i]
    assert src.reads == 3 + 2  # samples 0, 1 once; sample 2 every time (over budget)
    assert cached.cached_bytes == 192


def _small_cfg(**kw) -> SMNConfig:
    base = dict(encoder_channels=(16, 16, 16, 16, 16, 16), redir_channels=4,
                decoder_channels=(8, 8, 8, 8, 8, 4), max_displacement=6, symmetric=False,
                features="mobilenet_v2", match_hint=True)
    return SMNConfig(**{**base, **kw})


def test_match_hint_is_the_soft_argmin_of_the_correlation():
    torch.manual_seed(0)
    net = DispFullNet(_small_cfg())
    left, right = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    pyramid, hint = net(left, right, with_matching=True)
    assert [tuple(p.shape[-2:]) for p in pyramid][-1] == (64, 128) and hint.shape == (2, 1, 16, 32)
    # independently: softmax over displacements 0..6 of temperature x correlation, times 4 px
    _, conv2 = net.features(torch.cat([left, right]))
    corr = correlation1d(conv2[:2], conv2[2:], 6, False)
    t = float(net.match_log_temperature.detach().exp())
    z = t * corr.detach().numpy().astype(np.float64)
    p = np.exp(z - z.max(1, keepdims=True))  # stable softmax
    p /= p.sum(1, keepdims=True)
    expected = 4.0 * (p * np.arange(7)[None, :, None, None]).sum(1, keepdims=True)
    assert np.allclose(hint.detach().numpy(), expected, atol=1e-4)
    assert float(hint.detach().min()) >= 0.0 and float(hint.detach().max()) <= 24.0 + 1e-4


def test_matching_loss_trains_the_features_and_the_hint_is_an_input_only():
    net = DispFullNet(_small_cfg())
    left, right = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    pyramid, hint = net(left, right, with_matching=True)
    hint.mean().backward()
    assert net.mobilenet.stem.weight.grad.abs().sum() > 0  # the features learn to match
    assert net.match_log_temperature.grad is not None
    assert net.conv3[0].weight.grad is None  # the hint enters conv3 detached
    net.zero_grad(set_to_none=True)
    pyramid, hint = net(left, right, with_matching=True)
    pyramid[-1].mean().backward()
    assert net.match_log_temperature.grad is None  # no gradient through the detached hint


def test_mobilenet_features_need_16_channels_and_without_hint_no_matching():
    with pytest.raises(SVSError, match="encoder_channels\\[0\\] must be 16"):
        DispFullNet(_small_cfg(encoder_channels=(8, 16, 16, 16, 16, 16)))
    with pytest.raises(SVSError, match="features must be one of"):
        DispFullNet(_small_cfg(features="resnet"))
    net = DispFullNet(_small_cfg(match_hint=False))
    with pytest.raises(SVSError, match="with_matching"):
        net(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64), with_matching=True)


def test_mobile2_preset_shapes_and_older_presets_unchanged():
    cfg = get_preset("mobile2")
    net = DispFullNet(cfg.smn)
    out = net(torch.rand(1, 3, 128, 384), torch.rand(1, 3, 128, 384))
    assert len(out) == 7 and out[-1].shape == (1, 1, 128, 384) and (out[-1] >= 0).all()
    for name in ("tiny", "mobile", "paper"):
        assert get_preset(name).smn.features == "dispnet" and not get_preset(name).smn.match_hint


@pytest.mark.skipif(not IMAGENET.is_file(), reason="needs the ImageNet MobileNetV2 file (shared/weights)")
def test_truncated_encoder_takes_the_first_blocks_of_the_imagenet_weights():
    from svs_model.networks.tflite_weights import load_imagenet_encoder

    full, head = MobileNetV2Encoder(), MobileNetV2Encoder(num_blocks=3)
    load_imagenet_encoder(full, IMAGENET)
    load_imagenet_encoder(head, IMAGENET)
    x = torch.rand(1, 3, 64, 96) * 2 - 1
    with torch.no_grad():
        a, b = full(x)[:2], head(x)
    assert len(b) == 2 and all(torch.equal(u, v) for u, v in zip(a, b, strict=True))


def test_open_real_pairs_with_hold_out_and_cache(tmp_path):
    _kitti2015_folder(tmp_path / "data" / "kitti2015_train", [1, 2, 5, 7])
    train = open_real_pairs(tmp_path / "data", "train", False, None, hold_out=("kitti2015_train:5-7",),
                            memory_cache_gb=0.01)
    assert isinstance(train, MemoryCachedSource) and len(train) == 2
    assert train[0] is train[0]  # the second read is the cached sample


def test_eval_frames_option(tmp_path):
    from svs_model.eval.runner import open_dataset, parse_frame_range

    root = tmp_path / "kitti2015_train"
    _kitti2015_folder(root, [1, 5, 7, 12])
    data = open_dataset("kitti2015", root, frames=parse_frame_range("5-8"))
    assert len(data) == 2 and [s.source_id for s in (data[0], data[1])] == list(data.ids)
    assert all("00000" in i for i in data.ids)
    with pytest.raises(SVSError, match="no KITTI frames numbered"):
        open_dataset("kitti2015", root, frames=(100, 200))
    with pytest.raises(SVSError, match="FIRST-LAST"):
        parse_frame_range("7-5")


def test_boundary_band_against_brute_force_distance():
    from svs_model.eval.edges import boundary_band

    obj = np.zeros((20, 30), np.uint8)
    obj[5:12, 8:20] = 1
    obj[5:12, 20:24] = 2  # a second object touching the first
    band = boundary_band(obj, radius_px=2)
    edge = np.zeros_like(band)
    for y in range(20):
        for x in range(30):
            edge[y, x] = any(0 <= y + dy < 20 and 0 <= x + dx < 30 and obj[y + dy, x + dx] != obj[y, x]
                             for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)))
    ys, xs = np.nonzero(edge)
    brute = np.zeros_like(band)
    for y in range(20):
        for x in range(30):
            brute[y, x] = (np.maximum(np.abs(ys - y), np.abs(xs - x)) <= 2).any()
    assert np.array_equal(band, brute)
    assert np.array_equal(boundary_band(obj, 0), edge)


def test_edge_scores_tell_a_blurred_step_from_a_sharp_one():
    from svs_model.eval.edges import edge_error_counts, edge_scores

    gt = np.full((40, 80), 10.0, np.float32)
    gt[:, 40:] = 40.0  # a car in front of the road
    obj = np.zeros((40, 80), np.uint8)
    obj[:, 40:] = 1
    sharp = gt + 0.5
    blurred = cv2.GaussianBlur(gt, (0, 0), 4.0) + 0.5
    s_sharp = edge_scores([edge_error_counts(sharp, gt, obj)])
    s_blur = edge_scores([edge_error_counts(blurred, gt, obj)])
    assert s_sharp["epe_edge_px"] == pytest.approx(0.5) and s_sharp["d1_edge_pct"] == 0.0
    assert s_blur["epe_edge_px"] > 4.0 and s_blur["d1_edge_pct"] > 30.0
    assert s_blur["epe_flat_px"] < s_blur["epe_edge_px"]
    assert s_sharp["n_edge"] == 40 * 8  # columns 36..43: 3 px either side of the two edge columns
    gt_holes = gt.copy()
    gt_holes[:, :20] = 0  # no ground truth there: not counted
    assert edge_scores([edge_error_counts(sharp, gt_holes, obj)])["n_flat"] == 40 * (80 - 8 - 20)
