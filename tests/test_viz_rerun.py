"""Headless .rrd generation: log frames, read the recording back with rerun's chunk reader,
check entities, shapes, the time axis and the metrics; `rerun rrd verify` passes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from viz_fakes import FakePipeline, textured_image

from svs_model.camera import kitti_default_camera
from svs_model.errors import SVSError
from svs_model.geometry import point_cloud
from svs_viz.frames import GROUND_TRUTH, SVS, Frame, compute_methods
from svs_viz.rerun_log import LogSettings, blueprint, frame_metrics, write_rrd

H, W = 96, 320


def make_result(seed: int = 0, with_gt: bool = True, scale_gt: float = 1.0):
    pipe = FakePipeline(net_wh=(160, 48), num_disparities=17)
    img = textured_image(H, W, seed)
    cam = kitti_default_camera(W, H)
    frame = Frame(f"f{seed}", img, cam, right=np.roll(img, -2, axis=1))
    res = compute_methods(pipe, frame)
    if with_gt:
        gt = res.disparities[SVS] * scale_gt
        frame.gt_disparity_px, frame.gt_valid = gt, gt > 0
        res.disparities[GROUND_TRUTH], res.valid[GROUND_TRUTH] = gt, gt > 0
    return res


def read_rrd(path: Path) -> dict[str, list[dict]]:
    """entity path -> rows (dicts of column -> python value), static rows included."""
    from rerun import chunk

    out: dict[str, list[dict]] = {}
    for c in chunk.RrdReader(path).stream().to_chunks():
        rb = c.to_record_batch()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names if n not in ("rerun.controls.RowId", "log_time")}
        for i in range(rb.num_rows):
            out.setdefault(c.entity_path, []).append({n: v[i] for n, v in cols.items()})
    return out


def _tensor_buffer_kind(path: Path) -> str:
    """Name of the union variant holding the logged tensor's buffer (F16, F32, U8, ...)."""
    from rerun import chunk

    for c in chunk.RrdReader(path).stream().to_chunks():
        if c.entity_path == "/prob_volume":
            col = c.to_record_batch().column("Tensor:data")
            buf = col.flatten().field("buffer")
            return buf.type.field(int(buf.type_codes[0].as_py())).name
    raise AssertionError("no /prob_volume")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    results = [make_result(0), make_result(1)]
    path = write_rrd(results, tmp_path_factory.mktemp("rrd") / "rec.rrd", LogSettings(depth_cap_m=60.0))
    return path, results, read_rrd(path)


def test_entities_and_time_axis(recording):
    _, _, ents = recording
    for e in ("/input", "/right/synthetic", "/right/real", "/prob_volume", "/disparity/primitive",
              "/disparity/final", "/depth", "/entropy", "/error", "/world/camera/image",
              "/world/points", "/metrics/d1_all/svs", "/metrics/abs_rel/svs"):
        assert e in ents, e
        assert sorted(r["frame"] for r in ents[e]) == [0, 1], e
    assert "/world" in ents and ents["/world"][0].get("frame") is None  # static view coordinates


def test_prob_volume_is_named_float16_tensor(recording):
    _, results, ents = recording
    data = ents["/prob_volume"][0]["Tensor:data"][0]
    d, h, w = results[0].prediction.prob_volume.shape
    assert data["names"] == ["disparity", "height", "width"]
    assert data["shape"] == [d, (h + 1) // 2, (w + 1) // 2]   # volume_stride 2
    logged = np.asarray(data["buffer"], np.float32).reshape(data["shape"])
    assert _tensor_buffer_kind(recording[0]) == "F16"
    expect = results[0].prediction.prob_volume[:, ::2, ::2]
    np.testing.assert_allclose(logged, expect, atol=1e-3)


def test_depth_image_metres_and_fixed_range(recording):
    _, _, ents = recording
    rows = ents["/depth"]
    for r in rows:
        assert r["DepthImage:meter"] == [1.0]
        assert r["DepthImage:depth_range"] == [[0.0, 60.0]]
        fmt = r["DepthImage:format"][0]
        assert (fmt["width"], fmt["height"]) == (W, H)


def test_pinhole_and_point_cloud(recording):
    _, results, ents = recording
    cam = results[0].frame.camera
    pin = [r for r in ents["/world/camera/image"] if r.get("Pinhole:image_from_camera")][0]
    k = np.asarray(pin["Pinhole:image_from_camera"][0]).reshape(3, 3).T   # column-major
    np.testing.assert_allclose(k, [[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], rtol=1e-6)
    assert pin["Pinhole:resolution"][0] == [W, H]
    rows = sorted(ents["/world/points"], key=lambda r: r["frame"])
    pts, _, _ = point_cloud(results[0].depth_m(SVS), cam, results[0].frame.image, depth_cap_m=60.0, stride=2)
    logged = np.asarray(rows[0]["Points3D:positions"], np.float32)
    assert logged.shape == pts.shape and len(pts) > 0
    np.testing.assert_allclose(logged, pts, rtol=1e-6)
    assert logged[:, 2].max() <= 60.0


def test_metrics_match_independent_computation():
    exact = frame_metrics(make_result(0, scale_gt=1.0), 80.0)
    assert exact["d1_all"]["svs"] == pytest.approx(0.0)
    assert exact["abs_rel"]["svs"] == pytest.approx(0.0, abs=1e-6)
    # GT 1.5x the prediction: |d - d*| = d*/3 > 5 %, and > 3 px wherever d* > 9 px
    res = make_result(0, scale_gt=1.5)
    gt = res.disparities[GROUND_TRUTH]
    m = frame_metrics(res, 80.0)
    assert m["d1_all"]["svs"] == pytest.approx(100.0 * np.mean(gt[gt > 0] / 3 > 3.0), abs=1e-6)
    # depth_pred = 1.5 depth_gt -> AbsRel = 0.5 (within the cap)
    assert m["abs_rel"]["svs"] == pytest.approx(0.5, abs=0.02)


def test_rrd_verify_passes(recording):
    path, _, _ = recording
    rerun_cli = Path(sys.executable).with_name("rerun")
    proc = subprocess.run([str(rerun_cli), "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=120, env={"RERUN_ANALYTICS": "false", "PATH": str(rerun_cli.parent)})
    assert proc.returncode == 0, proc.stderr


def test_write_is_atomic(tmp_path):
    def frames():
        yield make_result(0)
        raise SVSError("frame 1: broken")

    out = tmp_path / "x.rrd"
    with pytest.raises(SVSError):
        write_rrd(frames(), out)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(SVSError, match="no frames"):
        write_rrd([], out)
    with pytest.raises(SVSError, match=r"\.rrd"):
        write_rrd([make_result(0)], tmp_path / "x.txt")


def test_blueprint_builds():
    import rerun.blueprint as rrb

    assert isinstance(blueprint(True, True), rrb.Blueprint)
    assert isinstance(blueprint(False, False), rrb.Blueprint)


def test_serve_rrd_stop_leaves_no_viewer_running(tmp_path):
    """`python -m rerun` runs the viewer binary as a child: stopping must end both."""
    import time

    from svs_viz.rerun_log import port_is_free, serve_rrd, stop_server

    rrd = tmp_path / "one.rrd"
    write_rrd([make_result(0)], rrd, LogSettings())
    web_port, grpc_port = 19000 + os.getpid() % 500, 19600 + os.getpid() % 300
    proc = serve_rrd(rrd, "127.0.0.1", web_port, grpc_port, wait=False)
    try:
        deadline = time.time() + 30
        while port_is_free("127.0.0.1", grpc_port) and time.time() < deadline:
            time.sleep(0.2)
        assert not port_is_free("127.0.0.1", grpc_port), "the viewer never bound its port"
    finally:
        stop_server(proc)
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-f", f"--web-viewer-port {web_port}"], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"viewer processes left running: {left.stdout}"
    assert port_is_free("127.0.0.1", grpc_port)


@pytest.mark.parametrize("signame, code", [
    ("SIGINT", 130), ("SIGTERM", 143), pytest.param("SIGHUP", 129, marks=pytest.mark.slow)])
def test_svs_log_serve_cli_serves_the_web_viewer_and_stops_on_signals(tmp_path, signame, code):
    """The whole `svs log --serve` path: model, recording, server; Ctrl+C (SIGINT), SIGTERM
    and SIGHUP stop the server and its viewer binary, remove the temp .rrd folder, and the
    command exits 128 + signal (issue 12: SIGTERM used to leave both behind)."""
    import signal
    import time
    import urllib.request

    from svs_model.io_utils import write_image_rgb
    from svs_viz.rerun_log import port_is_free

    image = tmp_path / "frame.png"
    write_image_rgb(image, textured_image(H, W, 3))
    offset = {"SIGINT": 0, "SIGTERM": 100, "SIGHUP": 200}[signame]
    web_port, grpc_port = 20000 + offset + os.getpid() % 100, 20600 + offset + os.getpid() % 100
    svs = Path(sys.executable).with_name("svs")
    tmp = tmp_path / "tmp"  # the temp .rrd folder goes here, and must be gone after
    tmp.mkdir()
    proc = subprocess.Popen([str(svs), "log", str(image), "--serve", "--web-port", str(web_port),
                             "--grpc-port", str(grpc_port)], env={**os.environ, "TMPDIR": str(tmp)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # as from a terminal: a shell's background job would pass SIGINT ignored
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        page, deadline = None, time.time() + 90
        while page is None and time.time() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2) as r:
                    page = r.read().decode(errors="replace")
            except OSError:
                time.sleep(0.5)
        assert page is not None, f"no web viewer on port {web_port}: {proc.poll()} {proc.stderr.read() if proc.poll() is not None else ''}"
        assert "<html" in page.lower()
        assert not port_is_free("127.0.0.1", grpc_port)
        assert [p.name[:8] for p in tmp.iterdir()] == ["svs-rrd-"]
    finally:
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=90)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert f"127.0.0.1:{web_port}" in err  # the URL it printed
    assert list(tmp.iterdir()) == [], "the temp .rrd folder was left behind"
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-f", f"--web-viewer-port {web_port}"], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"viewer processes left running: {left.stdout}"
    assert port_is_free("127.0.0.1", web_port) and port_is_free("127.0.0.1", grpc_port)


def test_serve_rrd_refuses_a_port_another_server_listens_on(tmp_path):
    import socket

    from svs_viz.rerun_log import port_is_free, serve_rrd

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert not port_is_free("127.0.0.1", port)
        with pytest.raises(SVSError, match=rf"port {port} \(gRPC\) on 127.0.0.1 is in use"):
            serve_rrd(tmp_path / "x.rrd", "127.0.0.1", web_port=port + 1 if port < 65535 else port - 1,
                      grpc_port=port, wait=False)
    assert port_is_free("127.0.0.1", port)


def test_metrics_table_and_single_frame_layout(tmp_path):
    """One frame: the metrics are a markdown table, no near-empty time-series plots."""
    from rerun import chunk

    from svs_viz.rerun_log import metrics_markdown

    res = make_result(0)
    table = metrics_markdown(frame_metrics(res, 80.0))
    assert table.splitlines()[0] == "| method | D1-all % | AbsRel |" and "| svs |" in table
    out = write_rrd([res], tmp_path / "one.rrd", several_frames=False)
    ents = {c.entity_path for c in chunk.RrdReader(out).stream().to_chunks()}
    assert "/metrics/table" in ents

    def views(node) -> list[str]:
        kids = getattr(node, "contents", None)
        if kids is not None and not isinstance(kids, str):
            return [v for k in kids for v in views(k)]
        return [type(node).__name__]

    single = views(blueprint(True, True, several_frames=False).root_container)
    several = views(blueprint(True, True, several_frames=True).root_container)
    assert "TextDocumentView" in single and "TimeSeriesView" not in single
    assert "TextDocumentView" in several and "TimeSeriesView" in several
