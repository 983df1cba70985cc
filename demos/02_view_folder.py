"""Explore a folder of images (or a KITTI drive) in the browser with viser: each tab gets
its own explorer (frames computed when first shown, the checkpoint chosen in the page).

Usage: python demos/02_view_folder.py FOLDER [--right RIGHT_FOLDER] [--port 8080]
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_viz.explorer import ExplorerApp, serve_forever, start_server
from svs_viz.explorer.models import cli_model_choice
from svs_viz.frames import CameraSpec, FrameResults, discover_frames, open_pipeline


def main(folder: Path, right: Annotated[Path | None, typer.Option()] = None,
         port: Annotated[int, typer.Option()] = 8080,
         checkpoint: Annotated[str | None, typer.Option()] = None) -> None:
    pipeline = open_pipeline(checkpoint)
    results = FrameResults(discover_frames(folder, right), pipeline, CameraSpec())
    server = start_server("127.0.0.1", port)
    app = ExplorerApp(server, lambda i: results(i).frame, results.names,
                      cli_model_choice(checkpoint, [], pipeline, "torch", "fp32", "cpu"))
    print(f"open http://127.0.0.1:{port}")
    serve_forever(server, (app.temp_dir,))


if __name__ == "__main__":
    typer.run(main)
