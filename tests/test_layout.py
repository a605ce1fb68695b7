"""The package's shape, checked from its source: no import cycle anywhere, io/ in layers,
config independent of io, registration before compositing, no module past 600 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "stitcher"
#: io's layers, lowest first: each imports only from itself and the layers before it.
IO_LAYERS = ("read", "write", "sinks", "projects")
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = ("stitcher",) + f.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


MODULES = _modules()


def _imports(name: str) -> set[str]:
    """The stitcher modules ``name`` imports, at the top or inside a function (a lazy import
    still makes a cycle when it runs)."""
    f = MODULES[name]
    package = name if f.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                full = f"{target}.{a.name}"
                out.add(full if full in MODULES else target)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {m for m in out if m in MODULES and m != name}


GRAPH = {m: _imports(m) for m in MODULES}


def _cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan's algorithm, iteratively)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        work = [(v, iter(sorted(GRAPH[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(GRAPH[w]))))
                    break
                if w in on:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))

    for m in sorted(GRAPH):
        if m not in index:
            visit(m)
    return out


def test_the_checker_finds_a_cycle_and_a_layer_breach():
    """The checks below can fail: a cycle and an upward import, added by hand, are found."""
    saved = {k: set(v) for k, v in GRAPH.items()}
    try:
        GRAPH["stitcher.io.read.image"].add("stitcher.io.sinks.pyramid")
        GRAPH["stitcher.io.sinks.pyramid"].add("stitcher.io.read.image")
        assert any("stitcher.io.read.image" in c for c in _cycles())
        assert _io_breaches()
    finally:
        GRAPH.clear()
        GRAPH.update(saved)


def test_no_import_cycle_anywhere():
    assert _cycles() == []


def _io_layer(m: str) -> int | None:
    parts = m.split(".")
    if len(parts) >= 3 and parts[1] == "io" and parts[2] in IO_LAYERS:
        return IO_LAYERS.index(parts[2])
    return None


def _io_breaches() -> list[tuple[str, str]]:
    out = []
    for m, deps in GRAPH.items():
        mine = _io_layer(m)
        if mine is None:
            continue
        for d in deps:
            theirs = _io_layer(d)
            if (theirs is not None and theirs > mine) or d == "stitcher.io":
                out.append((m, d))
    return sorted(out)


def test_io_is_in_layers_each_importing_only_those_below():
    assert _io_breaches() == []
    assert all(_io_layer(m) is not None for m in MODULES if m.startswith("stitcher.io.") and m.count(".") >= 3)


def test_config_imports_nothing_from_io():
    assert not [d for d in GRAPH["stitcher.config"] if d.startswith("stitcher.io")]


@pytest.mark.parametrize("first, then", [("registration", "compositing")])
def test_the_tree_reads_register_then_compose(first, then):
    """Registration never imports compositing: the geometry is found before any pixel is made."""
    assert not [(m, d) for m, deps in GRAPH.items() if m.startswith(f"stitcher.{first}")
                for d in deps if d.startswith(f"stitcher.{then}")]


def test_no_module_past_600_lines():
    long = {m: n for m, f in MODULES.items() if (n := len(f.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert long == {}
