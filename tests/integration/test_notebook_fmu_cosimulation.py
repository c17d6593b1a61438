"""notebooks/fmu_cosimulation.ipynb runs from top to bottom (kernel "python3")."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "fmu_cosimulation.ipynb"


@pytest.mark.requires_gcc
@pytest.mark.slow
def test_fmu_cosimulation_notebook_executes(tmp_path: Path) -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    text = "\n".join(
        o.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for o in cell.get("outputs", [])
    )
    assert "fmpy validation problems: []" in text
    assert "E_rege: co-simulation" in text
