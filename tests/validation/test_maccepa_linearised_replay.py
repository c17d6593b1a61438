"""The switched engine's linearised path on aggressive MACCEPA-VD commands.

Commands as aggressive as the iLQR plan of the strong-damper regenerative case (its
equilibrium command jumps between ±π/3 with full pretension u2 = π/3): the link swings
fast and reverses under a large spring torque, so the shaft reaches zero speed and
breaks away again at the same instant, and the mechanics drift across their
linearisation band within one 490.2 Hz PWM period. The compiled kernel must complete
such a run without falling back to solve_ivp and agree with a tight solve_ivp reference
on the link trajectory and on the energy ledger.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cosim.models import paper

import cosim.engines.kernel
from cosim.engines.propagator import modal_segment
from cosim.simulation import simulate

pytestmark = pytest.mark.slow  # left out by `make check`

F_PWM = 490.2  # Hz, the Arduino's PWM frequency (paper §Experiment)
RATE = 50.0  # Hz, the plans' control rate
T_END = 0.2  # s


def _commands(t_end: float, hold: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Bang-bang equilibrium command, full pretension, constant damper command."""
    k = np.arange(int(round(t_end * RATE)))
    u1 = np.where((k // hold) % 2 == 0, math.pi / 3, -math.pi / 3)
    n = len(k)
    return np.full(n, 0.5), {"u1": u1, "u2": np.full(n, math.pi / 3), "tau_ext": np.zeros(n)}


def test_a_guard_already_negative_fires_at_once_not_in_the_past():
    # One fast mode (1e6 /s) and a guard that starts negative and keeps falling: the
    # event is due at s = 0. The secant of the first bracket [0, 1e-10 h] points to a
    # negative time; stepping there multiplies the fast mode by e^{1e6 |s|}.
    A, b = np.array([[-1e6]]), np.zeros(1)
    guards = np.array([[1.0, -2.0]])  # g = x - 2: -1 at x = 1, falling towards -2
    seg = modal_segment(A, b, guards, np.zeros((1, 2, 2)), np.zeros((1, 2)))
    X0 = np.array([1.0])
    w = seg.modal(X0)
    s, j = seg.first_crossing(w, 1.0)
    assert (s, j) == (0.0, 0)
    Xn, *_ = seg.advance(X0, w, s)
    assert Xn[0] == X0[0]


def test_guards_are_exact_at_the_segment_start_with_split_modes():
    # A critically damped servo (a double pole, split to make V usable, so the modal
    # coordinates are large and cancel) driving a speed that starts at exactly zero: the
    # speed guard must read its hysteresis at s = 0, not the rounding of the modes.
    beta = 30.0
    A = np.array([[0.0, 1.0, 0.0], [-(beta**2), -2 * beta, 0.0], [50.0, 0.0, -1.0]])
    b = np.array([0.0, beta**2 * 1.0, -25.0])
    guards = np.array([[0.0, 0.0, 1.0, 1e-12]])  # speed x2 >= -1e-12
    seg = modal_segment(A, b, guards, np.zeros((1, 4, 4)), np.zeros((1, 4)))
    assert seg.split
    X0 = np.array([0.5, 3.0, 0.0])  # d(x2)/dt = 0 at s = 0, then rising
    w = seg.modal(X0)
    assert np.max(np.abs(w)) > 1e3  # the cancelling coordinates of the split pair
    g = seg.guards(w, np.array([0.0, 1e-13, 1e-9]))
    assert g[0, 0] == 1e-12
    assert np.all(g[:, 0] > 0.0)
    assert seg.first_crossing(w, 1e-3) is None


@pytest.fixture(scope="module")
def runs():
    if cosim.engines.kernel.load() is None:
        pytest.skip("the linearised path needs the compiled kernel")
    system = paper.maccepa_vd(variant="strong", f_pwm=F_PWM).with_scheme("regenerative")
    u, inputs = _commands(T_END, hold=2)
    kw = dict(u=u, inputs=inputs, t_span=(0.0, T_END), fidelity="switched", control_rate=RATE)
    fast = simulate(system, **kw)
    ref = simulate(system, method="solve_ivp", rtol=1e-9, atol=1e-12, **kw)
    return fast, ref


def _at_period_edges(res, period: float) -> dict[int, int]:
    """Row index of the last sample at each PWM period boundary k T."""
    k = np.round(res.t / period)
    on_edge = np.abs(res.t - k * period) <= 1e-9 * period
    return {int(kk): int(i) for kk, i in zip(k[on_edge], np.flatnonzero(on_edge), strict=True)}


def test_no_fallback_and_the_shaft_reverses(runs):
    fast, ref = runs
    assert fast.stats["method"] == "exact (mechanics linearised)"
    # The demanding part is there: the shaft stops under a large spring torque and
    # breaks away at once (before the fix the kernel stepped back in time there and
    # diverged, at t = 0.169 s).
    assert ref.events.counts.get("direction", 0) >= 1
    assert fast.events.counts.get("breakaway", 0) >= 2


def test_link_trajectory_matches_tight_solve_ivp(runs):
    # Exact circuit, mechanics relinearised within the period: ~1e-5 of each signal's
    # range (linearising once a period only: 2e-4 to 6e-4).
    fast, ref = runs
    period = 1.0 / F_PWM
    a, b = _at_period_edges(fast, period), _at_period_edges(ref, period)
    common = sorted(set(a) & set(b))
    assert len(common) >= 0.9 * T_END / period
    ia, ib = [a[k] for k in common], [b[k] for k in common]
    for name in ("link.q", "link.q_dot", "link.theta1", "link.theta2"):
        x, r = fast[name][ia], ref[name][ib]
        assert np.max(np.abs(x - r)) <= 1e-4 * np.max(np.abs(r)), name
    for name in ("link.q", "link.q_dot", "damper.i", "p_rege"):
        x, r = fast.cycle[name], ref.cycle[name]
        assert np.max(np.abs(x - r)) <= 1e-4 * np.max(np.abs(r)), name


def test_energy_ledger_matches_tight_solve_ivp(runs):
    # Linearising only once a PWM period (2 ms here) leaves errors of ~7e-4 E.
    fast, ref = runs
    lf, lr = fast.ledger, ref.ledger
    assert lf.E == pytest.approx(lr.E, rel=1e-4)
    assert abs(lf.E_rege - lr.E_rege) <= 1e-4 * lr.E
    for group in ("inputs", "dissipated", "delivered"):
        for name, value in getattr(lr, group).items():
            assert abs(getattr(lf, group)[name] - value) <= 1e-4 * lr.E, (group, name)
    assert abs(lf.residual) <= 2e-5 * lf.E
