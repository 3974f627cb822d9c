"""The modules of `python/corral` form a tree, not a circle (STYLE habit 12): every import
statement, function-local ones included, is an edge of the module graph, which must be
acyclic. Reads the source only (no imports run)."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT

PACKAGE = ROOT / "python" / "corral"


def module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(package: Path) -> dict[str, set[str]]:
    """`module -> modules of the package it imports` (an import of `pkg.name` where `name`
    is not a module counts as an import of `pkg`). Native modules (a `.pyi` stub, such as
    `corral._core`) are leaves."""
    files = {module_name(p, package): p for p in package.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    files.update({module_name(p, package): p for p in package.rglob("*.pyi")})
    for mod, path in files.items():
        if path.suffix == ".pyi":
            continue
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module or ""
                targets = [f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in files else prefix for a in node.names]
            for t in targets:
                while t and t not in files:
                    t = t.rpartition(".")[0]
                if t and t != mod and t in graph:
                    graph[mod].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_corral_modules_import_each_other_without_a_cycle():
    graph = import_graph(PACKAGE)
    assert "corral.training.loop" in graph and "corral.learner.poca" in graph["corral.training.loop"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_sees_function_local_imports(tmp_path):
    pkg = tmp_path / "corral"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from corral.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..a import x\n")
    graph = import_graph(pkg)
    assert graph["corral.a"] == {"corral.sub.b"} and graph["corral.sub.b"] == {"corral.a"}
    assert find_cycle(graph) in (["corral.a", "corral.sub.b", "corral.a"], ["corral.sub.b", "corral.a", "corral.sub.b"])
    (pkg / "sub" / "b.py").write_text("x = 1\n")
    assert find_cycle(import_graph(pkg)) is None


def test_no_private_names_cross_modules():
    """`from corral.x import _name` hides coupling between modules; private modules
    (`corral._core`, `corral._config`) with public names are fine."""
    modules = {module_name(p) for p in [*PACKAGE.rglob("*.py"), *PACKAGE.rglob("*.pyi")]}
    crossing = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("corral")):
                crossing += [f"{module_name(path)}: {a.name}" for a in node.names
                             if a.name.startswith("_") and f"{node.module}.{a.name}" not in modules]
    assert crossing == []
