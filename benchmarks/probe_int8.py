"""Probe: is 8-bit quantisation a way to the issue-14 speed targets? One process, ratios.

    python benchmarks/probe_int8.py [--repeats 15] [--threads 2] [--checkpoint tiny-e2e]

Exports the tiny pipeline's SVS graph (the ONNX cache of ``--backend``), quantises its
convolutions to int8 with ONNX Runtime's static quantiser (QDQ format, per-channel int8
weights, uint8 activations calibrated on 8 SVS-Synth driving frames; selection,
correlation and softmax stay float32), and times the graph alone (no pre/post-processing)
in ONNX Runtime and OpenVINO, float32, OpenVINO bfloat16 and int8, interleaved round by
round with OpenCV SGBM on a 640x192 pair. Prints each row's median ms, its ratio to SGBM
and its error against the float32 graph (mean |d - d_fp32| / mean d_fp32 on a held-out
frame). Neither int8 nor bf16 is offered by ``--backend``: this script is the evidence.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from svs_model.pipeline import load_pipeline
from svs_model.runtime.backends import OnnxSession
from svs_model.synth.scene import TEST_SEED_OFFSET, render_scene


def graph_feeds(left_rgb: np.ndarray, vsn_wh: tuple[int, int]) -> dict[str, np.ndarray]:
    """The SVS graph's inputs for one (H, W, 3) uint8 frame of the SMN's size."""
    def nchw(img: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(img.astype(np.float32).transpose(2, 0, 1)[None] / 255.0)

    small = cv2.resize(left_rgb, vsn_wh, interpolation=cv2.INTER_AREA)
    return {"left_vsn": nchw(small), "left_smn": nchw(left_rgb)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--checkpoint", default="tiny-e2e")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    pipe = load_pipeline(args.checkpoint, backend="onnxruntime")
    fp32_path = pipe.runner.session("svs").path  # exported into the cache on first use
    vsn_wh, (w, h) = pipe.model.cfg.vsn_size_wh, pipe.model.cfg.smn_size_wh
    calib = [graph_feeds(render_scene(s, width=w, height=h, mode="driving").left, vsn_wh) for s in range(8)]
    test = render_scene(TEST_SEED_OFFSET, width=w, height=h, mode="driving")
    feeds = graph_feeds(test.left, vsn_wh)

    class Frames(CalibrationDataReader):
        def __init__(self) -> None:
            self.frames = iter(calib)

        def get_next(self) -> dict | None:
            return next(self.frames, None)

    with tempfile.TemporaryDirectory() as tmp:
        int8_path = Path(tmp) / "int8.onnx"
        quantize_static(str(fp32_path), str(int8_path), Frames(), quant_format=QuantFormat.QDQ,
                        op_types_to_quantize=["Conv"], per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
        rows = {
            "onnxruntime fp32": OnnxSession(fp32_path, "onnxruntime", threads=args.threads),
            "openvino fp32": OnnxSession(fp32_path, "openvino", threads=args.threads),
            "openvino bf16": OnnxSession(fp32_path, "openvino", threads=args.threads, precision="bf16"),
            "onnxruntime int8": OnnxSession(int8_path, "onnxruntime", threads=args.threads),
            "openvino int8": OnnxSession(int8_path, "openvino", threads=args.threads),
        }
        reference = rows["onnxruntime fp32"].run(feeds)["disparity"]
        error = {k: float(np.abs(s.run(feeds)["disparity"] - reference).mean() / reference.mean())
                 for k, s in rows.items()}
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=5)
        left_bgr, right_bgr = test.left[..., ::-1].copy(), test.right[..., ::-1].copy()
        times: dict[str, list[float]] = {k: [] for k in [*rows, "sgbm"]}
        for _ in range(args.repeats):  # interleaved: a busy machine slows every row alike
            for k, s in rows.items():
                t = time.perf_counter()
                s.run(feeds)
                times[k].append(time.perf_counter() - t)
            t = time.perf_counter()
            sgbm.compute(left_bgr, right_bgr)
            times["sgbm"].append(time.perf_counter() - t)
    med = {k: 1000 * float(np.median(v)) for k, v in times.items()}
    print(f"{args.checkpoint} graph at {w}x{h} (VSN {vsn_wh[0]}x{vsn_wh[1]}), {args.threads} threads, "
          f"{args.repeats} interleaved rounds")
    print("| graph | median ms | / SGBM 640x192 | error vs fp32 |\n|---|---:|---:|---:|")
    print(f"| OpenCV SGBM | {med['sgbm']:.1f} | 1.00 | - |")
    for k in rows:
        print(f"| {k} | {med[k]:.1f} | {med[k] / med['sgbm']:.2f} | {100 * error[k]:.2f} % |")


if __name__ == "__main__":
    main()
