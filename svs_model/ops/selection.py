"""Deep3D's selection layer: a per-pixel soft choice among D horizontally shifted copies.

right(i, j) = sum_d prob_d(i, j) * image(i, j + d), d = 0..D-1.

Hand-written autograd so the backward pass never holds the (B, C, D, H, W) stack of
shifted images that autograd through an unfold/einsum would save: forward and backward
accumulate in place over d and save only ``prob`` and ``image``.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from svs_model.errors import SVSError

PADDINGS = ("zeros", "border")


def _check_inputs(prob: torch.Tensor, image: torch.Tensor, padding: str) -> None:
    if padding not in PADDINGS:
        raise SVSError(f"selection: padding must be one of {PADDINGS}, got {padding!r}")
    for name, tensor in (("prob", prob), ("image", image)):
        if not isinstance(tensor, torch.Tensor):
            raise SVSError(f"selection: {name} must be a torch.Tensor, got {type(tensor).__name__}")
        if tensor.dim() != 4:
            raise SVSError(f"selection: {name} must be 4-D, got shape {tuple(tensor.shape)}")
        if not tensor.is_floating_point():
            raise SVSError(f"selection: {name} must be a floating-point tensor, got {tensor.dtype}")
    if prob.shape[0] != image.shape[0] or prob.shape[2:] != image.shape[2:]:
        raise SVSError(
            f"selection: prob (B, D, H, W) = {tuple(prob.shape)} and image (B, C, H, W) = "
            f"{tuple(image.shape)} must share B, H and W"
        )
    if prob.shape[1] < 1:
        raise SVSError("selection: prob needs at least one disparity channel (D >= 1)")
    if prob.dtype != image.dtype or prob.device != image.device:
        raise SVSError(
            f"selection: prob ({prob.dtype}, {prob.device}) and image ({image.dtype}, "
            f"{image.device}) must share dtype and device"
        )


def _pad_right(image: torch.Tensor, amount: int, padding: str) -> torch.Tensor:
    """(B, C, H, W) -> contiguous (B, C, H, W + amount): zeros or last column repeated."""
    padded = image.new_empty(*image.shape[:-1], image.shape[-1] + amount)
    width = image.shape[-1]
    padded[..., :width] = image
    if padding == "zeros":
        padded[..., width:] = 0.0
    else:
        padded[..., width:] = image[..., -1:]
    return padded


class _Selection(torch.autograd.Function):
    @staticmethod
    def forward(ctx, prob: torch.Tensor, image: torch.Tensor, padding: str) -> torch.Tensor:
        ctx.save_for_backward(prob, image)
        ctx.padding = padding
        num_disp, width = prob.shape[1], image.shape[-1]
        padded = _pad_right(image, num_disp - 1, padding)
        right = torch.mul(prob[:, :1], image)
        for d in range(1, num_disp):
            # prob_d broadcasts over the colour channels; no (C, H, W) temporary per d
            right.addcmul_(prob[:, d : d + 1], padded[..., d : d + width])
        return right

    @staticmethod
    @once_differentiable  # hand-written, in-place backward: no double backward
    def backward(ctx, grad_right: torch.Tensor):
        prob, image = ctx.saved_tensors
        num_disp, width = prob.shape[1], image.shape[-1]
        grad_right = grad_right.contiguous()
        grad_prob = grad_image = None
        if ctx.needs_input_grad[0]:
            padded = _pad_right(image, num_disp - 1, ctx.padding)
            # shifted[b, c, d, h, w] = padded[b, c, h, w + d]: an overlapping view, no copy
            sb, sc, sh, sw = padded.stride()
            shifted = padded.as_strided(
                (padded.shape[0], padded.shape[1], num_disp, padded.shape[2], width),
                (sb, sc, sw, sh, sw),
            )
            grad_prob = torch.empty_like(prob, memory_format=torch.contiguous_format)
            # grad_prob_d = sum_c grad_c * shifted_{c, d}: a loop over the (few) colour
            # channels, each one broadcast multiply-add over all d at once
            torch.mul(grad_right[:, :1], shifted[:, 0], out=grad_prob)
            for c in range(1, image.shape[1]):
                grad_prob.addcmul_(grad_right[:, c : c + 1], shifted[:, c])
        if ctx.needs_input_grad[1]:
            grad_padded = image.new_zeros(*image.shape[:-1], width + num_disp - 1)
            for d in range(num_disp):
                grad_padded[..., d : d + width].addcmul_(grad_right, prob[:, d : d + 1])
            if ctx.padding == "border" and num_disp > 1:
                grad_padded[..., width - 1] += grad_padded[..., width:].sum(dim=-1)
            grad_image = grad_padded[..., :width].contiguous()
        return grad_prob, grad_image, None


def selection(prob: torch.Tensor, image: torch.Tensor, padding: str = "zeros") -> torch.Tensor:
    """Soft-select shifted copies of ``image`` with a disparity probability volume.

    Args:
        prob: (B, D, H, W) per-pixel weights over disparities d = 0..D-1 (a softmax
            over D in the VSN; not checked to sum to one).
        image: (B, C, H, W) the left view.
        padding: what column j + d >= W reads: ``"zeros"`` (the authors', zero after
            mean subtraction) or ``"border"`` (the last column, Deep3D's).

    Returns:
        (B, C, H, W) right(i, j) = sum_d prob_d(i, j) * image(i, j + d). Differentiable in
        ``prob`` and ``image``; the backward pass saves only the two inputs.
    """
    _check_inputs(prob, image, padding)
    if torch.onnx.is_in_onnx_export():
        return selection_export_form(prob, image, padding)
    return _Selection.apply(prob, image, padding)


def baseline_ratio_weights(num_disp: int, ratio: torch.Tensor) -> torch.Tensor:
    """(B, D, K) weights that move channel d of a probability volume to the fractional shift
    d x ratio[b], split linearly between the two integer shifts around it (K = the largest
    shift + 2). ratio: (B,) > 0."""
    shift = torch.arange(num_disp, dtype=ratio.dtype, device=ratio.device)[None] * ratio[:, None]
    k0 = shift.floor()
    frac = shift - k0
    k0 = k0.long()
    weights = ratio.new_zeros(ratio.shape[0], num_disp, int(k0.max()) + 2)
    weights.scatter_add_(2, k0[..., None], (1 - frac)[..., None])
    weights.scatter_add_(2, (k0 + 1)[..., None], frac[..., None])
    return weights


def selection_scaled(prob: torch.Tensor, image: torch.Tensor, ratio: torch.Tensor,
                     padding: str = "zeros") -> torch.Tensor:
    """``selection`` for a right camera at ``ratio`` times the baseline the volume is for:
    right(i, j) = sum_d prob_d(i, j) * image(i, j + d ratio), the fractional column read
    linearly. prob (B, D, H, W), image (B, C, H, W), ratio (B,) > 0 -> (B, C, H, W).

    Written as ``selection`` of the volume re-binned onto integer shifts (an einsum with
    ``baseline_ratio_weights``), so the memory-lean selection op does the shifting."""
    ratio = torch.as_tensor(ratio, dtype=prob.dtype, device=prob.device).reshape(-1)
    if ratio.shape[0] != prob.shape[0] or not bool(torch.isfinite(ratio).all() and (ratio > 0).all()):
        raise SVSError(f"selection_scaled: ratio must be {prob.shape[0]} finite values > 0, got {ratio.tolist()}")
    if bool((ratio == 1).all()):
        return selection(prob, image, padding)
    weights = baseline_ratio_weights(prob.shape[1], ratio)
    with torch.autocast(prob.device.type, enabled=False):  # autocast would make it bf16
        rebinned = torch.einsum("bdhw,bdk->bkhw", prob, weights.to(prob.dtype))
    return selection(rebinned.contiguous(), image, padding)


def selection_export_form(prob: torch.Tensor, image: torch.Tensor, padding: str = "zeros") -> torch.Tensor:
    """The same sum from standard operators only (Pad, Slice, Mul, Add), what ``selection``
    runs while ``torch.onnx.export`` traces it (an autograd.Function has no ONNX form).

    Shapes as ``selection``: prob (B, D, H, W), image (B, C, H, W) -> (B, C, H, W).
    Forward only: autograd through it would save D shifted copies.
    """
    num_disp, width = prob.shape[1], image.shape[-1]
    if num_disp > 1:
        mode = "constant" if padding == "zeros" else "replicate"
        # (replicate padding takes both spatial axes; the rows get none)
        padded = torch.nn.functional.pad(image, (0, num_disp - 1, 0, 0), mode=mode)
    else:
        padded = image
    right = prob[:, :1] * image
    for d in range(1, num_disp):
        right = right + prob[:, d : d + 1] * padded[..., d : d + width]
    return right


def primitive_disparity(prob: torch.Tensor) -> torch.Tensor:
    """Expected disparity sum_d d * prob_d: (B, D, H, W) -> (B, 1, H, W), in VSN pixels."""
    if not isinstance(prob, torch.Tensor) or prob.dim() != 4 or not prob.is_floating_point():
        got = tuple(prob.shape) if isinstance(prob, torch.Tensor) else type(prob).__name__
        raise SVSError(f"primitive_disparity: prob must be a float (B, D, H, W) tensor, got {got}")
    if torch.onnx.is_in_onnx_export():
        return primitive_disparity_export_form(prob)
    disps = torch.arange(prob.shape[1], dtype=prob.dtype, device=prob.device)
    return torch.einsum("bdhw,d->bhw", prob, disps).unsqueeze(1)


def primitive_disparity_export_form(prob: torch.Tensor) -> torch.Tensor:
    """The same expectation as a 1x1 convolution with weights 0..D-1, what
    ``primitive_disparity`` exports to: ONNX Runtime's Einsum is ~10x slower than its Conv
    here. (B, D, H, W) -> (B, 1, H, W)."""
    num_disp = int(prob.shape[1])
    disps = torch.arange(num_disp, dtype=prob.dtype, device=prob.device).view(1, num_disp, 1, 1)
    return torch.nn.functional.conv2d(prob, disps)
