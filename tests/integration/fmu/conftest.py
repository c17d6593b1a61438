"""Fixtures shared by the FMU tests (the gcc skip is the ``requires_gcc`` marker that
``tests/conftest.py`` puts on every test of this folder)."""

from __future__ import annotations

import numpy as np
import pytest


def _cycle_means(result: np.ndarray, name: str, period: float, n: int) -> np.ndarray:
    """Per-PWM-period means of a finely sampled output [its unit] (trapezoid) over the
    first ``n`` periods of length ``period`` [s]."""
    t = result["time"]
    out = []
    for k in range(n):
        sel = (t >= k * period - 1e-12) & (t <= (k + 1) * period + 1e-12)
        out.append(np.trapezoid(result[name][sel], t[sel]) / period)
    return np.array(out)


@pytest.fixture(scope="session")
def cycle_means():
    """``cycle_means(result, name, period, n)``: per-period means of an fmpy result."""
    return _cycle_means


@pytest.fixture(scope="module")
def build_dir(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """A folder for the FMUs one test module builds."""
    return tmp_path_factory.mktemp(request.module.__name__.rsplit(".", 1)[-1])
