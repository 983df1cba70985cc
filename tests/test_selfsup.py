"""Training signals without ground truth: SGBM proxy labels, photometric losses, mixing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from svs_model.data.augment import photometric_augment
from svs_model.data.proxy_labels import ProxyOptions, cached_proxy, lr_consistent, sgbm_proxy
from svs_model.data.sample import StereoSample
from svs_model.train.datasets import ConcatSource
from svs_model.train.photometric import (
    depth_hints_mask,
    lr_consistency_loss,
    reconstruction_loss,
    smoothness_loss,
    ssim,
    warp_right_to_left,
)


def _textured_pair(w: int = 256, h: int = 96, shift: int = 12, seed: int = 0):
    """A rectified pair whose true left disparity is ``shift`` px everywhere:
    right(x - shift) = left(x)."""
    import cv2

    rng = np.random.default_rng(seed)
    wide = cv2.GaussianBlur(rng.integers(0, 255, (h, w + shift, 3)).astype(np.uint8), (3, 3), 0.8)
    left = np.ascontiguousarray(wide[:, :w])
    right = np.ascontiguousarray(wide[:, shift:])
    return left, right


# ----------------------------------------------------------------------------- proxy labels


def test_lr_consistency_check_by_hand():
    dl = np.array([[2.0, 2.0, 2.0, 2.0, 2.0]], np.float32)
    dr = np.array([[2.0, 2.0, 5.0, 2.0, 2.0]], np.float32)
    # x=0,1 land outside (x - 2 < 0); x=2 -> xr 0 (2, ok); x=3 -> xr 1 (2, ok); x=4 -> xr 2 (5, bad)
    assert lr_consistent(dl, dr, 1.0).tolist() == [[False, False, True, True, False]]


def test_sgbm_proxy_recovers_a_known_shift_and_is_sparse():
    left, right = _textured_pair(shift=12)
    disp, valid = sgbm_proxy(left, right, ProxyOptions(work_width=256, num_disparities=32))
    assert disp.shape == valid.shape == left.shape[:2] and disp.dtype == np.float32
    assert 0.5 < valid.mean() < 1.0  # the left border (no match) is invalid
    assert not valid[:, :10].any()
    assert np.median(disp[valid]) == pytest.approx(12.0, abs=0.25)
    assert (disp[~valid] == 0).all()


def test_proxy_at_a_lower_working_width_is_in_input_pixels():
    left, right = _textured_pair(w=256, shift=12)
    disp, valid = sgbm_proxy(left, right, ProxyOptions(work_width=128, num_disparities=16))
    assert np.median(disp[valid]) == pytest.approx(12.0, abs=0.6)


def test_proxy_cache_is_reused_and_a_corrupt_entry_is_rebuilt(tmp_path):
    left, right = _textured_pair()
    opts = ProxyOptions(work_width=256, num_disparities=32)
    d1, v1 = cached_proxy(left, right, tmp_path, opts)
    (entry,) = list(tmp_path.glob("*.npz"))
    stamp = entry.stat().st_mtime_ns
    d2, v2 = cached_proxy(left, right, tmp_path, opts)
    assert entry.stat().st_mtime_ns == stamp and np.array_equal(d1, d2) and np.array_equal(v1, v2)
    entry.write_bytes(b"garbage")
    d3, v3 = cached_proxy(left, right, tmp_path, opts)
    assert np.array_equal(d1, d3) and np.array_equal(v1, v3)
    with np.load(entry) as z:  # rewritten, readable
        assert z["valid"].shape == left.shape[:2]


# ----------------------------------------------------------------------------- photometric


def test_warp_with_an_integer_disparity_is_a_shift():
    right = torch.arange(2 * 3 * 4 * 10, dtype=torch.float64).view(2, 3, 4, 10)
    disp = torch.full((2, 1, 4, 10), 3.0, dtype=torch.float64)
    warped, inside = warp_right_to_left(right, disp)
    assert torch.equal(warped[..., 3:], right[..., :7])
    assert inside[..., :3].sum() == 0 and inside[..., 3:].all()


def test_reconstruction_loss_is_lowest_at_the_true_disparity():
    left, right = _textured_pair(shift=12)
    lt = torch.from_numpy(left).permute(2, 0, 1)[None].float() / 255
    rt = torch.from_numpy(right).permute(2, 0, 1)[None].float() / 255
    losses = {d: reconstruction_loss(lt, rt, torch.full((1, 1, 96, 256), float(d))).item()
              for d in (8, 11, 12, 13, 16)}
    assert losses[12] < 1e-3 < losses[11]
    assert min(losses, key=losses.get) == 12 and losses[8] > losses[11]


def test_ssim_is_one_for_identical_images_and_lower_otherwise():
    x = torch.rand(1, 3, 16, 16, dtype=torch.float64)
    assert torch.allclose(ssim(x, x), torch.ones_like(x))
    assert ssim(x, torch.rand_like(x)).mean() < 0.5


def test_smoothness_zero_on_constant_and_edges_discount_gradients():
    img = torch.zeros(1, 3, 8, 8)
    assert smoothness_loss(torch.full((1, 1, 8, 8), 5.0), img).item() == 0.0
    step = torch.ones(1, 1, 8, 8)
    step[..., 4:] = 3.0
    flat_image = smoothness_loss(step, img).item()
    edge_image = img.clone()
    edge_image[..., 4:] = 1.0  # the image edge sits where the disparity steps
    assert smoothness_loss(step, edge_image).item() == pytest.approx(flat_image * np.exp(-1.0), rel=1e-5)


def test_lr_consistency_zero_for_a_consistent_pair():
    d = torch.full((1, 1, 4, 12), 2.0)
    assert lr_consistency_loss(d, d).item() == 0.0
    assert lr_consistency_loss(d, d + 1.0).item() == pytest.approx(1.0)


def test_depth_hints_keep_proxies_that_reconstruct_better():
    left, right = _textured_pair(shift=12)
    lt = torch.from_numpy(left).permute(2, 0, 1)[None].float() / 255
    rt = torch.from_numpy(right).permute(2, 0, 1)[None].float() / 255
    pred = torch.full((1, 1, 96, 256), 12.0)
    pred[..., :, 128:] = 5.0  # the prediction is wrong on the right half
    proxy = torch.full((1, 1, 96, 256), 12.0)
    mask = depth_hints_mask(lt, rt, pred, proxy, torch.ones(1, 1, 96, 256, dtype=torch.bool))
    assert mask[..., 20:-20, 140:-20].float().mean() > 0.95
    assert mask[..., 20:-20, 20:110].float().mean() < 0.05  # equally good: the net's own wins


# ----------------------------------------------------------------------------- augmentation, mixing


def test_photometric_augment_changes_appearance_only():
    left, right = _textured_pair()
    disp = np.full(left.shape[:2], 12.0, np.float32)
    s = StereoSample(left=left, right=right, disparity_px=disp, valid=disp > 0)
    same = photometric_augment(s, np.random.default_rng(0), strength=0.0, grey_prob=0, blur_prob=0)
    assert np.array_equal(same.left, left) and np.array_equal(same.right, right)
    out = photometric_augment(s, np.random.default_rng(1), strength=1.0, grey_prob=1.0)
    assert out.left.shape == left.shape and not np.array_equal(out.left, left)
    assert (out.left[..., 0] == out.left[..., 2]).all()  # greyscale
    assert out.disparity_px is disp and out.valid is s.valid
    again = photometric_augment(s, np.random.default_rng(1), strength=1.0, grey_prob=1.0)
    assert np.array_equal(out.left, again.left)  # a pure function of the rng


class _Src:
    def __init__(self, name: str, n: int):
        self.ids = [f"{name}{i}" for i in range(n)]

    def __len__(self):
        return len(self.ids)

    def __getitem__(self, i):
        return self.ids[i]


def test_concat_source_repeats_and_indexes():
    mix = ConcatSource([_Src("r", 2), _Src("s", 3)], repeats=[2, 1])
    assert len(mix) == 7
    assert [mix[i] for i in range(7)] == ["r0", "r1", "r0", "r1", "s0", "s1", "s2"]
    assert mix.ids == ["r0", "r1", "r0", "r1", "s0", "s1", "s2"]
    with pytest.raises(IndexError):
        mix[7]
