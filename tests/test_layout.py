"""The package's shape: no import circle, no private name imported across modules, capabilities on their types.

The import graph counts every import at any depth (inside functions too) of `scatter_jax` and `fitting`,
with the implicit import of each package's `__init__` that `import a.b.c` performs (`a`, `a.b`), except a
module's own enclosing packages (which are being initialised when it runs).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scatter_jax", "fitting")


def _modules() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _absolute(module: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if _is_package(module) else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str):
    """(imported module, name or None) for every import in `module`, at any depth."""
    tree = ast.parse(MODULES[module].read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(module, node)
            for alias in node.names:
                yield source, alias.name


def _edges(module: str) -> set[str]:
    ancestors = {".".join(module.split(".")[:i]) for i in range(1, len(module.split(".")))}
    targets = set()
    for source, name in _imports(module):
        full = f"{source}.{name}" if name and f"{source}.{name}" in MODULES else source
        parts = full.split(".")
        for i in range(1, len(parts) + 1):
            target = ".".join(parts[:i])
            if target in MODULES and target not in ancestors and target != module:
                targets.add(target)
    return targets


def test_import_graph_has_no_circle():
    graph = {module: _edges(module) for module in MODULES}
    state, stack, circles = {}, [], []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                circles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module)
    assert not circles, "\n".join(" → ".join(c) for c in circles)


def test_no_private_name_imported_from_another_module():
    offences = []
    for module in MODULES:
        for source, name in _imports(module):
            if not source.startswith(PACKAGES) or name is None:
                continue
            if name.startswith("_") and not name.startswith("__") and f"{source}.{name}" not in MODULES:
                offences.append(f"{module}: from {source} import {name}")
    assert not offences, "\n".join(offences)
