"""``svs eval``: numbers equal an independent run of the metrics on the same predictions;
OpenCV baselines score well on an easy pair; bad input is one line and exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from svs_model.cli.main import app
from svs_model.errors import SVSError

REPO = Path(__file__).resolve().parents[1]
SIZE = "320x96"


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory) -> Path:
    """Random-weight tiny checkpoints of the three stages (tiny-vsn, tiny-smn, tiny-e2e)."""
    import torch

    from svs_model.checkpoint import save_checkpoint
    from svs_model.config import get_preset
    from svs_model.networks.svsnet import SVSNet

    root = tmp_path_factory.mktemp("ckpts")
    for i, stage in enumerate(("vsn", "smn", "e2e")):
        torch.manual_seed(i)
        save_checkpoint(root / f"tiny-{stage}", SVSNet(get_preset("tiny")), stage, {"step": 0})
    return root


@pytest.fixture(scope="module")
def synth_kitti2015(tmp_path_factory) -> Path:
    from svs_model.synth.write import write_dataset

    out = tmp_path_factory.mktemp("synth2015")
    write_dataset(out, num=2, seed=10_000_100, size_wh=(320, 96), layout="kitti2015")
    return out


def run_cli(args: list[str]) -> dict | None:
    result = CliRunner().invoke(app, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def test_eval_kitti2015_svs_matches_direct_metrics(ckpts, synth_kitti2015, tmp_path):
    """JSON of ``svs eval --method svs`` == the metrics helper run by hand on the
    pipeline's predictions (depth via the sample camera, D1 via the devkit protocol)."""
    from svs_model.data.kitti_stereo import KittiStereoDataset
    from svs_model.eval.depth_protocol import evaluate_depth_frames
    from svs_model.eval.stereo_protocol import evaluate_stereo_frames
    from svs_model.geometry import disparity_to_depth
    from svs_model.pipeline import load_pipeline

    out = tmp_path / "scores.json"
    res = run_cli(["eval", "--dataset", "kitti2015", "--root", str(synth_kitti2015), "--method", "svs",
                   "--checkpoint", str(ckpts / "tiny-e2e"), "--json", str(out)])
    assert "| svs" in res.stdout and "D1-all" in res.stdout and "1-50 m" in res.stdout
    got = json.loads(out.read_text())

    data = KittiStereoDataset(synth_kitti2015)
    pipe = load_pipeline(str(ckpts / "tiny-e2e"))
    preds, gts, disp_preds, disp_gts = {}, {}, {}, {}
    for i in range(len(data)):
        s = data[i]
        p = pipe.predict(s.left, camera=s.camera)
        cam = s.camera.resized(*s.size_wh)
        preds[s.source_id] = disparity_to_depth(p.disparity_px, cam.fx, cam.baseline_m)
        gts[s.source_id] = np.where(s.valid, disparity_to_depth(s.disparity_px, cam.fx, cam.baseline_m), 0.0)
        disp_preds[s.source_id] = p.disparity_px
        disp_gts[s.source_id] = (s.disparity_px, s.valid & (s.disparity_px > 0), s.obj_map)
    for cap in (80, 50):
        want = evaluate_depth_frames(preds, gts, cap=cap, crop="garg")
        for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "n_frames"):
            assert got[f"cap{cap}"][k] == pytest.approx(want[k], rel=1e-6, abs=1e-9), (cap, k)
    want = evaluate_stereo_frames(disp_preds, disp_gts)
    for k in ("d1_bg", "d1_fg", "d1_all", "epe", "n_pixels"):
        assert got[k] == pytest.approx(want[k], rel=1e-6), k
    assert got["n_frames"] == 2


def test_eval_kitti_raw_velodyne_matches_direct(ckpts, tmp_path):
    """KITTI raw layout (``svs synth`` kitti-raw): depth GT from the Velodyne scan, the
    drive's calibration; equal to evaluate_depth_frames on the same predictions."""
    from svs_model.data.kitti_raw import KittiRawDataset
    from svs_model.eval.depth_protocol import evaluate_depth_frames
    from svs_model.pipeline import load_pipeline
    from svs_model.synth.write import write_dataset

    root = tmp_path / "raw"
    write_dataset(root, num=2, seed=10_000_200, size_wh=(320, 96), layout="kitti-raw")
    out = tmp_path / "raw.json"
    run_cli(["eval", "--dataset", "kitti-eigen", "--root", str(root), "--method", "prob_disp",
             "--checkpoint", str(ckpts / "tiny-vsn"), "--cap", "80", "--json", str(out)])
    got = json.loads(out.read_text())
    assert "cap50" not in got and got["caps"] == [80]

    data = KittiRawDataset(root, root / "eigen_test_files.txt")
    pipe = load_pipeline(str(ckpts / "tiny-vsn"))
    preds, gts = {}, {}
    for i in range(len(data)):
        s = data[i]
        p = pipe.predict(s.left, camera=s.camera, mode="prob_disp")
        preds[s.source_id], gts[s.source_id] = p.depth_m, s.depth_m
    want = evaluate_depth_frames(preds, gts, cap=80, crop="garg")
    for k in ("abs_rel", "rmse", "a1", "n_frames"):
        assert got["cap80"][k] == pytest.approx(want[k], rel=1e-6), k


def test_eval_synth_root_reads_svs_synth_layouts(synth_kitti2015, tmp_path):
    """--dataset synth --root DIR detects the layout ``svs synth`` wrote (same numbers)."""
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    run_cli(["eval", "--dataset", "synth", "--root", str(synth_kitti2015), "--method", "bm", "--json", str(a)])
    run_cli(["eval", "--dataset", "kitti2015", "--root", str(synth_kitti2015), "--method", "bm", "--json", str(b)])
    ja, jb = json.loads(a.read_text()), json.loads(b.read_text())
    for k in ("cap80", "cap50", "d1_bg", "d1_fg", "d1_all", "epe", "n_pixels", "density"):
        assert ja[k] == jb[k], k
    assert ja["n_frames"] == 2 and ja["d1_fg"] is not None


def _write_plane_pair(folder: Path, disparity_px: float = 12.0) -> None:
    """A textured fronto-parallel plane at constant disparity, KITTI 2015 per-frame layout."""
    import cv2

    from svs_model.io_utils import write_image_rgb, write_kitti_disparity

    rng = np.random.default_rng(3)
    h, w = 120, 400
    tex = cv2.resize(rng.integers(0, 255, (h // 2, (w + 64) // 2, 3), dtype=np.uint8), ((w + 64), h),
                     interpolation=cv2.INTER_LINEAR)
    left = tex[:, 32:32 + w]
    right = tex[:, 32 + int(disparity_px):32 + int(disparity_px) + w]  # x_r = x_l - d
    frame = folder / "000000_10"
    write_image_rgb(frame / "image_2.png", left)
    write_image_rgb(frame / "image_3.png", right)
    write_kitti_disparity(frame / "disp_occ_0.png", np.full((h, w), disparity_px, np.float32))


@pytest.mark.parametrize("method", ["bm", "sgbm"])
def test_opencv_baselines_low_d1_on_easy_pair(method, tmp_path):
    _write_plane_pair(tmp_path / "pair")
    out = tmp_path / "o.json"
    run_cli(["eval", "--dataset", "kitti2015", "--root", str(tmp_path / "pair"), "--method", method,
             "--json", str(out)])
    got = json.loads(out.read_text())
    assert got["d1_all"] < 5.0 and got["epe"] < 1.0
    assert 30.0 < got["density"] <= 100.0
    assert got["n_pixels"] == 120 * 400


def test_eval_real_kitti2015_sgbm(real_data, tmp_path):
    """SGBM on the real KITTI 2015 frame: the devkit protocol by hand gives the same D1."""
    from svs_model.data.kitti_stereo import KittiStereoDataset
    from svs_model.eval.baselines import opencv_disparity
    from svs_model.eval.stereo_protocol import evaluate_stereo_frames

    root = real_data / "kitti2015"
    out = tmp_path / "k.json"
    run_cli(["eval", "--dataset", "kitti2015", "--root", str(root), "--method", "sgbm", "--json", str(out)])
    got = json.loads(out.read_text())
    s = KittiStereoDataset(root)[0]
    want = evaluate_stereo_frames({"f": opencv_disparity(s.left, s.right, "sgbm")},
                                  {"f": (s.disparity_px, s.valid, s.obj_map)})
    assert got["d1_all"] == pytest.approx(want["d1_all"], rel=1e-9)
    assert got["density"] == pytest.approx(want["density"], rel=1e-9)
    assert 1.0 < got["d1_all"] < 30.0   # SGBM on KITTI: ~10-15 %
    assert 0.0 < got["cap80"]["abs_rel"] < 0.3


def test_eval_synth_render_cli(ckpts, tmp_path):
    """--dataset synth without --root renders fresh test scenes at --size; bf16 scores
    stay within a fraction of a percent of fp32's."""
    reports = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / f"{precision}.json"
        res = run_cli(["eval", "--dataset", "synth", "--num", "2", "--size", SIZE, "--method", "stereo_gt_right",
                       "--checkpoint", str(ckpts / "tiny-smn"), "--precision", precision, "--json", str(out)])
        assert "0-80 m" in res.stdout and "D1-bg" in res.stdout
        reports[precision] = json.loads(out.read_text())
    assert reports["bf16"]["precision"] == "bf16"
    # compared on disparity: this untrained SMN predicts disparity <= 0 on most pixels,
    # which both precisions score as the same capped depth (80 m)
    a, b = reports["fp32"]["epe"], reports["bf16"]["epe"]
    assert a != b and abs(a - b) < 0.01 * a


def test_precision_names_agree():
    from svs_model import pipeline
    from svs_model.eval import runner as evaluation

    assert tuple(pipeline.PRECISIONS) == evaluation.PRECISIONS


# ------------------------------------------------------------------ bad input

@pytest.mark.parametrize("args, needle", [
    (["--dataset", "kitti2015", "--root", "MISSING", "--method", "bm"], "MISSING"),
    (["--dataset", "kitti2015", "--method", "bm"], "--root"),
    (["--dataset", "nope"], "--dataset"),
    (["--dataset", "synth", "--cap", "70"], "--cap"),
    (["--dataset", "synth", "--seed", "5"], "training seed"),
    (["--dataset", "synth", "--size", "big"], "--size"),
    (["--dataset", "synth", "--precision", "fp16"], "--precision"),
])
def test_eval_bad_options(args, needle, tmp_path):
    args = [a.replace("MISSING", str(tmp_path / "missing")) for a in args]
    result = CliRunner().invoke(app, ["eval", *args])
    assert isinstance(result.exception, SVSError), result.output
    assert needle.replace("MISSING", str(tmp_path / "missing")) in str(result.exception)


def test_eval_malformed_kitti_folder_names_what_is_missing(tmp_path):
    (tmp_path / "k" / "training" / "image_2").mkdir(parents=True)
    result = CliRunner().invoke(app, ["eval", "--dataset", "kitti2015", "--root", str(tmp_path / "k"),
                                      "--method", "bm"])
    assert isinstance(result.exception, SVSError)
    assert str(tmp_path / "k") in str(result.exception)


def test_eval_wrong_stage_and_preset(ckpts, tmp_path):
    result = CliRunner().invoke(app, ["eval", "--num", "1", "--size", SIZE, "--method", "svs",
                                      "--checkpoint", str(ckpts / "tiny-vsn")])
    assert isinstance(result.exception, SVSError) and "'vsn'" in str(result.exception)
    result = CliRunner().invoke(app, ["eval", "--num", "1", "--size", SIZE, "--method", "stereo_gt_right",
                                      "--checkpoint", str(ckpts / "tiny-vsn")])
    assert isinstance(result.exception, SVSError) and "smn" in str(result.exception)
    # a checkpoint of another preset
    import shutil

    other = tmp_path / "other"
    shutil.copytree(ckpts / "tiny-e2e", other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["preset"] = "paper"
    (other / "config.json").write_text(json.dumps(cfg))
    result = CliRunner().invoke(app, ["eval", "--num", "1", "--size", SIZE, "--checkpoint", str(other)])
    assert isinstance(result.exception, SVSError) and "paper" in str(result.exception)


def test_eval_unwritable_json_exit_2_nothing_written(tmp_path):
    """Subprocess: exit code 2 and a single ``error:`` line; the bad path fails before work."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _write_plane_pair(tmp_path / "pair")
    proc = subprocess.run([sys.executable, "-m", "svs_model.cli.main", "eval", "--dataset", "kitti2015",
                           "--root", str(tmp_path / "pair"), "--method", "bm", "--json",
                           str(blocker / "out.json")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "--json" in lines[0]
    assert proc.stdout == ""
    assert blocker.read_text() == "x"
