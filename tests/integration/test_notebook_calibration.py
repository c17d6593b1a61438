"""Execute notebooks/calibration.ipynb with nbclient (kernel from this interpreter)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow  # left out by `make check`


def test_calibration_notebook_runs(run_notebook):
    nb = run_notebook("calibration.ipynb", timeout=900)
    assert nb.images >= 3  # paper overlay, held-out errors, fitted overlay
    assert "offset recovered within its 95 % interval" in nb.text
