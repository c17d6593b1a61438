"""Markers and shared fixtures of the test suite.

Fixtures
--------
compiled_system
    A paper system compiled once per session.

Markers
-------
requires_gcc
    Builds C (FMUs, the exact kernel's compiled path): skipped without a C compiler.
requires_ngspice
    Runs ngspice (Debian package ``ngspice``): skipped without it.
slow
    Takes more than a few seconds on two cores; ``make check`` leaves these out. Every
    test under ``integration/fmu/`` builds FMUs with a C compiler: those are marked
    ``slow`` and ``requires_gcc`` here, in one place.
"""

from __future__ import annotations

import shutil
from functools import cache
from pathlib import Path

import pytest
from cosim.models import paper

from cosim.codegen import c_compiler
from cosim.compiled import CompiledSystem, compile_system

_TOOLS = {
    "requires_gcc": (lambda: c_compiler() is not None, "a C compiler"),
    "requires_ngspice": (lambda: shutil.which("ngspice") is not None, "ngspice"),
}


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "requires_gcc: needs a C compiler ($CC or gcc)")
    config.addinivalue_line("markers", "requires_ngspice: needs ngspice on PATH")
    config.addinivalue_line("markers", "slow: more than a few seconds; left out by make check")


_FMU_TESTS = Path(__file__).parent / "integration" / "fmu"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = {name: what for name, (have, what) in _TOOLS.items() if not have()}
    for item in items:
        if _FMU_TESTS in Path(item.path).parents:
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.requires_gcc)
        for name, what in missing.items():
            if item.get_closest_marker(name):
                item.add_marker(pytest.mark.skip(reason=f"{what} is not installed"))


@pytest.fixture(scope="session")
def compiled_system():
    """``compiled_system(name, **options)``: the compiled paper system ``name`` of
    `cosim.models.paper.SYSTEMS`, built by its factory with ``options``, once per session
    (its ``.system`` is the system). Shared: do not change it."""

    @cache
    def compiled(name: str, **options: object) -> CompiledSystem:
        return compile_system(paper.SYSTEMS[name](**options))

    return compiled
