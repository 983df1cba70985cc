"""Training: losses, datasets, the generic loop, recipes and the three stages (``svs train``)."""

from svs_model.train.datasets import TEST_SEED_OFFSET, VAL_SEED_OFFSET
from svs_model.train.losses import (
    e2e_loss,
    level_weights,
    multiscale_disparity_loss,
    view_synthesis_loss,
)
from svs_model.train.recipes import RECIPES, OptimizerRecipe, Recipe, StageRecipe, get_recipe

__all__ = ["RECIPES", "TEST_SEED_OFFSET", "VAL_SEED_OFFSET", "OptimizerRecipe", "Recipe", "StageRecipe",
           "e2e_loss", "get_recipe", "level_weights", "multiscale_disparity_loss", "view_synthesis_loss"]
