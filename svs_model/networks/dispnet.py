"""DispNetC and its full-resolution extension DispFullNet (paper Sec. 3.3).

Every prediction, at every level, is a disparity in pixels of the network INPUT
resolution (the ground truth is only resized, never rescaled, for the per-level losses),
made non-negative by ``clamp_non_negative`` (max(x, 0) forward, identity gradient).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from svs_model.config import SMNConfig
from svs_model.errors import SVSError
from svs_model.networks.layers import (
    LEAKY_SLOPE,
    bilinear_deconv,
    check_image_tensor,
    clamp_non_negative,
    conv_leaky,
    deconv_leaky,
    msra_init,
)
from svs_model.networks.mobilenet import (
    MOBILENET_TAP_CHANNELS,
    MobileNetV2Encoder,
    rgb01_to_mobilenet,
)
from svs_model.ops import correlation1d

SIZE_MULTIPLE = 64  # six stride-2 stages
FEATURES = ("dispnet", "mobilenet_v2")
MOBILENET_FEATURE_BLOCKS = 3  # stem + blocks 0-2: the stride-2 (16 ch) and stride-4 (24 ch) taps


def predict_conv(in_ch: int) -> nn.Conv2d:
    """3x3 conv to one disparity channel (no activation; clamped by the caller)."""
    conv = nn.Conv2d(in_ch, 1, 3, padding=1)
    msra_init(conv, 1.0)  # linear output
    return conv


class DispFullNet(nn.Module):
    """forward(left01, right01 (B, 3, H, W) RGB in [0, 1]) -> list of (B, 1, H_l, W_l),
    coarse to fine: levels 6..1 (1/64 .. 1/2) and, with ``full_resolution``, level 0 (H, W).
    H and W must be multiples of 64.
    """

    def __init__(self, cfg: SMNConfig) -> None:
        super().__init__()
        if len(cfg.encoder_channels) != 6 or len(cfg.decoder_channels) != 6:
            raise SVSError("SMN config needs 6 encoder_channels and 6 decoder_channels")
        self.cfg = cfg
        c1, c2, c3, c4, c5, c6 = cfg.encoder_channels
        d5, d4, d3, d2, d1, d0 = cfg.decoder_channels
        if cfg.features not in FEATURES:
            raise SVSError(f"SMN config: features must be one of {', '.join(FEATURES)}, got {cfg.features!r}")
        corr_ch = (2 if cfg.symmetric else 1) * cfg.max_displacement + 1
        hint_ch = 1 if cfg.match_hint else 0
        if cfg.features == "dispnet":
            self.conv1 = conv_leaky(3, c1, 7, 2)
            self.conv2 = conv_leaky(c1, c2, 5, 2)
        else:
            if c1 != MOBILENET_TAP_CHANNELS[0]:
                raise SVSError(f"SMN config: mobilenet_v2 features give {MOBILENET_TAP_CHANNELS[0]} channels at "
                               f"1/2, so encoder_channels[0] must be {MOBILENET_TAP_CHANNELS[0]}, got {c1}")
            self.mobilenet = MobileNetV2Encoder(num_blocks=MOBILENET_FEATURE_BLOCKS)
            self.feature_proj = conv_leaky(MOBILENET_TAP_CHANNELS[1], c2, 3)
        if cfg.match_hint:
            # sharpness of the soft-argmin over correlation scores (mean products, ~0.01-1)
            self.match_log_temperature = nn.Parameter(torch.tensor(math.log(10.0)))
        self.corr_act = nn.LeakyReLU(LEAKY_SLOPE) if cfg.corr_activation else nn.Identity()
        self.conv_redir = conv_leaky(c2, cfg.redir_channels, 1)
        self.conv3 = conv_leaky(corr_ch + cfg.redir_channels + hint_ch, c3, 5, 2)
        self.conv3_1 = conv_leaky(c3, c3, 3)
        self.conv4 = conv_leaky(c3, c4, 3, 2)
        self.conv4_1 = conv_leaky(c4, c4, 3)
        self.conv5 = conv_leaky(c4, c5, 3, 2)
        self.conv5_1 = conv_leaky(c5, c5, 3)
        self.conv6 = conv_leaky(c5, c6, 3, 2)
        self.conv6_1 = conv_leaky(c6, c6, 3)

        # Decoder levels 5..1 (and 0): (input feature channels, upconv out, skip channels).
        levels = [(c6, d5, c5), (d5, d4, c4), (d4, d3, c3), (d3, d2, c2), (d2, d1, c1)]
        if cfg.full_resolution:
            levels.append((d1, d0, 3))  # level 0 concatenates the left RGB input
        self.predict6 = predict_conv(c6)
        self.upconvs = nn.ModuleList()
        self.upflows = nn.ModuleList()
        self.iconvs = nn.ModuleList()
        self.predicts = nn.ModuleList()
        for i, (in_ch, up_ch, skip_ch) in enumerate(levels):
            level = 5 - i
            skip_ch += hint_ch if level == 2 else 0  # the 1/4 level also reads the matching hint
            # CRL's level 0: the iconv is twice as wide as the upconv (paper: 16 -> 32).
            iconv_ch = 2 * up_ch if level == 0 else up_ch
            self.upconvs.append(deconv_leaky(in_ch, up_ch))
            self.upflows.append(bilinear_deconv(1, 4, 2, 1))
            self.iconvs.append(conv_leaky(skip_ch + up_ch + 1, iconv_ch, 3, activation=cfg.iconv_activation))
            self.predicts.append(predict_conv(iconv_ch))

    @property
    def input_dtype(self) -> torch.dtype:
        """The dtype the network runs in: its first layer's (see cast_network)."""
        first = self.conv1[0] if self.cfg.features == "dispnet" else self.mobilenet.stem
        return first.weight.dtype

    @property
    def num_levels(self) -> int:
        return 1 + len(self.predicts)

    def check_input(self, left01: torch.Tensor, right01: torch.Tensor) -> None:
        if left01.shape != right01.shape or left01.ndim != 4 or left01.shape[1] != 3:
            raise SVSError(f"SMN inputs must be two (B, 3, H, W) tensors of one shape, got "
                           f"{tuple(left01.shape)} and {tuple(right01.shape)}")
        h, w = left01.shape[-2:]
        if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE or h < SIZE_MULTIPLE or w < SIZE_MULTIPLE:
            raise SVSError(f"SMN input size must be a multiple of {SIZE_MULTIPLE} (at least "
                           f"{SIZE_MULTIPLE}x{SIZE_MULTIPLE}), got {w}x{h}")
        check_image_tensor(left01, "SMN left input")
        check_image_tensor(right01, "SMN right input")

    def features(self, both01: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3, H, W) RGB in [0, 1] -> (conv1 (N, c1, H/2, W/2), conv2 (N, c2, H/4, W/4))."""
        if self.cfg.features == "dispnet":
            conv1 = self.conv1(both01)
            return conv1, self.conv2(conv1)
        half, quarter = self.mobilenet(rgb01_to_mobilenet(both01))[:2]
        return half, self.feature_proj(quarter)

    def match_hint(self, corr: torch.Tensor) -> torch.Tensor:
        """Soft-argmin of the raw correlation (B, K, h, w) -> (B, 1, h, w) expected
        displacement in pixels of the SMN input (the correlation runs at 1/4)."""
        d_min = -self.cfg.max_displacement if self.cfg.symmetric else 0
        disp = torch.arange(corr.shape[1], device=corr.device, dtype=torch.float32) + d_min
        prob = torch.softmax(corr.float() * self.match_log_temperature.float().exp(), dim=1)
        return (prob * disp.view(1, -1, 1, 1)).sum(1, keepdim=True) * 4.0

    def forward(self, left01: torch.Tensor, right01: torch.Tensor,
                with_matching: bool = False) -> list[torch.Tensor] | tuple[list[torch.Tensor], torch.Tensor]:
        self.check_input(left01, right01)
        dtype = self.input_dtype
        left01, right01 = left01.to(dtype), right01.to(dtype)
        batch = left01.shape[0]
        # Shared feature tower: run both views as one batch.
        conv1, conv2 = self.features(torch.cat([left01, right01], 0))
        conv1_l, conv2_l, conv2_r = conv1[:batch], conv2[:batch], conv2[batch:]
        raw_corr = correlation1d(conv2_l, conv2_r, self.cfg.max_displacement, self.cfg.symmetric)
        corr = self.corr_act(raw_corr)
        parts = [corr, self.conv_redir(conv2_l)]
        hint = None
        if self.cfg.match_hint:
            hint = self.match_hint(raw_corr)
            # the hint is an input: its gradient reaches the features through its own loss only
            hint_in = hint.detach().to(dtype)
            parts.append(hint_in)
            conv2_l = torch.cat([conv2_l, hint_in], 1)
        x = torch.cat(parts, 1)
        conv3_1 = self.conv3_1(self.conv3(x))
        conv4_1 = self.conv4_1(self.conv4(conv3_1))
        conv5_1 = self.conv5_1(self.conv5(conv4_1))
        conv6_1 = self.conv6_1(self.conv6(conv5_1))

        skips = [conv5_1, conv4_1, conv3_1, conv2_l, conv1_l, left01][: len(self.predicts)]
        raw = self.predict6(conv6_1)
        pred = clamp_non_negative(raw)
        pyramid = [pred.float()]
        feat = conv6_1
        for upconv, upflow, iconv, predict, skip in zip(
                self.upconvs, self.upflows, self.iconvs, self.predicts, skips, strict=True):
            # the authors upsample the raw prediction; the clamp only feeds their loss
            coarse = raw if self.cfg.upsample_raw else pred
            feat = iconv(torch.cat([skip, upconv(feat), upflow(coarse)], 1))
            raw = predict(feat)
            pred = clamp_non_negative(raw)
            pyramid.append(pred.float())
        if with_matching:
            if hint is None:
                raise SVSError("with_matching needs an SMN with match_hint")
            return pyramid, hint
        return pyramid


def DispNetC(cfg: SMNConfig) -> DispFullNet:  # noqa: N802 - named after the paper's network
    """DispNetC: the same network without level 0 (finest output at 1/2 resolution)."""
    from dataclasses import replace

    return DispFullNet(replace(cfg, full_resolution=False))
