"""The explorer in a real browser: Playwright on Debian's Chromium (software WebGL).

Drags the disparity-channel slider and the depth cap with the keyboard and checks that the
server state follows and that the rendered page changes (screenshot difference)."""

from __future__ import annotations

import io
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from viz_fakes import FakePipeline, textured_image

from svs_model.camera import kitti_default_camera
from svs_viz.frames import Frame, compute_methods
from svs_viz.panels import LEGEND_HEIGHT
from svs_viz.viser_app import Explorer, start_server

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist", "--no-sandbox"]

pytestmark = pytest.mark.browser


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _shot(page) -> np.ndarray:
    import cv2

    png = page.screenshot()
    return cv2.imdecode(np.frombuffer(io.BytesIO(png).getvalue(), np.uint8), cv2.IMREAD_COLOR)


def _wait_until(cond, timeout_s: float = 20.0) -> bool:
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        if cond():
            return True
        time.sleep(0.2)
    return False


@pytest.fixture(scope="module")
def explorer(tmp_path_factory):
    pipe = FakePipeline((320, 96), 33)
    img = textured_image(192, 640)
    res = compute_methods(pipe, Frame("f", img, kitti_default_camera(640, 192)))
    server = start_server("127.0.0.1", _free_port())
    app = Explorer(server, lambda i: res, 1, out_dir=tmp_path_factory.mktemp("out"), pipeline=pipe)
    yield app
    server.stop()


def _open(browser, app):
    page = browser.new_page(viewport={"width": 1400, "height": 900}, accept_downloads=True)
    page.goto(f"http://127.0.0.1:{app.server.get_port()}/")
    page.get_by_role("slider").first.wait_for(timeout=60_000)
    return page


def _upload(page, handle, path: Path) -> None:
    page.locator(f"[id='file_upload_{handle._impl.uuid}']").set_input_files(str(path))


def test_upload_download_and_a_corrupt_upload(explorer, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    from svs_model.io_utils import write_image_rgb
    from svs_viz.export import read_cloud

    app = explorer
    photo = tmp_path / "street.png"
    write_image_rgb(photo, textured_image(300, 900, seed=5))
    corrupt = tmp_path / "broken.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = _open(browser, app)
        assert _wait_until(lambda: len(app.server.get_clients()) >= 1)
        n0, panel0 = app.frame_count, app.panels["disparity"].image.copy()

        # an upload from the page becomes a new frame with its own panels
        _upload(page, app.upload_image, photo)
        # the message is written once the frame is shown
        assert _wait_until(lambda: "street.png" in app.upload_md.content, 60)
        assert app.frame_count == n0 + 1 and app.index == n0
        assert app.result.frame.image.shape == (300, 900, 3)
        # panels at the upload's aspect: 640 x 213 plus the colour bar
        assert app.panels["disparity"].image.shape[:2] == (213 + LEGEND_HEIGHT, 640)
        assert panel0.shape != app.panels["disparity"].image.shape
        page.get_by_text("street.png").first.wait_for(timeout=20_000)   # the page says so

        # a corrupt file: a message in the page, no new frame, the server keeps serving
        _upload(page, app.upload_image, corrupt)
        assert _wait_until(lambda: "not a readable image" in app.upload_md.content, 30)
        page.get_by_text("not a readable image").first.wait_for(timeout=20_000)
        assert app.frame_count == n0 + 1
        page2 = _open(browser, app)   # a new tab is still served

        # the PLY download button gives the browser a file open3d reads
        with page2.expect_download(timeout=60_000) as info:
            page2.locator(f"[id='{app.download_buttons['ply']._impl.uuid}']").click()
        path = tmp_path / info.value.suggested_filename
        info.value.save_as(path)
        assert path.suffix == ".ply"
        pts, _ = read_cloud(path)
        assert len(pts) == app.visible_points > 0
        browser.close()


def _slider_of(page, sliders, handle):
    """The page's slider that drives ``handle``: nudge each one and see which value moves
    (viser's sliders carry no accessible name)."""
    for i in range(sliders.count()):
        before = handle.value
        sliders.nth(i).focus()
        page.keyboard.press("ArrowLeft")
        page.wait_for_timeout(300)
        moved = handle.value != before
        page.keyboard.press("ArrowRight")
        page.wait_for_timeout(300)
        if moved:
            _wait_until(lambda v=before: handle.value == v, 5)
            return sliders.nth(i)
    raise AssertionError(f"no slider in the page drives {handle.label}")


def test_sliders_drive_the_page(explorer):
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{explorer.server.get_port()}/")
        sliders = page.get_by_role("slider")
        sliders.first.wait_for(timeout=60_000)
        assert _wait_until(lambda: len(explorer.server.get_clients()) >= 1)
        page.wait_for_timeout(3000)  # let the scene render
        before = _shot(page)

        channel0 = explorer.channel.value
        _slider_of(page, sliders, explorer.channel).focus()
        for _ in range(8):
            page.keyboard.press("ArrowRight")
        assert _wait_until(lambda: explorer.channel.value == channel0 + 8)
        page.wait_for_timeout(1500)
        after_channel = _shot(page)
        assert np.abs(after_channel.astype(int) - before.astype(int)).sum() > 0

        points0 = explorer.visible_points
        _slider_of(page, sliders, explorer.depth_cap).focus()
        page.keyboard.press("Home")   # depth cap -> its minimum
        assert _wait_until(lambda: explorer.visible_points < points0)
        page.wait_for_timeout(2000)
        after_cap = _shot(page)
        assert np.abs(after_cap.astype(int) - after_channel.astype(int)).sum() > 0

        # a second tab is served too (the scene is global)
        page2 = browser.new_page()
        page2.goto(f"http://127.0.0.1:{explorer.server.get_port()}/")
        page2.get_by_role("slider").first.wait_for(timeout=60_000)
        assert _wait_until(lambda: len(explorer.server.get_clients()) >= 2)
        browser.close()
