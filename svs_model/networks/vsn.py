"""View synthesis network (paper Sec. 3.2): Deep3D with the SVS changes.

left RGB [0, 1] -> VGG16 taps pool1..pool5 (or MobileNetV2's five taps at the same
strides, ``encoder="mobilenet_v2"``) -> five branches, each upsampled to half the input size
by a bilinear-initialised grouped deconvolution -> sum -> x2 deconv -> two convs -> softmax
over D disparities = P -> selection layer -> right view.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from svs_model.config import VSNConfig
from svs_model.errors import SVSError
from svs_model.networks.layers import bilinear_deconv, check_image_tensor, conv_relu
from svs_model.networks.vgg import VGG_MEAN_BGR, VGG16Features
from svs_model.ops import primitive_disparity, selection
from svs_model.ops.selection import selection_scaled

ENCODERS = ("vgg", "mobilenet_v2")

# (kernel, stride, padding) of the deconv that brings pool_k (1 / 2^k) to 1 / 2 resolution.
BRANCH_DECONVS = ((1, 1, 0), (4, 2, 1), (8, 4, 2), (16, 8, 4), (32, 16, 8))


LOGIT_INIT_STD = 1e-4


def rgb01_to_vgg(x: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1] -> BGR 0..255 minus the VGG mean (Caffe convention)."""
    mean = x.new_tensor(VGG_MEAN_BGR).view(1, 3, 1, 1)
    return x.flip(1) * 255.0 - mean


def vgg_to_rgb01(x: torch.Tensor) -> torch.Tensor:
    """Inverse of ``rgb01_to_vgg`` (no clamping: gradients stay intact)."""
    mean = x.new_tensor(VGG_MEAN_BGR).view(1, 3, 1, 1)
    return ((x + mean) / 255.0).flip(1)


def channel_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over dim 1 of (B, D, H, W); ``channel_softmax_export_form`` while exporting."""
    if torch.onnx.is_in_onnx_export():
        return channel_softmax_export_form(logits)
    return torch.softmax(logits, dim=1)


def channel_softmax_export_form(logits: torch.Tensor) -> torch.Tensor:
    """exp(x - max) / sum over dim 1, as separate ONNX operators: ONNX Runtime's Softmax
    over a non-last axis transposes the volume twice (3x slower at the paper's
    65 x 192 x 640). (B, D, H, W) -> (B, D, H, W)."""
    e = torch.exp(logits - logits.amax(dim=1, keepdim=True))
    return e / e.sum(dim=1, keepdim=True)


class FcTop(nn.Module):
    """The paper's pool5 branch: fc + ReLU + dropout, fc + ReLU + dropout, fc -> reshape.

    (B, C5, h/32, w/32) -> (B, branch_channels, h/32, w/32); tied to the input size.
    """

    def __init__(self, in_ch: int, grid_hw: tuple[int, int], hidden: int, out_ch: int) -> None:
        super().__init__()
        self.grid_hw = grid_hw
        self.out_ch = out_ch
        gh, gw = grid_hw
        self.fc = nn.Sequential(
            nn.Flatten(),
            nn.Linear(in_ch * gh * gw, hidden), nn.ReLU(inplace=True), nn.Dropout(0.5),
            nn.Linear(hidden, hidden), nn.ReLU(inplace=True), nn.Dropout(0.5),
            nn.Linear(hidden, out_ch * gh * gw), nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(x).view(x.shape[0], self.out_ch, *self.grid_hw)


class ViewSynthesisNet(nn.Module):
    """forward(left01 (B, 3, h, w) RGB in [0, 1]) -> dict:
        prob: (B, D, h, w) softmax over disparities 0..D-1 (VSN pixels),
        right: (B, 3, h, w) synthetic right view, RGB [0, 1] (not clamped),
        prob_disparity: (B, 1, h, w) sum_d d * P_d in VSN pixels.
    h, w must be multiples of 32; the fc top additionally needs exactly (cfg.height, cfg.width).
    """

    def __init__(self, cfg: VSNConfig) -> None:
        super().__init__()
        if cfg.top not in ("fc", "conv"):
            raise SVSError(f"VSN top must be 'fc' or 'conv', got {cfg.top!r}")
        if cfg.encoder not in ENCODERS:
            raise SVSError(f"VSN encoder must be one of {', '.join(ENCODERS)}, got {cfg.encoder!r}")
        if cfg.width % 32 or cfg.height % 32:
            raise SVSError(f"VSN size must be a multiple of 32, got {cfg.width}x{cfg.height}")
        self.cfg = cfg
        c = cfg.branch_channels
        if cfg.encoder == "mobilenet_v2":
            from svs_model.networks.mobilenet import MOBILENET_TAP_CHANNELS, MobileNetV2Encoder

            self.backbone, taps = MobileNetV2Encoder(), MOBILENET_TAP_CHANNELS
        else:
            self.backbone, taps = VGG16Features(tuple(cfg.vgg_channels)), tuple(cfg.vgg_channels)
        self.branches = nn.ModuleList(
            nn.Sequential(conv_relu(ch, c, 3, cfg.batchnorm), conv_relu(c, c, 3, cfg.batchnorm))
            for ch in taps[:4]
        )
        if cfg.top == "fc":
            self.top = FcTop(taps[4], (cfg.height // 32, cfg.width // 32), cfg.fc_channels, c)
        else:
            self.top = nn.Sequential(conv_relu(taps[4], c), conv_relu(c, c))
        self.branch_up = nn.ModuleList(bilinear_deconv(c, k, s, p, bias=cfg.deconv_bias)
                                       for k, s, p in BRANCH_DECONVS)
        self.head_up = bilinear_deconv(c, 4, 2, 1, bias=cfg.deconv_bias)
        self.head = nn.Sequential(conv_relu(c, c), nn.Conv2d(c, cfg.num_disparities, 3, padding=1))
        # Start the softmax near uniform: with PyTorch's default init on Caffe-scale
        # (0..255) features the logits' spread is ~30, P starts one-hot, softmax gradients
        # vanish and training collapses to a constant disparity.
        nn.init.normal_(self.head[1].weight, std=LOGIT_INIT_STD)
        nn.init.zeros_(self.head[1].bias)

    def check_input(self, left01: torch.Tensor) -> None:
        if not isinstance(left01, torch.Tensor) or left01.ndim != 4 or left01.shape[1] != 3:
            raise SVSError(f"VSN input must be (B, 3, h, w), got {tuple(getattr(left01, 'shape', ()))}")
        check_image_tensor(left01, "VSN input")
        h, w = left01.shape[-2:]
        if self.cfg.top == "fc" and (h, w) != (self.cfg.height, self.cfg.width):
            raise SVSError(f"this VSN has the fc top sized for {self.cfg.width}x{self.cfg.height}; "
                           f"got input {w}x{h}")
        if h % 32 or w % 32 or h < 32 or w < 32:
            raise SVSError(f"VSN input size must be a multiple of 32 (at least 32x32), got {w}x{h}")

    def encoder_input(self, left01: torch.Tensor) -> torch.Tensor:
        """(B, 3, h, w) RGB [0, 1] -> what the encoder takes: Caffe's BGR minus the mean for
        VGG, [-1, 1] RGB for MobileNetV2 (each as its ImageNet weights were trained)."""
        if self.cfg.encoder == "mobilenet_v2":
            from svs_model.networks.mobilenet import rgb01_to_mobilenet

            return rgb01_to_mobilenet(left01)
        return rgb01_to_vgg(left01)

    def probabilities(self, encoder_in: torch.Tensor) -> torch.Tensor:
        """(B, 3, h, w) image normalised by ``encoder_input`` -> (B, D, h, w) probabilities."""
        pools = self.backbone(encoder_in.to(next(self.backbone.parameters()).dtype))
        feats = [branch(p) for branch, p in zip(self.branches, pools[:4], strict=True)]
        feats.append(self.top(pools[4]))
        summed = sum(up(f) for up, f in zip(self.branch_up, feats, strict=True))
        x = self.head[0](torch.relu(self.head_up(torch.relu(summed))))
        # The softmax over channels and the selection want NCHW (several times slower on
        # channels_last). In float32 the D-channel conv is cheapest run in NCHW; in bfloat16
        # it is 3x faster on channels_last, which outweighs the layout change after it.
        last = self.head[1]
        if x.dtype == torch.bfloat16:
            logits = last(x).contiguous()
        else:
            logits = F.conv2d(x.contiguous(), last.weight.contiguous(), last.bias, padding=1)
        return channel_softmax(logits.float())

    def render(self, left01: torch.Tensor, prob: torch.Tensor,
               baseline_ratio: torch.Tensor | None = None) -> torch.Tensor:
        """The right view (B, 3, h, w) RGB [0, 1] that ``prob`` (B, D, h, w) selects from
        ``left01``; ``baseline_ratio`` (B,): the right camera at that many times the baseline
        P was trained for (channel d shifts by d x ratio px; None = 1)."""
        # float32 for the selection: bf16's 8-bit mantissa would quantise 0..255 to steps of 1
        # Selection on the mean-subtracted image: columns past the edge read the mean colour.
        # (contiguous: the op's loops over d are slow on channels_last tensors)
        image_vgg = rgb01_to_vgg(left01.float()).contiguous()
        if baseline_ratio is None:
            return vgg_to_rgb01(selection(prob, image_vgg, padding=self.cfg.padding))
        return vgg_to_rgb01(selection_scaled(prob, image_vgg, baseline_ratio, padding=self.cfg.padding))

    def forward(self, left01: torch.Tensor, baseline_ratio: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``baseline_ratio`` (B,): render the right view of a camera with that many times the
        canonical baseline (training on pairs of other rigs); None renders the canonical one."""
        self.check_input(left01)
        prob = self.probabilities(self.encoder_input(left01.float())).contiguous()
        return {"prob": prob, "right": self.render(left01, prob, baseline_ratio),
                "prob_disparity": primitive_disparity(prob)}


def fold_batchnorm(vsn: ViewSynthesisNet) -> ViewSynthesisNet:
    """The same function as ``vsn`` (eval mode) without BatchNorm: every branch conv + BN
    pair becomes one conv with a bias (``torch.nn.utils.fuse_conv_bn_weights``).

    paper Sec. 4.2: the authors train the VSN with BN in the pool1..pool4 branches first, then drop
    BN and continue; folding it in keeps what that first stage learned, exactly.
    Returns a new network; ``vsn`` is unchanged. A network without BN is returned copied.
    """
    from dataclasses import replace

    from torch.nn.utils import fuse_conv_bn_weights

    out = ViewSynthesisNet(replace(vsn.cfg, batchnorm=False)).to(next(vsn.parameters()).device)
    state = {k: v for k, v in vsn.state_dict().items() if not k.startswith("branches.")}
    for i, src in enumerate(vsn.branches):
        for j, layer in enumerate(src):
            conv = layer[0]
            bn = layer[1] if isinstance(layer[1], nn.BatchNorm2d) else None
            if bn is None:
                weight, bias = conv.weight, conv.bias
            else:
                weight, bias = fuse_conv_bn_weights(conv.weight, conv.bias, bn.running_mean, bn.running_var,
                                                    bn.eps, bn.weight, bn.bias)
            state[f"branches.{i}.{j}.0.weight"] = weight.detach().clone()
            state[f"branches.{i}.{j}.0.bias"] = bias.detach().clone()
    out.load_state_dict(state)
    return out
