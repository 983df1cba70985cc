"""SVSNet: VSN -> selection -> synthetic right view -> learnable x2 upsampling -> SMN
(paper Sec. 3.1). Submodules ``.vsn``, ``.upsample``, ``.smn``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from svs_model.config import SVSConfig
from svs_model.errors import SVSError
from svs_model.networks.dispnet import SIZE_MULTIPLE, DispFullNet
from svs_model.networks.layers import LearnedUpsample
from svs_model.networks.vsn import ViewSynthesisNet

# Which submodules each training stage owns (checkpoint "parts").
STAGE_PARTS: dict[str, tuple[str, ...]] = {
    "vsn": ("vsn",),
    "smn": ("upsample", "smn"),
    "e2e": ("vsn", "upsample", "smn"),
}


class SVSNet(nn.Module):
    """forward(left_vsn01 (B, 3, h, w), left_smn01 (B, 3, s h, s w), right_smn01=None) -> dict:
        prob (B, D, h, w), right (B, 3, h, w) VSN-resolution synthetic right view in [0, 1],
        right_up (B, 3, s h, s w) what the SMN matched against, prob_disparity (B, 1, h, w)
        VSN pixels, pyramid (list, coarse -> fine, SMN-input pixels), disparity
        (B, 1, s h, s w) SMN-input pixels.
    With ``right_smn01`` ("stereo_gt_right") the SMN matches the real right view; the VSN
    still runs so its outputs are reported.
    """

    def __init__(self, cfg: SVSConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.vsn = ViewSynthesisNet(cfg.vsn)
        self.upsample = LearnedUpsample(3, cfg.smn_scale)
        self.smn = DispFullNet(cfg.smn)

    def synthesize(self, left_vsn01: torch.Tensor) -> dict[str, torch.Tensor]:
        """VSN alone: dict(prob, right, prob_disparity)."""
        return self.vsn(left_vsn01)

    def match(self, left_smn01: torch.Tensor, right_smn01: torch.Tensor) -> dict[str, torch.Tensor]:
        """SMN alone on (B, 3, H, W) RGB [0, 1] pairs of any size: dict(pyramid, disparity
        (B, 1, H, W) in pixels of the input).

        The SMN's six stride-2 stages need multiples of 64, so other sizes are padded on the
        right and bottom by edge replication (zeros would put a false vertical edge at the
        border for the correlation to match) and every output is cropped back: the disparity
        to H x W, pyramid level k (1 / 2^k of the padded size) to ceil(H / 2^k) x ceil(W / 2^k).
        Padding on the right and bottom leaves the column origin, hence disparities, unchanged.
        """
        h, w = left_smn01.shape[-2:]
        if right_smn01.shape[-2:] != (h, w):
            raise SVSError(f"SMN inputs differ in size: {w}x{h} and "
                           f"{right_smn01.shape[-1]}x{right_smn01.shape[-2]}")
        pad_h, pad_w = -h % SIZE_MULTIPLE, -w % SIZE_MULTIPLE
        if pad_h or pad_w:  # the SMN checks dtype and NaN after this; padding keeps both
            left_smn01 = F.pad(left_smn01, (0, pad_w, 0, pad_h), mode="replicate")
            right_smn01 = F.pad(right_smn01, (0, pad_w, 0, pad_h), mode="replicate")
        pyramid = self.smn(left_smn01, right_smn01)
        if pad_h or pad_w:
            full_h = h + pad_h
            pyramid = [lvl[..., : -(-h * lvl.shape[-2] // full_h), : -(-w * lvl.shape[-1] // (w + pad_w))]
                       for lvl in pyramid]
        disparity = pyramid[-1]
        if disparity.shape[-2:] != (h, w):  # DispNetC stops at 1/2
            disparity = F.interpolate(disparity, size=(h, w), mode="bilinear", align_corners=False)
        return {"pyramid": pyramid, "disparity": disparity}

    def forward(self, left_vsn01: torch.Tensor, left_smn01: torch.Tensor,
                right_smn01: torch.Tensor | None = None) -> dict:
        s = self.cfg.smn_scale
        h, w = left_vsn01.shape[-2:]
        if left_smn01.shape[-2:] != (s * h, s * w):
            raise SVSError(f"SMN input must be {s}x the VSN input ({s * w}x{s * h}), got "
                           f"{left_smn01.shape[-1]}x{left_smn01.shape[-2]}")
        out = dict(self.synthesize(left_vsn01))
        out["right_up"] = self.upsample(out["right"])
        target = out["right_up"] if right_smn01 is None else right_smn01
        out.update(self.match(left_smn01, target))
        return out
