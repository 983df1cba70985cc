"""The inference pipeline: complete Prediction records in all three modes, the evaluation
protocol's disparity scaling (x W_orig / W_net), depth = f B / d, and input validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from svs_model.camera import Camera, kitti_default_camera
from svs_model.checkpoint import save_checkpoint
from svs_model.config import get_preset
from svs_model.errors import SVSError
from svs_model.geometry import disparity_to_depth, resize_disparity
from svs_model.networks import SVSNet
from svs_model.pipeline import load_pipeline
from svs_model.prediction import Prediction

H, W = 150, 500  # an original size unlike the network's (320x96 VSN, 640x192 SMN)


@pytest.fixture(scope="module")
def pipe(tmp_path_factory):
    torch.manual_seed(0)
    model = SVSNet(get_preset("tiny"))
    with torch.no_grad():  # a head bias that spreads P over many disparities
        model.vsn.head[1].bias.copy_(torch.linspace(0.0, 3.0, 33))
        model.smn.predicts[-1].bias.fill_(3.0)
    folder = save_checkpoint(tmp_path_factory.mktemp("ck") / "tiny-test", model, "e2e")
    return load_pipeline(str(folder))


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)


def check_record(p: Prediction, mode: str) -> None:
    assert p.mode == mode and p.net_size_wh == (320, 96)
    assert p.image.shape == (H, W, 3) and p.image.dtype == np.uint8
    assert p.right_view.shape == (96, 320, 3) and p.right_view.dtype == np.uint8
    assert p.prob_volume.shape == (33, 96, 320) and p.prob_volume.dtype == np.float32
    np.testing.assert_allclose(p.prob_volume.sum(0), 1.0, atol=1e-4)
    assert p.prob_disparity.shape == (96, 320) and p.prob_disparity.dtype == np.float32
    assert p.disparity_px.shape == (H, W) and p.disparity_px.dtype == np.float32
    assert (p.disparity_px >= 0).all() and np.isfinite(p.disparity_px).all()
    assert {"vsn", "smn", "total"} <= set(p.timings_ms)


@pytest.mark.parametrize("mode", ["svs", "stereo_gt_right"])
def test_network_modes_scale_smn_disparity_to_the_original_width(pipe, image, mode):
    right = np.roll(image, -5, axis=1)
    p = pipe.predict(image, right=right if mode == "stereo_gt_right" else None, mode=mode)
    check_record(p, mode)
    assert [lvl.shape for lvl in p.pyramid] == [(192 >> k, 640 >> k) for k in range(6, -1, -1)]
    # protocol: nearest resize of the 640-wide SMN output, times W_orig / W_net: every
    # output value is an SMN value times W / 640 (whatever the index convention) ...
    smn = p.pyramid[-1]
    unscaled = p.disparity_px / np.float32(W / 640)
    assert np.isin(np.round(unscaled, 4), np.round(smn, 4)).mean() > 0.999
    assert not np.isin(np.round(p.disparity_px, 4), np.round(smn, 4)).mean() > 0.5
    # ... and it is the shared protocol helper's resize
    np.testing.assert_array_equal(p.disparity_px, resize_disparity(smn, W, H))
    assert p.camera_source == "assumed" and p.depth_m is not None  # no camera: the resolver's default


def test_stereo_gt_right_reports_the_real_right_view(pipe, image):
    import cv2

    right = np.roll(image, -5, axis=1)
    p = pipe.predict(image, right=right, mode="stereo_gt_right")
    np.testing.assert_array_equal(p.right_view, cv2.resize(right, (320, 96), interpolation=cv2.INTER_AREA))


def test_prob_disp_mode_is_the_rescaled_expectation_of_p(pipe, image):
    p = pipe.predict(image, mode="prob_disp")
    check_record(p, "prob_disp")
    assert p.pyramid == []
    manual = (p.prob_volume * np.arange(33, dtype=np.float32)[:, None, None]).sum(0)
    np.testing.assert_allclose(p.prob_disparity, manual, rtol=1e-4, atol=1e-4)
    assert manual.max() > 1.0  # a non-trivial volume
    np.testing.assert_allclose(p.disparity_px, resize_disparity(manual, W, H), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(p.disparity_px.max(), manual.max() * W / 320, rtol=1e-4)


def test_depth_is_focal_times_baseline_over_disparity(pipe, image):
    cam = Camera(fx=400.0, fy=400.0, cx=W / 2, cy=H / 2, baseline_m=0.5, width=W, height=H)
    p = pipe.predict(image, camera=cam)
    assert p.camera == cam
    ok = p.disparity_px > 0
    assert ok.mean() > 0.5
    np.testing.assert_allclose(p.depth_m[ok], 400.0 * 0.5 / p.disparity_px[ok], rtol=1e-5)
    assert (p.depth_m[~ok] == 0).all()


def test_a_camera_of_another_size_is_rescaled(pipe, image):
    cam = kitti_default_camera()  # 1242 x 375
    p = pipe.predict(image, camera=cam)
    assert (p.camera.width, p.camera.height) == (W, H)
    np.testing.assert_allclose(p.camera.fx, cam.fx * W / 1242)
    np.testing.assert_allclose(p.depth_m, disparity_to_depth(p.disparity_px, p.camera.fx, cam.baseline_m))


def test_float_input_and_batches_match_single_uint8_frames(pipe, image):
    a = pipe.predict(image)
    b = pipe.predict(image.astype(np.float32) / 255.0)
    np.testing.assert_array_equal(a.disparity_px, b.disparity_px)
    other = np.ascontiguousarray(image[::-1])
    batch = pipe.predict_batch([image, other], mode="svs")
    np.testing.assert_allclose(batch[0].disparity_px, a.disparity_px, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(batch[1].disparity_px, pipe.predict(other).disparity_px, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(("bad", "message"), [
    (np.zeros((H, W, 4), np.uint8), r"\(H, W, 3\) RGB"),
    (np.zeros((H, W), np.uint8), r"\(H, W, 3\) RGB"),
    (np.zeros((H, W, 3), np.int16), "uint8 or float"),
    (np.full((H, W, 3), np.nan, np.float32), "NaN"),
    (np.full((H, W, 3), 2.0, np.float32), r"\[0, 1\]"),
    (np.zeros((20, W, 3), np.uint8), "at least 32x32"),
    ([[1, 2, 3]], "numpy array"),
])
def test_bad_images_are_refused_with_one_line(pipe, bad, message):
    with pytest.raises(SVSError, match=message):
        pipe.predict(bad)


def test_bad_right_views_and_modes(pipe, image):
    with pytest.raises(SVSError, match="needs the real right view"):
        pipe.predict(image, mode="stereo_gt_right")
    with pytest.raises(SVSError, match="differs from the left"):
        pipe.predict(image, right=image[:, :-2], mode="stereo_gt_right")
    with pytest.raises(SVSError, match="mode must be one of"):
        pipe.predict(image, mode="mono")


def test_wrong_preset_checkpoint_is_refused(tmp_path):
    folder = save_checkpoint(tmp_path / "ck", SVSNet(get_preset("tiny")), "e2e")
    with pytest.raises(SVSError, match="expected 'paper'"):
        load_pipeline(str(folder), preset="paper")
    with pytest.raises(SVSError, match="precision"):
        load_pipeline(str(folder), precision="fp8")


def test_without_checkpoint_random_weights_warn(capsys, monkeypatch, tmp_path):
    import svs_model.pipeline as pipeline_mod

    monkeypatch.setattr(pipeline_mod, "SHIPPED_DIR", tmp_path)  # as if nothing were shipped
    pipe = load_pipeline()
    assert pipe.config.preset == "tiny" and pipe.info == {}
    err = capsys.readouterr().err
    assert "random weights" in err and err.count("\n") == 1


def test_bf16_precision_stays_close_to_fp32(pipe, image):
    from dataclasses import replace

    from svs_model.networks.layers import GroupedDeconv

    fast = replace(pipe, precision="bf16")
    # a cast copy: the fp32 pipeline's weights are untouched
    assert fast.model is not pipe.model
    assert pipe.model.smn.conv1[0].weight.dtype == torch.float32
    assert fast.model.smn.conv1[0].weight.dtype == torch.bfloat16
    assert fast.model.vsn.backbone.features[0].weight.dtype == torch.bfloat16
    assert all(m.weight.dtype == torch.float32 for m in fast.model.modules() if isinstance(m, GroupedDeconv))
    a, b = pipe.predict(image), fast.predict(image)
    assert b.prob_volume.dtype == np.float32 and b.disparity_px.dtype == np.float32
    np.testing.assert_allclose(b.prob_volume.sum(0), 1.0, atol=1e-5)  # softmax kept in fp32
    assert np.abs(a.disparity_px - b.disparity_px).mean() < 0.02 * max(1.0, float(a.disparity_px.mean()))
    # the synthetic right view is rendered in fp32 from bf16 probabilities: within a grey level or two
    assert np.abs(a.right_view.astype(int) - b.right_view.astype(int)).mean() < 2.0
    with pytest.raises(SVSError, match="precision"):
        replace(pipe, precision="fp16")


# mean |bf16 - fp32| disparity as a share of the mean disparity, per shipped end-to-end model:
# mobile-real-e2e stays within 1 %; mobile2-e2e measured 4.5 % (its ImageNet MobileNetV2 tower
# in the SMN rounds the matching features; README "Speed": bf16 is not its fast path either)
BF16_TOLERANCE = {"mobile-real-e2e": 0.01, "mobile2-e2e": 0.06}


@pytest.mark.parametrize("name", sorted(BF16_TOLERANCE))
def test_shipped_bf16_pipeline_matches_fp32_on_a_synth_frame(name):
    from svs_model.checkpoint import SHIPPED_DIR
    from svs_model.synth.scene import render_scene

    if not (SHIPPED_DIR / name / "config.json").is_file():
        pytest.skip(f"no shipped {name} checkpoint")
    scene = render_scene(9_000_123, 640, 192)
    fp32, bf16 = load_pipeline(name), load_pipeline(name, precision="bf16")
    a, b = fp32.predict(scene.left), bf16.predict(scene.left)
    mean_disp = float(a.disparity_px.mean())
    assert mean_disp > 2.0  # a trained model, not a constant
    assert np.abs(a.disparity_px - b.disparity_px).mean() < BF16_TOLERANCE[name] * mean_disp
