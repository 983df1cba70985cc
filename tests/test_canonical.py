"""The canonical camera (``svs_model.canonical``), the baseline-ratio selection, and the
canonical pipeline's mapping back to the input's pixels and metres."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from svs_model.camera import Camera, kitti_default_camera
from svs_model.canonical import (
    FRAME_MULTIPLE,
    canonical_camera,
    canonical_sample,
    canonical_warp,
    coverage,
    unwarp_map,
    warp_image,
)
from svs_model.data.sample import StereoSample
from svs_model.ops.selection import baseline_ratio_weights, selection, selection_scaled

CANON = canonical_camera(640, 192)
CAMERAS = [kitti_default_camera(), Camera(645.24, 645.24, 661.96, 264.13, 0.5706, 1344, 372),
           Camera(700.0, 700.0, 640.0, 360.0, 0.12, 1280, 720), Camera(300.0, 310.0, 100.0, 90.0, 0.3, 220, 180)]


def _project(cam: Camera, xyz: np.ndarray) -> np.ndarray:
    return np.stack([cam.fx * xyz[:, 0] / xyz[:, 2] + cam.cx, cam.fy * xyz[:, 1] / xyz[:, 2] + cam.cy], 1)


@pytest.mark.parametrize("cam", CAMERAS)
def test_a_point_lands_where_the_canonical_camera_sees_it(cam):
    rng = np.random.default_rng(0)
    xyz = np.stack([rng.uniform(-5, 5, 50), rng.uniform(-1, 2, 50), rng.uniform(3, 60, 50)], 1)
    for extend in (False, True):
        warp = canonical_warp(cam, CANON, extend=extend)
        uv = _project(cam, xyz)
        frame_uv = uv * [warp.sx, warp.sy] + [warp.tx, warp.ty]
        ox, oy = warp.window_xy
        assert np.allclose(frame_uv - [ox, oy], _project(CANON, xyz), atol=1e-9)
        fw, fh = warp.frame_wh
        assert (fw - CANON.width) % FRAME_MULTIPLE == 0 and (fh - CANON.height) % FRAME_MULTIPLE == 0


def test_kitti_is_nearly_unchanged_and_wide_frames_grow_to_cover_the_input():
    warp = canonical_warp(kitti_default_camera(), CANON, extend=True)
    assert warp.frame_wh == (640, 192) and warp.sx == pytest.approx(640 / 1242)
    zed = CAMERAS[2]
    warp = canonical_warp(zed, CANON, extend=True)
    assert warp.frame_wh[1] > 192 and warp.window_xy[1] > 0
    # every input pixel maps inside the grown frame (up to the 4 px tolerance)
    corners = np.array([[-0.5, -0.5], [zed.width - 0.5, zed.height - 0.5]]) * [warp.sx, warp.sy] + [warp.tx, warp.ty]
    assert (corners[0] >= -0.5 - 4).all() and (corners[1] <= np.array(warp.frame_wh) - 0.5 + 4).all()


def test_warp_and_unwarp_round_trip_a_smooth_map():
    cam = CAMERAS[1]
    warp = canonical_warp(cam, CANON, extend=True)
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32)
    field = (np.sin(xs / 90.0) + np.cos(ys / 70.0) + 2.0).astype(np.float32)
    img = np.clip(field[..., None].repeat(3, 2) * 60, 0, 255).astype(np.uint8)
    frame = warp_image(img, warp)
    assert frame.shape == (warp.frame_wh[1], warp.frame_wh[0], 3)
    back = unwarp_map(frame[..., 0].astype(np.float32), warp)
    inner = (slice(10, -10), slice(10, -10))
    assert np.abs(back[inner] - img[..., 0][inner].astype(np.float32)).mean() < 2.0
    assert coverage(warp).mean() > 0.5


def test_canonical_sample_disparity_follows_the_canonical_focal():
    cam = CAMERAS[1]
    depth = np.full((cam.height, cam.width), 12.0, np.float32)
    disp = (cam.fx * cam.baseline_m / depth).astype(np.float32)
    img = np.full((cam.height, cam.width, 3), 128, np.uint8)
    s = canonical_sample(StereoSample(left=img, right=img, disparity_px=disp, valid=disp > 0, camera=cam), CANON)
    assert s.left.shape == (192, 640, 3) and s.camera.fx == CANON.fx and s.camera.baseline_m == cam.baseline_m
    cov = s.meta["coverage"]
    assert np.allclose(s.disparity_px[cov], CANON.fx * cam.baseline_m / 12.0, rtol=1e-5)
    assert not s.valid[~cov].any()


def test_selection_scaled_against_an_explicit_sum():
    torch.manual_seed(0)
    prob = torch.softmax(torch.randn(3, 5, 4, 24), 1)
    image = torch.randn(3, 2, 4, 24)
    ratio = torch.tensor([1.0, 2.0, 0.5])
    out = selection_scaled(prob, image, ratio)
    padded = torch.cat([image, torch.zeros(3, 2, 4, 16)], -1)
    for b in range(3):
        ref = torch.zeros(2, 4, 24)
        for d in range(5):
            t = d * float(ratio[b])
            k, a = int(np.floor(t)), t - np.floor(t)
            ref += prob[b, d] * ((1 - a) * padded[b, :, :, k:k + 24] + a * padded[b, :, :, k + 1:k + 25])
        assert torch.allclose(out[b], ref, atol=1e-6)
    assert torch.equal(selection_scaled(prob, image, torch.ones(3)), selection(prob, image))
    assert torch.allclose(baseline_ratio_weights(5, ratio).sum(-1), torch.ones(3, 5))
    prob.requires_grad_(True)
    selection_scaled(prob, image, ratio).sum().backward()
    assert prob.grad is not None and torch.isfinite(prob.grad).all()


def test_pipeline_maps_a_canonical_prediction_to_each_camera(monkeypatch):
    """A network that predicts one canonical disparity everywhere: every input camera must
    get the same depth (fx_c B_c / d_c), and its disparity in its own pixels and baseline."""
    from svs_model.config import get_preset
    from svs_model.networks.svsnet import SVSNet
    from svs_model.pipeline import SVSPipeline

    model = SVSNet(get_preset("mobile")).eval()
    pipe = SVSPipeline(model=model, config=model.cfg, info={}, device=torch.device("cpu"))
    d_c = 20.0

    def fake(mode, left_vsn, left_smn, right_smn):
        h, w = left_vsn.shape[-2:]
        prob = torch.zeros(1, 33, h, w)
        prob[:, 10] = 1.0
        vsn = {"prob": prob, "right": left_vsn, "prob_disparity": torch.full((1, 1, h, w), 10.0)}
        if mode == "prob_disp":
            return vsn, None, time.perf_counter()
        disp = torch.full((1, 1, 2 * h, 2 * w), d_c)
        return vsn, {"disparity": disp, "pyramid": [disp]}, time.perf_counter()

    monkeypatch.setattr(pipe, "_run_networks", fake)
    for cam in CAMERAS:
        img = np.zeros((cam.height, cam.width, 3), np.uint8)
        p = pipe.predict(img, camera=cam)
        assert np.allclose(p.depth_m, CANON.fx * CANON.baseline_m / d_c, rtol=1e-4)
        warp = canonical_warp(cam, CANON)
        assert np.allclose(p.disparity_px, d_c / warp.sx * cam.baseline_m / CANON.baseline_m, rtol=1e-4)
        # stereo on a real right view: the SMN saw the camera's own baseline
        s = pipe.predict(img, right=img, camera=cam, mode="stereo_gt_right")
        assert np.allclose(s.depth_m, CANON.fx * cam.baseline_m / d_c, rtol=1e-4)
        # prob_disp: 10 VSN px = 20 frame px, the same depth as the SMN's 20
        q = pipe.predict(img, camera=cam, mode="prob_disp")
        assert np.allclose(q.depth_m, CANON.fx * CANON.baseline_m / d_c, rtol=1e-4)
        x, y = q.net_xy(cam.cx, cam.cy)
        assert (x, y) == pytest.approx(((CANON.cx + 0.5) / 2 - 0.5 + q.net_warp.window_xy[0],
                                        (CANON.cy + 0.5) / 2 - 0.5 + q.net_warp.window_xy[1]), abs=0.01)


def test_prediction_maps_image_pixels_to_the_volume_and_channels_to_pixels(monkeypatch):
    """Picking in the viewers reads P(d) at ``net_pixel`` and scales channels by
    ``px_per_channel``: for a canonical prediction both follow the warp, not the resize."""
    from svs_model.config import get_preset
    from svs_model.networks.svsnet import SVSNet
    from svs_model.pipeline import SVSPipeline

    model = SVSNet(get_preset("mobile")).eval()
    pipe = SVSPipeline(model=model, config=model.cfg, info={}, device=torch.device("cpu"))
    cam = CAMERAS[1]  # Karlsruhe: rescaled by 0.576, shifted down, padded
    pred = pipe.predict(np.zeros((cam.height, cam.width, 3), np.uint8), camera=cam, mode="prob_disp")
    warp = canonical_warp(cam, CANON, extend=True).scaled(0.5)
    un, vn = pred.net_pixel(cam.cx, cam.cy)
    assert (un, vn) == (round(warp.sx * cam.cx + warp.tx), round(warp.sy * cam.cy + warp.ty))
    # one channel = 1 VSN px of the canonical baseline = 1 / sx image px at the image's baseline
    assert pred.px_per_channel == pytest.approx(cam.baseline_m / CANON.baseline_m / warp.sx)
    d = pred.prob_disparity[vn, un] * pred.px_per_channel
    assert pred.disparity_px[int(cam.cy), int(cam.cx)] == pytest.approx(d, rel=0.05)
