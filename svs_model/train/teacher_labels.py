"""Moved to ``svs_model.data.teacher_labels`` (evaluation reads labelled pairs too, and the data
layer sits below both): this old path forwards every name there and warns, for one release."""

import importlib
import warnings

warnings.warn("svs_model.train.teacher_labels moved to svs_model.data.teacher_labels", DeprecationWarning, stacklevel=2)


def __getattr__(name: str):
    return getattr(importlib.import_module("svs_model.data.teacher_labels"), name)
