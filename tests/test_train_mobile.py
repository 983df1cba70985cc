"""The mobile chain's stages on a small folder made here: teacher labels, the canonical
camera, a held-out folder, and the provenance each checkpoint's config records."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from svs_model.io_utils import write_kitti_disparity
from svs_model.train.recipes import get_recipe
from svs_model.train.stages import StageRun, make_canonical_vsn_step, run_stage


def _drive(root: Path, n: int, teacher: Path | None, first_seed: int = 900) -> Path:
    """n exact SVS-Synth pairs in the Karlsruhe layout with a calib.txt, and (when given)
    the teacher's maps: the scenes' own exact disparities."""
    from svs_model.synth.scene import render_scene

    folder = root / "images"
    folder.mkdir(parents=True)
    for i in range(n):
        scene = render_scene(first_seed + i % 3, width=320, height=96, mode="driving")
        cv2.imwrite(str(folder / f"I1_{i:06d}.png"), cv2.cvtColor(scene.left, cv2.COLOR_RGB2GRAY))
        cv2.imwrite(str(folder / f"I2_{i:06d}.png"), cv2.cvtColor(scene.right, cv2.COLOR_RGB2GRAY))
        if teacher is not None:
            out = teacher / root.name / "images"
            out.mkdir(parents=True, exist_ok=True)
            write_kitti_disparity(out / f"I1_{i:06d}_disp_left.png", scene.disparity_left)
            write_kitti_disparity(out / f"I1_{i:06d}_disp_right.png", scene.disparity_right)
    cam = scene.camera
    p1 = f"{cam.fx} 0 {cam.cx} 0 0 {cam.fy} {cam.cy} 0 0 0 1 0"
    p2 = f"{cam.fx} 0 {cam.cx} {-cam.fx * cam.baseline_m} 0 {cam.fy} {cam.cy} 0 0 0 1 0"
    (root / "calib.txt").write_text(f"P1: {p1}\nP2: {p2}\n")
    return root


def test_canonical_vsn_step_weighs_view_and_disparity_terms():
    recipe = get_recipe("mobile").stage("mobile-real-vsn")
    step = make_canonical_vsn_step(recipe)

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.d = torch.nn.Parameter(torch.tensor(2.0))

        def forward(self, left, baseline_ratio=None):
            assert baseline_ratio is not None
            b, _, h, w = left.shape
            return {"right": left, "prob_disparity": self.d.expand(b, 1, h, w)}

    left = torch.rand(2, 3, 8, 16)
    batch = {"left": left, "right": left, "coverage": torch.ones(2, 1, 8, 16, dtype=torch.bool),
             "disparity": torch.full((2, 1, 8, 16), 5.0), "valid": torch.ones(2, 1, 8, 16, dtype=torch.bool),
             "baseline_ratio": torch.ones(2)}
    loss, parts = step(Net(), batch, 0)
    assert float(parts["view"]) == 0.0 and float(parts["disparity_l1"]) == pytest.approx(3.0)
    assert float(loss) == pytest.approx(recipe.vsn_disparity_weight * 3.0)


def test_mobile_stages_train_on_teacher_labels_and_record_what_they_saw(tmp_path):
    teacher = tmp_path / "teacher"
    train_root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    val_root = _drive(tmp_path / "val" / "held", 2, teacher, first_seed=950)
    recipe = get_recipe("mobile")
    ckpts = {}
    for name in ("mobile-real-smn", "mobile-real-vsn"):
        stage = replace(recipe.stage(name), steps=2, batch_size=1, mix=(), imagenet_init=False,
                        crop_wh=(128, 64) if name.endswith("smn") else None, ckpt_every=100)
        run = StageRun(recipe=stage, preset="mobile", out_dir=tmp_path / name, checkpoint_dir=tmp_path / name / "ckpt",
                       root=[train_root], teacher=teacher, val_roots=[val_root], progress=False,
                       proxy_cache=tmp_path / "proxies", num_workers=0,
                       smn_from=None)
        ckpts[name] = run_stage(run)
    cfg = json.loads((ckpts["mobile-real-vsn"] / "config.json").read_text())
    real = cfg["training_data"]["real_pairs"]
    assert real["labels"] == "teacher" and real["teacher"]["pairs_labelled"] == real["teacher"]["pairs_total"] == 10
    assert real["train"]["n_pairs"] == 7 and real["held_out"]["n_pairs"] == 1  # last 15 % of the drive
    assert real["held_out_whole"]["n_pairs"] == 2 and real["held_out_whole"]["roots"] == ["held"]
    assert len(real["train"]["pairs_sha256"]) == 64 and cfg["training_data"]["root"] == ["drive"]
    assert cfg["config"]["canonical"] is True and cfg["initial_weights"] == {"vsn": None, "smn": None}
    assert "d1_all_pct" in cfg["metrics"]  # the VSN's disparity scored against the labels
    assert not any(str(tmp_path) in json.dumps(v) for v in cfg["training_data"].values())
    # the mono pipeline built from both stages runs on a photo of another size
    from svs_model.pipeline import load_pipeline

    pipe = load_pipeline(None, vsn_from=str(ckpts["mobile-real-vsn"]), smn_from=str(ckpts["mobile-real-smn"]))
    pred = pipe.predict(np.zeros((150, 500, 3), np.uint8))
    assert pred.disparity_px.shape == (150, 500) and pipe.config.canonical


TFLITE = Path(__file__).resolve().parents[1] / ".." / "shared" / "weights" / "mobilenet_v2_imagenet" / \
    "tf2_mobilenet_v2_1.0_224_ptq.tflite"


@pytest.mark.skipif(not TFLITE.is_file(), reason="the MobileNetV2 TFLite file is not in ../shared")
def test_the_mobile_recipe_chains_its_three_stages(tmp_path):
    """`svs train recipe --preset mobile`: the SMN from the shipped tiny-smn-match, the VSN
    from ImageNet, e2e from both; one step each on a folder made here."""
    from svs_model.checkpoint import read_checkpoint_info
    from svs_model.train.stages import run_recipe

    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    out = run_recipe("mobile", tmp_path / "out", steps=1, batch_size=1, num_scenes=1, progress=False,
                     real_roots=[root], teacher=teacher, imagenet=TFLITE, num_workers=0, device="cpu")
    assert [p.name for p in out] == ["mobile-real-smn", "mobile-real-vsn", "mobile-real-e2e"]
    e2e = read_checkpoint_info(out[-1])
    assert e2e["stage"] == "e2e" and e2e["preset"] == "mobile"
    cfg = json.loads((out[1] / "config.json").read_text())
    assert cfg["initial_weights"]["vsn"]["imagenet"]["file"] == TFLITE.name
    smn = json.loads((out[0] / "config.json").read_text())
    assert smn["initial_weights"]["smn"]["checkpoint"] == "tiny-smn-match"


@pytest.mark.slow
@pytest.mark.skipif(not TFLITE.is_file(), reason="the MobileNetV2 TFLite file is not in ../shared")
def test_the_mobile2_recipe_chains_its_three_stages_with_matching_and_true_right_terms(tmp_path):
    """`svs train recipe --preset mobile2`: the SMN's features from ImageNet (its matching
    loss logged), the VSN from the shipped mobile-real-vsn, e2e from both with the SMN also
    supervised on the true right view; one step each on a folder made here."""
    from svs_model.checkpoint import read_weights
    from svs_model.networks.tflite_weights import read_mobilenet_v2_tflite
    from svs_model.train.stages import run_recipe

    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    out = run_recipe("mobile2", tmp_path / "out", steps=1, batch_size=1, num_scenes=1, progress=False,
                     real_roots=[root], teacher=teacher, imagenet=TFLITE, num_workers=0, device="cpu")
    assert [p.name for p in out] == ["mobile2-smn", "mobile2-vsn", "mobile2-e2e"]
    smn = json.loads((out[0] / "config.json").read_text())
    assert smn["initial_weights"]["smn"] is None and smn["config"]["smn"]["features"] == "mobilenet_v2"
    history = json.loads((tmp_path / "out" / "runs" / "mobile2-smn" / "history.json").read_text())
    assert "matching" in history[-1]
    e2e_history = json.loads((tmp_path / "out" / "runs" / "mobile2-e2e" / "history.json").read_text())
    assert e2e_history[-1]["smn_true_right"] > 0
    vsn = json.loads((out[1] / "config.json").read_text())
    assert vsn["initial_weights"]["vsn"]["checkpoint"] == "mobile-real-vsn"
    # one Adam step at lr warm-up moved the ImageNet stem only a little: it started there
    stem = read_weights(out[0])["smn.mobilenet.stem.weight"]
    imagenet = read_mobilenet_v2_tflite(TFLITE)["encoder.stem.weight"]
    assert (stem - imagenet).abs().max() < 1e-2 < imagenet.abs().max()
