"""The explorer in a real browser: Playwright on Debian's Chromium (software WebGL).

Each tab gets its own session; these tests drive pages and check both the server's
session state and what the page shows."""

from __future__ import annotations

import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from viz_fakes import FakePipeline, png_bomb, textured_image

from svs_model.camera import kitti_default_camera
from svs_viz.explorer import ExplorerApp, ModelChoice, start_server
from svs_viz.frames import SVS, Frame

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist", "--no-sandbox"]

pytestmark = pytest.mark.browser


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_until(cond, timeout_s: float = 30.0) -> bool:
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        if cond():
            return True
        time.sleep(0.2)
    return False


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class ScaledPipeline(FakePipeline):
    """A second "checkpoint": the fake's disparities times ``scale``."""

    def __init__(self, scale: float, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.scale = scale

    def predict(self, image_rgb_uint8, right=None, camera=None, mode="svs"):
        pred = super().predict(image_rgb_uint8, right, camera, mode)
        pred.disparity_px = pred.disparity_px * self.scale
        return pred


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    frames = [Frame("street", textured_image(192, 640), kitti_default_camera(640, 192))]
    pipes = {"fake-a": FakePipeline((320, 96), 33), "fake-b": ScaledPipeline(0.5, (320, 96), 33)}
    models = ModelChoice("fake-a", pipes["fake-a"], list(pipes), pipes.__getitem__)
    server = start_server("127.0.0.1", _free_port())
    app = ExplorerApp(server, lambda i: frames[i], ["street"], models,
                      out_dir=tmp_path_factory.mktemp("out"), examples=False)
    yield app
    server.stop()


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser, app, width: int = 1600, height: int = 1000):
    """A new browser context (a separate visitor) on the page; (page, its session)."""
    before = set(app.sessions)
    context = browser.new_context(viewport={"width": width, "height": height}, accept_downloads=True)
    page = context.new_page()
    page.goto(f"http://127.0.0.1:{app.server.get_port()}/", timeout=180_000)   # a loaded 2-core machine
    page.get_by_role("slider").first.wait_for(timeout=180_000)   # a loaded 2-core machine
    assert _wait_until(lambda: set(app.sessions) - before, 60)
    session = app.sessions[next(iter(set(app.sessions) - before))]
    return page, session


def _upload(page, handle, path: Path) -> None:
    page.locator(f"[id='file_upload_{handle._impl.uuid}']").set_input_files(str(path))


def test_layout_title_and_3d_view_width(served, browser):
    for width, height in ((1600, 1000), (1280, 720)):
        page, _ = _open(browser, served, width, height)
        page.wait_for_timeout(1500)
        assert "svs" in page.title() and "depth" in page.title()
        page.get_by_text("svs: depth from one image").first.wait_for(timeout=20_000)
        page.get_by_text("checkpoint fake-a").first.wait_for(timeout=20_000)
        box = page.locator("canvas").first.bounding_box()
        assert box is not None and box["width"] >= 0.55 * width, (width, box)
        if height == 720:   # the scores' first row shows without scrolling
            s = served.sessions[max(served.sessions)]
            row = page.get_by_text("no ground truth for this frame").first \
                if not s.scores else page.locator("tr", has_text="SVS").first
            row.wait_for(timeout=20_000)
            b = row.bounding_box()
            assert b["y"] + b["height"] <= height
            hit = page.evaluate("([x, y]) => document.elementFromPoint(x, y).closest('tr, p')?.innerText",
                                [b["x"] + b["width"] / 2, b["y"] + b["height"] / 2])
            assert hit and ("SVS" in hit or "no ground truth" in hit), hit
            # framing after load: the tab's camera looks at the cloud's centre
            client = served.server.get_clients()[s.state.client_id]
            cam, want = client.camera, np.asarray(s.view_pose[1])
            assert _wait_until(lambda c=cam, w=want: np.allclose(c.look_at, w, atol=0.05), 20), (cam.look_at, want)
        page.context.close()


def test_two_visitors_upload_at_the_same_moment(served, browser, tmp_path):
    from svs_model.io_utils import write_image_rgb

    paths = []
    for i, (h, w) in enumerate(((150, 500), (210, 420))):
        paths.append(tmp_path / f"visitor{i}.png")
        write_image_rgb(paths[-1], textured_image(h, w, seed=10 + i))
    (pa, sa), (pb, sb) = _open(browser, served), _open(browser, served)
    for page in (pa, pb):
        page.get_by_role("tab", name="Upload").first.click()
    _upload(pa, sa.ui.upload.upload_image, paths[0])
    _upload(pb, sb.ui.upload.upload_image, paths[1])
    assert _wait_until(lambda: len(served.uploads.of(sa.state.client_id)) == 1
                       and len(served.uploads.of(sb.state.client_id)) == 1, 90)
    assert served.queue.join(90)
    # each sees its own image, neither the other's; nothing lost or doubled
    assert sa.image_wh == (500, 150) and sb.image_wh == (420, 210)
    names_a = [served.frame_name(k) for k in sa.frame_keys]
    names_b = [served.frame_name(k) for k in sb.frame_keys]
    assert names_a == ["street", "visitor0"] and names_b == ["street", "visitor1"]
    pa.get_by_text("visitor0").first.wait_for(timeout=20_000)
    pb.get_by_text("visitor1").first.wait_for(timeout=20_000)
    assert pa.get_by_text("visitor1").count() == 0 and pb.get_by_text("visitor0").count() == 0
    pa.context.close()
    pb.context.close()
    assert _wait_until(lambda: len(served.uploads) == 0)   # closed tabs take their uploads


def test_switching_the_checkpoint_changes_the_depth(served, browser):
    page, s = _open(browser, served)
    depth0 = s.ui.maps.panels["depth"].image.copy()
    disp0 = s.result.disparities[SVS].copy()
    page.get_by_role("tab", name="Frame").first.click()
    # the checkpoint dropdown is a Mantine select: open it and pick the other name
    page.locator("input[value='fake-a']").first.click()
    page.get_by_role("option", name="fake-b").first.click()
    assert _wait_until(lambda: s.state.model == "fake-b" and "re-run in" in s.ui.header.status_md.content)
    np.testing.assert_allclose(s.result.disparities[SVS], disp0 * 0.5, rtol=1e-5)
    assert not np.array_equal(depth0, s.ui.maps.panels["depth"].image)
    page.get_by_text("checkpoint fake-b").first.wait_for(timeout=20_000)
    page.context.close()


def test_keys_in_controls_do_not_move_the_camera_and_maps_are_clickable(served, browser):
    page, s = _open(browser, served, 1280, 720)
    page.wait_for_timeout(2000)
    client = served.server.get_clients()[s.state.client_id]
    before = np.array(client.camera.position)
    page.get_by_role("tab", name="Maps").first.click()
    channel0 = s.ui.maps.channel.value
    slider = page.get_by_role("slider").nth(0)
    for i in range(page.get_by_role("slider").count()):   # the disparity-channel slider
        slider = page.get_by_role("slider").nth(i)
        if slider.get_attribute("aria-valuemax") == str(s.ui.maps.channel.max):
            break
    slider.focus()
    for _ in range(6):
        page.keyboard.press("ArrowRight")
    assert _wait_until(lambda: s.ui.maps.channel.value == channel0 + 6)
    page.wait_for_timeout(1500)
    np.testing.assert_allclose(np.array(client.camera.position), before, atol=1e-6)
    # a click on the depth map picks its pixel
    label = page.get_by_text("depth", exact=True).first
    img = label.locator("xpath=following-sibling::*[1]//img")
    box = img.bounding_box()
    img.click(position={"x": box["width"] * 0.25, "y": box["height"] * 0.3})
    assert _wait_until(lambda: s.selected_pixel is not None)
    u, v = s.selected_pixel
    assert abs(u - 0.25 * 640) <= 8 and abs(v - 0.3 * 232 * 640 / 640) <= 20
    page.context.close()


def test_png_bomb_is_refused_and_memory_stays_flat(served, browser, tmp_path):
    bomb = tmp_path / "bomb.png"
    png_bomb(bomb, 20000)
    page, s = _open(browser, served)
    page.get_by_role("tab", name="Upload").first.click()
    rss0 = _rss_mb()
    _upload(page, s.ui.upload.upload_right, bomb)
    _upload(page, s.ui.upload.upload_image, bomb)
    assert _wait_until(lambda: s.ui.upload.upload_md.content.count("20000x20000") >= 1, 60)
    assert served.queue.join(60)
    assert "nothing was decoded" in s.ui.upload.upload_md.content
    assert _rss_mb() - rss0 < 300
    assert s.state.pending_right is None and served.uploads.of(s.state.client_id) == []
    page.get_by_text(re.compile("20000x20000")).first.wait_for(timeout=20_000)
    page.context.close()


def test_on_page_d1_equals_svs_eval(tmp_path, browser):
    """The default checkpoint on svs eval's first synth test scene: the page's D1-all of SVS
    is the one `svs eval --json` writes."""
    import json
    import subprocess
    import sys

    from svs_model.eval import runner as ev
    from svs_viz.explorer.models import ModelChoice as MC
    from svs_viz.frames import open_pipeline

    out = tmp_path / "eval.json"
    svs = str(Path(sys.executable).with_name("svs"))
    subprocess.run([svs, "eval", "--dataset", "synth", "--num", "1", "--size", "640x192",
                    "--json", str(out)], check=True, capture_output=True, timeout=600)
    expected = json.loads(out.read_text())["d1_all"]
    s0 = ev.open_dataset("synth", None, num=1, size_wh=(640, 192))[0]
    frame = Frame("synth_test_0", s0.left, s0.camera, s0.right, s0.disparity_px, s0.valid, s0.depth_m)
    server = start_server("127.0.0.1", _free_port())
    try:
        app = ExplorerApp(server, lambda i: frame, ["synth_test_0"], MC("default", open_pipeline(None)),
                          out_dir=tmp_path, examples=False, can_upload=False)
        page, s = _open(browser, app)
        row = page.locator("tr", has_text="SVS").first
        row.wait_for(timeout=30_000)
        cells = row.locator("td").all_inner_texts()
        assert float(cells[1]) == pytest.approx(round(expected, 2), abs=1e-9)
        assert s.scores[SVS]["d1_all"] == pytest.approx(expected, abs=1e-9)
        page.context.close()
    finally:
        server.stop()


# ---------------------------------------------------------------- issue 27: measure, trust, files

VELO = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "kitti_stereo_velodyne" \
    / "balcilar_0000000001"


def _download(page, label: str, tmp_path: Path) -> Path:
    page.get_by_role("tab", name="Download").first.click()
    with page.expect_download(timeout=120_000) as d:
        page.get_by_role("button", name=label).first.click()
    out = tmp_path / d.value.suggested_filename
    d.value.save_as(out)
    return out


def _click_map(page, label: str, fx: float, fy: float) -> None:
    img = page.get_by_text(label, exact=True).first.locator("xpath=following-sibling::*[1]//img")
    box = img.bounding_box()
    img.click(position={"x": box["width"] * fx, "y": box["height"] * fy})


def test_two_point_distance_equals_the_downloaded_depth_and_intrinsics(served, browser, tmp_path):
    import json

    page, s = _open(browser, served, 1280, 720)
    page.get_by_role("tab", name="Measure").first.click()
    page.get_by_text("measure: the next two clicks").first.click()
    assert _wait_until(lambda: s.ui.measure.measure_box.value)
    page.get_by_role("tab", name="Maps").first.click()
    _click_map(page, "depth", 0.2, 0.5)
    assert _wait_until(lambda: len(s.measure_pixels) == 1)
    _click_map(page, "depth", 0.8, 0.7)
    shown = page.get_by_text(re.compile(r"distance [\d.]+ m between")).first
    shown.wait_for(timeout=30_000)
    m = re.search(r"distance ([\d.]+) m between A \((\d+), (\d+)\) at [\d.]+ m and B \((\d+), (\d+)\)",
                  shown.inner_text())
    dist, ua, va, ub, vb = float(m[1]), *map(int, m.groups()[1:])
    depth = np.load(_download(page, "depth (.npy, metres)", tmp_path))
    cam = json.loads(_download(page, "camera intrinsics (JSON, beside the above)", tmp_path).read_text())

    def point(u, v):
        z = depth[v, u]
        return np.array([(u - cam["cx"]) / cam["fx"] * z, (v - cam["cy"]) / cam["fy"] * z, z])

    assert dist == pytest.approx(float(np.linalg.norm(point(ua, va) - point(ub, vb))), abs=0.006)
    assert dist > 0.5 and abs(ua - 0.2 * 640) <= 8 and abs(ub - 0.8 * 640) <= 8
    page.context.close()


def test_glb_download_reads_in_open3d_with_every_vertex(served, browser, tmp_path):
    import open3d as o3d

    from svs_viz.export import depth_mesh

    page, s = _open(browser, served)
    path = _download(page, "mesh of the depth grid (GLB)", tmp_path)
    mesh = o3d.io.read_triangle_mesh(str(path))
    res, v = s.result, s.ui.view
    edge = float(v.edge.value)
    want = depth_mesh(res.depth_m(SVS), res.frame.camera, res.frame.image, res.disparities[SVS],
                      res.keep(SVS, edge), float(v.depth_cap.value), edge, res.native_width(SVS))
    assert len(mesh.vertices) == len(want.vertices) > 1000
    assert len(mesh.triangles) == len(want.triangles) and mesh.has_vertex_colors()
    page.context.close()


def test_assumed_camera_warning_only_for_an_uncalibrated_upload(served, browser, tmp_path):
    import json

    from svs_model.io_utils import write_image_rgb

    img = tmp_path / "photo.png"
    write_image_rgb(img, textured_image(240, 640, seed=21))
    calib = tmp_path / "camera.json"
    calib.write_text(json.dumps({"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 120.0,
                                 "baseline_m": 0.3, "width": 640, "height": 240}))
    page, s = _open(browser, served)
    page.get_by_role("tab", name="Upload").first.click()
    _upload(page, s.ui.upload.upload_calib, calib)
    assert _wait_until(lambda: s.state.calibration is not None)
    _upload(page, s.ui.upload.upload_image, img)
    page.get_by_text(re.compile(r"camera: calibration \(from camera\.json\)")).first.wait_for(timeout=90_000)
    assert page.get_by_text(re.compile("warning: camera assumed")).count() == 0
    assert page.get_by_text(re.compile(r"fx 500\.0 px, baseline 0\.300 m \(calibration\)")).count() == 1
    img2 = tmp_path / "photo2.png"     # another file: the same one is not sent twice
    write_image_rgb(img2, textured_image(240, 640, seed=22))
    _upload(page, s.ui.upload.upload_image, img2)     # no calibration this time
    page.get_by_text(re.compile("warning: camera assumed")).first.wait_for(timeout=90_000)
    assert "(assumed)" in s.ui.header.header_md.content and len(served.uploads.of(s.state.client_id)) == 2
    assert page.get_by_text(re.compile("your upload's camera")).count() == 0
    page.context.close()


@pytest.mark.skipif(not VELO.is_dir(), reason="needs ../shared/data/real (a KITTI frame with its Velodyne scan)")
def test_ground_fit_on_a_kitti_frame_agrees_with_the_lidar(tmp_path, browser):
    """The default checkpoint on a real KITTI frame: the page's ground plane (RANSAC on the
    predicted cloud) within 10 % in height and 1 degree in pitch of the same fit on the
    frame's own LiDAR points."""
    from svs_viz.explorer.cloud import cloud_data
    from svs_viz.explorer.measure import fit_ground, ground_candidates
    from svs_viz.explorer.models import ModelChoice as MC
    from svs_viz.frames import (
        GROUND_TRUTH,
        CameraSpec,
        FrameSource,
        compute_methods,
        load_frame,
        open_pipeline,
    )

    frame = load_frame(FrameSource(VELO / "image_2.png", VELO / "image_3.png", VELO / "velodyne.bin"),
                       CameraSpec(calib=VELO / "calib.txt"))
    res = compute_methods(open_pipeline(None), frame)
    lidar = cloud_data(res, GROUND_TRUTH, 10**7)
    ref = fit_ground(ground_candidates(lidar.points, lidar.pixel_index, 1242, 375))
    assert ref is not None and 1.4 < ref.height_m < 1.9   # KITTI's camera sits 1.65 m up
    server = start_server("127.0.0.1", _free_port())
    try:
        app = ExplorerApp(server, lambda i: frame, ["kitti"], MC("default", open_pipeline(None)),
                          out_dir=tmp_path, examples=False, can_upload=False,
                          seed_results={0: res}, camera_spec=CameraSpec(calib=VELO / "calib.txt"))
        page, s = _open(browser, app, 1280, 720)
        status = page.get_by_text(re.compile(r"ground plane: camera [\d.]+ m above")).first
        status.wait_for(timeout=60_000)
        m = re.search(r"camera ([\d.]+) m above, pitch ([+-][\d.]+)°.*?(\d+) % inliers", status.inner_text())
        height, pitch, share = float(m[1]), float(m[2]), int(m[3])
        assert abs(height - ref.height_m) <= 0.10 * ref.height_m, (height, ref)
        assert abs(pitch - ref.pitch_deg) <= 1.0, (pitch, ref)
        assert 20 <= share <= 100
        assert page.get_by_text(re.compile("warning: camera assumed")).count() == 0
        page.context.close()
    finally:
        server.stop()
