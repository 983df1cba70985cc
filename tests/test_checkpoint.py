"""Checkpoints: atomic save, exact round trip, validation (preset, stage, tensor names and
shapes, no pickles), partial loads and their combination."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from svs_model.checkpoint import (
    load_checkpoint,
    load_parts_from,
    resolve_checkpoint,
    save_checkpoint,
)
from svs_model.config import get_preset
from svs_model.errors import SVSError
from svs_model.networks import SVSNet

TINY = get_preset("tiny")


def make_model(seed: int) -> SVSNet:
    torch.manual_seed(seed)
    model = SVSNet(TINY).eval()
    with torch.no_grad():  # non-trivial values everywhere, also in the bilinear deconvs
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    return model


@pytest.fixture(scope="module")
def inputs():
    g = torch.Generator().manual_seed(0)
    return torch.rand(1, 3, 96, 320, generator=g), torch.rand(1, 3, 192, 640, generator=g)


def test_e2e_round_trip_gives_identical_outputs(tmp_path, inputs):
    model = make_model(0)
    folder = save_checkpoint(tmp_path / "ck", model, "e2e", {"step": 7, "metrics": {"epe_px": 1.5}})
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors"]
    info = json.loads((folder / "config.json").read_text())
    assert (info["preset"], info["stage"], info["step"]) == ("tiny", "e2e", 7)
    assert info["parts"] == ["vsn", "upsample", "smn"]
    loaded, meta = load_checkpoint(folder, preset="tiny", stage="e2e")
    assert meta["metrics"] == {"epe_px": 1.5} and meta["path"] == str(folder)
    with torch.no_grad():
        a, b = model(*inputs), loaded(*inputs)
    assert torch.equal(a["disparity"], b["disparity"]) and torch.equal(a["prob"], b["prob"])
    assert not list(tmp_path.glob(".*"))  # no temp folders left behind


def test_saving_again_replaces_the_checkpoint(tmp_path):
    folder = tmp_path / "ck"
    save_checkpoint(folder, make_model(0), "e2e", {"step": 1})
    save_checkpoint(folder, make_model(1), "e2e", {"step": 2})
    assert json.loads((folder / "config.json").read_text())["step"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]


def test_stage_checkpoints_hold_only_their_parts(tmp_path):
    from safetensors import safe_open

    model = make_model(0)
    for stage, parts in (("vsn", {"vsn"}), ("smn", {"smn", "upsample"})):
        folder = save_checkpoint(tmp_path / stage, model, stage)
        with safe_open(str(folder / "model.safetensors"), "pt") as f:
            assert {k.split(".")[0] for k in f.keys()} == parts  # noqa: SIM118


def test_partial_load_keeps_other_parts_fresh(tmp_path):
    model = make_model(0)
    save_checkpoint(tmp_path / "vsn", model, "vsn")
    loaded, _ = load_checkpoint(tmp_path / "vsn", stage="vsn")
    for (name, a), b in zip(model.vsn.state_dict().items(), loaded.vsn.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    assert not torch.equal(model.smn.conv1[0].weight, loaded.smn.conv1[0].weight)


def test_combining_stage_checkpoints(tmp_path):
    from svs_model.pipeline import load_pipeline

    a, b = make_model(1), make_model(2)
    save_checkpoint(tmp_path / "vsn", a, "vsn")
    save_checkpoint(tmp_path / "smn", b, "smn")
    pipe = load_pipeline(None, vsn_from=str(tmp_path / "vsn"), smn_from=str(tmp_path / "smn"))
    m = pipe.model
    assert torch.equal(m.vsn.head[1].weight, a.vsn.head[1].weight)
    assert torch.equal(m.smn.conv1[0].weight, b.smn.conv1[0].weight)
    assert torch.equal(m.upsample.deconv.weight, b.upsample.deconv.weight)
    assert set(pipe.info) == {"vsn", "smn"}
    # load_parts_from refuses a checkpoint lacking the parts
    with pytest.raises(SVSError, match="has no smn"):
        load_parts_from(make_model(3), tmp_path / "vsn", ("smn",))


def test_wrong_preset_or_stage_is_refused(tmp_path):
    folder = save_checkpoint(tmp_path / "ck", make_model(0), "vsn")
    with pytest.raises(SVSError, match="preset 'tiny', expected 'paper'"):
        load_checkpoint(folder, preset="paper")
    with pytest.raises(SVSError, match="stage 'vsn', expected e2e"):
        load_checkpoint(folder, stage="e2e")
    with pytest.raises(SVSError, match="stage must be one of"):
        save_checkpoint(tmp_path / "x", make_model(0), "all")


def rewrite_weights(folder: Path, edit) -> None:
    from safetensors.torch import load_file, save_file

    state = load_file(str(folder / "model.safetensors"))
    edit(state)
    save_file(state, str(folder / "model.safetensors"))


def test_missing_misshaped_or_unexpected_tensors_are_named(tmp_path):
    model = make_model(0)
    folder = save_checkpoint(tmp_path / "ck", model, "smn")
    rewrite_weights(folder, lambda s: s.pop("smn.conv3.0.bias"))
    with pytest.raises(SVSError, match=r"'smn\.conv3\.0\.bias' missing"):
        load_checkpoint(folder)
    save_checkpoint(folder, model, "smn")
    rewrite_weights(folder, lambda s: s.update({"smn.conv2.0.weight": torch.zeros(1, 2, 3, 3)}))
    with pytest.raises(SVSError, match=r"'smn\.conv2\.0\.weight' has shape \(1, 2, 3, 3\)"):
        load_checkpoint(folder)
    save_checkpoint(folder, model, "smn")
    rewrite_weights(folder, lambda s: s.update({"vsn.extra": torch.zeros(1)}))
    with pytest.raises(SVSError, match=r"unexpected tensor 'vsn\.extra'"):
        load_checkpoint(folder)


def test_a_pickle_in_place_of_the_weights_is_refused(tmp_path):
    folder = save_checkpoint(tmp_path / "ck", make_model(0), "vsn")
    torch.save({"vsn.x": torch.zeros(1)}, folder / "model.safetensors")
    with pytest.raises(SVSError, match="cannot read weights"):
        load_checkpoint(folder)


def test_resolve_checkpoint(tmp_path):
    with pytest.raises(SVSError, match="not found.*pip install -e"):
        resolve_checkpoint("no-such-checkpoint")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SVSError, match="not a checkpoint folder"):
        resolve_checkpoint(tmp_path / "empty")
    folder = save_checkpoint(tmp_path / "ck", make_model(0), "vsn")
    assert resolve_checkpoint(str(folder)) == folder


def test_malformed_config_json(tmp_path):
    folder = save_checkpoint(tmp_path / "ck", make_model(0), "vsn")
    (folder / "config.json").write_text("{not json")
    with pytest.raises(SVSError, match="cannot read checkpoint config"):
        load_checkpoint(folder)
    (folder / "config.json").write_text(json.dumps({"preset": "tiny"}))
    with pytest.raises(SVSError, match="lacks 'stage'"):
        load_checkpoint(folder)
