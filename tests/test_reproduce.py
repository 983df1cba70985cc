"""``svs reproduce``: every stable JSON key with finite numbers in range, the four tables,
the figures, agreement with ``svs eval`` on the same scenes, and bad input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from svs_model.cli.main import app
from svs_model.errors import SVSError

SIZE = "320x96"
SEED = 10_000_500
ROWS = ("stereo_gt_right", "svs_no_finetune", "svs_finetuned", "prob_disp", "finetuned_vsn_pretrained_smn",
        "finetuned_smn_gt_right")
DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory) -> Path:
    import torch

    from svs_model.checkpoint import save_checkpoint
    from svs_model.config import get_preset
    from svs_model.networks.svsnet import SVSNet

    root = tmp_path_factory.mktemp("ckpts")
    for i, stage in enumerate(("vsn", "smn", "e2e")):
        torch.manual_seed(10 + i)
        save_checkpoint(root / f"tiny-{stage}", SVSNet(get_preset("tiny")), stage, {"step": 0})
    return root


@pytest.fixture(scope="module")
def run(ckpts, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("repro") / "out"
    result = CliRunner().invoke(app, ["reproduce", "--seed", str(SEED), "--num", "2", "--size", SIZE,
                                      "--out", str(out), "--checkpoints", str(ckpts), "--no-real",
                                      "--figures", "1"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return out, result.stdout


def _finite_in(value, lo: float, hi: float) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi


def test_json_has_every_stable_key_in_range(run):
    out, _ = run
    rep = json.loads((out / "reproduce.json").read_text())
    for row in ROWS:
        for cap in ("cap80", "cap50"):
            m = rep[row][cap]
            for k in ("abs_rel", "sq_rel", "rmse", "rmse_log"):
                assert _finite_in(m[k], 0.0, 1e4), (row, cap, k, m[k])
            for k in ("a1", "a2", "a3"):
                assert _finite_in(m[k], 0.0, 1.0), (row, cap, k)
            assert m["a1"] <= m["a2"] <= m["a3"]
            assert m["n_frames"] == 2
        assert rep[row]["cap80"]["rmse"] <= 80.0 and rep[row]["cap50"]["rmse"] <= 50.0
    for key in ("svs_mono", "bm", "sgbm", "stereo_gt_right"):
        for k in ("d1_bg", "d1_fg", "d1_all"):
            assert _finite_in(rep["d1"][key][k], 0.0, 100.0), (key, k)
    for k in ("before", "after"):
        assert _finite_in(rep["psnr"][k], 3.0, 60.0)
    assert rep["meta"]["seed"] == SEED and rep["meta"]["num"] == 2
    assert set(rep["meta"]["checkpoints"]) == {"vsn", "smn", "e2e"}
    assert rep["meta"]["timings_s"]["total"] > 0
    assert rep["real"] == {}


def test_markdown_has_four_tables_and_figures_exist(run):
    from svs_model.io_utils import read_image_rgb

    out, stdout = run
    md = (out / "reproduce.md").read_text()
    assert md == stdout
    for title in ("Table 1", "Table 2", "Table 3", "Table 4"):
        assert f"## {title}" in md
    assert md.count("| Approach |") == 3 and "| Method | D1-bg | D1-fg | D1-all |" in md
    assert "OCV-BM" in md and "Prob_Disp" in md and "VSN PSNR" in md
    figs = sorted((out / "figures").glob("*.png"))
    assert {f.stem for f in figs} == {f"scene00_{r}" for r in
                                      ("svs_finetuned", "svs_no_finetune", "prob_disp", "stereo_gt_right",
                                       "bm", "sgbm")}
    img = read_image_rgb(figs[0])
    assert img.shape == (2 * 96, 2 * 320, 3) and img.std() > 5
    assert not list(out.glob(".*tmp*"))


def test_rows_agree_with_svs_eval(run, ckpts, tmp_path):
    """The same scenes through ``svs eval`` give the numbers reproduce reports."""
    out, _ = run
    rep = json.loads((out / "reproduce.json").read_text())
    cases = [("svs", ["--checkpoint", str(ckpts / "tiny-e2e")], "svs_finetuned", "svs_mono"),
             ("svs", ["--vsn-from", str(ckpts / "tiny-vsn"), "--smn-from", str(ckpts / "tiny-smn")],
              "svs_no_finetune", None),
             ("prob_disp", ["--checkpoint", str(ckpts / "tiny-e2e")], "prob_disp", None),
             ("sgbm", [], None, "sgbm")]
    for method, extra, row, d1_key in cases:
        js = tmp_path / f"{method}.json"
        res = CliRunner().invoke(app, ["eval", "--dataset", "synth", "--num", "2", "--seed", str(SEED),
                                       "--size", SIZE, "--method", method, *extra, "--json", str(js)],
                                 catch_exceptions=False)
        assert res.exit_code == 0, res.output
        got = json.loads(js.read_text())
        if row is not None:
            for k in DEPTH_KEYS:
                assert got["cap80"][k] == pytest.approx(rep[row]["cap80"][k], rel=1e-5), (row, k)
                assert got["cap50"][k] == pytest.approx(rep[row]["cap50"][k], rel=1e-5), (row, k)
        if d1_key is not None:
            for k in ("d1_bg", "d1_fg", "d1_all"):
                assert got[k] == pytest.approx(rep["d1"][d1_key][k], rel=1e-6), (d1_key, k)


def test_figure_panel_error_map_is_blue_for_perfect_disparity():
    """A panel of the GT disparity itself: its error quadrant is all 'correct' blue."""
    from svs_model.eval.reproduce import figure_panel
    from svs_model.eval.runner import FramePrediction
    from svs_model.synth.scene import render_scene, scene_to_sample

    s = scene_to_sample(render_scene(SEED, width=320, height=96))
    panel = figure_panel(s, FramePrediction(s.disparity_px), s.disparity_px, None, "gt")
    err = panel[96:, 320:].reshape(-1, 3)
    lit = err[err.sum(axis=1) > 0]
    assert lit.size and np.all(lit[:, 2] >= lit[:, 0])  # blue dominates red


@pytest.mark.slow
def test_reproduce_with_real_frames(ckpts, real_data, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["reproduce", "--seed", str(SEED), "--num", "1", "--size", SIZE,
                                   "--out", str(out), "--checkpoints", str(ckpts), "--real-data",
                                   str(real_data), "--figures", "0"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "reproduce.json").read_text())
    k15 = rep["real"]["kitti2015"]
    for key in ("stereo_gt_right", "svs_mono", "bm", "sgbm"):
        assert _finite_in(k15[key]["d1_all"], 0.0, 100.0)
    assert k15["sgbm"]["d1_all"] < 30.0
    assert "Real frames" in (out / "reproduce.md").read_text()
    # the per-checkpoint table: every shipped checkpoint, the methods its parts allow
    table = rep["real_table"]
    assert set(table["checkpoints"]) >= {"tiny-e2e", "tiny-smn", "tiny-vsn"}
    for name in ("kitti2015", "kitti2012", "kitti_velodyne", "middlebury2014Q"):
        assert _finite_in(table[name]["sgbm"]["d1_all"], 0.0, 100.0)
        assert set(table[name]["tiny-e2e"]) == {"stereo_gt_right", "svs", "prob_disp"}
        assert set(table[name]["tiny-smn"]) == {"stereo_gt_right"}
        assert set(table[name]["tiny-vsn"]) == {"prob_disp"}
    assert _finite_in(table["kitti_velodyne"]["tiny-e2e"]["svs"]["cap80"]["abs_rel"], 0.0, 10.0)
    assert "every shipped checkpoint" in (out / "reproduce.md").read_text()


# ------------------------------------------------------------------ bad input

def test_checkpoints_folder_missing_a_stage(ckpts, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(ckpts / "tiny-vsn", partial / "tiny-vsn")
    shutil.copytree(ckpts / "tiny-e2e", partial / "tiny-e2e")
    res = CliRunner().invoke(app, ["reproduce", "--num", "1", "--size", SIZE, "--out", str(tmp_path / "o"),
                                   "--checkpoints", str(partial), "--no-real"])
    assert isinstance(res.exception, SVSError) and "tiny-smn" in str(res.exception)
    assert not (tmp_path / "o" / "reproduce.json").exists()


def test_checkpoint_of_wrong_stage(ckpts, tmp_path):
    swapped = tmp_path / "swapped"
    shutil.copytree(ckpts / "tiny-vsn", swapped / "tiny-vsn")
    shutil.copytree(ckpts / "tiny-e2e", swapped / "tiny-smn")  # an e2e where the smn should be
    shutil.copytree(ckpts / "tiny-e2e", swapped / "tiny-e2e")
    res = CliRunner().invoke(app, ["reproduce", "--num", "1", "--size", SIZE, "--out", str(tmp_path / "o"),
                                   "--checkpoints", str(swapped), "--no-real"])
    assert isinstance(res.exception, SVSError) and "expected 'smn'" in str(res.exception)


def test_unwritable_out_and_bad_seed(ckpts, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = CliRunner().invoke(app, ["reproduce", "--num", "1", "--size", SIZE, "--out", str(blocker / "o"),
                                   "--checkpoints", str(ckpts)])
    assert isinstance(res.exception, SVSError) and "--out" in str(res.exception)
    res = CliRunner().invoke(app, ["reproduce", "--seed", "3", "--out", str(tmp_path / "o")])
    assert isinstance(res.exception, SVSError) and "training seed" in str(res.exception)
    assert blocker.read_text() == "x" and not (tmp_path / "o").exists()
