"""`svs log`, `svs view`, `svs export`, `svs demo`: the explorer commands (svs_viz).

Heavy libraries (torch, rerun, viser, open3d) load inside the commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.cli.common_options import (
    DEFAULT_BACKEND,
    DEFAULT_CHECKPOINT,
    DEFAULT_DEVICE,
    DEFAULT_PRECISION,
    SYNTH_CHECKPOINT,
    SYNTH_CHECKPOINT_HELP,
    BackendOpt,
    BaselineOpt,
    CalibOpt,
    CheckpointOpt,
    CxOpt,
    CyOpt,
    DeviceOpt,
    FxOpt,
    FyOpt,
    PrecisionOpt,
)
from svs_model.errors import SVSError

Inputs = Annotated[Path, typer.Argument(help="An image, a folder of images, or a KITTI raw drive folder.")]
Right = Annotated[Path | None, typer.Option(help="Real right view: an image, or a folder matched by file name.")]
Gt = Annotated[Path | None, typer.Option(help="Ground truth: KITTI 16-bit disparity PNG, PFM disparity, "
                                             ".npy depth in metres, or a KITTI Velodyne .bin (with --calib; a "
                                             "KITTI raw drive finds its own) (a folder for a folder input).")]
DepthCap = Annotated[float, typer.Option(help="Farthest depth (m) in the cloud and the depth colours.")]
Host = Annotated[str, typer.Option(help="Address to bind (127.0.0.1 = this machine only).")]


def _check_common(depth_cap: float, fx, fy, cx, cy, baseline, host: str | None = None,
                  ports: dict[str, int] | None = None, backend: str = DEFAULT_BACKEND,
                  precision: str = DEFAULT_PRECISION, device: str = DEFAULT_DEVICE,
                  calib: Path | None = None) -> None:
    """The options every explorer command shares, checked before any heavy import."""
    from svs_model.cli import options

    options.check_model_options(precision, device, backend)
    options.check_number(depth_cap, "--depth-cap")
    options.check_camera_options(fx, fy, cx, cy, baseline, calib)
    for option, port in (ports or {}).items():
        options.check_port(port, option)
    if ports and len(set(ports.values())) < len(ports):
        raise SVSError(f"{' and '.join(ports)} must differ (both are {next(iter(ports.values()))})")
    if host is not None:
        options.check_host(host)


def progress(line: str) -> None:
    """A start-up progress line on stderr (stdout keeps the results and the URL)."""
    import sys

    print(line, file=sys.stderr, flush=True)


def _serve_explorer(command: str, host: str, port: int, get_frame, names: list[str], models, **app_options) -> None:
    """Start the explorer (``svs_viz.explorer``, its public entry point) on host:port and
    serve until Ctrl+C; the server and the page's temp folder go on every way out."""
    import shutil

    from svs_viz import explorer

    progress(f"{command}: starting the viewer ...")
    server = explorer.start_server(host, port)
    app = None
    try:
        app = explorer.ExplorerApp(server, get_frame, names, models, **app_options)
        typer.echo(f"{command}: http://{host}:{port}  (Ctrl+C to stop)")
        explorer.serve_forever(server)
    finally:   # an error before serving: the server and the temp folder go too
        if app is not None:
            shutil.rmtree(app.temp_dir, ignore_errors=True)
        server.stop()


def _camera_spec(calib, fx, fy, cx, cy, baseline):
    from svs_viz.frames import CameraSpec

    return CameraSpec(calib, fx, fy, cx, cy, baseline)


def log(
    inputs: Inputs,
    right: Right = None,
    gt: Gt = None,
    checkpoint: CheckpointOpt = DEFAULT_CHECKPOINT,
    precision: PrecisionOpt = DEFAULT_PRECISION,
    device: DeviceOpt = DEFAULT_DEVICE,
    backend: BackendOpt = DEFAULT_BACKEND,
    rrd: Annotated[Path | None, typer.Option(help="Write the recording to this .rrd file.")] = None,
    spawn: Annotated[bool, typer.Option(help="Stream to a native rerun viewer.")] = False,
    serve: Annotated[bool, typer.Option(help="Serve rerun's web viewer on --host until Ctrl+C.")] = False,
    host: Host = "127.0.0.1",
    web_port: Annotated[int, typer.Option(help="--serve: HTTP port of the web viewer.")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="--serve: gRPC port the viewer reads from.")] = 9876,
    depth_cap: DepthCap = 80.0,
    calib: CalibOpt = None, fx: FxOpt = None, fy: FyOpt = None, cx: CxOpt = None, cy: CyOpt = None,
    baseline: BaselineOpt = None,
) -> None:
    """Log predictions to rerun: one frame per step of the 'frame' timeline."""
    if sum([rrd is not None, spawn, serve]) != 1 and not (rrd is not None and serve):
        raise SVSError("choose where to log: --rrd OUT.rrd, --spawn or --serve (--rrd with --serve keeps the file)")
    _check_common(depth_cap, fx, fy, cx, cy, baseline, host=host if serve else None,
                  ports={"--web-port": web_port, "--grpc-port": grpc_port} if serve else None,
                  backend=backend, precision=precision, device=device, calib=calib)
    if rrd is not None:
        from svs_model.cli import options

        if rrd.suffix != ".rrd":
            raise SVSError(f"{rrd}: --rrd output must end in .rrd")
        options.check_writable_file(rrd, "--rrd")
    import shutil

    from svs_viz.frames import FrameResults, discover_frames, open_pipeline
    from svs_viz.rerun_log import (
        LogSettings,
        check_ports_free,
        exit_on_signals,
        serve_rrd,
        spawn_viewer,
        temp_rrd_dir,
        write_rrd,
    )

    if serve:  # before minutes of model work, not after
        check_ports_free(host, web_port, grpc_port)
    sources = discover_frames(inputs, right, gt)
    results = FrameResults(sources, open_pipeline(checkpoint, backend, precision, device),
                           _camera_spec(calib, fx, fy, cx, cy, baseline), keep=1)
    settings = LogSettings(depth_cap_m=depth_cap)
    has_gt = any(s.gt for s in sources)
    has_right = any(s.right for s in sources)
    stream = results.iter_results(skip_bad=len(sources) > 1)
    if spawn:
        spawn_viewer(stream, settings, has_gt, has_right, len(sources) > 1)
        return
    tmp_dir = None
    # every way out (Ctrl+C, SIGTERM, SIGHUP, an error) stops the viewer and removes the temp .rrd
    with exit_on_signals():
        try:
            if rrd is None:
                tmp_dir = temp_rrd_dir()
            out = rrd if rrd is not None else tmp_dir / "svs.rrd"
            write_rrd(stream, out, settings, has_gt, has_right, len(sources) > 1)
            if rrd is not None:
                typer.echo(f"wrote {out} ({len(sources)} frame(s)); open with: rerun {out}")
            if serve:
                serve_rrd(out, host, web_port, grpc_port)
        finally:
            if tmp_dir is not None:
                shutil.rmtree(tmp_dir, ignore_errors=True)


def view(
    inputs: Inputs,
    right: Right = None,
    gt: Gt = None,
    checkpoint: CheckpointOpt = DEFAULT_CHECKPOINT,
    precision: PrecisionOpt = DEFAULT_PRECISION,
    device: DeviceOpt = DEFAULT_DEVICE,
    backend: BackendOpt = DEFAULT_BACKEND,
    host: Host = "127.0.0.1",
    port: Annotated[int, typer.Option(help="HTTP/websocket port of the viewer.")] = 8080,
    depth_cap: DepthCap = 80.0,
    out: Annotated[Path, typer.Option(help="Folder the export button writes clouds to.")] = Path("svs_view_out"),
    extra_checkpoint: Annotated[list[Path] | None, typer.Option(
        help="Another checkpoint folder the page offers beside the shipped ones (repeatable).")] = None,
    shared_uploads: Annotated[bool, typer.Option(
        help="Let each tab list the images other tabs uploaded (default: each tab sees only its own).")] = False,
    calib: CalibOpt = None, fx: FxOpt = None, fy: FyOpt = None, cx: CxOpt = None, cy: CyOpt = None,
    baseline: BaselineOpt = None,
) -> None:
    """Explore predictions in the browser (viser): 3D view, maps, P_d, scores, uploads."""
    _check_common(depth_cap, fx, fy, cx, cy, baseline, host=host, ports={"--port": port}, backend=backend,
                  precision=precision, device=device, calib=calib)
    from svs_model.cli import options
    from svs_viz.explorer.server import check_port_free

    options.check_writable_dir(out, "--out")
    check_port_free(host, port)   # the address and port before minutes of model work
    extra = list(extra_checkpoint or [])
    from svs_model.checkpoint import resolve_checkpoint

    for folder in extra:
        resolve_checkpoint(folder)
    from svs_viz.explorer.models import cli_model_choice
    from svs_viz.frames import FrameResults, discover_frames, open_pipeline

    sources = discover_frames(inputs, right, gt)
    progress(f"svs view: {len(sources)} frame(s); loading the model ...")
    pipeline = open_pipeline(checkpoint, backend, precision, device)
    spec = _camera_spec(calib, fx, fy, cx, cy, baseline)
    results = FrameResults(sources, pipeline, spec)
    progress(f"svs view: predicting {sources[0].name} (the others when you open them) ...")
    first = results(0)  # fail on a bad first frame before a server starts
    models = cli_model_choice(checkpoint, extra, pipeline, backend, precision, device)
    _serve_explorer("svs view", host, port, lambda i: results(i).frame, results.names, models, out_dir=out,
                    depth_cap_m=depth_cap, seed_results={0: first}, camera_spec=spec,
                    shared_uploads=shared_uploads)


def export(
    image: Annotated[Path, typer.Argument(help="The input image.")],
    out: Annotated[Path, typer.Option(help="Output: a cloud (.ply, .pcd; metres, OpenCV camera frame) "
                                           "or a mesh of the depth grid (.glb; glTF axes).")],
    checkpoint: CheckpointOpt = DEFAULT_CHECKPOINT,
    precision: PrecisionOpt = DEFAULT_PRECISION,
    device: DeviceOpt = DEFAULT_DEVICE,
    backend: BackendOpt = DEFAULT_BACKEND,
    depth_cap: DepthCap = 80.0,
    voxel: Annotated[float, typer.Option(help="Voxel size in metres for downsampling (0 = off; "
                                              "clouds only).")] = 0.05,
    colour: Annotated[str, typer.Option(help="Point colours: rgb | depth (clouds only).")] = "rgb",
    edge_threshold: Annotated[float, typer.Option(help="Flying-pixel filter: drop pixels whose disparity "
                                                       "changes by more than this many px per px "
                                                       "(0 = off; a mesh never bridges a depth step).")] = 1.0,
    calib: CalibOpt = None, fx: FxOpt = None, fy: FyOpt = None, cx: CxOpt = None, cy: CyOpt = None,
    baseline: BaselineOpt = None,
) -> None:
    """Write the predicted point cloud or a mesh of the depth grid through open3d."""
    from svs_model.cli import options
    from svs_viz.export import (
        COLOUR_MODES,
        MIN_VOXEL_M,
        depth_mesh,
        make_cloud,
        voxel_downsample,
        write_cloud,
        write_mesh,
    )
    from svs_viz.frames import SVS, FrameSource, compute_methods, load_frame, open_pipeline

    if out.suffix.lower() not in (".ply", ".pcd", ".glb"):
        raise SVSError(f"{out}: --out must end in .ply or .pcd (cloud) or .glb (mesh)")
    options.check_number(edge_threshold, "--edge-threshold", allow_equal=True)
    options.check_number(voxel, "--voxel", allow_equal=True)
    if 0 < voxel < MIN_VOXEL_M:
        raise SVSError(f"--voxel: {voxel:g} m is too small (at least {MIN_VOXEL_M:g} m, or 0 to keep "
                       "every point)")
    options.check_choice(colour, COLOUR_MODES, "--colour")
    _check_common(depth_cap, fx, fy, cx, cy, baseline, backend=backend, precision=precision, device=device,
                  calib=calib)
    options.check_writable_file(out, "--out")
    from svs_model.camera import intrinsics_path, write_intrinsics_json

    options.check_writable_file(intrinsics_path(out), "--out")
    # refuses a checkpoint without svs parts first
    pipeline = open_pipeline(checkpoint, backend, precision, device)
    frame = load_frame(FrameSource(image), _camera_spec(calib, fx, fy, cx, cy, baseline))
    result = compute_methods(pipeline, frame, with_stereo=False)
    camera_line = f"; {frame.camera_resolution.summary()}; intrinsics in {intrinsics_path(out)}"
    keep = result.keep(SVS, edge_threshold)   # finite depth (never +inf / the sky), no flying pixels
    if out.suffix.lower() == ".glb":
        mesh = depth_mesh(result.depth_m(SVS), frame.camera, frame.image, result.disparities[SVS],
                          keep, depth_cap, edge_threshold, result.native_width(SVS))
        write_mesh(out, mesh)
        write_intrinsics_json(intrinsics_path(out), frame.camera_resolution)
        typer.echo(f"wrote {out}: {len(mesh.vertices)} vertices, {len(mesh)} triangles (metres, "
                   f"glTF axes: x right, y up, camera looking down -z; cap {depth_cap:g} m){camera_line}")
        return
    cloud = make_cloud(result.depth_m(SVS), frame.camera, frame.image, depth_cap, colour, keep=keep)
    cloud = voxel_downsample(cloud, voxel)
    write_cloud(out, cloud)
    write_intrinsics_json(intrinsics_path(out), frame.camera_resolution)
    typer.echo(f"wrote {out}: {len(cloud)} points (metres, OpenCV camera frame, cap {depth_cap:g} m)"
               f"{camera_line}")


def demo(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("svs_demo_out"),
    no_serve: Annotated[bool, typer.Option("--no-serve", help="Write the outputs, do not serve the viewer.")] = False,
    checkpoint: Annotated[str, typer.Option(help=f"{SYNTH_CHECKPOINT_HELP} The demo's scenes are SVS-Synth "
                                                 "renders, so it runs the synth-trained checkpoint.")] = SYNTH_CHECKPOINT,
    precision: PrecisionOpt = DEFAULT_PRECISION,
    device: DeviceOpt = DEFAULT_DEVICE,
    backend: BackendOpt = DEFAULT_BACKEND,
    host: Host = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port of the viser viewer.")] = 8080,
    depth_cap: DepthCap = 80.0,
    calib: CalibOpt = None, fx: FxOpt = None, fy: FyOpt = None, cx: CxOpt = None, cy: CyOpt = None,
    baseline: BaselineOpt = None,
) -> None:
    """The shipped model on bundled SVS-Synth scenes: .rrd, .ply, panel PNGs, then the viewer.

    The camera options set the camera of images uploaded to the viewer (the scenes keep their
    own rendered camera)."""
    _check_common(depth_cap, fx, fy, cx, cy, baseline, host=None if no_serve else host,
                  ports=None if no_serve else {"--port": port}, backend=backend, precision=precision,
                  device=device, calib=calib)
    if no_serve and any(v is not None for v in (calib, fx, fy, cx, cy, baseline)):
        raise SVSError("--calib / --fx / --fy / --cx / --cy / --baseline set the camera of images "
                       "uploaded to the viewer; --no-serve starts none")
    if calib is not None and not calib.exists():  # an upload would find out only in the page
        raise SVSError(f"{calib}: --calib not found")
    from svs_viz.demo import print_outputs, run_demo
    from svs_viz.explorer.models import cli_model_choice
    from svs_viz.explorer.server import check_port_free

    if not no_serve:
        check_port_free(host, port)
    spec = _camera_spec(calib, fx, fy, cx, cy, baseline)
    outputs = run_demo(out, checkpoint, depth_cap, backend=backend, precision=precision, device=device)
    print_outputs(outputs)
    if no_serve:
        return
    res = outputs.results
    models = cli_model_choice(checkpoint, [], outputs.pipeline, backend, precision, device)
    _serve_explorer("svs demo", host, port, lambda i: res[i].frame, [r.frame.name for r in res], models,
                    out_dir=out, depth_cap_m=depth_cap, seed_results=dict(enumerate(res)), camera_spec=spec,
                    examples=False)
