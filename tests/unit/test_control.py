"""PWM edges and the damper control map: alignment, dead time, quantisation, the paper's map."""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

import cosim
from cosim.control import PWM, ControlMap
from cosim.errors import ParameterError


@pytest.mark.parametrize("duty", [0.1, 0.37, 0.5, 0.93])
def test_centre_aligned_pulse_is_symmetric_about_mid_period(duty):
    pwm = PWM(1000.0, alignment="center")
    on, off = pwm.on_interval(duty)
    assert on + off == pytest.approx(pwm.period)
    assert off - on == pytest.approx(duty * pwm.period)


@pytest.mark.parametrize("alignment", ["edge", "center"])
def test_dead_time_delays_the_switch_on_edge_only(alignment):
    free = PWM(2000.0, alignment=alignment)
    dead = PWM(2000.0, alignment=alignment, dead_time=20e-6)
    (on0, off0), (on1, off1) = free.on_interval(0.4), dead.on_interval(0.4)
    assert off1 == off0
    assert on1 - on0 == pytest.approx(20e-6)


@pytest.mark.parametrize("alignment", ["edge", "center"])
@pytest.mark.parametrize("d1, d2", [(0.3, 0.7), (0.7, 0.3), (0.0, 1.0), (0.45, 0.45)])
def test_period_patterns_give_each_gate_its_duty_less_the_dead_time(alignment, d1, d2):
    """Summed over the patterns of one period, a gate is on for its duty minus the dead
    time (one switch-on edge a period), and exactly the two gates' joint on time."""
    dead = 5e-6
    pwm = PWM(20e3, alignment=alignment, dead_time=dead)
    patterns = pwm.pattern({"a": d1, "b": d2})
    assert sum(f for _, f in patterns) == pytest.approx(1.0)
    assert len({tuple(g.items()) for g, _ in patterns}) == len(patterns)
    for gate, d in (("a", d1), ("b", d2)):
        on = sum(f for g, f in patterns if g[gate])
        expected = 0.0 if d == 0.0 else (1.0 if d == 1.0 else max(d - dead / pwm.period, 0.0))
        assert on == pytest.approx(expected)
    (a_on, a_off), (b_on, b_off) = pwm.on_interval(d1), pwm.on_interval(d2)
    both = max(0.0, min(a_off, b_off) - max(a_on, b_on)) / pwm.period
    assert sum(f for g, f in patterns if g["a"] and g["b"]) == pytest.approx(both)


def test_period_edges_are_the_on_intervals_shifted_to_the_period_start():
    pwm = PWM(1000.0, alignment="center")
    cuts, intervals = pwm.edges({"a": 0.4}, t_start=2.0)
    on, off = pwm.on_interval(0.4)
    assert intervals["a"] == (2.0 + on, 2.0 + off)
    assert cuts == sorted({2.0, 2.0 + on, 2.0 + off, 2.0 + pwm.period})
    assert PWM.gates_at(intervals, 2.0 + 0.5 * pwm.period) == {"a": True}
    assert PWM.gates_at(intervals, 2.0 + 0.01 * pwm.period) == {"a": False}


def test_dead_time_longer_than_the_pulse_leaves_the_gate_off():
    on, off = PWM(2000.0, dead_time=100e-6).on_interval(0.1)  # pulse 50 µs
    assert on == off


def test_dead_time_of_a_period_or_more_is_refused():
    with pytest.raises(ParameterError, match="dead_time"):
        PWM(1000.0, dead_time=1e-3)


@pytest.mark.parametrize("bits", [1, 4, 8])
def test_quantised_duty_is_the_nearest_realisable_step(bits):
    pwm = PWM(490.2, resolution_bits=bits)
    steps = 2**bits - 1
    for duty in np.linspace(0.0, 1.0, 97):
        q = pwm.quantize(float(duty))
        assert q * steps == pytest.approx(round(q * steps))  # a realisable step
        assert abs(q - duty) <= 0.5 / steps + 1e-15  # the nearest one


def test_hybrid_map_is_continuous_and_its_damping_is_linear_in_u():
    # With u_r = 1 - alpha the paper's d = d2 D_r + alpha d3 D_d equals d3 u (d2 = (1-alpha) d3).
    alpha = 0.4
    cmap = ControlMap("hybrid", u_r=1.0 - alpha)
    d3 = 1.0
    d2 = (1.0 - alpha) * d3
    for u in np.linspace(0.0, 1.0, 41):
        dr, dd = cmap.duties(float(u))
        assert d2 * dr + alpha * d3 * dd == pytest.approx(d3 * u)
    below = cmap.duties(cmap.u_r - 1e-12)
    above = cmap.duties(cmap.u_r + 1e-12)
    assert np.allclose(below, above, atol=1e-9)


def test_smooth_map_keeps_the_damping_and_stays_in_range():
    cmap = ControlMap("smooth", alpha=0.5)
    for u in np.linspace(0.0, 1.0, 51):
        dr, dd = cmap.duties(float(u))
        assert 0.0 <= dr <= 1.0 and 0.0 <= dd <= 1.0
        assert 0.5 * dr + 0.5 * dd == pytest.approx(u, abs=1e-12)


def test_dead_time_acts_as_a_shorter_pulse_at_periodic_steady_state():
    # Edge-aligned gates that all start at the period start: a dead time t_d shifts every
    # on edge by t_d, which at steady state equals (up to a time shift) each duty reduced
    # by t_d / T. The rig's regenerating duty D_r = u / u_r is below 1 for u < u_r.
    f = 490.2
    t_d = 0.1 / f
    rig = paper.test_rig(f_pwm=f).with_pwm(resolution_bits=None)  # exact duties
    u_r = rig.damper.control.u_r
    u = 0.3
    kw = dict(t_span=(0.0, 0.6), fidelity="switched")
    dead = cosim.simulate(rig.with_pwm(dead_time=t_d), u=u, **kw)
    shorter = cosim.simulate(rig, u=u_r * (u / u_r - t_d * f), **kw)
    for name in ("shaft.speed", "damper.i"):
        a, b = dead.cycle_average(name)[1][-40:], shorter.cycle_average(name)[1][-40:]
        assert np.mean(a) == pytest.approx(np.mean(b), rel=2e-3, abs=1e-6), name
