"""Benchmark the networks against OpenCV's block matchers, in one process.

    python benchmarks/bench_models.py [--repeats 10] [--threads 2] [--skip-paper]
                                      [--backends onnxruntime,openvino]

For each preset (tiny, paper): the VSN at its size, the SMN at 2x that size, and the whole
pipeline (``SVSPipeline.predict``: resizing, both networks, the protocol's post-processing)
on a frame of the SMN's size and on a 1242x375 KITTI-sized frame; each in float32 and in
bfloat16 (``precision="bf16"``). OpenCV StereoBM / StereoSGBM (numDisparities 64 = the tiny
VSN's 33 disparities at 320 px scaled to 640, blockSize 5, default and 3-way modes) run on
a pair of the tiny SMN's size (640x192), and as `svs eval` runs them on the 1242x375 frame.
Calls are interleaved round by round so that a busy machine slows every row alike; times
are medians (min beside). Prints a markdown table with parameters, GFLOP (torch's
FlopCounterMode: convolutions and matrix products), peak allocator memory and the ratio to
SGBM. The ``--backends`` rows run the same pipeline (same weights, same pre- and
post-processing) with the networks as one exported ONNX graph in ONNX Runtime / OpenVINO
(float32; exported into the cache on first use, ``svs_model.runtime``); the lines after the
table compare the fastest row of each kind with the issue-14 targets.

On a shared machine set ``OMP_WAIT_POLICY=PASSIVE``: with busy-waiting OpenMP threads that
get preempted, multi-threaded torch runs several times slower than single-threaded.
"""

from __future__ import annotations

import argparse
import platform
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import MEMORY_METHOD, interleaved, mib, peak_memory_bytes  # noqa: E402

from svs_model.camera import KITTI_SIZE_WH  # noqa: E402
from svs_model.config import get_preset  # noqa: E402
from svs_model.networks import SVSNet  # noqa: E402
from svs_model.pipeline import PRECISIONS, SVSPipeline  # noqa: E402
from svs_model.runtime.backends import installed_runtimes  # noqa: E402

FRAME_WH = KITTI_SIZE_WH


def textured_pair(
    width: int, height: int, shift_px: int = 8, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A blurred-noise RGB pair, the right view shifted by ``shift_px`` (uint8, H x W x 3)."""
    import cv2

    rng = np.random.default_rng(seed)
    left = cv2.GaussianBlur(
        rng.integers(0, 256, (height, width + shift_px, 3), np.uint8), (3, 3), 0
    )
    return np.ascontiguousarray(left[:, shift_px:]), np.ascontiguousarray(left[:, :width])


def gflop(fn: Callable[[], object]) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops() / 1e9


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())



def model_rows(preset: str, backends: tuple[str, ...] = (),
               precisions: tuple[str, ...] = tuple(PRECISIONS)) -> tuple[dict, dict]:
    """(callables, info) for one preset: VSN / SMN / pipeline in fp32 and in bf16 (weights
    cast by ``cast_network``, as ``load_pipeline(precision="bf16")`` does), and, for the
    tiny preset, both networks on a 64x32 VSN input, where the arithmetic is negligible
    and what is left is the per-operator cost of eager PyTorch."""
    torch.manual_seed(0)
    cfg = get_preset(preset)
    base = SVSNet(cfg).eval().to(memory_format=torch.channels_last)
    (w, h), (sw, sh) = cfg.vsn_size_wh, cfg.smn_size_wh
    cl = torch.channels_last
    left_vsn = torch.rand(1, 3, h, w).contiguous(memory_format=cl)
    left_smn = torch.rand(1, 3, sh, sw).contiguous(memory_format=cl)
    right_smn = torch.rand(1, 3, sh, sw).contiguous(memory_format=cl)
    small_vsn = torch.rand(1, 3, 32, 64).contiguous(memory_format=cl)
    small_smn = torch.rand(1, 3, 64, 128).contiguous(memory_format=cl)
    frame = textured_pair(*FRAME_WH)[0]
    same_size_frame = textured_pair(sw, sh)[0]
    fns, info = {}, {}
    for precision in precisions:
        pipe = SVSPipeline(model=base, config=cfg, info={}, device=torch.device("cpu"),
                           precision=precision)
        model = pipe.model  # cast copy for bf16

        def run(f):
            def call():
                with torch.inference_mode():
                    return f()

            return call

        def both(m=model, lv=small_vsn, ls=small_smn):
            return m.match(ls, m.upsample(m.synthesize(lv)["right"]))

        rows = {
            f"{preset} VSN {w}x{h}": (run(lambda m=model: m.synthesize(left_vsn)), model.vsn),
            f"{preset} SMN {sw}x{sh}": (run(lambda m=model: m.match(left_smn, right_smn)), model.smn),
            f"{preset} pipeline ({sw}x{sh} in)": (lambda p=pipe: p.predict(same_size_frame), model),
            f"{preset} pipeline ({FRAME_WH[0]}x{FRAME_WH[1]} in)": (lambda p=pipe: p.predict(frame), model),
        }
        if preset == "tiny":
            rows[f"{preset} VSN + SMN at 64x32 (per-op floor)"] = (run(both), model)
        for name, (fn, module) in rows.items():
            key = f"{name} {precision}"
            fns[key] = fn
            measured = precision == "fp32" and "floor" not in name
            info[key] = {
                "params": n_params(module),
                "gflop": gflop(fn) if measured else None,
                "peak": mib(peak_memory_bytes(fn)) if measured else None,
            }
    for backend in backends:
        pipe = SVSPipeline(model=base, config=cfg, info={}, device=torch.device("cpu"), backend=backend)
        for size, frm in ((f"{sw}x{sh}", same_size_frame), (f"{FRAME_WH[0]}x{FRAME_WH[1]}", frame)):
            key = f"{preset} pipeline ({size} in) {backend} fp32"
            fns[key] = lambda p=pipe, f=frm: p.predict(f)
            info[key] = {"params": n_params(base)}
    return fns, info


def opencv_rows(width: int, height: int) -> dict[str, Callable[[], object]]:
    import cv2

    left, right = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in textured_pair(width, height))
    p1, p2 = 8 * 25, 32 * 25
    sgbm = cv2.StereoSGBM_create(0, 64, 5, P1=p1, P2=p2)
    sgbm3 = cv2.StereoSGBM_create(0, 64, 5, P1=p1, P2=p2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    bm = cv2.StereoBM_create(64, 15)
    return {
        f"OpenCV StereoSGBM {width}x{height}": lambda: sgbm.compute(left, right),
        f"OpenCV StereoSGBM 3-way {width}x{height}": lambda: sgbm3.compute(left, right),
        f"OpenCV StereoBM {width}x{height}": lambda: bm.compute(left, right),
    }


def full_frame_rows(width: int, height: int) -> dict[str, Callable[[], object]]:
    """The baselines as `svs eval` runs them on the frame the pipeline itself is given
    (numDisparities scaled with the width: 160 at 1242)."""
    from svs_model.eval.baselines import opencv_disparity

    left, right = textured_pair(width, height)
    return {f"svs eval's {m.upper()} on the {width}x{height} frame": (lambda m=m: opencv_disparity(left, right, m))
            for m in ("sgbm", "bm")}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--paper-repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--skip-paper", action="store_true", help="skip the (slow, ~330M-parameter) paper preset"
    )
    parser.add_argument(
        "--presets", default="tiny,mobile", help="the small presets to time (comma-separated)"
    )
    parser.add_argument(
        "--backends", default=",".join(installed_runtimes()),
        help="ONNX backends to time beside torch, comma-separated (default: those installed; '' = none)",
    )
    parser.add_argument(
        "--precisions", default=",".join(PRECISIONS),
        help="torch precisions to time, comma-separated (bf16 is slow on CPUs without AMX / AVX512-BF16)",
    )
    args = parser.parse_args()
    backends = tuple(b for b in args.backends.split(",") if b)
    precisions = tuple(p for p in args.precisions.split(",") if p)
    import cv2

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    sw, sh = get_preset("tiny").smn_size_wh
    cv_fns = {**opencv_rows(sw, sh), **full_frame_rows(*KITTI_SIZE_WH)}
    small_fns, info = {}, {}
    for preset in (p for p in args.presets.split(",") if p):
        fns, preset_info = model_rows(preset, backends, precisions)
        small_fns.update(fns)
        info.update(preset_info)
    times = interleaved({**cv_fns, **small_fns}, args.repeats)
    if not args.skip_paper:
        paper_fns, paper_info = model_rows("paper", backends, precisions)
        info.update(paper_info)
        # the paper rows take seconds each: fewer rounds, SGBM re-timed alongside
        paper_times = interleaved({**cv_fns, **paper_fns}, args.paper_repeats)
        times.update({k: v for k, v in paper_times.items() if k in paper_fns})
    sgbm = times[f"OpenCV StereoSGBM {sw}x{sh}"][0]
    sgbm3 = times[f"OpenCV StereoSGBM 3-way {sw}x{sh}"][0]

    print(
        f"torch {torch.__version__}, opencv {cv2.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} threads; {args.repeats} interleaved rounds (paper {args.paper_repeats}); "
        f"memory: {MEMORY_METHOD}\n"
    )
    print("| what | params | GFLOP | median ms | min ms | peak MiB | / SGBM | / SGBM 3-way |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, (med, lo) in times.items():
        row = info.get(name, {})
        params = f"{row['params'] / 1e6:.2f}M" if row.get("params") else "-"
        flops = f"{row['gflop']:.2f}" if row.get("gflop") is not None else "-"
        peak = f"{row['peak']:.0f}" if row.get("peak") is not None else "-"
        print(
            f"| {name} | {params} | {flops} | {med:.1f} | {lo:.1f} | {peak} | {med / sgbm:.2f} | {med / sgbm3:.2f} |"
        )
    print_targets(times, sw, sh)


def print_targets(times: dict[str, tuple[float, float]], sw: int, sh: int) -> None:
    """The issue-14 targets against the fastest pipeline row (any backend / precision)."""

    def fastest(prefix: str) -> tuple[str, float] | None:
        rows = [(k, v[0]) for k, v in times.items() if k.startswith(prefix)]
        return min(rows, key=lambda r: r[1]) if rows else None

    frame = f"{FRAME_WH[0]}x{FRAME_WH[1]}"
    sgbm, eval_sgbm = times[f"OpenCV StereoSGBM {sw}x{sh}"][0], times[f"svs eval's SGBM on the {frame} frame"][0]
    for preset in ("mobile", "mobile2"):  # issues 19 / 25: the real-photo default within 2x SGBM at 640x192
        mobile = fastest(f"{preset} pipeline ({sw}x{sh} in)")
        if mobile is not None:
            print(f"\n{preset}: {mobile[0]} = {mobile[1] / sgbm:.2f} x SGBM {sw}x{sh} (target <= 2.00): "
                  f"{'met' if mobile[1] <= 2 * sgbm else 'missed'}")
    print("\ntargets (issue 14; the fastest row of each kind):")
    checks = [
        (fastest(f"tiny pipeline ({sw}x{sh} in)"), sgbm, 0.5, f"x SGBM {sw}x{sh}"),
        (fastest(f"tiny pipeline ({frame} in)"), eval_sgbm, 0.15, f"x svs eval's SGBM on {frame}"),
        (fastest(f"paper pipeline ({frame} in)"), 1000.0, 0.25, "s"),
    ]
    for row, unit_ms, target, what in checks:
        if row is None:
            continue
        name, ms = row
        value = ms / unit_ms
        print(f"- {name}: {value:.2f} {what} (target <= {target}): {'met' if value <= target else 'NOT met'}")


if __name__ == "__main__":
    main()
