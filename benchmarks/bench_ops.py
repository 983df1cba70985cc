"""Benchmark the custom ops against their plain references, in one process.

    python benchmarks/bench_ops.py [--repeats 10] [--threads 2]

Sizes are the ones the networks use: the selection layer at D = 65 over a 192 x 640
image (B = 1, C = 3) and the correlation over C = 256, 48 x 96 features (DispNetC conv2
output for a 384 x 192 input), 81 displacements. Prints a markdown table; times are
median (min) ms; ratios are min time(implementation) / min time(ours), so > 1 means ours
is faster (min, because the CPU may be shared and the min is least disturbed).
Forward times run under ``torch.no_grad()``; forward+backward backpropagates a sum.
"""

from __future__ import annotations

import argparse
import platform
import sys
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import MEMORY_METHOD, Timing, mib, peak_memory_bytes, time_call  # noqa: E402

from svs_model.ops import correlation1d, selection  # noqa: E402
from svs_model.ops import reference as ref  # noqa: E402

OpFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _measure(fn: OpFn, a: torch.Tensor, b: torch.Tensor, repeats: int) -> dict[str, Timing | int]:
    """Forward (no grad) and forward+backward timings, and fwd+bwd peak bytes."""

    def forward() -> None:
        with torch.no_grad():
            fn(a, b)

    def forward_backward() -> None:
        fn(a, b).sum().backward()
        a.grad = b.grad = None

    return {
        "fwd": time_call(forward, repeats),
        "fwdbwd": time_call(forward_backward, repeats),
        "peak": peak_memory_bytes(forward_backward),
    }


def _rows(op: str, results: dict[str, dict], unit_bytes: float, unit: str) -> list[str]:
    """Markdown rows; ratios use the min times (least disturbed by other processes)."""
    ours = results["ours"]
    lines = []
    for name, r in results.items():
        fwd, fwdbwd = r["fwd"], r["fwdbwd"]
        lines.append(
            f"| {op} | {name} | {fwd.median_ms:.2f} ({fwd.min_ms:.2f}) | "
            f"{fwdbwd.median_ms:.2f} ({fwdbwd.min_ms:.2f}) | "
            f"{fwd.min_ms / ours['fwd'].min_ms:.2f} | {fwdbwd.min_ms / ours['fwdbwd'].min_ms:.2f} | "
            f"{mib(r['peak']):.1f} | {r['peak'] / unit_bytes:.2f} {unit} |"
        )
    return lines


def bench_selection(repeats: int) -> list[str]:
    gen = torch.Generator().manual_seed(0)
    prob = torch.softmax(torch.randn(1, 65, 192, 640, generator=gen), 1).requires_grad_()
    image = torch.randn(1, 3, 192, 640, generator=gen).requires_grad_()
    impls: dict[str, OpFn] = {
        "ours": selection,
        "loop over d": ref.selection_loop,
        "einsum over unfolded stack": ref.selection_einsum,
    }
    results = {name: _measure(fn, prob, image, repeats) for name, fn in impls.items()}
    volume = prob.numel() * prob.element_size()
    return _rows("selection D=65 192x640 C=3", results, volume, "x prob")


def bench_correlation(repeats: int) -> list[str]:
    gen = torch.Generator().manual_seed(0)
    left = torch.randn(1, 256, 48, 96, generator=gen).requires_grad_()
    right = torch.randn(1, 256, 48, 96, generator=gen).requires_grad_()
    impls: dict[str, OpFn] = {
        "ours": correlation1d,
        "ours, one-sided 0..40 (41 ch)": lambda a, b: correlation1d(a, b, 40, symmetric=False),
        "loop over d": ref.correlation_loop,
        "unfold stack + einsum": ref.correlation_unfold,
        "plain bmm + gather (autograd)": ref.correlation_bmm_plain,
    }
    results = {name: _measure(fn, left, right, repeats) for name, fn in impls.items()}
    volume = 81 * 48 * 96 * left.element_size()
    return _rows("correlation C=256 48x96 K=81", results, volume, "x out")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10, help="timed runs per measurement")
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {platform.processor() or platform.machine()}, "
        f"median of {args.repeats} runs after 2 warm-up runs"
    )
    print(f"memory: {MEMORY_METHOD}, during one forward+backward\n")
    print(
        "| op | implementation | fwd ms median (min) | fwd+bwd ms median (min) | fwd / ours "
        "| fwd+bwd / ours "
        "| peak MiB fwd+bwd | peak / volume |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for line in bench_selection(args.repeats) + bench_correlation(args.repeats):
        print(line, flush=True)


if __name__ == "__main__":
    main()
