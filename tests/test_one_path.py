"""The one inference path (docs/method.md, svs_model/pipeline.py): for the resized (tiny)
presets the warp is a plain resize and gives, bit for bit, what the old resize path gave
(written out here independently: resize_rgb to the VSN and SMN sizes, the networks, the
protocol's nearest resize x W / W_net); every Prediction carries its warp."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from svs_model.camera import assumed_camera, kitti_default_camera
from svs_model.checkpoint import save_checkpoint
from svs_model.config import get_preset
from svs_model.geometry import disparity_to_depth, resize_disparity, resize_rgb
from svs_model.networks import SVSNet
from svs_model.pipeline import load_pipeline, to_tensor, to_uint8_rgb

H, W = 187, 621  # half KITTI: unlike the network's 320x96 / 640x192


@pytest.fixture(scope="module")
def pipe(tmp_path_factory):
    torch.manual_seed(3)
    model = SVSNet(get_preset("tiny"))
    with torch.no_grad():  # spread P over many disparities, so the disparities are not all 0
        model.vsn.head[1].bias.copy_(torch.linspace(0.0, 3.0, 33))
        model.smn.predicts[-1].bias.fill_(3.0)
    return load_pipeline(str(save_checkpoint(tmp_path_factory.mktemp("ck") / "tiny-one", model, "e2e")))


@pytest.fixture(scope="module")
def scene():
    from svs_model.synth.scene import render_scene

    return render_scene(20_261, W, H)


def old_resize_path(pipe, image, right, mode):
    """The resize path as pipeline.py had it before the one path (commit 0908e06)."""
    (w, h), (sw, sh) = pipe.config.vsn_size_wh, pipe.config.smn_size_wh
    with torch.inference_mode():
        vsn = pipe.model.synthesize(to_tensor([resize_rgb(image, w, h)], pipe.device))
        net = vsn["prob_disparity"][0, 0].float().numpy()
        right_view = to_uint8_rgb(vsn["right"])[0]
        if mode != "prob_disp":
            left_smn = to_tensor([resize_rgb(image, sw, sh)], pipe.device)
            right_smn = (to_tensor([resize_rgb(right, sw, sh)], pipe.device) if mode == "stereo_gt_right"
                         else pipe.model.upsample(vsn["right"]))
            net = pipe.model.match(left_smn, right_smn)["disparity"][0, 0].float().numpy()
            if mode == "stereo_gt_right":
                right_view = resize_rgb(right, w, h)
    return resize_disparity(net, image.shape[1], image.shape[0]), vsn["prob_disparity"][0, 0].numpy(), right_view


@pytest.mark.parametrize("mode", ["svs", "stereo_gt_right", "prob_disp"])
def test_the_resize_warp_gives_the_old_resize_paths_numbers(pipe, scene, mode):
    cam = kitti_default_camera(W, H)
    p = pipe.predict(scene.left, right=scene.right if mode == "stereo_gt_right" else None, camera=cam, mode=mode)
    disparity, prob_disparity, right_view = old_resize_path(pipe, scene.left, scene.right, mode)
    assert p.net_warp is not None and p.net_warp.is_resize
    assert float(np.abs(disparity).max()) > 1.0  # a real map, not zeros
    np.testing.assert_array_equal(p.disparity_px, disparity)
    np.testing.assert_array_equal(p.prob_disparity, prob_disparity)
    np.testing.assert_array_equal(p.right_view, right_view)
    np.testing.assert_array_equal(p.depth_m, disparity_to_depth(disparity, cam.fx, cam.baseline_m))
    # the primitive disparity is the same protocol resize of the VSN's expectation
    np.testing.assert_array_equal(p.primitive_disparity_px(), resize_disparity(prob_disparity, W, H))
    assert p.px_per_channel == pytest.approx(W / 320)


def test_batches_of_mixed_sizes_equal_single_frames(pipe, scene):
    small = np.ascontiguousarray(scene.left[:120, :400])
    batch = pipe.predict_batch([scene.left, small, scene.left])
    for im, p in zip([scene.left, small, scene.left], batch, strict=True):
        q = pipe.predict(im)
        np.testing.assert_allclose(p.disparity_px, q.disparity_px, rtol=1e-5, atol=1e-5)
        assert p.disparity_px.shape == im.shape[:2]


def test_no_camera_takes_the_resolvers_default(pipe, scene):
    p = pipe.predict(scene.left)
    assert p.camera_source == "assumed" and p.camera == assumed_camera(W, H)
    assert p.resolved_camera.detail.startswith("KITTI")
    np.testing.assert_array_equal(p.depth_m, disparity_to_depth(p.disparity_px, p.camera.fx, p.camera.baseline_m))
