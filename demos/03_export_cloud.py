"""Predict one image and write its point cloud (metres, OpenCV camera frame) as PLY.

Usage: python demos/03_export_cloud.py IMAGE [--out cloud.ply] [--voxel 0.05]
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_viz.export import make_cloud, read_cloud, voxel_downsample, write_cloud
from svs_viz.frames import SVS, CameraSpec, FrameSource, compute_methods, load_frame, open_pipeline


def main(image: Path, out: Annotated[Path, typer.Option()] = Path("cloud.ply"),
         voxel: Annotated[float, typer.Option()] = 0.05,
         checkpoint: Annotated[str | None, typer.Option()] = None) -> None:
    frame = load_frame(FrameSource(image), CameraSpec())
    result = compute_methods(open_pipeline(checkpoint), frame, with_stereo=False)
    cloud = voxel_downsample(make_cloud(result.depth_m(SVS), frame.camera, frame.image), voxel)
    write_cloud(out, cloud)
    points, _ = read_cloud(out)
    print(f"wrote {out}: {len(points)} points, z from {points[:, 2].min():.1f} to {points[:, 2].max():.1f} m")


if __name__ == "__main__":
    typer.run(main)
