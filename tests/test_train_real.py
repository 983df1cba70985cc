"""Training on real pairs without ground truth: the real-pairs stages end to end on a tiny
folder, the recipe's real stages, and the SMN step's self-supervised terms."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from svs_model.train import stages as stages_mod
from svs_model.train.recipes import get_recipe


def _pair_folder(root: Path, n: int = 10) -> Path:
    """n rectified pairs in the Karlsruhe layout, made from SVS-Synth scenes (exact pairs)."""
    import cv2

    from svs_model.synth.scene import render_scene

    folder = root / "drive" / "images"
    folder.mkdir(parents=True)
    for i in range(n):
        scene = render_scene(900 + i % 3, width=320, height=96, mode="driving")
        cv2.imwrite(str(folder / f"I1_{i:06d}.png"), cv2.cvtColor(scene.left, cv2.COLOR_RGB2GRAY))
        cv2.imwrite(str(folder / f"I2_{i:06d}.png"), cv2.cvtColor(scene.right, cv2.COLOR_RGB2GRAY))
    return root


def test_smn_step_adds_photometric_and_smoothness_terms():
    recipe = replace(get_recipe("tiny").stage("tiny-real-smn"), proxy_filter="none", photometric_weight=1.0)
    step = stages_mod.make_smn_step(recipe, sparse=True)

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.d = torch.nn.Parameter(torch.tensor(3.0))

        def forward(self, left, right):
            b, _, h, w = left.shape
            return [self.d * torch.ones(b, 1, h // 2, w // 2), self.d * torch.ones(b, 1, h, w)]

    left = torch.rand(2, 3, 16, 32)
    batch = {"left": left, "right": torch.roll(left, -3, dims=3), "disparity": torch.full((2, 1, 16, 32), 3.0),
             "valid": torch.ones(2, 1, 16, 32, dtype=torch.bool), "exact_gt": torch.tensor([False, True])}
    loss, parts = step(Net(), batch, 0)
    assert set(parts) == {"l1_finest", "photometric", "smoothness"}
    assert parts["l1_finest"].item() == 0.0
    # the disparity is right (the right view is the left moved 3 px): photometric error is small
    assert 0 <= parts["photometric"].item() < 0.05 and parts["smoothness"].item() == 0.0
    assert loss.item() == pytest.approx(recipe.photometric_weight * parts["photometric"].item(), rel=1e-5)


def test_recipe_runs_real_stages_only_with_real_roots(tmp_path, monkeypatch):
    ran = []

    def fake_run_stage(run, info=None):
        ran.append((run.recipe.name, run.root, run.smn_from, run.vsn_from))
        out = run.checkpoint_dir
        out.mkdir(parents=True, exist_ok=True)
        return out

    monkeypatch.setattr(stages_mod, "run_stage", fake_run_stage)
    monkeypatch.setattr(stages_mod.SynthSource, "prerender", lambda self, **kw: None)
    stages_mod.run_recipe("tiny", tmp_path / "a", num_scenes=2, progress=False)
    assert [r[0] for r in ran] == ["tiny-vsn", "tiny-smn-match", "tiny-smn", "tiny-e2e"]
    assert ran[2][2].endswith("tiny-smn-match")
    ran.clear()
    real = _pair_folder(tmp_path / "pairs")  # checked before the first stage: it must hold pairs
    stages_mod.run_recipe("tiny", tmp_path / "b", num_scenes=2, progress=False, real_roots=[real])
    names = [r[0] for r in ran]
    assert names[4:] == ["tiny-real-smn", "tiny-real-vsn", "tiny-real-e2e"]
    real_smn, real_vsn, real_e2e = ran[4:]
    assert real_smn[1] == [real] and real_smn[2].endswith("tiny-smn-match")
    assert real_vsn[3].endswith("tiny-e2e")
    assert real_e2e[2].endswith("tiny-real-smn") and real_e2e[3].endswith("tiny-real-vsn")


@pytest.mark.slow
def test_real_pairs_stages_train_and_write_checkpoints(tmp_path):
    roots = [_pair_folder(tmp_path / "pairs")]
    recipe = get_recipe("tiny")
    done = {}
    for name, kind in (("tiny-real-smn", "smn"), ("tiny-real-vsn", "vsn"), ("tiny-real-e2e", "e2e")):
        r = replace(recipe.stage(name), steps=2, batch_size=2, mix=(("synth-driving", 2),), ckpt_every=1)
        run = stages_mod.StageRun(
            recipe=r, preset="tiny", out_dir=tmp_path / name, checkpoint_dir=tmp_path / name / "ckpt",
            root=roots, synth_cache=tmp_path / "synth-cache", progress=False,
            smn_from="tiny-e2e" if kind == "smn" else (str(done.get("tiny-real-smn")) if kind == "e2e" else None),
            vsn_from="tiny-e2e" if kind == "vsn" else (str(done.get("tiny-real-vsn")) if kind == "e2e" else None))
        done[name] = stages_mod.run_stage(run)
        cfg = json.loads((done[name] / "config.json").read_text())
        data = cfg["training_data"]
        assert data["data"] == "real-pairs" and data["val_held_out"]
        # 8 train frames (x2 where the stage adds their flip-and-swap copies) x repeats + the synth mix
        assert data["num_samples"] == r.real_repeat * 8 * (2 if r.flip_swap else 1) + 2
        assert data["val_samples"] == 2  # the last 15 % of the 10-frame drive
        assert cfg["step"] == 2 and np.isfinite(cfg["final_loss"])
    # the SMN and e2e stages cached one proxy label per pair they read
    assert list((tmp_path / "tiny-real-smn" / "proxy-cache").glob("*.npz"))


def test_flip_swap_source_mirrors_and_swaps_each_pair(tmp_path):
    from svs_model.data.real_pairs import RealPairsDataset
    from svs_model.train.datasets import FlipSwapSource, open_real_pairs

    root = _pair_folder(tmp_path / "pairs", n=4)
    plain = RealPairsDataset([root], split="all")
    both = FlipSwapSource(plain)
    assert len(both) == 8 and len(set(both.ids)) == 8
    a, b = plain[1], both[5]
    np.testing.assert_array_equal(b.left, a.right[:, ::-1])
    np.testing.assert_array_equal(b.right, a.left[:, ::-1])
    assert b.camera.cx == pytest.approx(a.camera.width - 1 - a.camera.cx)
    with pytest.raises(IndexError):
        both[8]
    # each mirrored pair gets proxy labels of its own: positive disparities of the new left view
    labelled = open_real_pairs(root, "all", labels=True, cache_dir=tmp_path / "cache", flip=True)
    s0, s4 = labelled[0], labelled[4]
    assert s4.valid.mean() > 0.2 and (s4.disparity_px[s4.valid] > 0).all()
    assert not np.array_equal(s0.disparity_px, s4.disparity_px)
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2


def test_heldout_scores_take_each_part_from_its_checkpoint(tmp_path, capsys):
    from svs_model.eval.heldout import heldout_scores, main

    root = _pair_folder(tmp_path / "pairs", n=3)
    cache = tmp_path / "proxy-cache"
    a = heldout_scores([root], cache, vsn_from="tiny-e2e", smn_from="tiny-e2e")
    b = heldout_scores([root], cache, vsn_from="tiny-vsn", smn_from="tiny-e2e")
    c = heldout_scores([root], cache, checkpoint="tiny-e2e")
    assert a["n_pairs"] == b["n_pairs"] == 3 and a["labels"] == {"sgbm-proxy": 3}
    assert a["stereo_d1_pct"] == b["stereo_d1_pct"]  # the stereo score depends on the SMN only
    assert a["mono_d1_pct"] != b["mono_d1_pct"]
    assert c["mono_d1_pct"] == a["mono_d1_pct"] and c["stereo_epe_px"] == a["stereo_epe_px"]
    assert 0 <= a["mono_d1_pct"] <= 100 and a["mono_epe_px"] > 0
    # the old entry point (python -m svs_model.eval.heldout) warns, then runs as before
    assert main(["--vsn", "tiny-e2e", "--smn", "tiny-e2e", "--root", str(tmp_path / "none"),
                 "--proxy-cache", str(cache)]) == 2
    warning, error = capsys.readouterr().err.splitlines()
    assert "deprecated; run `svs heldout`" in warning and error.startswith("error: ")
    assert main(["--vsn", "tiny-e2e", "--root", str(root), "--proxy-cache", str(cache)]) == 2
    assert "go together" in capsys.readouterr().err


def test_svs_heldout_command_prints_the_scores(tmp_path):
    import json

    from typer.testing import CliRunner

    from svs_model.cli.main import app
    from svs_model.eval.heldout import heldout_scores

    root = _pair_folder(tmp_path / "pairs", n=2)
    cache = tmp_path / "proxy-cache"
    result = CliRunner().invoke(app, ["heldout", "--checkpoint", "tiny-e2e", "--root", str(root),
                                      "--proxy-cache", str(cache)])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == heldout_scores([root], cache, checkpoint="tiny-e2e")
    bad = CliRunner().invoke(app, ["heldout", "--vsn", "tiny-e2e", "--root", str(root)])
    assert bad.exit_code != 0 and "go together" in str(bad.exception)
    bad = CliRunner().invoke(app, ["heldout", "--checkpoint", "tiny-e2e", "--root", str(root), "--split", "x"])
    assert bad.exit_code != 0 and "--split: unknown value 'x'" in str(bad.exception)


def test_sqrt_balanced_indices_resample_small_sequences():
    from svs_model.train.datasets import sqrt_balanced_indices

    groups = ["drive"] * 16 + ["rig_b"] * 4 + ["single"]
    idx = sqrt_balanced_indices(groups)
    counts = {g: sum(groups[i] == g for i in idx) for g in set(groups)}
    assert counts == {"drive": 16, "rig_b": 4 * 2, "single": 4}  # sqrt(16/4) = 2, sqrt(16/1) = 4
    assert sorted(set(idx)) == list(range(len(groups)))  # every pair stays in
    assert sqrt_balanced_indices(["a", "a"]) == [0, 1] and sqrt_balanced_indices([]) == []


def test_real_pairs_balance_keeps_ids_and_sequences(tmp_path):
    from svs_model.train.datasets import open_real_pairs

    root = _pair_folder(tmp_path / "pairs", n=4)
    single = tmp_path / "single"
    single.mkdir()
    import shutil

    shutil.copy(root / "drive" / "images" / "I1_000000.png", single / "left.png")
    shutil.copy(root / "drive" / "images" / "I2_000000.png", single / "right.png")
    plain = open_real_pairs([root, single], "all", False, None)
    assert len(plain.sequences) == len(plain) == 5 and len(set(plain.sequences)) == 2
    balanced = open_real_pairs([root, single], "all", False, None, balance=True)
    assert len(balanced) == 4 + 2  # the single pair twice: round(sqrt(4 / 1))
    single_ids = [i for i, s in zip(plain.ids, plain.sequences, strict=True) if s.startswith("single")]
    assert balanced.ids.count(single_ids[0]) == 2
    np.testing.assert_array_equal(balanced[5].left, balanced[4].left)


def test_cli_passes_the_real_stage_options_to_the_run(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from svs_model.cli.main import app

    seen = []
    monkeypatch.setattr(stages_mod, "run_stage", lambda run, info=None: seen.append(run))
    pairs = tmp_path / "pairs"
    pairs.mkdir()
    args = ["train", "vsn", "--recipe-stage", "tiny-real-vsn", "--data", "real-pairs", "--root", str(pairs),
            "--root", str(pairs), "--out", str(tmp_path / "o"), "--proxy-cache", str(tmp_path / "pc"),
            "--real-repeat", "3", "--sequence-balance", "--crop-jitter", "0.25"]
    result = CliRunner().invoke(app, args)
    assert result.exception is None, result.output
    (run,) = seen
    assert run.proxy_cache == tmp_path / "pc" and run.root == [pairs, pairs]
    assert (run.recipe.real_repeat, run.recipe.sequence_balance, run.recipe.crop_jitter) == (3, True, 0.25)
