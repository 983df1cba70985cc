"""The training loop (resume equality, NaN guard, state files), the stage datasets and the
``svs train`` CLI on tiny settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from svs_model.camera import kitti_default_camera
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.train import datasets as tds
from svs_model.train.loop import (
    LoopOptions,
    ResumableSampler,
    build_optimizer,
    build_scheduler,
    find_training_state,
    lr_factor,
    read_training_state,
    rng_state,
    set_rng_state,
    train_loop,
    weights_hash,
)
from svs_model.train.recipes import RECIPES, OptimizerRecipe, get_recipe, override

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- toy set-up


class ToyRegression(torch.utils.data.Dataset):
    """y = sum(x) with per-key noise: the sample depends only on (index, seed, epoch)."""

    def __init__(self, n: int = 10, nan_at: int | None = None):
        self.n, self.nan_at = n, nan_at

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, key):
        index, rng = tds.key_rng(key)
        rng = rng or np.random.default_rng(index)
        x = rng.normal(size=4).astype(np.float32)
        return {"x": torch.from_numpy(x), "y": torch.tensor([x.sum()], dtype=torch.float32)}


def toy_model() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(4, 16), nn.ReLU(), nn.Dropout(0.2), nn.Linear(16, 1))


def toy_step(net, batch, step):
    return ((net(batch["x"]) - batch["y"]) ** 2).mean(), {}


def toy_opts(out: Path, steps: int, **kw) -> LoopOptions:
    base = dict(out_dir=out, steps=steps, batch_size=3, ckpt_every=4, log_every=2, progress=False,
                optimizer=OptimizerRecipe("adam", lr=1e-2, milestones=(5,), warmup_steps=2))
    base.update(kw)
    return LoopOptions(**base)


def _same_weights(a: nn.Module, b: nn.Module) -> float:
    return max((x - y).abs().max().item() for x, y in zip(a.state_dict().values(), b.state_dict().values(),
                                                           strict=True))


# ----------------------------------------------------------------------------- loop


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_resume_equals_uninterrupted_run(tmp_path, optimizer):
    recipe = OptimizerRecipe(optimizer, lr=1e-2, momentum=0.9, weight_decay=5e-4, milestones=(5,))
    straight = toy_model()
    train_loop(straight, straight, ToyRegression(), toy_step, toy_opts(tmp_path / "a", 12, optimizer=recipe))
    first = toy_model()
    train_loop(first, first, ToyRegression(), toy_step, toy_opts(tmp_path / "b", 7, optimizer=recipe))
    resumed = toy_model()  # fresh weights: everything must come from OUT/last
    train_loop(resumed, resumed, ToyRegression(), toy_step,
               toy_opts(tmp_path / "b", 12, optimizer=recipe, resume=True))
    assert _same_weights(straight, resumed) == 0.0
    # 10 samples / batch 3 = 3 batches per epoch: step 7 stops mid-epoch 2
    _, meta = read_training_state(tmp_path / "b" / "last")
    assert meta["step"] == 12 and meta["data"] == {"epoch": 4, "batch_in_epoch": 0}
    history = json.loads((tmp_path / "b" / "history.json").read_text())
    assert [h["step"] for h in history] == [2, 4, 6, 7, 8, 10, 12]


def test_training_reduces_loss_on_a_fixed_batch(tmp_path):
    class Fixed(ToyRegression):
        def __getitem__(self, key):
            index, _ = tds.key_rng(key)
            return super().__getitem__(index)

    model = toy_model()
    opts = toy_opts(tmp_path, 30, log_every=1, optimizer=OptimizerRecipe("adam", lr=3e-2))
    result = train_loop(model, model, Fixed(n=3), toy_step, opts)
    losses = [h["loss"] for h in result.history]
    assert losses[-1] < 0.3 * losses[0]
    assert result.history[-1]["samples_per_s"] > 0


def test_amp_on_cpu_autocasts_to_bfloat16_and_keeps_float32_weights(tmp_path):
    seen = []

    def step(net, batch, i):
        out = net(batch["x"])
        seen.append((torch.is_autocast_enabled("cpu"), torch.get_autocast_dtype("cpu"), out.dtype))
        return ((out.float() - batch["y"]) ** 2).mean(), {}

    model = toy_model()
    before = [p.detach().clone() for p in model.parameters()]
    train_loop(model, model, ToyRegression(), step, toy_opts(tmp_path / "amp", 3, amp=True))
    assert seen == [(True, torch.bfloat16, torch.bfloat16)] * 3
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert any((p - b).abs().max() > 0 for p, b in zip(model.parameters(), before, strict=True))
    seen.clear()
    train_loop(model, model, ToyRegression(), step, toy_opts(tmp_path / "fp32", 1))
    assert seen == [(False, torch.bfloat16, torch.float32)]


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path):
    def nan_step(net, batch, step):
        loss, extras = toy_step(net, batch, step)
        return (loss * float("nan") if step == 5 else loss), extras

    model = toy_model()
    with pytest.raises(SVSError, match=r"loss is nan at step 6.*last good checkpoint .*step 4\)"):
        train_loop(model, model, ToyRegression(), nan_step, toy_opts(tmp_path, 10))
    tensors, meta = read_training_state(tmp_path / "last")
    assert meta["step"] == 4
    assert all(torch.isfinite(t).all() for t in tensors.values())
    # the kept state resumes: 4 good steps are replayed bit for bit
    reference = toy_model()
    train_loop(reference, reference, ToyRegression(), toy_step, toy_opts(tmp_path / "ref", 4))
    restored = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
    for k, v in reference.state_dict().items():
        assert torch.equal(v, restored[k])


def test_nan_before_any_checkpoint_says_so(tmp_path):
    def inf_step(net, batch, step):
        return toy_step(net, batch, step)[0] + float("inf"), {}

    model = toy_model()
    with pytest.raises(SVSError, match="no checkpoint was written yet"):
        train_loop(model, model, ToyRegression(), inf_step, toy_opts(tmp_path, 3))
    assert find_training_state(tmp_path) is None


def test_resume_errors(tmp_path):
    model = toy_model()
    with pytest.raises(SVSError, match="--resume: no training state"):
        train_loop(model, model, ToyRegression(), toy_step, toy_opts(tmp_path, 3, resume=True))
    train_loop(model, model, ToyRegression(), toy_step, toy_opts(tmp_path, 2))
    with pytest.raises(SVSError, match="batch_size 3, this run has 2"):
        train_loop(model, model, ToyRegression(), toy_step, toy_opts(tmp_path, 4, batch_size=2, resume=True))
    other = nn.Linear(4, 1)
    with pytest.raises(SVSError, match="does not match this model"):
        train_loop(other, other, ToyRegression(), toy_step, toy_opts(tmp_path, 4, resume=True))


def test_state_files_are_safetensors_and_json_only(tmp_path):
    model = toy_model()
    train_loop(model, model, ToyRegression(), toy_step, toy_opts(tmp_path, 4))
    files = sorted(p.name for p in (tmp_path / "last").iterdir())
    assert files == ["state.json", "state.safetensors"]
    assert not list(tmp_path.glob(".last*"))  # temp folders cleaned up
    _, meta = read_training_state(tmp_path / "last")
    assert isinstance(meta["rng"]["torch"], list) and isinstance(meta["rng"]["numpy"][1], list)


def test_crash_between_renames_falls_back_to_previous_state(tmp_path):
    model = toy_model()
    train_loop(model, model, ToyRegression(), toy_step, toy_opts(tmp_path, 4))
    os.replace(tmp_path / "last", tmp_path / ".last.old")
    assert find_training_state(tmp_path) == tmp_path / ".last.old"


def test_unwritable_out_dir(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    model = toy_model()
    with pytest.raises(SVSError, match="cannot create output folder"):
        train_loop(model, model, ToyRegression(), toy_step, toy_opts(blocker / "out", 2))
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(SVSError, match="not writable"):
            train_loop(model, model, ToyRegression(), toy_step, toy_opts(ro, 2))


def test_rng_state_round_trip():
    state = rng_state()
    a = (torch.rand(3), np.random.rand(3), __import__("random").random())
    set_rng_state(json.loads(json.dumps(state)))
    b = (torch.rand(3), np.random.rand(3), __import__("random").random())
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_sampler_shards_and_resumes_mid_epoch():
    ds = ToyRegression(n=10)
    full = [i for i, _ in ResumableSampler(ds, 1, 0, seed=3)]
    assert sorted(full) == list(range(10))
    s = ResumableSampler(ds, 1, 0, seed=3)
    s.set_position(0, 4)
    assert [i for i, _ in s] == full[4:]
    ranks = [[i for i, _ in ResumableSampler(ds, 2, r, seed=3)] for r in range(2)]
    assert not set(ranks[0]) & set(ranks[1]) and len(ranks[0]) == len(ranks[1]) == 5
    e1 = ResumableSampler(ds, 1, 0, seed=3)
    e1.set_epoch(1)
    keys = list(e1)
    assert keys[0][1] == (3, 1) and [i for i, _ in keys] != full


def test_weights_hash_detects_any_change():
    a, b = toy_model(), toy_model()
    assert weights_hash(a) == weights_hash(b)
    with torch.no_grad():
        b[0].bias[0] += 1e-7
    assert weights_hash(a) != weights_hash(b)


def test_rerun_log_has_curves_and_samples(tmp_path):
    from rerun import chunk

    model = toy_model()
    rrd = tmp_path / "curves.rrd"
    opts = toy_opts(tmp_path / "out", 4, rerun_path=rrd, sample_every=2)
    result = train_loop(model, model, ToyRegression(), toy_step, opts,
                        sample_fn=lambda net, batch: {"img": np.zeros((4, 5, 3), np.uint8)})
    rows: dict[str, list] = {}
    for c in chunk.RrdReader(rrd).stream().to_chunks():
        rb = c.to_record_batch()
        if "step" in rb.schema.names:
            rows.setdefault(c.entity_path, []).extend(rb.column("step").to_pylist())
            if c.entity_path == "/train/loss":
                logged = [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
                assert logged == pytest.approx([h["loss"] for h in result.history])
    assert rows["/train/loss"] == [2, 4] and rows["/samples/img"] == [2, 4]
    assert not list(tmp_path.glob(".curves*"))  # written beside, then renamed


# ----------------------------------------------------------------------------- recipes


def test_paper_recipe_holds_the_papers_numbers():
    paper = get_recipe("paper")
    vsn, smn, e2e = paper.stage("vsn").optimizer, paper.stage("smn").optimizer, paper.stage("e2e").optimizer
    assert (vsn.name, vsn.lr, vsn.momentum, vsn.weight_decay, vsn.milestones, vsn.gamma) == \
        ("sgd", 2e-4, 0.9, 5e-4, (80_000, 160_000), 0.5)
    assert (vsn.bias_lr_mult, vsn.bias_decay_mult, vsn.adam_eps) == (2.0, 0.0, 1e-4)
    assert paper.stage("vsn").batch_size == 2
    assert (smn.name, smn.lr, smn.betas) == ("adam", 1e-4, (0.9, 0.999))
    assert (e2e.name, e2e.lr, e2e.momentum, e2e.weight_decay) == ("sgd", 5e-5, 0.9, 5e-4)
    assert paper.stage("e2e").vsn_loss_weight == 0.01
    assert [s.name for s in RECIPES["tiny"].stages] == ["tiny-vsn", "tiny-smn-match", "tiny-smn", "tiny-e2e",
                                                        "tiny-real-smn", "tiny-real-vsn", "tiny-real-e2e"]
    assert {s.data for s in RECIPES["tiny"].stages[4:]} == {"real-pairs"}


def test_paper_vsn_schedule_is_the_authors_caffe_step_policy():
    # ViewSyn_solver: lr_policy "step", stepsize 80000, gamma 0.5 -> base_lr * 0.5 ** (iter // 80000)
    stage = get_recipe("paper").stage("vsn")
    for step in (0, 79_999, 80_000, 159_999, 160_000, 199_999):
        assert lr_factor(step, stage.optimizer) == 0.5 ** (step // 80_000), step


def test_bias_multipliers_make_a_second_group_and_scale_the_bias_step():
    recipe = OptimizerRecipe("sgd", lr=0.1, momentum=0.0, weight_decay=0.5, milestones=(1,),
                             bias_lr_mult=2.0, bias_decay_mult=0.0)
    net = nn.Linear(3, 1)
    with torch.no_grad():
        net.weight.fill_(1.0)
        net.bias.fill_(1.0)
    opt = build_optimizer(list(net.named_parameters()), recipe)
    assert [len(g["params"]) for g in opt.param_groups] == [1, 1]
    assert opt.param_groups[1]["params"][0] is net.bias
    sched = build_scheduler(opt, recipe)
    net(torch.zeros(1, 3)).sum().backward()  # d/dweight = 0, d/dbias = 1
    opt.step()
    # weight: only its decay (0.1 * 0.5 * 1); bias: twice the lr, no decay (2 * 0.1 * 1)
    assert float(net.weight[0, 0]) == pytest.approx(1.0 - 0.1 * 0.5)
    assert float(net.bias[0]) == pytest.approx(1.0 - 0.2)
    sched.step()
    assert [g["lr"] for g in opt.param_groups] == pytest.approx([0.05, 0.1])  # both halve at the milestone
    # at 1 / 1 every parameter is in one group (the checkpoints' training state as before)
    assert len(build_optimizer(list(net.parameters()), OptimizerRecipe("adam")).param_groups) == 1
    assert build_optimizer(list(net.parameters()), OptimizerRecipe("adam", adam_eps=1e-4)).defaults["eps"] == 1e-4


def test_resume_with_bias_groups_equals_uninterrupted_run(tmp_path):
    recipe = OptimizerRecipe("sgd", lr=1e-2, momentum=0.9, weight_decay=5e-4, milestones=(5,),
                             bias_lr_mult=2.0, bias_decay_mult=0.0)
    straight = toy_model()
    train_loop(straight, straight, ToyRegression(), toy_step, toy_opts(tmp_path / "a", 10, optimizer=recipe))
    first = toy_model()
    train_loop(first, first, ToyRegression(), toy_step, toy_opts(tmp_path / "b", 6, optimizer=recipe))
    resumed = toy_model()
    train_loop(resumed, resumed, ToyRegression(), toy_step,
               toy_opts(tmp_path / "b", 10, optimizer=recipe, resume=True))
    assert _same_weights(straight, resumed) == 0.0


def test_override_keeps_schedule_in_absolute_steps_and_validates():
    s = get_recipe("tiny").stage("smn")
    short = override(s, steps=5, lr=1e-5)
    assert short.optimizer.milestones == s.optimizer.milestones and short.optimizer.lr == 1e-5
    assert short.steps == 5 and short.curriculum_steps == s.steps
    assert get_recipe("tiny").stage("smn", "synth-driving").name == "tiny-smn"
    assert get_recipe("tiny").stage("smn", "kitti2015").name == "tiny-smn-match"
    with pytest.raises(SVSError, match="--steps"):
        override(s, steps=0)
    with pytest.raises(SVSError, match="unknown --data"):
        override(s, data="imagenet")
    # the authors' BN stage: Adam at 2e-4 in place of the paper VSN stage's SGD, same schedule
    paper_vsn = get_recipe("paper").stage("vsn")
    bn = override(paper_vsn, optimizer="adam", lr=2e-4)
    assert bn.optimizer.name == "adam" and bn.optimizer.lr == 2e-4
    assert bn.optimizer.milestones == paper_vsn.optimizer.milestones == (80_000, 160_000)
    assert bn.optimizer.adam_eps == 1e-4  # the authors' Adam (delta 1e-4) in their BN stage
    assert override(paper_vsn, optimizer="adam").optimizer.lr == paper_vsn.optimizer.lr
    with pytest.raises(SVSError, match="unknown --optimizer"):
        override(s, optimizer="lbfgs")
    assert override(s, crop_jitter=0.5).crop_jitter == 0.5 and override(s).crop_jitter == s.crop_jitter
    with pytest.raises(SVSError, match="--crop-jitter"):
        override(s, crop_jitter=-0.1)
    assert override(s, real_repeat=2).real_repeat == 2
    assert override(s, sequence_balance=True).sequence_balance and not override(s).sequence_balance
    with pytest.raises(SVSError, match="--real-repeat"):
        override(s, real_repeat=0)


# ----------------------------------------------------------------------------- datasets


def fake_sample(mode: str, seed: int, size_wh: tuple[int, int], rig: str = "kitti") -> StereoSample:
    """A fronto-parallel textured plane at a per-seed constant disparity (fast SVS-Synth stand-in)."""
    w, h = size_wh
    rng = np.random.default_rng(seed)
    d = int(rng.integers(3, 9))
    tex = (rng.random((h, w + d, 3)) * 255).astype(np.uint8)
    left, right = tex[:, d:], tex[:, :w]  # right(x) = left(x - d)
    disp = np.full((h, w), float(d), np.float32)
    return StereoSample(left=np.ascontiguousarray(left), right=np.ascontiguousarray(right), disparity_px=disp,
                        valid=np.ones((h, w), bool), camera=kitti_default_camera(w, h), source_id=f"fake/{seed}")


@pytest.fixture
def fake_synth(monkeypatch):
    monkeypatch.setattr(tds, "render_sample", fake_sample)


def test_scene_cache_round_trip_and_reuse(tmp_path, fake_synth):
    src = tds.SynthSource("driving", 3, (64, 32), 0, tmp_path)
    src.prerender(workers=1, progress=False)
    paths = sorted((tmp_path).rglob("*.npz"))
    assert len(paths) == 3
    s = src[1]
    ref = fake_sample("driving", 1, (64, 32))
    assert np.array_equal(s.left, ref.left) and np.array_equal(s.disparity_px, ref.disparity_px)
    assert s.camera == ref.camera
    mtime = paths[0].stat().st_mtime_ns
    src.prerender(workers=1, progress=False)  # nothing re-rendered
    assert paths[0].stat().st_mtime_ns == mtime


def test_seed_ranges_keep_test_scenes_out():
    assert tds.TEST_SEED_OFFSET == 10_000_000 and tds.VAL_SEED_OFFSET < tds.TEST_SEED_OFFSET
    tds.check_train_seeds(0, 1000)
    with pytest.raises(SVSError, match="must lie in"):
        tds.check_train_seeds(tds.VAL_SEED_OFFSET - 2, 5)


def test_stage_datasets_shapes_and_determinism(fake_synth):
    src = tds.SynthSource("driving", 2, (640, 192), 0)
    vsn = tds.VSNTrainSet(src, (320, 96))
    a, b = vsn[(1, (0, 0))], vsn[(1, (0, 0))]
    assert a["left"].shape == (3, 96, 320) and a["left"].min() >= 0 and a["left"].max() <= 1
    assert torch.equal(a["left"], b["left"])
    assert not torch.equal(a["left"], vsn[(1, (0, 1))]["left"])  # another epoch, another augmentation
    smn = tds.SMNTrainSet(src, (640, 192))[(0, (0, 0))]
    ref = fake_sample("driving", 0, (640, 192))
    assert smn["disparity"].shape == (1, 192, 640) and smn["valid"].dtype == torch.bool
    assert torch.allclose(smn["disparity"], torch.full_like(smn["disparity"], float(ref.disparity_px[0, 0])))
    e2e = tds.E2ETrainSet(src, (320, 96), (640, 192))[(0, (0, 0))]
    assert e2e["left_vsn"].shape == (3, 96, 320) and e2e["left_smn"].shape == (3, 192, 640)
    # e2e scales by s in [1.05, 1.3] x ~0.97: the disparity grows by the same factor
    factor = e2e["disparity"].max().item() / ref.disparity_px[0, 0]
    assert 1.0 < factor < 1.3


def test_open_source_errors(tmp_path):
    with pytest.raises(SVSError, match="needs --root"):
        tds.open_source("kitti2015", None, (64, 32))
    with pytest.raises(SVSError, match="not found"):
        tds.open_source("sceneflow", tmp_path / "nope", (64, 32))


# ----------------------------------------------------------------------------- CLI


def _svs(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "svs_model.cli.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, message", [
    (["train", "bogus", "--out", "o"], "unknown stage 'bogus'"),
    (["train", "vsn", "--out", "o", "--preset", "huge"], "unknown preset 'huge'"),
    (["train", "vsn", "--out", "o", "--data", "imagenet"], "unknown --data 'imagenet'"),
    (["train", "vsn", "--out", "o", "--steps", "0"], "--steps must be >= 1"),
    (["train", "vsn", "--out", "o", "--resume", "--device", "cpu"], "--resume: no training state"),
    (["train", "e2e", "--out", "o", "--device", "cpu"], "needs --vsn-from"),
    (["train", "smn", "--out", "o", "--data", "kitti2015"], "needs --root"),
    (["train", "recipe", "--out", "o", "--data", "kitti2015"], "sets --data"),
    (["train", "vsn", "--out", "o", "--rerun", "x.txt"], "expected a .rrd"),
    (["train", "smn", "--out", "o", "--recipe-stage", "tiny-real-vsn"], "not a smn stage of the tiny recipe"),
    (["train", "smn", "--out", "o", "--recipe-stage", "nope"], "not a smn stage of the tiny recipe"),
    (["train", "recipe", "--out", "o", "--recipe-stage", "tiny-smn-match"], "drop it for `train recipe`"),
    (["train", "e2e", "--out", "o", "--device", "cpu", "--vsn-from", "nope", "--smn-from", "nope"],
     "checkpoint 'nope' not found"),
])
def test_cli_bad_input_raises_svserror(tmp_path, monkeypatch, args, message):
    from typer.testing import CliRunner

    from svs_model.cli.main import app

    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, SVSError), result.output
    assert message in str(result.exception) and "\n" not in str(result.exception)


def test_cli_error_is_one_line_exit_2(tmp_path):
    (tmp_path / "f").write_text("x")
    r = _svs("train", "vsn", "--out", str(tmp_path / "f" / "o"), "--device", "cpu", cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "cannot create output folder" in lines[0]


# ----------------------------------------------------------------------------- stages


def _invoke(args: list[str]):
    from typer.testing import CliRunner

    from svs_model.cli.main import app

    result = CliRunner().invoke(app, args)
    if result.exception is not None:
        raise result.exception
    return result


def test_three_stages_chain_into_loadable_checkpoints(tmp_path, fake_synth):
    from svs_model.checkpoint import load_checkpoint

    common = ["--preset", "tiny", "--steps", "1", "--batch-size", "1", "--num-scenes", "4", "--device", "cpu",
              "--workers", "0", "--no-progress"]
    _invoke(["train", "vsn", "--out", str(tmp_path / "v"), *common])
    _invoke(["train", "smn", "--data", "synth-flying", "--out", str(tmp_path / "s"), *common])
    vsn_ckpt, smn_ckpt = tmp_path / "v" / "tiny-vsn", tmp_path / "s" / "tiny-smn"
    _invoke(["train", "e2e", "--out", str(tmp_path / "e"), "--vsn-from", str(vsn_ckpt), "--smn-from", str(smn_ckpt),
             *common])
    model, info = load_checkpoint(tmp_path / "e" / "tiny-e2e", preset="tiny", stage="e2e")
    assert info["step"] == 1 and info["preset"] == "tiny" and info["training_data"]["data"] == "synth-driving"
    assert {"epe_px", "d1_all_pct", "vsn_psnr_db"} <= set(info["metrics"])
    assert info["sizes"] == {"vsn_wh": [320, 96], "smn_wh": [640, 192], "num_disparities": 33}
    assert info["wall_time_s"] >= 0 and info["vsn_from"] == vsn_ckpt.name  # by name, no machine path
    vsn_info = json.loads((vsn_ckpt / "config.json").read_text())
    assert vsn_info["stage"] == "vsn" and "vsn_psnr_db" in vsn_info["metrics"]
    # e2e starts from the stage-1 weights: the VSN moved by one small step only
    vsn_model, _ = load_checkpoint(vsn_ckpt)
    drift = max((a - b).abs().max().item() for a, b in zip(vsn_model.vsn.state_dict().values(),
                                                           model.vsn.state_dict().values(), strict=True))
    assert 0 < drift < 0.05


def test_recipe_stage_option_runs_the_named_stage(tmp_path, fake_synth):
    from svs_model.checkpoint import load_checkpoint

    _invoke(["train", "smn", "--recipe-stage", "tiny-smn-match", "--steps", "1", "--batch-size", "1",
             "--num-scenes", "4", "--device", "cpu", "--workers", "0", "--no-progress", "--out", str(tmp_path / "m")])
    _, info = load_checkpoint(tmp_path / "m" / "tiny-smn", preset="tiny", stage="smn")
    assert info["name"] == "tiny-smn-match" and info["recipe"]["crop_wh"] == [384, 128]
    assert info["training_data"]["data"] == "synth-flying"


def test_batchnorm_vsn_stage_continues_without_bn_folded(tmp_path, fake_synth):
    """The authors' two VSN phases (docs/method.md): `train vsn --batchnorm`, then `train vsn --vsn-from` that
    checkpoint without BN. The second run starts from exactly the BN network's function."""
    from svs_model.checkpoint import load_checkpoint, load_parts_from
    from svs_model.config import get_preset
    from svs_model.networks import SVSNet

    common = ["--preset", "tiny", "--steps", "2", "--batch-size", "2", "--num-scenes", "4", "--device", "cpu",
              "--workers", "0", "--no-progress"]
    _invoke(["train", "vsn", "--batchnorm", "--optimizer", "sgd", "--lr", "2e-4", "--out", str(tmp_path / "bn"),
             *common])
    bn_model, bn_info = load_checkpoint(tmp_path / "bn" / "tiny-vsn")
    assert bn_info["config"]["vsn"]["batchnorm"] is True
    assert bn_info["recipe"]["optimizer"]["name"] == "sgd" and bn_info["recipe"]["optimizer"]["lr"] == 2e-4
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in bn_model.modules())

    plain = SVSNet(get_preset("tiny")).eval()
    info = load_parts_from(plain, tmp_path / "bn" / "tiny-vsn", ("vsn",), preset="tiny")
    assert info["batchnorm_folded"] is True
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in plain.modules())
    x = torch.rand(1, 3, 96, 320)
    with torch.no_grad():
        want, got = bn_model.eval().vsn(x), plain.vsn(x)
    torch.testing.assert_close(got["prob"], want["prob"], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(got["right"], want["right"], atol=1e-4, rtol=1e-4)

    _invoke(["train", "vsn", "--vsn-from", str(tmp_path / "bn" / "tiny-vsn"), "--out", str(tmp_path / "v2"),
             *common])
    _, info2 = load_checkpoint(tmp_path / "v2" / "tiny-vsn")
    assert info2["config"]["vsn"]["batchnorm"] is False and info2["step"] == 2
    with pytest.raises(SVSError, match="vsn stage only"):
        _invoke(["train", "smn", "--batchnorm", "--data", "synth-flying", "--out", str(tmp_path / "s"), *common])


def test_smn_overfits_a_fixed_batch():
    from svs_model.config import get_preset
    from svs_model.networks.svsnet import SVSNet
    from svs_model.train.losses import multiscale_disparity_loss

    torch.manual_seed(0)
    model = SVSNet(get_preset("tiny"))
    s = fake_sample("driving", 0, (256, 128))  # any multiple of 64 works; small is quick
    left, right = tds.image_tensor(s.left)[None], tds.image_tensor(s.right)[None]
    disp, valid = tds.disparity_tensors(s)
    opt = torch.optim.Adam(model.smn.parameters(), lr=1e-3)
    losses = []
    for _ in range(6):
        loss, _ = multiscale_disparity_loss(model.smn(left, right), disp[None], valid[None])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0], losses


def write_fake_kitti2015(root: Path, n: int, size_wh: tuple[int, int] = (640, 192)) -> Path:
    """A KITTI 2015 standard layout of ``n`` textured-plane frames with sparse 16-bit GT."""
    from svs_model.io_utils import write_image_rgb, write_kitti_disparity

    base = root / "training"
    for i in range(n):
        s = fake_sample("driving", i, size_wh)
        name = f"{i:06d}_10.png"
        write_image_rgb(base / "image_2" / name, s.left)
        write_image_rgb(base / "image_3" / name, s.right)
        sparse = s.disparity_px.copy()
        sparse[::2] = 0  # every other row has no measurement, as KITTI's holes
        write_kitti_disparity(base / "disp_occ_0" / name, sparse)
    return root


@pytest.mark.slow
def test_cli_smn_resume_equals_straight_run(tmp_path):
    from safetensors.torch import load_file

    data = write_fake_kitti2015(tmp_path / "kitti", 4)
    common = ["train", "smn", "--preset", "tiny", "--data", "kitti2015", "--root", str(data), "--batch-size", "1",
              "--device", "cpu", "--workers", "0", "--no-progress"]
    r = _svs(*common, "--steps", "4", "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _svs(*common, "--steps", "2", "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _svs(*common, "--steps", "4", "--out", str(tmp_path / "b"), "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    a = load_file(str(tmp_path / "a" / "tiny-smn" / "model.safetensors"))
    b = load_file(str(tmp_path / "b" / "tiny-smn" / "model.safetensors"))
    assert a.keys() == b.keys() and all(k.split(".")[0] in ("smn", "upsample") for k in a)
    assert max((a[k] - b[k]).abs().max().item() for k in a) <= 1e-6
    info = json.loads((tmp_path / "b" / "tiny-smn" / "config.json").read_text())
    assert info["step"] == 4 and info["stage"] == "smn" and info["training_data"]["sparse_gt"]
    assert {"epe_px", "d1_all_pct"} <= set(info["metrics"])


@pytest.mark.slow
def test_cli_recipe_runs_all_stages_and_resume_skips_finished(tmp_path):
    """The tiny recipe end to end on real SVS-Synth scenes, 1 step per stage."""
    args = ["train", "recipe", "--preset", "tiny", "--out", str(tmp_path / "r"), "--steps", "1", "--batch-size", "1",
            "--num-scenes", "4", "--device", "cpu", "--no-progress"]
    r = _svs(*args, cwd=tmp_path, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    names = ["tiny-vsn", "tiny-smn-match", "tiny-smn", "tiny-e2e"]
    infos = {n: json.loads((tmp_path / "r" / n / "config.json").read_text()) for n in names}
    assert [infos[n]["stage"] for n in names] == ["vsn", "smn", "smn", "e2e"]
    assert infos["tiny-smn"]["smn_from"].endswith("tiny-smn-match")
    assert infos["tiny-e2e"]["vsn_from"].endswith("tiny-vsn") and infos["tiny-e2e"]["smn_from"].endswith("tiny-smn")
    assert len(list((tmp_path / "r" / "synth-cache").rglob("*.npz"))) == 2 * (4 + 1)
    stamp = (tmp_path / "r" / "tiny-e2e" / "model.safetensors").stat().st_mtime_ns
    r = _svs(*args, "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "r" / "tiny-e2e" / "model.safetensors").stat().st_mtime_ns == stamp


# ----------------------------------------------------------------------------- issue 12: lost work


def _signal_at(step_to_signal: int, signum: int):
    """toy_step that signals its own process during step ``step_to_signal`` (0-based)."""
    def step(net, batch, step):
        if step == step_to_signal:
            os.kill(os.getpid(), signum)
        return toy_step(net, batch, step)
    return step


# slow target: after ONNX Runtime / OpenVINO have loaded in the same pytest process (the
# default suite runs test_onnx first), a self-sent SIGTERM ends pytest itself
@pytest.mark.slow
@pytest.mark.parametrize("signame, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_signal_finishes_the_step_saves_and_resumes_bit_exactly(tmp_path, signame, code):
    """SIGTERM / SIGINT mid-run: the step finishes, the state is saved (long before
    ckpt_every), the loop exits 128 + signal; --resume continues bit for bit."""
    import signal

    signum = getattr(signal, signame)
    straight = toy_model()
    train_loop(straight, straight, ToyRegression(), toy_step, toy_opts(tmp_path / "a", 12, ckpt_every=1000))
    first = toy_model()
    before = signal.getsignal(signum)
    with pytest.raises(SystemExit) as exc:
        train_loop(first, first, ToyRegression(), _signal_at(4, signum),
                   toy_opts(tmp_path / "b", 12, ckpt_every=1000))
    assert exc.value.code == code
    assert signal.getsignal(signum) == before  # the loop's handler is gone again
    _, meta = read_training_state(tmp_path / "b" / "last")
    assert meta["step"] == 5  # the signalled step (the 5th) was finished, then saved
    resumed = toy_model()
    train_loop(resumed, resumed, ToyRegression(), toy_step,
               toy_opts(tmp_path / "b", 12, ckpt_every=1000, resume=True))
    assert _same_weights(straight, resumed) == 0.0


def test_state_is_saved_on_a_time_interval(tmp_path):
    """A crash long before ckpt_every still leaves the state of a recent step (kill -9 at
    step 20 of a 200-step interval used to leave nothing to resume)."""
    def crashes(net, batch, step):
        if step == 6:
            raise RuntimeError("killed")
        return toy_step(net, batch, step)

    model = toy_model()
    with pytest.raises(RuntimeError, match="killed"):
        train_loop(model, model, ToyRegression(), crashes,
                   toy_opts(tmp_path, 40, ckpt_every=1000, ckpt_minutes=1e-9))
    _, meta = read_training_state(find_training_state(tmp_path))
    assert meta["step"] == 6
    with pytest.raises(RuntimeError, match="killed"):  # 0 = by steps only: nothing was saved
        train_loop(model, model, ToyRegression(), crashes,
                   toy_opts(tmp_path / "c", 40, ckpt_every=1000, ckpt_minutes=0))
    assert find_training_state(tmp_path / "c") is None


_KILLED_RUN = """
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
train_loop(m, m, ToyRegression(), slow_step, toy_opts(Path({out!r}), 200, ckpt_every=1000))
"""


def test_sigterm_from_outside_saves_and_exits_143(tmp_path):
    """A real SIGTERM to a training process (as `kill PID` or a scheduler sends it)."""
    import signal
    import time

    script = _KILLED_RUN.format(tests=str(REPO / "tests"), out=str(tmp_path / "b"))
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.time() + 60
        while time.time() < deadline:  # wait for the third step
            line = proc.stdout.readline()
            if not line or line.strip() == "2":
                break
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err[-2000:]
    assert "Traceback" not in err and "training state saved in" in err and "--resume" in err
    _, meta = read_training_state(tmp_path / "b" / "last")
    done = meta["step"]
    assert 3 <= done < 200
    straight = toy_model()
    train_loop(straight, straight, ToyRegression(), toy_step, toy_opts(tmp_path / "a", done + 4))
    resumed = toy_model()
    train_loop(resumed, resumed, ToyRegression(), toy_step, toy_opts(tmp_path / "b", done + 4, resume=True))
    assert _same_weights(straight, resumed) == 0.0


def test_cli_ckpt_options_reach_the_loop(tmp_path, monkeypatch):
    """--ckpt-every / --ckpt-minutes set the stage recipe the loop reads (single stage and recipe)."""
    from typer.testing import CliRunner

    import svs_model.train.stages as stages
    from svs_model.cli.main import app

    seen = {}
    monkeypatch.setattr(stages, "run_stage", lambda run: seen.setdefault("stage", run.recipe))
    monkeypatch.setattr(stages, "run_recipe", lambda *a, **k: seen.setdefault("recipe", k))
    r = CliRunner().invoke(app, ["train", "smn", "--out", str(tmp_path), "--ckpt-every", "7",
                                 "--ckpt-minutes", "0.5"])
    assert r.exit_code == 0, r.output
    assert (seen["stage"].ckpt_every, seen["stage"].ckpt_minutes) == (7, 0.5)
    r = CliRunner().invoke(app, ["train", "recipe", "--out", str(tmp_path), "--ckpt-every", "9"])
    assert r.exit_code == 0, r.output
    assert seen["recipe"]["ckpt_every"] == 9 and seen["recipe"]["ckpt_minutes"] is None
    assert get_recipe("tiny").stage("smn", None).ckpt_minutes == 5.0


@pytest.mark.slow
def test_cli_train_ctrl_c_saves_and_resume_equals_straight_run(tmp_path):
    """`svs train` end to end: Ctrl+C (SIGINT) after the first timed save exits 130 with
    the state in OUT/last; --resume reaches the straight run's weights."""
    import signal
    import time

    from safetensors.torch import load_file

    data = write_fake_kitti2015(tmp_path / "kitti", 4)
    common = ["train", "smn", "--preset", "tiny", "--data", "kitti2015", "--root", str(data), "--batch-size", "1",
              "--device", "cpu", "--workers", "0", "--no-progress", "--steps", "8", "--ckpt-every", "1000"]
    r = _svs(*common, "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "svs_model.cli.main", *common, "--out", str(tmp_path / "b"),
                             "--ckpt-minutes", "1e-6"], cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while find_training_state(tmp_path / "b") is None and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "continue with --resume" in err
    assert not (tmp_path / "b" / "tiny-smn").exists()  # no checkpoint of an unfinished run
    r = _svs(*common, "--out", str(tmp_path / "b"), "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    a = load_file(str(tmp_path / "a" / "tiny-smn" / "model.safetensors"))
    b = load_file(str(tmp_path / "b" / "tiny-smn" / "model.safetensors"))
    assert max((a[k] - b[k]).abs().max().item() for k in a) <= 1e-6  # as the resume test above


def test_the_retired_width_probe_preset_says_where_it_went():
    from svs_model.config import PRESETS, get_preset
    from svs_model.errors import SVSError

    assert "small" not in PRESETS and "small" not in RECIPES
    for get in (get_preset, get_recipe):
        with pytest.raises(SVSError, match="preset 'small' was retired.*docs/results.md"):
            get("small")
    with pytest.raises(SVSError, match="unknown preset 'huge'; choose one of"):
        get_preset("huge")
