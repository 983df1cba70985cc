"""One place for each constant and check: the KITTI camera's numbers, the inference modes,
the depth metric keys, the backends and precisions are written once (their home module) and
imported everywhere else, so a change cannot leave a stale copy. Read from the source with
``ast`` (code only: docstrings and help prose may quote the numbers)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from svs_model import camera
from svs_model.eval.metrics import DEPTH_METRIC_KEYS, depth_errors
from svs_model.modes import MODES
from svs_model.runtime import BACKENDS, PRECISIONS

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for d in ("svs_model", "svs_viz", "benchmarks", "demos") for p in (ROOT / d).rglob("*.py"))
KITTI_NUMBERS = {camera.KITTI_FX, camera.KITTI_FY, camera.KITTI_CX, camera.KITTI_CY, camera.KITTI_BASELINE_M,
                 round(camera.KITTI_FX, 1)}
# a literal list of all the names, in whatever order: the constant written out again
NAME_SETS = {"modes": (set(MODES), "svs_model/modes.py"),
             "depth metric keys": (set(DEPTH_METRIC_KEYS), "svs_model/eval/metrics.py"),
             "backends": (set(BACKENDS), "svs_model/runtime/__init__.py"),
             "precisions": (set(PRECISIONS), "svs_model/runtime/__init__.py")}
# an order of their own, not the list: the real-photo table's rows
ALLOWED = {("modes", "svs_model/eval/reproduce.py")}


def _literals(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            values = [e.value for e in node.elts if isinstance(e, ast.Constant)]
            if len(values) == len(node.elts):
                yield node.lineno, values
        elif isinstance(node, ast.Constant) and isinstance(node.value, float):
            yield node.lineno, node.value


def test_the_kitti_camera_is_written_once():
    home = ROOT / "svs_model" / "camera" / "pinhole.py"  # the numbers live in the Camera module
    copies = []
    for path in SOURCES:
        if path == home:
            continue
        for line, value in _literals(path):
            if (isinstance(value, float) and value in KITTI_NUMBERS) or value == list(camera.KITTI_SIZE_WH):
                copies.append(f"{path.relative_to(ROOT)}:{line}: {value}")
    assert not copies, f"KITTI's camera written out again (import it from svs_model.camera): {copies}"


@pytest.mark.parametrize("what", sorted(NAME_SETS))
def test_each_name_list_is_written_once(what):
    names, home = NAME_SETS[what]
    copies = []
    for path in SOURCES:
        rel = str(path.relative_to(ROOT))
        if rel == home or (what, rel) in ALLOWED:
            continue
        for line, value in _literals(path):
            if isinstance(value, list) and len(value) >= 2 and set(value) >= names:
                copies.append(f"{rel}:{line}: {value}")
    assert not copies, f"the {what} written out again (import them from {home}): {copies}"


def test_one_backend_precision_check():
    """The bf16-needs-torch-or-OpenVINO rule lives in one function (``check_backend_precision``)."""
    rule = "is not available with --backend"
    homes = [str(p.relative_to(ROOT)) for p in SOURCES if rule in p.read_text()]
    assert homes == ["svs_model/runtime/__init__.py"], homes


def test_depth_errors_return_the_keys():
    import numpy as np

    assert tuple(depth_errors(np.array([1.0, 2.0]), np.array([1.1, 1.9]))) == DEPTH_METRIC_KEYS
