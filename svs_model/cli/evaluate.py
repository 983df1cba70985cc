"""``svs eval-depth`` and ``svs eval-stereo``: score saved predictions against ground truth
with the protocols of ``svs_model.eval.depth_protocol`` / ``svs_model.eval.stereo_protocol``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from svs_model.errors import SVSError
from svs_model.eval.metrics import DEPTH_METRIC_KEYS

DEPTH_KEYS = (*DEPTH_METRIC_KEYS, "n_frames")
STEREO_KEYS = ("d1_bg", "d1_fg", "d1_all", "epe", "n_pixels", "density")


def load_depth_npz(path: Path, what: str) -> dict:
    """An .npz of (H, W) depth maps keyed by frame id (pickles refused)."""
    import zipfile

    import numpy as np

    from svs_model.io_utils import require_file

    require_file(path, f"{what} .npz")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):  # an .npz is a zip archive
        raise SVSError(f"{path}: not an .npz archive (starts {magic!r}); expected an .npz of (H, W) "
                       "depth maps in metres keyed by frame id (np.savez)")
    check_npz_sizes(path, what)
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {key: npz[key] for key in npz.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise SVSError(f"{path}: cannot read {what} .npz ({e})") from None


def check_npz_sizes(path: Path, what: str) -> None:
    """Every array of an .npz from its .npy header, before any is loaded: a depth map holds at
    most ``max_image_pixels()`` values (a few MB of zip can expand to gigabytes)."""
    import zipfile

    import numpy as np

    from svs_model.io_utils import max_image_pixels

    limit = max_image_pixels()
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                n = int(np.prod(shape, dtype=object))
                if n > limit:
                    dims = "x".join(map(str, shape))
                    raise SVSError(f"{path}: {what} {info.filename[:-4]!r} is a {dims} array ({n} values, "
                                   f"{n * dtype.itemsize / 1e9:.3g} GB); a depth map holds at most {limit} "
                                   "(raise $SVS_MAX_IMAGE_PIXELS for larger images)")
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise SVSError(f"{path}: cannot read {what} .npz ({e})") from None


def resized_frames(preds: dict, gts: dict) -> list[str]:
    """Frame ids whose (H, W) prediction differs in size from its ground truth (the protocol
    resizes those, nearest, to the GT's size)."""
    import numpy as np

    return sorted(k for k in set(preds) & set(gts)
                  if np.ndim(preds[k]) == 2 and np.ndim(gts[k]) == 2
                  and np.shape(preds[k]) != np.shape(gts[k]))


def write_json(path: Path, payload: dict) -> None:
    from svs_model.io_utils import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2) + "\n")


def _fmt(value) -> str:
    if value is None:
        return "-"
    return str(value) if isinstance(value, int) else f"{value:.4f}"


def markdown_table(result: dict, keys: tuple[str, ...], headers: tuple[str, ...]) -> str:
    return "\n".join([
        "| " + " | ".join(headers) + " |",
        "|" + "---|" * len(headers),
        "| " + " | ".join(_fmt(result[k]) for k in keys) + " |",
    ])


def eval_depth(
    pred: Annotated[Path, typer.Option("--pred", help="predicted depth (m), .npz keyed by frame id")],
    gt: Annotated[Path, typer.Option("--gt", help="ground-truth depth (m, 0 = none), .npz keyed by frame id")],
    cap: Annotated[int, typer.Option("--cap", help="80: 0.001-80 m, 50: 1-50 m")] = 80,
    crop: Annotated[str, typer.Option("--crop", help="garg, eigen or none")] = "garg",
    median_scaling: Annotated[bool, typer.Option("--median-scaling", help="scale each prediction by median(gt)/median(pred) (off: SVS is metric)")] = False,
    json_out: Annotated[Path | None, typer.Option("--json", help="also write the metrics here")] = None,
) -> None:
    """KITTI depth metrics (per image, then the mean; Eigen / Garg protocol, see
    svs_model/eval/depth_protocol.py)."""
    from svs_model.eval.depth_protocol import (
        CAPS,
        CROPS,
        ZERO_DISPARITY_RULE,
        evaluate_depth_frames,
    )

    if cap not in CAPS:
        raise SVSError(f"--cap: expected 80 or 50, got {cap}")
    if crop not in (*CROPS, "none"):
        raise SVSError(f"--crop: expected garg, eigen or none, got {crop!r}")
    if json_out is not None:
        from svs_model.cli.options import check_writable_file

        check_writable_file(json_out, "--json")
    preds = load_depth_npz(pred, "prediction")
    gts = load_depth_npz(gt, "ground truth")
    result = evaluate_depth_frames(preds, gts, cap=cap, crop=crop, median_scaling=median_scaling)
    resized = resized_frames(preds, gts)
    if resized:
        import sys

        first = resized[0]
        ph, pw = preds[first].shape
        gh, gw = gts[first].shape
        print(f"warning: {len(resized)} of {len(gts)} predictions differ in size from their ground "
              f"truth (e.g. {first!r}: {pw}x{ph} vs {gw}x{gh}); resized (nearest) to the ground "
              "truth's size", file=sys.stderr)
    payload = {k: result[k] for k in DEPTH_KEYS}
    payload["resized_frames"] = resized
    # precomputed maps: the caller's GT axis; +inf depth (zero disparity) scores as the cap's max
    payload["gt_depth"] = "as given (--gt)"
    payload["zero_disparity"] = ZERO_DISPARITY_RULE
    lo, hi = CAPS[cap]
    typer.echo(f"depth: {payload['n_frames']} frames, cap {lo:g}-{hi:g} m, crop {crop}"
               + (", median scaling" if median_scaling else ""))
    typer.echo(markdown_table(payload, DEPTH_KEYS,
                              ("AbsRel", "SqRel", "RMSE", "RMSE log", "d<1.25", "d<1.25^2",
                               "d<1.25^3", "frames")))
    if json_out is not None:
        write_json(json_out, payload)


def eval_stereo(
    pred: Annotated[Path, typer.Option("--pred", help="folder of <frame id>.png (KITTI 16-bit, x256) or <frame id>.npy (px, <0 = none)")],
    gt: Annotated[Path, typer.Option("--gt", help="KITTI 2015/2012 training folder (disp_occ_0/, obj_map/ or disp_occ/; or <id>/disp_occ_0.png)")],
    json_out: Annotated[Path | None, typer.Option("--json", help="also write the metrics here")] = None,
) -> None:
    """KITTI stereo D1 (percent, pixel-weighted over the set) and EPE, as the KITTI devkit
    (svs_model/eval/stereo_protocol.py)."""
    from svs_model.eval.stereo_protocol import (
        evaluate_stereo_frames,
        load_kitti_gt_folder,
        load_prediction_folder,
    )

    preds = load_prediction_folder(pred)
    gts = load_kitti_gt_folder(gt)
    result = evaluate_stereo_frames(preds, gts)
    payload = {k: result[k] for k in STEREO_KEYS}
    payload["units"] = {"d1_bg": "percent", "d1_fg": "percent", "d1_all": "percent",
                        "epe": "px", "density": "percent"}
    typer.echo(f"stereo: {len(gts)} frames, {payload['n_pixels']} ground-truth pixels; "
               "D1 and density in percent, EPE in px")
    typer.echo(markdown_table(payload, STEREO_KEYS,
                              ("D1-bg %", "D1-fg %", "D1-all %", "EPE px", "pixels", "density %")))
    if json_out is not None:
        write_json(json_out, payload)
