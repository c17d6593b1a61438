"""The cycle fidelity against the switched circuit it is derived from.

The cycle model drives the slow states with the switched circuit's exact cycle averages
at a frozen slow state (`cosim.engines.cycle`). Its steady states must meet the switched
periodic steady state (Newton shooting on the PWM period, which ngspice confirms) where
the paper's averaged model is off by up to +494 %; its transients the switched run; its
L -> 0 limit the averaged model; and its own error estimate must cover its error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim.models import paper

import cosim
from cosim.engines.pss import periodic_steady_state
from cosim.studies.rig import rig_experiment

#: The issue's accuracy: 1 %, or 1e-3 of the quantity's largest value over u.
REL, ABS = 0.01, 1e-3


def _close(value: float, reference: float, scale: float) -> bool:
    return abs(value - reference) <= max(REL * abs(reference), ABS * scale)


def _check_rig(f_pwm: float, us, gate_logic: str = "paper") -> None:
    system = paper.test_rig().with_gate_logic(gate_logic)
    ex = rig_experiment(f_pwm=f_pwm, us=us, system=system, fidelities=("switched", "cycle"))
    runs = {r.fidelity: r.points for r in ex.runs}
    keys = ("damping", "p_rege_norm", "p_load_over_speed2", "i2")
    scale = {k: max(abs(getattr(p, k)) for p in runs["switched"]) for k in keys}
    for sw, cy in zip(runs["switched"], runs["cycle"], strict=True):
        assert sw.converged and cy.converged, (f_pwm, sw.u)
        for k in keys:
            assert _close(getattr(cy, k), getattr(sw, k), scale[k]), (f_pwm, sw.u, k)


@pytest.mark.parametrize("f_pwm", [paper.ARDUINO_PWM_HZ, 20e3])
def test_rig_steady_state_matches_switched(f_pwm):
    """The fast-tier subset of the steady-state table (the paper's logic)."""
    _check_rig(f_pwm, (0.1, 0.5, 0.8))


@pytest.mark.slow
@pytest.mark.parametrize("gate_logic", ["paper", "freewheel"])
@pytest.mark.parametrize("f_pwm", [paper.ARDUINO_PWM_HZ, 2000.0, 5000.0, 20e3, 50e3, 100e3])
def test_rig_steady_state_table(f_pwm, gate_logic):
    """The issue's table: every u in 0, 0.1, ..., 1, both gate logics, 490.2 Hz to 100 kHz."""
    _check_rig(f_pwm, tuple(round(0.1 * k, 10) for k in range(11)), gate_logic)


def _loss_powers(pss) -> dict[str, float]:
    r = pss.result
    span = float(r.t[-1] - r.t[0])
    return {k: v / span for k, v in r.ledger.losses_by_kind().items()}


@pytest.mark.parametrize("f_pwm", [paper.ARDUINO_PWM_HZ, 20e3])
def test_losses_by_kind_match_switched(f_pwm):
    """Each loss kind at steady state: winding, channel, diode, avalanche, friction."""
    system = paper.test_rig(f_pwm=f_pwm)
    start = {"shaft.speed": 20.0}
    for u in (0.2, 0.8):
        sw = periodic_steady_state(system, u=u, initial_state=start)
        cy = periodic_steady_state(system, u=u, fidelity="cycle", initial_state=start)
        ls, lc = _loss_powers(sw), _loss_powers(cy)
        top = max(abs(v) for v in ls.values())
        for kind, p in ls.items():
            assert _close(lc.get(kind, 0.0), p, top), (u, kind, lc.get(kind), p)


def _step(f_pwm: float, t_end: float):
    system = paper.test_rig()
    w0 = system.value("supply.voltage") / 0.424
    start = periodic_steady_state(
        system, u=0.2, fidelity="averaged", initial_state={"shaft.speed": w0}
    ).state
    return cosim.compare(system, f_pwm=f_pwm, u=0.8, t_span=(0.0, t_end), initial_state=start)


@pytest.mark.parametrize("f_pwm", [paper.ARDUINO_PWM_HZ, 20e3])
def test_command_step_transient(f_pwm):
    """The demo's step u 0.2 -> 0.8: E_rege and η within 1 %, speed RMS within 0.3 %."""
    c = _step(f_pwm, 0.05)
    q = c.quantities
    for k in ("E_rege", "eta"):
        assert abs(q[k]["relative_error_cycle"]) <= 0.01, (k, q[k])
    assert c.trajectory["shaft.speed"]["cycle"]["relative_rms_error"] <= 0.003
    # Where the averaged model is off by more than the cycle model's estimate.
    if f_pwm > 1e4:
        assert abs(q["E_rege"]["relative_error"]) > 0.1


@pytest.mark.parametrize("f_pwm", [100.0, paper.ARDUINO_PWM_HZ, 20e3])
def test_error_estimate_covers_the_error(f_pwm):
    """The run's own estimate is at least its error in E_rege, η and the speed's RMS."""
    c = _step(f_pwm, 0.02)
    est = c.cycle.stats["error_estimate"]
    q = c.quantities
    assert abs(q["E_rege"]["relative_error_cycle"]) <= est
    assert abs(q["eta"]["relative_error_cycle"]) <= est
    assert c.trajectory["shaft.speed"]["cycle"]["relative_rms_error"] <= est


def test_low_pwm_frequency_is_marked():
    """At 100 Hz the speed ripples by ~3 % within a period: the run marks itself, and its
    speed trajectory is indeed off (the ripple it does not resolve)."""
    c = _step(100.0, 0.05)
    assert c.cycle.stats["trusted"] is False
    assert c.cycle.stats["error_parts"]["ripple"] > 0.01
    assert c.trajectory["shaft.speed"]["cycle"]["relative_rms_error"] > 0.005
    fast = cosim.simulate(paper.test_rig(f_pwm=20e3), u=0.3, t_span=(0, 0.5), fidelity="cycle")
    assert fast.stats["trusted"] is True


def test_small_inductance_limit_is_the_averaged_model():
    """L -> 0: the armature current settles within a sliver of the period; the exact cycle
    averages become the paper's L -> 0 averages (both keep the switches' resistances)."""
    system = paper.test_rig(f_pwm=paper.ARDUINO_PWM_HZ).with_parameters(
        {"damper.inductance": 1e-6, "driver.inductance": 1e-6}
    )
    start = {"shaft.speed": 20.0}
    for u in (0.2, 0.7):
        av = periodic_steady_state(system, u=u, fidelity="averaged", initial_state=start)
        cy = periodic_steady_state(system, u=u, fidelity="cycle", initial_state=start)
        for name in ("shaft.speed", "damper.i", "load.i"):
            a = av.result.mean(name)
            c = cy.result.mean(name)
            assert abs(c - a) <= 2e-3 * max(abs(a), 1e-3), (u, name, a, c)


def test_derived_from_the_model_file():
    """A new element in a model file changes the cycle results, with no code change,
    and the cycle model still meets the switched circuit."""
    from cosim.models.files import loads

    text = (Path(cosim.models.__file__).parent / "examples" / "test_rig.toml").read_text()
    bleed = '\n[[circuit.elements]]\ntype = "Resistor"\nname = "bleed"\nnodes = ["X", "Y"]\n'
    bleed += "resistance = 40.0\n"
    head, tail = text.split("# S1: A–X", 1)
    variant = loads(head + bleed + "\n# S1: A–X" + tail, source="bleed.toml")
    base = loads(text, source="test_rig.toml")
    start = {"shaft.speed": 20.0}
    d = {}
    for name, system in (("base", base), ("variant", variant)):
        cy = periodic_steady_state(system, u=0.7, fidelity="cycle", initial_state=start)
        sw = periodic_steady_state(system, u=0.7, initial_state=cy.state)
        d[name] = cy.result.mean("shaft.speed")
        assert abs(d[name] - sw.result.mean("shaft.speed")) <= 1e-3 * abs(d[name])
    assert abs(d["variant"] - d["base"]) > 1e-3 * abs(d["base"])


def test_table_is_shared_across_mechanical_parameters():
    """A new link inertia or friction reuses the tables; a new load rebuilds them."""
    from cosim.engines.cycle import cycle_model

    rig = paper.test_rig(f_pwm=20e3)
    key = cycle_model(rig).key
    assert cycle_model(rig.with_parameters({"shaft.gear_coupling": 1.0})).key == key
    assert cycle_model(rig.with_parameters({"damper.rotor_inertia": 2e-5})).key == key
    assert cycle_model(rig.with_parameters({"load.resistance": 50.0})).key != key
    assert cycle_model(rig.with_parameters({"pwm.frequency": 5e3})).key != key


def test_speed_slice_equals_the_table():
    """The contracted 1-D slice the integrator reads is the table's own interpolant."""
    from cosim.engines.cycle import cycle_model
    from cosim.engines.cycle_table import SpeedSlice

    model = cycle_model(paper.test_rig(f_pwm=20e3))
    tab = model.table(1, 25.0)
    for u in (0.0, 0.23, 0.5, 0.77, 1.0):
        u_eff = model.effective_command(u, 1)[0]
        sl = SpeedSlice(tab, u_eff)
        for w in (0.3, 7.0, 19.5):
            np.testing.assert_allclose(sl.at(w), tab(np.array([w, u_eff])), rtol=1e-12, atol=1e-14)


def test_low_pwm_steady_state_within_its_estimate():
    """At 100 Hz (3 % speed ripple) the steady state's period means still meet the
    switched ones to 1 %, and each point's estimate covers its error."""
    ex = rig_experiment(f_pwm=100.0, us=(0.2, 0.8), fidelities=("switched", "cycle"))
    runs = {r.fidelity: r.points for r in ex.runs}
    for sw, cy in zip(runs["switched"], runs["cycle"], strict=True):
        worst = max(
            abs(getattr(cy, k) / getattr(sw, k) - 1.0)
            for k in ("damping", "p_rege_norm", "p_load_over_speed2", "i2")
        )
        assert worst <= 0.01
        assert worst <= cy.shooting["error_estimate"]


def test_frozen_runs_stay_frozen_after_switched_runs():
    """The frozen copy shares no kernel forms with the live system: after a switched run
    of the same system, a frozen run still holds its speed."""
    from cosim.engines.cycle import cycle_model

    rig = paper.test_rig(f_pwm=paper.ARDUINO_PWM_HZ)
    cosim.simulate(rig, u=0.8, t_span=(0, 0.01), initial_state={"shaft.speed": 13.0})
    model = cycle_model(rig)
    X = model.cs.x0.astype(float).copy()
    X[model.cs.shaft_index] = 13.117
    means, _ = model.exact_means(X, 0.8, 1)
    assert means["shaft.speed"] == 13.117
