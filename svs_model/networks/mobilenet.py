"""MobileNetV2 1.0 (Sandler et al., CVPR 2018) as a five-tap feature encoder, and the
ImageNet classifier built on it (used to prove a weight conversion against TFLite).

The layout is the one of TensorFlow's MobileNetV2 after BatchNorm folding: every
convolution carries a bias and there is no BatchNorm layer. TensorFlow's ``SAME`` padding
is reproduced exactly: a stride-2 3x3 convolution on an even-sized input pads one row at
the bottom and one column on the right only (PyTorch's symmetric ``padding=1`` would shift
every feature by half a pixel and change the ImageNet features).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# (expansion t, output channels c, repeats n, stride of the first repeat s): Table 2 of
# the MobileNetV2 paper, 17 inverted-residual blocks in all.
INVERTED_RESIDUAL_SETTING = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)
STEM_CHANNELS = 32
HEAD_CHANNELS = 1280
NUM_CLASSES = 1001  # background + the 1000 ImageNet-1k classes (TF-slim's labelling)
# Channels of the taps at strides 2, 4, 8, 16, 32: the last block of each resolution.
MOBILENET_TAP_CHANNELS = (16, 24, 32, 96, 320)
# Indices (into the 17 blocks) of those last blocks.
TAP_BLOCKS = (0, 2, 5, 12, 16)


def rgb01_to_mobilenet(x: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1] -> RGB in [-1, 1], the input of the ImageNet weights."""
    return x * 2.0 - 1.0


def same_padding(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """TensorFlow ``SAME`` padding of one axis: (before, after) in pixels.

    The output has ceil(size / stride) samples; the padding needed for that is split with
    the odd pixel after (bottom / right), e.g. size 224, kernel 3, stride 2 -> (0, 1).
    """
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


class SameConv2d(nn.Conv2d):
    """Conv2d with bias and TensorFlow ``SAME`` padding (output size ceil(in / stride)).

    (B, C_in, H, W) -> (B, C_out, ceil(H / stride), ceil(W / stride)).
    """

    def __init__(self, in_ch: int, out_ch: int, kernel: int, stride: int = 1,
                 groups: int = 1) -> None:
        # Stride 1 with an odd kernel pads symmetrically: let the convolution do it (no
        # extra copy). Stride 2 pads asymmetrically, in forward.
        symmetric = stride == 1 and kernel % 2 == 1
        super().__init__(in_ch, out_ch, kernel, stride, padding=kernel // 2 if symmetric else 0,
                         groups=groups, bias=True)
        self.same_pad_in_forward = not symmetric and kernel > 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.same_pad_in_forward:
            k_h, k_w = self.kernel_size
            s_h, s_w = self.stride
            top, bottom = same_padding(x.shape[-2], k_h, s_h)
            left, right = same_padding(x.shape[-1], k_w, s_w)
            x = F.pad(x, (left, right, top, bottom))
        return super().forward(x)


class InvertedResidual(nn.Module):
    """1x1 expand + ReLU6 (absent when t = 1), 3x3 depthwise (stride s) + ReLU6, 1x1 linear
    projection; the input is added back when the stride is 1 and the widths match.

    (B, in_ch, H, W) -> (B, out_ch, ceil(H / stride), ceil(W / stride)).
    """

    def __init__(self, in_ch: int, out_ch: int, stride: int, expansion: int) -> None:
        super().__init__()
        hidden = in_ch * expansion
        self.expand = SameConv2d(in_ch, hidden, 1) if expansion != 1 else None
        self.depthwise = SameConv2d(hidden, hidden, 3, stride, groups=hidden)
        self.project = SameConv2d(hidden, out_ch, 1)
        self.residual = stride == 1 and in_ch == out_ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu6(self.expand(x)) if self.expand is not None else x
        h = self.project(F.relu6(self.depthwise(h)))
        return x + h if self.residual else h


class MobileNetV2Encoder(nn.Module):
    """MobileNetV2 1.0 without its head: stem conv (stride 2) + 17 inverted residuals.

    forward(x: (B, 3, H, W) RGB scaled to [-1, 1], see ``rgb01_to_mobilenet``) -> list of
    5 feature maps at strides 2, 4, 8, 16, 32 (the outputs of the last block of each
    resolution), channels ``MOBILENET_TAP_CHANNELS``: tap k has shape
    (B, MOBILENET_TAP_CHANNELS[k], H / 2^(k+1), W / 2^(k+1)) for H, W multiples of 32
    (other sizes give ceil-divided maps, as in TensorFlow). Convolutions carry biases
    (BatchNorm is folded in the ImageNet weights); ReLU6 as in MobileNetV2.
    Weights: ``svs_model.networks.tflite_weights.load_imagenet_encoder``.
    num_blocks: keep only the first blocks (3: the stride-2 and stride-4 taps, the stereo
    network's feature tower); forward then returns the taps those blocks reach.
    """

    def __init__(self, num_blocks: int = 17) -> None:
        super().__init__()
        self.stem = SameConv2d(3, STEM_CHANNELS, 3, stride=2)
        blocks: list[InvertedResidual] = []
        in_ch = STEM_CHANNELS
        for expansion, out_ch, repeats, first_stride in INVERTED_RESIDUAL_SETTING:
            for i in range(repeats):
                blocks.append(InvertedResidual(in_ch, out_ch, first_stride if i == 0 else 1,
                                               expansion))
                in_ch = out_ch
        self.blocks = nn.ModuleList(blocks[:num_blocks])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = F.relu6(self.stem(x))
        taps: list[torch.Tensor] = []
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i in TAP_BLOCKS:
                taps.append(x)
        return taps


class MobileNetV2Classifier(nn.Module):
    """The ImageNet classifier: encoder + 1x1 conv to 1280 + ReLU6 + global average pool +
    1x1 conv classifier.

    forward(x: (B, 3, H, W) RGB in [-1, 1], 224x224 for ImageNet) -> (B, 1001) logits
    (class 0 is background; softmax gives the class probabilities).
    """

    def __init__(self) -> None:
        super().__init__()
        self.encoder = MobileNetV2Encoder()
        self.head = SameConv2d(MOBILENET_TAP_CHANNELS[-1], HEAD_CHANNELS, 1)
        self.classifier = SameConv2d(HEAD_CHANNELS, NUM_CLASSES, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu6(self.head(self.encoder(x)[-1]))
        return self.classifier(h.mean(dim=(2, 3), keepdim=True)).flatten(1)
