"""Circuit signals of sampled states: each row read through its own configuration."""

from __future__ import annotations

import itertools

import numpy as np
from cosim.models import paper

from cosim.compiled import compile_system
from cosim.result import CircuitSamples


def test_signals_of_interleaved_configurations_equal_row_by_row_evaluation():
    cs = compile_system(paper.test_rig(f_pwm=20e3))
    cc = cs.circuit
    gates = list(dict.fromkeys(cs.gate_names))
    patterns = itertools.product([False, True], repeat=len(gates))
    cfgs = [
        cc.configuration(cs.key(dict(zip(gates, on, strict=True)), (False,) * cs.diode_count))
        for on in patterns
    ]
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, cs.n))
    codes = rng.integers(0, len(cfgs), size=len(X))
    codes[:50] = len(cfgs) - 1  # runs as well as single rows
    circ = CircuitSamples(X, codes, cfgs, cc)
    for k in range(cc.nb):
        i_rows = np.array(
            [cfgs[c].G[cc.nv + k] @ x + cfgs[c].h[cc.nv + k] for c, x in zip(codes, X, strict=True)]
        )
        v_rows = np.array(
            [cfgs[c].v_rows[k] @ (cfgs[c].G @ x + cfgs[c].h) for c, x in zip(codes, X, strict=True)]
        )
        np.testing.assert_allclose(circ.current(k), i_rows, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(circ.power(k), v_rows * i_rows, rtol=1e-9, atol=1e-9)
    for s in range(len(cc.switch_index)):
        want = [float(cfgs[c].key[s]) for c in codes]
        assert np.array_equal(circ.conducting(s), want)
