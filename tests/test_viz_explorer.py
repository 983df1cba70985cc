"""The explorer's per-visitor state, upload queue and upload checks, without a browser:
two sessions on one app (each on its own widgets) must not see each other's uploads,
pending right view or camera; the queue runs jobs one at a time in order; uploads are
refused from their header; the page's scores are `svs eval`'s."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from viz_fakes import FakePipeline, png_bomb, textured_image

from svs_model.camera import kitti_default_camera
from svs_model.errors import SVSError
from svs_viz.explorer import ExplorerApp, ModelChoice, check_port_free, start_server
from svs_viz.explorer.session import Session
from svs_viz.explorer.uploads import UploadQueue, decode_upload, validate_camera
from svs_viz.frames import SVS, Frame, compute_methods

H, W = 96, 320


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image[:, :, ::-1])
    assert ok
    return buf.tobytes()


@pytest.fixture()
def two_tabs(tmp_path):
    """One app, two sessions (client ids 1 and 2), each on its own server's widgets."""
    servers = [start_server("127.0.0.1", free_port()) for _ in range(3)]
    frames = [Frame("cli", textured_image(H, W), kitti_default_camera(W, H))]
    app = ExplorerApp(servers[0], lambda i: frames[i], ["cli"], ModelChoice("fake", FakePipeline((160, 48), 17)),
                      out_dir=tmp_path, examples=False, per_tab=False)
    a, b = Session(app, servers[1], 1), Session(app, servers[2], 2)
    app.sessions.update({1: a, 2: b})
    yield app, a, b
    for s in servers:
        s.stop()


def test_uploads_and_pending_state_belong_to_their_tab(two_tabs):
    app, a, b = two_tabs
    # b types a camera and uploads a right view; neither may reach a's upload
    b.ui.upload.fx_text.value, b.ui.upload.baseline_text.value = "500", "0.3"
    b.state.pending_right = ("r.png", textured_image(50, 60))
    key = a.uploads.add_upload("mine.png", _png(textured_image(120, 400, seed=1)))
    assert key in a.frame_keys and key not in b.frame_keys
    assert a.result.frame.right is None                        # b's right view stayed b's
    assert a.result.frame.camera.fx == pytest.approx(kitti_default_camera(400, 120).fx)
    assert b.state.frame_key == "cli:0" and b.result.frame.name == "cli"
    assert b.state.pending_right is not None                   # still waiting for b's image
    # a's calibration goes with a's next image only, then is forgotten
    a.state.calibration = ("cam.json", b'{"fx": 600, "fy": 600, "cx": 200, "cy": 60, "width": 400, "height": 120, '
                                     b'"baseline_m": 0.2}')
    a.uploads.add_upload("second.png", _png(textured_image(120, 400, seed=2)))
    cam = a.result.frame.camera
    assert (cam.fx, cam.baseline_m) == (pytest.approx(600.0), pytest.approx(0.2))
    assert a.state.calibration is None
    a.uploads.add_upload("third.png", _png(textured_image(120, 400, seed=3)))
    assert a.result.frame.camera.baseline_m == pytest.approx(kitti_default_camera(400, 120).baseline_m)
    # a tab that closes takes its uploads with it (no shared view)
    app._disconnect(type("C", (), {"client_id": 1})())
    assert app.uploads.of(1) == [] and len(app.uploads) == 0


def test_shared_uploads_only_with_the_flag_and_when_asked(two_tabs):
    app, a, b = two_tabs
    key = a.uploads.add_upload("mine.png", _png(textured_image(120, 400, seed=1)))
    b.state.show_shared = True
    assert key not in b.frame_keys          # the server was not started with a shared view
    app.uploads.shared = True
    assert key in b.frame_keys
    b.state.show_shared = False
    assert key not in b.frame_keys


def test_upload_count_and_bytes_are_bounded(two_tabs):
    app, a, _ = two_tabs
    app.uploads.max_per_visitor = 2
    for i in range(2):
        a.uploads.add_upload(f"u{i}.png", _png(textured_image(64, 200, seed=i)))
    with pytest.raises(SVSError, match="at most 2 uploads per tab"):
        a.uploads.add_upload("u3.png", _png(textured_image(64, 200, seed=3)))
    app.uploads.max_per_visitor, app.uploads.max_bytes = 8, app.uploads.nbytes + 10
    with pytest.raises(SVSError, match="limit"):
        a.uploads.add_upload("u4.png", _png(textured_image(64, 200, seed=4)))
    assert len(app.cache) <= app.cache.size


def test_queue_runs_one_job_at_a_time_in_order():
    q = UploadQueue(max_queued=8)
    running, log, overlap = [0], [], []
    lock = threading.Lock()

    def job(name: str):
        def run():
            with lock:
                running[0] += 1
                overlap.append(running[0])
            time.sleep(0.02)
            log.append(name)
            with lock:
                running[0] -= 1
        return run

    names = [f"img{i}" for i in range(6)]
    threads = [threading.Thread(target=q.submit, args=(job(n),)) for n in names]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert q.join(10)
    assert sorted(log) == names and len(log) == len(set(log))   # nothing lost or doubled
    assert max(overlap) == 1                                   # never two at once
    q2 = UploadQueue(max_queued=1)
    gate = threading.Event()
    q2.submit(gate.wait)
    with pytest.raises(SVSError, match="busy"):
        q2.submit(lambda: None)
    gate.set()


def test_bomb_is_refused_from_its_header(tmp_path):
    bomb = tmp_path / "bomb.png"
    png_bomb(bomb, side=20000)
    t0 = time.perf_counter()
    with pytest.raises(SVSError, match="20000x20000.*nothing was decoded"):
        decode_upload("bomb.png", bomb.read_bytes(), tmp_path)
    assert time.perf_counter() - t0 < 5.0    # decoding would take seconds and 1.2 GB
    assert list(tmp_path.iterdir()) == [bomb]  # the scratch copy is gone


def test_right_view_of_another_size_is_refused(two_tabs):
    _, a, _ = two_tabs
    a.state.pending_right = ("right.png", textured_image(100, 300))
    n = len(a.frame_keys)
    with pytest.raises(SVSError, match="right.png: size 300x100 differs from the left image 400x120"):
        a.uploads.add_upload("left.png", _png(textured_image(120, 400)))
    assert len(a.frame_keys) == n and a.state.pending_right is not None


@pytest.mark.parametrize("fx, baseline, reason", [
    (1e-300, 1e-300, "fx 1e-300 px is not a plausible focal length"),
    (float("inf"), 0.5, "fx must be a finite positive number"),
    (700.0, -0.5, "baseline must be a finite positive number"),
    (700.0, float("nan"), "baseline must be a finite positive number"),
    (1.0, 1e-4, r"fx x baseline = 0.0001 px m is not plausible"),
])
def test_degenerate_cameras_are_refused_with_the_reason(fx, baseline, reason):
    with pytest.raises(SVSError, match=reason):
        validate_camera(fx, baseline)
    validate_camera(721.5, 0.54)


def test_typed_degenerate_camera_refuses_the_upload(two_tabs):
    _, a, _ = two_tabs
    a.ui.upload.fx_text.value, a.ui.upload.baseline_text.value = "1e-300", "1e-300"
    with pytest.raises(SVSError, match="not a plausible focal length"):
        a.uploads.add_upload("x.png", _png(textured_image(120, 400)))


def test_host_errors_name_the_address():
    port = free_port()
    with pytest.raises(SVSError, match="999.1.1.1: not a valid address"):
        check_port_free("999.1.1.1", port)
    with pytest.raises(SVSError, match="8.8.8.8: this machine has no such address"):
        check_port_free("8.8.8.8", port)


def test_page_scores_equal_the_evaluation_code():
    """frame_scores on a rendered synth test scene = svs eval's runner on the same scene."""
    from svs_model.eval import runner as ev
    from svs_viz.explorer.scores import frame_scores

    data = ev.open_dataset("synth", None, num=1, size_wh=(320, 96))
    pipe = FakePipeline((160, 48), 17)
    expected = ev.evaluate(data, "svs", pipe, caps=(80,), crop="garg", batch_size=1)
    s = data[0]
    frame = Frame("t", s.left, s.camera, s.right, s.disparity_px, s.valid, s.depth_m)
    scores = frame_scores(compute_methods(pipe, frame))[SVS]
    assert scores["d1_all"] == pytest.approx(expected["d1_all"], abs=1e-9)
    assert scores["epe"] == pytest.approx(expected["epe"], abs=1e-9)
    assert scores["abs_rel"] == pytest.approx(expected["cap80"]["abs_rel"], abs=1e-9)
