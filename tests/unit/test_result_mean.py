"""Time-weighted window means (`cosim.result.time_mean`, `Result.mean`, `Result.steady_state`)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.errors import ParameterError
from cosim.result import Result, time_mean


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


def _ramp_result() -> Result:
    """A run sampled unevenly (dense just after t = 0.8 s) of signals linear in time."""
    t = np.concatenate([np.linspace(0.0, 0.8, 9), np.linspace(0.8, 0.82, 200)[1:], [0.9, 1.0]])
    data = {
        "w": 3.0 * t + 1.0,  # speed [rad/s]
        "tau": -(5.0 - 2.0 * t),  # damper torque [N·m]
        "i": np.full_like(t, 2.0),  # damper current [A]
        "p": t,  # regenerated power [W]
    }
    return Result(
        system="ramp",
        fidelity="averaged",
        t=t,
        data=data,
        signals={"w": "rad/s", "tau": "N·m", "i": "A", "p": "W"},
        ledger=None,
        stats={},
        parameters={},
        extra={"speed": "w", "damper_torque": "tau", "damper_current": "i", "p_rege": "p"},
    )


def test_steady_state_means_are_time_means_on_uneven_samples():
    r = _ramp_result()
    ss = r.steady_state(fraction=0.2)
    # Closed forms over the last window [0.8, 1] s: a line's mean is its midpoint value.
    assert ss["speed"] == pytest.approx(3.0 * 0.9 + 1.0, rel=1e-12)
    assert ss["damper_torque"] == pytest.approx(-(5.0 - 1.8), rel=1e-12)
    assert ss["p_rege"] == pytest.approx(0.9, rel=1e-12)
    assert ss["damping"] == pytest.approx(3.2 / 3.7, rel=1e-12)
    # Drift against [0.6, 0.8] s: speed 3.1 -> 3.7, torque -3.6 -> -3.2, current flat.
    assert ss["drift"] == pytest.approx(0.6 / 3.7, rel=1e-12)
    assert ss["settled"] is False
    # The samples crowd the window's start: their plain mean is far from the time mean.
    last = r.t >= 0.8
    assert abs(np.mean(r["w"][last]) - ss["speed"]) > 0.1


def test_steady_state_has_no_drift_when_two_windows_do_not_fit():
    ss = _ramp_result().steady_state(fraction=1.0)
    assert ss["speed"] == pytest.approx(3.0 * 0.5 + 1.0, rel=1e-12)
    assert np.isnan(ss["drift"]) and ss["settled"] is False


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan")])
def test_steady_state_rejects_a_window_fraction_outside_0_1(bad):
    with pytest.raises(ParameterError, match="fraction"):
        _ramp_result().steady_state(fraction=bad)
