"""``svs train vsn|smn|e2e|recipe``: the three training stages and the tiny recipe.

Runs unchanged under ``torchrun --nproc_per_node N -m svs_model.cli.main train ...``
(DistributedDataParallel, gloo on CPU / nccl on GPU; rank 0 writes)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.errors import SVSError

STAGE_CHOICES = ("vsn", "smn", "e2e", "recipe")
FLOAT32_MAX = 3.4028234663852886e38  # numpy.finfo(float32).max, without importing numpy


def train(
    stage: Annotated[str, typer.Argument(help="vsn, smn, e2e, or recipe (all stages of the preset's recipe)")],
    out: Annotated[Path, typer.Option("--out", help="output folder (training state in OUT/last, checkpoint in OUT/<preset>-<stage>, e.g. OUT/tiny-vsn)")],
    preset: Annotated[str, typer.Option("--preset", help="tiny, mobile (ImageNet MobileNetV2 VSN, canonical camera: the real-photo chain) or paper; model size and hyper-parameters")] = "tiny",
    data: Annotated[str | None, typer.Option("--data", help="synth-driving, synth-flying, kitti-raw, kitti2015 or sceneflow (default: the recipe's)")] = None,
    root: Annotated[list[Path] | None, typer.Option("--root", help="dataset folder; for synth-* an SVS-Synth scene cache (rendered on first use); for real-pairs one or more folders of rectified pairs (repeat --root)")] = None,
    real: Annotated[list[Path] | None, typer.Option("--real", help="recipe: folders of real rectified pairs; adds the real-photo stages (tiny-real-smn, tiny-real-vsn, tiny-real-e2e)")] = None,
    photometric_weight: Annotated[float | None, typer.Option("--photometric-weight", help="weight of the self-supervised photometric reconstruction term (default: the recipe's)")] = None,
    proxy_filter: Annotated[str | None, typer.Option("--proxy-filter", help="real-pairs: none or depth-hints (keep an SGBM proxy label only where it rebuilds the left view better than the prediction)")] = None,
    crop_jitter: Annotated[float | None, typer.Option("--crop-jitter", help="vsn / e2e: widen the resize range by this and crop anywhere in the frame, so a rig's horizon row is not learned as a depth cue (default: the recipe's)")] = None,
    real_repeat: Annotated[int | None, typer.Option("--real-repeat", help="real-pairs: how many times the real training pairs are listed beside the synthetic mix (default: the recipe's)")] = None,
    sequence_balance: Annotated[bool | None, typer.Option("--sequence-balance/--no-sequence-balance", help="real-pairs: resample the real sequences by the square root of their size ratio, so one long drive does not drown the other rigs (default: the recipe's)")] = None,
    gt_depth: Annotated[str, typer.Option("--gt-depth", help="kitti-raw / kitti2015: LiDAR depth axis, velo-x (the authors', default) or cam-z")] = "velo-x",
    proxy_cache: Annotated[Path | None, typer.Option("--proxy-cache", help="real-pairs: folder of the cached SGBM proxy labels, shareable between runs (default OUT/proxy-cache)")] = None,
    teacher: Annotated[Path | None, typer.Option("--teacher", help="real-pairs: folder of a stereo teacher's disparity maps (NAME_disp_left.png / NAME_disp_right.png beside each pair's path, KITTI 16-bit PNG); stages with labels=teacher use them where a pair has them, SGBM proxies elsewhere")] = None,
    val_root: Annotated[list[Path] | None, typer.Option("--val-root", help="real-pairs: a folder of pairs held out whole for validation (repeat for several)")] = None,
    imagenet: Annotated[Path | None, typer.Option("--imagenet", help="preset mobile, vsn stage: the MobileNetV2 1.0 ImageNet TFLite file the encoder starts from")] = None,
    synth_cache: Annotated[Path | None, typer.Option("--synth-cache", help="real-pairs: SVS-Synth scene cache of the synthetic mix (default OUT/synth-cache)")] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="optimiser steps (default: the recipe's)")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", help="samples per step and process")] = None,
    lr: Annotated[float | None, typer.Option("--lr", help="base learning rate")] = None,
    optimizer: Annotated[str | None, typer.Option("--optimizer", help="sgd or adam (default: the recipe's; "
                                                   "the schedule is kept)")] = None,
    vsn_from: Annotated[str | None, typer.Option("--vsn-from", help="checkpoint whose VSN initialises this run (e2e)")] = None,
    smn_from: Annotated[str | None, typer.Option("--smn-from", help="checkpoint whose SMN initialises this run (smn finetune, e2e)")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="continue from OUT/last exactly where it stopped")] = False,
    seed: Annotated[int, typer.Option("--seed", help="seed of initialisation, data order and augmentation")] = 0,
    rerun: Annotated[Path | None, typer.Option("--rerun", help="log training curves and sample predictions to this .rrd")] = None,
    device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda")] = "auto",
    amp: Annotated[bool, typer.Option("--amp", help="mixed precision: float16 on CUDA, bfloat16 autocast on the CPU (faster only on CPUs with AVX512-BF16 or AMX)")] = False,
    num_scenes: Annotated[int | None, typer.Option("--num-scenes", help="SVS-Synth training scenes (default: the recipe's)")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="DataLoader worker processes")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="show the progress bar")] = True,
    ckpt_every: Annotated[int | None, typer.Option("--ckpt-every", help="save the resumable state in OUT/last "
                                                   "every N steps (default: the recipe's)")] = None,
    ckpt_minutes: Annotated[float | None, typer.Option("--ckpt-minutes", help="also save it every M minutes "
                                                       "of training (default 5; 0 = by steps only). "
                                                       "Ctrl+C / SIGTERM save it too, then exit 130 / 143")] = None,
    recipe_stage: Annotated[str | None, typer.Option("--recipe-stage", help="run this named stage of the preset's recipe (e.g. tiny-smn-match; default: the stage of this kind that trains on --data)")] = None,
    batchnorm: Annotated[bool, typer.Option("--batchnorm", help="vsn: BatchNorm in the pool1..pool4 branches "
                                            "(the authors' first stage); a later `train vsn --vsn-from` "
                                            "run continues without it, BN folded into the convs")] = False,
) -> None:
    """Train the VSN (self-supervised), the SMN (disparity supervision) or both end to end."""
    from dataclasses import replace

    from svs_model.train.recipes import get_recipe, override

    if stage not in STAGE_CHOICES:
        raise SVSError(f"unknown stage {stage!r}; choose one of {', '.join(STAGE_CHOICES)}")
    if num_scenes is not None and num_scenes < 1:
        raise SVSError(f"--num-scenes must be >= 1, got {num_scenes}")
    if workers is not None and workers < 0:
        raise SVSError(f"--workers must be >= 0, got {workers}")
    if device not in ("auto", "cpu", "cuda"):  # the loop's resolve_device, before torch
        raise SVSError(f"unknown --device {device!r}; choose auto, cpu or cuda")
    if ckpt_every is not None and ckpt_every < 1:
        raise SVSError(f"--ckpt-every must be >= 1, got {ckpt_every}")
    if ckpt_minutes is not None and not 0 <= ckpt_minutes < float("inf"):
        raise SVSError(f"--ckpt-minutes must be a finite number >= 0, got {ckpt_minutes}")
    if lr is not None and lr > 0 and not lr <= FLOAT32_MAX:  # > 0 and NaN: the recipe's check
        raise SVSError(f"--lr {lr:g}: the weights are float32 (at most {FLOAT32_MAX:.3g}), so an update "
                       "this large cannot even be applied; use a learning rate such as 1e-4")
    if rerun is not None and rerun.suffix != ".rrd":
        raise SVSError(f"--rerun {rerun}: expected a .rrd file name")
    if gt_depth not in ("velo-x", "cam-z"):
        raise SVSError(f"--gt-depth: expected velo-x or cam-z, got {gt_depth!r}")
    roots = list(root or [])
    for r in roots:
        if data is not None and not data.startswith("synth-") and not r.is_dir():
            raise SVSError(f"{r}: --root folder not found")
    for r in [*(real or []), *(val_root or [])]:
        if not r.is_dir():
            raise SVSError(f"{r}: folder not found")
    if teacher is not None and not teacher.is_dir():
        raise SVSError(f"{teacher}: --teacher folder not found")
    if imagenet is not None and not imagenet.is_file():
        raise SVSError(f"{imagenet}: --imagenet file not found")
    if len(roots) > 1 and data != "real-pairs":
        raise SVSError("several --root folders are only for --data real-pairs")
    if real and stage != "recipe":
        raise SVSError("--real is for `train recipe`; a single stage takes --data real-pairs --root DIR")
    recipe = get_recipe(preset)
    if stage == "recipe":
        if recipe_stage is not None:
            raise SVSError("--recipe-stage names one stage of `train vsn|smn|e2e`; drop it for `train recipe`")
        if data is not None or vsn_from or smn_from or batchnorm or optimizer:
            raise SVSError("train recipe sets --data, --vsn-from, --smn-from, --optimizer and the VSN's "
                           "BatchNorm per stage; drop them")
        per_stage = {"--photometric-weight": photometric_weight, "--proxy-filter": proxy_filter,
                     "--crop-jitter": crop_jitter, "--real-repeat": real_repeat,
                     "--sequence-balance/--no-sequence-balance": sequence_balance,
                     "--proxy-cache": proxy_cache, "--synth-cache": synth_cache}
        given = [k for k, v in per_stage.items() if v is not None]
        if given:  # run_recipe takes none of them: they would be silently ignored
            raise SVSError(f"{', '.join(given)} would be ignored: train recipe sets them per stage "
                           "(train one stage to change them); drop them")
        if gt_depth != "velo-x":
            raise SVSError("--gt-depth would be ignored: no stage of a recipe reads KITTI's LiDAR; drop it")
        from svs_model.train.stages import run_recipe  # torch: after the option checks

        run_recipe(preset, out, root=roots[0] if roots else None, seed=seed, resume=resume, device=device,
                   amp=amp, rerun_path=rerun, steps=steps, batch_size=batch_size, lr=lr, num_scenes=num_scenes,
                   num_workers=workers, progress=progress, real_roots=real or None,
                   ckpt_every=ckpt_every, ckpt_minutes=ckpt_minutes, teacher=teacher,
                   val_roots=val_root or None, imagenet=imagenet)
        return
    names = [s.name for s in recipe.stages if s.stage == stage]
    if recipe_stage is not None and recipe_stage not in names:
        raise SVSError(f"--recipe-stage {recipe_stage!r}: not a {stage} stage of the {preset} recipe "
                       f"(choose one of {', '.join(names)})")
    chosen = recipe.stage(recipe_stage or stage, data)
    from svs_model.train.preflight import check_stage_options

    check_stage_options(replace(chosen, data=data or chosen.data), teacher=teacher, val_roots=val_root,
                        imagenet=imagenet, vsn_from=vsn_from,
                        real_only={"--proxy-filter": proxy_filter, "--real-repeat": real_repeat,
                                   "--sequence-balance/--no-sequence-balance": sequence_balance,
                                   "--proxy-cache": proxy_cache, "--synth-cache": synth_cache})
    stage_recipe = override(chosen, steps=steps, batch_size=batch_size, lr=lr, data=data,
                            optimizer=optimizer, photometric_weight=photometric_weight,
                            proxy_filter=proxy_filter, crop_jitter=crop_jitter,
                            real_repeat=real_repeat, sequence_balance=sequence_balance)
    if num_scenes is not None:
        stage_recipe = replace(stage_recipe, num_scenes=num_scenes)
    if ckpt_every is not None:
        stage_recipe = replace(stage_recipe, ckpt_every=ckpt_every)
    if ckpt_minutes is not None:
        stage_recipe = replace(stage_recipe, ckpt_minutes=ckpt_minutes)
    from svs_model.train.stages import StageRun, run_stage  # torch: after the option checks

    run_root = roots if stage_recipe.data == "real-pairs" else (roots[0] if roots else None)
    run = StageRun(recipe=stage_recipe, preset=preset, out_dir=out, checkpoint_dir=out / f"{preset}-{stage}",
                   root=run_root, seed=seed, synth_cache=synth_cache, proxy_cache=proxy_cache, gt_depth=gt_depth, resume=resume, device=device, amp=amp, rerun_path=rerun,
                   vsn_from=vsn_from, smn_from=smn_from,
                   num_workers=workers, progress=progress, batchnorm=batchnorm, teacher=teacher,
                   val_roots=val_root or None, imagenet=imagenet)
    run_stage(run)
