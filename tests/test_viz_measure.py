"""The explorer's measurements and the files other tools read: the ground plane fit, the
two-point distance, camera presets, depth-bin scores, LiDAR ground truth, the GLB in
open3d, the intrinsics JSON and colour PNGs; and the guards on what a browser sends."""

from __future__ import annotations

import io
import json
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_viz_viser import make_results, make_session
from viz_fakes import FakePipeline, textured_image

from svs_model.errors import SVSError
from svs_viz.explorer.camera_presets import fov_of_fx, preset_camera
from svs_viz.explorer.measure import fit_ground, ground_candidates, plane_numbers
from svs_viz.explorer.picking import parse_page_event
from svs_viz.frames import GROUND_TRUTH, SVS

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
VELO = REAL / "kitti_stereo_velodyne" / "balcilar_0000000001"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    s = make_session(make_results(), tmp_path_factory.mktemp("measure"))
    yield s
    s.app.server.stop()


def _plane_points(height_m: float, pitch_deg: float, roll_deg: float, n: int = 4000, seed: int = 0):
    """Points on a ground plane seen by a camera ``height_m`` above it, pitched down by
    ``pitch_deg`` and rolled by ``roll_deg``, plus 30 % clutter above it."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-8, 8, n)
    z = rng.uniform(3, 35, n)
    world = np.stack([x, np.full(n, height_m), z], 1)          # level camera: ground at +y
    clutter = np.stack([rng.uniform(-8, 8, n // 3), rng.uniform(-1.0, 1.2, n // 3),
                        rng.uniform(3, 35, n // 3)], 1)
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    # camera pitched down by p: world -> camera rotates about x by -p; then roll about z
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    pts = np.concatenate([world, clutter]) @ (rz @ rx).T
    return pts + rng.normal(0, 0.02, pts.shape)


def test_ground_fit_recovers_a_known_plane():
    pts = _plane_points(1.65, 2.0, 0.0)
    g = fit_ground(pts)
    assert g is not None
    assert g.height_m == pytest.approx(1.65, abs=0.02)
    assert g.pitch_deg == pytest.approx(2.0, abs=0.15)
    assert abs(g.roll_deg) < 0.2
    assert 0.65 < g.inlier_share < 0.85          # 4000 ground points of 5333
    # a plane tilted past 30 degrees is no ground; nothing but clutter: none
    assert fit_ground(_plane_points(1.65, 40.0, 0.0)) is None
    assert fit_ground(np.random.default_rng(1).uniform(-5, 5, (500, 3))) is None


def test_plane_numbers_signs():
    g = plane_numbers(np.array([0.0, -math.cos(0.1), -math.sin(0.1)]), 1.5, 0.9, 100)
    assert g.height_m == 1.5 and g.pitch_deg == pytest.approx(math.degrees(0.1))


def test_ground_candidates_keep_low_near_points():
    pts = np.array([[0, 1.5, 10], [0, 1.5, 60], [0, -1.0, 10], [0, 1.5, 10]], np.float32)
    rows = np.array([90, 90, 90, 10])   # the last one high in a 100-row image
    keep = ground_candidates(pts, rows * 50, 50, 100)
    np.testing.assert_array_equal(keep, pts[:1])


def test_two_point_distance_equals_the_backprojection(session):
    s = session
    s.show_frame(s.frame_keys[0])
    s.ui.measure.measure_box.value = True
    try:
        s.select_pixel(40, 60)
        s.select_pixel(250, 80)
    finally:
        s.ui.measure.measure_box.value = False
    cam, depth = s.result.frame.camera, s.result.depth_m(SVS)
    a = np.array([(40 - cam.cx) / cam.fx, (60 - cam.cy) / cam.fy, 1.0]) * depth[60, 40]
    b = np.array([(250 - cam.cx) / cam.fx, (80 - cam.cy) / cam.fy, 1.0]) * depth[80, 250]
    expected = float(np.linalg.norm(a - b))
    assert s.measure_distance_m == pytest.approx(expected, rel=1e-6)
    text = s.ui.measure.measure_md.content
    assert f"distance **{expected:.2f} m**" in text and f"at {depth[60, 40]:.2f} m" in text
    # the status line carries it, the maps draw the segment
    s.ui.measure.measure_box.value = True
    s.select_pixel(40, 60)
    s.select_pixel(250, 80)
    assert f"{expected:.2f} m" in s.ui.header.status_md.content
    assert not np.array_equal(s.ui.maps.panels["input"].image[:s.display_wh[1]],
                              s.maps.base["input"][:s.display_wh[1]])
    s.ui.measure.measure_box.value = False


def test_page_events_and_the_pixel_field(session):
    s = session
    s.show_frame(s.frame_keys[0])
    w, h = s.display_wh
    s.ui.header.page_events.value = f"panel:depth@{0.5 * w:.1f},{0.5 * h:.1f}/{w}x{h + 40}#7"
    assert s.selected_pixel == (160, 48)
    assert s.ui.header.pixel_text.value == "160, 48"     # not the script's message
    s.ui.header.page_events.value = f"hover:depth@{0.25 * w:.1f},{0.25 * h:.1f}/{w}x{h + 40}#8"
    assert s.ui.header.pixel_md.content.startswith("hover (u=80, v=24)")
    s.ui.header.page_events.value = "wipe:0.250#9"
    assert s.ui.maps.compare_pos.value == pytest.approx(0.25)
    for hostile in ("panel:x@1e999,2/0x0#1", "hover:<script>", "wipe:-5", "\x00" * 1000, "{}"):
        assert parse_page_event(hostile) == ("", None)
        s.ui.header.page_events.value = hostile
    assert s.selected_pixel == (160, 48)


def test_camera_presets():
    cam = preset_camera("phone (26 mm equivalent)", 4032, 3024, 0, 0, 0.5)
    assert cam.fx == pytest.approx(4032 * 26 / 36) and cam.fy == cam.fx
    assert fov_of_fx(4032, cam.fx) == pytest.approx(69.39, abs=0.01)
    assert preset_camera("KITTI", 1242, 375, 0, 0).fx == pytest.approx(721.5377)
    assert fov_of_fx(640, preset_camera("custom field of view", 640, 480, 90.0, 0).fx) == pytest.approx(90.0)
    with pytest.raises(SVSError, match="field of view"):
        preset_camera("custom field of view", 640, 480, 190.0, 0)
    with pytest.raises(SVSError, match="fx"):
        preset_camera("custom fx", 640, 480, 0, 0.0)


def test_rerun_with_a_preset_takes_the_new_camera(session):
    s = session
    s.show_frame(s.frame_keys[0])
    before = s.result.depth_m(SVS).copy()
    fx0 = s.result.frame.camera.fx
    s.ui.camera.preset.value = "custom fx"
    s.ui.camera.fx_px.value = 2 * fx0
    s.callbacks.on_rerun_camera(None)
    assert s.result.frame.camera.fx == pytest.approx(2 * fx0)
    ratio = s.result.depth_m(SVS) / before   # the fake's disparity ignores the camera
    np.testing.assert_allclose(ratio[np.isfinite(ratio)], 2 * s.result.frame.camera.baseline_m
                               / s.app.frame(s.state.frame_key).camera.baseline_m, rtol=1e-5)
    assert "camera: flags (Camera tab, custom fx" in s.ui.header.status_md.content
    s.ui.camera.preset.value = "the frame's camera"
    s.callbacks.on_rerun_camera(None)
    assert s.result.frame.camera.fx == pytest.approx(fx0)


def test_depth_bin_scores_are_the_independent_numbers(session):
    from svs_viz.explorer.scores import DEPTH_BINS_M

    res = session.app.result("cli:0", session.state.model)
    cam = res.frame.camera
    from svs_viz.explorer.scores import frame_scores

    bins = frame_scores(res)[SVS]["bins"]
    gt, valid = res.frame.gt_disparity_px, res.frame.gt_valid
    est = res.disparities[SVS]
    z_gt = cam.fx * cam.baseline_m / np.where(valid, gt, 1)
    total = 0
    for lo, hi in DEPTH_BINS_M:
        m = valid & (z_gt >= lo) & (z_gt < hi)
        b = bins[f"{lo}-{hi}"]
        assert b["n"] == int(m.sum())
        total += b["n"]
        if m.any():
            err = np.abs(est[m] - gt[m])
            assert b["d1"] == pytest.approx(100 * ((err > 3) & (err > 0.05 * gt[m])).mean())
            z = np.minimum(cam.fx * cam.baseline_m / est[m], 80)
            assert b["abs_rel"] == pytest.approx(np.mean(np.abs(z - z_gt[m]) / z_gt[m]), rel=1e-5)
    assert total == int((valid & (z_gt < 80)).sum()) > 0
    assert "by GT distance" in session.ui.frame.scores_md.content
    assert session.ui.maps.error_plot.image.shape[0] > 100


def test_downloads_other_tools_read(session, tmp_path):
    import cv2
    import open3d as o3d

    from svs_viz.export import depth_mesh

    s = session
    s.show_frame(s.frame_keys[0])
    name, data = s.download("glb")
    (tmp_path / name).write_bytes(data)
    assert data[12 + 8 + int.from_bytes(data[12:16], "little") + 4:][:4] == b"BIN\x00"
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / name))
    res = s.result
    expected = depth_mesh(res.depth_m(SVS), res.frame.camera, res.frame.image, res.disparities[SVS],
                          res.keep(SVS, float(s.ui.view.edge.value)), float(s.ui.view.depth_cap.value),
                          float(s.ui.view.edge.value), res.native_width(SVS))
    assert len(mesh.vertices) == len(expected.vertices) > 0
    assert len(mesh.triangles) == len(expected.triangles)
    # open3d re-orders the vertices as it reads: compare them as sets
    got, want = np.asarray(mesh.vertices), expected.vertices * [1, -1, -1]
    np.testing.assert_allclose(got[np.lexsort(got.T)], want[np.lexsort(want.T)], atol=1e-5)
    name, data = s.download("intrinsics")
    intr = json.loads(data)
    cam = res.frame.camera
    assert {k: intr[k] for k in ("fx", "fy", "cx", "cy", "baseline_m", "width", "height")} == cam.to_dict()
    assert intr["source"] == "assumed"   # the test's CLI frames name no camera
    for kind in ("depth_colour", "disparity_colour"):
        _, data = s.download(kind)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        h, w = res.frame.image.shape[:2]
        assert img.shape[1] == w and img.shape[0] > h + 20   # the map and its colour bar
        assert img[h + 5:].std() > 10
    for kind in ("side_view", "bev_view"):
        _, data = s.download(kind)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape[0] >= 600 and (img < 200).any()


def test_exif_focal_length_is_the_upload_camera(session):
    from PIL import Image

    if session.uploads is None:
        pytest.skip("uploads off")
    buf = io.BytesIO()
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = 28
    Image.fromarray(textured_image(240, 640, 3)).save(buf, "JPEG", exif=exif)
    session.uploads.add_upload("phone.jpg", buf.getvalue())
    cam = session.result.frame.camera
    assert cam.fx == pytest.approx(28 * math.hypot(640, 240) / math.hypot(36, 24))   # 35 mm diagonal
    assert "camera: exif (EXIF 28 mm (35 mm equiv.)" in session.ui.header.status_md.content
    session.app.clear_uploads(session.state.client_id)


def test_upload_results_go_with_the_upload(session):
    import cv2

    s = session
    ok, png = cv2.imencode(".png", textured_image(100, 300, 5))
    key = s.uploads.add_upload("gone.png", png.tobytes())
    assert any(k[1] == key for k in s.app.cache._items)
    s.callbacks.session.app.clear_uploads(s.state.client_id)
    assert not any(k[1] == key for k in s.app.cache._items)


def test_a_checkpoint_that_fails_to_open_is_one_line(session, caplog):
    from svs_viz.explorer.models import ModelChoice

    def opener(name):
        raise OverflowError("int too large to convert\n  File ...")

    mc = ModelChoice("a", FakePipeline(), ["a", "/bad/ckpt"], opener)
    with pytest.raises(SVSError) as e:
        mc.pipeline("/bad/ckpt")
    assert str(e.value) == ("checkpoint /bad/ckpt: cannot be opened (OverflowError: int too large "
                            "to convert)")


def test_hostile_protocol_messages_are_one_log_line(caplog):
    from svs_viz.explorer.protocol import guard_handlers

    class Conn:
        def __init__(self):
            self._incoming_handlers = {int: [self.boom]}

        def boom(self, cid, message):
            raise KeyError(message)

    conn = Conn()
    assert guard_handlers(conn, 5) == 1
    with caplog.at_level(logging.WARNING, logger="svs_viz.explorer"):
        conn._incoming_handlers[int][0](5, "no such widget")
    assert len(caplog.records) == 1 and "tab 5: ignored a malformed int (KeyError" in caplog.text
    assert guard_handlers(conn, 5) == 1   # wrapping twice keeps one wrapper
    assert getattr(conn._incoming_handlers[int][0], "__wrapped__", None) is not None


def test_an_upload_is_refused_at_the_first_part_past_the_limit():
    """viser's own handlers buffer every part; the guard drops the transfer (and its parts)
    at the part that passes the limit, and nothing after it reaches viser."""
    from types import SimpleNamespace

    from viser import _messages

    from svs_viz.explorer.protocol import limit_uploads

    states, seen, refused = {}, [], []

    def start(cid, m):
        states[m.transfer_uuid] = {"filename": m.filename, "transferred_bytes": 0, "parts": {}}

    def part(cid, m):
        st = states[m.transfer_uuid]
        st["parts"][m.part_index] = m.content
        st["transferred_bytes"] += len(m.content)
        seen.append(m.part_index)

    conn = SimpleNamespace(_incoming_handlers={_messages.FileTransferStartUpload: [start],
                                               _messages.FileTransferPart: [part]})
    client = SimpleNamespace(_websock_connection=conn, client_id=3,
                             gui=SimpleNamespace(_current_file_upload_states=states))
    assert limit_uploads(client, 3_000_000, lambda name, n: refused.append((name, n)))
    h = conn._incoming_handlers
    # declared 1 MB (a lie), sent as 1 MB parts
    h[_messages.FileTransferStartUpload][0](3, _messages.FileTransferStartUpload(
        "btn", "t1", "big.png", "image/png", 400, 1_000_000))
    mb = bytes(1_000_000)
    for i in range(8):
        h[_messages.FileTransferPart][0](3, _messages.FileTransferPart("btn", "t1", i, mb))
    assert seen == [0, 1, 2] and "t1" not in states
    assert refused == [("big.png", 4_000_000)]
    # an honest declaration past the limit is refused before any part
    h[_messages.FileTransferStartUpload][0](3, _messages.FileTransferStartUpload(
        "btn", "t2", "huge.png", "image/png", 9, 400_000_000))
    assert "t2" not in states and refused[-1] == ("huge.png", 400_000_000)


def test_thirty_tabs_at_once_get_sixteen_pages(monkeypatch):
    """Tabs are counted when they connect, before their page is built (viser builds pages
    in a thread pool, so 30 tabs used to pass the check together)."""
    from types import SimpleNamespace

    import svs_viz.explorer.session as session_mod
    from svs_viz.explorer import ExplorerApp, ModelChoice

    class SlowSession:
        def __init__(self, app, client, cid, cap):
            time.sleep(0.2)
            self.state = SimpleNamespace(frame_key="cli:0")

        def close(self):
            pass

    monkeypatch.setattr(session_mod, "Session", SlowSession)
    server = SimpleNamespace(on_client_connect=lambda f: None, on_client_disconnect=lambda f: None)
    app = ExplorerApp(server, lambda i: None, ["a"], ModelChoice("m", FakePipeline()), examples=False)
    told = []
    clients = [SimpleNamespace(client_id=i, gui=SimpleNamespace(add_markdown=told.append))
               for i in range(30)]
    threads = [threading.Thread(target=app._connect, args=(c,)) for c in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(app.sessions) == 16 and len(told) == 14
    served = [c for c in clients if c.client_id in app.sessions][:5]
    app.uploads.visitor_left = lambda cid: None
    for c in served:
        app._disconnect(c)
    assert len(app.sessions) == 11


@pytest.mark.skipif(not VELO.is_dir(), reason="needs ../shared/data/real (KITTI Velodyne frame)")
def test_lidar_ground_truth_from_a_velodyne_bin():
    from svs_model.data.calib import read_kitti_object_calib
    from svs_model.data.kitti_raw import read_velodyne, velodyne_depth
    from svs_viz.frames import CameraSpec, FrameSource, load_frame

    frame = load_frame(FrameSource(VELO / "image_2.png", None, VELO / "velodyne.bin"),
                       CameraSpec(calib=VELO / "calib.txt"))
    depth = velodyne_depth(read_velodyne(VELO / "velodyne.bin"), read_kitti_object_calib(VELO / "calib.txt"),
                           1242, 375, axis="cam-z")
    cam = frame.camera
    np.testing.assert_array_equal(frame.gt_valid, depth > 0)
    ok = frame.gt_valid
    np.testing.assert_allclose(frame.gt_disparity_px[ok] * depth[ok], cam.fx * cam.baseline_m, rtol=1e-5)
    assert 10_000 < ok.sum() < 30_000
    with pytest.raises(SVSError, match="needs its KITTI calibration"):
        load_frame(FrameSource(VELO / "image_2.png", None, VELO / "velodyne.bin"), CameraSpec(fx=700.0, baseline_m=0.5))


def test_rerun_log_has_a_ground_truth_entity(tmp_path):
    from rerun import chunk

    from svs_viz.rerun_log import write_rrd

    res = make_results(1)
    out = write_rrd(res, tmp_path / "gt.rrd")
    n_points = 0
    for c in chunk.RrdReader(out).stream().to_chunks():
        if c.entity_path == "/world/ground_truth":
            rb = c.to_record_batch()
            col = [n for n in rb.schema.names if n.endswith("positions")][0]
            n_points += len(rb.column(col).to_pylist()[0])
    gt = res[0].depth_m(GROUND_TRUTH)
    assert n_points == int((np.isfinite(gt) & (gt <= 80.0)).sum()) > 0


def test_an_indoor_scene_gets_a_note_and_no_ground_grid(session):
    from svs_viz.explorer.notes import indoor_note

    assert indoor_note(np.full((50, 50), 30.0)) is None
    note = indoor_note(np.linspace(1, 6, 2500).reshape(50, 50))
    assert note is not None and "looks indoor" in note
    s = session
    s.show_frame(s.frame_keys[0])
    assert s.handles.grid is not None or s.ground is None
    res = s.result
    saved = res.disparities[SVS]
    res.disparities[SVS] = saved * 40.0   # everything within a few metres
    try:
        s._clouds.clear()
        s.update_method()
        assert s.ground is None and s.handles.grid is None
        assert "looks indoor" in s.ui.header.status_md.content
    finally:
        res.disparities[SVS] = saved
        s._clouds.clear()
        s.update_method()
