"""The generic training loop: optimiser, schedule, checkpoints, exact resume, NaN guard,
DistributedDataParallel and progress.

Exact resume rests on three rules:
- the data order is a pure function of (seed, epoch): ``ResumableSampler`` shuffles with a
  generator seeded from them (as ``DistributedSampler`` does) and skips the batches
  already consumed in the current epoch;
- each sample's augmentation draws from ``numpy.random.default_rng([seed, epoch, index])``
  (the sampler hands ``(index, (seed, epoch))`` to the dataset), so worker processes and
  their seeds do not matter;
- the DataLoader gets its own generator, so building one mid-epoch does not consume the
  global torch RNG, whose state (with numpy's, python's and CUDA's) is checkpointed.

The training state lives in ``OUT/last/``: ``state.safetensors`` (model and optimiser
tensors) + ``state.json`` (step, scheduler, scaler, RNG states as lists, data position,
history). Never pickle. A save writes a new folder beside and renames it into place, so a
complete state is on disk at every instant; resume takes the newest complete one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import random
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from svs_model.errors import SVSError
from svs_model.io_utils import apply_default_mode, atomic_path
from svs_model.signals import ignore_stop_signals
from svs_model.train.recipes import OptimizerRecipe

LAST = "last"
_LAST_OLD = ".last.old"
STATE_TENSORS = "state.safetensors"
STATE_JSON = "state.json"
# Set to a folder to make every rank write ``rank{r}.json`` with a hash of its final
# weights (the DDP test compares them).
HASH_DIR_ENV = "SVS_WEIGHT_HASH_DIR"

StepFn = Callable[[nn.Module, dict, int], tuple[torch.Tensor, dict]]
SampleFn = Callable[[nn.Module, dict], dict]


# ----------------------------------------------------------------------------- devices / DDP


@dataclass(frozen=True)
class DistInfo:
    """Process placement. world_size 1 = a plain single-process run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def resolve_device(choice: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` without CUDA -> SVSError."""
    if choice not in ("auto", "cpu", "cuda"):
        raise SVSError(f"unknown --device {choice!r}; choose auto, cpu or cuda")
    if choice == "cpu" or (choice == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise SVSError("--device cuda: no CUDA device is available (use --device cpu or auto)")
    return torch.device("cuda", local_rank % torch.cuda.device_count())


def init_distributed(device_choice: str = "auto") -> DistInfo:
    """Join the process group torchrun set up (gloo on CPU, nccl on GPU), if any."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_choice, local_rank)
    if world_size > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistInfo(rank=rank, world_size=world_size, local_rank=local_rank, device=device)


# ----------------------------------------------------------------------------- data order


class ResumableSampler(DistributedSampler):
    """``DistributedSampler`` that can start mid-epoch and tags indices with (seed, epoch).

    Yields ``(index, (seed, epoch))``; the dataset seeds the sample's augmentation from it.
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int, shuffle: bool = True):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=True)
        self.skip = 0

    def set_position(self, epoch: int, skip_samples: int) -> None:
        self.set_epoch(epoch)
        self.skip = skip_samples

    def __iter__(self) -> Iterator[tuple[int, tuple[int, int]]]:
        indices = list(super().__iter__())[self.skip:]
        return iter([(int(i), (self.seed, self.epoch)) for i in indices])

    def __len__(self) -> int:
        return self.num_samples - self.skip


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """Global RNG states as JSON-friendly lists."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    state = {
        "torch": torch.get_rng_state().tolist(),
        "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }
    if torch.cuda.is_available():
        state["cuda"] = [s.tolist() for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
    n = state["numpy"]
    np.random.set_state((n[0], np.asarray(n[1], dtype=np.uint32), n[2], n[3], n[4]))
    p = state["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]])


# ----------------------------------------------------------------------------- optimiser


def param_groups(named: list[tuple[str, nn.Parameter]], recipe: OptimizerRecipe) -> list[dict]:
    """Optimiser groups: one of every parameter, or, where the recipe gives the biases their
    own multipliers (Caffe's per-blob ``lr_mult`` / ``decay_mult``), weights then biases."""
    if recipe.bias_lr_mult == 1.0 and recipe.bias_decay_mult == 1.0:
        return [{"params": [p for _, p in named]}]
    is_bias = [n.rsplit(".", 1)[-1] == "bias" for n, _ in named]
    biases = [p for (_, p), b in zip(named, is_bias, strict=True) if b]
    weights = [p for (_, p), b in zip(named, is_bias, strict=True) if not b]
    return [{"params": weights},
            {"params": biases, "lr": recipe.lr * recipe.bias_lr_mult,
             "weight_decay": recipe.weight_decay * recipe.bias_decay_mult}]


def build_optimizer(params: list[nn.Parameter] | list[tuple[str, nn.Parameter]],
                    recipe: OptimizerRecipe) -> torch.optim.Optimizer:
    """The recipe's optimiser over ``params`` (plain, or (name, parameter) pairs, which the
    bias multipliers need; see ``param_groups``)."""
    named = [(p if isinstance(p, tuple) else ("", p)) for p in params]
    groups = param_groups(named, recipe)
    if recipe.name == "sgd":
        return torch.optim.SGD(groups, lr=recipe.lr, momentum=recipe.momentum, weight_decay=recipe.weight_decay)
    if recipe.name == "adam":
        return torch.optim.Adam(groups, lr=recipe.lr, betas=tuple(recipe.betas), eps=recipe.adam_eps,
                                weight_decay=recipe.weight_decay)
    raise SVSError(f"unknown optimiser {recipe.name!r}; choose sgd or adam")


def lr_factor(step: int, recipe: OptimizerRecipe) -> float:
    """Learning-rate multiplier after ``step`` optimiser steps: warm-up, then x gamma per milestone."""
    warm = min(1.0, (step + 1) / recipe.warmup_steps) if recipe.warmup_steps > 0 else 1.0
    passed = sum(1 for m in recipe.milestones if step >= m)
    return warm * recipe.gamma ** passed


def build_scheduler(optimizer: torch.optim.Optimizer, recipe: OptimizerRecipe) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, recipe))


# ----------------------------------------------------------------------------- state files


def _optimizer_to_flat(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict] = {}
    for idx, st in sd["state"].items():
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"optim.{idx}.{key}"] = value.detach().cpu().contiguous().clone()
            else:
                scalars.setdefault(str(idx), {})[key] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _optimizer_from_flat(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, idx, key = name.split(".", 2)
            state.setdefault(int(idx), {})[key] = value
    for idx, st in meta["scalars"].items():
        state.setdefault(int(idx), {}).update(st)
    return {"state": state, "param_groups": meta["param_groups"]}


def _json_default(o):
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if torch.is_tensor(o):
        return o.tolist()
    return None  # functions (LambdaLR's lr_lambdas) are rebuilt from the recipe


def _fsync(path: Path) -> None:
    """Flush a file or folder to the disk (a power cut must not leave a renamed, empty file)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_training_state(out_dir: Path, tensors: dict[str, torch.Tensor], meta: dict) -> Path:
    """Make a new state folder ``out_dir/last``, keeping a complete state on disk at every
    instant: the new one is written into ``.last.tmp.*`` (state.json last, renamed into it,
    so a folder with a state.json is complete), then ``last`` becomes ``.last.old``, the new
    folder becomes ``last``, and only then are the older ones removed. A kill anywhere
    leaves at least one complete state, which ``find_training_state`` finds."""
    from svs_model.io_utils import write_error_reason

    tmp = Path(tempfile.mkdtemp(prefix=".last.tmp.", dir=out_dir))
    try:
        save_file(tensors, str(tmp / STATE_TENSORS))
        part = tmp / f".{STATE_JSON}.part"
        part.write_text(json.dumps(meta, default=_json_default))
        _fsync(tmp / STATE_TENSORS)
        _fsync(part)
        os.replace(part, tmp / STATE_JSON)
        apply_default_mode(tmp)
        _fsync(tmp)
        last, old = out_dir / LAST, out_dir / _LAST_OLD
        if last.exists():
            if old.exists():
                shutil.rmtree(old)   # older than last, which stays complete meanwhile
            os.replace(last, old)
        # (when last is missing, .last.old or a .last.tmp.* of an interrupted save holds the
        # newest state: nothing is removed before the new one is in place)
        os.replace(tmp, last)
        _fsync(out_dir)
        shutil.rmtree(old, ignore_errors=True)
        for stale in out_dir.glob(".last.tmp.*"):  # interrupted saves, all older than this one
            shutil.rmtree(stale, ignore_errors=True)
    except (OSError, SafetensorError) as e:
        reason = write_error_reason(e, out_dir) if isinstance(e, OSError) else str(e)
        found = find_training_state(out_dir)
        kept = f"the last complete state stays in {found}" if found else "no earlier state was saved"
        raise SVSError(f"{out_dir}: cannot save the training state ({reason}); {kept}") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir / LAST


def _safetensors_problem(path: Path) -> str | None:
    """Why ``path`` is not a complete safetensors file (None when it is), from its header
    alone: 8 bytes of header length, a JSON header, then exactly the bytes it declares (a
    truncated file or a pickle saved under the name fails here, without reading the data)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                return f"truncated ({size} bytes)"
            n = int.from_bytes(head, "little")
            if n > 100 << 20:  # a pickle's first bytes read as a length of petabytes
                return "not a safetensors file (bad header length)"
            text = f.read(n)
            if len(text) < n:
                return (f"truncated ({size} bytes, inside its header)" if text.startswith(b'{"')
                        else "not a safetensors file (bad header length)")
            header = json.loads(text)
    except OSError as e:
        return f"unreadable ({e.strerror or e})"
    except ValueError:
        return "not a safetensors file (its header is not JSON)"
    if not isinstance(header, dict):
        return "not a safetensors file"
    ends = [v["data_offsets"][1] for k, v in header.items()
            if k != "__metadata__" and isinstance(v, dict) and len(v.get("data_offsets", ())) == 2]
    want = 8 + n + max(ends, default=0)
    if size != want:
        return f"truncated ({size} of {want} bytes)" if size < want else f"{size - want} bytes too long"
    return None


def _state_problem(state_dir: Path) -> tuple[int | None, str | None]:
    """(step, None) for a complete state folder, else (None, what is wrong)."""
    tensors, meta_path = state_dir / STATE_TENSORS, state_dir / STATE_JSON
    if not meta_path.is_file() or not tensors.is_file():
        missing = STATE_JSON if not meta_path.is_file() else STATE_TENSORS
        return None, f"{state_dir}: no {missing}"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        return None, f"{meta_path}: cannot read ({e})"
    step = meta.get("step") if isinstance(meta, dict) else None
    if not isinstance(step, int) or isinstance(step, bool) or step < 0:
        return None, f"{meta_path}: \"step\" must be a whole number >= 0, got {step!r}"
    problem = _safetensors_problem(tensors)
    if problem:
        return None, f"{tensors}: {problem}"
    return step, None


def _state_candidates(out_dir: Path) -> list[Path]:
    """Every folder that may hold a training state: last, .last.old, interrupted saves."""
    return [out_dir / LAST, out_dir / _LAST_OLD, *sorted(out_dir.glob(".last.tmp.*"))]


def find_training_state(out_dir: Path, problems: list[str] | None = None) -> Path | None:
    """The newest complete training state under ``out_dir`` (the highest step; ``last``
    first on a tie): ``last``, ``.last.old`` (a kill between the two renames of a save) or
    a ``.last.tmp.*`` (a kill before them, or two kills in a row). Checks each one's
    state.json and the safetensors header and size; ``problems`` collects what is wrong
    with the folders that were passed over. None when there is no complete state."""
    best: tuple[int, Path] | None = None
    for d in _state_candidates(out_dir):
        if not d.is_dir():
            continue
        step, problem = _state_problem(d)
        if problem is not None:
            if problems is not None:
                problems.append(problem)
            continue
        if best is None or step > best[0]:
            best = (step, d)
    return best[1] if best else None


def resume_state_dir(out_dir: Path, warn: bool = True) -> Path:
    """The state ``--resume`` continues from (see ``find_training_state``), or an SVSError
    saying why there is none; with ``warn``, one stderr line per damaged state passed over."""
    problems: list[str] = []
    found = find_training_state(out_dir, problems)
    if found is None:
        if problems:
            raise SVSError(f"--resume: no complete training state in {out_dir} ({problems[0]})")
        raise SVSError(f"--resume: no training state in {out_dir / LAST} (run without --resume to start)")
    if warn:
        for problem in problems:
            print(f"warning: --resume: skipping a damaged training state ({problem})", file=sys.stderr)
    return found


def read_state_meta(state_dir: Path) -> dict:
    """state.json of a training state (no tensors read); {} when it cannot be read (the
    loop's restore then says why)."""
    try:
        meta = json.loads((state_dir / STATE_JSON).read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def read_training_state(state_dir: Path) -> tuple[dict[str, torch.Tensor], dict]:
    try:
        tensors = load_file(str(state_dir / STATE_TENSORS))
        meta = json.loads((state_dir / STATE_JSON).read_text())
    except (OSError, ValueError, SafetensorError) as e:
        raise SVSError(f"{state_dir}: cannot read training state ({str(e).strip().splitlines()[0]})") from None
    if not isinstance(meta, dict):
        raise SVSError(f"{state_dir / STATE_JSON}: training state must be a JSON object")
    return tensors, meta


def weights_hash(model: nn.Module) -> str:
    """sha256 over the state dict's names and float64 values (identical replicas -> same hash)."""
    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().to("cpu", torch.float64).contiguous().numpy().tobytes())
    return h.hexdigest()


def ensure_writable_dir(path: Path) -> Path:
    """Create ``path`` (and parents) or raise an SVSError that names it."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SVSError(f"{path}: cannot create output folder ({e.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise SVSError(f"{path}: output folder is not writable")
    return path


# ----------------------------------------------------------------------------- rerun


class RerunLog:
    """Training curves and sample images into a .rrd file (rank 0 only; no-op without a path).

    Writes to a temp file beside the target and renames it at ``close`` (atomic output).
    """

    def __init__(self, path: Path | None, app_id: str = "svs_train"):
        self.path = Path(path) if path else None
        self.rec = None
        if self.path is None:
            return
        import rerun as rr

        self._rr = rr
        ensure_writable_dir(self.path.parent)
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp.rrd")
        self.rec = rr.RecordingStream(app_id)
        self.rec.save(str(self._tmp))

    def scalars(self, step: int, values: dict[str, float]) -> None:
        if self.rec is None:
            return
        self.rec.set_time("step", sequence=step)
        for k, v in values.items():
            self.rec.log(f"train/{k}", self._rr.Scalars(float(v)))

    def images(self, step: int, images: dict[str, np.ndarray]) -> None:
        if self.rec is None:
            return
        self.rec.set_time("step", sequence=step)
        for k, img in images.items():
            self.rec.log(f"samples/{k}", self._rr.Image(img))

    def close(self) -> None:
        if self.rec is None:
            return
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._tmp, self.path)
        self.rec = None


# ----------------------------------------------------------------------------- the loop


@dataclass
class LoopOptions:
    """What the loop needs besides the model, the data and the step function.

    out_dir: OUT; the training state goes to OUT/last, the curves to OUT/history.json.
    steps: total optimiser steps (a resumed run counts the steps already done).
    batch_size: per process.
    ckpt_every / ckpt_minutes: the state is saved every ``ckpt_every`` steps, and after any
        step that ends ``ckpt_minutes`` (wall clock) after the last save (0 = steps only).
    """

    out_dir: Path
    steps: int
    batch_size: int
    optimizer: OptimizerRecipe
    seed: int = 0
    resume: bool = False
    ckpt_every: int = 200
    ckpt_minutes: float = 5.0
    log_every: int = 10
    sample_every: int = 0
    grad_clip: float = 0.0
    num_workers: int = 0
    amp: bool = False
    rerun_path: Path | None = None
    desc: str = "train"
    progress: bool = True
    identity: dict | None = None  # what the run depends on (preflight.run_identity); --resume must match


@dataclass
class LoopResult:
    step: int
    wall_s: float
    last_loss: float
    history: list[dict]
    dist: DistInfo


class StopRequest:
    """SIGINT / SIGTERM during training: finish the current step, save the state, exit
    with 128 + the signal's number (130 / 143). A second signal stops at once (the state of
    the last save stays). Handlers are installed in the main thread only, and restored."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self):
        self.signum: int | None = None
        self._installed = None

    def _handle(self, signum, _frame) -> None:
        import signal

        if self.signum is not None:  # asked twice: stop now
            raise KeyboardInterrupt if signum == signal.SIGINT else SystemExit(128 + signum)
        self.signum = signum
        print(f"\n{signal.Signals(signum).name}: finishing the current step, then saving the "
              "training state (again to stop at once)", file=sys.stderr, flush=True)

    def __enter__(self) -> StopRequest:
        from svs_model.signals import handling_signals

        self._installed = handling_signals(self._handle, self.SIGNALS)
        self._installed.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._installed is not None:
            self._installed.__exit__(None, None, None)
            self._installed = None

    def requested(self, info: DistInfo) -> bool:
        """Whether any rank was signalled (all ranks stop after the same step)."""
        flag = self.signum is not None
        if info.distributed:
            t = torch.tensor([1.0 if flag else 0.0], device=info.device)
            dist.all_reduce(t, op=dist.ReduceOp.MAX)
            flag = bool(t.item() > 0)
            if flag and self.signum is None:
                import signal

                self.signum = int(signal.SIGTERM)
        return flag


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


def _all_reduce_mean(value: torch.Tensor, info: DistInfo) -> torch.Tensor:
    if info.distributed:
        value = value.clone()
        dist.all_reduce(value)
        value /= info.world_size
    return value


class _Trainer:
    """State shared by the loop's pieces (one instance per run)."""

    def __init__(self, state_module: nn.Module, trainable: nn.Module, dataset: Dataset, step_fn: StepFn,
                 opts: LoopOptions, info: DistInfo, sample_fn: SampleFn | None):
        self.state_module, self.dataset, self.step_fn, self.opts, self.info = state_module, dataset, step_fn, opts, info
        self.sample_fn = sample_fn
        state_module.to(info.device)
        self.net: nn.Module = trainable
        if info.distributed:
            ids = [info.device.index] if info.device.type == "cuda" else None
            self.net = nn.parallel.DistributedDataParallel(trainable, device_ids=ids)
        params = [(n, p) for n, p in trainable.named_parameters() if p.requires_grad]
        self.optimizer = build_optimizer(params, opts.optimizer)
        self.scheduler = build_scheduler(self.optimizer, opts.optimizer)
        # Mixed precision: float16 + loss scaling on CUDA; bfloat16 autocast on the CPU (its
        # 8-bit exponent needs no scaling), faster only where the CPU has AVX512-BF16 or AMX.
        self.use_amp = opts.amp
        self.amp_device = "cuda" if info.device.type == "cuda" else "cpu"
        self.amp_dtype = torch.float16 if self.amp_device == "cuda" else torch.bfloat16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp and self.amp_device == "cuda")
        self.sampler = ResumableSampler(dataset, info.world_size, info.rank, seed=opts.seed)
        self.batches_per_epoch = self.sampler.num_samples // opts.batch_size
        if self.batches_per_epoch < 1:
            raise SVSError(f"training set has {len(dataset)} samples, fewer than one batch of "
                           f"{opts.batch_size} x {info.world_size} process(es)")
        self.step = 0
        self.history: list[dict] = []
        self.last_ckpt_step: int | None = None

    # -- state ---------------------------------------------------------------------------------

    def save(self) -> None:
        if not self.info.is_main:
            return
        tensors = {f"model.{k}": v.detach().cpu().contiguous().clone()
                   for k, v in self.state_module.state_dict().items()}
        opt_tensors, opt_meta = _optimizer_to_flat(self.optimizer)
        tensors.update(opt_tensors)
        meta = {
            "step": self.step, "seed": self.opts.seed, "batch_size": self.opts.batch_size,
            "world_size": self.info.world_size, "steps": self.opts.steps,
            "optimizer": opt_meta, "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(), "rng": rng_state(),
            "data": {"epoch": self.step // self.batches_per_epoch,
                     "batch_in_epoch": self.step % self.batches_per_epoch},
            "history": self.history, "run": self.opts.identity,
        }
        write_training_state(self.opts.out_dir, tensors, meta)
        self.write_history()
        self.last_ckpt_step = self.step

    def write_history(self) -> None:
        if self.info.is_main:
            with atomic_path(self.opts.out_dir / "history.json") as tmp:
                tmp.write_text(json.dumps(self.history, indent=0))

    def restore(self) -> None:
        state_dir = resume_state_dir(self.opts.out_dir)
        tensors, meta = read_training_state(state_dir)
        step = meta.get("step")
        if not isinstance(step, int) or isinstance(step, bool) or step < 0:
            raise SVSError(f"--resume: {state_dir / STATE_JSON}: \"step\" must be a whole number >= 0, "
                           f"got {step!r}")
        if step > self.opts.steps:
            raise SVSError(f"--resume: {state_dir} is at step {step}, past --steps {self.opts.steps}; "
                           f"continue with --steps above {step}, or start in another --out")
        for key, want in (("batch_size", self.opts.batch_size), ("world_size", self.info.world_size),
                          ("seed", self.opts.seed)):
            if meta.get(key) != want:
                raise SVSError(f"--resume: {state_dir} was written with {key} {meta.get(key)}, "
                               f"this run has {want}; resume with the same settings")
        from svs_model.train.preflight import check_resume_identity

        check_resume_identity(state_dir, meta.get("run"), self.opts.identity)
        model_sd = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
        try:
            self.state_module.load_state_dict(model_sd, strict=True)
            self.optimizer.load_state_dict(_optimizer_from_flat(tensors, meta["optimizer"]))
        except (RuntimeError, ValueError, KeyError) as e:
            first = str(e).strip().splitlines()[0]
            raise SVSError(f"--resume: {state_dir} does not match this model ({first})") from None
        try:
            self.scheduler.load_state_dict(meta["scheduler"])
            self.scaler.load_state_dict(meta["scaler"])
            set_rng_state(meta["rng"])
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as e:
            raise SVSError(f"--resume: {state_dir / STATE_JSON} is malformed ({type(e).__name__}: "
                           f"{str(e).strip().splitlines()[0] if str(e).strip() else ''})") from None
        self.step = step
        self.history = list(meta.get("history", []))
        self.last_ckpt_step = self.step

    # -- data ----------------------------------------------------------------------------------

    def batches(self) -> Iterator[dict]:
        """Endless batches from the current step's epoch and position."""
        epoch, batch_in_epoch = divmod(self.step, self.batches_per_epoch)
        while True:
            self.sampler.set_position(epoch, batch_in_epoch * self.opts.batch_size)
            gen = torch.Generator().manual_seed(self.opts.seed * 1_000_003 + epoch)
            loader = DataLoader(self.dataset, batch_size=self.opts.batch_size, sampler=self.sampler,
                                num_workers=self.opts.num_workers, drop_last=True, generator=gen,
                                worker_init_fn=ignore_stop_signals if self.opts.num_workers else None,
                                pin_memory=self.info.device.type == "cuda")
            yield from loader
            epoch, batch_in_epoch = epoch + 1, 0

    # -- one step ------------------------------------------------------------------------------

    def _last_good(self) -> str:
        return (f"the last good checkpoint is {self.opts.out_dir / LAST} (step {self.last_ckpt_step})"
                if self.last_ckpt_step is not None else "no checkpoint was written yet")

    def train_step(self, batch: dict) -> tuple[float, dict]:
        self.net.train()
        batch = _to_device(batch, self.info.device)
        with torch.autocast(self.amp_device, dtype=self.amp_dtype, enabled=self.use_amp):
            loss, extras = self.step_fn(self.net, batch, self.step)
        loss_value = _all_reduce_mean(loss.detach().float(), self.info).item()
        if not math.isfinite(loss_value):
            raise SVSError(f"{self.opts.desc}: loss is {loss_value} at step {self.step + 1}; "
                           f"training stopped, {self._last_good()}")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if self.opts.grad_clip > 0:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_([p for g in self.optimizer.param_groups for p in g["params"]],
                                           self.opts.grad_clip)
        try:
            self.scaler.step(self.optimizer)
        except RuntimeError as e:  # an update past float32 ("cannot be converted ... overflow")
            if "overflow" not in str(e):
                raise
            raise SVSError(f"{self.opts.desc}: the update of step {self.step + 1} overflows float32 "
                           f"(learning rate {self.scheduler.get_last_lr()[0]:g}); training stopped, "
                           f"{self._last_good()}") from None
        self.scaler.update()
        self.scheduler.step()
        self.step += 1
        return loss_value, {k: float(v) for k, v in extras.items()}


def train_loop(
    state_module: nn.Module,
    trainable: nn.Module,
    dataset: Dataset,
    step_fn: StepFn,
    opts: LoopOptions,
    info: DistInfo | None = None,
    sample_fn: SampleFn | None = None,
) -> LoopResult:
    """Train ``trainable`` (a part of ``state_module``, or all of it) for ``opts.steps`` steps.

    ``step_fn(net, batch, step) -> (loss, extras)``: ``net`` is ``trainable`` (wrapped in DDP
    when distributed), ``batch`` the collated dict on the device, ``step`` the number of
    steps done so far. ``state_module``'s weights are what the checkpoints hold. A
    non-finite loss raises SVSError before the update; the last checkpoint stays.
    """
    info = info or init_distributed("cpu")
    ensure_writable_dir(opts.out_dir)
    if info.device.type == "cpu":
        # Denormal floats appear in the VSN's backward within a few steps and make CPU
        # kernels ~5x slower; flushing them to zero costs nothing measurable in accuracy.
        torch.set_flush_denormal(True)
    trainer = _Trainer(state_module, trainable, dataset, step_fn, opts, info, sample_fn)
    if opts.resume:
        trainer.restore()
    else:
        _seed_everything(opts.seed)
    rerun = RerunLog(opts.rerun_path if info.is_main else None)
    from tqdm import tqdm

    bar = tqdm(total=opts.steps, initial=trainer.step, desc=opts.desc, unit="step", dynamic_ncols=True,
               disable=not (opts.progress and info.is_main))
    t0 = time.perf_counter()
    last_loss = float("nan")
    window_t, window_n = time.perf_counter(), 0
    last_save_t = time.monotonic()
    stop = StopRequest()
    stopped = False
    try:
        stop.__enter__()
        batches = trainer.batches()
        while trainer.step < opts.steps:
            batch = next(batches)
            last_loss, extras = trainer.train_step(batch)
            window_n += 1
            bar.update(1)
            if trainer.step % opts.log_every == 0 or trainer.step == opts.steps:
                now = time.perf_counter()
                rate = window_n * opts.batch_size * info.world_size / max(now - window_t, 1e-9)
                window_t, window_n = now, 0
                entry = {"step": trainer.step, "loss": last_loss, "lr": trainer.scheduler.get_last_lr()[0],
                         "samples_per_s": rate, **extras}
                trainer.history.append(entry)
                trainer.write_history()
                bar.set_postfix(loss=f"{last_loss:.4f}", samples_s=f"{rate:.1f}")
                rerun.scalars(trainer.step, {k: v for k, v in entry.items() if k != "step"})
            if sample_fn is not None and opts.sample_every and trainer.step % opts.sample_every == 0 and info.is_main:
                with torch.no_grad():
                    trainer.net.eval()
                    rerun.images(trainer.step, sample_fn(trainer.net, _to_device(batch, info.device)))
            stopped = stop.requested(info)
            timed = opts.ckpt_minutes > 0 and time.monotonic() - last_save_t >= 60.0 * opts.ckpt_minutes
            if trainer.step % opts.ckpt_every == 0 or trainer.step == opts.steps or timed or stopped:
                trainer.save()
                last_save_t = time.monotonic()
            if stopped:
                break
    finally:
        stop.__exit__()
        bar.close()
        rerun.close()
    if stopped:
        if info.distributed:
            dist.barrier()
        print(f"{opts.desc}: stopped at step {trainer.step} of {opts.steps}; training state saved in "
              f"{opts.out_dir / LAST} (continue with --resume)", file=sys.stderr, flush=True)
        raise SystemExit(128 + int(stop.signum))
    if trainer.last_ckpt_step != trainer.step:
        trainer.save()
    if os.environ.get(HASH_DIR_ENV):
        hash_dir = ensure_writable_dir(Path(os.environ[HASH_DIR_ENV]))
        with atomic_path(hash_dir / f"rank{info.rank}.json") as tmp:
            tmp.write_text(json.dumps({"rank": info.rank, "step": trainer.step,
                                       "sha256": weights_hash(state_module)}))
    if info.distributed:
        dist.barrier()
    return LoopResult(step=trainer.step, wall_s=time.perf_counter() - t0, last_loss=last_loss,
                      history=trainer.history, dist=info)


def unwrap(net: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (or the module itself)."""
    return net.module if isinstance(net, nn.parallel.DistributedDataParallel) else net


@contextlib.contextmanager
def eval_mode(net: nn.Module) -> Iterator[nn.Module]:
    was = net.training
    net.eval()
    try:
        with torch.no_grad():
            yield net
    finally:
        net.train(was)
