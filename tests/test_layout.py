"""The layout of the house (docs/ARCHITECTURE.md): who may import whom, read from the source.

Every import counts, also those inside functions and under TYPE_CHECKING: a lazy import still ties
the two modules together.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    modules = {module_name(p): p for pkg in ("app", "hardware") for p in (REPO / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            graph[name] |= {t for t in targets if t in modules and t != name}
    return graph


def cycles_through(graph: dict[str, set[str]], start: str) -> list[list[str]]:
    """Import paths that lead from `start` back to it."""
    found: list[list[str]] = []
    stack = [(start, [start])]
    seen: set[str] = set()
    while stack:
        node, path = stack.pop()
        for nxt in graph[node]:
            if nxt == start:
                found.append(path + [start])
            elif nxt not in seen:
                seen.add(nxt)
                stack.append((nxt, path + [nxt]))
    return found


def test_hardware_never_imports_app() -> None:
    graph = import_graph()
    bad = {m: sorted(t for t in ts if t.startswith("app")) for m, ts in graph.items() if m.startswith("hardware")}
    assert not {m: t for m, t in bad.items() if t}


def test_the_station_is_in_no_import_circle() -> None:
    """The station wires the others; nothing it wires reaches back to it (the viewer once did)."""
    cycles = cycles_through(import_graph(), "app.station")
    assert not cycles, cycles


def test_the_viewer_does_not_know_the_station() -> None:
    assert "app.station" not in import_graph()["app.viewer"]
