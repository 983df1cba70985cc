"""Checks of command-line option values shared by the commands. Each raises ``SVSError``
with the option's name, so the user sees one line before any heavy work starts."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from svs_model.errors import SVSError
from svs_model.eval.depth_protocol import CAPS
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

    path = Path(path)
    if path.is_dir():
        raise SVSError(f"{path}: {option} names a folder, expected a file path")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise SVSError(f"{path.parent}: {option} folder is not writable")
    return path


def check_writable_dir(path: Path, option: str) -> Path:
    """Fail early when the output folder ``path`` cannot be created or written."""
    import os

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise SVSError(f"{path}: {option} exists and is not a folder")
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise SVSError(f"{path}: {option} folder is not writable")
    return path


