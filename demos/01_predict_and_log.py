"""Predict one image and log every layer to a rerun recording.

Usage: python demos/01_predict_and_log.py IMAGE [--out svs.rrd] [--checkpoint NAME]
Then: rerun svs.rrd
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_viz.frames import CameraSpec, FrameResults, discover_frames, open_pipeline
from svs_viz.rerun_log import LogSettings, write_rrd


def main(image: Path, out: Annotated[Path, typer.Option()] = Path("svs.rrd"),
         checkpoint: Annotated[str | None, typer.Option()] = None,
         depth_cap: Annotated[float, typer.Option()] = 80.0) -> None:
    results = FrameResults(discover_frames(image), open_pipeline(checkpoint), CameraSpec())
    write_rrd(results.iter_results(), out, LogSettings(depth_cap_m=depth_cap), has_gt=False)
    print(f"wrote {out}; open it with: rerun {out}")


if __name__ == "__main__":
    typer.run(main)
