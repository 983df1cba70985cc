"""`svs log / view / export / demo` on good and bad input (a fake pipeline stands in for the
networks where the command needs one; subprocess where the exit code matters)."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner
from viz_fakes import FakePipeline, textured_image

from svs_model.cli.main import app
from svs_model.errors import SVSError
from svs_model.io_utils import write_image_rgb, write_kitti_disparity
from svs_viz.export import read_cloud

SVS_BIN = str(Path(sys.executable).with_name("svs"))
runner = CliRunner()


@pytest.fixture
def fake_pipeline(monkeypatch):
    pipe = FakePipeline((160, 48), 17)
    monkeypatch.setattr("svs_viz.frames.open_pipeline", lambda checkpoint, *args, **kwargs: pipe)
    return pipe


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "frames"
    for i in range(2):
        write_image_rgb(d / f"{i:06d}.png", textured_image(96, 320, i))
    (d / "notes.txt").write_text("not an image")
    return d


def test_log_folder_skips_non_images_and_writes_rrd(tmp_path, folder, fake_pipeline, capsys):
    gt_dir = tmp_path / "gt"
    for i in range(2):
        write_kitti_disparity(gt_dir / f"{i:06d}.png", np.full((96, 320), 20.0, np.float32))
    out = tmp_path / "out.rrd"
    with pytest.warns(UserWarning, match="non-image"):
        result = runner.invoke(app, ["log", str(folder), "--gt", str(gt_dir), "--rrd", str(out),
                                     "--fx", "300", "--baseline", "0.5"])
    assert result.exit_code == 0, result.output
    assert out.is_file() and "2 frame(s)" in result.output
    assert fake_pipeline.calls["svs"] == 2
    from rerun import chunk

    ents = {c.entity_path for c in chunk.RrdReader(out).stream().to_chunks()}
    assert {"/error", "/metrics/d1_all/svs", "/prob_volume"} <= ents


def test_log_needs_one_sink(folder, fake_pipeline):
    result = runner.invoke(app, ["log", str(folder)])
    assert isinstance(result.exception, SVSError) and "--rrd" in str(result.exception)


def test_undecodable_image_is_one_line_error(tmp_path, fake_pipeline):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really")
    result = runner.invoke(app, ["export", str(bad), "--out", str(tmp_path / "c.ply")])
    assert isinstance(result.exception, SVSError)
    assert "broken.png" in str(result.exception) and "decode" in str(result.exception)


def test_undecodable_frame_in_folder_is_skipped(tmp_path, folder, fake_pipeline):
    (folder / "000002.png").write_bytes(b"garbage")
    out = tmp_path / "o.rrd"
    with pytest.warns(UserWarning):
        result = runner.invoke(app, ["log", str(folder), "--rrd", str(out)])
    assert result.exit_code == 0 and out.is_file()
    assert "000002.png" in result.output and "skipped" in result.output


def test_export_writes_cloud_with_voxels(tmp_path, folder, fake_pipeline):
    out = tmp_path / "c.ply"
    result = runner.invoke(app, ["export", str(folder / "000000.png"), "--out", str(out),
                                 "--voxel", "0.2", "--colour", "depth"])
    assert result.exit_code == 0, result.output
    n = int(result.output.split(": ")[1].split(" points")[0])
    pts, _ = read_cloud(out)
    assert len(pts) == n > 0
    assert pts[:, 2].max() <= 80.0 + 0.2


def test_camera_options_conflict(tmp_path, folder, fake_pipeline):
    result = runner.invoke(app, ["export", str(folder / "000000.png"), "--out", str(tmp_path / "c.ply"),
                                 "--fx", "500"])
    assert isinstance(result.exception, SVSError) and "--baseline" in str(result.exception)


def test_default_camera_notice_is_one_line(tmp_path, folder, fake_pipeline):
    result = runner.invoke(app, ["export", str(folder / "000000.png"), "--out", str(tmp_path / "c.ply")])
    assert result.exit_code == 0
    notes = [line for line in result.output.splitlines() if line.startswith("note:")]
    assert len(notes) <= 1   # printed once per image size per process


def test_view_port_in_use_exits_2(folder):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        proc = subprocess.run([SVS_BIN, "view", str(folder), "--port", str(port)],
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and f"--port {port + 1}" in lines[-1]
    assert "Traceback" not in proc.stderr


def test_missing_checkpoint_says_how_to_get_one(tmp_path, folder):
    proc = subprocess.run([SVS_BIN, "export", str(folder / "000000.png"), "--out", str(tmp_path / "c.ply"),
                           "--checkpoint", str(tmp_path / "nope")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "shipped" in last and "Traceback" not in proc.stderr


def test_missing_input(tmp_path):
    proc = subprocess.run([SVS_BIN, "log", str(tmp_path / "nothing"), "--rrd", str(tmp_path / "x.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "input not found" in proc.stderr


def test_run_demo_writes_everything(tmp_path):
    from svs_viz.demo import run_demo

    out = run_demo(tmp_path / "demo", pipeline=FakePipeline((160, 48), 17), scenes=((0, "driving"),),
                   size_wh=(320, 96))
    assert out.rrd.is_file() and out.ply is not None and out.ply.is_file()
    names = {p.name for p in out.panels}
    for panel in ("input", "right_synthetic", "right_real", "disparity_final", "depth", "entropy",
                  "prob_slice", "error"):
        assert f"synth_driving_000_{panel}.png" in names
    pts, _ = read_cloud(out.ply)
    assert len(pts) > 0 and pts[:, 2].max() <= 80.0


def test_export_writes_a_glb_mesh(tmp_path, folder, fake_pipeline):
    trimesh = pytest.importorskip("trimesh")
    out = tmp_path / "m.glb"
    result = runner.invoke(app, ["export", str(folder / "000000.png"), "--out", str(out),
                                 "--edge-threshold", "1.0"])
    assert result.exit_code == 0, result.output
    nv = int(result.output.split(": ")[1].split(" vertices")[0])
    nt = int(result.output.split("vertices, ")[1].split(" triangles")[0])
    g = next(iter(trimesh.load(out).geometry.values()))
    assert g.vertices.shape == (nv, 3) and g.faces.shape == (nt, 3) and nt > 0
    assert (g.vertices[:, 2] < 0).all()    # glTF axes: the camera looks down -z
    bad = runner.invoke(app, ["export", str(folder / "000000.png"), "--out", str(tmp_path / "m.obj")])
    assert isinstance(bad.exception, SVSError) and ".glb" in str(bad.exception)


@pytest.mark.parametrize("host, says", [("999.1.1.1", "not a valid address"),
                                        ("8.8.8.8", "this machine has no such address")])
def test_view_bad_host_names_the_address(folder, host, says):
    proc = subprocess.run([SVS_BIN, "view", str(folder), "--host", host, "--port", str(_free_port())],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and says in last and "in use" not in proc.stderr
    assert "Traceback" not in proc.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("signum", ["SIGTERM", "SIGINT"])
def test_view_stops_on_signals_and_removes_its_temp_folder(tmp_path, folder, fake_pipeline,
                                                            monkeypatch, signum):
    import os
    import signal
    import tempfile
    import threading

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    done = threading.Event()
    before = signal.getsignal(signal.SIGTERM)  # whatever an earlier test or library left
    sigint = signal.getsignal(signal.SIGINT)
    if sigint is signal.SIG_IGN:  # a shell's background job starts with SIGINT ignored, a terminal's not
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def send_when_serving():   # once serve_forever has its handlers, never before
        while not done.wait(0.1):
            if signal.getsignal(signal.SIGTERM) not in (before, None):
                os.kill(os.getpid(), getattr(signal, signum))
                return

    sender = threading.Thread(target=send_when_serving, daemon=True)
    sender.start()
    try:
        result = runner.invoke(app, ["view", str(folder), "--port", str(_free_port()),
                                     "--out", str(tmp_path / "out")])
    finally:
        done.set()
        signal.signal(signal.SIGINT, sigint)
    assert result.exit_code == 0, (result.output, result.exception)
    assert "http://127.0.0.1" in result.output
    assert not list(scratch.glob("svs-view-*"))   # nothing left behind
