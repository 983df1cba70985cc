"""Types and ranges of a model config, checked once where every config is built from JSON
(``SVSConfig.from_dict``: checkpoints for predict, eval, view, log, export and the
explorer's extra checkpoints). A config past these bounds would build a network of
gigabytes, or fail deep inside PyTorch with a message that names no field."""

from __future__ import annotations

from svs_model.errors import SVSError

MAX_VSN_SIDE = 4096  # px; the paper's VSN is 640x192, the shipped ones 320x96
MAX_VSN_PIXELS = 4096 * 1024
MAX_DISPARITIES = 512  # the paper's D is 65 (0.1 x width)
MAX_CHANNELS = 4096  # the paper's widest conv is 1024 channels, its fc 4096
MAX_FC_WEIGHTS = 400_000_000  # the paper's fc layer: 20 x 6 x 512 x 4096 = 2.5e8 weights
MAX_DISPLACEMENT = 256  # the paper's correlation range is 40 conv2 pixels
MAX_SMN_SCALE = 8
SIZE_MULTIPLE = 32  # five stride-2 stages in both networks


def _int(value, name: str, lo: int, hi: int, multiple: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi or value % multiple:
        shown = repr(value) if not isinstance(value, int) or abs(value) < 10**12 else f"a {len(str(value))}-digit number"
        extra = f" and a multiple of {multiple}" if multiple > 1 else ""
        raise SVSError(f"{name} must be a whole number in {lo}..{hi}{extra}, got {shown}")
    return value


def _ints(value, name: str, length: int, lo: int, hi: int) -> tuple[int, ...]:
    if not isinstance(value, tuple) or len(value) != length:
        raise SVSError(f"{name} must be a list of {length} whole numbers, got {value!r:.80}")
    return tuple(_int(v, f"{name}[{i}]", lo, hi) for i, v in enumerate(value))


def _bool(value, name: str) -> None:
    if not isinstance(value, bool):
        raise SVSError(f"{name} must be true or false, got {value!r:.80}")


def _choice(value, name: str, choices: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise SVSError(f"{name} must be one of {', '.join(choices)}, got {value!r:.80}")


def check_vsn_config(vsn) -> None:
    """SVSError naming the first field of a ``VSNConfig`` of the wrong type or out of range."""
    w = _int(vsn.width, "vsn.width", SIZE_MULTIPLE, MAX_VSN_SIDE, SIZE_MULTIPLE)
    h = _int(vsn.height, "vsn.height", SIZE_MULTIPLE, MAX_VSN_SIDE, SIZE_MULTIPLE)
    if w * h > MAX_VSN_PIXELS:
        raise SVSError(f"vsn.width x vsn.height must be at most {MAX_VSN_PIXELS} pixels, got {w}x{h}")
    _int(vsn.num_disparities, "vsn.num_disparities", 1, min(MAX_DISPARITIES, w))
    c5 = _ints(vsn.vgg_channels, "vsn.vgg_channels", 5, 1, MAX_CHANNELS)[-1]
    _int(vsn.branch_channels, "vsn.branch_channels", 1, MAX_CHANNELS)
    _choice(vsn.top, "vsn.top", ("fc", "conv"))
    fc = _int(vsn.fc_channels, "vsn.fc_channels", 1 if vsn.top == "fc" else 0, 4 * MAX_CHANNELS)
    if vsn.top == "fc" and (w // 32) * (h // 32) * c5 * fc > MAX_FC_WEIGHTS:
        raise SVSError(f"vsn: the fc top would hold {(w // 32) * (h // 32) * c5 * fc:.3g} weights (at most "
                       f"{MAX_FC_WEIGHTS:.3g})")
    _bool(vsn.batchnorm, "vsn.batchnorm")
    _choice(vsn.padding, "vsn.padding", ("zeros", "border"))
    _choice(vsn.encoder, "vsn.encoder", ("vgg", "mobilenet_v2"))
    _bool(vsn.deconv_bias, "vsn.deconv_bias")


def check_smn_config(smn) -> None:
    """SVSError naming the first field of an ``SMNConfig`` of the wrong type or out of range."""
    _ints(smn.encoder_channels, "smn.encoder_channels", 6, 1, MAX_CHANNELS)
    _int(smn.redir_channels, "smn.redir_channels", 1, MAX_CHANNELS)
    _ints(smn.decoder_channels, "smn.decoder_channels", 6, 1, MAX_CHANNELS)
    _int(smn.max_displacement, "smn.max_displacement", 1, MAX_DISPLACEMENT)
    for f in ("symmetric", "full_resolution", "corr_activation", "iconv_activation", "upsample_raw", "match_hint"):
        _bool(getattr(smn, f), f"smn.{f}")
    _choice(smn.features, "smn.features", ("dispnet", "mobilenet_v2"))


def check_config(cfg) -> None:
    """Every field of an ``SVSConfig``: types, ranges, and the bounds above."""
    if not isinstance(cfg.preset, str) or not cfg.preset:
        raise SVSError(f"preset must be a name, got {cfg.preset!r:.80}")
    check_vsn_config(cfg.vsn)
    check_smn_config(cfg.smn)
    _int(cfg.smn_scale, "smn_scale", 2, MAX_SMN_SCALE, 2)  # the learned upsampling needs an even scale
    _bool(cfg.canonical, "canonical")
