"""The averaged engine's held diode patterns and their events (cosim.engines.averaged).

Between events every gate pattern keeps its diodes, so the right-hand side is smooth;
an event stops the integration where a held diode would become inconsistent. Checked
here against closed forms and physical invariants:

- a diode rectifier charging a battery starts conducting where the back-EMF, divided by
  the bleed resistor, reaches the cell voltage plus the diode drop; before that the
  shaft spins up as ``J ω̇ = τ − k² ω / (R_m + R_p)``, so the instant is known in closed
  form;
- the settled (L -> 0) solution of a gate pattern is unique: every starting guess of the
  diode search gives the same consistent, steady solution (the search used to cycle on
  the pendulum at speed reversal and return an unsettled 95 A);
- the energy ledger closes across pattern-change events, and holding the diodes changes
  the trajectory only within the integration tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cosim.models import get_system
from cosim.models.files import loads

from cosim.compiled import compile_system
from cosim.engines.averaged import AveragedModel, simulate_averaged
from cosim.engines.events import diode_margins
from cosim.engines.run import make_run
from cosim.inputs import make_schedule

R_M, R_P, K_M, V_OC, R_I, V_F, J, TAU = 2.0, 100.0, 0.2, 6.0, 0.5, 0.7, 0.01, 1.0

RECTIFIER = f"""
format = 1

[system]
name = "rectifier_battery"
description = "Damper motor with a bleed resistor charging a battery through one diode."
u = 0.0

[parameters]
R_m = {{ value = {R_M}, unit = "Ω", range = [0.0, inf], source = "test", description = "armature" }}
R_p = {{ value = {R_P}, unit = "Ω", range = [0.0, inf], source = "test", description = "bleed" }}
k_m = {{ value = {K_M}, unit = "N·m/A", range = [0.0, inf], source = "test", description = "k_t" }}
V_oc = {{ value = {V_OC}, unit = "V", range = [0.0, inf], source = "test", description = "cell" }}
R_i = {{ value = {R_I}, unit = "Ω", range = [0.0, inf], source = "test", description = "cell" }}
J = {{ value = {J}, unit = "kg·m²", range = [0.0, inf], source = "test", description = "inertia" }}

[circuit]
ground = ["B"]
elements = [
    {{ type = "DCMotor", name = "damper", nodes = ["A", "B"], resistance = "R_m", inductance = 1e-3, torque_constant = "k_m", gear_ratio = 1.0 }},
    {{ type = "Resistor", name = "bleed", nodes = ["A", "B"], resistance = "R_p" }},
    {{ type = "Diode", name = "D1", nodes = ["A", "X"], forward_voltage = {V_F}, on_resistance = 0.01, off_resistance = 1e6 }},
    {{ type = "Battery", name = "store", nodes = ["X", "B"], open_circuit_voltage = "V_oc", internal_resistance = "R_i" }},
]

[mechanism]
name = "shaft"
states = [
    {{ name = "angle", unit = "rad", initial = 0.0 }},
    {{ name = "speed", unit = "rad/s", initial = 0.0 }},
]
inputs = [
    {{ name = "tau", range = [-10.0, 10.0], unit = "N·m", description = "applied", default = 1.0 }},
]
shaft = "speed"

[mechanism.equations]
angle = "speed"
speed = "(tau + tau_damper) / J"

[mechanism.work]
applied = "tau*speed"

[mechanism.stored]
kinetic = "J*speed**2/2"

[pwm]
frequency = 20e3

[control]
scheme = "hybrid"
u_r = 0.5

[damper]
motor = "damper"
storage = "store"
gate_logic = "hybrid_bridge"
"""


def _run(system, t_end, *, u=0.0, inputs=None, control_rate=50.0, **kw):
    schedule = make_schedule(system, (0.0, t_end), u=u, inputs=inputs, control_rate=control_rate)
    return simulate_averaged(make_run(system, schedule, (0.0, t_end)), **kw)


@pytest.fixture(scope="module")
def rectifier():
    return loads(RECTIFIER, source="<test rectifier>")


@pytest.fixture(scope="module")
def rectifier_run(rectifier):
    return _run(rectifier, 0.6, inputs={"tau": TAU})


def test_rectifier_onset_event_at_closed_form_instant(rectifier_run):
    # Blocking diode at zero current: v_A = k ω R_p / (R_m + R_p) reaches V_oc + V_f.
    w_on = (V_OC + V_F) * (R_M + R_P) / (R_P * K_M)
    c = K_M**2 / (R_M + R_P)  # bleed damping before onset [N·m·s/rad]
    assert w_on < TAU / c
    t_on = -J / c * math.log(1.0 - c * w_on / TAU)
    times = rectifier_run.stats["diode_event_times"]
    assert len(times) == 1, times
    # The 1 MΩ leakage of the blocking diode shifts the onset by ~R_m / 1 MΩ.
    assert times[0] == pytest.approx(t_on, rel=1e-5)
    w = np.interp(times[0], rectifier_run.t, rectifier_run["shaft.speed"])
    assert w == pytest.approx(w_on, rel=1e-5)


def test_rectifier_conducts_only_after_onset_and_charges(rectifier_run):
    t_ev = rectifier_run.stats["diode_event_times"][0]
    t, i = rectifier_run.t, np.asarray(rectifier_run["D1.i"])
    assert np.all(np.abs(i[t < t_ev * (1 - 1e-6)]) < 1e-5)  # leakage only [A]
    after = t > t_ev * (1 + 1e-3)
    assert np.all(i[after] > 0.0)
    # Conducting: i = (v_A − V_oc − V_f)/(R_on + R_i) with v_A from the motor and bleed.
    w = np.asarray(rectifier_run["shaft.speed"])[after]
    g = 1 / R_M + 1 / R_P + 1 / (0.01 + R_I)
    v_a = (K_M * w / R_M + (V_OC + V_F) / (0.01 + R_I)) / g
    np.testing.assert_allclose(i[after], (v_a - V_OC - V_F) / (0.01 + R_I), rtol=1e-4, atol=1e-6)


def test_rectifier_ledger_closes_across_the_event(rectifier_run):
    led = rectifier_run.ledger
    work = TAU * float(rectifier_run["shaft.angle"][-1])  # constant torque's work [J]
    assert rectifier_run.stats["diode_events"] == 1
    assert abs(led.residual) < 1e-8 * work
    assert led.E_rege > 0.0


def test_settled_solution_unique_from_any_starting_pattern():
    """Every seed of the diode search ends at the same steady, consistent solution."""
    system = get_system("pendulum_ideal_via").with_scheme("regenerative")
    cs = compile_system(system)
    cc = cs.circuit
    gates = {"S1": False, "S2": False, "S3": False, "S4": True}
    rng = np.random.default_rng(1)
    seeds = [tuple(bool(b) for b in rng.integers(0, 2, cs.diode_count)) for _ in range(20)]
    # The pendulum's speed-reversal state, where a search that held the inductor currents
    # (before the L -> 0 search was the only one) cycled.
    s3_body = [cc.circuit.branches[k].name for k in cc.diode_index].index("S3.body_diode")
    seeds.append(tuple(j == s3_body for j in range(cs.diode_count)))
    for speed in (-9.07759e-3, 0.5, -3.0, 40.0):
        X = cs.x0.copy()
        X[cs.shaft_index] = speed
        currents = []
        for seed in seeds:
            model = AveragedModel(cs)
            model._diodes_memo[tuple(sorted(gates.items())) + (speed >= 0,)] = seed
            ps = model.settle(X, gates)
            cfg = cc.configuration(cs.key(gates, ps.diodes))
            # Steady: no inductor voltage; consistent: every margin non-negative.
            v_l = (cfg.Ae[model.ind] @ ps.X + cfg.be[model.ind]) * cc.dyn_values[model.ind]
            assert np.max(np.abs(v_l)) < 1e-9  # [V]
            assert np.min(diode_margins(cs, cfg.G @ ps.X + cfg.h, cfg, ps.diodes)) >= 0.0
            currents.append(ps.X[model.ind])
        np.testing.assert_allclose(currents, [currents[0]] * len(currents), rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def pendulum_replay():
    from cosim.optimal.cases import optimize

    case = optimize(get_system("pendulum_ideal_via"), scheme="regenerative")
    system = case.replay_system()
    inputs = {k: v for k, v in case.commands.items() if k != "u"}
    kw = {"u": case.commands["u"], "inputs": inputs, "control_rate": case.task.control_rate}
    held = _run(system, case.task.t_final, **kw)
    free = _run(system, case.task.t_final, hold_diodes=False, **kw)
    return case, held, free


def test_pendulum_regenerative_replay_ledger_and_effort(pendulum_replay):
    _, held, _ = pendulum_replay
    led = held.ledger
    assert held.stats["diode_events"] >= 1  # the ledger is integrated across events
    assert held.stats["unheld_intervals"] == 0
    assert abs(led.residual) < 1e-7 * led.E
    assert 0.0 < led.E_rege < led.E
    # The replay used to stall at speed reversal (> 10⁵ evaluations); bound the effort.
    assert held.stats["rhs_calls"] < 20_000


def test_pendulum_held_and_unheld_agree(pendulum_replay):
    case, held, free = pendulum_replay
    q = case.state_names[case.q_index]
    # Compare at the output instants both runs share (events split segments).
    th, tf = np.round(held.t, 12), np.round(free.t, 12)
    _, ih, jf = np.intersect1d(th, tf, return_indices=True)
    assert len(ih) > 100
    assert np.max(np.abs(np.asarray(held[q])[ih] - np.asarray(free[q])[jf])) < 1e-6  # [rad]
    assert held.ledger.E_rege == pytest.approx(free.ledger.E_rege, rel=1e-6)
    assert held.ledger.E == pytest.approx(free.ledger.E, rel=1e-6)


def test_rectifier_onset_agrees_with_switched_engine_at_low_inductance(rectifier, rectifier_run):
    """The switched engine (diode commutation as its own state event) at L = 10 µH."""
    from cosim.simulation import simulate

    low_l = rectifier.with_parameters({"damper.inductance": 1e-5})
    sw = simulate(low_l, u=0.0, inputs={"tau": TAU}, t_span=(0.0, 0.6), fidelity="switched")
    on = [t for t, k in zip(sw.events.times, sw.events.kinds, strict=True) if k == "D1:on"]
    assert len(on) == 1
    # The current lags the EMF by L / (R_m + R_p) = 0.1 µs; the onset moves as much.
    assert rectifier_run.stats["diode_event_times"][0] == pytest.approx(on[0], abs=1e-6)
    assert rectifier_run.ledger.E_rege == pytest.approx(sw.ledger.E_rege, rel=1e-4)
