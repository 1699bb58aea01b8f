"""The package's layering, read from the source: no import cycles (lazy imports included) and no import
against the allowed directions (``track`` never reaches ``train`` or ``eval``; ``models`` never reaches
``data``, ``track``, ``train`` or ``eval``)."""
from __future__ import annotations

import ast
from pathlib import Path

import comet_tracker

PACKAGE = Path(comet_tracker.__file__).resolve().parent
FORBIDDEN = {
    "track": {"train", "eval"},
    "models": {"data", "track", "train", "eval"},
    "ops": {"data", "track", "train", "eval", "models"},
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    if level == 0:
        return target or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def import_graph() -> dict[str, set[str]]:
    """Every ``comet_tracker`` module and the package modules it imports anywhere in its body."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        deps: set[str] = set()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If) and _is_type_checking(block.test)
                       for stmt in block.body for n in ast.walk(stmt)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue  # ``if TYPE_CHECKING:`` imports never run
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_pkg, node.level, node.module)
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                # the deepest package module the name refers to (``from . import x`` may name a module)
                while n and n not in files:
                    n = n.rpartition(".")[0]
                if n.startswith("comet_tracker") and n != mod:
                    deps.add(n)
        graph[mod] = deps
    return graph


def _layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_no_import_goes_against_the_layers():
    bad = [f"{m} -> {d}" for m, deps in import_graph().items() for d in deps
           if _layer(d) in FORBIDDEN.get(_layer(m), set())]
    assert not bad, "imports against the layering:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = import_graph()
    # a package's __init__ re-exporting its own submodules is not a cycle of the code's design
    edges = {m: {d for d in deps if not (m == d.rpartition(".")[0] and m in graph and (PACKAGE.parent / Path(*m.split("."))).is_dir())}
             for m, deps in graph.items()}
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(edges.get(m, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_graph_sees_lazy_and_relative_imports():
    g = import_graph()
    assert "comet_tracker.track.tracker" in g["comet_tracker.track"] or "comet_tracker.track.tracker" in g.get("comet_tracker", set()) | g["comet_tracker.track"]
    assert "comet_tracker.geometry" in g["comet_tracker.track.tracker"]
