"""Server-side tests of the viser explorer (one session on the server-wide widgets): GUI
values drive the scene, callbacks survive exceptions, the port is checked, clicks map to
pixels, export writes the shown cloud, uploads become frames, downloads are readable."""

from __future__ import annotations

import socket
import urllib.request

import numpy as np
import pytest
from viz_fakes import FakePipeline, peak_disparity, textured_image

from svs_model.camera import kitti_default_camera
from svs_model.errors import SVSError
from svs_viz.clean import upsample_nearest
from svs_viz.explorer import ExplorerApp, ModelChoice, check_port_free, start_server
from svs_viz.export import read_cloud
from svs_viz.frames import GROUND_TRUTH, SVS, Frame, compute_methods
from svs_viz.panels import LEGEND_HEIGHT

H, W = 96, 320
NET_WH, D = (160, 48), 17


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_results(n: int = 2):
    pipe = FakePipeline(NET_WH, D)
    out = []
    for i in range(n):
        img = textured_image(H, W, i)
        frame = Frame(f"f{i}", img, kitti_default_camera(W, H), right=np.roll(img, -2, axis=1))
        res = compute_methods(pipe, frame)
        gt = res.disparities[SVS] * 1.1
        frame.gt_disparity_px, frame.gt_valid = gt, gt > 0
        res.disparities[GROUND_TRUTH], res.valid[GROUND_TRUTH] = gt, gt > 0
        out.append(res)
    return out


def make_session(results, out_dir, pipeline=None):
    """A session over ``results`` on a fresh server's server-wide widgets."""
    server = start_server("127.0.0.1", free_port())
    models = ModelChoice("fake", pipeline or FakePipeline(NET_WH, D))
    app = ExplorerApp(server, lambda i: results[i].frame, [f"{'ab'[i]}" for i in range(len(results))],
                      models, out_dir=out_dir, seed_results=dict(enumerate(results)), examples=False,
                      per_tab=False)
    return app.server_session()


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    session = make_session(make_results(), tmp_path_factory.mktemp("export"))
    yield session
    session.app.server.stop()


def test_binds_localhost_and_serves(app):
    assert app.app.server.get_host() == "127.0.0.1"
    with urllib.request.urlopen(f"http://127.0.0.1:{app.app.server.get_port()}/", timeout=10) as r:
        assert r.status == 200


def test_channel_slider_changes_slice(app):
    app.ui.maps.channel.value = 3
    a = app.ui.maps.slice_image.image.copy()
    app.ui.maps.channel.value = 9
    b = app.ui.maps.slice_image.image.copy()
    # the slice is shown at the input's size and aspect, its colour bar below
    assert a.shape == (H + LEGEND_HEIGHT, W, 3)
    assert not np.array_equal(a, b)
    # magenta winners are exactly the pixels whose peak rounds to channel 9 (upsampled)
    winners = np.all(b[:H] == (255, 0, 255), axis=-1)
    expect = upsample_nearest((app.result.argmax() == 9).astype(np.uint8), W, H) > 0
    np.testing.assert_array_equal(winners, expect)
    assert expect.any()
    # the legend names what the slice shows, in px of the input
    assert not np.array_equal(a[H:], b[H:])


def test_depth_cap_filters_cloud(app):
    app.ui.view.colour_mode.value = "RGB"
    app.ui.view.depth_cap.value = 80.0
    full = app.visible_points
    app.ui.view.depth_cap.value = 15.0
    capped = app.visible_points
    depth = app._cloud(app.ui.frame.method.value).depth_m
    assert capped == int((depth <= 15.0).sum()) < full
    assert app.current_cloud().points[:, 2].max() <= 15.0
    app.ui.view.depth_cap.value = 80.0


def test_colour_modes_recolour(app):
    app.ui.view.colour_mode.value = "RGB"
    rgb = app.current_cloud().colours.copy()
    app.ui.view.colour_mode.value = "depth"
    dep = app.current_cloud().colours.copy()
    app.ui.view.colour_mode.value = "error"
    err = app.current_cloud().colours.copy()
    assert rgb.shape == dep.shape == err.shape
    assert not np.array_equal(rgb, dep) and not np.array_equal(rgb, err)
    app.ui.view.colour_mode.value = "RGB"


def test_method_dropdown_and_gt_overlay(app):
    assert set(app.ui.frame.method.options) >= {SVS, "primitive disparity", GROUND_TRUTH}
    before = app.ui.maps.panels["disparity"].image.copy()
    app.ui.frame.method.value = "stereo (real right view)"   # the fake adds 0.5 px in this mode
    assert not np.array_equal(before, app.ui.maps.panels["disparity"].image)
    app.ui.view.overlay_gt.value = True
    assert app.handles.gt is not None
    app.ui.view.overlay_gt.value = False
    assert app.handles.gt is None
    app.ui.frame.method.value = SVS


def test_click_frustum_and_cloud_pick_pixels(app):
    cam = app.result.frame.camera
    # a ray from the camera centre through pixel (u, v) crosses the frustum image at (u, v)
    u, v = 250.5, 30.5
    direction = np.array([(u - cam.width / 2) / cam.fy, (v - cam.height / 2) / cam.fy, 1.0])
    assert app.pick_pixel(np.zeros(3), direction) == (250, 30)
    # from behind the frustum plane, aiming at one cloud point, the point's pixel is picked
    cloud = app.current_cloud()
    i = len(cloud) // 2
    origin = np.array([0.0, -3.0, 5.0])
    target = cloud.points[i].astype(np.float64)
    picked = app.pick_pixel(origin, target - origin)
    vv, uu = divmod(int(cloud.pixel_index[i]), cam.width)
    # nearest-to-viewer point along the ray: the target or one in front of it on the same ray
    assert picked is not None
    assert abs(picked[0] - uu) <= 8 and abs(picked[1] - vv) <= 8


def test_select_pixel_plots_distribution(app):
    before = app.ui.maps.pixel_plot.image.copy()
    app.select_pixel(100, 60)
    assert not np.array_equal(before, app.ui.maps.pixel_plot.image)
    un, vn = (100 + 0.5) * NET_WH[0] / W - 0.5, (60 + 0.5) * NET_WH[1] / H - 0.5
    peak = peak_disparity(NET_WH[1], NET_WH[0], D)[round(vn), round(un)]
    assert f"argmax d = {round(peak)}" in app.ui.maps.pixel_table_md.content


def test_navigation_changes_frame(app):
    first = app.ui.maps.panels["input"].image.copy()
    app.ui.frame.nav.value = "next"
    assert app.index == 1
    assert not np.array_equal(first, app.ui.maps.panels["input"].image)
    app.ui.frame.nav.value = "previous"
    assert app.index == 0


def test_callback_exception_is_survived(app, monkeypatch):
    def boom():
        raise RuntimeError("injected failure")

    n = len(app.errors)
    monkeypatch.setattr(app.maps, "update_slice", boom)
    app.ui.maps.channel.value = 5 if app.ui.maps.channel.value != 5 else 6   # must not raise
    assert len(app.errors) == n + 1 and "injected failure" in app.errors[-1]
    assert "injected failure" in app.ui.header.status_md.content
    monkeypatch.undo()
    app.ui.maps.channel.value = 2
    with urllib.request.urlopen(f"http://127.0.0.1:{app.app.server.get_port()}/", timeout=10) as r:
        assert r.status == 200


def test_export_writes_shown_cloud(app):
    app.ui.view.depth_cap.value = 30.0
    path = app.export()
    pts, cols = read_cloud(path)
    assert len(pts) == app.visible_points
    np.testing.assert_allclose(pts, app.current_cloud().points, atol=1e-5)
    app.ui.view.depth_cap.value = 80.0


def test_port_in_use_is_one_line_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(SVSError, match=rf"port {port} .* in use.*--port {port + 1}"):
            check_port_free("127.0.0.1", port)
        with pytest.raises(SVSError, match="in use"):
            start_server("127.0.0.1", port)


@pytest.fixture(scope="module")
def upload_app(tmp_path_factory):
    session = make_session(make_results(1), tmp_path_factory.mktemp("export"))
    yield session
    session.app.server.stop()


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image[:, :, ::-1])
    assert ok
    return buf.tobytes()


def test_upload_adds_a_frame_with_every_panel(upload_app):
    app = upload_app
    before = {k: v.image.copy() for k, v in app.ui.maps.panels.items()}
    img = textured_image(150, 600, seed=7)
    key = app.uploads.add_upload("my photo.png", _png(img))
    assert key == app.frame_keys[1] and app.index == 1 and len(app.frame_keys) == 2
    assert app.app.frame_name(key) == "my photo" and app.ui.frame.frame_pick.value == "my photo"
    np.testing.assert_array_equal(app.result.frame.image, img)
    for name in ("input", "disparity", "depth", "entropy"):
        assert app.ui.maps.panels[name].image.shape[1] == 600, name     # the upload's own size
        assert not np.array_equal(before[name], app.ui.maps.panels[name].image), name
    assert app.visible_points > 0
    # no camera given: one is assumed and the status line warns, the header names it
    assert "warning: camera assumed" in app.ui.header.status_md.content
    assert "(assumed)" in app.ui.header.header_md.content
    assert "your upload's camera" not in app.ui.header.header_md.content
    # the frame list goes round: back to the command line's frame and forth again
    app.ui.frame.nav.value = "next"
    assert app.index == 0
    app.ui.frame.frame_pick.value = "my photo"
    assert app.index == 1


def test_upload_with_fx_baseline_and_odd_aspect_notes(upload_app):
    app = upload_app
    app.ui.upload.fx_text.value, app.ui.upload.baseline_text.value = "500", "0.2"
    try:
        app.uploads.add_upload("square.jpg", _png(textured_image(300, 300, seed=3)))
    finally:
        app.ui.upload.fx_text.value, app.ui.upload.baseline_text.value = "", ""
    cam = app.result.frame.camera
    assert (cam.fx, cam.baseline_m) == (500.0, 0.2)
    assert "aspect ratio" in app.ui.frame.note_md.content
    status = app.ui.header.status_md.content
    assert "aspect ratio" in status and "camera assumed" not in status
    assert "camera: flags (fx 500 px, baseline 0.2 m typed in the page)" in status


@pytest.mark.parametrize("content, message", [
    (b"", "empty"),
    (b"\x89PNG\r\n\x1a\n not a png at all", "not a readable image"),
    (b"GIF89a" + bytes(100), "not a readable image"),
])
def test_bad_uploads_are_refused_with_a_message(upload_app, content, message):
    app = upload_app
    n, index = len(app.frame_keys), app.index

    class Event:
        client = None
        target = app.ui.upload.upload_image

    app.ui.upload.upload_image._impl.value = type(app.ui.upload.upload_image.value)("bad.png", content)
    app.uploads.on_upload_image(Event())
    assert app.app.queue.join()
    assert len(app.frame_keys) == n and app.index == index
    assert "error" in app.ui.upload.upload_md.content and message in app.ui.upload.upload_md.content
    with urllib.request.urlopen(f"http://127.0.0.1:{app.app.server.get_port()}/", timeout=10) as r:
        assert r.status == 200


def test_too_large_upload_is_refused(upload_app, monkeypatch):
    import svs_viz.explorer.uploads as up

    monkeypatch.setattr(up, "MAX_UPLOAD_PIXELS", 100 * 100)
    with pytest.raises(SVSError, match="too large"):
        upload_app.uploads.add_upload("big.png", _png(textured_image(200, 200)))


def test_downloads_are_readable(upload_app, tmp_path):
    import cv2

    app = upload_app
    app.show_frame(app.frame_keys[0])
    name, data = app.download("ply")
    assert name.endswith(".ply")
    (tmp_path / name).write_bytes(data)
    pts, _ = read_cloud(tmp_path / name)
    assert len(pts) == app.visible_points > 0
    name, data = app.download("disparity_png")
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (H, W)
    np.testing.assert_allclose(raw / 256.0, app.result.disparities[SVS], atol=1 / 512 + 1e-6)
    name, data = app.download("depth_png")
    mm = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    depth = app.result.depth_m(SVS)
    ok = np.isfinite(depth) & (depth < 65.0)
    assert mm.dtype == np.uint16 and ok.any()
    np.testing.assert_allclose(mm[ok] / 1000.0, depth[ok], atol=6e-4)
    assert (mm[~ok] == 0).all()
    name, data = app.download("depth_npy")
    (tmp_path / name).write_bytes(data)
    np.testing.assert_array_equal(np.load(tmp_path / name), depth)
    name, data = app.download("prob_npz")
    (tmp_path / name).write_bytes(data)
    with np.load(tmp_path / name) as z:
        assert z["prob_volume"].shape == app.result.prediction.prob_volume.shape
        assert z["disparity_px_of_channel"][1] == pytest.approx(W / NET_WH[0])
    name, data = app.download("glb")
    assert name.endswith(".glb") and data[:4] == b"glTF"


def test_filters_and_cap_rules(app):
    app.ui.frame.method.value = SVS
    app.ui.view.edge.value = 0.0
    app.ui.view.max_entropy.value = app.ui.view.max_entropy.max
    full = app.visible_points
    app.ui.view.max_entropy.value = 0.0      # nothing is that certain
    assert app.visible_points == 0 and app.cloud_counts()["uncertain"] == full
    app.ui.view.max_entropy.value = app.ui.view.max_entropy.max
    app.ui.view.edge.value = 0.01            # stricter than the fake's own slope: points go
    assert app.visible_points < full and app.cloud_counts()["flying"] > 0
    app.ui.view.edge.value = 1.0
    assert app.visible_points == full
    assert "flying" in app.ui.view.cloud_md.content


def test_colour_options_follow_the_method(app):
    app.ui.view.colour_mode.value = "error"
    app.ui.frame.method.value = GROUND_TRUTH
    assert "error" not in app.ui.view.colour_mode.options and app.ui.view.colour_mode.value == "RGB"
    app.ui.frame.method.value = SVS
    assert "error" in app.ui.view.colour_mode.options


def test_pick_marks_the_pixel_and_lists_every_method(app):
    app.show_frame(app.frame_keys[0])
    before = app.ui.maps.panels["input"].image.copy()
    app.select_pixel(100, 60)
    assert app.handles.marker is not None
    assert not np.array_equal(before, app.ui.maps.panels["input"].image)    # the cross-hair
    for method in app.result.methods:
        assert method in app.ui.maps.pixel_table_md.content
    assert "VSN" not in app.ui.maps.pixel_table_md.content and "px" in app.ui.maps.pixel_table_md.content
    app.show_frame(app.frame_keys[0])
    assert app.handles.marker is None and app.selected_pixel is None


def test_compare_wipe_moves(app):
    app.ui.maps.compare_a.value, app.ui.maps.compare_b.value = "input", "depth"
    app.ui.maps.compare_pos.value = 0.2
    a = app.ui.maps.compare_image.image.copy()
    app.ui.maps.compare_pos.value = 0.8
    b = app.ui.maps.compare_image.image.copy()
    assert a.shape == (H, W, 3) and not np.array_equal(a, b)
    np.testing.assert_array_equal(b[:, : int(0.8 * W) - 1], app.maps.base["input"][:, : int(0.8 * W) - 1])


def test_front_view_hides_the_frustum_photo(app):
    app.set_view("front")
    assert app.handles.frustum.visible is False
    app.set_view("home")
    assert app.handles.frustum.visible is True
