"""The floors of the house: which module may import which.

Every module under ``cosim/``, ``models/`` (``cosim.models``) and ``fmu/``
(``cosim.fmu``) is parsed with `ast`; every import counts, the ones inside functions
included, and so do the names the root package loads lazily (``cosim._LAZY``) and the
command modules the CLI loads by name. The rules are those of docs/architecture.md
("Floors"): no cycle at all; the core imports no engine, model, study or command; the
model library imports no calibration; engines import no front door; no library module
imports a command or the CLI; no private name crosses a package boundary.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
# Folder -> import name (pyproject's package-dir).
ROOTS = {"cosim": "cosim", "models": "cosim.models", "fmu": "cosim.fmu"}

CORE = {
    "cosim.circuit",
    "cosim.system",
    "cosim.control",
    "cosim.parameters",
    "cosim.ledger",
    "cosim.result",
    "cosim.compiled",
    "cosim.mechanism",
    "cosim.inputs",
    "cosim.errors",
    "cosim.codegen",
    "cosim.units",
}
NOT_FOR_CORE = (
    "cosim.engines",
    "cosim.models",
    "cosim.calibration",
    "cosim.studies",
    "cosim.optimal",
    "cosim.commands",
)
FRONT_DOOR = ("cosim.simulation", "cosim.studies", "cosim.commands", "cosim.cli")
COMMANDS = ("cosim.commands", "cosim.cli")


def _modules() -> dict[str, tuple[Path, bool]]:
    """Import name -> (file, is a package)."""
    found = {}
    for folder, root in ROOTS.items():
        for path in sorted((REPO / folder).rglob("*.py")):
            parts = list(path.relative_to(REPO / folder).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            found[".".join([root, *parts])] = (path, is_package)
    return found


MODULES = _modules()


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _lazy_names() -> dict[str, str]:
    """The root package's lazily loaded names (``_LAZY``: name -> module)."""
    tree = ast.parse(MODULES["cosim"][0].read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "_LAZY" for t in node.targets
        ):
            return ast.literal_eval(node.value)
    return {}


LAZY = _lazy_names()


def _imports(name: str) -> list[tuple[str, str | None, int]]:
    """Every import of module ``name``: (imported module, imported name or None, line)."""
    path, is_package = MODULES[name]
    package = name if is_package else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, None, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in MODULES:
                    found.append((sub, None, node.lineno))
                elif base == "cosim" and alias.name in LAZY:
                    found.append((LAZY[alias.name], alias.name, node.lineno))
                else:
                    found.append((base, alias.name, node.lineno))
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            and node.args
        ):
            # import_module("cosim.x") or f"cosim.commands.{name}": the literal prefix
            # names the module or the package whose modules may be loaded.
            arg = node.args[0]
            text = arg.value if isinstance(arg, ast.Constant) else None
            if isinstance(arg, ast.JoinedStr) and isinstance(arg.values[0], ast.Constant):
                prefix = str(arg.values[0].value).rstrip(".")
                found += [(m, None, node.lineno) for m in MODULES if m.startswith(prefix + ".")]
            elif isinstance(text, str):
                found.append((text, None, node.lineno))
    if name == "cosim":
        found += [(module, attr, 0) for attr, module in LAZY.items()]
    return [(m, n, line) for m, n, line in found if _within(m, "cosim") and m != name]


GRAPH = {name: _imports(name) for name in MODULES}


def _edges(name: str) -> set[str]:
    return {module for module, _, _ in GRAPH[name] if module in MODULES}


def _violations(allowed) -> list[str]:
    return sorted(
        f"{name} imports {module} (line {line})"
        for name in MODULES
        for module, _, line in GRAPH[name]
        if not allowed(name, module)
    )


def test_graph_is_read():
    # The parse finds the modules and the imports inside functions (a check of the
    # checker: an empty graph would pass every rule below).
    assert {"cosim.compiled", "cosim.models.paper", "cosim.fmu.export"} <= set(MODULES)
    assert "cosim.engines.switched" in _edges("cosim.engines.dispatch"), "function-level"
    assert "cosim.simulation" in _edges("cosim"), "the lazy cosim.simulate is counted"
    assert any(m.startswith("cosim.commands.") for m in _edges("cosim.cli"))


def _cycles() -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(_edges(v)):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(MODULES):
        if v not in index:
            visit(v)
    return components


def test_no_import_cycle():
    assert _cycles() == []


def test_core_imports_no_upper_floor():
    assert (
        _violations(
            lambda name, module: (
                name not in CORE or not any(_within(module, p) for p in NOT_FOR_CORE)
            )
        )
        == []
    )


def test_models_import_no_calibration():
    assert (
        _violations(
            lambda name, module: (
                not _within(name, "cosim.models") or not _within(module, "cosim.calibration")
            )
        )
        == []
    )


def test_engines_import_no_front_door():
    assert (
        _violations(
            lambda name, module: (
                not _within(name, "cosim.engines")
                or not any(_within(module, p) for p in FRONT_DOOR)
            )
        )
        == []
    )


def test_library_imports_no_command():
    assert (
        _violations(
            lambda name, module: (
                any(_within(name, p) for p in COMMANDS)
                or not any(_within(module, p) for p in COMMANDS)
            )
        )
        == []
    )


def _package(name: str) -> str:
    return name if MODULES.get(name, (None, False))[1] else name.rpartition(".")[0]


def _private(text: str | None) -> bool:
    return bool(text) and text.startswith("_") and not text.startswith("__")


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_private_name_across_packages(name):
    crossing = [
        f"{module}.{attr} (line {line})"
        for module, attr, line in GRAPH[name]
        if _package(module) != _package(name)
        and (_private(attr) or any(_private(p) for p in module.split(".")))
    ]
    assert crossing == []
