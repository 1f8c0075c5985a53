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


def _capability_classes() -> dict[str, str]:
    """The phase, medium, light and surface classes (and multiple scattering's `FogRegion`): name → the
    module that defines it."""
    import inspect

    import scatter_jax
    from scatter_jax.geometry._surfaces import Surface
    from scatter_jax.lights._lights import Light
    from scatter_jax.multiple._segmented import FogRegion

    def subclasses(base):
        found, todo = set(), [base]
        while todo:
            cls = todo.pop()
            found.add(cls)
            todo.extend(cls.__subclasses__())
        return found

    classes = set()
    for base in (scatter_jax.media.Phase, scatter_jax.media.Medium, Light, Surface):
        classes |= subclasses(base)
    classes |= {cls for _, cls in inspect.getmembers(scatter_jax.lights, inspect.isclass) if issubclass(cls, Light)}
    classes.add(FogRegion)
    return {cls.__name__: cls.__module__ for cls in classes if cls.__module__.startswith(PACKAGES)}


def _calls(name: str):
    """(module, call node) for every call of the builtin `name` in `scatter_jax` and `fitting`."""
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == name:
                yield module, node


def test_no_isinstance_on_phase_medium_or_light_outside_its_module():
    classes = _capability_classes()
    assert {"HenyeyGreensteinPhase", "BoxFog", "GridFog", "EarthAtmosphere", "SpotLight", "Ground",
            "FogRegion"} <= set(classes)
    offences = []
    for module, call in _calls("isinstance"):
        if len(call.args) != 2:
            continue
        kinds = call.args[1].elts if isinstance(call.args[1], ast.Tuple) else [call.args[1]]
        for kind in kinds:
            name = kind.id if isinstance(kind, ast.Name) else kind.attr if isinstance(kind, ast.Attribute) else None
            if name in classes and classes[name] != module:
                offences.append(f"{module}:{call.lineno}: isinstance(…, {name}) (defined in {classes[name]})")
    assert not offences, "ask the object (a property or method on its base class):\n" + "\n".join(offences)


def test_no_hasattr_or_getattr_default_dispatch():
    offences = [f"{module}:{call.lineno}: hasattr" for module, call in _calls("hasattr")]
    offences += [f"{module}:{call.lineno}: getattr(…, None)" for module, call in _calls("getattr")
                 if len(call.args) == 3 and isinstance(call.args[2], ast.Constant) and call.args[2].value is None]
    assert not offences, "declare the capability on the base class instead:\n" + "\n".join(offences)
