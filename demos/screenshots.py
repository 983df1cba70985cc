"""README screenshots: headless Chromium (Debian's, software WebGL) on the viser explorer
and on rerun's web viewer, both serving the `svs demo` outputs on 127.0.0.1.

Usage: python demos/screenshots.py [--out docs/images] [--checkpoint NAME|DIR] [--real DIR] [--fake]
(--checkpoint: the model to show, default the shipped one; --real: a KITTI 2015 frame folder
with image_2.png, image_3.png and disp_occ_0.png, shown first when it exists, default
../shared/data/real/kitti2015/000000_10; --fake: the tests' stand-in pipeline, when the
networks are not importable). Each PNG is downscaled until it is under 300 KB.
"""

from __future__ import annotations

import contextlib
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
import typer

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist", "--no-sandbox"]
MAX_BYTES = 300_000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def save_small_png(png: bytes, path: Path) -> None:
    """Write ``png`` to ``path``, halving the resolution step by step until < MAX_BYTES."""
    from svs_model.io_utils import atomic_path

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    while True:
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if ok and (buf.size < MAX_BYTES or img.shape[1] < 400):
            break
        img = cv2.resize(img, (int(img.shape[1] * 0.8), int(img.shape[0] * 0.8)), interpolation=cv2.INTER_AREA)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    print(f"wrote {path} ({buf.size / 1e3:.0f} KB, {img.shape[1]}x{img.shape[0]})")


REAL_FRAME = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "kitti2015" / "000000_10"


def real_frame_result(folder: Path, pipeline):
    """The KITTI 2015 frame in ``folder`` (left, right, GT disparity) through every method,
    or None when the folder is absent."""
    from svs_viz.frames import CameraSpec, FrameSource, compute_methods, load_frame

    left = folder / "image_2.png"
    if not left.is_file():
        return None
    right, gt = folder / "image_3.png", folder / "disp_occ_0.png"
    source = FrameSource(left, right if right.is_file() else None, gt if gt.is_file() else None)
    frame = load_frame(source, CameraSpec())
    frame.name = f"kitti2015_{folder.name}"
    return compute_methods(pipeline, frame)


def main(out: Annotated[Path, typer.Option()] = Path("docs/images"),
         checkpoint: Annotated[str | None, typer.Option(help="Checkpoint to show (default: shipped).")] = None,
         real: Annotated[Path, typer.Option(help="KITTI 2015 frame folder shown first.")] = REAL_FRAME,
         fake: Annotated[bool, typer.Option()] = False) -> None:
    from playwright.sync_api import sync_playwright

    from svs_viz.demo import run_demo
    from svs_viz.explorer import ExplorerApp, ModelChoice, start_server
    from svs_viz.frames import open_pipeline
    from svs_viz.rerun_log import serve_rrd, stop_server

    if fake:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from viz_fakes import FakePipeline

        pipeline = FakePipeline()
    else:
        pipeline = open_pipeline(checkpoint)
    work = Path(tempfile.mkdtemp(prefix="svs-shots-"))
    outputs = run_demo(work, pipeline=pipeline)
    res = list(outputs.results)
    first = real_frame_result(real, pipeline)
    if first is not None:
        print(f"showing the real frame {real} first")
        res.insert(0, first)
    server = start_server("127.0.0.1", free_port())
    from svs_model.config import DEFAULT_CHECKPOINT

    name = checkpoint or ("fake" if fake else DEFAULT_CHECKPOINT)
    app = ExplorerApp(server, lambda i: res[i].frame, [r.frame.name for r in res],
                      ModelChoice(name, pipeline), out_dir=work, seed_results=dict(enumerate(res)))
    web_port, grpc_port = free_port(), free_port()
    proc = serve_rrd(outputs.rrd, "127.0.0.1", web_port, grpc_port, wait=False)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(f"http://127.0.0.1:{server.get_port()}/")
            page.get_by_role("slider").first.wait_for(timeout=180_000)
            while not app.sessions:
                time.sleep(0.2)
            s = next(iter(app.sessions.values()))
            if s.visible_points == 0 and "ground truth" in s.ui.frame.method.options:
                print("note: the SVS cloud is empty (untrained weights?); showing the ground-truth cloud")
                s.ui.frame.method.value = "ground truth"
            s.ui.view.depth_cap.value = 50.0
            h, w = res[0].frame.image.shape[:2]
            s.select_pixel(int(w * 0.6), int(h * 0.75))
            s.set_view("home")
            page.wait_for_timeout(8000)
            close = page.locator(".mantine-Notification-closeButton")   # "software WebGL" toast
            for i in range(close.count()):
                # a loaded machine may not settle the toast's animation: the shot is still taken
                with contextlib.suppress(Exception):
                    close.nth(i).click(force=True, timeout=10_000)
            page.wait_for_timeout(1000)
            save_small_png(page.screenshot(timeout=180_000), out / "viser_explorer.png")
            page = browser.new_page(viewport={"width": 1400, "height": 860})
            page.goto(f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy")
            page.wait_for_timeout(25_000)   # wasm viewer download + compile + data
            save_small_png(page.screenshot(timeout=180_000), out / "rerun_viewer.png")
            browser.close()
    finally:
        stop_server(proc)
        server.stop()
        time.sleep(0.2)


if __name__ == "__main__":
    typer.run(main)
