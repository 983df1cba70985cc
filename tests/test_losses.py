"""Training losses against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from svs_model.errors import SVSError
from svs_model.train.losses import (
    e2e_loss,
    level_weights,
    masked_l1,
    multiscale_disparity_loss,
    resize_nearest,
    view_synthesis_loss,
)


def test_view_synthesis_loss_sums_channels_per_pixel_on_255_scale():
    a = torch.zeros(1, 3, 2, 2)
    b = torch.zeros(1, 3, 2, 2)
    b[0, 0, 0, 0] = 0.6  # two entries of 12 differ, over 4 pixels
    b[0, 2, 1, 1] = -0.3
    assert view_synthesis_loss(a, b).item() == pytest.approx((0.6 + 0.3) * 255 / 4)
    with pytest.raises(SVSError, match="differ in shape"):
        view_synthesis_loss(a, torch.zeros(1, 3, 2, 3))


def test_level_weights_e2e_default():
    assert level_weights(7) == [0.1] * 6 + [0.2]
    assert level_weights(6) == [0.1] * 6  # DispNetC stops at level 1


def test_level_weights_dispnet_moves_coarse_to_fine():
    start = level_weights(7, "dispnet", 0.0)
    end = level_weights(7, "dispnet", 1.0)
    assert max(range(7), key=start.__getitem__) == 0
    assert max(range(7), key=end.__getitem__) == 6
    assert sum(start) == pytest.approx(0.8) and sum(end) == pytest.approx(0.8)
    mid = level_weights(7, "dispnet", 0.5)
    assert max(range(7), key=mid.__getitem__) == 3
    with pytest.raises(SVSError, match="schedule"):
        level_weights(7, "bogus")


def test_resize_nearest_picks_floor_samples_without_rescaling():
    gt = torch.arange(16, dtype=torch.float32).reshape(1, 1, 4, 4)
    small = resize_nearest(gt, (2, 2))
    # nearest: output (i, j) reads input (2i, 2j); values are NOT divided by 2
    assert small[0, 0].tolist() == [[0.0, 2.0], [8.0, 10.0]]


def test_masked_l1_normalises_by_valid_count():
    pred = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])
    gt = torch.tensor([[[[2.0, 2.0], [0.0, 10.0]]]])
    mask = torch.tensor([[[[True, True], [False, True]]]])
    # |1-2| + |2-2| + |4-10| = 7 over 3 valid pixels
    assert masked_l1(pred, gt, mask).item() == pytest.approx(7 / 3)
    empty = masked_l1(pred, gt, torch.zeros_like(mask))
    assert empty.item() == 0.0


def test_multiscale_sparse_mask_and_weights_by_hand():
    # 4x4 ground truth, sparse: 0 = no measurement, 0.5 px < 1 px is dropped too.
    gt = torch.tensor([[[[5.0, 0.0, 7.0, 0.0],
                         [0.0, 0.0, 0.0, 0.0],
                         [0.5, 0.0, 9.0, 0.0],
                         [0.0, 0.0, 0.0, 3.0]]]])
    valid = gt > 0
    fine = torch.full((1, 1, 4, 4), 4.0)
    coarse = torch.full((1, 1, 2, 2), 4.0)
    total, per_level = multiscale_disparity_loss([coarse, fine], gt, valid, sparse=True, weights=[0.1, 0.2])
    # fine: valid with gt >= 1 -> 5, 7, 9, 3: |4-5|+|4-7|+|4-9|+|4-3| = 10 over 4
    assert per_level[1].item() == pytest.approx(10 / 4)
    # coarse: nearest picks (0,0)=5, (0,2)=7, (2,0)=0.5 (dropped), (2,2)=9 -> (1+3+5)/3
    assert per_level[0].item() == pytest.approx(9 / 3)
    assert total.item() == pytest.approx(0.1 * 3 + 0.2 * 2.5)


def test_multiscale_dense_counts_every_valid_pixel_even_small_disparity():
    gt = torch.tensor([[[[0.5, 2.0], [0.0, 4.0]]]])
    pred = torch.zeros(1, 1, 2, 2)
    total, per_level = multiscale_disparity_loss([pred], gt, None, sparse=False, weights=[1.0])
    assert per_level[0].item() == pytest.approx((0.5 + 2 + 0 + 4) / 4)
    assert total.item() == pytest.approx(per_level[0].item())


def test_multiscale_gradient_only_from_valid_pixels():
    gt = torch.tensor([[[[3.0, 0.0], [0.0, 0.0]]]])
    pred = torch.zeros(1, 1, 2, 2, requires_grad=True)
    total, _ = multiscale_disparity_loss([pred], gt, gt > 0, sparse=True, weights=[1.0])
    total.backward()
    assert pred.grad[0, 0].tolist() == [[-1.0, 0.0], [0.0, 0.0]]


def test_multiscale_rejects_mismatched_weights():
    with pytest.raises(SVSError, match="weights"):
        multiscale_disparity_loss([torch.zeros(1, 1, 2, 2)], torch.zeros(1, 1, 2, 2), weights=[0.1, 0.2])


def test_e2e_loss_adds_vsn_at_one_hundredth():
    gt = torch.full((1, 1, 2, 2), 2.0)
    pyramid = [torch.zeros(1, 1, 1, 1), torch.zeros(1, 1, 2, 2)]
    synth = torch.zeros(1, 3, 2, 2)
    real = torch.ones(1, 3, 2, 2)
    total, parts = e2e_loss(pyramid, gt, None, synth, real, weights=[0.1, 0.2])
    assert parts["smn"].item() == pytest.approx(0.1 * 2 + 0.2 * 2)
    # |0 - 1| on every entry: the authors' units sum 3 channels of 255 each per pixel
    assert parts["vsn"].item() == pytest.approx(765.0)
    assert total.item() == pytest.approx(0.6 + 0.01 * 765.0)
    assert math.isfinite(total.item())


def test_view_synthesis_loss_is_the_authors_caffe_l1():
    """Independent computation of Caffe's L1 layer on 0..255 mean-subtracted images: sum of
    |a - b| over channels and pixels, divided by the number of pixels (num x h x w)."""
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = rng.random((2, 3, 5, 7)), rng.random((2, 3, 5, 7))
    mean_bgr = np.array([104.0, 117.0, 123.0])[None, :, None, None]
    caffe_a, caffe_b = a * 255 - mean_bgr, b * 255 - mean_bgr
    expected = np.abs(caffe_a - caffe_b).sum() / (2 * 5 * 7)
    got = view_synthesis_loss(torch.tensor(a), torch.tensor(b)).item()
    assert got == pytest.approx(expected, rel=1e-9)
    # 765x the mean L1 over entries of [0, 1] images (what this loss was before)
    assert got / np.abs(a - b).mean() == pytest.approx(765.0, rel=1e-9)
