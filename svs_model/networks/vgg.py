"""VGG16 backbone (conv1_1 ... pool5) in torchvision's ``vgg16().features`` layout, and
loading ImageNet conv weights from a local file in that layout.

The network takes Caffe-style input (BGR, 0..255 minus the VGG mean). torchvision's
ImageNet weights expect RGB in [0, 1] normalised by its mean / std instead; loading them
with ``convention="torchvision"`` folds that normalisation into conv1_1 so both files work.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from svs_model.errors import SVSError

# Caffe VGG16 mean, BGR order, 0..255 (docs/method.md, "View synthesis network").
VGG_MEAN_BGR = (103.939, 116.779, 123.68)
# torchvision's ImageNet normalisation, RGB order, 0..1.
TORCHVISION_MEAN_RGB = (0.485, 0.456, 0.406)
TORCHVISION_STD_RGB = (0.229, 0.224, 0.225)

CONVS_PER_BLOCK = (2, 2, 3, 3, 3)
# Indices of the 13 convs inside torchvision's vgg16().features (ReLU after each conv,
# max-pool after each block): features.0.weight ... features.28.bias.
CONV_INDICES = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
POOL_INDICES = (4, 9, 16, 23, 30)


class VGG16Features(nn.Module):
    """VGG16 conv1_1 ... pool5 with configurable block widths.

    forward: (B, 3, H, W) Caffe-normalised BGR -> [pool1 .. pool5], pool_k of shape
    (B, channels[k-1], H / 2^k, W / 2^k).
    """

    def __init__(self, channels: tuple[int, int, int, int, int] = (64, 128, 256, 512, 512)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for n_convs, out_ch in zip(CONVS_PER_BLOCK, channels, strict=True):
            for _ in range(n_convs):
                conv = nn.Conv2d(in_ch, out_ch, 3, padding=1)
                nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
                nn.init.zeros_(conv.bias)
                layers += [conv, nn.ReLU(inplace=True)]
                in_ch = out_ch
            layers.append(nn.MaxPool2d(2, 2))
        # Named ``features`` with torchvision's indices so state-dict keys match.
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        pools = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in POOL_INDICES:
                pools.append(x)
        return pools


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Tensors of a ``.safetensors`` file, or of a ``.pth`` / ``.pt`` read with
    ``torch.load(weights_only=True)`` (no arbitrary unpickling)."""
    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: VGG16 weights file not found")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt or hostile files surface as one line
        raise SVSError(f"{path}: cannot read weights ({type(e).__name__}: {e})") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise SVSError(f"{path}: expected a state dict of tensors, got {type(state).__name__}")
    return state


def fold_torchvision_normalisation(weight: torch.Tensor, bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn conv1_1 weights for torchvision input (RGB, (x/255 - mean) / std) into weights
    for Caffe input (BGR, x - mean_bgr), giving the same response away from the border.

    weight: (C, 3, 3, 3) over RGB input channels; bias: (C,).
    """
    std = torch.tensor(TORCHVISION_STD_RGB, dtype=torch.float64)
    mean_tv = torch.tensor(TORCHVISION_MEAN_RGB, dtype=torch.float64)
    mean_caffe_rgb = torch.tensor(VGG_MEAN_BGR[::-1], dtype=torch.float64)
    w = weight.double() / (255.0 * std).view(1, 3, 1, 1)
    # torchvision input = (x_caffe + mean_caffe) / (255 std) - mean_tv / std
    offset = mean_caffe_rgb / (255.0 * std) - mean_tv / std
    b = bias.double() + (weight.double() * offset.view(1, 3, 1, 1)).sum(dim=(1, 2, 3))
    return w.flip(1).float(), b.float()  # flip: RGB input channels -> BGR


def load_vgg16_weights(backbone: VGG16Features, path: str | os.PathLike,
                       convention: str = "torchvision") -> list[str]:
    """Copy the 13 conv layers of a torchvision-layout ``vgg16`` state dict into ``backbone``.

    Args:
        path: ``.safetensors`` or ``.pth`` file with keys ``features.{i}.weight|bias``
            (a ``features.`` prefix under a model prefix such as ``module.`` is accepted).
        convention: ``"torchvision"`` (RGB, mean/std-normalised; conv1_1 is converted) or
            ``"caffe"`` (BGR, mean-subtracted 0..255; copied as is).
    Returns:
        the names of the tensors loaded. Raises SVSError naming a missing or mis-shaped tensor.
    """
    if convention not in ("torchvision", "caffe"):
        raise SVSError(f"VGG weights convention must be 'torchvision' or 'caffe', got {convention!r}")
    state = read_state_dict(path)
    prefix = next((k[: k.index("features.")] for k in state if "features." in k), "")
    target = backbone.features
    loaded: list[str] = []
    new: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    for idx in CONV_INDICES:
        conv = target[idx]
        tensors = []
        for part, expected in (("weight", conv.weight.shape), ("bias", conv.bias.shape)):
            name = f"{prefix}features.{idx}.{part}"
            if name not in state:
                raise SVSError(f"{path}: tensor {name!r} missing (expected shape {tuple(expected)})")
            t = state[name]
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(expected):
                got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise SVSError(f"{path}: tensor {name!r} has shape {got}, expected {tuple(expected)}")
            tensors.append(t.detach().float())
            loaded.append(name)
        new[idx] = (tensors[0], tensors[1])
    if convention == "torchvision":
        new[0] = fold_torchvision_normalisation(*new[0])
    with torch.no_grad():
        for idx, (w, b) in new.items():
            target[idx].weight.copy_(w)
            target[idx].bias.copy_(b)
    return loaded
