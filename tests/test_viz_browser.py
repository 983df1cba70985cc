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
    app = Explorer(server, lambda i: res, 1, out_dir=tmp_path_factory.mktemp("out"))
    yield app
    server.stop()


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
        sliders.nth(0).focus()
        for _ in range(8):
            page.keyboard.press("ArrowRight")
        assert _wait_until(lambda: explorer.channel.value == channel0 + 8)
        page.wait_for_timeout(1500)
        after_channel = _shot(page)
        assert np.abs(after_channel.astype(int) - before.astype(int)).sum() > 0

        points0 = explorer.visible_points
        sliders.nth(1).focus()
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
