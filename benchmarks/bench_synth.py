"""Render time of one SVS-Synth stereo pair on ONE core (median over scenes).

    .venv/bin/python benchmarks/bench_synth.py [--repeats 7]

Prints the median milliseconds per pair (wall and process CPU time) at 640x192 and 1242x375 (default options: all
imperfections and the LiDAR sweep on), plus the training path (640x192, no LiDAR) and the
flying mode.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402

from svs_model.synth.scene import SynthOptions, render_scene  # noqa: E402


def median_ms(width: int, height: int, mode: str, options: SynthOptions,
              repeats: int) -> tuple[float, float]:
    """(wall, CPU) median milliseconds; CPU time is what the pair costs when the machine
    is shared (wall time then includes waiting for the core)."""
    render_scene(1000, width, height, mode, options)  # warm-up (imports, noise table)
    wall, cpu = [], []
    for seed in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        render_scene(seed, width, height, mode, options)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1000 * statistics.median(wall), 1000 * statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cases = [
        ("driving 640x192", 640, 192, "driving", SynthOptions()),
        ("driving 1242x375", 1242, 375, "driving", SynthOptions()),
        ("driving 640x192 no LiDAR (training)", 640, 192, "driving", SynthOptions(lidar=False)),
        ("flying 640x192 no LiDAR", 640, 192, "flying", SynthOptions(lidar=False)),
    ]
    for name, w, h, mode, opts in cases:
        wall, cpu = median_ms(w, h, mode, opts, args.repeats)
        print(f"{name:38s} median {wall:7.1f} ms per pair (wall), {cpu:7.1f} ms (CPU)")


if __name__ == "__main__":
    main()
