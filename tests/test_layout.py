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


def package_of(module: str) -> str:
    """`app.api.trials` -> `app.api`; a top-level module (`app.station`) is a room of its own."""
    return ".".join(module.split(".")[:2])


def package_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Circles among app/ and hardware/ packages, each as the path that closes it (Tarjan's SCCs)."""
    packages: dict[str, set[str]] = {}
    for module, targets in graph.items():
        edges = packages.setdefault(package_of(module), set())
        edges |= {package_of(t) for t in targets} - {package_of(module)}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in packages.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for package in sorted(packages):
        if package not in index:
            visit(package)
    return components


def test_no_package_is_in_an_import_circle() -> None:
    """Packages import downwards only (docs/ARCHITECTURE.md): app.tasks scores, it does not drive the loop."""
    graph = import_graph()
    circles = package_circles(graph)
    detail = {" <-> ".join(c): sorted(f"{m} -> {t}" for m, ts in graph.items() for t in ts
                                      if package_of(m) in c and package_of(t) in c
                                      and package_of(m) != package_of(t))
              for c in circles}
    assert not circles, detail


def test_the_circle_finder_sees_a_circle() -> None:
    """The finder itself: two packages that import each other through one module each are one circle."""
    graph = {"app.a.x": {"app.b.y"}, "app.b.y": {"app.c"}, "app.c": {"app.a.x"}, "app.d": {"app.a.x"}}
    assert package_circles(graph) == [["app.a", "app.b", "app.c"]]


# The account routes write through app.auth.accounts (the accounts' own module, not a study record).
WRITES_ELSEWHERE = {"app.api.accounts"}
WRITE_CALLS = {"add", "add_all", "flush", "commit", "delete", "merge"}


def row_writes(path: Path, models: set[str]) -> list[str]:
    """Where a module builds a row (a model class called), audits, or adds/flushes/commits a session."""
    found: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.Call):
            continue
        fn = node.func
        if isinstance(fn, ast.Name) and (fn.id in models or fn.id == "audit"):
            found.append(f"{path.name}:{node.lineno} {fn.id}(...)")
        elif isinstance(fn, ast.Attribute) and fn.attr in WRITE_CALLS and isinstance(fn.value, ast.Name) \
                and fn.value.id in {"db", "session"}:
            found.append(f"{path.name}:{node.lineno} {fn.value.id}.{fn.attr}()")
    return found


def test_no_route_builds_rows_itself() -> None:
    """ARCHITECTURE: a route parses, calls one app.db.records function and answers; every write is there."""
    from app.db import models

    mapped = {n for n, v in vars(models).items() if isinstance(v, type) and issubclass(v, models.Base)
              and v is not models.Base}
    writes = {module_name(p): row_writes(p, mapped) for p in sorted((REPO / "app" / "api").glob("*.py"))}
    assert {m: w for m, w in writes.items() if w and m not in WRITES_ELSEWHERE} == {}
    assert writes["app.api.accounts"], "the exemption is stale: the account routes no longer write"
