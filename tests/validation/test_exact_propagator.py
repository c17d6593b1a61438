"""The exact (modal) propagator against independent references.

- one configuration: `scipy.linalg.expm` and adaptive quadrature of the same integrals;
- whole runs: the general ``solve_ivp`` path of the switched engine at rtol 1e-9, whose
  cycle averages the fast path must match within 1e-4 relative.
"""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper
from scipy.integrate import quad_vec
from scipy.linalg import expm

from cosim.engines.propagator import modal_segment, modal_segments
from cosim.simulation import simulate


def _random_system(seed: int):
    rng = np.random.default_rng(seed)
    n = 4
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(n)  # stable
    A[:, 3] = 0.0  # state 3 is an integrator nothing depends on (like a shaft angle)
    b = rng.normal(size=n)
    guards = rng.normal(size=(2, n + 1))
    guards[:, 3] = 0.0
    quads = rng.normal(size=(3, n + 1, n + 1))
    quads[:, 3, :] = quads[:, :, 3] = 0.0
    zrows = rng.normal(size=(5, n + 1))
    zrows[:, 3] = 0.0
    return A, b, guards, quads, zrows, rng.normal(size=n)


def _check_against_expm(seg, A, b, quads, X0, h=0.7, rtol=1e-10):
    """The segment's advance over ``h``: the state against `expm` of the augmented
    matrix, its integral and the quadratic energies against adaptive quadrature."""
    n = len(X0)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, b
    Y0 = np.append(X0, 1.0)

    def Y(s):
        return expm(M * s) @ Y0

    w = seg.modal(X0)
    Xn, iX, energies, _ = seg.advance(X0, w, h)
    assert np.allclose(Xn, Y(h)[:n], rtol=rtol, atol=1e-12)
    iY_ref, _ = quad_vec(Y, 0.0, h, epsabs=1e-13, epsrel=1e-12)
    assert np.allclose(iX, iY_ref[:n], rtol=10 * rtol, atol=1e-11)
    e_ref, _ = quad_vec(lambda s: np.array([Y(s) @ Q @ Y(s) for Q in quads]), 0.0, h)
    assert np.allclose(energies, e_ref, rtol=10 * rtol, atol=1e-11)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_modal_advance_matches_expm_and_quadrature(seed):
    A, b, guards, quads, zrows, X0 = _random_system(seed)
    seg = modal_segment(A, b, guards, quads, zrows)
    assert seg is not None
    _check_against_expm(seg, A, b, quads, X0)


def test_stacked_modal_forms_match_expm_and_quadrature():
    # The stacked build takes two general systems at once; one with an integrator state
    # and a critically damped one (a double pole: split) go their own way inside it.
    systems = [list(_random_system(seed)) for seed in (4, 5, 6, 7)]
    rng = np.random.default_rng(8)
    for k in (0, 1):  # every state feeds some derivative
        systems[k][0][:, 3] = rng.normal(size=4)
    beta = 30.0
    servo = np.zeros((4, 4))
    servo[:2, :2] = systems[3][0][:2, :2]
    servo[2:, 2:] = [[0.0, 1.0], [-(beta**2), -2 * beta]]
    servo[0, 2] = 1.0
    systems[3][0] = servo
    stacked = [np.stack([s[j] for s in systems]) for j in range(5)]
    segs = modal_segments(*stacked)
    assert [s.split for s in segs] == [False, False, False, True]
    for seg, (A, b, _, quads, _, X0) in zip(segs, systems, strict=True):
        # a split changes the model by a relative 1e-9 (see modal_segment)
        _check_against_expm(seg, A, b, quads, X0, rtol=1e-7 if seg.split else 1e-10)


@pytest.mark.slow
def test_first_crossing_is_the_earliest_root():
    A, b, guards, quads, zrows, X0 = _random_system(3)
    n = len(X0)
    seg = modal_segment(A, b, guards, quads, zrows)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, b
    Y0 = np.append(X0, 1.0)
    # Shift each guard so that it starts positive.
    g0 = guards @ Y0
    guards = guards.copy()
    guards[:, n] += np.where(g0 <= 0, -g0 + 0.1, 0.0)
    seg = modal_segment(A, b, guards, quads, zrows)
    s_grid = np.linspace(0.0, 5.0, 50001)
    g = np.array([guards @ (expm(M * s) @ Y0) for s in s_grid])
    neg = np.flatnonzero((g < 0).any(axis=1))
    hit = seg.first_crossing(seg.modal(X0), 5.0)
    if not len(neg):
        assert hit is None
        return
    s_ref = s_grid[neg[0]]
    assert hit is not None
    assert hit[0] == pytest.approx(s_ref, abs=2 * (s_grid[1] - s_grid[0]))
    assert abs(guards[hit[1]] @ (expm(M * hit[0]) @ Y0)) < 1e-9


@pytest.mark.parametrize("u", [0.2, 0.8])
def test_rig_cycle_averages_match_tight_solve_ivp(u):
    rig = paper.test_rig(f_pwm=20e3)
    kw = dict(u=u, t_span=(0.0, 30 / 20e3), fidelity="switched")
    kw["initial_state"] = {"shaft.speed": 18.0}
    fast = simulate(rig, method="exact", **kw)
    ref = simulate(rig, method="solve_ivp", rtol=1e-9, atol=1e-12, **kw)
    assert fast.stats["method"] == "exact"
    for name in ("damper.i", "driver.i", "shaft.speed", "p_rege"):
        a, r = fast.cycle[name], ref.cycle[name]
        assert np.max(np.abs(a - r)) <= 1e-4 * np.max(np.abs(r)), name
    assert fast.events.summary() == ref.events.summary()
    assert abs(fast.ledger.residual) <= 1e-9 * fast.ledger.E


@pytest.mark.slow
def test_pendulum_reversal_matches_solve_ivp():
    # The link reverses (shaft direction event, bridge role swap) inside the window.
    p = paper.pendulum_ideal_via(f_pwm=2e3)
    kw = dict(u=0.3, inputs={"u1": np.pi / 3, "u2": 0.5}, fidelity="switched")
    kw["initial_state"] = {"link.q": 1.2, "link.q_dot": 0.05}
    kw["t_span"] = (0.0, 0.01)
    fast = simulate(p, method="exact", **kw)
    ref = simulate(p, method="solve_ivp", rtol=1e-9, atol=1e-12, **kw)
    assert "direction" in fast.events.summary()
    for name in ("link.q", "link.q_dot", "damper.i"):
        a, r = fast.cycle[name], ref.cycle[name]
        assert np.max(np.abs(a - r)) <= 1e-4 * np.max(np.abs(r)), name


def test_compiled_kernel_and_numpy_path_agree(monkeypatch):
    import cosim.engines.kernel

    if cosim.engines.kernel.load() is None:
        pytest.skip("no C compiler: only the NumPy path exists here")
    rig = paper.test_rig(f_pwm=20e3)
    kw = dict(u=0.2, t_span=(0.0, 40 / 20e3), fidelity="switched")
    kw["initial_state"] = {"shaft.speed": 18.0}
    compiled = simulate(rig, **kw)
    monkeypatch.setattr(cosim.engines.kernel, "_LIB", None)  # as on a machine without gcc
    numpy_path = simulate(rig, **kw)
    assert compiled.stats.get("kernel") == "compiled"
    assert "kernel" not in numpy_path.stats
    assert compiled.events.summary() == numpy_path.events.summary()
    for name in ("damper.i", "shaft.speed", "p_rege", "S3.avalanche.p"):
        a, b = compiled.cycle[name], numpy_path.cycle[name]
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12 * np.max(np.abs(b))), name
    assert compiled.ledger.E == pytest.approx(numpy_path.ledger.E, rel=1e-12)


def _maccepa_linearised(t_end: float):
    """The MACCEPA-VD at 20 kHz from a moving state over ``[0, t_end]`` [s]: the system
    and the keywords of `simulate` (skips without the compiled kernel, which the
    linearised path needs)."""
    import cosim.engines.kernel

    if cosim.engines.kernel.load() is None:
        pytest.skip("the linearised path needs the compiled kernel")
    kw = dict(u=0.6, inputs={"u1": 0.785, "u2": 0.5}, fidelity="switched")
    kw["initial_state"] = {"link.q": 0.2, "link.q_dot": 2.0, "link.theta1": 0.5}
    kw["t_span"] = (0.0, t_end)
    return paper.maccepa_vd(f_pwm=20e3), kw


def test_linearised_forms_built_in_c_match_the_numpy_forms(monkeypatch):
    # Each relinearisation's modal forms come from the kernel's own eigen-decomposition;
    # with them replaced by the NumPy (LAPACK) forms the run must be the same.
    import cosim.engines.switched as sw

    mac, kw = _maccepa_linearised(t_end=0.005)
    in_c = simulate(mac, **kw)
    monkeypatch.setattr(sw, "_kernel_forms", lambda lib, cs, items, *a: [None] * len(items))
    in_numpy = simulate(mac, **kw)
    assert in_c.stats["linearisations"] == in_numpy.stats["linearisations"] > 5
    assert in_c.events.summary() == in_numpy.events.summary()
    for name in ("link.q", "link.q_dot", "damper.i", "p_rege"):
        a, b = in_c.cycle[name], in_numpy.cycle[name]
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12 * np.max(np.abs(b))), name
    assert in_c.ledger.E == pytest.approx(in_numpy.ledger.E, rel=1e-10)


@pytest.mark.slow
def test_maccepa_linearised_mechanics_match_tight_solve_ivp():
    # Nonlinear mechanics: the circuit stays exact, the MACCEPA's equations are
    # linearised about the state every RELINEARIZE seconds.
    mac, kw = _maccepa_linearised(t_end=0.01)
    fast = simulate(mac, **kw)
    ref = simulate(mac, method="solve_ivp", rtol=1e-9, atol=1e-12, **kw)
    assert fast.stats["method"] == "exact (mechanics linearised)"
    for name in ("link.q", "link.q_dot", "link.theta1", "damper.i", "p_rege"):
        a, r = fast.cycle[name], ref.cycle[name]
        assert np.max(np.abs(a - r)) <= 1e-4 * np.max(np.abs(r)), name
    assert abs(fast.ledger.residual) <= 1e-6 * fast.ledger.E
