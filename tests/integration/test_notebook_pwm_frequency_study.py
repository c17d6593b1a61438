"""Execute notebooks/pwm_frequency_study.ipynb with nbclient (kernel from this interpreter)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow  # left out by `make check`


def test_pwm_frequency_study_notebook_runs(run_notebook):
    nb = run_notebook("pwm_frequency_study.ipynb")
    assert nb.images >= 6  # error, collapse, waveform, losses, regeneration, wall time
    assert "first order: 1" in nb.text and "no switching" in nb.text
