"""``svs predict``: every output file written and readable; one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from svs_model.checkpoint import save_checkpoint
from svs_model.cli.main import app
from svs_model.config import get_preset
from svs_model.errors import SVSError
from svs_model.io_utils import load_npy, read_image_rgb, write_image_rgb
from svs_model.networks import SVSNet

SVS = Path(sys.executable).parent / "svs"
H, W = 120, 400


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    torch.manual_seed(0)
    model = SVSNet(get_preset("tiny"))
    with torch.no_grad():
        model.smn.predicts[-1].bias.fill_(4.0)  # positive disparity everywhere -> finite depth
    ckpt = save_checkpoint(root / "ck", model, "e2e")
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    write_image_rgb(root / "frame.png", left)
    write_image_rgb(root / "frame_r.png", np.roll(left, -4, axis=1))
    return root, ckpt


def run(args: list[str]):
    return CliRunner().invoke(app, ["predict", *args])


def test_writes_every_output_and_defaults_to_kitti_intrinsics(setup):
    root, ckpt = setup
    out = root / "out"
    result = run([str(root / "frame.png"), "--checkpoint", str(ckpt), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "KITTI's field of view" in result.output
    disp = load_npy(out / "frame_disparity.npy")
    assert disp.shape == (H, W) and disp.dtype == np.float32 and (disp > 0).all()
    depth = load_npy(out / "frame_depth.npy")
    from svs_model.canonical import assumed_camera

    cam = assumed_camera(W, H)  # KITTI's focal per image width, square pixels
    assert cam.fx == cam.fy == pytest.approx(721.5377 * W / 1242)
    np.testing.assert_allclose(depth, cam.fx * cam.baseline_m / disp, rtol=1e-5)
    prob = load_npy(out / "frame_prob_volume.npy")
    assert prob.shape == (33, 96, 320) and prob.dtype == np.float16
    np.testing.assert_allclose(prob.astype(np.float32).sum(0), 1.0, atol=0.02)
    assert load_npy(out / "frame_prob_disparity.npy").shape == (96, 320)
    assert read_image_rgb(out / "frame_right_view.png").shape == (96, 320, 3)
    assert read_image_rgb(out / "frame_disparity.png").shape == (H, W, 3)
    assert not list(out.glob(".*"))  # no temp files left


def test_explicit_intrinsics_and_stereo_gt_right(setup):
    root, ckpt = setup
    out = root / "out_gt"
    result = run([str(root / "frame.png"), "--right", str(root / "frame_r.png"), "--mode", "stereo_gt_right",
                  "--checkpoint", str(ckpt), "--out", str(out),
                  "--fx", "500", "--fy", "500", "--cx", "200", "--cy", "60", "--baseline", "0.2"])
    assert result.exit_code == 0, result.output
    assert "KITTI" not in result.output
    disp, depth = load_npy(out / "frame_disparity.npy"), load_npy(out / "frame_depth.npy")
    np.testing.assert_allclose(depth, 100.0 / disp, rtol=1e-5)
    np.testing.assert_array_equal(read_image_rgb(out / "frame_right_view.png").shape, (96, 320, 3))


def test_bf16_precision_writes_the_same_outputs_close_to_fp32(setup):
    root, ckpt = setup
    outs = {}
    for precision in ("fp32", "bf16"):
        out = root / f"out_{precision}"
        result = run([str(root / "frame.png"), "--checkpoint", str(ckpt), "--out", str(out),
                      "--precision", precision])
        assert result.exit_code == 0, result.output
        outs[precision] = load_npy(out / "frame_disparity.npy")
    a, b = outs["fp32"], outs["bf16"]
    assert b.shape == a.shape == (H, W) and b.dtype == np.float32
    assert not np.array_equal(a, b)  # bf16 really ran
    assert np.abs(a - b).mean() < 0.02 * a.mean()


def test_calib_file_gives_the_camera(setup):
    import json

    from svs_model.camera import Camera

    root, ckpt = setup
    cam = Camera(fx=1000.0, fy=1000.0, cx=400.0, cy=120.0, baseline_m=0.3, width=2 * W, height=2 * H)
    (root / "camera.json").write_text(json.dumps(cam.to_dict()))
    out = root / "out_calib"
    result = run([str(root / "frame.png"), "--checkpoint", str(ckpt), "--out", str(out),
                  "--calib", str(root / "camera.json")])
    assert result.exit_code == 0, result.output
    disp, depth = load_npy(out / "frame_disparity.npy"), load_npy(out / "frame_depth.npy")
    np.testing.assert_allclose(depth, 500.0 * 0.3 / disp, rtol=1e-5)  # fx scaled to the image


@pytest.mark.parametrize(("extra", "message"), [
    (["--mode", "stereo_gt_right"], "needs one --right per image"),
    (["--fx", "500"], "must be given together"),
    (["--mode", "mono"], "--mode must be one of"),
    (["--precision", "fp16"], "--precision: unknown value 'fp16'"),
])
def test_bad_options_raise_one_line_errors(setup, extra, message):
    root, ckpt = setup
    result = run([str(root / "frame.png"), "--checkpoint", str(ckpt), "--out", str(root / "o"), *extra])
    assert isinstance(result.exception, SVSError) and message in str(result.exception)


def test_missing_checkpoint_and_bad_image_exit_2_with_one_line(setup):
    root, _ = setup
    bad = root / "broken.png"
    bad.write_bytes(b"not a png")
    for args, message in (
        ([str(root / "frame.png"), "--checkpoint", "no-such-ckpt"], "pip install -e"),
        ([str(bad), "--checkpoint", "no-such-ckpt"], "cannot decode image"),
    ):
        proc = subprocess.run([str(SVS), "predict", *args, "--out", str(root / "o2")],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
