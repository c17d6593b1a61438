"""The paper's rig experiment: shooting finds a true periodic steady state, and the
paper's formulas agree with the models they are applied to."""

import numpy as np
import pytest
from cosim.models import paper

from cosim.compiled import compile_system
from cosim.errors import ParameterError
from cosim.simulation import simulate
from cosim.studies.rig import periodic_steady_state, rig_experiment, rig_point

F_ARDUINO = paper.ARDUINO_PWM_HZ


def _rig(f_pwm):
    return paper.test_rig().with_parameters({"pwm.frequency": f_pwm})


def _no_load(system):
    cs = compile_system(system)
    driver = next(c for c in cs.couplings if c.name != system.damper.motor)
    return {"shaft.speed": system.value("supply.voltage") / driver.emf_per_speed}


def _one_period(system, u: float, state: dict[str, float]):
    """One PWM period of the switched engine from ``state``."""
    return simulate(
        system, u=u, t_span=(0.0, system.pwm.period), fidelity="switched", initial_state=state
    )


def _rel(state, names):
    return np.array([max(abs(state[n]), 1e-3) for n in names])


@pytest.fixture(scope="module")
def pss_pairs():
    """Averaged and switched periodic steady states at (f_pwm, u)."""
    out = {}
    for f, u in ((F_ARDUINO, 0.3), (20e3, 0.8)):
        system = _rig(f)
        av = periodic_steady_state(system, u=u, fidelity="averaged", initial_state=_no_load(system))
        sw = periodic_steady_state(system, u=u, fidelity="switched", initial_state=av.state)
        out[(f, u)] = (system, av, sw)
    return out


@pytest.mark.parametrize("key", [(F_ARDUINO, 0.3), (20e3, 0.8)])
def test_shooting_returns_a_periodic_state(pss_pairs, key):
    system, av, sw = pss_pairs[key]
    assert sw.converged and sw.distance <= sw.tolerance
    names = sw.periodic_states
    assert set(names) == {"driver.i", "damper.i", "shaft.speed"}  # the angle only drifts
    # One more period from the reported state comes back to it.
    r = _one_period(system, key[1], sw.state)
    x0 = np.array([sw.state[n] for n in names])
    x1 = np.array([r[n][-1] for n in names])
    assert np.all(np.abs(x1 - x0) / _rel(sw.state, names) < 1e-7)
    # ... and the averaged start was not periodic for the switched map: shooting moved it.
    r0 = _one_period(system, key[1], av.state)
    start_mismatch = max(abs(r0[n][-1] - av.state[n]) / _rel(av.state, [n])[0] for n in names)
    assert start_mismatch > 1e3 * np.max(np.abs(x1 - x0) / _rel(sw.state, names))
    # Newton needs a handful of periods, where period-by-period iteration would need
    # about τ_mech / T of them (~20 at 490 Hz, ~800 at 20 kHz) per decade of accuracy.
    assert sw.periods <= 16


def test_periodic_state_balances_energy_over_one_period(pss_pairs):
    for system, _av, sw in pss_pairs.values():
        led = sw.result.ledger
        supply = sum(led.inputs.values())
        # Periodic: nothing is stored over a period, the supply feeds losses and load.
        assert abs(sum(led.stored.values())) < 1e-6 * supply
        assert abs(led.residual) < 1e-9 * supply
        assert led.E_rege == pytest.approx(
            sw.result.cycle["p_rege"][0] * system.pwm.period, rel=1e-9
        )


def test_averaged_shooting_agrees_with_long_integration():
    system = _rig(F_ARDUINO)
    av = periodic_steady_state(system, u=0.3, fidelity="averaged", initial_state=_no_load(system))
    # 0.6 s is ~15 mechanical time constants: plain integration settles to 1e-6.
    long = simulate(system, u=0.3, t_span=(0.0, 0.6), fidelity="averaged")
    assert long["shaft.speed"][-1] == pytest.approx(av.state["shaft.speed"], rel=1e-6)


def test_paper_formula_on_averaged_currents_is_the_averaged_damping(pss_pairs):
    for system, av, _sw in pss_pairs.values():
        u = av.result["u"][0]
        p = rig_point(system, av, u)
        ss = av.result.steady_state(fraction=1.0)
        assert p.damping == pytest.approx(ss["damping"], rel=1e-9)
        # The formula's ω, (V_bb − I₁R_m)/(n k), is the simulated speed.
        assert p.speed == pytest.approx(ss["speed"], rel=1e-9)


def test_formula_speed_is_the_mean_speed_at_periodic_steady_state(pss_pairs):
    # The driver inductor's mean voltage vanishes over a period: V_bb = I₁R_m + n k ω̄.
    for system, _av, sw in pss_pairs.values():
        p = rig_point(system, sw, sw.result["u"][0])
        cs = compile_system(system)
        nk = next(c for c in cs.couplings if c.name == "driver").emf_per_speed
        omega = (system.value("supply.voltage") - p.i1 * system.value("driver.resistance")) / nk
        assert omega == pytest.approx(p.speed, rel=1e-7)


@pytest.fixture(scope="module")
def experiment():
    return rig_experiment(f_pwm=(F_ARDUINO,), us=(0.0, 0.3, 0.5, 0.7, 1.0))


def test_switched_at_arduino_pwm_is_close_to_averaged_for_mid_u(experiment):
    errs = {round(e["u"], 3): e for e in experiment.errors()}
    for u in (0.3, 0.7):
        assert abs(errs[u]["damping"]) < 0.03
        assert abs(errs[u]["p_rege_norm"]) < 0.06
    # Where nothing switches (u = 0: open, u = 0.5: D_r = 1, u = 1: D_d = 1), the
    # averaged model is exact.
    for u in (0.0, 0.5, 1.0):
        assert abs(errs[u]["damping"]) < 1e-6
        assert abs(errs[u]["p_rege_norm"]) < 1e-6


def test_damping_rises_with_u_and_regeneration_peaks_at_u_r(experiment):
    for run in experiment.runs:
        d = [p.damping for p in run.points]
        assert all(b > a for a, b in zip(d, d[1:], strict=False))
        pn = {round(p.u, 3): p.p_rege_norm for p in run.points}
        assert pn[0.5] == max(pn.values())


def test_true_load_power_is_at_least_the_formulas(experiment):
    # Mean of i² ≥ square of the mean: the paper's I_r² R_l misses the ripple.
    for run in experiment.runs:
        for p in run.points:
            assert p.p_load_over_speed2 >= p.p_rege_norm * (1 - 1e-9)


def test_json_shape(experiment):
    out = experiment.to_dict()
    assert set(out) == {"system", "runs"} and out["system"] == "test_rig"
    assert {(r["f_pwm"], r["fidelity"]) for r in out["runs"]} == {
        (F_ARDUINO, "switched"),
        (F_ARDUINO, "averaged"),
        (F_ARDUINO, "cycle"),
    }
    keys = {"u", "damping", "p_rege_norm", "p_load_over_speed2", "speed", "i1", "i2", "i_r"}
    for r in out["runs"]:
        assert set(r) == {"f_pwm", "fidelity", "points"}
        assert [p["u"] for p in r["points"]] == [0.0, 0.3, 0.5, 0.7, 1.0]
        for p in r["points"]:
            assert set(p) == keys | {"converged"} and p["converged"] is True
            assert all(isinstance(p[k], float) for k in keys)
    diag = experiment.to_dict(diagnostics=True)["shooting"]
    assert len(diag) == 15 and all(d["converged"] for d in diag)


def test_report_files(experiment, tmp_path):
    files = experiment.write(tmp_path)
    for f in files.values():
        assert (tmp_path / f.rsplit("/", 1)[-1]).stat().st_size > 0
    assert "f_pwm" in experiment.summary() or "Hz" in experiment.summary()


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"f_pwm": 0.0}, "f_pwm"),
        ({"f_pwm": ()}, "f_pwm"),
        ({"us": (1.5,)}, "u"),
        ({"us": (float("nan"),)}, "u"),
        ({"fidelities": ("exact",)}, "fidelity"),
        ({"params": {"load.resistance": -1.0}}, "load.resistance"),
    ],
)
def test_bad_input_names_the_parameter(kw, name):
    with pytest.raises(ParameterError) as exc:
        rig_experiment(**kw)
    msg = str(exc.value)
    assert name in msg and "\n" not in msg


def test_shooting_rejects_unknown_state():
    with pytest.raises(ParameterError, match="shaft.sped"):
        periodic_steady_state(_rig(F_ARDUINO), u=0.3, initial_state={"shaft.sped": 1.0})


def test_switched_shooting_agrees_with_plain_integration(pss_pairs):
    # Integrating ~10 mechanical time constants (0.4 s, 196 periods at 490.2 Hz) from the
    # averaged state reaches the same cycle averages that shooting found in a few periods.
    system, av, sw = pss_pairs[(F_ARDUINO, 0.3)]
    T = system.pwm.period
    r = simulate(system, u=0.3, t_span=(0.0, 196 * T), fidelity="switched", initial_state=av.state)
    full = np.diff(np.append(r.cycle["t"], r.t[-1])) > 0.5 * T
    last = np.flatnonzero(full)[-1]
    for name, rel in (("shaft.speed", 1e-6), ("damper.i", 1e-5), ("driver.i", 1e-5)):
        assert r.cycle[name][last] == pytest.approx(sw.result.cycle[name][0], rel=rel)
    # ... while the averaged state itself is measurably off (the model error, not noise).
    assert abs(av.state["shaft.speed"] / sw.result.cycle["shaft.speed"][0] - 1) > 1e-4
