"""The damper module at rest: at exactly zero shaft speed nothing moves, no current
flows, and the module's torque is zero — not the kinetic Coulomb friction of its start
direction (it gave -n τ_c = -0.00374 N·m at 0 rad/s and +n τ_c just below)."""

from __future__ import annotations

import cosim.models.paper as paper
import pytest
from fmpy import simulate_fmu

pytestmark = pytest.mark.slow  # builds an FMU


@pytest.fixture(scope="module")
def damper(fmu_builds):
    return fmu_builds.system("test_rig", kind="damper", fmi="2")


@pytest.mark.parametrize("interface", ["CoSimulation", "ModelExchange"])
def test_torque_is_zero_at_rest_and_kinetic_friction_either_side(damper, interface):
    rig = paper.test_rig()
    n, tau_c = rig.value("damper.gear_ratio"), rig.value("damper.coulomb_friction")

    def run(speed: float) -> dict[str, float]:
        r = simulate_fmu(
            str(damper),
            start_values={"shaft_speed": speed, "u": 0.3},
            stop_time=0.01,
            output=["torque", "damper.current", "torque_avg"],
            fmi_type=interface,
        )
        return {k: float(r[k][-1]) for k in ("torque", "damper.current", "torque_avg")}

    rest = run(0.0)
    assert rest == {"torque": 0.0, "damper.current": 0.0, "torque_avg": 0.0}
    # Either side of rest the friction opposes the motion: ∓ n τ_c, the back-EMF's current
    # adding no more than 1e-6 of it at 1 nrad/s.
    for speed in (1e-9, -1e-9):
        moving = run(speed)
        assert moving["torque"] == pytest.approx(-n * tau_c * (1 if speed > 0 else -1), rel=1e-6)
