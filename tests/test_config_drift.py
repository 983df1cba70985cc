"""Configs that cannot drift: a shipped checkpoint is its config.json and its weights, so
changing a default in ``svs_model/config.py`` (a dataclass default or a preset) can never
change what a shipped model computes. Generic over ``svs_model/weights/*``: a new shipped
checkpoint is covered without editing this file."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from svs_model import config as config_mod
from svs_model.checkpoint import read_checkpoint_info, resolve_checkpoint, shipped_names
from svs_model.config import LEGACY_FIELDS, SMNConfig, SVSConfig, VSNConfig
from svs_model.errors import SVSError
from svs_model.modes import MODE_PARTS

SHIPPED = shipped_names()
CONFIG_CLASSES = {"": SVSConfig, "vsn": VSNConfig, "smn": SMNConfig}
FACTORY = dataclasses._HAS_DEFAULT_FACTORY  # how a generated __init__ marks a default_factory


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.name not in ("vsn", "smn", "preset")]


def _other_value(value):
    """A value of the same type that differs from ``value``."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 3
    if isinstance(value, float):
        return value * 2 + 1
    if isinstance(value, str):
        return value + "-perturbed"
    if isinstance(value, tuple):
        return tuple(v + 8 for v in value)
    raise AssertionError(f"no perturbation for {value!r}")


def _perturb_defaults(monkeypatch) -> None:
    """Every dataclass default of the three configs changed, and every preset with it."""
    for cls in CONFIG_CLASSES.values():
        defaults = cls.__init__.__defaults__
        monkeypatch.setattr(cls.__init__, "__defaults__",
                            tuple(d if d is FACTORY else _other_value(d) for d in defaults))
    assert VSNConfig().top != "fc" and SMNConfig().symmetric is False  # the perturbation took
    perturbed = {name: dataclasses.replace(cfg, smn_scale=cfg.smn_scale + 1, canonical=not cfg.canonical,
                                           vsn=dataclasses.replace(cfg.vsn, width=cfg.vsn.width + 32))
                 for name, cfg in config_mod.PRESETS.items()}
    monkeypatch.setattr(config_mod, "PRESETS", perturbed)


def _outputs(name: str, smn_from: str | None = None) -> dict[str, np.ndarray]:
    """Disparity (and the VSN's expected disparity) of ``name`` (with ``smn_from``: ``name``'s
    VSN and ``smn_from``'s SMN) in every mode its parts run, on a fixed photo and camera."""
    from svs_model.camera import kitti_default_camera
    from svs_model.pipeline import load_pipeline

    rng = np.random.default_rng(0)
    h, w = 125, 414
    base = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1, 3)).astype(np.uint8)
    left = np.repeat(np.repeat(base, 4, 0), 4, 1)[:h, :w]
    right = np.roll(left, -6, axis=1)
    camera = kitti_default_camera(w, h)
    if smn_from is None:
        pipe = load_pipeline(name)
        parts = set(read_checkpoint_info(resolve_checkpoint(name))["parts"])
    else:
        pipe = load_pipeline(vsn_from=name, smn_from=smn_from)
        parts = {"vsn", "upsample", "smn"}
    out = {}
    for mode, needs in MODE_PARTS.items():
        if set(needs) <= parts:
            pred = pipe.predict(left, right=right if mode == "stereo_gt_right" else None, camera=camera, mode=mode)
            out[f"{mode}/disparity"] = pred.disparity_px.copy()
            if "vsn" in parts:  # a stage checkpoint without a VSN runs a fresh random one
                out[f"{mode}/prob_disparity"] = pred.prob_disparity.copy()
    assert out, f"{name}: no mode runs on its parts {sorted(parts)}"
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_config_names_every_field_its_model_needs(name):
    saved = json.loads((resolve_checkpoint(name) / "config.json").read_text())["config"]
    for part, cls in CONFIG_CLASSES.items():
        block = saved[part] if part else saved
        missing = [f for f in _fields(cls) if f not in block]
        assert not missing, f"{name}/config.json lacks {part or 'config'} fields {missing}"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_models_ignore_the_defaults_of_config_py(name, monkeypatch):
    before = _outputs(name)
    _perturb_defaults(monkeypatch)
    after = _outputs(name)
    assert before.keys() == after.keys()
    for key in before:
        np.testing.assert_array_equal(before[key], after[key], err_msg=f"{name} {key}")


@pytest.mark.parametrize("vsn_from, smn_from", [("mobile-real-vsn", "mobile-real-smn"),
                                                ("tiny-vsn", "tiny-smn")])
def test_stage_checkpoints_combined_ignore_the_presets(vsn_from, smn_from, monkeypatch):
    """``--vsn-from`` / ``--smn-from`` without a whole checkpoint: the config (canonical
    camera included) comes from the checkpoints, not from the preset of that name."""
    before = _outputs(vsn_from, smn_from)
    _perturb_defaults(monkeypatch)
    after = _outputs(vsn_from, smn_from)
    for key in before:
        np.testing.assert_array_equal(before[key], after[key], err_msg=f"{vsn_from}+{smn_from} {key}")


def test_a_config_without_a_field_reads_its_legacy_value_not_the_default(monkeypatch):
    """Checkpoints saved before a field existed mean the value they were trained with
    (``LEGACY_FIELDS``); a config missing any other field is refused."""
    full = config_mod.get_preset("tiny").to_dict()
    old = json.loads(json.dumps(full))
    for part, names in LEGACY_FIELDS.items():
        for f in names:
            del (old[part] if part else old)[f]
    _perturb_defaults(monkeypatch)
    cfg = SVSConfig.from_dict(old)
    for part, names in LEGACY_FIELDS.items():
        for f, value in names.items():
            assert getattr(getattr(cfg, part) if part else cfg, f) == value
    del old["vsn"]["width"]
    with pytest.raises(SVSError, match="lacks vsn.width"):
        SVSConfig.from_dict(old)


def test_the_legacy_values_are_what_the_first_configs_meant():
    # the values the fields had when they were added (their docstrings in config.py)
    assert LEGACY_FIELDS == {
        "": {"smn_scale": 2, "canonical": False},
        "vsn": {"encoder": "vgg", "deconv_bias": False},
        "smn": {"corr_activation": True, "iconv_activation": True, "upsample_raw": False,
                "features": "dispnet", "match_hint": False},
    }
