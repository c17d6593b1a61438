"""Execute notebooks/design_study.ipynb with nbclient (kernel from this interpreter)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow  # left out by `make check`


def test_design_study_notebook_runs(run_notebook):
    pytest.importorskip("casadi")
    nb = run_notebook("design_study.ipynb", timeout=900)
    assert nb.images >= 4  # replay, 20 kHz rig, Pareto, eta range
    assert "isolated_dynamic" in nb.text and "verified: True" in nb.text
