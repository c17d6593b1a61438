"""The front ends' layout: commands import the shared helpers, never the CLI or each other."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
COMMANDS = ROOT / "cosim" / "commands"
# Owned elsewhere and moving to `cosim.commands.common`; listed so the rule holds for the rest.
PENDING = {"rig"}


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


MODULES = sorted(p.stem for p in COMMANDS.glob("*.py") if p.stem not in ("__init__", *PENDING))


@pytest.mark.parametrize("name", MODULES)
def test_a_command_imports_neither_the_cli_nor_a_sibling(name):
    siblings = {f"cosim.commands.{m}" for m in MODULES if m not in (name, "common")}
    imported = _imports(COMMANDS / f"{name}.py")
    assert "cosim.cli" not in imported
    assert not imported & siblings, imported & siblings


def test_every_command_is_a_module_of_commands():
    from cosim.cli import build_parser

    text = build_parser().format_help()
    for command in ("models", "simulate", "demo"):
        assert command in text and (COMMANDS / f"{command}.py").exists()
    assert "def cmd_" not in (ROOT / "cosim" / "cli.py").read_text()


def test_the_library_does_not_import_the_cli():
    for path in (ROOT / "cosim").rglob("*.py"):
        if path.parent == COMMANDS or path.name == "cli.py":
            continue
        assert "cosim.cli" not in _imports(path), path
