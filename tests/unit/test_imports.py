"""The import graph of ``companion`` and ``sitl_bridge`` has no cycles (static, from the source).

Two levels: modules (``a.b.c`` imports ``a.b.d``), and the folders of docs/architecture.md
(``companion.config``, ``sitl_bridge.vehicle``, ... : a module's first two name parts), where a
cycle means two parts that each need the other. There are none, and none may come back: imports
inside functions and under ``TYPE_CHECKING`` count too (a cycle "for type checking only" still
ties two modules together for a reader).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "sitl_bridge")


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            out[".".join(parts)] = (path, is_package)
    return out


def _imports(name: str, path: Path, is_package: bool, known: set[str]) -> set[str]:
    """Every module of ours ``name`` imports, wherever the import statement is (lazy ones too)."""
    base = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom):
            target = node.module or ""
            if node.level:
                anchor = base
                for _ in range(node.level - 1):
                    anchor = anchor.rpartition(".")[0]
                target = f"{anchor}.{target}" if target else anchor
            for alias in node.names:
                if f"{target}.{alias.name}" in known:
                    found.add(f"{target}.{alias.name}")
                elif target in known:
                    found.add(target)
    found.discard(name)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    return {m: _imports(m, path, pkg, known) for m, (path, pkg) in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> set[frozenset[str]]:
    """Strongly connected components with more than one member (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: set[frozenset[str]] = set()
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, edges = work[-1]
            w = next(edges, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.add(w)
                    if w == v:
                        break
                if len(component) > 1:
                    found.add(frozenset(component))
    return found


def _part(module: str) -> str:
    return ".".join(module.split(".")[:2])


def _part_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    parts: dict[str, set[str]] = {}
    for module, targets in graph.items():
        mine = parts.setdefault(_part(module), set())
        mine |= {_part(t) for t in targets} - {_part(module)}
    return parts


def _show(cycles) -> str:
    return "; ".join(" <-> ".join(sorted(c)) for c in sorted(cycles, key=sorted))


def test_the_graph_sees_the_imports_it_must():
    """Guards the parser itself: known edges, a lazy one and a package re-export among them."""
    graph = _graph()
    assert "companion.control.step" in graph["sitl_bridge.fleet.sim"]
    assert "companion.control.step" in graph["companion.loop"]
    assert "sitl_bridge.fleet.sweep.run" in graph["sitl_bridge.fleet.sweep.study"]  # lazy-free
    assert "sitl_bridge.fleet.sweep.study" in graph["sitl_bridge.fleet.cli"]  # inside a function
    assert "sitl_bridge.flight_control.attitude" in graph["sitl_bridge.vehicle.kernel"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == {frozenset("abc")}


def test_no_import_cycle_between_modules():
    cycles = _cycles(_graph())
    assert cycles == set(), f"import cycles: {_show(cycles)}"


def test_no_cycle_between_the_architecture_folders():
    cycles = _cycles(_part_graph(_graph()))
    assert cycles == set(), f"cycles between folders: {_show(cycles)}"


def test_control_code_imports_only_control_frames_and_errors():
    """The pure layer: the law, the filter and the step know nothing of files, sockets or TOML."""
    graph = _graph()
    allowed = ("companion.control", "companion.frames", "companion.errors")
    bad = {
        m: sorted(t for t in targets if not t.startswith(allowed))
        for m, targets in graph.items()
        if m.startswith("companion.control")
    }
    bad = {m: t for m, t in bad.items() if t}
    assert bad == {}
