"""``svs eval``: run one method over a dataset and print the paper's tables for it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.cli.common_options import (
    CHECKPOINT_HELP,
    DEFAULT_BACKEND,
    DEFAULT_CHECKPOINT,
    DEFAULT_DEVICE,
    DEFAULT_PRECISION,
    KITTI_SIZE_TEXT,
    BackendOpt,
    DeviceOpt,
    PrecisionOpt,
)

# --vsn-from / --smn-from may stand in for a checkpoint, so None is the default here
EvalCheckpointOpt = Annotated[str | None, typer.Option(
    "--checkpoint", help=f"{CHECKPOINT_HELP} With --vsn-from / --smn-from none is loaded unless given.")]


def eval_model(
    dataset: Annotated[str, typer.Option(help="synth | kitti-eigen | kitti2015 | sceneflow | middlebury")] = "synth",
    root: Annotated[Path | None, typer.Option(help="Dataset folder (synth: omit to render fresh test scenes, "
                                                     "or a folder written by `svs synth`).")] = None,
    checkpoint: EvalCheckpointOpt = None,
    method: Annotated[str, typer.Option(help="svs | prob_disp | stereo_gt_right | bm | sgbm")] = "svs",
    cap: Annotated[int | None, typer.Option(help="Depth cap 80 or 50 m (default: both).")] = None,
    crop: Annotated[str, typer.Option(help="Depth crop: garg | eigen | none.")] = "garg",
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the scores as JSON here.")] = None,
    num: Annotated[int | None, typer.Option(help="Evaluate the first N frames (synth: render N scenes, "
                                                    "default 40).")] = None,
    size: Annotated[str, typer.Option(help="Synth scene size WxH.")] = KITTI_SIZE_TEXT,
    seed: Annotated[int, typer.Option(help="First synth test seed (>= 10000000).")] = 10_000_000,
    frames: Annotated[str | None, typer.Option(help="kitti2015: only the frames numbered FIRST-LAST "
                                                     "(e.g. 107-149, the real-photo validation range).")] = None,
    split: Annotated[Path | None, typer.Option(help="kitti-eigen: the test list "
                                                       "(default ROOT/eigen_test_files.txt).")] = None,
    vsn_from: Annotated[str | None, typer.Option(help="Take the VSN weights from this checkpoint.")] = None,
    smn_from: Annotated[str | None, typer.Option(help="Take the SMN weights from this checkpoint.")] = None,
    preset: Annotated[str | None, typer.Option(help="Preset the checkpoints must be for (default: the checkpoint's own).")] = None,
    batch_size: Annotated[int, typer.Option(help="Frames per network forward.")] = 4,
    device: DeviceOpt = DEFAULT_DEVICE,
    precision: PrecisionOpt = DEFAULT_PRECISION,
    backend: BackendOpt = DEFAULT_BACKEND,
    gt_depth: Annotated[str, typer.Option("--gt-depth", help="LiDAR ground-truth axis: velo-x (the authors' and "
                                          "monodepth2's, default) | cam-z (camera 2's z)")] = "velo-x",
) -> None:
    """Evaluate a method on a dataset: the seven depth metrics per cap and D1 / EPE."""
    import time

    from svs_model.cli import options
    from svs_model.eval import report
    from svs_model.eval import runner as ev

    t0 = time.perf_counter()
    options.check_choice(dataset, ev.DATASETS, "--dataset")
    options.check_choice(method, ev.METHODS, "--method")
    options.check_choice(crop, ev.CROPS, "--crop")
    options.check_model_options(precision, device, backend)
    options.check_choice(gt_depth, ev.GT_DEPTH_AXES, "--gt-depth")
    caps = options.check_caps(cap)
    size_wh = options.parse_size(size)
    options.check_test_seed(seed)
    if batch_size < 1:
        from svs_model.errors import SVSError

        raise SVSError(f"--batch-size: need at least 1, got {batch_size}")
    if json_out is not None:
        options.check_writable_file(json_out, "--json")
    data = ev.open_dataset(dataset, root, num=num, seed=seed, size_wh=size_wh, split=split, gt_depth=gt_depth,
                           frames=None if frames is None else ev.parse_frame_range(frames))

    pipeline, ckpt_info = None, None
    if method in ev.NETWORK_METHODS:
        if checkpoint is None and vsn_from is None and smn_from is None:
            checkpoint = DEFAULT_CHECKPOINT
        pipeline = ev.load_method_pipeline(method, checkpoint, vsn_from, smn_from, preset=preset, device=device,
                                               precision=precision, backend=backend)
        ckpt_info = {k: {"path": v.get("path"), "stage": v.get("stage"), "preset": v.get("preset")}
                     for k, v in pipeline.info.items()}

    scores = ev.evaluate(data, method, pipeline, caps=caps, crop=crop,
                         depth=dataset in ev.DEPTH_DATASETS, batch_size=batch_size, progress=f"eval {method}")
    depth_frames = sum(scores.get(f"cap{c}", {}).get("n_frames", 0) for c in caps)
    if depth_frames == 0 and not scores.get("n_pixels"):
        from svs_model.errors import SVSError

        where = "" if root is None else f"{root}: "
        raise SVSError(f"{where}none of the {scores['n_frames']} frames has ground truth to score (--dataset "
                       f"{dataset}: disparity maps such as disp_occ_0/, or LiDAR depth); nothing was scored")
    label = method if checkpoint is None or method in ev.OPENCV_METHODS else f"{method} ({checkpoint})"
    typer.echo(report.eval_markdown(label, scores, caps), nl=False)
    if json_out is not None:
        result = {"dataset": dataset, "root": None if root is None else str(root), "method": method,
                  "checkpoint": ckpt_info, "precision": precision if pipeline is not None else None,
                  "backend": backend if pipeline is not None else None,
                  "crop": crop, "caps": list(caps),
                  "gt_depth": ev.gt_depth_description(dataset, root, gt_depth),
                  "zero_disparity": ev.ZERO_DISPARITY_RULE, **scores,
                  "meta": {"seed": seed if dataset == "synth" and root is None else None,
                           "size_wh": list(size_wh) if dataset == "synth" and root is None else None,
                           "seconds": time.perf_counter() - t0}}
        report.write_json(json_out, result)
