"""Time-weighted window means (`cosim.result.time_mean`, `Result.mean`)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.result import time_mean


def test_time_mean_weights_by_time_not_by_sample():
    # Dense samples where y = 0 and one sample where y = 1: the mean counts time.
    t = np.concatenate([np.linspace(0.0, 0.5, 501), [1.0]])
    y = np.where(t <= 0.5, 0.0, 1.0)
    # y is 0 on [0, 0.5] and rises linearly to 1 at t = 1: mean over [0, 1] is 1/4.
    assert time_mean(t, y, 0.0, 1.0) == pytest.approx(0.25, rel=1e-12)
    assert np.mean(y) < 0.01  # the unweighted sample mean would be far off


def test_time_mean_of_a_line_over_an_inner_window_is_its_midpoint_value():
    t = np.sort(np.random.default_rng(3).uniform(0.0, 2.0, 37))
    y = 3.0 * t - 1.0
    assert time_mean(t, y, 0.4, 1.3) == pytest.approx(3.0 * 0.85 - 1.0, rel=1e-12)
    assert time_mean(t, y, 1.3, 1.3) == pytest.approx(3.0 * 1.3 - 1.0, rel=1e-12)
