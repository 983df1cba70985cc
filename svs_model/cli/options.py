"""Checks of command-line option values shared by the commands. Each raises ``SVSError``
with the option's name, so the user sees one line before any heavy work starts."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from svs_model.errors import SVSError
from svs_model.eval.depth_protocol import CAPS
from svs_model.runtime import PRECISIONS as PRECISION_NAMES  # torch-free
from svs_model.synth.scene import TEST_SEED_OFFSET as TEST_SEED_BASE


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """``"1242x375"`` -> (1242, 375)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
    if not m or int(m.group(1)) < 32 or int(m.group(2)) < 32:
        raise SVSError(f"{option}: expected WIDTHxHEIGHT with both >= 32 (e.g. 1242x375), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def check_choice(value: str, choices: Sequence[str], option: str) -> str:
    if value not in choices:
        raise SVSError(f"{option}: unknown value {value!r}; choose one of {', '.join(choices)}")
    return value


def check_test_seed(seed: int, option: str = "--seed") -> int:
    if seed < TEST_SEED_BASE:
        raise SVSError(f"{option}: {seed} is a training seed; test scenes use seeds >= {TEST_SEED_BASE}")
    return seed


def check_caps(cap: int | None) -> tuple[int, ...]:
    """``--cap`` value -> the caps to report (both when not given)."""
    if cap is None:
        return tuple(CAPS)
    if cap not in CAPS:
        raise SVSError(f"--cap: expected 80 or 50, got {cap}")
    return (cap,)



def check_writable_file(path: Path, option: str) -> Path:
    """Fail early (before minutes of evaluation) when ``path`` cannot be written."""
    import os

    from svs_model.io_utils import check_path_length

    path = Path(path)
    # the temp file beside it is named ".<stem>.XXXXXXXX.tmp<suffix>": 14 bytes longer
    check_path_length(path, option, extra_bytes=14)
    if path.is_dir():
        raise SVSError(f"{path}: {option} names a folder, expected a file path")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK) or not _can_create_in(parent):
        raise SVSError(f"{path.parent}: {option} folder is not writable")
    return path


def _can_create_in(folder: Path) -> bool:
    """Whether a file can really be made in ``folder``: access() says yes to root in /proc."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".svs-probe."):
            return True
    except OSError:
        return False


def check_writable_dir(path: Path, option: str, longest_name: int = 64) -> Path:
    """Fail early when the output folder ``path`` cannot be created or written, or is so
    long that a file of ``longest_name`` bytes in it would pass the system's path limit."""
    import os

    from svs_model.io_utils import check_path_length

    path = Path(path)
    check_path_length(path, option, extra_bytes=1 + longest_name)
    if path.exists() and not path.is_dir():
        raise SVSError(f"{path}: {option} exists and is not a folder")
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK) or not _can_create_in(probe):
        raise SVSError(f"{path}: {option} folder is not writable")
    return path


def check_port(port: int, option: str) -> int:
    """A TCP port a server can bind: 1..65535 (bind() itself raises OverflowError past it)."""
    if not 1 <= port <= 65535:
        raise SVSError(f"{option}: expected a port number 1-65535, got {port}")
    return port


def check_number(value: float | None, option: str, minimum: float | None = 0.0,
                 allow_equal: bool = False) -> float | None:
    """A finite float option, > ``minimum`` (>= with ``allow_equal``; None: any finite value).
    ``None`` (option not given) passes."""
    import math

    if value is None:
        return None
    if not math.isfinite(value):
        raise SVSError(f"{option}: expected a finite number, got {value}")
    if minimum is not None and (value < minimum or (value == minimum and not allow_equal)):
        bound = ">=" if allow_equal else ">"
        raise SVSError(f"{option}: must be {bound} {minimum:g}, got {value:g}")
    return value


def check_camera_options(fx: float | None, fy: float | None, cx: float | None, cy: float | None,
                         baseline: float | None, calib: Path | None = None) -> None:
    """--fx/--fy/--baseline finite and > 0, --cx/--cy finite (any sign: a crop may move them),
    and --calib or intrinsics with both --fx and --baseline (the rule of camera_from_options);
    then the plausible ranges of ``svs_model.camera.check_camera``."""
    check_number(fx, "--fx")
    check_number(fy, "--fy")
    check_number(baseline, "--baseline")
    check_number(cx, "--cx", minimum=None)
    check_number(cy, "--cy", minimum=None)
    if any(v is not None for v in (fx, fy, cx, cy, baseline)):
        from svs_model.camera import OPTION_NAMES, check_camera
        from svs_model.data.calib import check_camera_choice

        check_camera_choice(calib, fx, fy, cx, cy, baseline)
        check_camera(fx, baseline, fy=fy, cx=cx, cy=cy, names=OPTION_NAMES)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, localhost)."""
    import ipaddress

    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_host(host: str, option: str = "--host") -> str:
    """Warn (one stderr line) when a server will be reachable from other machines."""
    import sys

    if not host.strip():
        raise SVSError(f"{option}: expected an address such as 127.0.0.1, got an empty string")
    if not is_loopback(host):
        print(f"warning: {option} {host} makes the viewer reachable from the network, and it has "
              "no authentication: anyone who can reach this machine can see the images",
              file=sys.stderr)
    return host



# torch.device's types (torch 2.x), so a mistyped --device is one line before torch loads;
# whether this machine has the device is checked when the model is placed on it.
TORCH_DEVICE_TYPES = ("cpu", "cuda", "mps", "xpu", "meta", "hip", "ipu", "mkldnn", "opengl", "opencl",
                      "ideep", "ve", "fpga", "maia", "xla", "lazy", "vulkan", "hpu", "mtia",
                      "privateuseone")


def check_device(device: str, option: str = "--device") -> str:
    """``cpu``, ``cuda``, ``cuda:1``, ...: the syntax and type only."""
    m = re.fullmatch(r"([a-z_]+)(:\d+)?", device or "")
    if not m or m.group(1) not in TORCH_DEVICE_TYPES:
        raise SVSError(f"{option}: unknown device {device!r}; e.g. cpu, cuda or cuda:0")
    return device


def check_precision(precision: str, option: str = "--precision") -> str:
    return check_choice(precision, PRECISION_NAMES, option)


def check_model_options(precision: str, device: str, backend: str, onnx_path=None) -> None:
    """--precision, --device, --backend (and --onnx) of every command that runs the model,
    alone and together (bf16 only in torch / OpenVINO, the ONNX backends on the CPU), before
    torch is imported."""
    from svs_model.runtime import check_backend_options

    check_precision(precision)
    check_device(device)
    check_backend_options(backend, precision, device, onnx_path)
