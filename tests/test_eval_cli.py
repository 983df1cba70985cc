"""`svs eval-depth` / `svs eval-stereo` end to end in tmp_path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from svs_model.cli.main import app
from svs_model.eval.depth_protocol import evaluate_depth_frames
from svs_model.eval.stereo_protocol import evaluate_stereo_frames
from svs_model.io_utils import write_kitti_disparity

SVS = Path(sys.executable).with_name("svs")
DEPTH_KEYS = {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "n_frames"}
STEREO_KEYS = {"d1_bg", "d1_fg", "d1_all", "epe", "n_pixels", "density"}


def run_svs(*args: str) -> subprocess.CompletedProcess:
    cmd = [str(SVS)] if SVS.exists() else [sys.executable, "-m", "svs_model.cli.main"]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, timeout=60)


def assert_one_line_error(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for f in fragments:
        assert f in lines[0]


# ------------------------------------------------------------------ depth


@pytest.fixture
def depth_npz(tmp_path, rng):
    gts, preds = {}, {}
    for i in range(3):
        gt = rng.uniform(0.5, 90, (40, 60)).astype(np.float32)
        gt[rng.random(gt.shape) < 0.5] = 0  # sparse, like Velodyne
        gts[f"{i:06d}"] = gt
        preds[f"{i:06d}"] = (rng.uniform(1, 80, (20, 30))).astype(np.float32)  # other size
    np.savez(tmp_path / "gt.npz", **gts)
    np.savez(tmp_path / "pred.npz", **preds)
    return tmp_path / "pred.npz", tmp_path / "gt.npz", preds, gts


@pytest.mark.parametrize("cap, crop", [(80, "garg"), (50, "eigen"), (80, "none")])
def test_eval_depth_matches_library(depth_npz, tmp_path, cap, crop):
    pred, gt, preds, gts = depth_npz
    out = tmp_path / "out" / "depth.json"
    res = CliRunner().invoke(app, ["eval-depth", "--pred", str(pred), "--gt", str(gt),
                                   "--cap", str(cap), "--crop", crop, "--json", str(out)])
    assert res.exit_code == 0, res.output
    payload = json.loads(out.read_text())
    assert set(payload) == DEPTH_KEYS | {"resized_frames", "gt_depth", "zero_disparity"}
    assert payload.pop("zero_disparity").startswith("disparity <= 0 -> depth +inf")
    assert payload.pop("gt_depth") == "as given (--gt)"
    # the fixture's predictions are half the GT's size: the JSON says which were resized
    assert payload.pop("resized_frames") == sorted(preds)
    expect = evaluate_depth_frames(preds, gts, cap=cap, crop=crop)
    assert payload == pytest.approx(expect)
    assert payload["n_frames"] == 3
    assert "| AbsRel |" in res.output and f"{expect['abs_rel']:.4f}" in res.output


def test_eval_depth_bad_input_exit_2(depth_npz, tmp_path):
    pred, gt, preds, gts = depth_npz
    fewer = dict(preds)
    del fewer["000001"]
    np.savez(tmp_path / "fewer.npz", **fewer)
    assert_one_line_error(run_svs("eval-depth", "--pred", tmp_path / "fewer.npz", "--gt", gt),
                          "000001")
    nan = dict(preds)
    nan["000002"] = nan["000002"].copy()
    nan["000002"][0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **nan)
    assert_one_line_error(run_svs("eval-depth", "--pred", tmp_path / "nan.npz", "--gt", gt),
                          "000002", "NaN")
    np.savez(tmp_path / "obj.npz", **{k: np.array([None, 1], dtype=object) for k in preds})
    assert_one_line_error(run_svs("eval-depth", "--pred", tmp_path / "obj.npz", "--gt", gt),
                          "obj.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert_one_line_error(run_svs("eval-depth", "--pred", tmp_path / "junk.npz", "--gt", gt),
                          "junk.npz")
    assert_one_line_error(run_svs("eval-depth", "--pred", tmp_path / "nope.npz", "--gt", gt),
                          "nope.npz")
    three_d = {k: v[None] for k, v in preds.items()}
    np.savez(tmp_path / "3d.npz", **three_d)
    assert_one_line_error(run_svs("eval-depth", "--pred", tmp_path / "3d.npz", "--gt", gt),
                          "shape")
    assert_one_line_error(run_svs("eval-depth", "--pred", pred, "--gt", gt, "--cap", "70"),
                          "--cap")
    assert_one_line_error(run_svs("eval-depth", "--pred", pred, "--gt", gt, "--crop", "x"),
                          "--crop")


# ------------------------------------------------------------------ stereo


def _write_kitti_gt(root: Path, frames: dict, layout: str) -> None:
    for fid, (disp, _valid, obj) in frames.items():
        if layout == "standard":
            write_kitti_disparity(root / "disp_occ_0" / f"{fid}.png", disp)
            if obj is not None:
                (root / "obj_map").mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(root / "obj_map" / f"{fid}.png"), obj)
        elif layout == "kitti2012":
            write_kitti_disparity(root / "training" / "disp_occ" / f"{fid}.png", disp)
        else:  # per-frame
            write_kitti_disparity(root / fid / "disp_occ_0.png", disp)
            if obj is not None:
                cv2.imwrite(str(root / fid / "obj_map.png"), obj)


@pytest.fixture
def stereo_frames(rng):
    """GT at multiples of 1/256 px (exact in PNG) and predictions with holes."""
    gts, preds = {}, {}
    for i in range(2):
        fid = f"{i:06d}_10"
        disp = np.round(rng.uniform(1, 60, (30, 50)) * 256) / 256
        disp[rng.random(disp.shape) < 0.3] = 0
        obj = (rng.random(disp.shape) < 0.3).astype(np.uint8)
        gts[fid] = (disp.astype(np.float32), disp > 0, obj)
        pred = np.round((disp + rng.normal(0, 4, disp.shape)).clip(0.5, None) * 256) / 256
        pred[rng.random(disp.shape) < 0.2] = -1
        preds[fid] = pred.astype(np.float32)
    return preds, gts


@pytest.mark.parametrize("layout", ["standard", "per-frame", "kitti2012"])
@pytest.mark.parametrize("fmt", ["png", "npy"])
def test_eval_stereo_matches_library(tmp_path, stereo_frames, layout, fmt):
    preds, gts = stereo_frames
    if layout == "kitti2012":
        gts = {k: (d, v, None) for k, (d, v, _o) in gts.items()}
    _write_kitti_gt(tmp_path / "gt", gts, layout)
    for fid, p in preds.items():
        if fmt == "png":
            write_kitti_disparity(tmp_path / "pred" / f"{fid}.png", p)  # -1 -> 0 = none
        else:
            (tmp_path / "pred").mkdir(exist_ok=True)
            np.save(tmp_path / "pred" / f"{fid}.npy", p)
    out = tmp_path / "stereo.json"
    res = CliRunner().invoke(app, ["eval-stereo", "--pred", str(tmp_path / "pred"),
                                   "--gt", str(tmp_path / "gt"), "--json", str(out)])
    assert res.exit_code == 0, res.output
    payload = json.loads(out.read_text())
    assert set(payload) == STEREO_KEYS | {"units"} and payload["units"]["d1_all"] == "percent"
    expect = evaluate_stereo_frames(preds, gts)
    for k in STEREO_KEYS:
        assert payload[k] == pytest.approx(expect[k]), k
    assert payload["n_pixels"] == sum(int(v.sum()) for _d, v, _o in gts.values())
    assert (payload["d1_bg"] is None) == (layout == "kitti2012")
    assert 0 < payload["d1_all"] < 100 and 70 < payload["density"] < 90
    assert "| D1-bg % |" in res.output


def test_eval_stereo_bad_input_exit_2(tmp_path, stereo_frames):
    preds, gts = stereo_frames
    _write_kitti_gt(tmp_path / "gt", gts, "standard")
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    fid0, fid1 = sorted(preds)
    np.save(pred_dir / f"{fid0}.npy", preds[fid0])
    assert_one_line_error(run_svs("eval-stereo", "--pred", pred_dir, "--gt", tmp_path / "gt"),
                          fid1)
    np.save(pred_dir / f"{fid1}.npy", preds[fid1][:, :-2])
    assert_one_line_error(run_svs("eval-stereo", "--pred", pred_dir, "--gt", tmp_path / "gt"),
                          fid1)
    bad = preds[fid1].copy()
    bad[3, 3] = np.inf
    np.save(pred_dir / f"{fid1}.npy", bad)
    assert_one_line_error(run_svs("eval-stereo", "--pred", pred_dir, "--gt", tmp_path / "gt"),
                          "NaN or inf")
    np.save(pred_dir / f"{fid1}.npy", preds[fid1])
    write_kitti_disparity(pred_dir / f"{fid1}.png", preds[fid1])
    assert_one_line_error(run_svs("eval-stereo", "--pred", pred_dir, "--gt", tmp_path / "gt"),
                          "both")
    assert_one_line_error(run_svs("eval-stereo", "--pred", tmp_path / "none", "--gt",
                                  tmp_path / "gt"), "none")
    (pred_dir / f"{fid1}.png").unlink()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(run_svs("eval-stereo", "--pred", pred_dir, "--gt", empty),
                          "no KITTI ground truth")


def test_eval_stereo_real_kitti2015_sgbm(tmp_path, real_data):
    from svs_model.eval.baselines import opencv_disparity
    from svs_model.io_utils import read_image_rgb

    frame = real_data / "kitti2015" / "000000_10"
    if not frame.is_dir():
        pytest.skip(f"{frame} not found")
    disp = opencv_disparity(read_image_rgb(frame / "image_2.png"),
                            read_image_rgb(frame / "image_3.png"), "sgbm")
    write_kitti_disparity(tmp_path / "pred" / "000000_10.png", disp)
    out = tmp_path / "r.json"
    res = CliRunner().invoke(app, ["eval-stereo", "--pred", str(tmp_path / "pred"),
                                   "--gt", str(real_data / "kitti2015"), "--json", str(out)])
    assert res.exit_code == 0, res.output
    payload = json.loads(out.read_text())
    assert 3.0 < payload["d1_all"] < 25.0 and payload["d1_bg"] is None


@pytest.mark.parametrize(("args", "fragments"), [
    (("eval-depth", "--cap", "abc"), ("--cap", "valid integer", "svs eval-depth --help")),
    (("eval-depth", "--no-such-option"), ("No such option", "--no-such-option")),
    (("predict",), ("Missing argument",)),
    (("no-such-command",), ("No such command",)),
])
def test_parser_errors_are_one_line_exit_2(args, fragments):
    """The option parser's own errors read like ours: one ``error:`` line, exit code 2."""
    assert_one_line_error(run_svs(*args), *fragments)


def test_help_exits_0_and_no_arguments_show_help():
    assert run_svs("--help").returncode == 0
    proc = run_svs()
    assert proc.returncode == 2 and "Usage: svs" in proc.stdout
