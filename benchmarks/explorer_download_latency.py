"""Where a download's time goes in the explorer: click -> server callback -> file in the
browser, for a fake-model explorer (no network weights) in this process, driven by
Playwright on Debian's chromium (software WebGL), 1280x720; and the same for a bare viser
page with one button.

    .venv/bin/python benchmarks/explorer_download_latency.py [max_points ...]

Prints one line per click; the numbers in docs/explorer.md come from it."""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

ARGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist", "--no-sandbox"]
LABEL = "camera intrinsics (JSON, beside the above)"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def frames_per_second(page) -> float:
    n = page.evaluate("""() => new Promise(res => { let f = 0; const t0 = performance.now();
        function tick() { f++; if (performance.now() - t0 < 3000) requestAnimationFrame(tick); else res(f); }
        requestAnimationFrame(tick); })""")
    return n / 3.0


def explorer(p, max_points: int) -> None:
    from viz_fakes import FakePipeline, textured_image

    from svs_model.camera import kitti_default_camera
    from svs_viz.explorer import ExplorerApp, ModelChoice, start_server
    from svs_viz.explorer import callbacks as cbm
    from svs_viz.frames import Frame

    marks: dict[str, float] = {}
    inner = cbm.Callbacks.on_download

    def on_download(self, kind, event):
        marks["callback"] = time.time()
        out = inner(self, kind, event)
        marks["sent"] = time.time()
        return out

    cbm.Callbacks.on_download = on_download
    port = _port()
    server = start_server("127.0.0.1", port)
    frame = Frame("street", textured_image(375, 1242), kitti_default_camera(1242, 375))
    ExplorerApp(server, lambda i: frame, ["street"], ModelChoice("fake", FakePipeline((320, 96), 33)),
                examples=False, max_points=max_points)
    b = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
    page = b.new_context(viewport={"width": 1280, "height": 720}, accept_downloads=True).new_page()
    page.goto(f"http://127.0.0.1:{port}/")
    page.get_by_text("ground plane").first.wait_for(timeout=300_000)
    page.get_by_role("tab", name="Download").first.click()
    page.wait_for_timeout(1500)
    print(f"explorer, {max_points} points: {frames_per_second(page):.1f} frames/s")
    for _ in range(3):
        t0 = time.time()
        with page.expect_download(timeout=120_000):
            page.get_by_role("button", name=LABEL).first.click()
        t1 = time.time()
        print(f"  click->callback {marks['callback'] - t0:.2f} s, server {marks['sent'] - marks['callback']:.3f} s, "
              f"sent->file {t1 - marks['sent']:.2f} s, total {t1 - t0:.2f} s")
    b.close()
    server.stop()
    cbm.Callbacks.on_download = inner


def bare(p) -> None:
    import viser

    port = _port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    marks: dict[str, float] = {}

    def connect(client):
        button = client.gui.add_button("go")

        @button.on_click
        def _(_event):
            marks["callback"] = time.time()
            client.send_file_download("x.json", b"{}", save_immediately=True)

    server.on_client_connect(connect)
    b = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
    page = b.new_context(viewport={"width": 1280, "height": 720}, accept_downloads=True).new_page()
    page.goto(f"http://127.0.0.1:{port}/")
    page.get_by_role("button", name="go").wait_for(timeout=60_000)
    page.wait_for_timeout(1500)
    print("bare viser page, one button:")
    for _ in range(3):
        t0 = time.time()
        with page.expect_download(timeout=60_000):
            page.get_by_role("button", name="go").click()
        print(f"  click->callback {marks['callback'] - t0:.2f} s, total {time.time() - t0:.2f} s")
    b.close()
    server.stop()


if __name__ == "__main__":
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        bare(pw)
        for n in [int(a) for a in sys.argv[1:]] or [1000, 150_000]:
            explorer(pw, n)
    print(f"load average: {Path('/proc/loadavg').read_text().split()[0]}")
