"""Issue 28 (hardening, round 3): a fresh clone passes, inputs are checked for range not only
type, nothing fails late. Set-up and tests, training checks before step 1, model configs on
load, eval and logs. Full-disk cases use test_hardening's 1 MB tmpfs (root only)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_hardening import assert_one_error_line, full_disk, run_svs  # noqa: F401 (a fixture)

from svs_model.errors import SVSError
from svs_model.io_utils import write_image_rgb, write_kitti_disparity

REPO = Path(__file__).resolve().parents[1]
SVS = Path(sys.executable).with_name("svs")


# ----------------------------------------------------------------------------- set-up and tests


def test_constraints_pin_the_tested_versions_inside_the_pyproject_ranges():
    """constraints.txt pins every package a fresh `make setup` installed, each inside the
    range pyproject.toml allows, and make (hence .ci/run) installs with it."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    from packaging.requirements import Requirement

    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, version = line.split("==")
            pins[name.lower().replace("_", "-")] = version.strip()
    assert {"torch", "numpy", "opencv-python-headless", "rerun-sdk", "viser", "pytest"} <= pins.keys()
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    reqs += [Requirement(r) for extra in project["optional-dependencies"].values() for r in extra]
    checked = 0
    for req in reqs:
        if req.marker is not None and not req.marker.evaluate():
            continue
        name = req.name.lower().replace("_", "-")
        assert name in pins, f"{name} is not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} outside {req}"
        checked += 1
    assert checked > 15
    makefile = (REPO / "Makefile").read_text()
    assert makefile.count("-c $(CONSTRAINTS)") == 2 and "CONSTRAINTS := constraints.txt" in makefile
    assert "make test" in (REPO / ".ci" / "run").read_text()


def test_svs_fails_loudly_when_a_command_module_does_not_import():
    """A subcommand is never dropped silently: its module's import error ends `svs`."""
    code = ("import sys; sys.modules['svs_model.cli.synth'] = None\n"
            "import svs_model.cli.main")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "svs_model.cli.synth" in r.stderr


def test_no_test_skips_when_the_projects_own_modules_fail_to_import():
    pattern = re.compile(r"importorskip\(\s*[\"']svs_|not importable|reader not written yet")
    offenders = [p.name for p in (REPO / "tests").glob("test_*.py")
                 if p.name != Path(__file__).name and pattern.search(p.read_text())]
    assert offenders == []


def test_onnx_runtime_tests_run_without_openvino(tmp_path):
    """With openvino missing only its own tests skip: the ONNX Runtime ones still run."""
    fake = tmp_path / "fake"
    (fake / "openvino").mkdir(parents=True)
    (fake / "openvino" / "__init__.py").write_text("raise ImportError('simulated: not installed')\n")
    env = {**os.environ, "PYTHONPATH": str(fake), "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_onnx.py",
                        "-k", "channel_softmax_export_form or primitive_disparity_export_form or missing_runtime"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:]
    passed = re.search(r"(\d+) passed", r.stdout)
    assert passed and int(passed.group(1)) == 3 and "skipped" not in r.stdout, r.stdout[-2000:]


_WORKER_RUN = """
import sys, time
sys.path.insert(0, {tests!r})
from test_train import ToyRegression, toy_model, toy_opts, toy_step
from pathlib import Path
from svs_model.train.loop import train_loop

def slow_step(net, batch, step):
    print(step, flush=True)
    time.sleep(0.1)
    return toy_step(net, batch, step)

m = toy_model()
train_loop(m, m, ToyRegression(n=60), slow_step, toy_opts(Path({out!r}), 400, ckpt_every=1000, num_workers=2))
"""


def test_sigterm_to_the_process_group_ends_cleanly_and_resumes(tmp_path):
    """`kill -TERM -PGID` (a scheduler, a container stop) reaches the DataLoader workers too:
    they must outlive the step, so the run saves its state and exits 143, not
    "DataLoader worker ... killed by signal"."""
    from test_train import ToyRegression, _same_weights, toy_model, toy_opts, toy_step

    from svs_model.train.loop import read_training_state, train_loop

    script = _WORKER_RUN.format(tests=str(REPO / "tests"), out=str(tmp_path / "b"))
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            line = proc.stdout.readline()
            if not line or line.strip() == "3":
                break
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 143, err[-2000:]
    assert "killed by signal" not in err and "Traceback" not in err, err[-2000:]
    assert "training state saved in" in err
    _, meta = read_training_state(tmp_path / "b" / "last")
    done = meta["step"]
    assert 4 <= done < 400
    # the data order does not depend on the workers (train/loop.py), so in-process runs compare
    straight = toy_model()
    train_loop(straight, straight, ToyRegression(n=60), toy_step, toy_opts(tmp_path / "a", done + 3))
    resumed = toy_model()
    train_loop(resumed, resumed, ToyRegression(n=60), toy_step, toy_opts(tmp_path / "b", done + 3, resume=True))
    assert _same_weights(straight, resumed) == 0.0


def test_one_signal_helper_with_the_exit_code_as_a_parameter():
    from svs_model.signals import exit_on_signals

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as exc, exit_on_signals(("SIGTERM",), exit_code=lambda n: 200 + n,
                                                           message=None):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)
    assert exc.value.code == 200 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) == before
    with pytest.raises(KeyboardInterrupt), exit_on_signals(("SIGTERM",), exit_code=None, message=None):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)
    assert signal.getsignal(signal.SIGTERM) == before


# ----------------------------------------------------------------------------- model configs on load


def _malformed_checkpoint(folder: Path, change) -> Path:
    """The shipped tiny-e2e checkpoint with one config field changed."""
    from svs_model.checkpoint import SHIPPED_DIR

    folder.mkdir(parents=True)
    info = json.loads((SHIPPED_DIR / "tiny-e2e" / "config.json").read_text())
    change(info["config"])
    (folder / "config.json").write_text(json.dumps(info))
    (folder / "model.safetensors").write_bytes((SHIPPED_DIR / "tiny-e2e" / "model.safetensors").read_bytes())
    return folder


MALFORMED = {
    "smn_scale 0": (lambda c: c.update(smn_scale=0), "smn_scale"),
    "negative width": (lambda c: c["vsn"].update(width=-320), "vsn.width"),
    "string width": (lambda c: c["vsn"].update(width="320"), "vsn.width"),
    "width 10^400": (lambda c: c["vsn"].update(width=10**400), "401-digit"),
    "height 1e400": (lambda c: c["vsn"].update(height=float("inf")), "vsn.height"),
    "32000x32000 VSN": (lambda c: c["vsn"].update(width=32000, height=32000), "vsn.width"),
    "2M channels": (lambda c: c["smn"].update(encoder_channels=[2_000_000] * 6), "smn.encoder_channels[0]"),
    "5 decoder channels": (lambda c: c["smn"].update(decoder_channels=[8] * 5), "smn.decoder_channels"),
    "D 0": (lambda c: c["vsn"].update(num_disparities=0), "vsn.num_disparities"),
    "canonical 'yes'": (lambda c: c.update(canonical="yes"), "canonical"),
    "top 'mlp'": (lambda c: c["vsn"].update(top="mlp"), "vsn.top"),
    "vsn a list": (lambda c: c.update(vsn=[1, 2]), "vsn must be an object"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_configs_are_refused_on_load_naming_the_field(tmp_path, case):
    from svs_model.checkpoint import checkpoint_config, load_checkpoint, read_checkpoint_info

    change, field = MALFORMED[case]
    folder = _malformed_checkpoint(tmp_path / "ck", change)
    for load in (read_checkpoint_info, checkpoint_config, load_checkpoint):
        with pytest.raises(SVSError, match="config.json: model config is malformed") as exc:
            load(folder)
        assert field in str(exc.value) and len(str(exc.value)) < 400


def test_every_shipped_config_and_preset_passes_the_checks():
    from svs_model.checkpoint import checkpoint_config, shipped_names
    from svs_model.config import PRESETS
    from svs_model.config_checks import check_config

    assert len(shipped_names()) >= 10
    for name in shipped_names():
        checkpoint_config(name)
    for preset in PRESETS.values():
        check_config(preset)


def test_predict_with_a_malformed_checkpoint_is_one_error_line(tmp_path):
    folder = _malformed_checkpoint(tmp_path / "ck", lambda c: c["vsn"].update(width=32000, height=32000))
    img = tmp_path / "a.png"
    write_image_rgb(img, np.zeros((96, 320, 3), np.uint8))
    r = run_svs(["predict", str(img), "--out", str(tmp_path / "o"), "--checkpoint", str(folder)], tmp_path)
    assert_one_error_line(r, "vsn.width must be a whole number in 32..4096", notes_before=True)
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


# ----------------------------------------------------------------------------- eval and logs


def test_eval_depth_checks_array_sizes_before_loading(tmp_path):
    """A few KB of zip holding a big array is refused from the .npy header (no 4 GB load)."""
    np.savez_compressed(tmp_path / "pred.npz", f0=np.zeros((2000, 2000), np.float32))
    np.savez_compressed(tmp_path / "gt.npz", f0=np.ones((375, 1242), np.float32))
    assert (tmp_path / "pred.npz").stat().st_size < 100_000
    r = run_svs(["eval-depth", "--pred", str(tmp_path / "pred.npz"), "--gt", str(tmp_path / "gt.npz")], tmp_path,
                env={"SVS_MAX_IMAGE_PIXELS": "1000000"})
    assert_one_error_line(r, "'f0' is a 2000x2000 array (4000000 values")


def test_load_depth_npz_reads_nothing_past_the_limit(tmp_path, monkeypatch):
    from svs_model.cli.evaluate import load_depth_npz

    np.savez(tmp_path / "a.npz", ok=np.zeros((10, 10), np.float32), big=np.zeros((300, 400), np.float32))
    monkeypatch.setenv("SVS_MAX_IMAGE_PIXELS", "100000")
    with pytest.raises(SVSError, match="'big' is a 300x400 array"):
        load_depth_npz(tmp_path / "a.npz", "prediction")
    monkeypatch.setenv("SVS_MAX_IMAGE_PIXELS", "120000")
    assert load_depth_npz(tmp_path / "a.npz", "prediction")["big"].shape == (300, 400)


@pytest.mark.parametrize("which", ["pred", "gt"])
def test_eval_depth_refuses_negative_depths(tmp_path, which):
    gt = np.full((375, 1242), 10.0, np.float32)
    pred = gt.copy()
    (pred if which == "pred" else gt)[200, 600] = -3.0
    np.savez(tmp_path / "pred.npz", f0=pred)
    np.savez(tmp_path / "gt.npz", f0=gt)
    r = run_svs(["eval-depth", "--pred", str(tmp_path / "pred.npz"), "--gt", str(tmp_path / "gt.npz")], tmp_path)
    want = "prediction 'f0': 1 negative depths" if which == "pred" else "ground truth 'f0': 1 negative depths"
    assert_one_error_line(r, want)


def test_eval_kitti2015_with_nothing_to_score_is_an_error(tmp_path):
    """Images without disp_occ_0 (and no LiDAR): no frame scored, so no table of "-"."""
    rng = np.random.default_rng(0)
    for sub in ("image_2", "image_3"):
        write_image_rgb(tmp_path / "k" / "training" / sub / "000000_10.png",
                        rng.integers(0, 255, (96, 320, 3), dtype=np.uint8))
    out = tmp_path / "scores.json"
    r = run_svs(["eval", "--dataset", "kitti2015", "--root", str(tmp_path / "k"), "--method", "sgbm",
                 "--json", str(out)], tmp_path)
    assert_one_error_line(r, "none of the 1 frames has ground truth to score", notes_before=True)
    assert not out.exists() and "| sgbm" not in r.stdout


def test_log_rrd_on_a_full_disk_is_one_error_line(full_disk, tmp_path):  # noqa: F811
    img = tmp_path / "a.png"
    from svs_model.synth.scene import render_scene

    write_image_rgb(img, render_scene(1, 640, 192).left)
    r = run_svs(["log", str(img), "--rrd", str(full_disk / "x.rrd"), "--checkpoint", "tiny-e2e"], tmp_path,
                timeout=300)
    assert_one_error_line(r, "x.rrd: cannot write (no space left on device)", notes_before=True)
    assert "re_log_encoding" not in r.stderr and "re_sdk" not in r.stderr
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler"]


# ----------------------------------------------------------------------------- training: before step 1


class _StepOne(Exception):
    """Raised in place of the training loop: the run got past its checks."""


@pytest.fixture
def no_training(monkeypatch):
    """run_stage goes through every check, then stops where the first step would run."""
    import svs_model.train.stages as stages

    def stop(*a, **k):
        raise _StepOne

    monkeypatch.setattr(stages, "train_loop", stop)
    return stages


def _drive(root: Path, n: int, teacher: Path | None = None, size_wh=(320, 96), calib: bool = True) -> Path:
    """n rectified pairs (Karlsruhe layout) with a calib.txt, and the teacher's maps of each."""
    w, h = size_wh
    rng = np.random.default_rng(n)
    folder = root / "images"
    folder.mkdir(parents=True)
    for i in range(n):
        img = rng.integers(0, 255, (h, w), dtype=np.uint8)
        cv2.imwrite(str(folder / f"I1_{i:06d}.png"), img)
        cv2.imwrite(str(folder / f"I2_{i:06d}.png"), np.roll(img, -4, axis=1))
        if teacher is not None:
            out = teacher / root.name / "images"
            out.mkdir(parents=True, exist_ok=True)
            write_kitti_disparity(out / f"I1_{i:06d}_disp_left.png", np.full((h, w), 4.0))
            write_kitti_disparity(out / f"I1_{i:06d}_disp_right.png", np.full((h, w), 4.0))
    if calib:
        p1 = "300 0 160 0 0 300 48 0 0 0 1 0"
        p2 = "300 0 160 -160 0 300 48 0 0 0 1 0"
        (root / "calib.txt").write_text(f"P1: {p1}\nP2: {p2}\n")
    return root


def _teacher_run(tmp_path: Path, root: Path, teacher: Path | None, val_roots=None, **kw):
    from svs_model.train.recipes import get_recipe
    from svs_model.train.stages import StageRun

    stage = replace(get_recipe("mobile").stage("mobile-real-smn"), steps=1, batch_size=1, mix=())
    return StageRun(recipe=stage, preset="mobile", out_dir=tmp_path / "out", checkpoint_dir=tmp_path / "out" / "ck",
                    root=[root], teacher=teacher, val_roots=val_roots, progress=False,
                    proxy_cache=tmp_path / "proxies", num_workers=0, smn_from=None, **kw)


def test_a_teacher_folder_matching_no_pair_is_refused(tmp_path, no_training):
    root = _drive(tmp_path / "pairs" / "drive", 8)
    (tmp_path / "teacher").mkdir()
    with pytest.raises(SVSError, match="no teacher map for any of the 7 training pairs"):
        no_training.run_stage(_teacher_run(tmp_path, root, tmp_path / "teacher"))


def test_the_count_of_teacher_labelled_pairs_is_printed_before_step_1(tmp_path, no_training, capsys):
    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    for name in ("I1_000001_disp_left.png", "I1_000001_disp_right.png"):
        (teacher / "drive" / "images" / name).unlink()
    with pytest.raises(_StepOne):
        no_training.run_stage(_teacher_run(tmp_path, root, teacher))
    assert "teacher labels: 6 of 7 training pairs" in capsys.readouterr().err


def _eight_bit(path: Path) -> None:
    cv2.imwrite(str(path), np.full((96, 320), 4, np.uint8))


BAD_TEACHER_MAPS = {
    "truncated": (lambda p: p.write_bytes(p.read_bytes()[:200]), "truncated PNG"),
    "8-bit": (_eight_bit, "single-channel 16-bit PNG"),
    "other size": (lambda p: write_kitti_disparity(p, np.full((48, 160), 4.0)), "teacher map is 160x48"),
    "not a PNG": (lambda p: p.write_bytes(b"\xff\xd8\xff" + b"\0" * 100), "cannot decode the image header"),
}


@pytest.mark.parametrize("case", list(BAD_TEACHER_MAPS))
def test_every_teacher_map_header_is_checked_before_step_1(tmp_path, no_training, case):
    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    damage, message = BAD_TEACHER_MAPS[case]
    bad = teacher / "drive" / "images" / "I1_000005_disp_right.png"
    damage(bad)
    with pytest.raises(SVSError, match=re.escape(message)) as exc:
        no_training.run_stage(_teacher_run(tmp_path, root, teacher))
    assert str(bad) in str(exc.value)


def test_a_teacher_folder_of_empty_maps_is_refused(tmp_path, no_training):
    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    for p in (teacher / "drive" / "images").iterdir():
        write_kitti_disparity(p, np.zeros((96, 320)))
    with pytest.raises(SVSError, match="the teacher maps hold no disparity"):
        no_training.run_stage(_teacher_run(tmp_path, root, teacher))


@pytest.mark.parametrize("how", ["same folder", "inside the root"])
def test_held_out_pairs_overlapping_the_training_pairs_are_refused(tmp_path, no_training, how):
    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    val = root if how == "same folder" else root / "images"
    with pytest.raises(SVSError, match="of its pairs are also training pairs under --root"):
        no_training.run_stage(_teacher_run(tmp_path, root, teacher, val_roots=[val]))


def test_a_second_training_into_the_same_out_is_refused(tmp_path, no_training):
    from svs_model.train.preflight import locked_out_dir

    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    run = _teacher_run(tmp_path, root, teacher)
    with locked_out_dir(run.out_dir), pytest.raises(SVSError, match="another training is writing there"):
        no_training.run_stage(run)
    with pytest.raises(_StepOne):  # the lock went with its holder
        no_training.run_stage(run)


def test_a_resume_with_other_arguments_is_refused(tmp_path):
    """The saved state records what the run depends on; --resume compares it."""
    from test_train import ToyRegression, toy_model, toy_opts, toy_step

    from svs_model.train.loop import train_loop
    from svs_model.train.preflight import run_identity
    from svs_model.train.recipes import get_recipe, override

    recipe = get_recipe("tiny").stage("tiny-smn")
    recipe = override(recipe)  # as the CLI makes it
    first = run_identity(recipe.to_dict(), preset="tiny", root="/data/a")
    m = toy_model()
    train_loop(m, m, ToyRegression(), toy_step, toy_opts(tmp_path, 4, identity=first))
    longer = run_identity(override(recipe, steps=2 * recipe.steps).to_dict(), preset="tiny", root="/data/a")
    for changed, message in [
        (override(recipe, lr=3e-3).to_dict(), "optimizer lr: saved 0.0005, now 0.003"),
        (override(recipe, optimizer="sgd").to_dict(), "optimizer name: saved 'adam', now 'sgd'"),
    ]:
        with pytest.raises(SVSError, match=re.escape(message)):
            train_loop(m, m, ToyRegression(), toy_step,
                       toy_opts(tmp_path, 8, resume=True, identity=run_identity(changed, preset="tiny", root="/data/a")))
    with pytest.raises(SVSError, match=re.escape("root: saved '/data/a', now '/data/b'")):
        train_loop(m, m, ToyRegression(), toy_step, toy_opts(tmp_path, 8, resume=True, identity=run_identity(
            recipe.to_dict(), preset="tiny", root="/data/b")))
    train_loop(m, m, ToyRegression(), toy_step, toy_opts(tmp_path, 8, resume=True, identity=longer))  # --steps may grow


def test_cli_resume_after_changing_the_optimizer_or_data_is_one_error_line(tmp_path):
    from test_train import write_fake_kitti2015

    data = write_fake_kitti2015(tmp_path / "kitti", 2, size_wh=(640, 192))
    other = write_fake_kitti2015(tmp_path / "kitti-b", 2, size_wh=(640, 192))
    common = ["train", "smn", "--preset", "tiny", "--data", "kitti2015", "--batch-size", "1", "--device", "cpu",
              "--workers", "0", "--no-progress", "--out", str(tmp_path / "o")]
    r = run_svs([*common, "--root", str(data), "--steps", "1"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    r = run_svs([*common, "--root", str(data), "--steps", "2", "--resume", "--optimizer", "sgd"], tmp_path)
    assert_one_error_line(r, "optimizer name: saved 'adam', now 'sgd'")
    r = run_svs([*common, "--root", str(other), "--steps", "2", "--resume"], tmp_path)
    assert_one_error_line(r, "kitti-b")
    r = run_svs([*common, "--root", str(data), "--steps", "2", "--resume"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_mobile_recipe_checks_every_stages_inputs_before_stage_1(tmp_path, monkeypatch):
    import svs_model.train.stages as stages

    started = []
    monkeypatch.setattr(stages, "run_stage", lambda run, info=None: started.append(run.recipe.name))
    teacher = tmp_path / "teacher"
    root = _drive(tmp_path / "pairs" / "drive", 8, teacher)
    common = dict(steps=1, batch_size=1, num_scenes=1, progress=False, device="cpu", num_workers=0)
    with pytest.raises(SVSError, match="mobile-real-vsn starts a MobileNetV2 encoder from ImageNet: give --imagenet"):
        stages.run_recipe("mobile", tmp_path / "a", real_roots=[root], teacher=teacher, **common)
    with pytest.raises(SVSError, match="mobile-real-smn trains on teacher labels: give --teacher"):
        stages.run_recipe("mobile", tmp_path / "b", real_roots=[root], imagenet=tmp_path / "x.tflite", **common)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SVSError, match="no teacher map for any"):
        stages.run_recipe("mobile", tmp_path / "c", real_roots=[root], teacher=tmp_path / "empty",
                          imagenet=tmp_path / "x.tflite", **common)
    with pytest.raises(SVSError, match="give --real DIR"):
        stages.run_recipe("mobile", tmp_path / "d", teacher=teacher, imagenet=tmp_path / "x.tflite", **common)
    assert started == []
    stages.run_recipe("mobile", tmp_path / "e", real_roots=[root], teacher=teacher, imagenet=tmp_path / "x.tflite",
                      **common)
    assert started == ["mobile-real-smn", "mobile-real-vsn", "mobile-real-e2e"]


IGNORED_OPTIONS = {
    "--imagenet with tiny vsn": (["vsn", "--imagenet", "{file}"], "--imagenet would be ignored"),
    "--imagenet with mobile smn": (["smn", "--preset", "mobile", "--imagenet", "{file}"], "--imagenet would be ignored"),
    "--teacher with synth": (["vsn", "--teacher", "{dir}"], "--teacher would be ignored"),
    "--val-root with synth": (["smn", "--val-root", "{dir}"], "--val-root would be ignored"),
    "--teacher with sgbm labels": (["smn", "--recipe-stage", "tiny-real-smn", "--data", "real-pairs", "--root", "{dir}",
                                    "--teacher", "{dir}"], "trains on sgbm labels"),
    "--proxy-filter with synth": (["smn", "--proxy-filter", "depth-hints"], "--proxy-filter would be ignored"),
    "recipe --imagenet with tiny": (["recipe", "--imagenet", "{file}"], "--imagenet would be ignored"),
    "recipe --teacher without --real": (["recipe", "--preset", "mobile", "--teacher", "{dir}"], "give --real"),
    "recipe --teacher with tiny": (["recipe", "--teacher", "{dir}"], "--teacher would be ignored"),
    "recipe --crop-jitter": (["recipe", "--crop-jitter", "0.5"], "--crop-jitter would be ignored"),
}


@pytest.mark.parametrize("case", list(IGNORED_OPTIONS))
def test_options_a_stage_would_ignore_are_refused(tmp_path, monkeypatch, case):
    from typer.testing import CliRunner

    import svs_model.train.stages as stages
    from svs_model.cli.main import app

    def started(*a, **k):
        raise _StepOne

    monkeypatch.setattr(stages, "run_stage", started)
    monkeypatch.setattr(stages.SynthSource, "prerender", lambda self, **kw: None)
    (tmp_path / "d").mkdir()
    (tmp_path / "f.tflite").write_bytes(b"x")
    args, message = IGNORED_OPTIONS[case]
    args = [a.format(file=tmp_path / "f.tflite", dir=tmp_path / "d") for a in args]
    result = CliRunner().invoke(app, ["train", *args, "--out", str(tmp_path / "o"), "--num-scenes", "1"])
    assert isinstance(result.exception, SVSError), result.exception
    assert message in str(result.exception)


def test_pair_set_with_no_known_camera_is_a_clear_error(tmp_path):
    from svs_model.train.provenance import pair_set

    root = _drive(tmp_path / "drive", 10, size_wh=(320, 128), calib=False)  # not KITTI-shaped, no calibration
    assert pair_set([root], "train")["n_pairs"] == 8  # the last 15 % of the sequence are val
    for split in ("train", "val", "all"):
        with pytest.raises(SVSError, match="with a calibration file or KITTI's frame shape"):
            pair_set([root], split, known_camera=True)
