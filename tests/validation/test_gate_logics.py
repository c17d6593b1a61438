"""Gate-logic variants of the hybrid bridge: each variant's averaged model (derived from
its gate table) against its own switched engine, ledger closure, isolation of the
dynamic-braking intervals, and the two failures of the paper's logic the variants fix."""

from __future__ import annotations

import cosim.models.paper as paper
import numpy as np
import pytest
from cosim.models.dampers import GATE_LOGICS

from cosim.compiled import compile_system
from cosim.engines.averaged import AveragedModel
from cosim.simulation import simulate
from cosim.studies.rig import periodic_steady_state, rig_point

VARIANTS = tuple(GATE_LOGICS)


def _rig_pss(name: str, scheme: str, u: float, f_pwm: float, **params: float):
    s = paper.test_rig(f_pwm=f_pwm, resolution_bits=None).with_gate_logic(name)
    s = s.with_scheme(scheme)
    if params:
        s = s.with_parameters(params)
    cs = compile_system(s)
    driver = next(c for c in cs.couplings if c.name != s.damper.motor)
    w0 = s.value("supply.voltage") / driver.emf_per_speed
    av = periodic_steady_state(
        s, u=u, fidelity="averaged", initial_state={cs.state_names[cs.shaft_index]: w0}
    )
    sw = periodic_steady_state(s, u=u, fidelity="switched", initial_state=av.state)
    assert av.converged and sw.converged
    return s, av, sw


@pytest.mark.parametrize("scheme", ["hybrid", "dynamic"])
@pytest.mark.parametrize("name", VARIANTS)
def test_averaged_model_is_the_switched_limit_as_inductance_vanishes(name, scheme):
    # L/R = 5 ns against a 2 ms period: the switched currents settle within each gate
    # pattern, which is what the averaged model assumes.
    s, av, sw = _rig_pss(name, scheme, 0.3, 490.2, **{"damper.inductance": 1e-7})
    pa, ps = rig_point(s, av, 0.3), rig_point(s, sw, 0.3)
    assert pa.damping == pytest.approx(ps.damping, rel=1e-3)
    p_ref = max(abs(ps.p_load_over_speed2), 1e-3 * pa.damping)
    assert abs(pa.p_load_over_speed2 - ps.p_load_over_speed2) < 1e-3 * p_ref


@pytest.mark.parametrize("name", VARIANTS)
def test_ledger_closes_for_every_variant(name):
    # 20 kHz with the real inductance: avalanches (paper, isolated_dynamic) and
    # freewheeling (freewheel) both occur every period.
    s = paper.test_rig(f_pwm=20e3).with_gate_logic(name)
    for u in (0.2, 0.8):
        r = simulate(
            s, u=u, t_span=(0.0, 0.005), fidelity="switched", initial_state={"shaft.speed": 18.0}
        )
        led = r.ledger
        assert abs(led.residual) < 1e-9 * abs(led.E)


def _load_share(system, u: float, direction: int, intervals) -> list[float]:
    """Load power / damper electrical power in the gate patterns chosen by ``intervals``."""
    cs = compile_system(system)
    model = AveragedModel(cs)
    names = cs.circuit.branch_names
    load = [k for k, n in enumerate(names) if n.split(".")[0] == system.damper.storage]
    emf = names.index(f"{system.damper.motor}.emf")
    X = cs.x0.copy()
    X[cs.shaft_index] = direction * 20.0
    out = []
    for gates, _frac in system.pwm.pattern(system.damper.gate_duties(u, direction)):
        if intervals(gates):
            ps = model.settle(X, gates)
            out.append(float(np.sum(ps.power[load])) / abs(float(ps.power[emf])))
    return out


@pytest.mark.parametrize("direction", [1, -1])
def test_isolated_dynamic_intervals_have_no_path_to_the_load(direction):
    iso = paper.pendulum_ideal_via(f_pwm=490.2).with_gate_logic("isolated_dynamic")
    for scheme, u in (("dynamic", 0.4), ("hybrid", 0.8)):
        shares = _load_share(iso.with_scheme(scheme), u, direction, lambda g: g["S3"] and g["S4"])
        assert shares and max(abs(x) for x in shares) < 1e-6
    # The paper's logic under Scheme 1: while S2 is off the body diodes of S3/S4 rectify
    # into the load for forward motion (what the variant removes).
    if direction > 0:
        pap = paper.pendulum_ideal_via(f_pwm=490.2).with_scheme("dynamic")
        shares = _load_share(pap, 0.4, direction, lambda g: not g["S2"])
        assert shares and max(shares) > 0.1


def test_isolated_dynamic_replays_the_pendulum_dynamic_plan():
    from cosim.optimal.cases import optimize

    case = optimize(paper.pendulum_ideal_via(), scheme="dynamic")
    _, iso = case.replay("switched", f_pwm=490.2, gate_logic="isolated_dynamic")
    assert iso["E_rege"] < 0.01 * iso["E"]
    assert iso["final_error"] < 0.05
    assert abs(iso["residual"]) < 1e-9 * iso["E"]
    _, pap = case.replay("switched", f_pwm=490.2)
    assert pap["E_rege"] > 0.1 * pap["E"]  # the body-diode leak of the paper's logic
    assert pap["final_error"] > 3 * iso["final_error"]


def test_freewheel_keeps_the_averaged_model_at_20khz():
    # u = 0.2 (D_r = 0.4): the paper's logic cuts the armature current through an
    # avalanche clamp every period; freewheeling through S3-S4 keeps it flowing.
    out = {}
    for name in ("paper", "freewheel"):
        s, av, sw = _rig_pss(name, "hybrid", 0.2, 20e3)
        pa, ps = rig_point(s, av, 0.2), rig_point(s, sw, 0.2)
        out[name] = (pa.damping / ps.damping - 1.0, sw.result.ledger.losses_by_kind())
    err, losses = out["freewheel"]
    err_p, losses_p = out["paper"]
    assert abs(err) < 0.2
    assert err_p > 1.0
    # Only the 1 MΩ leakage of the blocking clamps is left.
    assert losses["avalanche"] < 1e-3 * losses_p["avalanche"]
