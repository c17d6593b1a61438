"""The averaged FMU replays an optimal plan through a speed reversal like the engine.

The pendulum's regenerative iLQR plan (cosim.optimal) drives the link out and back: the
diode pattern changes with the state and the shaft reverses, where a diode search that
held the inductor currents used to cycle (the L -> 0 search of
cosim.engines.averaged_forms, the engine's and the FMU's, does not). Commands change
every 20 ms; fmpy takes a repeated time stamp as a step of the input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim.fmu import export
from cosim.models import paper
from fmpy import simulate_fmu

from cosim.optimal import optimize


@pytest.fixture(scope="module")
def plan_and_fmu(tmp_path_factory: pytest.TempPathFactory):
    case = optimize(paper.pendulum_ideal_via(), scheme="regenerative")
    path = export(
        case.replay_system(),
        Path(tmp_path_factory.mktemp("replay")) / "pendulum.fmu",
        fidelity="averaged",
        fmi="2",
    )
    return case, path


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_averaged_fmu_replays_the_plan_through_the_reversal(plan_and_fmu, fmi_type) -> None:
    case, path = plan_and_fmu
    res, metrics = case.replay("averaged")
    qd = res["link.q_dot"]
    assert qd.max() > 1.0 and qd.min() < 0.0  # the link overshoots and comes back
    names = list(case.commands)
    rate = case.task.control_rate
    rows = []
    for k in range(len(case.commands["u"])):
        values = tuple(float(case.commands[n][k]) for n in names)
        rows += [(k / rate, *values), ((k + 1) / rate, *values)]
    signal = np.array(rows, dtype=[("time", float)] + [(n, float) for n in names])
    r = simulate_fmu(
        str(path),
        fmi_type=fmi_type,
        stop_time=case.task.t_final,
        output_interval=1e-3,
        input=signal,
        relative_tolerance=1e-8,
        start_values={n: float(case.commands[n][0]) for n in names},
        output=["q", "E_rege", "E_in", "ledger.residual"],
    )
    assert r["E_rege"][-1] == pytest.approx(metrics["E_rege"], rel=1e-5)
    e_in = sum(res.ledger.inputs.values())
    assert r["E_in"][-1] == pytest.approx(e_in, rel=1e-5)
    assert abs(r["ledger.residual"][-1]) < 1e-6 * e_in
    # The engine's dense output is sampled coarser than the FMU's 1 ms grid.
    q_ref = np.interp(r["time"], res.t, res["link.q"])
    assert np.max(np.abs(r["q"] - q_ref)) < 2e-3
