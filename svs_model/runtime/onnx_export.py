"""The whole SVSNet (VSN, selection, learned upsampling, SMN with the 1D correlation) as one
ONNX graph, with the model's identity in the file's metadata.

Graph inputs, float32 RGB in [0, 1], NCHW, batch axis dynamic, spatial size fixed per file:
    left_vsn (B, 3, h, w); left_smn (B, 3, s h, s w) [svs, stereo_gt_right];
    right_smn (B, 3, s h, s w) [stereo_gt_right: the real right view].
Graph outputs:
    prob_volume (B, D, h, w) softmax over disparities 0..D-1; right_view (B, 3, h, w)
    synthetic right view in [0, 1] (not clamped); prob_disparity (B, 1, h, w) VSN pixels;
    [svs, stereo_gt_right] disparity (B, 1, s h, s w) in SMN-input pixels and
    pyramid_0 .. pyramid_{L-1}, the SMN's predictions coarse to fine.

The two custom ops and the VSN's channel softmax switch to their standard-operator forms
while ``torch.onnx.export`` traces (``torch.onnx.is_in_onnx_export()``), so the graph is
made of stock ONNX operators only. Exporter: the TorchScript tracer (``dynamo=False``): it
evaluates the networks' data-dependent input checks once on the example input, which
``torch.export`` cannot trace, and it needs no onnxscript.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import importlib
import json
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from svs_model.errors import SVSError
from svs_model.networks.svsnet import SVSNet
from svs_model.runtime import EXPORT_MODES, INSTALL_HINT
from svs_model.runtime.onnx_session import OnnxSession, installed_runtimes

OPSET = 17
# Bumped whenever the exported graph changes; part of every cache key.
EXPORT_VERSION = 2
META_PREFIX = "svs."
# Keys of metadata_props that must agree between a file and the pipeline that loads it.
IDENTITY_KEYS = ("preset", "vsn_size", "smn_size", "num_disparities", "weights_sha256")


def require_module(name: str, why: str):
    """Import ``name`` or raise one SVSError line saying what to install."""
    try:
        return importlib.import_module(name)
    except ImportError:
        raise SVSError(f"{why} needs the {name} package, which is not installed: "
                       f"{INSTALL_HINT.get(name, f'pip install {name}')}") from None


def check_export_size(model: SVSNet, size_wh: tuple[int, int] | None) -> tuple[int, int]:
    """The VSN input size (w, h) to export at (default: the config's), refused when the
    networks cannot take it: the VSN needs multiples of 32 (the fc top exactly its own
    size), the SMN at ``smn_scale`` times that multiples of 64."""
    from svs_model.networks.dispnet import SIZE_MULTIPLE

    cfg = model.cfg
    if size_wh is None:
        return cfg.vsn_size_wh
    w, h = (int(v) for v in size_wh)
    s = cfg.smn_scale
    if w % 32 or h % 32 or w < 32 or h < 32:
        raise SVSError(f"--size {w}x{h}: the VSN input must be a multiple of 32 in both directions "
                       f"(this preset's is {cfg.vsn.width}x{cfg.vsn.height})")
    if cfg.vsn.top == "fc" and (w, h) != cfg.vsn_size_wh:
        raise SVSError(f"--size {w}x{h}: this VSN's fc top is tied to {cfg.vsn.width}x{cfg.vsn.height}")
    if (s * w) % SIZE_MULTIPLE or (s * h) % SIZE_MULTIPLE:
        raise SVSError(f"--size {w}x{h}: the SMN runs at {s}x that ({s * w}x{s * h}), which must be "
                       f"a multiple of {SIZE_MULTIPLE}")
    # the trace runs the networks once at this size: 100000x100000 asked for 120 GB at once.
    # The SMN input is what an image is resized to, so it gets the image pixel limit.
    from svs_model.io_utils import MAX_PIXELS_ENV, max_image_pixels

    limit = max_image_pixels()
    if s * w * s * h > limit:
        raise SVSError(f"--size {w}x{h}: the SMN would run at {s * w}x{s * h} "
                       f"({s * w * s * h / 1e6:.0f} MP), above the {limit / 1e6:g} MP image limit "
                       f"(raise it with ${MAX_PIXELS_ENV})")
    return w, h


def weights_digest(model: nn.Module) -> str:
    """sha256 over the model's state dict (names, shapes and float32 values): the identity
    of the weights, whatever checkpoint(s) they came from."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu()
        if t.is_floating_point():
            t = t.float()
        t = t.contiguous()
        digest.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
        digest.update(memoryview(t.numpy()).cast("B"))  # no copy of the (paper: 1.3 GB) weights
    return digest.hexdigest()


def io_names(model: SVSNet, mode: str) -> tuple[list[str], list[str]]:
    """(input names, output names) of the graph for ``mode``."""
    if mode not in EXPORT_MODES:
        raise SVSError(f"--mode must be one of {', '.join(EXPORT_MODES)}, got {mode!r}")
    inputs = ["left_vsn"]
    outputs = ["prob_volume", "right_view", "prob_disparity"]
    if mode != "prob_disp":
        inputs.append("left_smn")
        if mode == "stereo_gt_right":
            inputs.append("right_smn")
        outputs += ["disparity"] + [f"pyramid_{i}" for i in range(model.smn.num_levels)]
    return inputs, outputs


class ExportGraph(nn.Module):
    """SVSNet with a flat signature for one mode: forward(*inputs) -> tuple in the order of
    ``io_names`` (the same computation as ``SVSPipeline``'s torch path)."""

    def __init__(self, model: SVSNet, mode: str) -> None:
        super().__init__()
        self.model = model
        self.mode = mode

    def forward(self, left_vsn: torch.Tensor, left_smn: torch.Tensor | None = None,
                right_smn: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        vsn = self.model.synthesize(left_vsn)
        out = (vsn["prob"], vsn["right"], vsn["prob_disparity"])
        if self.mode == "prob_disp":
            return out
        target = self.model.upsample(vsn["right"]) if self.mode == "svs" else right_smn
        smn = self.model.match(left_smn, target)
        return (*out, smn["disparity"], *smn["pyramid"])


def example_inputs(model: SVSNet, mode: str, size_wh: tuple[int, int], batch: int = 1,
                   seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Deterministic float32 inputs of the graph's shapes: blurred noise in [0, 1]."""
    gen = torch.Generator().manual_seed(seed)
    (w, h), s = size_wh, model.cfg.smn_scale

    def image(hh: int, ww: int) -> torch.Tensor:
        noise = torch.rand(batch, 3, hh // 4, ww // 4, generator=gen)
        return nn.functional.interpolate(noise, size=(hh, ww), mode="bilinear", align_corners=False)

    names = io_names(model, mode)[0]
    sizes = {"left_vsn": (h, w), "left_smn": (s * h, s * w), "right_smn": (s * h, s * w)}
    return tuple(image(*sizes[n]) for n in names)


def identity_metadata(model: SVSNet, mode: str, size_wh: tuple[int, int],
                      digest: str | None = None) -> dict[str, str]:
    """What a file exported from ``model`` for ``mode`` at VSN size ``size_wh`` records
    (values are strings, keys without the ``svs.`` prefix)."""
    w, h = size_wh
    s = model.cfg.smn_scale
    return {
        "format": str(EXPORT_VERSION),
        "preset": model.cfg.preset,
        "mode": mode,
        "vsn_size": f"{w}x{h}",
        "smn_size": f"{s * w}x{s * h}",
        "num_disparities": str(model.cfg.vsn.num_disparities),
        "pyramid_levels": str(model.smn.num_levels),
        "weights_sha256": digest or weights_digest(model),
    }


@dataclass
class ExportReport:
    """What ``export_onnx`` wrote and how it was checked."""

    path: Path
    metadata: dict[str, str]
    checked_with: str | None = None  # the runtime the outputs were compared with, if any
    max_abs_diff: dict[str, float] = field(default_factory=dict)


def float32_copy(model: SVSNet) -> SVSNet:
    """``model`` itself when it is float32 on the CPU in eval mode, else a converted copy
    (the graph is exported in float32 whatever precision the pipeline ran in)."""
    params = list(model.parameters())
    if model.training or any(p.dtype != torch.float32 or p.device.type != "cpu" for p in params):
        model = copy.deepcopy(model).float().cpu().eval()
    return model


def export_onnx(model: SVSNet, out: str | Path, mode: str = "svs", size_wh: tuple[int, int] | None = None,
                checkpoint: str = "", verify: bool = True, digest: str | None = None) -> ExportReport:
    """Export ``model`` for ``mode`` at VSN input size ``size_wh`` (default the config's) to
    ``out`` (written atomically), run ``onnx.checker`` on it and, with ``verify``, compare
    every output with PyTorch's on a deterministic input through ONNX Runtime (else
    OpenVINO, else unchecked). ``checkpoint``: a label stored in the metadata.
    Raises SVSError for a size the networks cannot take or outputs that disagree."""
    from svs_model.io_utils import atomic_path

    onnx = require_module("onnx", "ONNX export")
    size_wh = check_export_size(model, size_wh)
    input_names, output_names = io_names(model, mode)
    model = float32_copy(model)
    graph = ExportGraph(model, mode).eval()
    inputs = example_inputs(model, mode, size_wh)
    meta = identity_metadata(model, mode, size_wh, digest)
    meta.update({"checkpoint": checkpoint, "config": json.dumps(model.cfg.to_dict(), sort_keys=True),
                 "inputs": ",".join(input_names), "outputs": ",".join(output_names),
                 "torch_version": torch.__version__})
    dynamic = {name: {0: "batch"} for name in (*input_names, *output_names)}
    out = Path(out)
    with atomic_path(out) as tmp:
        with warnings.catch_warnings(), torch.no_grad(), _out_of_memory_is_an_svserror(size_wh):
            # the tracer's notes on the shape checks it evaluates once, and the legacy
            # exporter's deprecation notice
            warnings.simplefilter("ignore")
            torch.onnx.export(graph, inputs, str(tmp), dynamo=False, opset_version=OPSET,
                              input_names=input_names, output_names=output_names,
                              dynamic_axes=dynamic, do_constant_folding=True)
        proto = onnx.load(str(tmp))
        del proto.metadata_props[:]
        for key, value in meta.items():
            proto.metadata_props.add(key=META_PREFIX + key, value=value)
        proto.doc_string = (f"SVSNet ({meta['preset']}, mode {mode}, VSN {meta['vsn_size']}, "
                            f"SMN {meta['smn_size']}); inputs RGB in [0, 1], NCHW")
        try:
            onnx.checker.check_model(proto, full_check=True)
        except onnx.checker.ValidationError as e:
            raise SVSError(f"{out}: the exported graph fails onnx.checker ({str(e).splitlines()[0]})") from None
        onnx.save(proto, str(tmp))
        report = ExportReport(out, meta)
        if verify:
            verify_against_torch(graph, tmp, inputs, output_names, report)
    return report


@contextlib.contextmanager
def _out_of_memory_is_an_svserror(size_wh: tuple[int, int]) -> Iterator[None]:
    """torch's allocator failing during the trace (a size under the pixel limit can still
    be too much for this machine) becomes one line naming the size."""
    try:
        yield
    except (MemoryError, RuntimeError) as e:
        if isinstance(e, RuntimeError) and "can't allocate memory" not in str(e):
            raise
        raise SVSError(f"--size {size_wh[0]}x{size_wh[1]}: not enough memory to run the networks at "
                       "this size for the export; pick a smaller --size") from None


def verify_against_torch(graph: ExportGraph, path: Path, inputs: tuple[torch.Tensor, ...],
                         output_names: list[str], report: ExportReport) -> None:
    """Run the file in the first installed runtime and compare with PyTorch: every output
    within 1e-3 of its largest magnitude (at least 1), else SVSError. Fills ``report``."""
    runtimes = installed_runtimes()
    if not runtimes:
        return
    with torch.no_grad():
        expected = graph(*inputs)
    session = OnnxSession(path, runtimes[0])
    got = session.run(dict(zip(session.input_names, (t.numpy() for t in inputs), strict=True)))
    report.checked_with = runtimes[0]
    for name, ref in zip(output_names, expected, strict=True):
        ref = ref.float().numpy()
        diff = float(np.abs(got[name] - ref).max())
        report.max_abs_diff[name] = diff
        tol = 1e-3 * max(1.0, float(np.abs(ref).max()))
        if not diff <= tol:
            raise SVSError(f"{report.path}: output {name} differs from PyTorch's by {diff:.3g} "
                           f"in {runtimes[0]} (tolerance {tol:.3g})")
