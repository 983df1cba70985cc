"""Code and docs cite what a reader of a clone has: the paper (section, equation) or
docs/method.md, never a design document outside the repository (its name in capitals)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def tracked(suffixes: tuple[str, ...]) -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [REPO / f for f in out.splitlines() if f.endswith(suffixes)]


def test_no_tracked_python_or_markdown_file_cites_spec():
    files = tracked((".py", ".md"))
    assert any(f.name == "method.md" for f in files)
    hits = [f"{f.relative_to(REPO)}:{n}" for f in files if f.is_file()
            for n, line in enumerate(f.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
            if re.search(r"\bSPEC\b", line)]
    assert not hits, hits
