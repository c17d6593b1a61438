"""The averaged engine's compiled pattern forms (cosim.engines.averaged).

Each gate pattern's L -> 0 solution is compiled once into affine maps of the slow
states; the right-hand side evaluates them instead of settling the inductor currents.
Checked against the settle search it replaces (an independent linear solve per call),
against the physics of the settled solution (zero inductor voltage, Kirchhoff's
current law through the branch powers: they sum to zero with the sources), and against
the switched engine as L -> 0, where the averaging error must vanish linearly in L.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim.models import paper
from cosim.models.files import load

from cosim.compiled import compile_system
from cosim.engines.averaged import AveragedModel, HeldPattern
from cosim.engines.events import diode_margins
from cosim.studies.rig import rig_experiment

SUPERCAP = Path(__file__).parents[3] / "models" / "examples" / "test_rig_supercap.toml"


def _random_states(cs, rng, k=25):
    X = np.repeat(cs.x0[None, :].astype(float), k, axis=0)
    X[:, cs.shaft_index] = rng.uniform(-40.0, 40.0, k)
    for j, b in enumerate(cs.circuit.states):
        X[:, j] = rng.uniform(-3.0, 3.0, k) if b.kind == "inductor" else rng.uniform(0, 12, k)
    return X


def _settled(cs, X, cfg):
    """``(Xs, z, branch powers)`` of one configuration with the inductor currents of ``X``
    solved for zero inductor voltage (a linear solve of their rows of ``Ae``)."""
    ind = np.array([j for j, b in enumerate(cs.circuit.states) if b.kind == "inductor"], int)
    Xs = X.copy()
    Xs[ind] = 0.0
    A = cfg.Ae[ind][:, ind]
    Xs[ind] = np.linalg.solve(A, -(cfg.Ae[ind] @ Xs + cfg.be[ind]))
    z = cfg.G @ Xs + cfg.h
    return Xs, z, (cfg.v_rows @ z) * z[cs.circuit.nv :]


@pytest.mark.parametrize(
    "system", [paper.test_rig(f_pwm=20e3), load(SUPERCAP)], ids=["rig", "supercap"]
)
def test_compiled_averages_equal_a_fresh_settle_at_random_states(system):
    cs = compile_system(system)
    compiled = AveragedModel(cs)
    rng = np.random.default_rng(7)
    for X in _random_states(cs, rng):
        for u in (0.15, 0.3, 0.8):
            direction = 1 if X[cs.shaft_index] >= 0 else -1
            held = compiled.hold(X, {"u": u}, direction)
            af = compiled.averaged_form(held)
            y = X[compiled.slow]
            # The reference: every pattern settled by a linear solve of its own.
            states = []
            for hp in held:
                cfg = cs.circuit.configuration(cs.key(dict(hp.gates), hp.diodes))
                states.append((hp.fraction, *_settled(cs, X, cfg)))
            Xa = sum(f * Xs for f, Xs, _z, _p in states)
            za = sum(f * z for f, _X, z, _p in states)
            pa = sum(f * pw for f, _X, _z, pw in states)
            np.testing.assert_allclose(af.state(y), Xa, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(af.z(y), za, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(af.powers(y), pa, rtol=1e-9, atol=1e-9 * np.max(np.abs(pa)))


def test_settled_pattern_has_no_inductor_voltage_and_conserves_power():
    system = paper.test_rig(f_pwm=20e3)
    cs = compile_system(system)
    model = AveragedModel(cs)
    cc = cs.circuit
    X = cs.x0.astype(float).copy()
    X[cs.shaft_index] = 18.0
    for gates, _ in model.patterns(0.3, 1):
        ps = model.settle(X, gates)
        cfg = cc.configuration(cs.key(gates, ps.diodes))
        v_l = (cfg.Ae[model.ind] @ ps.X + cfg.be[model.ind]) * cc.dyn_values[model.ind]
        assert np.max(np.abs(v_l)) < 1e-9  # [V]
        # Tellegen: the absorbed powers of all branches sum to zero.
        assert abs(np.sum(ps.power)) < 1e-9 * np.sum(np.abs(ps.power))


def test_held_margin_is_the_smallest_pattern_margin():
    system = paper.test_rig(f_pwm=20e3)
    cs = compile_system(system)
    model = AveragedModel(cs)
    rng = np.random.default_rng(3)
    for X in _random_states(cs, rng, 10):
        held = model.hold(X, {"u": 0.3}, 1 if X[cs.shaft_index] >= 0 else -1)
        ref = np.inf
        for hp in held:
            if hp.fraction <= 0.0 or not hp.diodes:
                continue
            cfg = cs.circuit.configuration(cs.key(dict(hp.gates), hp.diodes))
            _Xs, z, _p = _settled(cs, X, cfg)
            ref = min(ref, float(np.min(diode_margins(cs, z, cfg, hp.diodes))))
        assert model.held_margin(X, held) == pytest.approx(ref, rel=1e-9, abs=1e-9)
        assert isinstance(held[0], HeldPattern)


def test_averaging_error_vanishes_linearly_as_inductance_goes_to_zero():
    """Averaged against switched periodic steady states at 490.2 Hz: error ∝ L."""
    errs = {}
    for scale in (1.0, 0.01):
        s = paper.test_rig()
        s = s.with_parameters(
            {
                "damper.inductance": scale * s.value("damper.inductance"),
                "driver.inductance": scale * s.value("driver.inductance"),
            }
        )
        ex = rig_experiment(f_pwm=(paper.ARDUINO_PWM_HZ,), us=(0.3, 0.7), system=s)
        assert not ex.failed()
        errs[scale] = ex.errors()
    for big, small in zip(errs[1.0], errs[0.01], strict=True):
        for q in ("damping", "p_load_over_speed2"):
            assert abs(big[q]) > 1e-3  # the averaging error is visible at the real L
            assert abs(small[q]) == pytest.approx(0.01 * abs(big[q]), rel=0.25)


@pytest.mark.parametrize("u, speed", [(0.3, 18.0), (0.8, 0.0), (0.15, -12.0)])
def test_closed_form_pieces_equal_the_integrated_path(u, speed):
    """The rig's held right-hand side is affine: closed form vs DOP853 at rtol 1e-11."""
    from cosim.engines.averaged import simulate_averaged
    from cosim.engines.run import make_run
    from cosim.inputs import make_schedule

    system = paper.test_rig(f_pwm=20e3)
    sched = make_schedule(system, (0.0, 0.2), u=u)
    run = make_run(system, sched, (0.0, 0.2), {"shaft.speed": speed})
    ex = simulate_averaged(run)
    ivp = simulate_averaged(run, exact=False, rtol=1e-11, atol=1e-14)
    assert ex.stats["exact_pieces"] >= 1 and ivp.stats["exact_pieces"] == 0
    assert ex.stats["diode_events"] == ivp.stats["diode_events"]
    np.testing.assert_allclose(ex.t, ivp.t, rtol=0, atol=1e-9)
    for name in ("shaft.speed", "damper.i", "driver.i", "load.p"):
        a, b = np.asarray(ex[name]), np.asarray(ivp[name])
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9 * np.max(np.abs(b)))
    for led in (ex.ledger, ivp.ledger):
        assert abs(led.residual) < 1e-9 * led.E
    assert ex.ledger.E_rege == pytest.approx(ivp.ledger.E_rege, rel=1e-8)


def test_forms_take_no_samples_as_well():
    """A piece ended by an event at its start has no output rows (seen on the pendulum)."""
    cs = compile_system(paper.test_rig(f_pwm=20e3))
    model = AveragedModel(cs)
    X = cs.x0.astype(float).copy()
    X[cs.shaft_index] = 10.0
    af = model.averaged_form(model.hold(X, {"u": 0.3}, 1))
    empty = np.zeros((0, len(model.slow)))
    assert af.powers(empty).shape == (0, cs.circuit.nb)
    assert af.state(empty).shape == (0, cs.n)
