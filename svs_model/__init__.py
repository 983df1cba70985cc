"""svs: Single View Stereo Matching (Luo et al., CVPR 2018) in PyTorch.

``import svs_model`` stays light: the torch-backed pipeline loads on first use of
``load_pipeline``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from svs_model.config import get_preset
from svs_model.prediction import Prediction

if TYPE_CHECKING:
    from svs_model.pipeline import SVSPipeline, load_pipeline

__all__ = ["Prediction", "SVSPipeline", "get_preset", "load_pipeline"]

_LAZY = {"load_pipeline": "svs_model.pipeline", "SVSPipeline": "svs_model.pipeline"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'svs_model' has no attribute {name!r}")
