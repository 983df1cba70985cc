"""``svs predict``: disparity, depth, the synthetic right view and P for each image."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.cli.common_options import (
    DEFAULT_BACKEND,
    DEFAULT_CHECKPOINT,
    DEFAULT_DEVICE,
    DEFAULT_PRECISION,
    BackendOpt,
    BaselineOpt,
    CalibOpt,
    CheckpointOpt,
    CxOpt,
    CyOpt,
    DeviceOpt,
    FxOpt,
    FyOpt,
    PrecisionOpt,
)
from svs_model.errors import SVSError

MODE_HELP = "svs (synthesise the right view) | stereo_gt_right (match the real --right) | prob_disp (VSN only)"


def camera_for(image_wh: tuple[int, int], calib: Path | None, intrinsics: list[float | None],
               exif_focal_35mm: float | None = None):
    """(ResolvedCamera, note): ``svs_model.camera.resolve_camera`` (--calib > --fx/--fy/--cx/
    --cy/--baseline > the photo's EXIF focal > KITTI's field of view); the note is its
    summary line when the camera was not given (EXIF or assumed), else None."""
    from svs_model.camera import resolve_camera

    fx, fy, cx, cy, baseline = intrinsics
    resolved = resolve_camera(*image_wh, calib=calib, fx=fx, fy=fy, cx=cx, cy=cy, baseline_m=baseline,
                              exif_focal_35mm=exif_focal_35mm)
    note = None
    if resolved.source in ("exif", "assumed"):
        note = resolved.summary() + (" (give --calib or --fx/--baseline for metric depth)" if resolved.assumed
                                     else "")
    return resolved, note


# the suffixes write_outputs adds to a stem (the longest one bounds the path length)
OUTPUT_SUFFIXES = ("_disparity.npy", "_disparity.png", "_right_view.png", "_prob_volume.npy",
                   "_prob_disparity.npy", "_depth.npy", "_intrinsics.json")
# the staging folder of a frame inside --out: ".<stem>.XXXXXXXX.tmp/"
STAGING_EXTRA = 15


def write_outputs(out_dir: Path, stem: str, pred) -> list[Path]:
    """The per-image files, all or none: each is written into a staging folder inside
    ``out_dir`` and, once every one is complete, renamed into place (renames within one
    file system need no space). On a failure (a full disk, say) the frame's files already
    renamed are removed again, so ``out_dir`` never holds some of a frame's outputs only."""
    import os
    import shutil
    import tempfile

    import numpy as np

    from svs_model.camera import write_intrinsics_json
    from svs_model.colormaps import colorize_disparity
    from svs_model.io_utils import WriteError, save_npy, write_error_reason, write_image_rgb

    arrays = {
        "_disparity.npy": pred.disparity_px.astype(np.float32),
        "_disparity.png": colorize_disparity(pred.disparity_px),
        "_right_view.png": pred.right_view,
        "_prob_volume.npy": pred.prob_volume.astype(np.float16),
        "_prob_disparity.npy": pred.prob_disparity.astype(np.float32),
    }
    if pred.depth_m is not None:
        arrays["_depth.npy"] = pred.depth_m.astype(np.float32)
    if getattr(pred, "resolved_camera", None) is not None:  # the camera the depth used, and its source
        arrays["_intrinsics.json"] = pred.resolved_camera
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{stem}.", suffix=".tmp", dir=out_dir))
    except OSError as e:
        raise SVSError(f"{out_dir}: cannot write the outputs of {stem} ({write_error_reason(e, out_dir)})") from None
    done: list[Path] = []
    try:
        for suffix, array in arrays.items():
            writer = (write_image_rgb if suffix.endswith(".png") else write_intrinsics_json
                      if suffix.endswith(".json") else save_npy)
            writer(staging / f"{stem}{suffix}", array)
        for suffix in arrays:
            os.replace(staging / f"{stem}{suffix}", out_dir / f"{stem}{suffix}")
            done.append(out_dir / f"{stem}{suffix}")
    except (SVSError, OSError) as e:
        for p in done:
            p.unlink(missing_ok=True)
        reason = (write_error_reason(e, out_dir) if isinstance(e, OSError)
                  else e.reason if isinstance(e, WriteError) else str(e))
        raise SVSError(f"{out_dir}: cannot write the outputs of {stem} ({reason}); none of its "
                       "files were kept") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return done


def predict(
    images: Annotated[list[Path], typer.Argument(help="Left images (any size; resized to the network's).")],
    out: Annotated[Path, typer.Option(help="Output folder.")],
    checkpoint: CheckpointOpt = DEFAULT_CHECKPOINT,
    right: Annotated[list[Path] | None, typer.Option(help="Real right view(s), one per image "
                                                          "(mode stereo_gt_right).")] = None,
    mode: Annotated[str, typer.Option(help=MODE_HELP)] = "svs",
    calib: CalibOpt = None, fx: FxOpt = None, fy: FyOpt = None, cx: CxOpt = None, cy: CyOpt = None,
    baseline: BaselineOpt = None,
    device: DeviceOpt = DEFAULT_DEVICE,
    precision: PrecisionOpt = DEFAULT_PRECISION,
    backend: BackendOpt = DEFAULT_BACKEND,
    onnx: Annotated[Path | None, typer.Option(help="With an ONNX --backend: run this file from `svs export-onnx` "
                                                   "(it must match --checkpoint) instead of the cache.")] = None,
) -> None:
    """Predict disparity (px, original resolution) and metric depth for each image.

    Writes <stem>_disparity.npy/.png, <stem>_depth.npy, <stem>_right_view.png,
    <stem>_prob_volume.npy (float16, D x h x w), <stem>_prob_disparity.npy and
    <stem>_intrinsics.json (the camera and where it came from) to --out.
    """
    import os

    from svs_model.cli import options
    from svs_model.io_utils import IMAGE_SUFFIXES, list_images, read_image_rgb
    from svs_model.prediction import MODES

    # every option is checked before torch is imported or a model is loaded
    if mode not in MODES:
        raise SVSError(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    options.check_model_options(precision, device, backend, onnx)
    options.check_camera_options(fx, fy, cx, cy, baseline, calib)
    # a folder stands for its images (name order)
    images = [q for p in images for q in (list_images(p) if p.is_dir() else [p])]
    for p in images:
        if p.exists() and p.suffix.lower() not in IMAGE_SUFFIXES:
            raise SVSError(f"{p}: not an image (expected one of {', '.join(IMAGE_SUFFIXES)})")
    rights = list(right or [])
    if mode == "stereo_gt_right" and len(rights) != len(images):
        raise SVSError(f"--mode stereo_gt_right needs one --right per image ({len(images)} images, "
                       f"{len(rights)} --right)")
    if mode != "stereo_gt_right" and rights:
        raise SVSError("--right is only used with --mode stereo_gt_right")
    stems = [p.stem for p in images]
    if len(set(stems)) != len(stems):
        raise SVSError("two input images share a file name stem; their outputs would collide")
    longest = max(len(os.fsencode(stem)) for stem in stems) + max(map(len, OUTPUT_SUFFIXES))
    options.check_writable_dir(out, "--out", longest_name=longest + STAGING_EXTRA)
    # fail on a bad file (unreadable, too large, too small) before loading the model
    lefts = [read_image_rgb(p) for p in images]
    right_images = [read_image_rgb(p) for p in rights]
    intrinsics = [fx, fy, cx, cy, baseline]
    from svs_model.camera import exif_focal_35mm

    cameras = []
    for p, left in zip(images, lefts, strict=True):
        try:
            cameras.append(camera_for((left.shape[1], left.shape[0]), calib, intrinsics, exif_focal_35mm(p)))
        except SVSError as e:
            raise SVSError(f"{p}: {e}") from None
    from svs_model.pipeline import check_image, load_pipeline, require_parts

    for p, im in zip([*images, *rights], [*lefts, *right_images], strict=True):
        check_image(im, str(p))  # names the file, not the batch position
    for i, (path, left) in enumerate(zip(images, lefts, strict=True)):
        r = right_images[i] if right_images else None
        if r is not None and r.shape != left.shape:
            raise SVSError(f"{rights[i]}: right view is {r.shape[1]}x{r.shape[0]}, "
                           f"left {path} is {left.shape[1]}x{left.shape[0]}")
    require_parts(mode, checkpoint, option="--mode")
    pipe = load_pipeline(checkpoint, preset=None, device=device, precision=precision, backend=backend,
                         onnx_path=onnx)
    for path, (cam, _) in zip(images, cameras, strict=True):  # every camera before any output
        try:
            pipe.network_warp(cam.camera)
        except SVSError as e:
            raise SVSError(f"{path}: {e}") from None
    noted: set[str] = set()
    for i, (path, left) in enumerate(zip(images, lefts, strict=True)):
        cam, note = cameras[i]
        if note and note not in noted:
            typer.echo(note)
            noted.add(note)
        r = right_images[i] if right_images else None
        pred = pipe.predict(left, right=r, camera=cam, mode=mode)
        try:
            write_outputs(out, path.stem, pred)
        except SVSError as e:
            done = f"; the outputs of the {i} image(s) before it are complete" if i else ""
            raise SVSError(f"{e}{done}") from None
        d = pred.disparity_px
        typer.echo(f"{path.name}: disparity {d.min():.1f}..{d.max():.1f} px, camera {cam.source} "
                   f"(fx {cam.camera.fx:.1f} px), {pred.timings_ms['total']:.0f} ms -> {out / path.stem}_*")
