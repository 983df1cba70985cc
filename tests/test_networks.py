"""Networks: topology and shapes of both presets, gradients through the whole pipeline,
VGG16 weight loading, bilinear initialisation of the deconvolutions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from svs_model.config import SMNConfig, VSNConfig, get_preset
from svs_model.errors import SVSError
from svs_model.networks import DispFullNet, DispNetC, SVSNet, ViewSynthesisNet
from svs_model.networks.layers import (
    LearnedUpsample,
    bilinear_deconv,
    cast_network,
    clamp_non_negative,
)
from svs_model.networks.vgg import CONV_INDICES, VGG16Features, load_vgg16_weights
from svs_model.networks.vsn import rgb01_to_vgg, vgg_to_rgb01

TINY = get_preset("tiny")
PAPER = get_preset("paper")


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def tiny_model() -> SVSNet:
    torch.manual_seed(0)
    return SVSNet(TINY)


# ----------------------------------------------------------------------------- topology

def test_paper_vsn_parameter_count_matches_the_architecture():
    cfg = PAPER.vsn
    with torch.device("meta"):  # counts shapes without allocating (or initialising) 330M floats
        vsn = ViewSynthesisNet(cfg)
    vgg = 14_714_688  # torchvision vgg16().features
    gh, gw = cfg.height // 32, cfg.width // 32
    fc = (512 * gh * gw * 4096 + 4096) + (4096 * 4096 + 4096) + (4096 * 128 * gh * gw + 128 * gh * gw)
    assert n_params(vsn.backbone) == vgg
    assert n_params(vsn.top) == fc
    assert n_params(vsn) > 300e6  # the fc branch dominates (paper Sec. 3.2)


def test_paper_topology_shapes_on_a_reduced_input():
    # The fc top is tied to 640x192; the conv top checks the rest of the paper VSN cheaply.
    vsn = ViewSynthesisNet(replace(PAPER.vsn, top="conv")).eval()
    with torch.no_grad():
        out = vsn(torch.rand(1, 3, 64, 128))
    assert out["prob"].shape == (1, 65, 64, 128)
    smn = DispFullNet(PAPER.smn).eval()
    assert smn.conv3[0].in_channels == 81 + 64  # corr + conv_redir (paper Sec. 3.3)
    assert smn.iconvs[-1][0].out_channels == 32  # DispFullNet's level 0
    with torch.no_grad():
        pyr = smn(torch.rand(1, 3, 128, 256), torch.rand(1, 3, 128, 256))
    assert [tuple(p.shape[-2:]) for p in pyr] == [(128 >> k, 256 >> k) for k in range(6, -1, -1)]


@pytest.mark.slow
def test_paper_vsn_full_size_forward():
    vsn = ViewSynthesisNet(PAPER.vsn).eval()
    with torch.no_grad():
        out = vsn(torch.rand(1, 3, 192, 640))
    assert out["prob"].shape == (1, 65, 192, 640)
    torch.testing.assert_close(out["prob"].sum(1), torch.ones(1, 192, 640))


def test_fc_top_refuses_other_sizes_and_conv_top_takes_any_multiple_of_32():
    vsn_fc = ViewSynthesisNet(VSNConfig(width=64, height=32, num_disparities=5, vgg_channels=(4, 4, 4, 4, 4),
                                        branch_channels=4, fc_channels=8))
    with pytest.raises(SVSError, match="fc top sized for 64x32"):
        vsn_fc(torch.rand(1, 3, 64, 64))
    vsn = ViewSynthesisNet(TINY.vsn).eval()
    with torch.no_grad():
        assert vsn(torch.rand(2, 3, 64, 256))["prob"].shape == (2, 33, 64, 256)
    with pytest.raises(SVSError, match="multiple of 32"):
        vsn(torch.rand(1, 3, 64, 100))


def test_batchnorm_variant_of_the_branches():
    cfg = replace(TINY.vsn, batchnorm=True)
    vsn = ViewSynthesisNet(cfg)
    bns = [m for m in vsn.branches.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(bns) == 8 and all(bn.eps == 1e-3 for bn in bns)
    out = vsn(torch.rand(2, 3, 64, 128))
    assert out["prob"].shape == (2, 33, 64, 128)


def test_fold_batchnorm_keeps_the_function_and_dropping_bn_would_not():
    from svs_model.networks.vsn import fold_batchnorm

    torch.manual_seed(3)
    vsn = ViewSynthesisNet(replace(TINY.vsn, batchnorm=True))
    with torch.no_grad():
        for m in vsn.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-2, 2)
                m.running_var.uniform_(0.3, 3)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-1, 1)
        vsn.head[1].weight.normal_(std=1e-3)  # an unsaturated softmax shows differences
    vsn.eval()
    folded = fold_batchnorm(vsn).eval()
    assert folded.cfg.batchnorm is False
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    x = torch.rand(2, 3, 64, 128)
    with torch.no_grad():
        want, got = vsn(x), folded(x)
        torch.testing.assert_close(got["prob"], want["prob"], atol=1e-6, rtol=1e-4)
        # the authors' "drop BN" without folding changes the function
        dropped = ViewSynthesisNet(replace(TINY.vsn, batchnorm=False)).eval()
        state = folded.state_dict()
        original = vsn.state_dict()
        for k in list(state):
            if k.startswith("branches.") and k.endswith(".0.weight"):
                state[k] = original[k]  # the conv as trained with BN after it
            elif k.startswith("branches.") and k.endswith(".0.bias"):
                state[k] = torch.zeros_like(state[k])
        dropped.load_state_dict(state)
        assert (dropped(x)["prob"] - want["prob"]).abs().max() > 1e-4


def test_tiny_pyramid_shapes_units_and_non_negative(tiny_model):
    torch.manual_seed(1)
    with torch.no_grad():
        pyr = tiny_model.smn(torch.rand(2, 3, 192, 640), torch.rand(2, 3, 192, 640))
    assert [tuple(p.shape) for p in pyr] == [(2, 1, 192 >> k, 640 >> k) for k in range(6, -1, -1)]
    assert all(bool((p >= 0).all()) for p in pyr)
    dispnetc = DispNetC(TINY.smn).eval()
    with torch.no_grad():
        pyr_c = dispnetc(torch.rand(1, 3, 128, 128), torch.rand(1, 3, 128, 128))
    assert len(pyr_c) == 6 and pyr_c[-1].shape[-2:] == (64, 64)


def test_smn_rejects_sizes_that_are_not_multiples_of_64(tiny_model):
    with pytest.raises(SVSError, match="multiple of 64"):
        tiny_model.smn(torch.rand(1, 3, 96, 320), torch.rand(1, 3, 96, 320))
    with pytest.raises(SVSError, match="at least 64x64"):
        tiny_model.smn(torch.rand(1, 3, 0, 64), torch.rand(1, 3, 0, 64))


@pytest.mark.parametrize("where", ["vsn", "smn", "match"])
def test_networks_refuse_non_float_nan_and_wrong_channels(tiny_model, where):
    def call(x):
        if where == "vsn":
            return tiny_model.vsn(x)
        if where == "smn":
            return tiny_model.smn(x, x.clone())
        return tiny_model.match(x[..., :100, :300], x[..., :100, :300].clone())  # padded path

    size = (96, 320) if where == "vsn" else (128, 320)
    good = torch.rand(1, 3, *size)
    with pytest.raises(SVSError, match="float tensor"):
        call((good * 255).to(torch.uint8))
    bad = good.clone()
    bad[0, 1, 5, 7] = float("nan")
    with pytest.raises(SVSError, match="NaN or inf"):
        call(bad)
    with pytest.raises(SVSError, match=r"\(B, 3"):
        call(torch.rand(1, 4, *size))
    with pytest.raises(SVSError, match="VSN input size must be a multiple of 32"):
        tiny_model.vsn(torch.rand(1, 3, 0, 32))


def test_match_pads_other_sizes_by_replication_and_crops_every_level(tiny_model):
    torch.manual_seed(5)
    h, w = 150, 500  # pads to 192 x 512
    left, right = torch.rand(1, 3, h, w), torch.rand(1, 3, h, w)
    with torch.no_grad():
        got = tiny_model.match(left, right)
        # independent: replicate the last row / column by indexing, run the SMN, crop
        rows = torch.arange(192).clamp(max=h - 1)
        cols = torch.arange(512).clamp(max=w - 1)
        ref = tiny_model.smn(left[:, :, rows][:, :, :, cols], right[:, :, rows][:, :, :, cols])
    assert got["disparity"].shape == (1, 1, h, w)
    for k, (lvl, full) in enumerate(zip(got["pyramid"], ref, strict=True)):
        scale = 2 ** (6 - k)
        assert lvl.shape[-2:] == (-(-h // scale), -(-w // scale))
        torch.testing.assert_close(lvl, full[..., : lvl.shape[-2], : lvl.shape[-1]])
    torch.testing.assert_close(got["disparity"], ref[-1][..., :h, :w])
    # multiples of 64 are not padded, and mismatched pairs are refused
    with torch.no_grad():
        torch.testing.assert_close(tiny_model.match(left[..., :128, :256], right[..., :128, :256])["disparity"],
                                   tiny_model.smn(left[..., :128, :256], right[..., :128, :256])[-1])
    with pytest.raises(SVSError, match="differ in size"):
        tiny_model.match(left, right[..., :-1])
    # gradients reach both inputs through the padding
    left.requires_grad_(True)
    tiny_model.match(left, right)["disparity"].sum().backward()
    assert left.grad is not None and left.grad.abs().sum() > 0


def test_svsnet_outputs_and_stereo_gt_right_switch(tiny_model):
    torch.manual_seed(2)
    left_vsn, left_smn, right_smn = torch.rand(1, 3, 96, 320), torch.rand(1, 3, 192, 640), torch.rand(1, 3, 192, 640)
    with torch.no_grad():
        out = tiny_model(left_vsn, left_smn)
        gt = tiny_model(left_vsn, left_smn, right_smn)
        direct = tiny_model.smn(left_smn, right_smn)[-1]
    assert out["prob"].shape == (1, 33, 96, 320)
    assert out["right"].shape == (1, 3, 96, 320) and out["right_up"].shape == (1, 3, 192, 640)
    assert out["prob_disparity"].shape == (1, 1, 96, 320)
    assert out["disparity"].shape == (1, 1, 192, 640)
    torch.testing.assert_close(gt["disparity"], direct)
    torch.testing.assert_close(gt["prob"], out["prob"])  # the VSN still ran
    with pytest.raises(SVSError, match="2x the VSN input"):
        tiny_model(left_vsn, torch.rand(1, 3, 96, 320))


def test_gradients_reach_vsn_through_selection_and_smn(tiny_model):
    torch.manual_seed(3)
    model = tiny_model.train()
    model.zero_grad()
    # a reduced size (the conv top takes any multiple of 32) keeps the backward pass quick
    out = model(torch.rand(1, 3, 64, 128), torch.rand(1, 3, 128, 256))
    vsn_loss = (out["right"] - torch.rand(1, 3, 64, 128)).abs().mean()
    vsn_loss.backward(retain_graph=True)
    first_conv = model.vsn.backbone.features[0].weight
    assert first_conv.grad is not None and first_conv.grad.abs().sum() > 0
    assert model.smn.conv1[0].weight.grad is None  # the VSN loss does not touch the SMN
    model.zero_grad()
    out["disparity"].sub(5.0).abs().mean().backward()  # the SMN loss reaches everything
    for param in (model.smn.conv1[0].weight, model.smn.predicts[-1].weight, model.upsample.deconv.weight,
                  model.vsn.head[1].weight, first_conv):
        assert param.grad is not None and param.grad.abs().sum() > 0
    model.eval()


def test_straight_through_clamp():
    x = torch.tensor([-2.0, 0.5], requires_grad=True)
    y = clamp_non_negative(x)
    y.sum().backward()
    assert y.tolist() == [0.0, 0.5] and x.grad.tolist() == [1.0, 1.0]


# ----------------------------------------------------------------------------- VSN details

def test_vgg_normalisation_round_trip_and_values():
    x = torch.rand(1, 3, 4, 4)
    v = rgb01_to_vgg(x)
    torch.testing.assert_close(v[:, 0], x[:, 2] * 255 - 103.939)  # B first
    torch.testing.assert_close(vgg_to_rgb01(v), x)


def test_selection_pads_with_the_mean_colour():
    """A VSN forced to put all mass on disparity k shifts the image left by k; columns past
    the edge read zero after mean subtraction, i.e. the VGG mean colour."""
    k = 3
    cfg = VSNConfig(width=64, height=32, num_disparities=5, vgg_channels=(4, 4, 4, 4, 4),
                    branch_channels=4, top="conv")
    vsn = ViewSynthesisNet(cfg).eval()
    last = vsn.head[1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(-50.0)
        last.bias[k] = 50.0
        x = torch.rand(1, 3, 32, 64)
        out = vsn(x)
    torch.testing.assert_close(out["prob_disparity"], torch.full((1, 1, 32, 64), float(k)))
    torch.testing.assert_close(out["right"][..., : 64 - k], x[..., k:])
    mean_rgb = torch.tensor([123.68, 116.779, 103.939]) / 255
    torch.testing.assert_close(out["right"][0, :, :, 64 - k:], mean_rgb.view(3, 1, 1).expand(3, 32, k))


# ----------------------------------------------------------------------------- VGG loading

def torchvision_vgg16_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random tensors with torchvision vgg16's feature names and shapes (+ classifier)."""
    g = torch.Generator().manual_seed(seed)
    chans = [3, 64, 64, 128, 128, 256, 256, 256, 512, 512, 512, 512, 512, 512]
    state = {}
    for i, idx in enumerate(CONV_INDICES):
        state[f"features.{idx}.weight"] = torch.randn(chans[i + 1], chans[i], 3, 3, generator=g) * 0.05
        state[f"features.{idx}.bias"] = torch.randn(chans[i + 1], generator=g)
    state["classifier.0.weight"] = torch.zeros(2, 2)  # ignored
    return state


@pytest.fixture(scope="module")
def vgg_files(tmp_path_factory):
    from safetensors.torch import save_file

    folder = tmp_path_factory.mktemp("vgg")
    state = torchvision_vgg16_state()
    save_file(state, str(folder / "vgg16.safetensors"))
    torch.save(state, folder / "vgg16.pth")
    return folder, state


@pytest.mark.parametrize("name", ["vgg16.safetensors", "vgg16.pth"])
def test_vgg_weights_land_in_the_right_layers(vgg_files, name):
    folder, state = vgg_files
    backbone = VGG16Features()
    loaded = load_vgg16_weights(backbone, folder / name, convention="caffe")
    assert len(loaded) == 26
    for idx in CONV_INDICES:
        torch.testing.assert_close(backbone.features[idx].weight, state[f"features.{idx}.weight"])
        torch.testing.assert_close(backbone.features[idx].bias, state[f"features.{idx}.bias"])


def test_torchvision_convention_folds_its_normalisation_into_conv1_1(vgg_files):
    folder, state = vgg_files
    backbone = VGG16Features()
    load_vgg16_weights(backbone, folder / "vgg16.safetensors", convention="torchvision")
    x = torch.rand(1, 3, 16, 16)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    expected = F.conv2d((x - mean) / std, state["features.0.weight"], state["features.0.bias"], padding=1)
    got = backbone.features[0](rgb01_to_vgg(x))
    # identical away from the zero-padded border (padding means a different colour there)
    torch.testing.assert_close(got[..., 1:-1, 1:-1], expected[..., 1:-1, 1:-1], atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(backbone.features[2].weight, state["features.2.weight"])


def test_vgg_missing_or_misshaped_tensor_is_named(tmp_path):
    from safetensors.torch import save_file

    state = torchvision_vgg16_state()
    del state["features.17.bias"]
    save_file(state, str(tmp_path / "missing.safetensors"))
    with pytest.raises(SVSError, match=r"features\.17\.bias.*missing"):
        load_vgg16_weights(VGG16Features(), tmp_path / "missing.safetensors")
    state = torchvision_vgg16_state()
    state["features.5.weight"] = torch.zeros(128, 64, 5, 5)
    save_file(state, str(tmp_path / "shape.safetensors"))
    with pytest.raises(SVSError, match=r"features\.5\.weight.*\(128, 64, 5, 5\)"):
        load_vgg16_weights(VGG16Features(), tmp_path / "shape.safetensors")
    with pytest.raises(SVSError, match="not found"):
        load_vgg16_weights(VGG16Features(), tmp_path / "absent.pth")


def test_vgg_loading_refuses_pickled_objects(tmp_path):
    path = tmp_path / "evil.pth"
    torch.save({"features.0.weight": np.arange(3)}, path)  # a numpy array needs unpickling
    with pytest.raises(SVSError, match="cannot read weights"):
        load_vgg16_weights(VGG16Features(), path)


# ----------------------------------------------------------------------------- bilinear init

@pytest.mark.parametrize(("kernel", "stride", "padding"), [(4, 2, 1), (8, 4, 2), (16, 8, 4), (32, 16, 8)])
def test_bilinear_deconv_reproduces_bilinear_upsampling(kernel, stride, padding):
    h, w = 6, 9
    ramp = torch.arange(w, dtype=torch.float32).view(1, 1, 1, w).expand(1, 2, h, w) * 0.5 + 1.0
    const = torch.full((1, 2, h, w), 3.0)
    deconv = bilinear_deconv(2, kernel, stride, padding)
    with torch.no_grad():
        for x in (ramp, const, torch.rand(1, 2, h, w)):
            got = deconv(x)
            ref = F.interpolate(x, scale_factor=stride, mode="bilinear", align_corners=False)
            assert got.shape == ref.shape
            inner = (slice(None), slice(None), slice(stride, -stride), slice(stride, -stride))
            torch.testing.assert_close(got[inner], ref[inner])


def test_kernel_one_deconv_is_the_identity():
    x = torch.rand(1, 4, 5, 7)
    with torch.no_grad():
        torch.testing.assert_close(bilinear_deconv(4, 1, 1, 0)(x), x)


def test_learned_upsample_equals_bilinear_on_the_whole_image():
    x = torch.rand(2, 3, 7, 11)
    up = LearnedUpsample(3, 2)
    with torch.no_grad():
        torch.testing.assert_close(up(x), F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False))
    assert up.deconv.weight.requires_grad


def test_cast_network_keeps_grouped_deconvs_in_fp32_and_outputs_follow_the_input():
    torch.manual_seed(0)
    model = cast_network(SVSNet(get_preset("tiny")).eval(), torch.bfloat16)
    assert model.smn.predict6.weight.dtype == torch.bfloat16
    assert model.upsample.deconv.weight.dtype == torch.float32
    x = torch.rand(1, 3, 8, 8)
    with torch.no_grad():
        ref = model.upsample(x)  # fp32 in, fp32 out
        low = model.upsample(x.bfloat16())  # bf16 in: computed in fp32, returned in bf16
    assert ref.dtype == torch.float32 and low.dtype == torch.bfloat16
    torch.testing.assert_close(low, model.upsample(x.bfloat16().float()).bfloat16())
    with torch.no_grad():
        out = model(torch.rand(1, 3, 96, 320), torch.rand(1, 3, 192, 640))
    # probabilities, the right view and every prediction come back in fp32
    assert out["prob"].dtype == out["right"].dtype == out["disparity"].dtype == torch.float32
    torch.testing.assert_close(out["prob"].sum(1), torch.ones(1, 96, 320), atol=1e-5, rtol=0)


def test_smn_config_errors():
    with pytest.raises(SVSError, match="6 encoder_channels"):
        DispFullNet(SMNConfig(encoder_channels=(8, 8)))
