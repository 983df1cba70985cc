"""Fast inference: the whole SVSNet as one ONNX graph (``onnx_export``) run by ONNX Runtime
or OpenVINO (``backends``) behind the same ``SVSPipeline``.

This module stays free of torch and of the runtimes, so the CLI can check ``--backend``
before anything heavy is imported.
"""

from __future__ import annotations

BACKENDS = ("torch", "onnxruntime", "openvino")
# The modes an exported graph serves (prob_disp: the VSN alone).
EXPORT_MODES = ("svs", "stereo_gt_right", "prob_disp")
# What to install for each runtime (the extras of pyproject.toml).
INSTALL_HINT = {
    "onnx": "pip install 'svs[onnx]'",
    "onnxruntime": "pip install 'svs[onnx]'",
    "openvino": "pip install 'svs[openvino]'",
}

__all__ = ["BACKENDS", "EXPORT_MODES", "INSTALL_HINT"]
