"""Issue 12 (hardening): bad input through the console script gives exactly one
``error:`` line on stderr, exit 2, no traceback and no output file; option values are
checked before torch is imported (a fake ``torch`` that refuses to import proves it).

The training cases (signals, time-based checkpoints) live in tests/test_train.py, the
``svs log --serve`` signal cases in tests/test_viz_rerun.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from svs_model.errors import SVSError

SVS = Path(sys.executable).with_name("svs")
pytestmark = pytest.mark.skipif(not SVS.is_file(), reason="console script `svs` not installed")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """The bad (and one good) inputs of the table, written once."""
    d = tmp_path_factory.mktemp("bad_input")
    rng = np.random.default_rng(0)
    cv2.imwrite(str(d / "ok.png"), rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    cv2.imwrite(str(d / "tiny.png"), np.zeros((1, 1, 3), np.uint8))
    # 20000 x 20000: a few hundred KB on disk, 1.2 GB decoded (the pixel limit's case)
    cv2.imwrite(str(d / "huge.png"), np.zeros((20000, 20000), np.uint8))
    cv2.imwrite(str(d / "float.tiff"), rng.random((64, 96, 3)).astype(np.float32))
    (d / "empty").mkdir()
    p = "7.2e+02 0 6.1e+02 0 0 7.2e+02 1.7e+02 0 0 0 1 0"
    p3 = "7.2e+02 0 6.1e+02 -3.8e+02 0 7.2e+02 1.7e+02 0 0 0 1 0"
    rect = "R_rect_00: 1 0 0 0 1 0 0 0 1\n"
    _write(d / "kitti_size0.txt", f"S_rect_02: 0 0\nP_rect_02: {p}\nP_rect_03: {p3}\n{rect}")
    _write(d / "kitti_nan.txt", f"S_rect_02: 1242 375\nP_rect_02: nan {p.split(' ', 1)[1]}\nP_rect_03: {p3}\n{rect}")
    mb = "cam0=[700 0 300; 0 700 200; 0 0 1]\ndoffs=0\nbaseline={b}\nwidth={w}\nheight=500\nndisp=100\n"
    _write(d / "mb_width0.txt", mb.format(b=100, w=0))
    _write(d / "mb_widthinf.txt", mb.format(b=100, w="inf"))
    _write(d / "mb_baseline0.txt", mb.format(b=0, w=600))
    cam = {"fx": 700.0, "fy": 700.0, "cx": 48.0, "cy": 32.0, "baseline_m": 0.0, "width": 96, "height": 64}
    _write(d / "camera.json", json.dumps(cam))
    # a checkpoint whose config.json lost its VSN section
    from svs_model.checkpoint import SHIPPED_DIR

    bad = d / "bad_ckpt"
    bad.mkdir()
    info = json.loads((SHIPPED_DIR / "tiny-e2e" / "config.json").read_text())
    del info["config"]["vsn"]
    _write(bad / "config.json", json.dumps(info))
    (bad / "model.safetensors").write_bytes((SHIPPED_DIR / "tiny-e2e" / "model.safetensors").read_bytes())
    # a torch that refuses to import: a command that reports its bad option with it on the
    # path checked the option before importing torch (issue 12, case 15)
    fake = d / "fake_torch" / "torch"
    fake.mkdir(parents=True)
    _write(fake / "__init__.py", "raise ImportError('torch was imported before the options were checked')\n")
    return d


def run_svs(args: list[str], cwd: Path, fake_torch: Path | None = None, timeout: float = 120,
            env: dict | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    if fake_torch is not None:
        env["PYTHONPATH"] = f"{fake_torch}{os.pathsep}{env.get('PYTHONPATH', '')}"
    return subprocess.run([str(SVS), *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def assert_one_error_line(r: subprocess.CompletedProcess, message: str) -> None:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-2000:]
    assert message in lines[0], lines[0]


# (case, args, the message's gist, checked before torch is imported)
CASES = [
    # 1: training checkpoints
    ("1 ckpt-every 0", ["train", "smn", "--out", "o", "--ckpt-every", "0"], "--ckpt-every must be >= 1", True),
    ("1 ckpt-minutes nan", ["train", "smn", "--out", "o", "--ckpt-minutes", "nan"],
     "--ckpt-minutes must be a finite number", True),
    ("1 ckpt-minutes -1", ["train", "smn", "--out", "o", "--ckpt-minutes", "-1"],
     "--ckpt-minutes must be a finite number", True),
    # 4: pixel limit, from the header
    ("4 huge png", ["predict", "{d}/huge.png", "--out", "o"], "above the 50 MP limit", True),
    # 5: calibration sizes
    ("5 S_rect 0 0", ["predict", "{d}/ok.png", "--out", "o", "--calib", "{d}/kitti_size0.txt"],
     "'S_rect_02' must be a positive image size", True),
    ("5 middlebury width=0", ["predict", "{d}/ok.png", "--out", "o", "--calib", "{d}/mb_width0.txt"],
     "'width' must be a finite positive whole number", True),
    ("5 middlebury width=inf", ["predict", "{d}/ok.png", "--out", "o", "--calib", "{d}/mb_widthinf.txt"],
     "'width' must be a finite positive whole number", True),
    # 6: ports
    ("6 view port 70000", ["view", "{d}/ok.png", "--port", "70000"], "--port: expected a port number 1-65535", True),
    ("6 view port -1", ["view", "{d}/ok.png", "--port", "-1"], "--port: expected a port number 1-65535", True),
    ("6 log web-port 70000", ["log", "{d}/ok.png", "--serve", "--web-port", "70000"],
     "--web-port: expected a port number 1-65535", True),
    ("6 log grpc-port 0", ["log", "{d}/ok.png", "--serve", "--grpc-port", "0"],
     "--grpc-port: expected a port number 1-65535", True),
    ("6 demo port 70000", ["demo", "--port", "70000"], "--port: expected a port number 1-65535", True),
    # 7: an output folder no file can be made in
    ("7 export /proc", ["export", "{d}/ok.png", "--out", "/proc/x.ply"], "not writable", True),
    # 8 and 10: voxel size
    ("8 voxel 1e-12", ["export", "{d}/ok.png", "--out", "x.ply", "--voxel", "1e-12"], "--voxel: 1e-12 m is too small",
     True),
    ("10 voxel nan", ["export", "{d}/ok.png", "--out", "x.ply", "--voxel", "nan"], "--voxel: expected a finite number",
     True),
    ("10 voxel -1", ["export", "{d}/ok.png", "--out", "x.ply", "--voxel", "-1"], "--voxel: must be >= 0", True),
    # 9: a VSN-only checkpoint for the modes that need the SMN
    ("9 predict tiny-vsn", ["predict", "{d}/ok.png", "--out", "o", "--checkpoint", "tiny-vsn"],
     "--mode svs needs trained vsn+smn weights (tiny-vsn is stage 'vsn'): give an e2e checkpoint, "
     "or --mode prob_disp", False),
    ("9 predict stereo tiny-vsn", ["predict", "{d}/ok.png", "--out", "o", "--checkpoint", "tiny-vsn", "--mode",
                                   "stereo_gt_right", "--right", "{d}/ok.png"],
     "--mode stereo_gt_right needs trained smn weights", False),
    ("9 export tiny-vsn", ["export", "{d}/ok.png", "--out", "x.ply", "--checkpoint", "tiny-vsn"],
     "svs needs trained vsn+smn weights (tiny-vsn is stage 'vsn')", False),
    # 10: camera numbers and float options
    ("10 fx nan", ["predict", "{d}/ok.png", "--out", "o", "--fx", "nan", "--baseline", "0.5"],
     "--fx: expected a finite number", True),
    ("10 baseline 0", ["predict", "{d}/ok.png", "--out", "o", "--fx", "700", "--baseline", "0"],
     "--baseline: must be > 0", True),
    ("10 cy inf", ["view", "{d}/ok.png", "--fx", "700", "--baseline", "0.5", "--cy", "inf"],
     "--cy: expected a finite number", True),
    ("10 depth-cap nan", ["export", "{d}/ok.png", "--out", "x.ply", "--depth-cap", "nan"],
     "--depth-cap: expected a finite number", True),
    ("10 depth-cap 0", ["log", "{d}/ok.png", "--rrd", "x.rrd", "--depth-cap", "0"], "--depth-cap: must be > 0", True),
    ("10 lr nan", ["train", "smn", "--out", "o", "--lr", "nan"], "--lr must be > 0", True),
    ("10 calib NaN focal", ["predict", "{d}/ok.png", "--out", "o", "--calib", "{d}/kitti_nan.txt"],
     "focal length must be finite and positive", True),
    ("10 calib baseline 0", ["predict", "{d}/ok.png", "--out", "o", "--calib", "{d}/mb_baseline0.txt"],
     "baseline_m must be a finite positive number", True),
    ("10 camera.json baseline 0", ["predict", "{d}/ok.png", "--out", "o", "--calib", "{d}/camera.json"],
     "baseline_m must be a finite positive number", True),
    # 11: the two rerun ports
    ("11 same ports", ["log", "{d}/ok.png", "--serve", "--web-port", "9123", "--grpc-port", "9123"],
     "--web-port and --grpc-port must differ", True),
    # 12: float TIFF input
    ("12 float tiff", ["predict", "{d}/float.tiff", "--out", "o"], "float32 pixels; expected an 8- or 16-bit image",
     True),
    # 13: messages that say what was expected and name the file
    ("13 eval-depth png", ["eval-depth", "--pred", "{d}/ok.png", "--gt", "{d}/ok.png"],
     "ok.png: not an .npz archive", True),
    ("13 malformed config", ["predict", "{d}/ok.png", "--out", "o", "--checkpoint", "{d}/bad_ckpt"],
     "bad_ckpt/config.json: model config is malformed ('vsn')", False),
    ("13 1x1 image", ["predict", "{d}/tiny.png", "--out", "o"], "tiny.png: image is 1x1", False),
    ("13 folder without images", ["predict", "{d}/empty", "--out", "o"], "empty: no images found", True),
    # 15: a bad choice is reported before the model runs
    ("15 colour", ["export", "{d}/ok.png", "--out", "x.ply", "--colour", "pink"], "--colour: unknown value 'pink'",
     True),
    ("15 precision", ["predict", "{d}/ok.png", "--out", "o", "--precision", "fp8"],
     "--precision: unknown value 'fp8'; choose one of fp32, bf16", True),
    # the model options are the same on every command that runs the model (issue 13, item 10)
    ("15 view precision", ["view", "{d}/ok.png", "--precision", "bogus"],
     "--precision: unknown value 'bogus'; choose one of fp32, bf16", True),
    ("15 log precision", ["log", "{d}/ok.png", "--rrd", "x.rrd", "--precision", "bogus"],
     "--precision: unknown value 'bogus'; choose one of fp32, bf16", True),
    ("15 export precision", ["export", "{d}/ok.png", "--out", "x.ply", "--precision", "bogus"],
     "--precision: unknown value 'bogus'; choose one of fp32, bf16", True),
    ("15 demo precision", ["demo", "--no-serve", "--precision", "bogus"],
     "--precision: unknown value 'bogus'; choose one of fp32, bf16", True),
    ("15 eval precision", ["eval", "--precision", "bogus"],
     "--precision: unknown value 'bogus'; choose one of fp32, bf16", True),
    ("15 view device", ["view", "{d}/ok.png", "--device", "gpu"], "--device: unknown device 'gpu'", True),
    ("15 log device", ["log", "{d}/ok.png", "--rrd", "x.rrd", "--device", "gpu"],
     "--device: unknown device 'gpu'", True),
    ("15 export device", ["export", "{d}/ok.png", "--out", "x.ply", "--device", "gpu"],
     "--device: unknown device 'gpu'", True),
    ("15 demo device", ["demo", "--no-serve", "--device", "gpu"], "--device: unknown device 'gpu'", True),
    ("15 export bf16 onnxruntime", ["export", "{d}/ok.png", "--out", "x.ply", "--precision", "bf16",
                                    "--backend", "onnxruntime"],
     "--precision bf16 is not available with --backend onnxruntime", True),
    ("15 view cuda onnxruntime", ["view", "{d}/ok.png", "--device", "cuda", "--backend", "onnxruntime"],
     "--backend onnxruntime runs on the CPU", True),
    ("10 export fx alone", ["export", "{d}/ok.png", "--out", "x.ply", "--fx", "700"],
     "--fx and --baseline must be given together", True),
    ("10 demo fx alone", ["demo", "--fx", "700"], "--fx and --baseline must be given together", True),
    ("10 demo no-serve camera", ["demo", "--no-serve", "--fx", "700", "--baseline", "0.5"],
     "set the camera of images uploaded to the viewer; --no-serve starts none", True),
    ("15 predict device", ["predict", "{d}/ok.png", "--out", "o", "--device", "bogus"],
     "--device: unknown device 'bogus'", True),
    ("15 eval device", ["eval", "--device", "gpu"], "--device: unknown device 'gpu'", True),
    ("15 train device", ["train", "vsn", "--out", "o", "--device", "tpu"], "unknown --device 'tpu'", True),
    ("15 eval method", ["eval", "--method", "bogus"], "--method: unknown value 'bogus'", True),
    ("15 synth size", ["synth", "--out", "s", "--size", "1x1"], "synth width", True),
]


@pytest.mark.parametrize("case, args, message, before_torch", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_error_line(inputs, tmp_path, case, args, message, before_torch):
    args = [a.replace("{d}", str(inputs)) for a in args]
    r = run_svs(args, tmp_path, fake_torch=inputs / "fake_torch" if before_torch else None)
    assert_one_error_line(r, message)
    assert list(tmp_path.iterdir()) == [], "a failed command left output behind"


def test_pixel_limit_is_overridable(inputs, tmp_path):
    """SVS_MAX_IMAGE_PIXELS lowers (or raises) the limit; a bad value is one line too."""
    r = run_svs(["predict", str(inputs / "ok.png"), "--out", "o", "--precision", "fp8"], tmp_path,
                env={"SVS_MAX_IMAGE_PIXELS": "1000"}, fake_torch=inputs / "fake_torch")
    assert_one_error_line(r, "--precision")  # options first: the image is read later
    r = run_svs(["predict", str(inputs / "ok.png"), "--out", "o"], tmp_path,
                env={"SVS_MAX_IMAGE_PIXELS": "1000"}, fake_torch=inputs / "fake_torch")
    assert_one_error_line(r, "ok.png: image is 96x64 (0 MP), above the 0.001 MP limit")
    r = run_svs(["predict", str(inputs / "ok.png"), "--out", "o"], tmp_path,
                env={"SVS_MAX_IMAGE_PIXELS": "lots"}, fake_torch=inputs / "fake_torch")
    assert_one_error_line(r, "$SVS_MAX_IMAGE_PIXELS: expected a number of pixels")


def test_pixel_limit_reads_the_header_only(inputs, monkeypatch):
    """The 20000x20000 PNG is refused without being decoded (cv2 never sees it)."""
    import svs_model.io_utils as io

    def no_decode(*_a, **_k):
        raise AssertionError("decoded")

    monkeypatch.setattr(io.cv2, "imdecode", no_decode)
    assert io.image_header_size(inputs / "huge.png") == (20000, 20000)
    with pytest.raises(SVSError, match="above the 50 MP limit"):
        io.read_image_rgb(inputs / "huge.png")
    monkeypatch.setenv(io.MAX_PIXELS_ENV, str(20000 * 20000))
    with pytest.raises(AssertionError, match="decoded"):  # allowed now: decoding starts
        io.read_image_rgb(inputs / "huge.png")


def test_non_loopback_host_warns(inputs, tmp_path):
    """--host 0.0.0.0: one warning line that the viewer is open to the network, unauthenticated."""
    r = run_svs(["view", str(inputs / "ok.png"), "--host", "0.0.0.0", "--port", "70000"], tmp_path,
                fake_torch=inputs / "fake_torch")
    assert r.returncode == 2 and "Traceback" not in r.stderr  # the port is checked first
    r = run_svs(["view", str(inputs / "ok.png"), "--host", "0.0.0.0", "--checkpoint", "nope"], tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert lines[0].startswith("warning: --host 0.0.0.0 makes the viewer reachable from the network"), lines
    assert "no authentication" in lines[0] and lines[-1].startswith("error: checkpoint 'nope' not found")
    assert sum(ln.startswith("warning:") for ln in lines) == 1  # loopback hosts: test_check_host


@pytest.mark.parametrize("host, warns", [("127.0.0.1", False), ("localhost", False), ("::1", False),
                                         ("127.0.0.2", False), ("0.0.0.0", True), ("192.168.1.20", True),
                                         ("::", True), ("example.org", True)])
def test_check_host(capsys, host, warns):
    from svs_model.cli.options import check_host

    assert check_host(host) == host
    err = capsys.readouterr().err
    assert (err.startswith("warning: ") and err.count("\n") == 1) if warns else err == ""


def test_eval_depth_says_it_resized(tmp_path):
    """Case 12: a prediction of another size than its GT: one warning line, and the JSON."""
    rng = np.random.default_rng(0)
    gts = {"a": rng.uniform(1, 50, (40, 60)).astype(np.float32), "b": rng.uniform(1, 50, (40, 60)).astype(np.float32)}
    preds = {"a": rng.uniform(1, 50, (20, 30)).astype(np.float32), "b": rng.uniform(1, 50, (40, 60)).astype(np.float32)}
    np.savez(tmp_path / "gt.npz", **gts)
    np.savez(tmp_path / "pred.npz", **preds)
    r = run_svs(["eval-depth", "--pred", "pred.npz", "--gt", "gt.npz", "--json", "m.json"], tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: 1 of 2 predictions differ in size"), lines
    assert "'a': 30x20 vs 60x40" in lines[0]
    assert json.loads((tmp_path / "m.json").read_text())["resized_frames"] == ["a"]


def test_pfm_with_a_nan_scale_is_refused(tmp_path):
    from svs_model.io_utils import read_pfm

    for scale in (b"nan", b"inf", b"-inf"):
        path = tmp_path / "d.pfm"
        path.write_bytes(b"Pf\n2 2\n" + scale + b"\n" + np.ones(4, "<f4").tobytes())
        with pytest.raises(SVSError, match="malformed PFM \\(scale is"):
            read_pfm(path)


def test_voxel_too_small_for_the_cloud_is_an_svserror():
    """Case 8's backstop: a voxel above the CLI's floor can still be too small for a huge
    cloud; open3d would throw a RuntimeError, this says which option to change."""
    from svs_viz.export import Cloud, voxel_downsample

    pts = np.array([[0, 0, 1], [5000, 0, 1]], np.float32)
    cloud = Cloud(pts, np.zeros((2, 3), np.uint8), np.arange(2))
    with pytest.raises(SVSError, match="--voxel: 1e-06 m is too small for a cloud 5e\\+03 m across"):
        voxel_downsample(cloud, 1e-6)
    with pytest.raises(SVSError, match="finite"):
        voxel_downsample(cloud, float("nan"))
    assert len(voxel_downsample(cloud, 1.0)) == 2


def test_predict_expands_a_folder(inputs, tmp_path):
    """Case 13: a folder argument stands for its images (the error names the image, not 'image
    not found' for the folder)."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "a.png").write_bytes((inputs / "tiny.png").read_bytes())
    r = run_svs(["predict", str(folder), "--out", str(tmp_path / "o")], tmp_path)
    assert_one_error_line(r, "a.png: image is 1x1, at least 32x32 needed")


def test_require_parts_is_the_one_rule():
    """svs predict, svs eval and the viewers refuse through the same function."""
    from svs_model.pipeline import require_parts

    require_parts("prob_disp", "tiny-vsn")
    require_parts("svs", "tiny-e2e")
    require_parts("svs", None)  # no checkpoint: load_pipeline warns about random weights
    require_parts("svs", "tiny-vsn", smn_from="tiny-smn")
    with pytest.raises(SVSError, match="--method svs needs trained vsn\\+smn weights \\(no checkpoint given\\)"):
        require_parts("svs", None, option="--method", allow_none=False)
    with pytest.raises(SVSError, match="--mode prob_disp needs trained vsn weights \\(tiny-smn is stage 'smn'\\)"):
        require_parts("prob_disp", "tiny-smn")
    from svs_model.eval.runner import load_method_pipeline

    with pytest.raises(SVSError, match="--method svs needs trained vsn\\+smn weights \\(tiny-vsn is stage 'vsn'\\)"):
        load_method_pipeline("svs", "tiny-vsn")


def test_synth_interrupted_mid_scene_leaves_no_half_scene(tmp_path, monkeypatch):
    """Case 2: a scene appears whole or not at all; the next run cleans the leftovers."""
    import svs_model.synth.write as sw

    real = sw.write_kitti_disparity
    calls = {"n": 0}

    def dies_in_scene_1(path, disp):
        calls["n"] += 1
        if calls["n"] == 3:  # scene 1's first disparity map: its left and right images exist
            raise KeyboardInterrupt
        real(path, disp)

    monkeypatch.setattr(sw, "write_kitti_disparity", dies_in_scene_1)
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        sw.write_dataset(out, 3, 0, (64, 32), layout="kitti2015", progress=False)
    train = out / "training"
    assert sorted(p.name for p in (train / "image_2").iterdir()) == ["000000_10.png"]
    finals = [p for p in out.rglob("*") if p.is_file() and sw.STAGING not in p.parts]
    assert not any("000001" in p.name for p in finals), "scene 1 is half there"
    stale = train / "image_2" / ".000002_10.abcd_123.tmp.png"  # as atomic_path names them
    stale.write_bytes(b"x")
    monkeypatch.setattr(sw, "write_kitti_disparity", real)
    lefts = sw.write_dataset(out, 3, 0, (64, 32), layout="kitti2015", progress=False)
    assert [p.name for p in lefts] == ["000000_10.png", "000001_10.png", "000002_10.png"]
    assert not (out / sw.STAGING).exists() and not stale.exists()
    for sub in ("image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map"):
        assert len(list((train / sub).iterdir())) == 3, sub
    from svs_model.data.kitti_stereo import KittiStereoDataset

    assert len(KittiStereoDataset(out)) == 3


def test_device_this_machine_lacks_is_one_line(inputs, tmp_path):
    """--device cuda without CUDA: torch asserts deep inside; one line instead."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    r = run_svs(["predict", str(inputs / "ok.png"), "--out", "o", "--device", "cuda"], tmp_path)
    assert_one_error_line(r, "--device cuda: not available on this machine")


def test_viewer_gt_of_another_size_warns_once(tmp_path, capsys):
    """Case 12 in the viewers: GT resized to the image says so (one warning line)."""
    from svs_model.camera import kitti_default_camera
    from svs_viz.frames import read_gt

    np.save(tmp_path / "gt.npy", np.full((20, 30), 10.0, np.float32))
    disp, valid = read_gt(tmp_path / "gt.npy", kitti_default_camera(60, 40), 60, 40)
    assert disp.shape == (40, 60) and valid.all()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: ") and "gt.npy: ground truth is 30x20, the image 60x40" \
        in err[0]
    read_gt(tmp_path / "gt.npy", kitti_default_camera(30, 20), 30, 20)
    assert capsys.readouterr().err == ""


def test_viewer_names_the_too_small_image(inputs):
    """Case 13 in the viewers: 'tiny.png: image is 1x1', not 'image 0: ...'."""
    from svs_viz.frames import CameraSpec, FrameSource, load_frame

    with pytest.raises(SVSError, match=r"tiny\.png: image is 1x1"):
        load_frame(FrameSource(inputs / "tiny.png"), CameraSpec())


def test_torch_free_option_tables_match_the_library():
    """The option checks run before torch loads, from copies of these names: keep them equal."""
    from svs_model.cli.options import PRECISION_NAMES
    from svs_model.pipeline import PRECISIONS

    assert tuple(PRECISIONS) == PRECISION_NAMES
