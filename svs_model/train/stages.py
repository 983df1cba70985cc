"""The three training stages on top of the generic loop: model set-up, step functions,
held-out metrics, the final checkpoint; and the recipe runner that chains them.

Layout of one stage run with ``--out OUT``: OUT/last (resumable training state),
OUT/history.json (curves), OUT/<preset>-<stage> (the checkpoint, e.g. OUT/tiny-vsn).
``svs train recipe --out OUT`` puts checkpoints at OUT/<stage name> and each stage's run
folder at OUT/runs/<stage name>; SVS-Synth scenes are pre-rendered into OUT/synth-cache.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from svs_model.config import SVSConfig, get_preset
from svs_model.errors import SVSError
from svs_model.networks.svsnet import SVSNet
from svs_model.train.datasets import (
    SPARSE_DATA,
    SYNTH_MODES,
    VAL_SEED_OFFSET,
    ConcatSource,
    SynthSource,
    open_real_pairs,
    open_source,
    open_val_source,
    stage_dataset,
)
from svs_model.train.loop import (
    DistInfo,
    LoopOptions,
    ensure_writable_dir,
    eval_mode,
    init_distributed,
    resume_state_dir,
    train_loop,
)
from svs_model.train.losses import (
    e2e_loss,
    level_weights,
    multiscale_disparity_loss,
    view_synthesis_loss,
)
from svs_model.train.photometric import depth_hints_mask, reconstruction_loss, smoothness_loss
from svs_model.train.recipes import StageRecipe, get_recipe, override

VSN_PARTS = ("vsn",)
SMN_PARTS = ("upsample", "smn")


@dataclass
class StageRun:
    """Everything one ``svs train <stage>`` needs."""

    recipe: StageRecipe
    preset: str
    out_dir: Path
    checkpoint_dir: Path
    root: Path | None = None
    seed: int = 0
    resume: bool = False
    device: str = "auto"
    amp: bool = False
    rerun_path: Path | None = None
    vsn_from: str | None = None
    smn_from: str | None = None
    num_workers: int | None = None
    progress: bool = True
    batchnorm: bool = False  # vsn stage: the authors' first VSN stage, BN in the branches
    synth_cache: Path | None = None  # real-pairs stages: scene cache of the synth mix
    proxy_cache: Path | None = None  # real-pairs stages: SGBM proxy-label cache
    gt_depth: str = "velo-x"  # kitti-raw / kitti2015: the LiDAR depth axis


# ----------------------------------------------------------------------------- step functions


def vsn_step(net: nn.Module, batch: dict, step: int) -> tuple[torch.Tensor, dict]:
    out = net(batch["left"])
    return view_synthesis_loss(out["right"], batch["right"]), {}


def _progress(recipe: StageRecipe, step: int) -> float:
    """Share of the loss-weight curriculum done after ``step`` steps, in [0, 1]."""
    horizon = recipe.curriculum_steps or recipe.steps
    return min(1.0, step / max(horizon - 1, 1))


def self_supervised_terms(recipe: StageRecipe, left: torch.Tensor, right: torch.Tensor,
                          disparity_px: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """The recipe's photometric + smoothness terms on the finest disparity (B, 1, H, W) px."""
    total, parts = disparity_px.new_zeros(()), {}
    if recipe.photometric_weight > 0:
        parts["photometric"] = reconstruction_loss(left, right, disparity_px)
        total = total + recipe.photometric_weight * parts["photometric"]
    if recipe.smoothness_weight > 0:
        parts["smoothness"] = smoothness_loss(disparity_px, left)
        total = total + recipe.smoothness_weight * parts["smoothness"]
    return total, parts


def label_mask(recipe: StageRecipe, batch: dict, left: torch.Tensor, right: torch.Tensor,
               finest: torch.Tensor) -> torch.Tensor:
    """Where the ground truth supervises: exact GT everywhere it is valid; SGBM proxies
    filtered by Depth Hints when the recipe says so."""
    valid = batch["valid"]
    if recipe.proxy_filter != "depth-hints" or "exact_gt" not in batch:
        return valid
    hints = depth_hints_mask(left, right, finest.float(), batch["disparity"], valid)
    exact = batch["exact_gt"].view(-1, 1, 1, 1).bool()
    return torch.where(exact, valid.bool(), hints)


def make_smn_step(recipe: StageRecipe, sparse: bool):
    def smn_step(net: nn.Module, batch: dict, step: int) -> tuple[torch.Tensor, dict]:
        pyramid = net(batch["left"], batch["right"])  # float32 levels, also under --amp (DispFullNet)
        weights = level_weights(len(pyramid), recipe.loss_schedule, _progress(recipe, step))
        valid = label_mask(recipe, batch, batch["left"], batch["right"], pyramid[-1])
        loss, per_level = multiscale_disparity_loss(pyramid, batch["disparity"], valid,
                                                    sparse=sparse, weights=weights)
        extra, parts = self_supervised_terms(recipe, batch["left"], batch["right"], pyramid[-1].float())
        return loss + extra, {"l1_finest": per_level[-1].detach(), **{k: v.detach() for k, v in parts.items()}}
    return smn_step


def make_e2e_step(recipe: StageRecipe, sparse: bool):
    def e2e_step(net: nn.Module, batch: dict, step: int) -> tuple[torch.Tensor, dict]:
        out = net(batch["left_vsn"], batch["left_smn"])
        weights = level_weights(len(out["pyramid"]), recipe.loss_schedule, _progress(recipe, step))
        loss, parts = e2e_loss(out["pyramid"], batch["disparity"], batch["valid"], out["right"],
                               batch["right_vsn"], sparse=sparse, weights=weights,
                               vsn_weight=recipe.vsn_loss_weight)
        return loss, {k: v.detach() for k, v in parts.items()}
    return e2e_step


def _u8(t: torch.Tensor) -> np.ndarray:
    """(3, H, W) in [0, 1] -> (H, W, 3) uint8."""
    return (t.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)


def make_sample_fn(stage: str):
    """Images of the first sample of a batch for the rerun log."""
    from svs_model.colormaps import colorize_disparity

    def sample_fn(net: nn.Module, batch: dict) -> dict:
        if stage == "vsn":
            out = net(batch["left"][:1])
            return {"left": _u8(batch["left"][0]), "right_synth": _u8(out["right"][0]),
                    "right_real": _u8(batch["right"][0]),
                    "prob_disparity": colorize_disparity(out["prob_disparity"][0, 0].cpu().numpy())}
        if stage == "smn":
            disp = net(batch["left"][:1], batch["right"][:1])[-1]
        else:
            disp = net(batch["left_vsn"][:1], batch["left_smn"][:1])["pyramid"][-1]
        gt = batch["disparity"][0, 0].cpu().numpy()
        top = float(max(gt.max(), 1.0))
        return {"disparity": colorize_disparity(disp[0, 0].float().cpu().numpy(), top),
                "disparity_gt": colorize_disparity(gt, top)}
    return sample_fn


# ----------------------------------------------------------------------------- held-out metrics


def _stereo_counts(pred_px: torch.Tensor, batch: dict, sparse: bool) -> dict:
    from svs_model.eval.metrics import d1_counts

    gt = batch["disparity"][0, 0].numpy()
    valid = batch["valid"][0, 0].numpy() & ((gt >= 1.0) if sparse else True)
    pred = pred_px[0, 0].float().cpu().numpy()
    if pred.shape != gt.shape:
        raise SVSError(f"prediction {pred.shape} and ground truth {gt.shape} differ")
    return d1_counts(pred, gt, valid)


def evaluate_stage(stage: str, model: nn.Module, val_set, device: torch.device, sparse: bool) -> dict:
    """Held-out metrics: VSN PSNR (dB); SMN / e2e EPE (px) and D1-all (%) at the SMN size."""
    from svs_model.eval.metrics import d1_from_counts, psnr, sum_counts

    psnrs, counts = [], []
    with eval_mode(model):
        for i in range(len(val_set)):
            b = {k: v[None] for k, v in val_set[i].items()}
            b = {k: v.to(device) if k not in ("disparity", "valid") else v for k, v in b.items()}
            if stage == "vsn":
                out = model.vsn(b["left"])
                psnrs.append(psnr(_u8(out["right"][0]), _u8(b["right"][0])))
            elif stage == "smn":
                counts.append(_stereo_counts(model.match(b["left"], b["right"])["disparity"], b, sparse))
            else:
                out = model(b["left_vsn"], b["left_smn"])
                psnrs.append(psnr(_u8(out["right"][0]), _u8(b["right_vsn"][0])))
                counts.append(_stereo_counts(out["disparity"], b, sparse))
    metrics: dict = {"n_images": len(val_set)}
    if psnrs:
        metrics["vsn_psnr_db"] = float(np.mean(psnrs))
    if counts:
        d1 = d1_from_counts(sum_counts(counts))
        metrics.update(epe_px=d1["epe"], d1_all_pct=d1["d1_all"])
    return metrics


# ----------------------------------------------------------------------------- one stage


def build_model(run: StageRun, cfg: SVSConfig) -> SVSNet:
    from svs_model.checkpoint import load_parts_from

    torch.manual_seed(run.seed)  # same initial weights on every rank
    model = SVSNet(cfg)
    stage = run.recipe.stage
    if stage == "e2e" and (run.vsn_from is None or run.smn_from is None):
        raise SVSError("train e2e needs --vsn-from CKPT and --smn-from CKPT (stage-1 checkpoints)")
    if run.vsn_from is not None:
        if stage == "smn":
            raise SVSError("--vsn-from does not apply to the smn stage")
        load_parts_from(model, run.vsn_from, VSN_PARTS, preset=cfg.preset)
    if run.smn_from is not None:
        if stage == "vsn":
            raise SVSError("--smn-from does not apply to the vsn stage")
        load_parts_from(model, run.smn_from, SMN_PARTS, preset=cfg.preset)
    return model


def _trainable(model: nn.Module, stage: str) -> nn.Module:
    return {"vsn": model.vsn, "smn": model.smn, "e2e": model}[stage]


def open_real_sources(run: StageRun, render_wh: tuple[int, int]):
    """(train, held-out, True) for ``--data real-pairs``: the real pairs' training frame
    ranges (with SGBM proxy labels for the smn / e2e stages) mixed with the recipe's
    SVS-Synth sets; held out are the real pairs' last frames (scored against proxies)."""
    r = run.recipe
    labels = r.stage != "vsn"
    proxy_cache = run.proxy_cache or run.out_dir / "proxy-cache"
    real_train = open_real_pairs(run.root, "train", labels, proxy_cache, flip=r.flip_swap,
                                 balance=r.sequence_balance)
    real_val = open_real_pairs(run.root, "val", labels, proxy_cache)
    parts, repeats = [real_train], [r.real_repeat]
    for data, num in r.mix:
        if data not in SYNTH_MODES:
            raise SVSError(f"recipe {r.name}: mix entries must be synth-driving or synth-flying, got {data!r}")
        parts.append(SynthSource(SYNTH_MODES[data], num, render_wh, 0, run.synth_cache or run.out_dir / "synth-cache"))
        repeats.append(1)
    return ConcatSource(parts, repeats), real_val, True


def run_stage(run: StageRun, info: DistInfo | None = None) -> Path:
    """Train one stage and write its checkpoint; returns the checkpoint folder."""
    r = run.recipe
    cfg = get_preset(run.preset)
    if run.batchnorm:
        if r.stage != "vsn":
            raise SVSError("--batchnorm applies to the vsn stage only")
        cfg = replace(cfg, vsn=replace(cfg.vsn, batchnorm=True))
    ensure_writable_dir(run.out_dir)
    if run.resume:  # before the data is opened; the loop restores the state it names
        resume_state_dir(run.out_dir, warn=False)
    info = info or init_distributed(run.device)
    model = build_model(run, cfg)
    render_wh = cfg.smn_size_wh
    if r.data == "real-pairs":
        train_source, val_source, held_out = open_real_sources(run, render_wh)
    else:
        source = open_source(r.data, run.root, render_wh, r.num_scenes, gt_depth=run.gt_depth)
        train_source, val_source, held_out = open_val_source(r.data, source, run.root, render_wh, r.val_scenes)
    sparse = r.data in SPARSE_DATA
    train_set = stage_dataset(r.stage, train_source, cfg.vsn_size_wh, cfg.smn_size_wh, r.data,
                              crop_wh=r.crop_wh, photometric=r.augment, crop_jitter=r.crop_jitter)
    val_set = stage_dataset(r.stage, val_source, cfg.vsn_size_wh, cfg.smn_size_wh, r.data)
    step_fn = {"vsn": lambda: vsn_step, "smn": lambda: make_smn_step(r, sparse),
               "e2e": lambda: make_e2e_step(r, sparse)}[r.stage]()
    workers = r.num_workers if run.num_workers is None else run.num_workers
    if r.data in SYNTH_MODES and run.root is None and run.num_workers is None:
        workers = max(workers, 2)  # rendering on the fly: keep it off the training thread
    opts = LoopOptions(out_dir=run.out_dir, steps=r.steps, batch_size=r.batch_size, optimizer=r.optimizer,
                       seed=run.seed, resume=run.resume, ckpt_every=r.ckpt_every, ckpt_minutes=r.ckpt_minutes,
                       log_every=r.log_every,
                       sample_every=r.sample_every if run.rerun_path else 0, grad_clip=r.grad_clip,
                       num_workers=workers, amp=run.amp, rerun_path=run.rerun_path, desc=r.name,
                       progress=run.progress)
    t0 = time.perf_counter()
    result = train_loop(model, _trainable(model, r.stage), train_set, step_fn, opts, info,
                        sample_fn=make_sample_fn(r.stage))
    wall = time.perf_counter() - t0
    if info.is_main:
        from svs_model.checkpoint import save_checkpoint

        metrics = evaluate_stage(r.stage, model, val_set, info.device, sparse)
        meta = {
            "step": result.step, "metrics": metrics, "wall_time_s": round(wall, 1),
            "training_data": {"data": r.data, "root": ([str(p) for p in run.root] if isinstance(run.root, list)
                                       else str(run.root) if run.root else None),
                              "num_samples": len(train_source), "val_samples": len(val_source),
                              "val_held_out": held_out,
                              "sparse_gt": sparse, "render_size_wh": list(render_wh),
                              "gt_depth": run.gt_depth if r.data in ("kitti-raw", "kitti2015") else None},
            "sizes": {"vsn_wh": list(cfg.vsn_size_wh), "smn_wh": list(cfg.smn_size_wh),
                      "num_disparities": cfg.vsn.num_disparities},
            "recipe": r.to_dict(), "seed": run.seed, "world_size": info.world_size,
            "device": info.device.type, "amp": run.amp, "final_loss": result.last_loss,
            "vsn_from": run.vsn_from, "smn_from": run.smn_from, "name": r.name,
        }
        save_checkpoint(run.checkpoint_dir, model.cpu(), r.stage, meta)
        print(f"{r.name}: {result.step} steps in {wall:.0f} s, held-out {json.dumps(metrics)} -> "
              f"{run.checkpoint_dir}")
    if info.distributed:
        import torch.distributed as dist

        dist.barrier()
    return run.checkpoint_dir


# ----------------------------------------------------------------------------- the recipe


def _finished(ckpt: Path, steps: int) -> bool:
    try:
        info = json.loads((ckpt / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return (ckpt / "model.safetensors").is_file() and info.get("step") == steps


def run_recipe(preset: str, out_dir: Path, root: Path | None = None, seed: int = 0, resume: bool = False,
               device: str = "auto", amp: bool = False, rerun_path: Path | None = None,
               steps: int | None = None, batch_size: int | None = None, lr: float | None = None,
               num_scenes: int | None = None, num_workers: int | None = None, progress: bool = True,
               real_roots: list[Path] | None = None, ckpt_every: int | None = None,
               ckpt_minutes: float | None = None) -> list[Path]:
    """All stages of ``preset``'s recipe into OUT/<stage name>. With ``resume``, finished
    stages are skipped and the interrupted one continues from its OUT/runs/<name>/last.
    The ``real-pairs`` stages run only with ``real_roots`` (folders of rectified pairs)."""
    recipe = get_recipe(preset)
    cfg = get_preset(preset)
    ensure_writable_dir(out_dir)
    info = init_distributed(device)
    stages = [override(s, steps=steps, batch_size=batch_size, lr=lr) for s in recipe.stages
              if s.data != "real-pairs" or real_roots]
    if num_scenes is not None:
        stages = [replace(s, num_scenes=num_scenes, mix=tuple((d, min(n, num_scenes)) for d, n in s.mix))
                  for s in stages]
    if ckpt_every is not None:
        stages = [replace(s, ckpt_every=ckpt_every) for s in stages]
    if ckpt_minutes is not None:
        stages = [replace(s, ckpt_minutes=ckpt_minutes) for s in stages]
    cache = root if root is not None else out_dir / "synth-cache"
    synth_stages = [s for s in stages if s.data in SYNTH_MODES]
    if info.is_main and synth_stages:
        t0 = time.perf_counter()
        for mode in sorted({SYNTH_MODES[s.data] for s in synth_stages}):
            n = max(s.num_scenes for s in synth_stages if SYNTH_MODES[s.data] == mode)
            nval = max(min(s.val_scenes, max(1, s.num_scenes // 4)) for s in synth_stages
                       if SYNTH_MODES[s.data] == mode)
            SynthSource(mode, n, cfg.smn_size_wh, 0, cache).prerender(progress=progress)
            SynthSource(mode, nval, cfg.smn_size_wh, VAL_SEED_OFFSET, cache).prerender(progress=progress)
        print(f"scene cache ready in {time.perf_counter() - t0:.0f} s: {cache}")
    if info.distributed:
        import torch.distributed as dist

        dist.barrier()
    done: dict[str, Path] = {}
    for s in stages:
        ckpt = out_dir / s.name
        run_dir = out_dir / "runs" / s.name
        if resume and _finished(ckpt, s.steps):
            done[s.name] = ckpt
            continue
        stage_resume = resume and (run_dir / "last").is_dir()
        stage_root = cache if s.data in SYNTH_MODES else (real_roots if s.data == "real-pairs" else root)
        run = StageRun(recipe=s, preset=preset, out_dir=run_dir, checkpoint_dir=ckpt,
                       root=stage_root, seed=seed, resume=stage_resume,
                       synth_cache=cache, proxy_cache=out_dir / "proxy-cache",
                       device=device, amp=amp,
                       rerun_path=None if rerun_path is None else rerun_path.with_name(
                           f"{rerun_path.stem}-{s.name}{rerun_path.suffix or '.rrd'}"),
                       vsn_from=str(done[s.vsn_from]) if s.vsn_from else None,
                       smn_from=str(done[s.smn_from]) if s.smn_from else None,
                       num_workers=num_workers, progress=progress)
        done[s.name] = run_stage(run, info)
    return list(done.values())

