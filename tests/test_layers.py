"""Layers that read one way: the import graph of ``svs_model`` and ``svs_viz`` (every
``import``, at module level or inside a function, read from the source with ``ast``) has no
circle, the library never reaches up into the commands or the viewer, evaluation never into
training, and nothing imports the deprecated old paths."""

from __future__ import annotations

import ast
import importlib
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("svs_model", "svs_viz")
# Old import paths kept for one release; they forward to the new place and warn.
DEPRECATED = {"svs_viz.viser_app": "svs_viz.explorer",
              "svs_model.train.proxy_labels": "svs_model.data.proxy_labels",
              "svs_model.train.teacher_labels": "svs_model.data.teacher_labels"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """module -> the project modules it imports (a package import counts as its __init__)."""
    files = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        is_pkg = path.name == "__init__.py"
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                # `from pkg import submodule` imports the submodule; `from m import name`, m
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in files:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    deps.add(t)
        graph[name] = deps
    return graph


GRAPH = _imports()


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_reader_sees_imports():
    # the graph is read right: a few arrows that must be there
    assert "svs_model.runtime.onnx_export" in GRAPH["svs_model.runtime.backends"]
    assert "svs_model.runtime.onnx_session" in GRAPH["svs_model.runtime.onnx_export"]
    assert "svs_model.data.proxy_labels" in GRAPH["svs_model.data.teacher_labels"]
    assert "svs_viz.explorer" in GRAPH["svs_model.cli.viz"]
    # and the cycle finder finds a circle
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_circle_of_imports():
    circles = _circles(GRAPH)
    assert not circles, f"import circles: {circles}"


@pytest.mark.parametrize("lower, upper", [
    ("svs_model.eval", "svs_model.train"),
    ("svs_model.data", "svs_model.train"),
    ("svs_model.data", "svs_model.eval"),
    ("svs_model.runtime", "svs_model.pipeline"),
    ("svs_model", "svs_model.cli"),
    ("svs_model", "svs_viz"),
    ("svs_viz", "svs_model.cli"),
    # the viewer runs the model through the pipeline and reads the Prediction record only
    ("svs_viz", "svs_model.networks"),
    ("svs_viz", "svs_model.ops"),
    ("svs_viz", "svs_model.train"),
    ("svs_viz", "svs_model.runtime"),
])
def test_lower_layers_never_import_upper_ones(lower, upper):
    """``lower``'s modules (outside ``upper`` itself; svs_model.cli may start the viewer)
    import nothing of ``upper``."""
    def inside(m: str, pkg: str) -> bool:
        return m == pkg or m.startswith(pkg + ".")

    bad = [(m, d) for m, deps in GRAPH.items() for d in deps
           if inside(m, lower) and not inside(m, upper) and not inside(m, "svs_model.cli") and inside(d, upper)]
    assert not bad, f"{lower} reaches up into {upper}: {bad}"


def test_nothing_imports_the_deprecated_paths():
    users = [(m, d) for m, deps in GRAPH.items() for d in deps if d in DEPRECATED and m not in DEPRECATED]
    assert not users, users


@pytest.mark.parametrize("old, new", sorted(DEPRECATED.items()))
def test_the_old_paths_still_import_and_warn(old, new):
    import sys

    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught)
    target = importlib.import_module(new)
    names = [n for n in getattr(target, "__all__", dir(target)) if not n.startswith("_")]
    for n in names[:8]:
        assert getattr(module, n) is getattr(target, n)
