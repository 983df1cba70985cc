"""`svs demo`: the shipped checkpoint on a few SVS-Synth scenes rendered on the fly, written
out as an .rrd, a .ply and panel PNGs, then explored in viser.

The scenes come with their true right views and GT, so every method (SVS, primitive
disparity, stereo on the real right view, SGBM, ground truth) is available."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from svs_model.camera import KITTI_SIZE_WH
from svs_model.io_utils import write_image_rgb
from svs_viz.clean import DEFAULT_EDGE_PX_PER_PX
from svs_viz.frames import SVS, Frame, FrameResult, compute_methods
from svs_viz.panels import frame_panels

# (seed, mode): the first driving scene is the "real-looking default" shown first.
DEMO_SCENES = ((0, "driving"), (1, "driving"), (2, "flying"))
DEMO_SIZE_WH = KITTI_SIZE_WH


@dataclass
class DemoOutputs:
    out_dir: Path
    rrd: Path
    ply: Path | None
    panels: list[Path] = field(default_factory=list)
    results: list[FrameResult] = field(default_factory=list)
    seconds: float = 0.0
    pipeline: object | None = None   # kept so the viewer can take uploads


def progress(line: str) -> None:
    """A start-up progress line on stderr (stdout keeps the results)."""
    print(line, file=sys.stderr, flush=True)


def demo_frames(scenes=DEMO_SCENES, size_wh: tuple[int, int] = DEMO_SIZE_WH) -> list[Frame]:
    """Render the demo scenes (left, true right, GT disparity, camera)."""
    from svs_model.synth.scene import render_scene

    frames = []
    for seed, mode in scenes:
        s = render_scene(seed, width=size_wh[0], height=size_wh[1], mode=mode)
        valid = s.disparity_left > 0
        frames.append(Frame(f"synth_{mode}_{seed:03d}", s.left, s.camera, s.right,
                            s.disparity_left.astype("float32"), valid))
    return frames


def run_demo(out_dir: Path, checkpoint: str | None = None, depth_cap_m: float = 80.0,
             scenes=DEMO_SCENES, size_wh: tuple[int, int] = DEMO_SIZE_WH, pipeline=None,
             backend: str = "torch", precision: str = "fp32", device: str = "cpu") -> DemoOutputs:
    """Predict every demo scene and write ``out_dir``/{svs_demo.rrd, <scene>.ply, panels/*.png}.

    Without ``pipeline``, ``checkpoint`` / ``backend`` / ``precision`` / ``device`` open one
    (``open_pipeline``)."""
    from tqdm import tqdm

    from svs_viz.export import make_cloud, voxel_downsample, write_cloud
    from svs_viz.frames import open_pipeline
    from svs_viz.rerun_log import LogSettings, write_rrd

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    if pipeline is None:
        progress("svs demo: loading the model ...")
        pipeline = open_pipeline(checkpoint, backend, precision, device)
    progress(f"svs demo: rendering {len(scenes)} SVS-Synth scenes ...")
    frames = demo_frames(scenes, size_wh)
    results = [compute_methods(pipeline, f)
               for f in tqdm(frames, desc="svs demo: predicting", unit="frame", file=sys.stderr)]
    outputs = DemoOutputs(out_dir, out_dir / "svs_demo.rrd", out_dir / f"{results[0].frame.name}.ply",
                          results=results, pipeline=pipeline)
    progress(f"svs demo: writing {outputs.rrd.name}, the cloud and the panel PNGs ...")
    write_rrd(results, outputs.rrd, LogSettings(depth_cap_m=depth_cap_m))
    first = results[0]
    cloud = make_cloud(first.depth_m(SVS), first.frame.camera, first.frame.image, depth_cap_m=depth_cap_m,
                       keep=first.keep(SVS, DEFAULT_EDGE_PX_PER_PX))
    if len(cloud):
        write_cloud(outputs.ply, voxel_downsample(cloud, 0.05))
    else:  # e.g. untrained weights predicting no disparity: the rest is still worth writing
        print(f"warning: {outputs.ply.name}: no pixel within the depth cap; no .ply written",
              file=sys.stderr)
        outputs.ply = None
    for res in results:
        channel = res.prediction.num_disparities // 2
        for name, img in frame_panels(res, res.max_disparity_px, depth_cap_m, channel).items():
            path = out_dir / "panels" / f"{res.frame.name}_{name}.png"
            write_image_rgb(path, img)
            outputs.panels.append(path)
    outputs.seconds = time.perf_counter() - t0
    return outputs


def print_outputs(outputs: DemoOutputs) -> None:
    print(f"wrote {outputs.rrd}  (open with: rerun {outputs.rrd})")
    if outputs.ply is not None:
        print(f"wrote {outputs.ply}  (metres, OpenCV camera frame)")
    print(f"wrote {len(outputs.panels)} panel PNGs to {outputs.out_dir / 'panels'}")
    print(f"demo took {outputs.seconds:.1f} s", file=sys.stderr)
