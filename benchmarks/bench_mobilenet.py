"""Forward time of the MobileNetV2 encoder against the tiny preset's VGG encoder.

    python benchmarks/bench_mobilenet.py [--repeats 15] [--threads 1] [--weights FILE]

Both encoders (``MobileNetV2Encoder``, all five taps; ``VGG16Features`` with the tiny
widths 8/16/32/48/64, all five pools) run on a (1, 3, H, W) input at 320x96 and 640x192,
in one process, on ``--threads`` threads: float32 and bfloat16 autocast, in both memory
formats, under ``torch.inference_mode``; plus a float32 forward + backward (what a training
step pays). The MobileNetV2 weights are the ImageNet ones when the TFLite file is found
(trained weights, no denormal surprises), random otherwise; they do not change the
arithmetic. Calls are interleaved round by round so that a busy machine slows every row
alike; times are medians (min beside). Prints a markdown table with parameters, GFLOP
(torch's FlopCounterMode) and the MobileNet / VGG ratio.
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import sys
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import interleaved  # noqa: E402

from svs_model.config import get_preset  # noqa: E402
from svs_model.networks.mobilenet import MobileNetV2Encoder  # noqa: E402
from svs_model.networks.tflite_weights import load_imagenet_encoder  # noqa: E402
from svs_model.networks.vgg import VGG16Features  # noqa: E402

DEFAULT_WEIGHTS = (Path(__file__).resolve().parents[2] / "shared" / "weights"
                   / "mobilenet_v2_imagenet" / "tf2_mobilenet_v2_1.0_224_ptq.tflite")
SIZES_WH = ((320, 96), (640, 192))


def gflop(fn: Callable[[], object]) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops() / 1e9



def forward(net: torch.nn.Module, x: torch.Tensor, bf16: bool) -> Callable[[], object]:
    def run() -> object:
        amp = (torch.autocast("cpu", dtype=torch.bfloat16) if bf16
               else contextlib.nullcontext())
        with torch.inference_mode(), amp:
            return net(x)
    return run


def train_step(net: torch.nn.Module, x: torch.Tensor) -> Callable[[], object]:
    def run() -> object:
        net.zero_grad(set_to_none=True)
        loss = sum(t.float().square().mean() for t in net(x))
        loss.backward()
        return loss
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS,
                        help="MobileNetV2 TFLite file (random weights when absent)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    mobile = MobileNetV2Encoder().eval()
    source = "random"
    if args.weights.is_file():
        load_imagenet_encoder(mobile, args.weights)
        source = f"ImageNet ({args.weights.name})"
    vgg = VGG16Features(get_preset("tiny").vsn.vgg_channels).eval()
    nets = {"mobilenet": mobile, "vgg_tiny": vgg}
    cl = torch.channels_last

    fns: dict[str, Callable[[], object]] = {}
    flops: dict[tuple[str, tuple[int, int]], float] = {}
    for w, h in SIZES_WH:
        x = torch.rand(1, 3, h, w) * 2 - 1
        for name, net in nets.items():
            flops[name, (w, h)] = gflop(forward(net, x, False))
            for fmt in ("contiguous", "channels_last"):
                net_f = net.to(memory_format=cl) if fmt == "channels_last" else net
                x_f = x.contiguous(memory_format=cl) if fmt == "channels_last" else x
                for prec in ("fp32", "bf16-autocast"):
                    fns[f"{name}|{w}x{h}|{prec}|{fmt}"] = forward(net_f, x_f, prec != "fp32")
            net.to(memory_format=torch.contiguous_format)
            train_net = type(net)() if name == "mobilenet" else VGG16Features(
                get_preset("tiny").vsn.vgg_channels)
            train_net.load_state_dict(net.state_dict())
            fns[f"{name}|{w}x{h}|fp32 fwd+bwd|contiguous"] = train_step(train_net.train(), x)
    times = interleaved(fns, args.repeats)

    params = {k: sum(p.numel() for p in n.parameters()) for k, n in nets.items()}
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"{args.threads} thread(s), {args.repeats} repeats; MobileNetV2 weights: {source}")
    print(f"parameters: MobileNetV2 encoder {params['mobilenet'] / 1e6:.2f} M, "
          f"tiny VGG {params['vgg_tiny'] / 1e6:.3f} M")
    print()
    print("| input | precision | memory format | forward GFLOP MobileNet / VGG | MobileNet ms | "
          "VGG-tiny ms | ratio |")
    print("|---|---|---|---|---|---|---|")
    for key in fns:
        name, size, prec, fmt = key.split("|")
        if name != "mobilenet":
            continue
        wh = tuple(int(v) for v in size.split("x"))
        m_med, m_min = times[key]
        v_med, v_min = times[key.replace("mobilenet", "vgg_tiny", 1)]
        print(f"| {size} | {prec} | {fmt} | {flops['mobilenet', wh]:.2f} / "
              f"{flops['vgg_tiny', wh]:.2f} | {m_med:.1f} (min {m_min:.1f}) | "
              f"{v_med:.1f} (min {v_min:.1f}) | {m_med / v_med:.1f}x |")


if __name__ == "__main__":
    main()
