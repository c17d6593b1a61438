"""The FMU's exact Co-Simulation step where a configuration oscillates.

With a 1 µF cell instead of the 0.1 F supercapacitor, the damper's inductance and the
cell ring (damping ratio R/2 sqrt(C/L) ~ 0.3): the modal forms have complex eigenvalues,
so the event search bounds those guard terms by their rate rather than by monotonicity.
fmpy stepping the exported FMU must give the in-process exact engine's numbers (an
independent implementation of the same closed form and grid rule) to 1e-9, at a
communication step that is a multiple of the PWM period and at one that is not.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from cosim.fmu import export
from cosim.models import load
from fmpy import simulate_fmu

from cosim.simulation import simulate

SUPERCAP = Path(__file__).parents[3] / "models" / "examples" / "test_rig_supercap.toml"
PARAMETERS = {"pwm.frequency": 20e3, "store.capacitance": 1e-6}
SPAN = 0.051  # [s]: 51 steps of 1 ms, 25 of 2.04 ms
SPEED0 = 18.0  # [rad/s]
U = 0.6
REL = 1e-9


@pytest.fixture(scope="module")
def system():
    system = load(SUPERCAP).with_parameters(PARAMETERS)
    r, inductance = system.value("damper.resistance"), system.value("damper.inductance")
    assert r / 2 * np.sqrt(system.value("store.capacitance") / inductance) < 1  # it rings
    return system


@pytest.fixture(scope="module")
def fmu(system, tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("gcc is needed to build FMUs")
    return export(system, tmp_path_factory.mktemp("ring") / "ring.fmu", fidelity="switched")


@pytest.fixture(scope="module")
def reference(system):
    return simulate(
        system, u=U, t_span=(0.0, SPAN), fidelity="switched", initial_state={"shaft.speed": SPEED0}
    )


@pytest.mark.parametrize("step", [1e-3, 2.04e-3])
def test_fmpy_equals_the_engine_through_ringing_segments(fmu, reference, step) -> None:
    r = simulate_fmu(
        str(fmu),
        fmi_type="CoSimulation",
        stop_time=SPAN,
        output_interval=step,
        start_values={"shaft.speed": SPEED0, "u": U},
        output=["E_rege", "q_dot", "damper.current"],
    )
    assert r["time"][-1] == pytest.approx(SPAN, abs=1e-12)
    assert r["E_rege"][-1] == pytest.approx(reference.ledger.E_rege, rel=REL)
    assert r["q_dot"][-1] == pytest.approx(reference["shaft.speed"][-1], rel=REL)
    scale = np.max(np.abs(reference["damper.i"]))
    assert abs(r["damper.current"][-1] - reference["damper.i"][-1]) <= REL * scale
