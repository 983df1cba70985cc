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

from svs_model.canonical import canonical_camera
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
    real_roots,
    stage_dataset,
)
from svs_model.train.loop import (
    DistInfo,
    LoopOptions,
    ensure_writable_dir,
    eval_mode,
    init_distributed,
    read_state_meta,
    resume_state_dir,
    train_loop,
)
from svs_model.train.losses import (
    e2e_loss,
    level_weights,
    masked_l1,
    multiscale_disparity_loss,
    view_synthesis_loss,
)
from svs_model.train.photometric import depth_hints_mask, reconstruction_loss, smoothness_loss
from svs_model.train.preflight import (
    check_real_stage,
    check_recipe_inputs,
    check_resume_identity,
    locked_out_dir,
    run_identity,
)
from svs_model.train.provenance import real_pairs_provenance, weights_record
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
    teacher: Path | None = None  # real-pairs stages with labels="teacher": the teacher's maps
    val_roots: list[Path] | None = None  # real-pairs: folders held out whole (validation only)
    imagenet: Path | None = None  # vsn stage with imagenet_init: the MobileNetV2 TFLite file


# ----------------------------------------------------------------------------- step functions


def vsn_step(net: nn.Module, batch: dict, step: int) -> tuple[torch.Tensor, dict]:
    out = net(batch["left"])
    return view_synthesis_loss(out["right"], batch["right"]), {}


def make_canonical_vsn_step(recipe: StageRecipe):
    """The VSN step of a canonical preset: the right view rendered at each pair's baseline
    ratio, the view loss only where the frame holds the photo, plus ``vsn_disparity_weight``
    x the L1 of the expected disparity (VSN px, canonical baseline) to the labels."""
    def step_fn(net: nn.Module, batch: dict, step: int) -> tuple[torch.Tensor, dict]:
        out = net(batch["left"], baseline_ratio=batch["baseline_ratio"])
        view = masked_view_loss(out["right"], batch["right"], batch["coverage"])
        if recipe.vsn_disparity_weight <= 0:
            return view, {}
        disp = masked_l1(out["prob_disparity"], batch["disparity"], batch["valid"].bool())
        return view + recipe.vsn_disparity_weight * disp, {"view": view.detach(), "disparity_l1": disp.detach()}
    return step_fn


def masked_view_loss(right_synth: torch.Tensor, right_real: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``view_synthesis_loss`` over the pixels of ``mask`` (B, 1, h, w) only."""
    m = mask.to(right_synth.dtype)
    return view_synthesis_loss(right_synth * m, right_real * m) * (m.numel() / m.sum().clamp(min=1))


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
        # float32 levels, also under --amp (DispFullNet)
        if recipe.matching_weight > 0:
            pyramid, hint = net(batch["left"], batch["right"], with_matching=True)
        else:
            pyramid, hint = net(batch["left"], batch["right"]), None
        weights = level_weights(len(pyramid), recipe.loss_schedule, _progress(recipe, step))
        valid = label_mask(recipe, batch, batch["left"], batch["right"], pyramid[-1])
        loss, per_level = multiscale_disparity_loss(pyramid, batch["disparity"], valid,
                                                    sparse=sparse, weights=weights)
        extra, parts = self_supervised_terms(recipe, batch["left"], batch["right"], pyramid[-1].float())
        if hint is not None:
            parts["matching"], _ = multiscale_disparity_loss([hint], batch["disparity"], valid, sparse=sparse,
                                                             weights=[1.0])
            extra = extra + recipe.matching_weight * parts["matching"]
        return loss + extra, {"l1_finest": per_level[-1].detach(), **{k: v.detach() for k, v in parts.items()}}
    return smn_step


def make_e2e_step(recipe: StageRecipe, sparse: bool, canonical: bool = False):
    def e2e_step(net: nn.Module, batch: dict, step: int) -> tuple[torch.Tensor, dict]:
        out = net(batch["left_vsn"], batch["left_smn"])
        weights = level_weights(len(out["pyramid"]), recipe.loss_schedule, _progress(recipe, step))
        right_vsn = out["right"]
        if canonical:  # the view loss against the pair's own right camera, where the photo is
            vsn = net.module.vsn if hasattr(net, "module") else net.vsn
            m = batch["coverage_vsn"].to(out["right"].dtype)
            right_vsn = vsn.render(batch["left_vsn"], out["prob"], batch["baseline_ratio"]) * m
            batch = {**batch, "right_vsn": batch["right_vsn"] * m}
        loss, parts = e2e_loss(out["pyramid"], batch["disparity"], batch["valid"], right_vsn,
                               batch["right_vsn"], sparse=sparse, weights=weights,
                               vsn_weight=recipe.vsn_loss_weight)
        if recipe.true_right_weight > 0:
            # the SMN on the pair's own right view: labels at the pair's baseline
            smn = net.module.smn if hasattr(net, "module") else net.smn
            true_pyramid = smn(batch["left_smn"], batch["right_smn"])
            ratio = batch["baseline_ratio"].view(-1, 1, 1, 1) if canonical else 1.0
            parts["smn_true_right"], _ = multiscale_disparity_loss(
                true_pyramid, batch["disparity"] * ratio, batch["valid"], sparse=sparse, weights=weights)
            loss = loss + recipe.true_right_weight * parts["smn_true_right"]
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
                out = model.vsn(b["left"], baseline_ratio=b.get("baseline_ratio"))
                psnrs.append(psnr(_u8(out["right"][0]), _u8(b["right"][0])))
                if "disparity" in b:  # canonical: the expected disparity against the labels
                    counts.append(_stereo_counts(out["prob_disparity"], b, sparse))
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
        load_parts_from(model, run.vsn_from, VSN_PARTS)  # the parts' configs must match
    elif stage == "vsn" and run.recipe.imagenet_init:
        if cfg.vsn.encoder != "mobilenet_v2":
            raise SVSError(f"imagenet_init needs a MobileNetV2 VSN (preset mobile), not {cfg.vsn.encoder!r}")
        if run.imagenet is None:
            raise SVSError(f"{run.recipe.name} starts the VSN encoder from ImageNet: give --imagenet FILE "
                           "(the MobileNetV2 1.0 TFLite file, docs/data.md)")
        from svs_model.networks.tflite_weights import load_imagenet_encoder

        load_imagenet_encoder(model.vsn.backbone, run.imagenet)
    if run.smn_from is not None:
        if stage == "vsn":
            raise SVSError("--smn-from does not apply to the vsn stage")
        load_parts_from(model, run.smn_from, SMN_PARTS)
    elif stage == "smn" and run.recipe.imagenet_init:
        if cfg.smn.features != "mobilenet_v2":
            raise SVSError(f"imagenet_init in the smn stage needs MobileNetV2 SMN features (preset mobile2), "
                           f"not {cfg.smn.features!r}")
        if run.imagenet is None:
            raise SVSError(f"{run.recipe.name} starts the SMN's feature tower from ImageNet: give --imagenet FILE "
                           "(the MobileNetV2 1.0 TFLite file, docs/data.md)")
        from svs_model.networks.tflite_weights import load_imagenet_encoder

        load_imagenet_encoder(model.smn.mobilenet, run.imagenet)
    return model


def _trainable(model: nn.Module, stage: str) -> nn.Module:
    return {"vsn": model.vsn, "smn": model.smn, "e2e": model}[stage]


def open_real_sources(run: StageRun, render_wh: tuple[int, int]):
    """(train, held-out, True) for ``--data real-pairs``: the real pairs' training frame
    ranges (with SGBM proxy labels for the smn / e2e stages) mixed with the recipe's
    SVS-Synth sets; held out are the real pairs' last frames (scored against proxies)."""
    r = run.recipe
    labels = r.stage != "vsn" or r.vsn_disparity_weight > 0
    if r.labels == "teacher" and run.teacher is None:
        raise SVSError(f"{r.name} trains on teacher labels: give --teacher DIR (the teacher's disparity maps)")
    teacher = run.teacher if r.labels == "teacher" else None
    proxy_cache = run.proxy_cache or run.out_dir / "proxy-cache"
    known = r.known_camera
    check_real_stage(real_roots(run.root), run.val_roots, teacher, known)
    real_train = open_real_pairs(run.root, "train", labels, proxy_cache, flip=r.flip_swap,
                                 balance=r.sequence_balance, teacher=teacher, known_camera=known,
                                 hold_out=r.hold_out,
                                 # the smn stage keeps its canonical frames instead (SMNTrainSet)
                                 memory_cache_gb=r.memory_cache_gb if r.stage != "smn" else 0.0)
    real_val = open_real_pairs(run.root, "val", labels, proxy_cache, teacher=teacher, known_camera=known,
                               hold_out=r.hold_out)
    if run.val_roots:
        real_val = ConcatSource([real_val, open_real_pairs(run.val_roots, "all", labels, proxy_cache,
                                                           teacher=teacher, known_camera=known)])
    parts, repeats = [real_train], [r.real_repeat]
    for data, num in r.mix:
        if data not in SYNTH_MODES:
            raise SVSError(f"recipe {r.name}: mix entries must be synth-driving or synth-flying, got {data!r}")
        parts.append(SynthSource(SYNTH_MODES[data], num, render_wh, 0, run.synth_cache or run.out_dir / "synth-cache",
                                 rig=r.synth_rig))
        repeats.append(1)
    return ConcatSource(parts, repeats), real_val, True


def _root_record(root, data: str):
    """``--root`` as the config records it: folder names for real pairs (their pairs are
    listed by ``real_pairs_provenance``), the path as given otherwise."""
    if root is None:
        return None
    if data == "real-pairs":
        return [Path(p).name for p in real_roots(root)]
    return [str(p) for p in root] if isinstance(root, list) else str(root)


def stage_identity(run: StageRun) -> dict:
    """What this stage's result depends on beyond the seed (``preflight.run_identity``)."""
    def paths(p):
        if p is None:
            return None
        return [str(Path(x).resolve()) for x in p] if isinstance(p, list) else str(Path(p).resolve())

    return run_identity(run.recipe.to_dict(), preset=run.preset, root=paths(run.root),
                        teacher=paths(run.teacher), val_roots=paths(run.val_roots), vsn_from=run.vsn_from,
                        smn_from=run.smn_from, imagenet=paths(run.imagenet), batchnorm=run.batchnorm,
                        gt_depth=run.gt_depth)


def run_stage(run: StageRun, info: DistInfo | None = None) -> Path:
    """Train one stage and write its checkpoint; returns the checkpoint folder. The output
    folder is locked for the run (``preflight.locked_out_dir``)."""
    ensure_writable_dir(run.out_dir)
    with locked_out_dir(run.out_dir):
        return _run_stage(run, info)


def _run_stage(run: StageRun, info: DistInfo | None = None) -> Path:
    r = run.recipe
    cfg = get_preset(run.preset)
    if run.batchnorm:
        if r.stage != "vsn":
            raise SVSError("--batchnorm applies to the vsn stage only")
        cfg = replace(cfg, vsn=replace(cfg.vsn, batchnorm=True))
    identity = stage_identity(run)
    if run.resume:  # before the data is opened; the loop restores the state it names
        state_dir = resume_state_dir(run.out_dir, warn=False)
        check_resume_identity(state_dir, read_state_meta(state_dir).get("run"), identity)
    info = info or init_distributed(run.device)
    model = build_model(run, cfg)
    render_wh = cfg.smn_size_wh
    if r.data == "real-pairs":
        train_source, val_source, held_out = open_real_sources(run, render_wh)
    else:
        source = open_source(r.data, run.root, render_wh, r.num_scenes, gt_depth=run.gt_depth)
        train_source, val_source, held_out = open_val_source(r.data, source, run.root, render_wh, r.val_scenes)
    sparse = r.data in SPARSE_DATA
    canonical = canonical_camera(*cfg.smn_size_wh) if cfg.canonical else None
    train_set = stage_dataset(r.stage, train_source, cfg.vsn_size_wh, cfg.smn_size_wh, r.data,
                              crop_wh=r.crop_wh, photometric=r.augment, crop_jitter=r.crop_jitter,
                              canonical=canonical, fov_crop=r.fov_crop,
                              memory_cache_gb=r.memory_cache_gb if r.stage == "smn" else 0.0)
    val_set = stage_dataset(r.stage, val_source, cfg.vsn_size_wh, cfg.smn_size_wh, r.data, canonical=canonical)
    step_fn = {"vsn": lambda: make_canonical_vsn_step(r) if cfg.canonical else vsn_step,
               "smn": lambda: make_smn_step(r, sparse),
               "e2e": lambda: make_e2e_step(r, sparse, cfg.canonical)}[r.stage]()
    workers = r.num_workers if run.num_workers is None else run.num_workers
    if r.data in SYNTH_MODES and run.root is None and run.num_workers is None:
        workers = max(workers, 2)  # rendering on the fly: keep it off the training thread
    opts = LoopOptions(out_dir=run.out_dir, steps=r.steps, batch_size=r.batch_size, optimizer=r.optimizer,
                       seed=run.seed, resume=run.resume, ckpt_every=r.ckpt_every, ckpt_minutes=r.ckpt_minutes,
                       log_every=r.log_every,
                       sample_every=r.sample_every if run.rerun_path else 0, grad_clip=r.grad_clip,
                       num_workers=workers, amp=run.amp, rerun_path=run.rerun_path, desc=r.name,
                       progress=run.progress, identity=identity)
    t0 = time.perf_counter()
    result = train_loop(model, _trainable(model, r.stage), train_set, step_fn, opts, info,
                        sample_fn=make_sample_fn(r.stage))
    wall = time.perf_counter() - t0
    if info.is_main:
        from svs_model.checkpoint import save_checkpoint

        metrics = evaluate_stage(r.stage, model, val_set, info.device, sparse)
        meta = {
            "step": result.step, "metrics": metrics, "wall_time_s": round(wall, 1),
            "training_data": {"data": r.data, "root": _root_record(run.root, r.data),
                              "num_samples": len(train_source), "val_samples": len(val_source),
                              "real_pairs": (real_pairs_provenance(real_roots(run.root), run.val_roots, r.labels,
                                                                   run.teacher, r.known_camera, r.hold_out)
                                             if r.data == "real-pairs" else None),
                              "synth_mix": [{"data": d, "scenes": n, "rig": r.synth_rig} for d, n in r.mix],
                              "val_held_out": held_out,
                              "sparse_gt": sparse, "render_size_wh": list(render_wh),
                              "gt_depth": run.gt_depth if r.data in ("kitti-raw", "kitti2015") else None},
            "sizes": {"vsn_wh": list(cfg.vsn_size_wh), "smn_wh": list(cfg.smn_size_wh),
                      "num_disparities": cfg.vsn.num_disparities},
            "recipe": r.to_dict(), "seed": run.seed, "world_size": info.world_size,
            "device": info.device.type, "amp": run.amp, "final_loss": result.last_loss,
            # a start checkpoint by its folder name, never a machine path (initial_weights has its hash)
            "vsn_from": run.vsn_from and Path(run.vsn_from).name,
            "smn_from": run.smn_from and Path(run.smn_from).name, "name": r.name,
            "initial_weights": {
                "vsn": weights_record(run.vsn_from) or ({"imagenet": weights_record(run.imagenet)}
                                                        if r.stage == "vsn" and r.imagenet_init else None),
                "smn": weights_record(run.smn_from)},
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
               ckpt_minutes: float | None = None, teacher: Path | None = None,
               val_roots: list[Path] | None = None, imagenet: Path | None = None) -> list[Path]:
    """All stages of ``preset``'s recipe into OUT/<stage name>. With ``resume``, finished
    stages are skipped and the interrupted one continues from its OUT/runs/<name>/last.
    The ``real-pairs`` stages run only with ``real_roots`` (folders of rectified pairs)."""
    ensure_writable_dir(out_dir)
    with locked_out_dir(out_dir):
        return _run_recipe(preset, out_dir, root, seed, resume, device, amp, rerun_path, steps, batch_size,
                           lr, num_scenes, num_workers, progress, real_roots, ckpt_every, ckpt_minutes,
                           teacher, val_roots, imagenet)


def _run_recipe(preset, out_dir, root, seed, resume, device, amp, rerun_path, steps, batch_size, lr,
                num_scenes, num_workers, progress, real_roots, ckpt_every, ckpt_minutes, teacher,
                val_roots, imagenet) -> list[Path]:
    recipe = get_recipe(preset)
    cfg = get_preset(preset)
    stages = [override(s, steps=steps, batch_size=batch_size, lr=lr) for s in recipe.stages
              if s.data != "real-pairs" or real_roots]
    if num_scenes is not None:
        stages = [replace(s, num_scenes=num_scenes, mix=tuple((d, min(n, num_scenes)) for d, n in s.mix))
                  for s in stages]
    if ckpt_every is not None:
        stages = [replace(s, ckpt_every=ckpt_every) for s in stages]
    if ckpt_minutes is not None:
        stages = [replace(s, ckpt_minutes=ckpt_minutes) for s in stages]
    check_recipe_inputs(stages, real_roots=real_roots, teacher=teacher, val_roots=val_roots, imagenet=imagenet)
    info = init_distributed(device)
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
                       # an earlier stage of this recipe, else a shipped checkpoint's name
                       vsn_from=str(done.get(s.vsn_from, s.vsn_from)) if s.vsn_from else None,
                       smn_from=str(done.get(s.smn_from, s.smn_from)) if s.smn_from else None,
                       num_workers=num_workers, progress=progress, teacher=teacher, val_roots=val_roots,
                       imagenet=imagenet)
        done[s.name] = run_stage(run, info)
    return list(done.values())

