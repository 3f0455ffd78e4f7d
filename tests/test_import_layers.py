"""Each module imports only what lies below it: no import circles inside ``hybridmp`` or
``training`` (lazy and type-only imports count too), and ``hybridmp`` never imports ``training``."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hybridmp", "training")


def _imports(path: Path, package: str) -> set[str]:
    """Project modules ``path`` imports anywhere in its body, as dotted names."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package if node.module is None else f"{package}.{node.module}"
                found.add(base)
                found.update(f"{base}.{a.name}" for a in node.names)
            elif node.module and node.module.split(".")[0] in PACKAGES:
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] in PACKAGES)
    return found


def _graph() -> dict[str, set[str]]:
    modules = {f"{p}.{f.stem}": (f, p) for p in PACKAGES for f in (ROOT / p).glob("*.py")}
    return {m: {d for d in _imports(f, p) if d in modules and d != m} for m, (f, p) in modules.items()}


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
        for w in sorted(graph[v]):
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


def test_the_checker_finds_a_circle():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_one_that_imports_it_back():
    graph = _graph()
    assert len(graph) > 40
    assert _circles(graph) == []


def test_hybridmp_never_imports_training():
    graph = _graph()
    offenders = {m: sorted(d for d in deps if d.startswith("training.")) for m, deps in graph.items()
                 if m.startswith("hybridmp.")}
    assert {m: d for m, d in offenders.items() if d} == {}
