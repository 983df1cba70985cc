"""Training: losses, datasets, the generic loop, recipes and the three stages (``svs train``).

The names below load on first use: ``svs train`` checks its options (through
``svs_model.train.recipes``, which needs no torch) before torch is imported."""

from __future__ import annotations

import importlib

_LAZY = {
    "TEST_SEED_OFFSET": "svs_model.train.datasets", "VAL_SEED_OFFSET": "svs_model.train.datasets",
    "e2e_loss": "svs_model.train.losses", "level_weights": "svs_model.train.losses",
    "multiscale_disparity_loss": "svs_model.train.losses", "view_synthesis_loss": "svs_model.train.losses",
    "RECIPES": "svs_model.train.recipes", "OptimizerRecipe": "svs_model.train.recipes",
    "Recipe": "svs_model.train.recipes", "StageRecipe": "svs_model.train.recipes",
    "get_recipe": "svs_model.train.recipes",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
