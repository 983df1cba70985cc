"""Explore a folder of images (or a KITTI drive) in the browser with viser.

Usage: python demos/02_view_folder.py FOLDER [--right RIGHT_FOLDER] [--port 8080]
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_viz.frames import CameraSpec, FrameResults, discover_frames, open_pipeline
from svs_viz.viser_app import Explorer, serve_forever, start_server


def main(folder: Path, right: Annotated[Path | None, typer.Option()] = None,
         port: Annotated[int, typer.Option()] = 8080,
         checkpoint: Annotated[str | None, typer.Option()] = None) -> None:
    results = FrameResults(discover_frames(folder, right), open_pipeline(checkpoint), CameraSpec())
    server = start_server("127.0.0.1", port)
    Explorer(server, results, len(results), results.names)
    print(f"open http://127.0.0.1:{port}")
    serve_forever(server)


if __name__ == "__main__":
    typer.run(main)
