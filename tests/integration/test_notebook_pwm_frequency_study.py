"""Execute notebooks/pwm_frequency_study.ipynb with nbclient (kernel from this interpreter)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # left out by `make check`

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "pwm_frequency_study.ipynb"


def test_pwm_frequency_study_notebook_runs(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 6  # error, collapse, waveform, losses, regeneration, wall time
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "first order: 1" in text and "no switching" in text
