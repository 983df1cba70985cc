"""Explorer timings: rerun logging of one 640x192 frame with all layers (target < 150 ms)
and a viser slider change, server side (target < 100 ms). Prints ms and ratio to target.

Uses the real pipeline's Prediction when the networks import, else the tests' fake
(the timings here do not include the network forward)."""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from viz_fakes import FakePipeline, textured_image  # noqa: E402

from svs_model.camera import KITTI_SIZE_WH, kitti_default_camera  # noqa: E402
from svs_viz.frames import GROUND_TRUTH, SVS, Frame, compute_methods  # noqa: E402


def _pipeline():
    try:
        import torch

        torch.set_num_threads(1)
        from svs_model import load_pipeline

        return load_pipeline(preset="paper"), "real pipeline (paper preset, D=65)"
    except Exception as e:  # noqa: BLE001 - a benchmark falls back to the fake
        return FakePipeline((640, 192), 65), f"fake pipeline D=65 ({type(e).__name__})"


def _ms(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def main() -> None:
    pipe, what = _pipeline()
    img = textured_image(192, 640)
    gt = np.random.default_rng(0).uniform(2, 60, (192, 640)).astype(np.float32)
    frame = Frame(
        "bench",
        img,
        kitti_default_camera(640, 192),
        right=np.roll(img, -4, axis=1),
        gt_disparity_px=gt,
        gt_valid=gt > 0,
    )
    res = compute_methods(pipe, frame)
    print(f"input 640x192, {what}; methods: {', '.join(res.methods)}")

    from svs_viz import rerun_log as rl

    with tempfile.TemporaryDirectory() as d:
        rec = rl.new_recording()
        rec.save(Path(d) / "bench.rrd")
        rl._log_static(rec)
        i = [0]

        def log_one():
            res._cache.clear()  # entropy/argmax recomputed as for a new frame
            rl.log_frame(rec, i[0], res, rl.LogSettings())
            i[0] += 1

        times = _ms(log_one, 8)[1:]
        rec.flush()
        rec.disconnect()
        size = (Path(d) / "bench.rrd").stat().st_size / i[0] / 1e6
    med = statistics.median(times)
    print(
        f"rerun log_frame (all layers, GT metrics): median {med:.1f} ms, min {min(times):.1f} ms "
        f"-> {med / 150:.2f} x the 150 ms target; {size:.1f} MB per frame in the .rrd"
    )

    import socket

    from svs_viz.explorer import Explorer, start_server

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = start_server("127.0.0.1", port)
    app = Explorer(server, lambda _: res, 1)
    ch = iter(range(1, 10_000))
    slider = _ms(lambda: setattr(app.channel, "value", next(ch) % 65), 20)[1:]
    caps = iter([10.0, 20.0, 40.0, 80.0] * 10)
    cap = _ms(lambda: setattr(app.depth_cap, "value", next(caps)), 16)[1:]
    app.method.value = GROUND_TRUTH if GROUND_TRUTH in res.methods else SVS
    meth = _ms(
        lambda: setattr(app.method, "value", SVS if app.method.value != SVS else GROUND_TRUTH), 6
    )[1:]
    server.stop()
    edges = iter([0.5, 1.0, 2.0, 0.0] * 10)
    edge = _ms(lambda: setattr(app.edge, "value", next(edges)), 16)[1:]
    ents = iter([1.0, 2.0, 3.0, float(app.max_entropy.max)] * 10)
    ent = _ms(lambda: setattr(app.max_entropy, "value", next(ents)), 16)[1:]
    wipes = iter(np.linspace(0.1, 0.9, 40))
    wipe_ms = _ms(lambda: setattr(app.compare_pos, "value", float(next(wipes))), 16)[1:]
    px = iter(range(20, 600, 13))
    pick = _ms(lambda: app.select_pixel(next(px), 100), 12)[1:]
    for name, t in (
        ("channel slider (P_d panel)", slider),
        ("depth-cap slider (cloud + depth panel)", cap),
        ("flying-pixel slider (cloud)", edge),
        ("entropy slider (cloud)", ent),
        ("compare wipe slider", wipe_ms),
        ("pixel pick (P(d), table, marker, cross-hairs)", pick),
        ("method dropdown (panels + cloud)", meth),
    ):
        med = statistics.median(t)
        print(f"viser {name}: median {med:.1f} ms -> {med / 100:.2f} x the 100 ms target")
    print(
        f"cloud sent: {app.visible_points} points as float16 positions + uint8 colours "
        f"({app.visible_points * 9 / 1e6:.2f} MB)"
    )
    bench_upload()


def bench_upload() -> None:
    """A KITTI-sized (1242x375) PNG uploaded to the page with the shipped tiny model: decode,
    predict, panels, cloud (target < 2 s on 2 cores)."""
    import socket

    import cv2

    from svs_viz.explorer import Explorer, start_server

    try:
        import torch

        torch.set_num_threads(2)
        from svs_model import load_pipeline

        pipe, what = load_pipeline(), "shipped tiny pipeline, 2 threads"
    except Exception as e:  # noqa: BLE001 - a benchmark falls back to the fake
        pipe, what = FakePipeline((320, 96), 33), f"fake pipeline ({type(e).__name__})"
    img = textured_image(KITTI_SIZE_WH[1], KITTI_SIZE_WH[0])
    frame = Frame("first", img, kitti_default_camera())
    first = compute_methods(pipe, frame)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = start_server("127.0.0.1", port)
    app = Explorer(server, lambda _: first, 1, pipeline=pipe)
    pngs = [cv2.imencode(".png", textured_image(KITTI_SIZE_WH[1], KITTI_SIZE_WH[0], seed=k)[:, :, ::-1])[1].tobytes()
            for k in range(6)]
    it = iter(pngs)
    times = _ms(lambda: app.add_upload("kitti.png", next(it)), 6)[1:]
    server.stop()
    med = statistics.median(times)
    print(f"viser upload of a 1242x375 PNG ({what}): median {med:.0f} ms -> "
          f"{med / 2000:.2f} x the 2 s target")


if __name__ == "__main__":
    main()
