"""Fast inference: the whole SVSNet as one ONNX graph (``onnx_export``) run by ONNX Runtime
or OpenVINO (``backends``) behind the same ``SVSPipeline``.

This module stays free of torch and of the runtimes, so the CLI can check ``--backend``
before anything heavy is imported.
"""

from __future__ import annotations

from svs_model.modes import MODES

# The one list of each (the CLI, load_pipeline, the ONNX sessions and svs eval all check
# against these, through check_backend_precision).
BACKENDS = ("torch", "onnxruntime", "openvino")
PRECISIONS = ("fp32", "bf16")
# The modes an exported graph serves (prob_disp: the VSN alone): every inference mode.
EXPORT_MODES = MODES
# What to install for each runtime (the extras of pyproject.toml).
INSTALL_HINT = {
    "onnx": "pip install 'svs[onnx]'",
    "onnxruntime": "pip install 'svs[onnx]'",
    "openvino": "pip install 'svs[openvino]'",
}

# (no square brackets: the help renderer reads them as markup)
BACKEND_HELP = ("torch | onnxruntime | openvino: the networks as one ONNX graph, exported into "
                "a cache on first use (the svs extras onnx / openvino install them).")


def check_backend_precision(backend: str, precision: str = "fp32", cli: bool = True) -> None:
    """SVSError unless ``backend`` and ``precision`` are known and go together (bfloat16
    runs in torch and OpenVINO only): the one check of the pair, for the CLI (before torch
    is imported), ``load_pipeline``, ``SVSPipeline`` and the ONNX sessions. ``cli``: the
    messages name the options (``--backend: ...``), else the arguments."""
    from svs_model.errors import SVSError

    for name, value, known in (("backend", backend, BACKENDS), ("precision", precision, PRECISIONS)):
        if value not in known:
            raise SVSError(f"--{name}: unknown value {value!r}; choose one of {', '.join(known)}" if cli
                           else f"{name} must be one of {', '.join(known)}, got {value!r}")
    if precision != "fp32" and backend not in ("torch", "openvino"):
        raise SVSError(f"--precision {precision} is not available with --backend {backend} "
                       "(float32 only); use --backend openvino or torch")


def check_backend_options(backend: str, precision: str = "fp32", device: str = "cpu",
                          onnx_path=None) -> None:
    """The CLI's --backend / --onnx checks, before torch is imported: SVSError naming the
    option. onnx_path: a file from ``svs export-onnx`` (only with an ONNX backend)."""
    from pathlib import Path

    from svs_model.errors import SVSError

    check_backend_precision(backend, precision)
    if backend == "torch":
        if onnx_path is not None:
            raise SVSError("--onnx needs --backend onnxruntime or openvino")
        return
    if str(device).split(":")[0] != "cpu":
        raise SVSError(f"--backend {backend} runs on the CPU; --device {device} is for --backend torch")
    if onnx_path is not None:
        path = Path(onnx_path)
        if not path.is_file():
            raise SVSError(f"{path}: --onnx file not found")
        if path.suffix.lower() != ".onnx":
            raise SVSError(f"{path}: --onnx must be an .onnx file")


__all__ = ["BACKENDS", "BACKEND_HELP", "EXPORT_MODES", "INSTALL_HINT", "PRECISIONS", "check_backend_options",
           "check_backend_precision"]
