"""Issue 21 (hardening, round 2): no success reported on a broken file, no traceback, no
training state lost, nothing left behind. Each case of the issue (but `svs view`'s, which
live with the explorer's tests) has a test here.

Full-disk cases mount a 1 MB tmpfs, which needs root: they are skipped otherwise."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from svs_model.errors import SVSError

SVS = Path(sys.executable).with_name("svs")
needs_svs = pytest.mark.skipif(not SVS.is_file(), reason="console script `svs` not installed")
REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- helpers


def run_svs(args: list[str], cwd: Path, env: dict | None = None, fake_torch: Path | None = None,
            timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    if fake_torch is not None:  # a torch that refuses to import: the check ran before it
        env["PYTHONPATH"] = f"{fake_torch}{os.pathsep}{env.get('PYTHONPATH', '')}"
    return subprocess.run([str(SVS), *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def assert_one_error_line(r: subprocess.CompletedProcess, message: str, notes_before: bool = False) -> None:
    """Exit 2, no traceback, the error as one line (the last; with ``notes_before`` other
    stderr lines, progress notes, may come first)."""
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert lines and lines[-1].startswith("error: "), r.stderr[-2000:]
    assert notes_before or len(lines) == 1, r.stderr[-2000:]
    assert sum(line.startswith("error: ") for line in lines) == 1, r.stderr[-2000:]
    assert message in lines[-1], lines[-1]


@pytest.fixture
def fake_torch(tmp_path) -> Path:
    d = tmp_path / "fake_torch"
    (d / "torch").mkdir(parents=True)
    (d / "torch" / "__init__.py").write_text("raise ImportError('torch was imported before the check')\n")
    return d


@pytest.fixture
def full_disk(tmp_path):
    """A folder on a 1 MB tmpfs, filled up to its last 16 KB (a temp file can still be made
    there, its data cannot)."""
    if os.geteuid() != 0:
        pytest.skip("a full disk needs a tmpfs mount, which needs root")
    d = tmp_path / "full"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()})")
    try:
        with open(d / "filler", "wb") as f:
            f.write(b"\0" * (1024 * 1024 - 16 * 1024))
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name != "filler")


@pytest.fixture(scope="module")
def image(tmp_path_factory) -> Path:
    """A textured 640x192 frame: a cloud of ~120k points, a mesh of ~1 MB."""
    d = tmp_path_factory.mktemp("hardening")
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (192, 640, 3), dtype=np.uint8), (7, 7), 0)
    cv2.imwrite(str(d / "a.png"), img)
    return d / "a.png"


# ----------------------------------------------------------------------------- verified writes


def _cloud(n: int = 60_000):
    from svs_viz.export import Cloud

    rng = np.random.default_rng(1)
    return Cloud(rng.random((n, 3)).astype(np.float32) * 10, rng.integers(0, 255, (n, 3), dtype=np.uint8),
                 np.arange(n))


def _mesh():
    from svs_model.camera import kitti_default_camera
    from svs_viz.export import depth_mesh

    h, w = 200, 400
    depth = np.full((h, w), 10.0, np.float32)
    disp = np.full((h, w), 5.0, np.float32)
    img = np.random.default_rng(2).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return depth_mesh(depth, kitti_default_camera(w, h), img, disp)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".glb"])
def test_cloud_and_mesh_writes_on_a_full_disk_leave_nothing(full_disk, suffix, capfd):
    from svs_viz.export import write_cloud, write_mesh

    with pytest.raises(SVSError, match="no space left on device"):
        (write_mesh(full_disk / "m.glb", _mesh()) if suffix == ".glb"
         else write_cloud(full_disk / f"c{suffix}", _cloud()))
    assert _entries(full_disk) == []
    assert "RPly" not in capfd.readouterr().err  # open3d's per-value lines are captured


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".glb"])
def test_the_writers_true_is_not_trusted(tmp_path, monkeypatch, suffix):
    """open3d returns True after a failed write: a file cut short (as a full disk leaves it)
    is found by reading it back, and never renamed into place."""
    import open3d as o3d

    from svs_viz.export import write_cloud, write_mesh

    if suffix == ".glb":   # svs_viz.glb writes the mesh: its bytes cut short
        import svs_viz.glb as glb

        real_bytes = glb.glb_bytes
        monkeypatch.setattr(glb, "glb_bytes", lambda *a, **k: (lambda d: d[: len(d) * 2 // 3])(real_bytes(*a, **k)))
    else:
        real = o3d.io.write_point_cloud

        def truncating(path, *args, **kwargs):
            assert real(path, *args, **kwargs)
            data = Path(path).read_bytes()
            Path(path).write_bytes(data[: len(data) * 2 // 3])
            return True

        monkeypatch.setattr(o3d.io, "write_point_cloud", truncating)
    with pytest.raises(SVSError, match="does not read back as written"):
        (write_mesh(tmp_path / "m.glb", _mesh()) if suffix == ".glb"
         else write_cloud(tmp_path / f"c{suffix}", _cloud(2000)))
    assert list(tmp_path.iterdir()) == []


def test_read_glb_reads_what_write_mesh_wrote(tmp_path):
    from svs_viz.export import read_glb, write_mesh

    mesh = _mesh()
    path = write_mesh(tmp_path / "m.glb", mesh)
    positions, triangles = read_glb(path)
    np.testing.assert_array_equal(triangles, mesh.triangles)
    np.testing.assert_allclose(positions, mesh.vertices * [1, -1, -1], atol=1e-6)
    data = path.read_bytes()
    (tmp_path / "cut.glb").write_bytes(data[:-100])
    assert read_glb(tmp_path / "cut.glb") == (None, None)


@needs_svs
def test_svs_export_on_a_full_disk_is_one_error_line(full_disk, image):
    r = run_svs(["export", str(image), "--out", str(full_disk / "cloud.ply"), "--voxel", "0"], full_disk.parent)
    assert_one_error_line(r, "no space left on device", notes_before=True)
    assert "wrote" not in r.stdout and "RPly" not in r.stderr
    assert _entries(full_disk) == []


def test_image_and_array_writes_on_a_full_disk(full_disk):
    from svs_model.io_utils import save_npy, write_image_rgb

    big = np.random.default_rng(0).integers(0, 255, (600, 800, 3), dtype=np.uint8)
    with pytest.raises(SVSError, match=r"x.png: cannot write \(no space left on device\)"):
        write_image_rgb(full_disk / "x.png", big)
    with pytest.raises(SVSError, match=r"x.npy: cannot write \(no space left on device\)"):
        save_npy(full_disk / "x.npy", big)
    assert _entries(full_disk) == []


# ----------------------------------------------------------------------------- svs predict


@needs_svs
def test_predict_on_a_full_disk_keeps_no_partial_frame(full_disk, image):
    out = full_disk / "pred"
    r = run_svs(["predict", str(image), "--out", str(out)], full_disk.parent)
    assert_one_error_line(r, "cannot write the outputs of a (no space left on device); none of its files")
    assert _entries(out) == []  # neither some of the frame's files nor the staging folder


def test_write_outputs_is_all_or_none(tmp_path, monkeypatch):
    """A failure at the 4th of a frame's files removes the three already in place."""
    import svs_model.io_utils as io
    from svs_model.cli.predict import write_outputs
    from svs_model.io_utils import WriteError

    class Pred:
        disparity_px = np.ones((8, 16), np.float32)
        right_view = np.zeros((8, 16, 3), np.uint8)
        prob_volume = np.zeros((4, 8, 16), np.float32)
        prob_disparity = np.ones((8, 16), np.float32)
        depth_m = np.ones((8, 16), np.float32)

    real, calls = io.save_npy, []

    def failing(path, array):
        calls.append(path)
        if len(calls) == 3:
            raise WriteError(path, "no space left on device")
        real(path, array)

    monkeypatch.setattr(io, "save_npy", failing)
    with pytest.raises(SVSError, match="none of its files were kept"):
        write_outputs(tmp_path, "f", Pred())
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(io, "save_npy", real)
    written = write_outputs(tmp_path, "f", Pred())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)
    assert len(written) == 6


@needs_svs
def test_predict_out_longer_than_path_max_is_refused_before_torch(tmp_path, image, fake_torch):
    deep = tmp_path.joinpath(*["d" * 200] * 22)
    r = run_svs(["predict", str(image), "--out", str(deep)], tmp_path, fake_torch=fake_torch)
    assert_one_error_line(r, "--out: the path is")
    assert "PATH_MAX" in r.stderr
    r = run_svs(["predict", str(image), "--out", str(tmp_path / ("x" * 300))], tmp_path, fake_torch=fake_torch)
    assert_one_error_line(r, "NAME_MAX")


# ----------------------------------------------------------------------------- camera numbers


def test_check_camera_refuses_numbers_that_break_depth():
    from svs_model.camera import OPTION_NAMES, check_camera

    check_camera(721.5, 0.54, fy=721.5, cx=600.0, cy=170.0, width=1242, height=375)
    with pytest.raises(SVSError, match=r"--fx 1e-300 px is not a plausible focal length .*round to 0"):
        check_camera(1e-300, 1e-300, names=OPTION_NAMES)
    with pytest.raises(SVSError, match=r"cam.json: baseline_m 1e\+09 m is not a plausible baseline .*overflow"):
        check_camera(700.0, 1e9, source="cam.json")
    with pytest.raises(SVSError, match="fy must be a finite positive number, got nan"):
        check_camera(700.0, 0.5, fy=float("nan"))
    with pytest.raises(SVSError, match="cx must be finite"):
        check_camera(700.0, 0.5, cx=float("inf"))
    with pytest.raises(SVSError, match="image size must be positive"):
        check_camera(700.0, 0.5, width=0, height=10)


def test_calibration_files_use_the_same_check(tmp_path):
    from svs_model.data.calib import camera_from_calib

    cam = {"fx": 1e-300, "fy": 700.0, "cx": 10.0, "cy": 10.0, "baseline_m": 0.5, "width": 64, "height": 32}
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(SVSError, match="fx 1e-300 px is not a plausible focal length"):
        camera_from_calib(tmp_path / "camera.json", 64, 32)


@needs_svs
def test_predict_with_a_tiny_fx_and_baseline_is_refused_before_torch(tmp_path, image, fake_torch):
    r = run_svs(["predict", str(image), "--out", "o", "--fx", "1e-300", "--baseline", "1e-300"], tmp_path,
                fake_torch=fake_torch)
    assert_one_error_line(r, "--fx 1e-300 px is not a plausible focal length")
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- ONNX


@needs_svs
def test_export_onnx_huge_size_is_one_line(tmp_path):
    r = run_svs(["export-onnx", "--out", "o.onnx", "--size", "100000x100000"], tmp_path)
    assert_one_error_line(r, "--size 100000x100000: the SMN would run at 200000x200000")
    assert list(tmp_path.iterdir()) == []


def test_export_onnx_out_of_memory_is_one_line():
    from svs_model.runtime.onnx_export import _out_of_memory_is_an_svserror

    with pytest.raises(SVSError, match="not enough memory"), _out_of_memory_is_an_svserror((64, 32)):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:127] DefaultCPUAllocator: can't allocate memory")
    with pytest.raises(RuntimeError, match="other"), _out_of_memory_is_an_svserror((64, 32)):
        raise RuntimeError("other")


@needs_svs
def test_export_onnx_and_the_onnx_cache_on_a_full_disk(full_disk, image, tmp_path):
    pytest.importorskip("onnx")
    r = run_svs(["export-onnx", "--out", str(full_disk / "o.onnx")], tmp_path)
    assert_one_error_line(r, "o.onnx: cannot write (no space left on device)")
    assert _entries(full_disk) == []
    pytest.importorskip("onnxruntime")
    r = run_svs(["predict", str(image), "--out", str(tmp_path / "pred"), "--backend", "onnxruntime"], tmp_path,
                env={"SVS_CACHE_DIR": str(full_disk)})
    assert_one_error_line(r, "set SVS_CACHE_DIR to a writable folder with space", notes_before=True)
    assert "no space left on device" in r.stderr
    assert _entries(full_disk / "onnx") == []


@needs_svs
def test_openvino_on_a_text_file_prints_only_the_error(tmp_path, image):
    pytest.importorskip("openvino")
    (tmp_path / "text.onnx").write_text("hello")
    r = run_svs(["predict", str(image), "--out", "o", "--backend", "openvino", "--onnx", "text.onnx"], tmp_path)
    assert_one_error_line(r, 'text.onnx: not a valid ONNX model (Unable to read the model')


# ----------------------------------------------------------------------------- images


def _png(path: Path, h: int = 40, w: int = 64, seed: int = 0) -> Path:
    cv2.imwrite(str(path), np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8))
    return path


def test_truncated_or_damaged_png_is_refused_without_a_libpng_line(tmp_path, capfd):
    from svs_model.io_utils import check_image_file, read_image_rgb

    data = _png(tmp_path / "ok.png", 200, 300).read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    damaged = bytearray(data)
    damaged[len(data) // 2] ^= 0xFF
    (tmp_path / "crc.png").write_bytes(bytes(damaged))
    assert read_image_rgb(tmp_path / "ok.png").shape == (200, 300, 3)
    with pytest.raises(SVSError, match=r"cut.png: cannot decode image \(truncated PNG"):
        read_image_rgb(tmp_path / "cut.png")
    with pytest.raises(SVSError, match=r"cut.png: cannot decode image \(truncated PNG"):
        check_image_file(tmp_path / "cut.png")
    with pytest.raises(SVSError, match=r"crc.png: cannot decode image \(damaged PNG"):
        read_image_rgb(tmp_path / "crc.png")
    assert "libpng" not in capfd.readouterr().err


# ----------------------------------------------------------------------------- real pairs


def _pairs(root: Path, n: int) -> Path:
    for sub in ("left", "right"):
        (root / sub).mkdir(parents=True)
    for i in range(n):
        _png(root / "left" / f"{i:03d}.png", seed=i)
        _png(root / "right" / f"{i:03d}.png", seed=100 + i)
    return root


def test_empty_val_split_says_why(tmp_path):
    from svs_model.data.real_pairs import RealPairsDataset

    root = _pairs(tmp_path / "six", 6)
    assert len(RealPairsDataset(root, split="train")) == 6
    with pytest.raises(SVSError, match="only sequences of at least 8 frames give val frames .* the longest here has 6"):
        RealPairsDataset(root, split="val")


def test_a_corrupt_pair_is_found_when_the_set_is_opened(tmp_path, monkeypatch):
    from svs_model.data import real_pairs

    root = _pairs(tmp_path / "seq", 10)
    data = (root / "right" / "007.png").read_bytes()
    (root / "right" / "007.png").write_bytes(data[:300])
    decoded = []
    monkeypatch.setattr(real_pairs, "read_rectified_pair", lambda *a: decoded.append(a))
    with pytest.raises(SVSError, match=r"right/007.png: cannot decode image \(truncated PNG"):
        real_pairs.RealPairsDataset(root, split="train")
    assert decoded == []  # from the headers and file ends: no pair was decoded
    (root / "right" / "007.png").write_bytes(data)
    _png(root / "right" / "003.png", w=60)
    with pytest.raises(SVSError, match="right/003.png: size 60x40 differs from the left image 003.png 64x40"):
        real_pairs.RealPairsDataset(root)


def test_truncated_proxy_cache_entry_is_rebuilt(tmp_path):
    from svs_model.data.proxy_labels import ProxyOptions, cached_proxy

    rng = np.random.default_rng(0)
    left = cv2.GaussianBlur(rng.integers(0, 255, (64, 128, 3), dtype=np.uint8), (3, 3), 0)
    right = np.roll(left, -4, axis=1)
    opts = ProxyOptions(work_width=128, num_disparities=16)
    disp, valid = cached_proxy(left, right, tmp_path, opts)
    (entry,) = tmp_path.glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:100])
    disp2, valid2 = cached_proxy(left, right, tmp_path, opts)
    np.testing.assert_array_equal(disp, disp2)
    np.testing.assert_array_equal(valid, valid2)
    with np.load(entry) as z:  # rewritten whole
        assert z["disparity_px"].shape == (64, 128)


# ----------------------------------------------------------------------------- training state


class Toy(torch.utils.data.Dataset):
    """y = sum(x): each sample a pure function of (index, seed, epoch)."""

    def __len__(self) -> int:
        return 12

    def __getitem__(self, key):
        index, (seed, epoch) = key
        x = np.random.default_rng([seed, epoch, index]).normal(size=4).astype(np.float32)
        return {"x": torch.from_numpy(x), "y": torch.tensor([x.sum()])}


def toy_model() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 1))


def toy_step(net, batch, step):
    return ((net(batch["x"]) - batch["y"]) ** 2).mean(), {}


def toy_opts(out: Path, steps: int, **kw):
    from svs_model.train.loop import LoopOptions
    from svs_model.train.recipes import OptimizerRecipe

    base = dict(out_dir=out, steps=steps, batch_size=3, ckpt_every=2, log_every=2, progress=False,
                optimizer=OptimizerRecipe("adam", lr=1e-2))
    base.update(kw)
    return LoopOptions(**base)


def _train(out: Path, steps: int, **kw) -> nn.Module:
    from svs_model.train.loop import train_loop

    model = toy_model()
    train_loop(model, model, Toy(), toy_step, toy_opts(out, steps, **kw))
    return model


def _edit_state(out: Path, **changes) -> None:
    path = out / "last" / "state.json"
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))


def test_resume_refuses_a_step_past_steps_or_below_zero(tmp_path):
    _train(tmp_path, 4)
    _edit_state(tmp_path, step=1000)
    with pytest.raises(SVSError, match="is at step 1000, past --steps 30"):
        _train(tmp_path, 30, resume=True)
    assert not (tmp_path / "tiny-smn").exists()
    _edit_state(tmp_path, step=-5)
    with pytest.raises(SVSError, match=r'no complete training state .*"step" must be a whole number >= 0, got -5'):
        _train(tmp_path, 30, resume=True)
    _edit_state(tmp_path, step=4, scheduler="nonsense")
    with pytest.raises(SVSError, match="state.json is malformed"):
        _train(tmp_path, 30, resume=True)


def test_resume_with_a_truncated_or_pickled_state(tmp_path, capsys):
    from svs_model.train.loop import resume_state_dir

    _train(tmp_path, 4)
    tensors = tmp_path / "last" / "state.safetensors"
    good = tensors.read_bytes()
    tensors.write_bytes(good[: len(good) // 2])
    with pytest.raises(SVSError, match=r"no complete training state .*state.safetensors: truncated"):
        _train(tmp_path, 8, resume=True)
    import pickle

    tensors.write_bytes(pickle.dumps({"model.0.weight": [1.0, 2.0]}))
    with pytest.raises(SVSError, match="state.safetensors: not a safetensors file"):
        _train(tmp_path, 8, resume=True)
    # an older complete state beside the damaged one is used, with a warning
    (tmp_path / ".last.old").mkdir()
    tensors.with_name("state.json").rename(tmp_path / ".last.old" / "state.json")
    (tmp_path / ".last.old" / "state.safetensors").write_bytes(good)
    (tmp_path / "last" / "state.json").write_text((tmp_path / ".last.old" / "state.json").read_text())
    assert resume_state_dir(tmp_path, warn=False) == tmp_path / ".last.old"
    resumed = _train(tmp_path, 8, resume=True)
    assert "skipping a damaged training state" in capsys.readouterr().err
    straight = _train(tmp_path / "straight", 8)
    for a, b in zip(resumed.state_dict().values(), straight.state_dict().values(), strict=True):
        assert torch.equal(a, b)


KILLER = textwrap.dedent("""
    # Train the toy of tests/test_hardening.py, SIGKILLed at the N-th rename onto OUT/last
    import os, signal, sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[4])
    import test_hardening as t

    out, steps, kill_at = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    real_replace, renames = os.replace, []

    def replace(src, dst):
        if Path(dst).name == "last":
            renames.append(dst)
            if len(renames) == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
        real_replace(src, dst)

    os.replace = replace
    t._train(out, steps, resume=(out / "started").exists())
""")


def test_two_kills_in_a_row_lose_no_state_and_resume_bit_exactly(tmp_path):
    """Killed at the rename of a save, then again at the first save of the resumed run:
    two complete states sit in .last.tmp.* folders, and resume takes the newest."""
    from safetensors.torch import load_file

    from svs_model.train.loop import find_training_state, read_training_state

    script = tmp_path / "killer.py"
    script.write_text(KILLER)
    out = tmp_path / "run"

    def run(kill_at: int) -> int:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
        r = subprocess.run([sys.executable, str(script), str(out), "10", str(kill_at), str(Path(__file__).parent)],
                           env=env, capture_output=True, text=True, timeout=600)
        (out / "started").touch()
        return r.returncode

    assert run(2) == -signal.SIGKILL   # at the save of step 4: last (step 2) is .last.old
    _, meta = read_training_state(find_training_state(out))
    assert meta["step"] == 4 and not (out / "last").exists()
    assert run(1) == -signal.SIGKILL   # the resumed run's first save (step 6), before its rename
    state = find_training_state(out)
    assert state.name.startswith(".last.tmp.") and read_training_state(state)[1]["step"] == 6
    assert run(0) == 0
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".last")) == []
    straight = _train(tmp_path / "straight", 10)
    got = load_file(str(out / "last" / "state.safetensors"))
    for name, value in straight.state_dict().items():
        assert torch.equal(got[f"model.{name}"], value), name


def test_a_save_on_a_full_disk_keeps_the_last_state(full_disk):
    from svs_model.train.loop import write_training_state

    out = full_disk / "run"
    out.mkdir()
    write_training_state(out, {"w": torch.zeros(4)}, {"step": 1})
    with pytest.raises(SVSError, match=r"cannot save the training state .*the last complete state stays in"):
        write_training_state(out, {"w": torch.zeros(1 << 18)}, {"step": 2})
    assert sorted(p.name for p in out.iterdir()) == ["last"]


def test_an_update_past_float32_is_one_line(tmp_path):
    from svs_model.train.recipes import OptimizerRecipe

    with pytest.raises(SVSError, match="overflows float32 .*no checkpoint was written yet"):
        _train(tmp_path, 4, optimizer=OptimizerRecipe("sgd", lr=1e300))


@needs_svs
def test_train_lr_1e300_is_refused_before_torch(tmp_path, fake_torch):
    r = run_svs(["train", "smn", "--out", "o", "--optimizer", "sgd", "--lr", "1e300"], tmp_path,
                fake_torch=fake_torch)
    assert_one_error_line(r, "--lr 1e+300: the weights are float32")


# ----------------------------------------------------------------------------- svs log --serve


def _pids_with(text: str) -> list[int]:
    """Processes whose command line holds ``text``."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if text in (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(p.name))
            except OSError:
                pass
    return pids


@needs_svs
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_svs_log_serve_killed_with_sigkill_leaves_nothing(tmp_path, image):
    from svs_viz.rerun_log import port_is_free

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    web_port, grpc_port = 21000 + os.getpid() % 400, 21500 + os.getpid() % 400
    proc = subprocess.Popen([str(SVS), "log", str(image), "--serve", "--web-port", str(web_port),
                             "--grpc-port", str(grpc_port)], env={**os.environ, "TMPDIR": str(tmp),
                                                                  "OMP_NUM_THREADS": "1"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 300
        while port_is_free("127.0.0.1", grpc_port) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.3)
        assert not port_is_free("127.0.0.1", grpc_port), proc.stderr.read() if proc.poll() is not None else ""
        (folder,) = tmp.iterdir()
        assert folder.name.startswith("svs-rrd-")
        assert _pids_with(str(folder)), "no viewer serving the temp .rrd"
    finally:
        proc.kill()
        proc.wait(timeout=30)
    deadline = time.time() + 20
    while time.time() < deadline and (list(tmp.iterdir()) or _pids_with(str(tmp))
                                      or not port_is_free("127.0.0.1", web_port)
                                      or not port_is_free("127.0.0.1", grpc_port)):
        time.sleep(0.3)
    assert list(tmp.iterdir()) == [], "the svs-rrd-* folder was left behind"
    assert _pids_with(str(tmp)) == [], "the viewer (or the watchdog) outlived svs"
    assert port_is_free("127.0.0.1", web_port) and port_is_free("127.0.0.1", grpc_port)


# ----------------------------------------------------------------------------- safety nets


def test_an_unforeseen_oserror_is_one_line(monkeypatch, capsys):
    import errno

    from svs_model.cli import main as cli

    def failing(**_kw):
        raise OSError(errno.EIO, "Input/output error", "x.bin")

    monkeypatch.setattr(cli, "app", failing)
    with pytest.raises(SystemExit) as stop:
        cli.main()
    assert stop.value.code == 2
    assert capsys.readouterr().err == "error: x.bin: Input/output error\n"


def test_truncated_kitti_disparity_png_without_a_libpng_line(tmp_path, capfd):
    from svs_model.io_utils import read_kitti_disparity, write_kitti_disparity

    write_kitti_disparity(tmp_path / "d.png", np.random.default_rng(0).random((100, 200)) * 50)
    data = (tmp_path / "d.png").read_bytes()
    (tmp_path / "d.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(SVSError, match=r"d.png: cannot decode disparity PNG \(truncated PNG"):
        read_kitti_disparity(tmp_path / "d.png")
    assert "libpng" not in capfd.readouterr().err
