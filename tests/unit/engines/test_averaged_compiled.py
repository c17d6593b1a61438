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
from cosim.studies.rig import rig_experiment

SUPERCAP = Path(__file__).parents[3] / "models" / "examples" / "test_rig_supercap.toml"


def _random_states(cs, rng, k=25):
    X = np.repeat(cs.x0[None, :].astype(float), k, axis=0)
    X[:, cs.shaft_index] = rng.uniform(-40.0, 40.0, k)
    for j, b in enumerate(cs.circuit.states):
        X[:, j] = rng.uniform(-3.0, 3.0, k) if b.kind == "inductor" else rng.uniform(0, 12, k)
    return X


@pytest.mark.parametrize(
    "system", [paper.test_rig(f_pwm=20e3), load(SUPERCAP)], ids=["rig", "supercap"]
)
def test_compiled_averages_equal_a_fresh_settle_at_random_states(system):
    cs = compile_system(system)
    compiled, fresh = AveragedModel(cs), AveragedModel(cs)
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
                Xs = X.copy()
                fresh._settle_currents(Xs, cfg)
                ps = fresh._state(Xs, cfg, hp.diodes)
                ps.fraction = hp.fraction
                states.append(ps)
            Xa, za, pa, _ = fresh._weighted(X, states)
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
            Xs = X.copy()
            model._settle_currents(Xs, cfg)
            ref = min(ref, float(np.min(model._margins(Xs, cfg, hp.diodes, 0.0))))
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
