"""A MOSFET's conduction limit (an under-driven gate: saturation current I_sat, output
resistance R_s) on the test rig, mostly with the paper's hardware bridge (S3/S4 as body diodes).

With S1 held on (u = u_r: D_r = 1, D_d = 0) the load loop is the back-EMF E = n k ω behind
R_m, S1's two channels, R_l and S4's body diode, so the load current is
I_lin = (E − V_sd) / (R_m + 2 R_on + R_l + R_sd) until the limit binds, then I_sat
(rising at most E / R_s above it): min(I_lin, I_sat) as R_s → ∞. Both fidelities, the
ledger, the unlimited model (I_sat far above every current), the implicit integrator and
ngspice are checked.
"""

from __future__ import annotations

import cosim.models.paper as paper
import numpy as np
import pytest
from cosim.models.dampers import limit_conduction

from cosim.compiled import compile_system
from cosim.simulation import simulate
from cosim.spice import simulate_spice
from cosim.studies.rig import periodic_steady_state, rig_point

I_SAT = 0.04  # [A]: a third of the rig's unlimited load current at 10 V
SUPPLY = (2.0, 3.0, 6.0, 10.0)  # [V]: shaft speeds below and above the knee


def _rig(**params: float):
    base = paper.test_rig(f_pwm=490.2, resolution_bits=None).with_gate_logic("diode_s34")
    return base.with_parameters(params) if params else base


def _pss(system, u: float):
    """Averaged and switched periodic steady states of the rig, as rig points."""
    cs = compile_system(system)
    driver = next(c for c in cs.couplings if c.name != system.damper.motor)
    w0 = system.value("supply.voltage") / driver.emf_per_speed
    start = {cs.state_names[cs.shaft_index]: w0}
    av = periodic_steady_state(system, u=u, fidelity="averaged", initial_state=start)
    sw = periodic_steady_state(system, u=u, fidelity="switched", initial_state=av.state)
    assert av.converged and sw.converged
    return rig_point(system, av, u), rig_point(system, sw, u)


def _emf(system, speed: float) -> float:
    """Damper back-EMF n k ω [V] at shaft speed ``speed`` [rad/s]."""
    return system.value("damper.gear_ratio") * system.value("damper.torque_constant") * speed


def _linear_current(system, speed: float) -> float:
    """Load current [A] of the S1-on loop without a limit (closed form, module docstring)."""
    v = system.value
    r = (
        v("damper.resistance")
        + v("S1_Q1.on_resistance")
        + v("S1_Q2.on_resistance")
        + v("load.resistance")
        + v("S4.body_diode_resistance")
    )
    return (_emf(system, speed) - v("S4.body_diode_voltage")) / r


def test_load_current_is_the_lesser_of_the_linear_current_and_the_limit():
    # R_s at its largest (the leakage R_off): the plateau is flat to 0.1 % of I_sat.
    limited = limit_conduction(_rig(), I_SAT, 1e6)
    below = above = 0
    for v_bb in SUPPLY:
        s = limited.with_parameters({"supply.voltage": v_bb})
        av, sw = _pss(s, 0.5)
        i_lin = _linear_current(s, sw.speed)
        expected = min(i_lin, I_SAT)
        below += i_lin < 0.9 * I_SAT
        above += i_lin > 1.5 * I_SAT
        for p in (av, sw):
            assert abs(p.i_r - expected) < 1e-3 * I_SAT, (v_bb, p.i_r, expected)
        assert av.i_r == pytest.approx(sw.i_r, rel=1e-9)
        assert av.speed == pytest.approx(sw.speed, rel=1e-9)
    assert below >= 2 and above >= 2  # both sides of the knee were visited


def test_plateau_rises_no_faster_than_the_output_conductance():
    # The default R_s: above the knee the current exceeds I_sat by less than E / R_s.
    limited = limit_conduction(_rig(), I_SAT)
    r_s = limited.value("S1.saturation_resistance")
    for v_bb in (6.0, 10.0):
        s = limited.with_parameters({"supply.voltage": v_bb})
        av, sw = _pss(s, 0.5)
        for p in (av, sw):
            assert I_SAT < p.i_r < I_SAT + _emf(s, p.speed) / r_s, (v_bb, p.i_r)


@pytest.mark.parametrize("u", [0.3, 0.8])
def test_averaged_model_is_the_switched_limit_while_the_limit_binds(u):
    # L/R = 5 ns against a 2 ms period: the switched currents settle within each gate
    # pattern, as the averaged model assumes. u = 0.3 regenerates for D_r = 0.6 of the
    # period; u = 0.8 shorts the armature through S1 and S2 for D_d = 0.6 of it; the
    # armature current is held at I_sat whenever S1 conducts.
    s = limit_conduction(_rig(**{"damper.inductance": 1e-7}), I_SAT)
    av, sw = _pss(s, u)
    assert av.damping == pytest.approx(sw.damping, rel=1e-3)
    assert av.p_load_over_speed2 == pytest.approx(sw.p_load_over_speed2, rel=1e-3)
    d_r, _ = s.damper.control.duties(u)
    r_s = s.value("S1.saturation_resistance")
    for p in (av, sw):
        assert d_r * I_SAT < p.i2 < d_r * (I_SAT + _emf(s, p.speed) / r_s), p.i2


@pytest.mark.parametrize("u", [0.2, 0.5, 0.8])
def test_ledger_closes_and_books_the_limit_as_dissipation(u):
    # 20 kHz with the real inductance: the limit binds and the S1 turn-off avalanches.
    s = limit_conduction(paper.test_rig(f_pwm=20e3).with_gate_logic("diode_s34"), I_SAT)
    for fidelity, span in (("switched", 0.005), ("averaged", 0.05)):
        r = simulate(
            s, u=u, t_span=(0.0, span), fidelity=fidelity, initial_state={"shaft.speed": 18.0}
        )
        led = r.ledger
        assert abs(led.residual) < 1e-9 * abs(led.E), fidelity
        limiter = sum(v for k, v in led.dissipated.items() if k.endswith(":limiter"))
        assert limiter > 0.0
        # ... reported as a loss of the channel it limits (cosim.ledger.LOSS_KINDS).
        assert "limiter" not in led.losses_by_kind()
        assert led.losses_by_kind()["channel"] > limiter
        # Each limiter is passive at every instant, whether it limits or not.
        for q in ("S1_Q1", "S1_Q2", "S2_Q1", "S2_Q2"):
            p = sum(r[f"{q}.{b}.p"] for b in ("saturation", "limit_diode", "limit_offset"))
            assert np.min(p) > -1e-12, (fidelity, q)
        bound = I_SAT + _emf(s, float(np.max(r["shaft.speed"]))) / s.value(
            "S1.saturation_resistance"
        )
        assert np.max(np.abs(r["damper.i"])) < bound


@pytest.mark.parametrize(("fidelity", "span"), [("switched", 0.005), ("averaged", 0.1)])
def test_a_limit_above_every_current_changes_nothing(fidelity, span):
    # I_sat = 10 A against currents below 0.3 A: the limiter never blocks and the channel
    # keeps its R_DS(on), so the limited rig is the unlimited one.
    rig = paper.test_rig(f_pwm=20e3)
    start = {"shaft.speed": 18.0}
    ref, lim = (
        simulate(s, u=0.3, t_span=(0.0, span), fidelity=fidelity, initial_state=start)
        for s in (rig, limit_conduction(rig, 10.0))
    )
    for name in ("shaft.speed", "damper.i", "load.i"):
        scale = np.max(np.abs(ref[name]))
        assert np.max(np.abs(np.interp(ref.t, lim.t, lim[name]) - ref[name])) < 1e-8 * scale
    assert lim.ledger.E == pytest.approx(ref.ledger.E, rel=1e-9)
    assert lim.ledger.E_rege == pytest.approx(ref.ledger.E_rege, rel=1e-9)


@pytest.mark.slow
def test_implicit_integration_agrees_with_the_exact_propagator_through_the_limit():
    # The limiter's fast mode (L / R_s = 0.14 us) is stiff for an integrator: Radau with
    # the exact Jacobian must still track the closed-form propagation.
    s = limit_conduction(paper.test_rig(f_pwm=20e3), I_SAT)
    kw = dict(u=0.3, t_span=(0.0, 0.002), fidelity="switched", initial_state={"shaft.speed": 18.0})
    exact, radau = simulate(s, method="exact", **kw), simulate(s, method="solve_ivp", **kw)
    assert radau.stats["method"] == "solve_ivp"
    for name in ("damper.i", "shaft.speed"):
        scale = np.max(np.abs(exact[name]))
        assert np.max(np.abs(np.interp(exact.t, radau.t, radau[name]) - exact[name])) < 1e-6 * scale
    assert abs(radau.ledger.residual) < 1e-6 * radau.ledger.E


@pytest.mark.slow
@pytest.mark.requires_ngspice
@pytest.mark.parametrize("u", [0.2, 0.5, 0.8])
def test_limited_rig_agrees_with_ngspice(u):
    rig = limit_conduction(paper.test_rig(), I_SAT)
    period = rig.pwm.period
    t_end = 8 * period
    w0 = float(simulate(rig, u=u, t_span=(0.0, 0.6), fidelity="averaged")["shaft.speed"][-1])
    ref = simulate_spice(rig, u=u, t_stop=t_end, initial_speed=w0).cycle_averages(t_end / 2)
    start = {"shaft.speed": w0, "driver.i": 0.0, "damper.i": 0.0}
    sw = simulate(rig, u=u, t_span=(0.0, t_end), fidelity="switched", initial_state=start)
    inside = (sw.cycle["t"] >= ref["t0"] - 1e-9 * period) & (
        sw.cycle["t"] + period <= ref["t1"] + 1e-9 * period
    )
    for ours, theirs in (("damper.i", "damper.current"), ("load.i", "load_current")):
        mine = float(np.mean(sw.cycle[ours][inside]))
        assert mine == pytest.approx(ref[theirs], rel=1e-3), ours
    # The limit binds: the damper current is I_sat for the D_r share of the period.
    d_r, _ = rig.damper.control.duties(u)
    assert abs(ref["damper.current"]) == pytest.approx(d_r * I_SAT, rel=0.05)
