"""The tableau of every configuration obeys the circuit laws it was assembled from."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def rig(compiled_system):
    return compiled_system("test_rig", f_pwm=20e3)


def _configurations(cc, limit=64):
    n_sw = len(cc.switch_index)
    keys = itertools.product((False, True), repeat=n_sw)
    return [cc.configuration(k) for k in itertools.islice(keys, 0, None, max(1, 2**n_sw // limit))]


def test_tellegen_branch_powers_sum_to_zero_in_every_configuration(rig):
    # Tellegen's theorem: for currents obeying KCL and voltages from node potentials,
    # sum_b v_b i_b = 0 whatever the branch laws. Any assembly error breaks it.
    cc = rig.circuit
    nv = cc.nv
    for cfg in _configurations(cc):
        for _ in range(3):
            X = RNG.normal(scale=5.0, size=rig.n)
            z = cfg.G @ X + cfg.h
            v, i = cfg.v_rows @ z, z[nv:]
            assert abs(v @ i) <= 1e-9 * max(1.0, np.abs(v * i).sum())


def test_resistive_branches_obey_their_law_in_every_configuration(rig):
    cc = rig.circuit
    nv = cc.nv
    kinds = [b.kind for b in cc.circuit.branches]
    res = np.array([k == "resistive" for k in kinds])
    for cfg in _configurations(cc):
        X = RNG.normal(scale=3.0, size=rig.n)
        z = cfg.G @ X + cfg.h
        v, i = cfg.v_rows @ z, z[nv:]
        emf = cfg.e0 + cc.K @ X[cc.n_states :]
        assert np.allclose(v[res], (cfg.r * i + emf)[res], rtol=1e-9, atol=1e-9)


def test_inductor_derivative_is_its_voltage_over_inductance(rig):
    cc = rig.circuit
    for cfg in _configurations(cc, limit=8):
        X = RNG.normal(size=rig.n)
        z = cfg.G @ X + cfg.h
        v = cfg.v_rows @ z
        for j, k in enumerate(cc.state_branch_index):
            if cc.circuit.branches[k].kind == "inductor":
                didt = cfg.Ae[j] @ X + cfg.be[j]
                assert didt == pytest.approx(v[k] / cc.dyn_values[j], rel=1e-9, abs=1e-9)
