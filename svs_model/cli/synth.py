"""``svs synth``: write SVS-Synth scenes (exact ground truth) in a real dataset layout."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from svs_model.errors import SVSError


def parse_size(text: str) -> tuple[int, int]:
    """'1242x375' -> (1242, 375)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise SVSError(f"--size: expected WIDTHxHEIGHT such as 1242x375, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def synth(
    out: Annotated[Path, typer.Option("--out", help="Output folder (created).")],
    num: Annotated[int, typer.Option("--num", help="Number of stereo pairs.")] = 10,
    seed: Annotated[int, typer.Option("--seed", help="Dataset seed (same seed, same data).")] = 0,
    size: Annotated[str | None, typer.Option(
        "--size", help="WIDTHxHEIGHT; default 1242x375 for KITTI layouts, 960x540 for sceneflow.")] = None,
    layout: Annotated[str, typer.Option(
        "--layout", help="kitti-raw | kitti2015 | sceneflow.")] = "kitti-raw",
    mode: Annotated[str | None, typer.Option(
        "--mode", help="driving | flying; default driving for KITTI layouts, flying for sceneflow.")] = None,
    clean: Annotated[bool, typer.Option(
        "--clean", help="Turn every camera imperfection off (noise, gain, blur, low texture, reflections).")] = False,
) -> None:
    """Render procedural stereo scenes with exact depth, disparity, occlusion and LiDAR."""
    from svs_model.synth.scene import SynthOptions
    from svs_model.synth.write import write_dataset

    size_wh = parse_size(size) if size is not None else None
    options = SynthOptions.exact() if clean else SynthOptions()
    lefts = write_dataset(out, num, seed, size_wh, layout=layout, mode=mode, options=options)
    typer.echo(f"wrote {len(lefts)} {layout} pair(s) to {out}")
