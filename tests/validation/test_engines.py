"""Both engines on the paper's systems: energy balance, agreement, symmetry."""

import numpy as np
import pytest
import sympy as sp
from cosim.models import paper

from cosim.engines.averaged import derive_symbolic
from cosim.simulation import simulate


@pytest.fixture(scope="module")
def rig_avg():
    return simulate(paper.test_rig(), u=0.3, t_span=(0.0, 0.4), fidelity="averaged")


def test_averaged_ledger_closes(rig_avg):
    led = rig_avg.ledger
    assert led.E > 0
    assert abs(led.residual) <= 1e-6 * led.E


def test_averaged_damping_matches_derived_expression(rig_avg):
    rig = paper.test_rig()
    d = derive_symbolic(rig)
    dr, dd = rig.damper.control.duties(0.3)
    dr, dd = rig.pwm.quantize(dr), rig.pwm.quantize(dd)
    expected = float(d["damping"].subs({d["D_r"]: dr, d["D_d"]: dd}).subs(rig.values))
    # Leakage through the 1 MΩ blocking paths is the only difference.
    assert rig_avg.steady_state()["damping"] == pytest.approx(expected, rel=1e-3)


def test_pendulum_averaged_ledger_closes():
    sys_ = paper.pendulum_ideal_via()
    r = simulate(
        sys_, u=0.7, inputs={"u1": np.pi / 3, "u2": 0.5}, t_span=(0, 1.0), fidelity="averaged"
    )
    assert r.ledger.E > 0
    assert abs(r.ledger.residual) <= 1e-6 * r.ledger.E
    assert 0 < r.ledger.eta < 1


@pytest.mark.parametrize("f_pwm", [490.2, 20e3])
def test_switched_ledger_closes(f_pwm):
    rig = paper.test_rig().with_parameters({"pwm.frequency": f_pwm})
    r = simulate(
        rig,
        u=0.3,
        t_span=(0, 25 / f_pwm if f_pwm > 1e3 else 8 / f_pwm),
        fidelity="switched",
        initial_state={"shaft.speed": 18.0},
    )
    led = r.ledger
    assert led.E > 0
    assert abs(led.residual) <= 1e-6 * led.E


def test_switched_small_inductance_matches_averaged():
    # L -> 0: the damper's L/R far below the 490 Hz period.
    rig = paper.test_rig().with_parameters(
        {"damper.inductance": 1e-6, "driver.inductance": 1e-6, "pwm.frequency": 490.2}
    )
    w0 = 17.9
    sw = simulate(
        rig, u=0.3, t_span=(0, 6 / 490.2), fidelity="switched", initial_state={"shaft.speed": w0}
    )
    t, tau = sw.cycle_average("damper.torque")
    _, w = sw.cycle_average("shaft.speed")
    d_sw = -tau[-1] / w[-1]
    d = derive_symbolic(rig)
    dr, dd = rig.pwm.quantize(rig.damper.control.duties(0.3)[0]), 0.0
    d_av = float(d["damping"].subs({d["D_r"]: dr, d["D_d"]: dd}).subs(rig.values))
    assert d_sw == pytest.approx(d_av, rel=5e-3)


def test_bridge_gives_opposite_equal_torque_for_reversed_motion():
    out = []
    for sign in (+1, -1):
        rig = paper.test_rig(supply_voltage=10.0 * sign)
        r = simulate(
            rig,
            u=0.3,
            t_span=(0, 4 / 490.2),
            fidelity="switched",
            initial_state={"shaft.speed": 17.9 * sign},
        )
        _, tau = r.cycle_average("damper.torque")
        _, w = r.cycle_average("shaft.speed")
        out.append((tau[-1], w[-1]))
    (t1, w1), (t2, w2) = out
    assert np.sign(t1) == -np.sign(t2)
    assert t1 == pytest.approx(-t2, rel=1e-6)
    assert w1 == pytest.approx(-w2, rel=1e-6)


def test_high_frequency_loses_damping_at_low_duty():
    """At 20 kHz (period < L/R) the damper current cannot build up within each pulse."""
    rig = paper.test_rig().with_parameters({"pwm.frequency": 20e3})
    sw = simulate(
        rig, u=0.2, t_span=(0, 40 / 20e3), fidelity="switched", initial_state={"shaft.speed": 18.0}
    )
    d = derive_symbolic(rig)
    dr = rig.pwm.quantize(rig.damper.control.duties(0.2)[0])
    d_av = float(d["damping"].subs({d["D_r"]: dr, d["D_d"]: 0}).subs(rig.values))
    _, tau = sw.cycle_average("damper.torque")
    _, w = sw.cycle_average("shaft.speed")
    assert -tau[-1] / w[-1] < 0.6 * d_av
    losses = sw.ledger.losses_by_kind()
    assert losses["avalanche"] > 0.1 * sw.ledger.E_rege
    _ = sp
