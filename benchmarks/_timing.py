"""Shared benchmark helpers: median wall time after warm-up, and peak allocator memory.

Memory is measured from the PyTorch profiler's allocator events
(``profile_memory=True``): every tensor allocation and free made by PyTorch's CPU (or
CUDA) allocator while the function runs, summed in time order. The peak of that running
sum is the most memory the function had allocated at once beyond what existed before it
started (its outputs and gradients included, until they are freed). It does not see
memory outside PyTorch's allocator (Python objects, BLAS scratch space).
"""

from __future__ import annotations

import gc
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

MEMORY_METHOD = "peak of the PyTorch allocator's running total (torch.profiler profile_memory)"


@dataclass(frozen=True)
class Timing:
    """Wall-clock statistics of repeated calls, in milliseconds."""

    median_ms: float
    min_ms: float
    repeats: int


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def time_call(fn: Callable[[], object], repeats: int = 10, warmup: int = 2) -> Timing:
    """Median (and min) wall time of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    _sync()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync()
        samples.append((time.perf_counter() - start) * 1e3)
    return Timing(statistics.median(samples), min(samples), repeats)


def peak_memory_bytes(fn: Callable[[], object]) -> int:
    """Peak bytes allocated through PyTorch's allocator during one ``fn()`` call.

    Counted from zero at the start (tensors that already exist are not included); the
    result of ``fn`` is dropped inside the measured region, so what it returns counts
    only while it is alive.
    """
    from torch.profiler import ProfilerActivity, profile

    gc.collect()
    activities = [ProfilerActivity.CPU]
    if torch.cuda.is_available():
        activities.append(ProfilerActivity.CUDA)
    with profile(activities=activities, profile_memory=True) as prof:
        fn()
    fd, trace_path = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    try:
        prof.export_chrome_trace(trace_path)
        with open(trace_path, encoding="utf-8") as handle:
            events = json.load(handle)["traceEvents"]
    finally:
        os.unlink(trace_path)
    allocations = [
        (float(event["ts"]), int(event["args"]["Bytes"]))
        for event in events
        if event.get("name") == "[memory]" and "Bytes" in event.get("args", {})
    ]
    allocations.sort(key=lambda item: item[0])  # stable: ties keep the trace's order
    live = peak = 0
    for _, nbytes in allocations:
        live += nbytes
        peak = max(peak, live)
    return peak


def mib(nbytes: float) -> float:
    return nbytes / 2**20


def interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, tuple[float, float]]:
    """{name: (median ms, min ms)}, the calls taken round-robin after one warm-up round, so a
    busy machine slows every row alike."""
    import numpy as np

    samples: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        time_call(fn, repeats=1, warmup=1)
    for _ in range(repeats):
        for k, fn in fns.items():
            samples[k].append(time_call(fn, repeats=1, warmup=0).median_ms)
    return {k: (float(np.median(v)), float(np.min(v))) for k, v in samples.items()}
