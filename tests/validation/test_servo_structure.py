"""The MACCEPA-VD's hardware structure (servo dead time, slew-rate limit, offset; link
Coulomb friction): off by default, and each term checked against physics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

import cosim

BETA = 30.0  # the paper's servo bandwidth [1/s]


@pytest.fixture(scope="module")
def system(compiled_system):
    return compiled_system("maccepa_vd").system


def test_defaults_reduce_to_the_papers_servo_and_link(compiled_system, system):
    cs = compiled_system("maccepa_vd")
    th1, th1d, u1 = sp.symbols("link.theta1 link.theta1_dot u1", real=True)
    paper = BETA**2 * (u1 - th1) - 2 * BETA * th1d
    assert sp.expand(cs.mech_rhs_exprs[4] - paper) == 0
    qd = sp.Symbol("link.q_dot", real=True)
    assert cs.mech_dissipation["link.friction"] == system.value("link.friction") * qd**2


def test_a_dead_time_of_two_samples_is_the_command_two_samples_late(system):
    cmd = np.r_[np.zeros(5), np.full(20, 0.4)]
    span = (0.0, 0.5)
    late = cosim.simulate(
        system, u=0.0, inputs={"u1": np.r_[0.0, 0.0, cmd]}, t_span=span, fidelity="averaged"
    )
    dead = cosim.simulate(
        system.with_parameters({"link.servo_dead_time": 0.04}),
        u=0.0,
        inputs={"u1": cmd},
        t_span=span,
        fidelity="averaged",
    )
    for name in ("link.q", "link.theta1", "link.q_dot"):
        assert dead[name][-1] == pytest.approx(late[name][-1], abs=1e-8)


def test_a_dead_time_between_samples_delays_the_servos_closed_form_step(system):
    """θ1 after a step c at t_s + τ: c (1 − (1 + β t') e^{−β t'}), t' = t − t_s − τ."""
    tau, c, t_end = 0.013, 0.3, 0.1
    res = cosim.simulate(
        system.with_parameters({"link.servo_dead_time": tau}),
        u=0.0,
        inputs={"u1": [0.0, c]},
        t_span=(0.0, t_end),
        fidelity="averaged",
    )
    tp = t_end - 0.02 - tau
    assert res["link.theta1"][-1] == pytest.approx(c * (1 - (1 + BETA * tp) * math.exp(-BETA * tp)))


def test_the_slew_limit_caps_the_servo_speed(system):
    slew = 0.5  # [s/rad]: at most 2 rad/s
    res = cosim.simulate(
        system.with_parameters({"link.servo_slew_time": slew}),
        u=0.0,
        inputs={"u1": 1.0},
        t_span=(0.0, 0.8),
        fidelity="averaged",
    )
    top = float(np.max(res["link.theta1_dot"]))
    assert 0.9 / slew < top < 1.0 / slew
    free = cosim.simulate(system, u=0.0, inputs={"u1": 1.0}, t_span=(0.0, 0.8), fidelity="averaged")
    assert np.max(free["link.theta1_dot"]) > 5.0 / slew  # the paper's servo is far faster


def test_the_offset_is_a_shift_of_the_equilibrium_command(system):
    span = (0.0, 0.6)
    res = cosim.simulate(
        system.with_parameters({"link.servo_offset": 0.1}),
        u=0.0,
        inputs={"u1": 0.2},
        t_span=span,
        fidelity="averaged",
    )
    ref = cosim.simulate(system, u=0.0, inputs={"u1": 0.3}, t_span=span, fidelity="averaged")
    assert res["link.q"][-1] == pytest.approx(ref["link.q"][-1], abs=1e-9)
    assert abs(ref["link.q"][-1]) > 0.1  # it moved


def test_coulomb_friction_holds_a_small_spring_torque_and_closes_the_ledger(system):
    tau_c = 0.05
    s = system.with_parameters({"link.coulomb_friction": tau_c, "link.friction": 0.0})
    held = cosim.simulate(s, u=0.0, inputs={"u1": 0.002}, t_span=(0.0, 0.5), fidelity="averaged")
    assert abs(held["link.spring_torque"][-1]) < tau_c
    assert np.max(np.abs(held["link.q"])) < 1e-9  # never broke away
    moved = cosim.simulate(s, u=0.0, inputs={"u1": 0.5}, t_span=(0.0, 1.0), fidelity="averaged")
    led = moved.ledger
    assert led.losses_by_kind()  # friction dissipated energy
    assert abs(led.residual) < 1e-6 * max(abs(led.E), 1e-9) + 1e-9
    # It stops with the spring torque inside the friction band, away from u1.
    assert abs(moved["link.spring_torque"][-1]) <= tau_c * (1 + 1e-6)
    assert abs(moved["link.q"][-1] - 0.5) > 1e-4


@pytest.mark.parametrize("zeta", [0.3, 0.6])
def test_an_underdamped_servo_overshoots_as_the_closed_form_says(system, zeta):
    """A step c of a linear second-order servo peaks at t_p = π / (β √(1 − ζ²)) with the
    overshoot c exp(−π ζ / √(1 − ζ²))."""
    c, wd = 0.3, BETA * math.sqrt(1 - zeta**2)
    t_p = math.pi / wd
    res = cosim.simulate(
        system.with_parameters({"link.servo_damping_ratio": zeta}),
        u=0.0,
        inputs={"u1": c},
        t_span=(0.0, t_p),
        fidelity="averaged",
    )
    peak = c * (1 + math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)))
    assert res["link.theta1"][-1] == pytest.approx(peak, rel=1e-6)
    assert res["link.theta1_dot"][-1] == pytest.approx(0.0, abs=1e-5 * c * BETA)
