"""Augmentations on a synthetic pair with a known constant disparity: the warp check must
hold after every augmentation, disparity must scale with the width, sparse GT must stay
sparse, the flip must swap the views, and the camera must follow the image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _stereo_checks import photometric_error, warp_ratio

from svs_model.camera import kitti_default_camera
from svs_model.data.augment import (
    crop_sample,
    e2e_augment,
    flip_swap,
    random_crop,
    resize_sample,
    scale_and_center_crop,
    scale_colour,
    smn_augment,
    vsn_augment,
)
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError

DISP = 24.0  # px at 1242 wide


def synthetic_pair(rng, w=1242, h=375, d=DISP, sparse: float | None = None) -> StereoSample:
    """A smooth random texture seen with a constant disparity d: right(x - d) = left(x)."""
    d_int = int(d)
    noise = rng.uniform(0, 255, (h // 4 + 2, (w + d_int) // 4 + 2, 3)).astype(np.float32)
    tex = cv2.resize(noise, ((w + d_int) // 4 * 4 + 8, h // 4 * 4 + 8), interpolation=cv2.INTER_CUBIC)
    tex = np.clip(tex[:h, : w + d_int], 0, 255).astype(np.uint8)
    left, right = tex[:, :w].copy(), tex[:, d_int:d_int + w].copy()
    valid = np.ones((h, w), bool)
    valid[:, :d_int] = False  # these left pixels are not seen by the right camera
    if sparse is not None:
        valid &= rng.random((h, w)) < sparse
    disp = np.where(valid, np.float32(d), 0).astype(np.float32)
    return StereoSample(left=left, right=right, disparity_px=disp, valid=valid,
                        depth_m=np.where(valid, kitti_default_camera(w, h).focal_baseline / d, 0).astype(np.float32),
                        camera=kitti_default_camera(w, h), source_id="synthetic")


def assert_warp_holds(s: StereoSample, disparity: float | np.ndarray, valid=None):
    d = np.broadcast_to(np.float32(disparity), s.left.shape[:2]) if np.isscalar(disparity) else disparity
    valid = np.ones(s.left.shape[:2], bool) if valid is None else valid
    err, err_shift = warp_ratio(s.left, s.right, d, valid)
    assert err < 0.35 * err_shift, (err, err_shift)


def test_synthetic_pair_is_consistent(rng):
    s = synthetic_pair(rng)
    assert_warp_holds(s, s.disparity_px, s.valid)
    assert photometric_error(s.left, s.right, s.disparity_px, s.valid) == 0.0  # exact shift


def test_resize_scales_disparity_and_camera(rng):
    s = synthetic_pair(rng)
    out = resize_sample(s, 621, 200)
    assert out.left.shape == out.right.shape == (200, 621, 3)
    np.testing.assert_allclose(out.disparity_px[out.valid], DISP * 0.5)
    np.testing.assert_array_equal(out.depth_m[out.valid], s.depth_m[s.valid][0])  # depth unchanged
    assert out.camera == s.camera.resized(621, 200)
    assert_warp_holds(out, out.disparity_px, out.valid)
    assert s.left.shape == (375, 1242, 3)  # the input is untouched (pure function)


@pytest.mark.parametrize("out_wh", [(640, 192), (320, 96)])
def test_vsn_augment_without_flip(rng, out_wh):
    s = synthetic_pair(rng)
    for seed in range(3):
        out = vsn_augment(s, np.random.default_rng(seed), out_wh=out_wh, flip_prob=0.0)
        assert out.size_wh == out_wh and out.right.shape == out.left.shape
        scale = out.meta["scale"]
        base = out_wh[0] / 640 / 1.9  # the paper's 1/1.9 at 640 wide, proportional for tiny
        assert base * 1.0 - 1e-3 <= scale <= base * 1.1 + 1e-3
        np.testing.assert_allclose(out.disparity_px[out.valid], DISP * scale, rtol=1e-6)
        assert_warp_holds(out, DISP * scale)
        assert 0.8 <= out.meta["colour_factor"] <= 1.2
        new_w, new_h = round(1242 * scale), round(375 * scale)
        left, top, w, h = out.meta["crop_xywh"]
        assert (left, top) == ((new_w - w) // 2, (new_h - h) // 2)
        assert out.camera == s.camera.resized(new_w, new_h).cropped(left, top, w, h)


def test_vsn_flip_swaps_views(rng):
    s = synthetic_pair(rng)
    out = vsn_augment(s, np.random.default_rng(0), flip_prob=1.0, colour_range=(1.0, 1.0))
    plain = vsn_augment(s, np.random.default_rng(0), flip_prob=0.0, colour_range=(1.0, 1.0))
    assert out.meta["flipped"] and out.disparity_px is None and out.valid is None
    np.testing.assert_array_equal(out.left, plain.right[:, ::-1])  # flipped right -> new left
    np.testing.assert_array_equal(out.right, plain.left[:, ::-1])
    d = DISP * out.meta["scale"]
    assert_warp_holds(out, d)  # still a left/right pair with positive disparity
    mirrored_only = StereoSample(left=plain.left[:, ::-1].copy(), right=plain.right[:, ::-1].copy())
    err, err_shift = warp_ratio(mirrored_only.left, mirrored_only.right,
                                np.full(out.left.shape[:2], d, np.float32), np.ones(out.left.shape[:2], bool))
    assert err > 0.5 * err_shift  # a flip without the swap breaks the geometry
    assert out.camera.cx == pytest.approx(out.camera.width - 1 - plain.camera.cx)


def test_vsn_flip_rate_and_colour_shared(rng):
    s = synthetic_pair(rng, w=700, h=210)
    gen = np.random.default_rng(1)
    flips = 0
    for _ in range(40):
        out = vsn_augment(s, gen, out_wh=(320, 96))
        flips += bool(out.meta.get("flipped"))
    assert 8 <= flips <= 32
    out = vsn_augment(s, np.random.default_rng(3), out_wh=(320, 96), flip_prob=0.0)
    ref = vsn_augment(s, np.random.default_rng(3), out_wh=(320, 96), flip_prob=0.0, colour_range=(1.0, 1.0))
    f = out.meta["colour_factor"]
    assert f != 1.0
    np.testing.assert_array_equal(out.left, scale_colour(ref, f).left)
    np.testing.assert_array_equal(out.right, scale_colour(ref, f).right)


def test_e2e_augment_scales_disparity_no_flip(rng):
    s = synthetic_pair(rng)
    for seed in range(4):
        out = e2e_augment(s, np.random.default_rng(seed))
        assert out.size_wh == (1280, 384) and not out.meta.get("flipped")
        scale = out.meta["scale"]
        assert 1.05 - 1e-3 <= scale <= 1.3 + 1e-3
        np.testing.assert_allclose(out.disparity_px[out.valid], DISP * scale, rtol=1e-6)
        assert out.camera.fx == pytest.approx(s.camera.fx * scale, rel=1e-3)
        assert_warp_holds(out, out.disparity_px, out.valid)
    tiny = e2e_augment(s, np.random.default_rng(0), out_wh=(640, 192))
    assert 0.5 * 1.05 - 1e-3 <= tiny.meta["scale"] <= 0.5 * 1.3 + 1e-3


@pytest.mark.parametrize("augment", ["vsn", "e2e"])
def test_crop_jitter_moves_the_window_and_keeps_geometry(rng, augment):
    s = synthetic_pair(rng)
    fn, hi = (vsn_augment, 1.1) if augment == "vsn" else (e2e_augment, 1.3)
    out_wh = (320, 96) if augment == "vsn" else (640, 192)
    base = (1 / 1.9) * (1242 / 640) * 320 / 1242 if augment == "vsn" else 0.5
    tops, scales = set(), []
    for seed in range(12):
        kw = {"flip_prob": 0.0} if augment == "vsn" else {}
        out = fn(s, np.random.default_rng(seed), out_wh=out_wh, crop_jitter=0.5, **kw)
        scale = out.meta["scale"]
        scales.append(scale / base)
        left, top, w, h = out.meta["crop_xywh"]
        tops.add(top)
        new_w, new_h = round(1242 * scale), round(375 * scale)
        assert 0 <= left <= new_w - w and 0 <= top <= new_h - h
        np.testing.assert_allclose(out.disparity_px[out.valid], DISP * scale, rtol=1e-6)
        assert_warp_holds(out, out.disparity_px, out.valid)
        ref = s.camera.resized(new_w, new_w * 375 / 1242)  # the camera follows the window
        assert out.camera.fx == pytest.approx(ref.fx, rel=1e-3)
        assert out.camera.cx == pytest.approx(ref.cx - left, abs=0.5)
        assert out.camera.cy == pytest.approx(ref.cy - top, abs=1.0)
    assert len(tops) > 3  # the window is not centred any more
    assert max(scales) > hi + 0.05 and max(scales) <= hi + 0.5 + 1e-2
    # without jitter the same seed gives the same draws as before (centred crop)
    kw = {"flip_prob": 0.0} if augment == "vsn" else {}
    plain = fn(s, np.random.default_rng(0), out_wh=out_wh, **kw)
    zero = fn(s, np.random.default_rng(0), out_wh=out_wh, crop_jitter=0.0, **kw)
    np.testing.assert_array_equal(plain.left, zero.left)
    left, top, w, h = plain.meta["crop_xywh"]
    new_w, new_h = round(1242 * plain.meta["scale"]), round(375 * plain.meta["scale"])
    assert (left, top) == ((new_w - w) // 2, (new_h - h) // 2)


@pytest.mark.parametrize("augment", ["vsn_down", "e2e_up"])
def test_sparse_gt_stays_sparse(rng, augment):
    s = synthetic_pair(rng, sparse=0.05)
    if augment == "vsn_down":
        out = scale_and_center_crop(s, 1 / 1.9, (640, 192))
    else:
        out = e2e_augment(s, np.random.default_rng(0))
    scale = out.meta["scale"]
    # every valid pixel holds an uninterpolated value; every invalid pixel is 0
    np.testing.assert_allclose(out.disparity_px[out.valid], DISP * scale, rtol=1e-6)
    assert (out.disparity_px[~out.valid] == 0).all()
    assert 0.02 < out.valid.mean() < 0.08
    assert_warp_holds(out, out.disparity_px, out.valid)


def test_smn_augment_random_crop(rng):
    s = synthetic_pair(rng)
    s.disparity_px = np.where(s.valid, rng.uniform(5, 60, s.valid.shape), 0).astype(np.float32)
    out = smn_augment(s, np.random.default_rng(0), out_wh=(640, 192))
    left, top, w, h = out.meta["crop_xywh"]
    assert out.size_wh == (640, 192) == (w, h)
    np.testing.assert_array_equal(out.disparity_px, s.disparity_px[top:top + h, left:left + w])
    assert out.camera == s.camera.cropped(left, top, w, h)
    corners = {smn_augment(s, np.random.default_rng(i), out_wh=(640, 192)).meta["crop_xywh"][:2]
               for i in range(5)}
    assert len(corners) > 1  # random, not centred


def test_small_inputs_are_upscaled_to_fit(rng):
    s = synthetic_pair(rng, w=600, h=180, d=10)
    out = vsn_augment(s, np.random.default_rng(0), flip_prob=0.0)
    assert out.size_wh == (640, 192)
    np.testing.assert_allclose(out.disparity_px[out.valid], 10 * out.meta["scale"], rtol=1e-6)
    out = smn_augment(s, np.random.default_rng(0), out_wh=(768, 384))
    assert out.size_wh == (768, 384)


def test_crop_errors(rng):
    s = synthetic_pair(rng, w=100, h=50, d=4)
    with pytest.raises(SVSError, match="synthetic.*outside"):
        crop_sample(s, 50, 0, 60, 10)
    with pytest.raises(SVSError, match="larger"):
        random_crop(s, rng, 200, 10)
    with pytest.raises(SVSError, match="right view"):
        flip_swap(StereoSample(left=s.left))


def test_scale_colour_clips(rng):
    s = synthetic_pair(rng, w=64, h=32, d=4)
    out = scale_colour(s, 1.2)
    expected = np.clip(np.round(s.left.astype(np.float64) * 1.2), 0, 255)
    assert np.abs(out.left.astype(np.float64) - expected).max() <= 1
    assert out.left.dtype == np.uint8 and out.left.max() == 255
