"""Model configurations as frozen dataclasses with named presets (``paper``, ``tiny``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from svs_model.errors import SVSError

# The checkpoint every command that runs the model uses when none is given: the one
# adapted to real photos, chosen on held-out real pairs (README, "Real photos": the best of
# the shipped checkpoints on the held-out KITTI-rig pairs, and on the worse of the two sets).
# SVS-Synth scenes (svs demo, svs reproduce) keep the synth-trained one.
DEFAULT_CHECKPOINT = "mobile2-e2e"
SYNTH_CHECKPOINT = "tiny-e2e"
# A run that names only a preset takes that preset's shipped end-to-end checkpoint, the first
# of these whose preset it is (``pipeline.default_checkpoint``).
PRESET_DEFAULT_CHECKPOINTS = (DEFAULT_CHECKPOINT, "mobile-real-e2e", SYNTH_CHECKPOINT)


@dataclass(frozen=True)
class VSNConfig:
    """View synthesis network (Deep3D-style, SVS variant; paper Sec. 3.2).

    width, height: input size (multiples of 32). num_disparities: D (channels 0..D-1 px).
    vgg_channels: output channels of the five VGG16 blocks (paper: 64, 128, 256, 512, 512).
    branch_channels: channels of each tap branch and of the head (paper: 128).
    top: ``"fc"`` (the paper's fc branch on pool5, tied to the input size) or ``"conv"``
        (two 3x3 convs, any input size).
    fc_channels: hidden width of the fc branch (paper: 4096).
    batchnorm: BatchNorm (eps 1e-3) in the pool1..pool4 branches (the authors' first stage).
    padding: selection-layer padding past the right edge, ``"zeros"`` or ``"border"``.
    encoder: ``"vgg"`` (VGG16 topology at ``vgg_channels``, the paper's) or
        ``"mobilenet_v2"`` (MobileNetV2 1.0, ImageNet-initialisable; its five taps at the same
        strides replace pool1..pool5, ``vgg_channels`` is then unused).
    deconv_bias: the branch and head deconvolutions carry a learnable bias (the authors'
        prototxt; False in the checkpoints trained before it was modelled).
    """

    width: int = 640
    height: int = 192
    num_disparities: int = 65
    vgg_channels: tuple[int, int, int, int, int] = (64, 128, 256, 512, 512)
    branch_channels: int = 128
    top: str = "fc"
    fc_channels: int = 4096
    batchnorm: bool = False
    padding: str = "zeros"
    encoder: str = "vgg"
    deconv_bias: bool = False


@dataclass(frozen=True)
class SMNConfig:
    """Stereo matching network (DispNetC extended to DispFullNet; paper Sec. 3.3).

    encoder_channels: conv1, conv2, conv3, conv4, conv5, conv6 outputs
        (paper: 64, 128, 256, 512, 512, 1024).
    redir_channels: conv_redir output (paper: 64).
    decoder_channels: upconv outputs at levels 5..0 (paper: 512, 256, 128, 64, 32, 16).
    max_displacement: correlation range in conv2 pixels (paper: 40).
    symmetric: displacements -max..max (the authors') or 0..max.
    full_resolution: add level 0 (DispFullNet); False gives DispNetC (stops at 1/2).
    corr_activation: LeakyReLU(0.1) on the correlation output (the authors' prototxt has none).
    iconv_activation: LeakyReLU(0.1) after every ``iconv`` (the authors' prototxt has none).
    upsample_raw: the prediction upsampled to the next level is the raw one, as in the
        authors' prototxt; False upsamples the clamped (non-negative) one.
    The defaults of these three are what checkpoints saved before they existed were
    trained with; the ``paper`` preset takes the authors' choices.
    features: the tower before the correlation, ``"dispnet"`` (conv1 7x7 / conv2 5x5, the
        paper's) or ``"mobilenet_v2"`` (MobileNetV2's stem and first three blocks, 16
        channels at 1/2 and 24 at 1/4, ImageNet-initialisable, then a 3x3 conv to
        ``encoder_channels[1]``; ``encoder_channels[0]`` is then 16).
    match_hint: the correlation volume's own soft-argmin (its expected displacement, in
        input pixels) joins conv3's input and the 1/4 decoder level, and can be supervised
        on its own (``StageRecipe.matching_weight``): an explicit matching signal.
    """

    encoder_channels: tuple[int, ...] = (64, 128, 256, 512, 512, 1024)
    redir_channels: int = 64
    decoder_channels: tuple[int, ...] = (512, 256, 128, 64, 32, 16)
    max_displacement: int = 40
    symmetric: bool = True
    full_resolution: bool = True
    corr_activation: bool = True
    iconv_activation: bool = True
    upsample_raw: bool = False
    features: str = "dispnet"
    match_hint: bool = False


@dataclass(frozen=True)
class SVSConfig:
    """The whole pipeline: the SMN runs at ``smn_scale`` times the VSN size.

    canonical: train and infer in one canonical camera (``svs_model.canonical``): images are
    rescaled to the canonical focal and principal point instead of being resized whole, and
    the VSN renders the canonical baseline's right view.
    """

    preset: str
    vsn: VSNConfig = field(default_factory=VSNConfig)
    smn: SMNConfig = field(default_factory=SMNConfig)
    smn_scale: int = 2
    canonical: bool = False

    @property
    def vsn_size_wh(self) -> tuple[int, int]:
        return self.vsn.width, self.vsn.height

    @property
    def smn_size_wh(self) -> tuple[int, int]:
        return self.vsn.width * self.smn_scale, self.vsn.height * self.smn_scale

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> SVSConfig:
        """The config a checkpoint's ``config.json`` holds. Every field must be there, except
        those added after the first checkpoints were saved (``LEGACY_FIELDS``), which read as
        the value those checkpoints were trained with: never today's dataclass default, so
        changing a default cannot change a saved model."""
        def part(block, dc, name: str) -> dict:
            if not isinstance(block, dict):
                raise SVSError(f"model config is malformed ({name or 'config'} must be an object)")
            legacy = LEGACY_FIELDS[name]
            skip = ("preset", "vsn", "smn") if not name else ()
            values = {}
            for f in fields(dc):
                if f.name in skip:
                    continue
                if f.name in block:
                    v = block[f.name]
                    values[f.name] = tuple(v) if isinstance(v, list) else v
                elif f.name in legacy:
                    values[f.name] = legacy[f.name]
                else:
                    raise SVSError(f"model config is malformed (it lacks {name + '.' if name else ''}{f.name})")
            return values

        from svs_model.config_checks import check_config

        try:
            if not isinstance(d, dict):
                raise SVSError("model config is malformed (not an object)")
            top = part(d, cls, "")
            cfg = cls(preset=d["preset"], vsn=VSNConfig(**part(d["vsn"], VSNConfig, "vsn")),
                      smn=SMNConfig(**part(d["smn"], SMNConfig, "smn")),
                      smn_scale=top["smn_scale"], canonical=top["canonical"])
        except (KeyError, TypeError) as e:
            raise SVSError(f"model config is malformed ({e})") from None
        try:  # types and ranges, in one place for every command (svs_model.config_checks)
            check_config(cfg)
        except SVSError as e:
            raise SVSError(f"model config is malformed ({e})") from None
        return cfg


# The fields added after the first checkpoints were saved, and the value each meant for a
# config.json written before it existed (what those checkpoints were trained with). A field
# added later goes here with its "before" value, so old checkpoints keep loading unchanged.
LEGACY_FIELDS: dict[str, dict[str, object]] = {
    "": {"smn_scale": 2, "canonical": False},
    "vsn": {"encoder": "vgg", "deconv_bias": False},
    "smn": {"corr_activation": True, "iconv_activation": True, "upsample_raw": False,
            "features": "dispnet", "match_hint": False},
}


_TINY_VSN = VSNConfig(width=320, height=96, num_disparities=33, vgg_channels=(8, 16, 32, 48, 64),
                      branch_channels=12, top="conv", fc_channels=0)
# tiny's sizes with MobileNetV2 1.0 as the encoder and 32-channel branches (mobile, mobile2)
_MOBILE_VSN = VSNConfig(width=320, height=96, num_disparities=33, branch_channels=32, top="conv", fc_channels=0,
                        encoder="mobilenet_v2")
_TINY_SMN = SMNConfig(encoder_channels=(8, 16, 32, 48, 64, 96), redir_channels=8,
                      decoder_channels=(48, 32, 24, 16, 8, 4), max_displacement=20)

PRESETS: dict[str, SVSConfig] = {
    # paper Sec. 3.2-3.3 and 4.2: 640x192 VSN with the fc top, D = 65; 1280x384 DispFullNet.
    # The layers as the authors' prototxt has them (docs/method.md, "Deviations" for the rest).
    "paper": SVSConfig(preset="paper", vsn=VSNConfig(deconv_bias=True),
                       smn=SMNConfig(corr_activation=False, iconv_activation=False, upsample_raw=True)),
    # Trains on 2 CPU cores; 1.3x (bf16) to 1.7x (fp32) OpenCV SGBM's time per 640x192
    # frame on 2 cores (benchmarks/bench_models.py): 320x96 VSN, D = 33 (the paper's
    # 0.1 x width range), a conv top, 12-channel branches; the SMN at 640x192 with narrow
    # channels (on CPU the full-resolution levels are memory-bound) and a correlation range
    # that covers the VSN's range (16 px at 1/4 of 640) with margin.
    "tiny": SVSConfig(
        preset="tiny",
        vsn=_TINY_VSN,
        smn=_TINY_SMN,
    ),
    # Real photos: tiny's sizes and SMN, the VSN encoder MobileNetV2 initialised from
    # ImageNet (the paper starts VGG16 from ImageNet), 32-channel branches, and one
    # canonical camera for training and inference.
    "mobile": SVSConfig(
        preset="mobile",
        vsn=_MOBILE_VSN,
        smn=_TINY_SMN,
        canonical=True,
    ),
    # Real photos, take 3 (the default): mobile's VSN; a stereo network that matches: ImageNet MobileNetV2
    # features before the 1D correlation (0..24 at 1/4, 96 px of 640), the correlation's
    # soft-argmin as an explicit hint, wider levels (docs/method.md, "Deviations").
    "mobile2": SVSConfig(
        preset="mobile2",
        vsn=_MOBILE_VSN,
        smn=SMNConfig(encoder_channels=(16, 32, 48, 64, 96, 128), redir_channels=16,
                      decoder_channels=(96, 64, 48, 32, 16, 8), max_displacement=24, symmetric=False,
                      features="mobilenet_v2", match_hint=True),
        canonical=True,
    ),
}

# Presets that were kept for one probe and are gone; a checkpoint of one still loads (its
# config.json holds the whole config), only training one anew needs the preset.
RETIRED_PRESETS = {
    "small": "the width probe of the real-photo work (tiny with a 2x wider SMN); its config and "
             "result are in docs/results.md",
}


def check_preset_name(name: str, known) -> None:
    """SVSError unless ``name`` is one of ``known`` (saying why when it was retired)."""
    if name in RETIRED_PRESETS and name not in known:
        raise SVSError(f"preset {name!r} was retired: {RETIRED_PRESETS[name]}")
    if name not in known:
        raise SVSError(f"unknown preset {name!r}; choose one of {', '.join(known)}")


def get_preset(name: str) -> SVSConfig:
    check_preset_name(name, PRESETS)
    return PRESETS[name]
