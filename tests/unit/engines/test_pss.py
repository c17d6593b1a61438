"""Periodic steady state by shooting (cosim.engines.pss) and how failures are reported.

- the exact monodromy of a switched period (segment transitions and saltation matrices
  at commutations) equals central differences of the one-period map;
- at 100 kHz and u = 0.4 (avalanche clamp every period, the averaged start far from the
  switched steady state) shooting converges to a state the map returns to, regenerating
  no more than the continuous regenerative connection (u = 0.5) does;
- a search stopped early is reported as not converged in every output of ``cosim rig``
  (JSON, CSV, text, exit status).
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pandas as pd
import pytest
from cosim.models import paper

import cosim.studies.rig as rig
from cosim.cli import main
from cosim.compiled import compile_system
from cosim.engines.pss import averaged_monodromy, periodic_steady_state, switched_monodromy
from cosim.inputs import make_schedule
from cosim.simulation import simulate


def _period(system, u, x):
    cs = compile_system(system)
    T = system.pwm.period
    r = simulate(
        system,
        u=u,
        t_span=(0.0, T),
        fidelity="switched",
        initial_state=dict(zip(cs.state_names, x, strict=True)),
    )
    return np.array([r[n][-1] for n in cs.state_names]), r


def test_exact_monodromy_equals_central_differences():
    system = paper.test_rig(f_pwm=20e3)
    cs = compile_system(system)
    u = 0.3
    x = cs.x0.astype(float).copy()
    x[cs.shaft_index] = 20.5
    x[cs.state_names.index("driver.i")] = 0.04
    _, r = _period(system, u, x)
    assert any(":" in k for k in r.events.kinds)  # commutations inside the period
    M = switched_monodromy(cs, r, make_schedule(system, (0.0, 1.0), u=u).at(0.0))
    assert M is not None
    live = [cs.state_names.index(n) for n in ("driver.i", "damper.i", "shaft.speed")]
    for j in live:
        h = 1e-6 * max(abs(x[j]), 1e-2)
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        col = (_period(system, u, xp)[0] - _period(system, u, xm)[0]) / (2 * h)
        np.testing.assert_allclose(M[live, j], col[live], rtol=1e-5, atol=1e-7)


def _averaged_period(system, u, x):
    cs = compile_system(system)
    r = simulate(
        system,
        u=u,
        t_span=(0.0, system.pwm.period),
        fidelity="averaged",
        initial_state=dict(zip(cs.state_names, x, strict=True)),
    )
    return np.array([r[n][-1] for n in cs.state_names]), r


@pytest.mark.parametrize("u", [0.3, 0.8])
def test_averaged_monodromy_equals_central_differences(u):
    system = paper.test_rig(f_pwm=490.2)
    cs = compile_system(system)
    x = cs.x0.astype(float).copy()
    x[cs.shaft_index] = 15.0
    _, r = _averaged_period(system, u, x)
    j = cs.shaft_index
    M = averaged_monodromy(cs, r, make_schedule(system, (0.0, 1.0), u=u).at(0.0), [j])
    assert M is not None
    h = 1e-5 * abs(x[j])
    xp, xm = x.copy(), x.copy()
    xp[j] += h
    xm[j] -= h
    col = (_averaged_period(system, u, xp)[0] - _averaged_period(system, u, xm)[0]) / (2 * h)
    np.testing.assert_allclose(M[0, 0], col[j], rtol=1e-7)
    assert M[0, 0] < 1.0  # the shaft's slow pole contracts


@pytest.mark.parametrize("u", [0.0, 0.3, 0.8, 1.0])
def test_averaged_equilibrium_is_a_fixed_point_of_the_period_map(u):
    # Started at the driver's no-load speed, where other diodes conduct than at the
    # equilibrium: the period map returns the equilibrium to itself.
    system = paper.test_rig(f_pwm=490.2)
    cs = compile_system(system)
    av = periodic_steady_state(
        system, u=u, fidelity="averaged", initial_state={"shaft.speed": 24.0}
    )
    assert av.converged
    x = np.array([av.state[n] for n in cs.state_names])
    fx, _ = _averaged_period(system, u, x)
    assert fx[cs.shaft_index] == pytest.approx(x[cs.shaft_index], rel=1e-12)


@pytest.mark.parametrize("u", [0.0, 1.0])
def test_without_switching_the_averaged_equilibrium_is_the_switched_steady_state(u):
    # One configuration all period: at rest every inductor voltage is zero, which is
    # what the L -> 0 limit imposes, so the switched map returns the averaged state.
    system = paper.test_rig(f_pwm=5000.0)
    cs = compile_system(system)
    av = periodic_steady_state(
        system, u=u, fidelity="averaged", initial_state={"shaft.speed": 24.0}
    )
    x = np.array([av.state[n] for n in cs.state_names])
    fx, _ = _period(system, u, x)
    live = [cs.state_names.index(n) for n in ("driver.i", "damper.i", "shaft.speed")]
    np.testing.assert_allclose(fx[live], x[live], rtol=1e-9, atol=1e-12)


def test_shooting_converges_at_100_khz_where_the_averaged_start_is_far():
    system = paper.test_rig(f_pwm=1e5)
    cs = compile_system(system)
    w0 = {"shaft.speed": system.value("supply.voltage") / cs.couplings[0].emf_per_speed}
    pts = {}
    for u in (0.4, 0.5):
        av = periodic_steady_state(system, u=u, fidelity="averaged", initial_state=w0)
        sw = periodic_steady_state(system, u=u, fidelity="switched", initial_state=av.state)
        assert sw.converged and sw.monodromy == "exact"
        x0 = np.array([sw.state[n] for n in cs.state_names])
        x1, _ = _period(system, u, x0)
        names = sw.periodic_states
        idx = [cs.state_names.index(n) for n in names]
        assert np.all(np.abs(x1[idx] - x0[idx]) <= 1e-7 * np.maximum(np.abs(x0[idx]), 1e-3))
        pts[u] = rig.rig_point(system, sw, u)
    assert pts[0.4].p_rege_norm <= pts[0.5].p_rege_norm
    assert pts[0.4].p_load_over_speed2 <= pts[0.5].p_load_over_speed2


def test_stopped_search_is_not_converged():
    system = paper.test_rig(f_pwm=20e3)
    pss = periodic_steady_state(system, u=0.3, initial_state={"shaft.speed": 5.0}, max_iterations=0)
    assert not pss.converged and pss.distance > pss.tolerance
    assert pss.diagnostics()["converged"] is False


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_max_iterations_must_be_a_count(bad):
    from cosim.errors import ParameterError

    with pytest.raises(ParameterError, match="max_iterations"):
        periodic_steady_state(paper.test_rig(), u=0.3, max_iterations=bad)


def test_cli_marks_points_that_did_not_converge_and_exits_nonzero(monkeypatch, tmp_path, capsys):
    stopped = functools.partial(rig.periodic_steady_state, max_iterations=0)
    monkeypatch.setattr(rig, "periodic_steady_state", stopped)
    with pytest.raises(SystemExit) as exc:
        main(["rig", "--f-pwm", "20000", "--u", "0.3", "--json", "--out", str(tmp_path)])
    assert exc.value.code == 1
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    points = [p for r in out["runs"] for p in r["points"]]
    assert points and all(p["converged"] is False for p in points)
    assert "did not converge" in captured.err and len(captured.err.strip().splitlines()) == 1
    csv = pd.read_csv(tmp_path / "rig.csv")
    assert not csv["converged"].any()
    saved = json.loads((tmp_path / "rig.json").read_text())
    assert all(p["converged"] is False for r in saved["runs"] for p in r["points"])
    with pytest.raises(SystemExit):
        main(["rig", "--f-pwm", "20000", "--u", "0.3", "--out", str(tmp_path / "t")])
    assert "NOT CONVERGED" in capsys.readouterr().out


def test_cli_rig_takes_a_model_file(tmp_path, capsys):
    from pathlib import Path

    model = Path(__file__).parents[3] / "models" / "examples" / "test_rig.toml"
    code = main(
        ["rig", str(model), "--f-pwm", "490.2", "--u", "0.3", "--json", "--out", str(tmp_path)]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    runs = {r["fidelity"]: r["points"] for r in out["runs"]}
    (p_sw,), (p_av,) = runs["switched"], runs["averaged"]
    assert p_sw["converged"] and p_av["converged"]
    # The file is the built-in rig: the same point as the built-in system.
    ref = rig.rig_experiment(f_pwm=(490.2,), us=(0.3,))
    assert p_sw["damping"] == pytest.approx(ref.runs[0].points[0].damping, rel=1e-9)


def test_cli_rig_refuses_a_system_without_a_driver(capsys):
    code = main(["rig", "pendulum_ideal_via", "--u", "0.3", "--out", ""])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "driver" in err[0]


def test_rig_text_names_each_quantity_and_how_errors_are_defined(tmp_path, capsys):
    code = main(["rig", "--f-pwm", "490.2", "--u", "0.3", "--out", str(tmp_path)])
    assert code == 0
    text = capsys.readouterr().out
    assert "p_rege_norm: the paper's n²k²I_r²R_l/(V_bb − I₁R_m)² on cycle-average currents" in text
    assert "p_load_over_speed2: mean load power / (mean speed)²" in text
    assert "(averaged − switched)/|switched| of d" in text
    assert "p_rege_norm error" in text and "P_rege/ω² error" not in text


def test_progress_bar_counts_the_points(capsys):
    rig.rig_experiment(f_pwm=(490.2,), us=(0.5, 1.0), progress=True)
    err = capsys.readouterr().err
    assert "rig" in err and "2/2" in err


def test_switched_shooting_at_20_khz_agrees_with_a_long_plain_run():
    """0.5 s (~12 mechanical time constants, 10 000 periods) from the averaged state."""
    system = paper.test_rig(f_pwm=20e3)
    av = periodic_steady_state(
        system, u=0.3, fidelity="averaged", initial_state={"shaft.speed": 20.0}
    )
    sw = periodic_steady_state(system, u=0.3, fidelity="switched", initial_state=av.state)
    assert sw.converged
    r = simulate(system, u=0.3, t_span=(0.0, 0.5), fidelity="switched", initial_state=av.state)
    last = -2  # the last full period
    for name in ("shaft.speed", "damper.i", "driver.i"):
        assert r.cycle[name][last] == pytest.approx(sw.result.cycle[name][0], rel=2e-5)
    # The start was measurably off: the agreement is the settling, not the start.
    assert abs(av.state["shaft.speed"] / sw.result.cycle["shaft.speed"][0] - 1) > 1e-2


def test_one_compilation_serves_every_pwm_frequency(monkeypatch):
    import cosim.compiled as compiled

    count = [0]
    init = compiled.CompiledSystem.__init__

    def counting(self, system):
        count[0] += 1
        init(self, system)

    monkeypatch.setattr(compiled.CompiledSystem, "__init__", counting)
    ex = rig.rig_experiment(f_pwm=(490.2, 20e3), us=(0.3,), system=paper.test_rig())
    assert count[0] == 1
    # The shared tables give what a system compiled at 20 kHz on its own gives.
    own = rig.rig_experiment(f_pwm=(20e3,), us=(0.3,), system=paper.test_rig(f_pwm=20e3))
    assert count[0] == 2
    shared = next(r for r in ex.runs if r.f_pwm == 20e3 and r.fidelity == "switched")
    assert shared.points[0].damping == pytest.approx(own.runs[0].points[0].damping, rel=1e-12)
