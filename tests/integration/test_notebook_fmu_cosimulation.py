"""notebooks/fmu_cosimulation.ipynb runs from top to bottom (kernel "python3")."""

from __future__ import annotations

import pytest


@pytest.mark.requires_gcc
@pytest.mark.slow
def test_fmu_cosimulation_notebook_executes(run_notebook) -> None:
    nb = run_notebook("fmu_cosimulation.ipynb", timeout=300)
    assert "fmpy validation problems: []" in nb.text
    assert "E_rege: co-simulation" in nb.text
