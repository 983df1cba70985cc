"""``svs heldout`` and ``svs road``: the two model-choice readouts (``svs_model.eval.heldout``,
``svs_model.eval.road``), one JSON line each on stdout."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from svs_model.eval.heldout import DEFAULT_PROXY_CACHE, SPLITS


def heldout(
    root: Annotated[list[Path], typer.Option(help="Folder of rectified pairs (repeatable).")],
    checkpoint: Annotated[str | None, typer.Option(help="Checkpoint (name or folder) scored whole.")] = None,
    vsn: Annotated[str | None, typer.Option(help="Checkpoint whose VSN is scored (with --smn).")] = None,
    smn: Annotated[str | None, typer.Option(help="Checkpoint whose SMN is scored (with --vsn).")] = None,
    split: Annotated[str, typer.Option(help="all | train | val: the frames of each folder scored.")] = "all",
    teacher: Annotated[Path | None, typer.Option(help="Folder of a stereo teacher's disparity maps "
                                                      "(the labels; SGBM proxies where it has none).")] = None,
    proxy_cache: Annotated[Path, typer.Option(help="Where SGBM proxy labels are cached.")] = DEFAULT_PROXY_CACHE,
) -> None:
    """Rank checkpoints on held-out real pairs without ground truth: mono, stereo and VSN-only
    D1 / EPE against teacher or SGBM labels (one JSON line)."""
    from svs_model.cli import options
    from svs_model.eval.heldout import check_parts, heldout_scores

    options.check_choice(split, SPLITS, "--split")
    check_parts(checkpoint, vsn, smn)
    typer.echo(json.dumps(heldout_scores(root, proxy_cache, split, checkpoint, vsn, smn, teacher)))


def road(
    checkpoint: Annotated[list[str], typer.Option(help="Checkpoint (name or folder; repeatable).")],
    root: Annotated[Path, typer.Option(help="KITTI folder with LiDAR depth (svs eval's layouts).")],
) -> None:
    """The predicted road's height below the camera by LiDAR distance band, per frame (one
    JSON line per checkpoint and frame)."""
    from svs_model.eval.road import road_rows

    for row in road_rows(checkpoint, root):
        typer.echo(json.dumps(row))
