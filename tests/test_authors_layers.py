"""The layer choices of the authors' prototxt (docs/method.md): config fields whose defaults
keep the shipped checkpoints' function, and the ``paper`` preset that takes the authors'."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from svs_model.checkpoint import load_checkpoint, resolve_checkpoint, shipped_names
from svs_model.config import SMNConfig, SVSConfig, VSNConfig, get_preset
from svs_model.networks import DispFullNet, ViewSynthesisNet
from svs_model.ops import correlation1d

NEW_SMN_FIELDS = ("corr_activation", "iconv_activation", "upsample_raw")


def legacy_smn_forward(smn: DispFullNet, left: torch.Tensor, right: torch.Tensor) -> list[torch.Tensor]:
    """The SMN as it ran before the authors' layer choices were modelled, written out with
    the network's own weights: LeakyReLU on the correlation and after every iconv, the
    clamped prediction upsampled to the next level."""
    cfg, b = smn.cfg, left.shape[0]
    conv1 = smn.conv1(torch.cat([left, right], 0))
    conv2 = smn.conv2(conv1)
    corr = F.leaky_relu(correlation1d(conv2[:b], conv2[b:], cfg.max_displacement, cfg.symmetric), 0.1)
    conv3_1 = smn.conv3_1(smn.conv3(torch.cat([corr, smn.conv_redir(conv2[:b])], 1)))
    conv4_1 = smn.conv4_1(smn.conv4(conv3_1))
    conv5_1 = smn.conv5_1(smn.conv5(conv4_1))
    feat = smn.conv6_1(smn.conv6(conv5_1))
    pred = smn.predict6(feat).clamp(min=0)
    out = [pred]
    skips = [conv5_1, conv4_1, conv3_1, conv2[:b], conv1[:b], left]
    for i in range(len(smn.predicts)):
        cat = torch.cat([skips[i], smn.upconvs[i](feat), smn.upflows[i](pred)], 1)
        feat = F.leaky_relu(smn.iconvs[i][0](cat), 0.1)
        pred = smn.predicts[i](feat).clamp(min=0)
        out.append(pred)
    return out


@pytest.mark.parametrize("name", shipped_names())
def test_shipped_checkpoints_keep_the_layers_they_were_trained_with(name):
    saved = json.loads((resolve_checkpoint(name) / "config.json").read_text())["config"]
    model, info = load_checkpoint(name)
    # configs written before the fields existed read as today's behaviour
    for f in NEW_SMN_FIELDS:
        assert saved["smn"].get(f, getattr(SMNConfig(), f)) == getattr(model.cfg.smn, f)
    assert (model.cfg.smn.corr_activation, model.cfg.smn.iconv_activation, model.cfg.smn.upsample_raw) == \
        (True, True, False)
    assert not model.cfg.vsn.deconv_bias
    assert all(m.bias is None for m in [*model.vsn.branch_up, model.vsn.head_up])
    # the hand-written forward below is DispNetC's conv1 / conv2 tower (mobile2's MobileNetV2
    # features and matching hint are tested in tests/test_real3.py)
    if "smn" in info["parts"] and model.cfg.smn.features == "dispnet":
        g = torch.Generator().manual_seed(0)
        w, h = model.cfg.smn_size_wh
        left, right = torch.rand(1, 3, h, w, generator=g), torch.rand(1, 3, h, w, generator=g)
        with torch.no_grad():
            got, want = model.smn(left, right), legacy_smn_forward(model.smn, left, right)
        assert all(torch.equal(a, b) for a, b in zip(got, want, strict=True))


def test_paper_preset_takes_the_authors_layers():
    paper = get_preset("paper")
    assert (paper.smn.corr_activation, paper.smn.iconv_activation, paper.smn.upsample_raw) == (False, False, True)
    assert paper.vsn.deconv_bias
    # every other field is the paper's architecture as before
    assert replace(paper.smn, corr_activation=True, iconv_activation=True, upsample_raw=False) == SMNConfig()
    assert replace(paper.vsn, deconv_bias=False) == VSNConfig()
    # and a config dict of the paper preset round-trips with the new fields
    assert SVSConfig.from_dict(paper.to_dict()) == paper


def small_smn(**flags) -> DispFullNet:
    cfg = replace(get_preset("tiny").smn, **flags)
    torch.manual_seed(0)
    return DispFullNet(cfg).eval()


def test_smn_flags_change_the_layers_and_the_function():
    authors = small_smn(corr_activation=False, iconv_activation=False, upsample_raw=True)
    assert isinstance(authors.corr_act, nn.Identity)
    assert all(isinstance(ic[1], nn.Identity) for ic in authors.iconvs)
    legacy = small_smn()
    assert isinstance(legacy.corr_act, nn.LeakyReLU) and all(isinstance(ic[1], nn.LeakyReLU) for ic in legacy.iconvs)
    # same parameters, same keys: only the function differs
    assert authors.state_dict().keys() == legacy.state_dict().keys()
    authors.load_state_dict(legacy.state_dict())
    g = torch.Generator().manual_seed(1)
    left, right = torch.rand(1, 3, 128, 256, generator=g), torch.rand(1, 3, 128, 256, generator=g)
    with torch.no_grad():
        a, b = authors(left, right)[-1], legacy(left, right)[-1]
    assert (a - b).abs().max() > 1e-6


def test_upsample_raw_feeds_the_unclamped_prediction_to_the_next_level():
    seen: dict[str, torch.Tensor] = {}
    for raw in (True, False):
        smn = small_smn(upsample_raw=raw)
        with torch.no_grad():
            smn.predict6.bias.fill_(-50.0)  # the coarsest prediction is negative everywhere
        smn.upflows[0].register_forward_hook(lambda m, inp, out, raw=raw: seen.__setitem__(raw, inp[0]))
        g = torch.Generator().manual_seed(2)
        with torch.no_grad():
            pyr = smn(torch.rand(1, 3, 128, 128, generator=g), torch.rand(1, 3, 128, 128, generator=g))
        assert (pyr[0] >= 0).all()  # the output is clamped either way
    assert (seen[True] < 0).all() and (seen[False] == 0).all()


def test_vsn_deconv_bias_is_learnable_and_starts_at_zero():
    cfg = replace(get_preset("tiny").vsn, deconv_bias=True)
    torch.manual_seed(0)
    with_bias = ViewSynthesisNet(cfg).eval()
    torch.manual_seed(0)
    without = ViewSynthesisNet(replace(cfg, deconv_bias=False)).eval()
    extra = set(with_bias.state_dict()) - set(without.state_dict())
    assert extra == {f"branch_up.{i}.bias" for i in range(5)} | {"head_up.bias"}
    assert all(float(with_bias.state_dict()[k].abs().max()) == 0 for k in extra)
    missing, unexpected = with_bias.load_state_dict(without.state_dict(), strict=False)
    assert set(missing) == extra and not unexpected
    x = torch.rand(1, 3, cfg.height, cfg.width, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        assert torch.equal(with_bias(x)["prob"], without(x)["prob"])  # zero bias: same function at init
        with_bias.head_up.bias.fill_(0.5)
        assert not torch.equal(with_bias(x)["prob"], without(x)["prob"])
    with_bias.train()
    with_bias(x)["right"].mean().backward()
    assert with_bias.head_up.bias.grad is not None and with_bias.head_up.bias.grad.abs().sum() > 0
