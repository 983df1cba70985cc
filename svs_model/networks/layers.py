"""Small building blocks shared by the networks: conv + activation helpers and grouped
deconvolutions initialised to bilinear upsampling (Caffe's ``bilinear`` filler)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from svs_model.errors import SVSError

LEAKY_SLOPE = 0.1


def check_image_tensor(x: torch.Tensor, what: str) -> None:
    """SVSError unless ``x`` is a float tensor without NaN or inf (one reduction, ~1 pass)."""
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        got = x.dtype if isinstance(x, torch.Tensor) else type(x).__name__
        raise SVSError(f"{what} must be a float tensor (RGB in [0, 1]), got {got}")
    if not bool(torch.isfinite(x).all()):
        raise SVSError(f"{what} contains NaN or inf values")


def conv_leaky(in_ch: int, out_ch: int, kernel: int, stride: int = 1, activation: bool = True) -> nn.Sequential:
    """Conv (same padding) + LeakyReLU(0.1), MSRA-initialised (DispNet's layers).

    activation False puts an identity in the LeakyReLU's place (the authors' ``iconv``
    layers have none), so the state-dict keys (``N.0.weight``) are the same either way.
    """
    conv = nn.Conv2d(in_ch, out_ch, kernel, stride, padding=kernel // 2)
    msra_init(conv, LEAKY_SLOPE)
    act: nn.Module = nn.LeakyReLU(LEAKY_SLOPE, inplace=True) if activation else nn.Identity()
    return nn.Sequential(conv, act)


def conv_relu(in_ch: int, out_ch: int, kernel: int = 3, batchnorm: bool = False) -> nn.Sequential:
    """Conv (same padding) [+ BatchNorm eps 1e-3] + ReLU (the VSN's branch layers)."""
    conv = nn.Conv2d(in_ch, out_ch, kernel, padding=kernel // 2, bias=not batchnorm)
    msra_init(conv, 0.0)
    layers: list[nn.Module] = [conv]
    if batchnorm:
        layers.append(nn.BatchNorm2d(out_ch, eps=1e-3))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def msra_init(module: nn.Conv2d | nn.ConvTranspose2d | nn.Linear, negative_slope: float) -> None:
    """He/MSRA normal init for weights, zero bias."""
    nn.init.kaiming_normal_(module.weight, a=negative_slope, nonlinearity="leaky_relu")
    if module.bias is not None:
        nn.init.zeros_(module.bias)


def bilinear_kernel(kernel: int) -> torch.Tensor:
    """(kernel, kernel) float32 weights of Caffe's bilinear filler.

    With stride s = kernel / 2 and padding s / 2 a transposed convolution with these
    weights is bilinear upsampling by s (half-pixel centres, as align_corners=False);
    kernel 1 is the identity.
    """
    factor = math.ceil(kernel / 2)
    centre = (2 * factor - 1 - factor % 2) / (2.0 * factor)
    taps = 1.0 - torch.abs(torch.arange(kernel, dtype=torch.float64) / factor - centre)
    return torch.outer(taps, taps).float()


class GroupedDeconv(nn.ConvTranspose2d):
    """A transposed conv that runs in its weights' dtype (kept float32 by ``cast_network``)
    and returns its input's dtype: oneDNN has no fast bfloat16 path for grouped (depthwise)
    deconvolutions, which are 2-10x slower in bfloat16 than in float32."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_autocast_enabled("cpu") or torch.is_autocast_enabled("cuda"):
            with torch.autocast(x.device.type, enabled=False):
                return super().forward(x.to(self.weight.dtype)).to(x.dtype)
        if x.dtype == self.weight.dtype:
            return super().forward(x)
        return super().forward(x.to(self.weight.dtype)).to(x.dtype)


def cast_network(module: nn.Module, dtype: torch.dtype) -> nn.Module:
    """Cast a network's weights to ``dtype`` in place for inference, keeping the grouped
    deconvolutions in float32 (see ``GroupedDeconv``); returns the module."""
    module.to(dtype)
    for m in module.modules():
        if isinstance(m, GroupedDeconv):
            m.float()
    return module


def bilinear_deconv(channels: int, kernel: int, stride: int, padding: int,
                    bias: bool = False) -> nn.ConvTranspose2d:
    """Grouped (groups = channels) learnable transposed conv, bilinear-initialised; with
    ``bias`` a learnable per-channel bias initialised to 0 (Caffe's constant filler).

    Shapes: (B, C, h, w) -> (B, C, (h - 1) * stride - 2 * padding + kernel, ...).
    """
    deconv = GroupedDeconv(channels, channels, kernel, stride, padding, groups=channels, bias=bias)
    with torch.no_grad():
        deconv.weight.copy_(bilinear_kernel(kernel).expand(channels, 1, kernel, kernel))
        if deconv.bias is not None:
            deconv.bias.zero_()
    return deconv


def deconv_leaky(in_ch: int, out_ch: int) -> nn.Sequential:
    """4x4 stride-2 transposed conv + LeakyReLU(0.1), MSRA init (DispNet's upconvs)."""
    deconv = nn.ConvTranspose2d(in_ch, out_ch, 4, 2, 1)
    msra_init(deconv, LEAKY_SLOPE)
    return nn.Sequential(deconv, nn.LeakyReLU(LEAKY_SLOPE, inplace=True))


class LearnedUpsample(nn.Module):
    """Learnable x``scale`` upsampling: a grouped transposed conv (k = 2 s, p = s / 2),
    bilinear-initialised, run on an edge-replicated border so that at initialisation it
    equals ``F.interpolate(mode="bilinear", align_corners=False)`` on the whole image
    (zero padding would darken the outermost rows and columns).

    Shapes: (B, C, h, w) -> (B, C, scale * h, scale * w).
    """

    def __init__(self, channels: int, scale: int = 2) -> None:
        super().__init__()
        if scale < 2 or scale % 2:
            raise ValueError(f"LearnedUpsample needs an even scale >= 2, got {scale}")
        self.scale = scale
        self.deconv = bilinear_deconv(channels, 2 * scale, scale, scale // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.scale
        y = self.deconv(F.pad(x, (1, 1, 1, 1), mode="replicate"))
        return y[:, :, s:-s, s:-s]


def clamp_non_negative(x: torch.Tensor) -> torch.Tensor:
    """max(x, 0) in the forward pass with an identity gradient (straight-through).

    A plain ReLU would stop the gradient of every pixel predicted negative, so a level
    that starts below zero where the ground truth is positive could never recover.
    """
    if not torch.is_grad_enabled():
        return x.clamp(min=0.0)
    return x + (x.clamp(min=0.0) - x).detach()
