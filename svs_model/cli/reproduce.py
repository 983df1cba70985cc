"""``svs reproduce``: the paper's tables in miniature on fresh SVS-Synth test scenes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.cli.common_options import KITTI_SIZE_TEXT


def reproduce(
    out: Annotated[Path, typer.Option(help="Output folder: reproduce.md, reproduce.json, figures/*.png.")],
    seed: Annotated[int, typer.Option(help="First test-scene seed (>= 10000000).")] = 10_000_000,
    num: Annotated[int, typer.Option(help="Number of fresh test scenes.")] = 40,
    checkpoints: Annotated[Path | None, typer.Option(help="Folder holding tiny-vsn/, tiny-smn/, tiny-e2e/ "
                                                          "(default: the shipped checkpoints).")] = None,
    size: Annotated[str, typer.Option(help="Scene size WxH.")] = KITTI_SIZE_TEXT,
    real_data: Annotated[Path | None, typer.Option(help="Real frames with ground truth, laid out as in "
                                                        "docs/data.md (default: a shared/data/real folder next "
                                                        "to the working or repository folder, when present).")] = None,
    no_real: Annotated[bool, typer.Option("--no-real", help="Skip the real frames.")] = False,
    preset: Annotated[str, typer.Option(help="Preset of the checkpoints.")] = "tiny",
    crop: Annotated[str, typer.Option(help="Depth crop: garg | eigen | none.")] = "garg",
    figures: Annotated[int, typer.Option(help="Scenes to draw figure panels for.")] = 2,
    batch_size: Annotated[int, typer.Option(help="Frames per network forward.")] = 4,
    device: Annotated[str, typer.Option(help="torch device.")] = "cpu",
) -> None:
    """Render N test scenes and print the analogues of the paper's Tables 1-4."""
    from svs_model.cli import options
    from svs_model.eval.reproduce import reproduce as run_reproduce
    from svs_model.eval.runner import CROPS

    options.check_test_seed(seed)
    options.check_choice(crop, CROPS, "--crop")
    options.check_writable_dir(Path(out), "--out")
    _, markdown = run_reproduce(Path(out), num=num, seed=seed, size_wh=options.parse_size(size),
                                checkpoints=checkpoints, real_data=real_data, use_real=not no_real,
                                preset=preset, crop=crop, batch_size=batch_size,
                                figure_scenes=max(0, figures), device=device)
    typer.echo(markdown, nl=False)
    typer.echo(f"wrote {Path(out) / 'reproduce.md'}, {Path(out) / 'reproduce.json'}, {Path(out) / 'figures'}/",
               err=True)
