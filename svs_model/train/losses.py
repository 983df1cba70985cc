"""Training losses of the three stages (paper Sec. 3.2-3.4 and 4.2; docs/method.md).

- VSN: L1 between the synthetic and the real right view in the authors' units: Caffe's
  L1 on 0..255 (mean-subtracted) images, summed over the three channels and divided by
  the pixel count, i.e. 3 x 255 = 765 times the mean over entries of [0, 1] images. The
  paper's learning rates (SGD 2e-4) and e2e weight (0.01) are tuned for these units.
- SMN: multi-scale L1 on disparity. Every pyramid level is in pixels of the SMN input, so
  the ground truth is only resized (nearest), never rescaled in value. Sparse ground truth
  (KITTI) counts only where gt >= 1 px and is normalised by the number of valid pixels.
- e2e: the SMN losses plus the VSN loss at weight 0.01.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from svs_model.errors import SVSError

# The authors' end-to-end prototxt: 0.1 for the six coarse levels, 0.2 for full resolution.
E2E_COARSE_WEIGHT = 0.1
E2E_FINE_WEIGHT = 0.2
# KITTI's sparse ground truth: a disparity below 1 px is a far point or a hole.
SPARSE_MIN_DISPARITY_PX = 1.0
VSN_LOSS_WEIGHT_E2E = 0.01
# Caffe L1 on 0..255 images, channels summed: 255 per unit of [0, 1], 3 channels.
PIXEL_SCALE = 255.0
WEIGHT_SCHEDULES = ("e2e", "dispnet")


def view_synthesis_loss(right_synth: torch.Tensor, right_real: torch.Tensor) -> torch.Tensor:
    """The authors' VSN L1: sum over channels of |synthetic - real| on a 0..255 scale,
    mean over the B x h x w pixels. Both (B, 3, h, w) in [0, 1]; returns a scalar."""
    if right_synth.shape != right_real.shape:
        raise SVSError(f"view synthesis loss: synthetic right {tuple(right_synth.shape)} "
                       f"and real right {tuple(right_real.shape)} differ in shape")
    return (right_synth - right_real).abs().sum(dim=1).mean() * PIXEL_SCALE


def resize_nearest(gt: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    """Nearest resize of (B, 1, H, W) ground truth (disparity or a 0/1 mask) to ``size_hw``.

    Values are kept as they are (no rescale): all pyramid levels are in SMN-input pixels.
    Uses torch's ``nearest`` rule: output pixel i reads input floor(i * H / h).
    """
    if tuple(gt.shape[-2:]) == tuple(size_hw):
        return gt
    return F.interpolate(gt, size=tuple(size_hw), mode="nearest")


def level_weights(num_levels: int, schedule: str = "e2e", progress: float = 1.0) -> list[float]:
    """Loss weight per pyramid level, coarse to fine (level 6 first for DispFullNet).

    ``e2e``: 0.1 for every level but the finest, 0.2 for the finest when there are 7 levels
    (DispFullNet); a 6-level DispNetC pyramid (stops at 1/2) gets 0.1 everywhere.
    ``dispnet``: DispNet's curriculum, which publishes no numbers: a Gaussian bump (sigma
    0.75 levels) whose centre walks from the coarsest level (progress 0) to the finest
    (progress 1), normalised to the same total weight as ``e2e``. ``progress`` is the share
    of training done, in [0, 1].
    """
    if num_levels < 1:
        raise SVSError(f"level_weights: need at least one level, got {num_levels}")
    if schedule not in WEIGHT_SCHEDULES:
        raise SVSError(f"unknown loss-weight schedule {schedule!r}; choose one of {', '.join(WEIGHT_SCHEDULES)}")
    base = [E2E_COARSE_WEIGHT] * num_levels
    if num_levels == 7:
        base[-1] = E2E_FINE_WEIGHT
    if schedule == "e2e":
        return base
    centre = min(max(progress, 0.0), 1.0) * (num_levels - 1)
    bump = [math.exp(-0.5 * ((i - centre) / 0.75) ** 2) for i in range(num_levels)]
    scale = sum(base) / sum(bump)
    return [b * scale for b in bump]


def masked_l1(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum of |pred - gt| over ``mask`` divided by the number of masked pixels (batch-wide).

    pred, gt: (B, 1, h, w) px; mask: (B, 1, h, w) bool. An empty mask gives 0 (with a
    gradient path, so DDP sees every parameter used).
    """
    count = mask.sum()
    diff = (pred - gt).abs() * mask
    return diff.sum() / count.clamp(min=1)


def multiscale_disparity_loss(
    pyramid: list[torch.Tensor],
    gt_disparity_px: torch.Tensor,
    valid: torch.Tensor | None = None,
    sparse: bool = False,
    weights: list[float] | None = None,
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Weighted sum over pyramid levels of the masked L1 to nearest-resized ground truth.

    Args:
        pyramid: coarse to fine, each (B, 1, h_l, w_l) disparity in SMN-input pixels.
        gt_disparity_px: (B, 1, H, W) at the SMN input size, in SMN-input pixels.
        valid: (B, 1, H, W) bool (or 0/1) mask, or None for all pixels.
        sparse: KITTI-style ground truth: also drop pixels with gt < 1 px.
        weights: one per level; default ``level_weights(len(pyramid))``.

    Returns:
        (total loss scalar, per-level losses before weighting).
    """
    if weights is None:
        weights = level_weights(len(pyramid))
    if len(weights) != len(pyramid):
        raise SVSError(f"multi-scale loss: {len(weights)} weights for {len(pyramid)} pyramid levels")
    if gt_disparity_px.dim() != 4 or gt_disparity_px.shape[1] != 1:
        raise SVSError(f"multi-scale loss: ground truth must be (B, 1, H, W), got {tuple(gt_disparity_px.shape)}")
    mask_full = torch.ones_like(gt_disparity_px, dtype=torch.bool) if valid is None else valid.bool()
    if sparse:
        mask_full = mask_full & (gt_disparity_px >= SPARSE_MIN_DISPARITY_PX)
    mask_f = mask_full.to(gt_disparity_px.dtype)
    per_level = []
    total = gt_disparity_px.new_zeros(())
    for pred, w in zip(pyramid, weights, strict=True):
        size = tuple(pred.shape[-2:])
        gt_l = resize_nearest(gt_disparity_px, size)
        mask_l = resize_nearest(mask_f, size) > 0.5
        loss_l = masked_l1(pred.to(gt_l.dtype), gt_l, mask_l)
        per_level.append(loss_l)
        total = total + w * loss_l
    return total, per_level


def e2e_loss(
    pyramid: list[torch.Tensor],
    gt_disparity_px: torch.Tensor,
    valid: torch.Tensor | None,
    right_synth: torch.Tensor,
    right_real: torch.Tensor,
    sparse: bool = False,
    weights: list[float] | None = None,
    vsn_weight: float = VSN_LOSS_WEIGHT_E2E,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """SMN multi-scale loss + ``vsn_weight`` x VSN L1 (paper Sec. 3.4).

    right_synth, right_real: (B, 3, h, w) at the VSN size in [0, 1].
    Returns (total, {"smn": ..., "vsn": ...}).
    """
    smn, _ = multiscale_disparity_loss(pyramid, gt_disparity_px, valid, sparse=sparse, weights=weights)
    vsn = view_synthesis_loss(right_synth, right_real)
    return smn + vsn_weight * vsn, {"smn": smn, "vsn": vsn}
