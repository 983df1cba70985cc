"""``Explorer``: a server-wide explorer over a fixed list of results, for scripts and
benchmarks (the commands build an ``ExplorerApp`` per page instead)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from svs_viz.explorer.app import ExplorerApp
from svs_viz.explorer.models import ModelChoice
from svs_viz.frames import FrameResult


def Explorer(server, get_result: Callable[[int], FrameResult], num_frames: int,  # noqa: N802
             names: list[str] | None = None, out_dir: Path = Path("svs_view_out"),
             depth_cap_m: float = 80.0, max_points: int | None = None, pipeline=None,
             camera_spec=None, model_name: str = "checkpoint"):
    """A server-wide session (every tab shares it) over ``get_result``'s frames; uploads
    when ``pipeline`` is given. Returns the ``Session``."""
    from svs_viz.explorer.cloud import MAX_POINTS

    seeds = {i: get_result(i) for i in range(num_frames)}
    models = ModelChoice(model_name, pipeline)
    app = ExplorerApp(server, lambda i: seeds[i].frame, list(names or [str(i) for i in range(num_frames)]),
                      models, out_dir=out_dir, depth_cap_m=depth_cap_m,
                      max_points=max_points or MAX_POINTS, seed_results=seeds,
                      camera_spec=camera_spec, examples=False, can_upload=pipeline is not None,
                      per_tab=False)
    return app.server_session()
