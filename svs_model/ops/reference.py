"""Plain, obviously-correct versions of the custom ops, for tests and benchmarks.

They go through ordinary autograd (so their gradients are independent of the hand-written
backward passes in ``selection.py`` / ``correlation.py``) and they are slow or memory-hungry
on purpose: a Python loop over displacements, or an explicit unfolded stack.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _pad_right(image: torch.Tensor, amount: int, padding: str) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, H, W + amount): zeros or the last column repeated."""
    if amount == 0:
        return image
    if padding == "zeros":
        return F.pad(image, (0, amount))
    return torch.cat([image, image[..., -1:].expand(*image.shape[:-1], amount)], dim=-1)


def selection_loop(prob: torch.Tensor, image: torch.Tensor, padding: str = "zeros") -> torch.Tensor:
    """right(i, j) = sum_d prob_d(i, j) * image(i, j + d) as a loop over d (out-of-place).

    Shapes: prob (B, D, H, W), image (B, C, H, W) -> (B, C, H, W).
    """
    num_disp, width = prob.shape[1], image.shape[-1]
    padded = _pad_right(image, num_disp - 1, padding)
    right = torch.zeros_like(image)
    for d in range(num_disp):
        right = right + prob[:, d : d + 1] * padded[..., d : d + width]
    return right


def selection_einsum(
    prob: torch.Tensor, image: torch.Tensor, padding: str = "zeros"
) -> torch.Tensor:
    """The same sum through an explicit (B, C, D, H, W) unfolded stack and one einsum."""
    num_disp, width = prob.shape[1], image.shape[-1]
    padded = _pad_right(image, num_disp - 1, padding)
    stack = padded.unfold(-1, width, 1)  # (B, C, H, D, W) view
    stack = stack.permute(0, 1, 3, 2, 4).contiguous()  # materialised on purpose
    return torch.einsum("bdhw,bcdhw->bchw", prob, stack)


def displacement_range(max_displacement: int, symmetric: bool) -> range:
    """Displacements d of the correlation's channels, channel k <-> d = d_min + k."""
    return range(-max_displacement if symmetric else 0, max_displacement + 1)


def correlation_loop(
    left: torch.Tensor, right: torch.Tensor, max_displacement: int = 40, symmetric: bool = True
) -> torch.Tensor:
    """out[:, k, i, j] = mean_c left(c, i, j) * right(c, i, j - d), zero off the image.

    Shapes: left, right (B, C, H, W) -> (B, K, H, W); a loop over d (out-of-place).
    """
    width = left.shape[-1]
    channels = []
    for d in displacement_range(max_displacement, symmetric):
        shifted = torch.zeros_like(right)
        if d >= 0:
            shifted[..., d:] = right[..., : width - d] if d < width else 0.0
        else:
            shifted[..., : width + d] = right[..., -d:] if -d < width else 0.0
        channels.append((left * shifted).mean(dim=1))
    return torch.stack(channels, dim=1)


def correlation_unfold(
    left: torch.Tensor, right: torch.Tensor, max_displacement: int = 40, symmetric: bool = True
) -> torch.Tensor:
    """The same through an explicit (B, C, K, H, W) stack of shifted right features."""
    disps = displacement_range(max_displacement, symmetric)
    width = left.shape[-1]
    # padded column p holds right column p - max_displacement; d -> start max_disp - d
    padded = F.pad(right, (max_displacement, max_displacement))
    stack = padded.unfold(-1, width, 1)  # (B, C, H, W + 2 max - width + 1 ..., W)
    starts = torch.tensor([max_displacement - d for d in disps], device=left.device)
    stack = stack.index_select(3, starts)  # (B, C, H, K, W), materialised
    return torch.einsum("bchw,bchkw->bkhw", left, stack) / left.shape[1]


def correlation_bmm_plain(
    left: torch.Tensor, right: torch.Tensor, max_displacement: int = 40, symmetric: bool = True
) -> torch.Tensor:
    """Per-row W x W products with autograd through them and a diagonal gather.

    For each row (b, i): M[j, j'] = sum_c left(c, j) right(c, j'); out[k, j] = M[j, j - d]
    (zero outside). The reference point for the fused op's speed; memory O(B H W^2).
    """
    batch, chans, height, width = left.shape
    rows_l = left.permute(0, 2, 3, 1).reshape(batch * height, width, chans)
    rows_r = right.permute(0, 2, 1, 3).reshape(batch * height, chans, width)
    products = torch.bmm(rows_l, rows_r) / chans  # (N, W, W)
    disps = torch.tensor(list(displacement_range(max_displacement, symmetric)), device=left.device)
    cols = torch.arange(width, device=left.device)
    src = cols[None, :] - disps[:, None]  # (K, W) column j - d
    valid = (src >= 0) & (src < width)
    gathered = products[:, cols[None, :].expand_as(src), src.clamp(0, width - 1)]  # (N, K, W)
    out = gathered * valid
    return out.reshape(batch, height, -1, width).permute(0, 2, 1, 3)
