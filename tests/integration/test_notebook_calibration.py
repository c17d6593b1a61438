"""Execute notebooks/calibration.ipynb with nbclient (kernel from this interpreter)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # left out by `make check`

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "calibration.ipynb"


def test_calibration_notebook_runs(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # paper overlay, held-out errors, fitted overlay
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "offset recovered within its 95 % interval" in text
