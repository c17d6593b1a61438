"""Period-averaged FMU outputs: `damper.torque_avg`, `damper.current_avg`, `P_rege_avg`.

A Co-Simulation step equal to the PWM period samples an instantaneous output at the same
phase of every period; the ``_avg`` outputs are the means over the last completed period,
checked against the in-process engine's cycle averages and against the mean of a finely
sampled run of the same FMU.
"""

from __future__ import annotations

from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest
from fmpy import simulate_fmu

from cosim.simulation import simulate

F_PWM = 20e3
PERIOD = 1.0 / F_PWM
N = 200  # periods simulated
START = {"shaft.speed": 18.0, "u": 0.3}


@pytest.fixture(scope="module")
def fmus(fmu_builds) -> dict[str, Path]:
    """The test rig at 20 kHz as FMI 2.0 FMUs: switched system, damper module, averaged."""
    builds = {
        "system": {"fidelity": "switched", "kind": "system"},
        "damper": {"fidelity": "switched", "kind": "damper"},
        "averaged": {"fidelity": "averaged", "kind": "system"},
    }
    return {key: fmu_builds.system("test_rig", f_pwm=F_PWM, **b) for key, b in builds.items()}


def run(path: Path, interval: float, start: dict, outputs: list[str], periods: int = N):
    return simulate_fmu(
        str(path),
        fmi_type="CoSimulation",
        stop_time=periods * PERIOD,
        output_interval=interval,
        start_values=start,
        output=outputs,
    )


def test_period_means_equal_the_engine_cycle_averages(fmus) -> None:
    """Stepping at the PWM period: the instantaneous torque is strobed near one phase, the
    means equal the in-process engine's cycle averages of the same periods."""
    ref = simulate(
        paper.test_rig(f_pwm=F_PWM),
        u=START["u"],
        t_span=(0.0, N * PERIOD),
        fidelity="switched",
        initial_state={"shaft.speed": START["shaft.speed"]},
    )
    names = ["damper.torque", "damper.torque_avg", "damper.current_avg", "P_rege_avg"]
    r = run(fmus["system"], PERIOD, START, names)
    assert len(r) == N + 1
    # Row k >= 1 (t = k T) reports period k - 1.
    for ours, theirs in (("damper.current_avg", "damper.i"), ("P_rege_avg", "p_rege")):
        _, mean = ref.cycle_average(theirs)
        scale = np.max(np.abs(mean[:N]))
        assert np.max(np.abs(r[ours][1:] - mean[:N])) <= 1e-9 * scale, ours
    # The damper's torque is proportional to its current: so are their means.
    ratio = r["damper.torque_avg"][1:] / r["damper.current_avg"][1:]
    assert np.ptp(ratio) <= 1e-9 * np.max(np.abs(ratio))
    # The strobed instantaneous torque is far from the mean (it samples the current's
    # start-of-period value every step).
    late = slice(N // 2, None)
    assert np.max(np.abs(r["damper.torque"][late])) < 0.1 * np.min(
        np.abs(r["damper.torque_avg"][late])
    )


def test_damper_module_mean_torque_equals_the_finely_sampled_mean(fmus) -> None:
    """The damper module at a held shaft speed: the mean of its net torque over a period
    from a run sampled 400 times per period equals torque_avg of a run stepped once per
    period (trapezoid error only)."""
    start = {"shaft_speed": 18.0, "u": 0.3}
    fine = run(fmus["damper"], PERIOD / 400, start, ["torque", "damper.current"], periods=20)
    torque_avg = "torque_avg"
    coarse = run(fmus["damper"], PERIOD, start, ["torque", torque_avg, "damper.current_avg"], 20)
    t = fine["time"]
    for k in (5, 19):  # period k ends at row k + 1 of the coarse run
        sel = (t >= k * PERIOD - 1e-12) & (t <= (k + 1) * PERIOD + 1e-12)
        for ours, signal in ((torque_avg, "torque"), ("damper.current_avg", "damper.current")):
            mean = np.trapezoid(fine[signal][sel], t[sel]) / PERIOD
            assert coarse[ours][k + 1] == pytest.approx(mean, rel=1e-3), (ours, k)
    # Friction alone is what the strobed torque reads at the period start.
    assert abs(coarse[torque_avg][-1]) > 2 * abs(coarse["torque"][-1])


def test_averaged_fmu_means_are_its_signals(fmus) -> None:
    """The averaged model's signals already are period means: the _avg outputs equal them."""
    names = ["damper.torque", "damper.torque_avg", "damper.current", "damper.current_avg"]
    r = run(fmus["averaged"], 1e-3, {"u": 0.3}, [*names, "P_rege", "P_rege_avg"], periods=2000)
    for signal in ("damper.torque", "damper.current", "P_rege"):
        np.testing.assert_array_equal(r[f"{signal}_avg"], r[signal])
