"""Dense output of the switched engine: the exact state at any requested instant.

References: the general ``solve_ivp`` path (Radau, tight tolerances, its own dense
output) at the same instants, and the engine's own rows at PWM edges and events (a grid
that does not contain them must still pass through them).
"""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

import cosim
from cosim.errors import ParameterError

STATES = ("damper.i", "driver.i", "shaft.speed")


def _max_rel(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(a - ref)) / np.max(np.abs(ref)))


def test_t_eval_gives_exactly_those_instants_equal_to_tight_solve_ivp():
    rig = paper.test_rig(f_pwm=20e3)
    te = np.linspace(0.0, 1e-3, 201)
    r = cosim.simulate(rig, u=0.3, t_span=(0.0, 1e-3), t_eval=te)
    assert np.array_equal(r.t, te)
    assert all(r[name][0] == 0.0 for name in STATES)  # the start (at rest), exactly
    # From rest the shaft sticks until the driver breaks it away (2.5 us in); solve_ivp
    # has no stick state (it would chatter about zero speed), so it starts from the
    # engine's state at the second PWM period's start (the carrier keeps its phase) and
    # is compared from there on.
    k = 10
    assert te[k] == rig.pwm.period
    start = {name: float(r[name][k]) for name in r.state_names}
    ref = cosim.simulate(
        rig,
        u=0.3,
        t_span=(te[k], te[-1]),
        t_eval=te[k:],
        initial_state=start,
        method="solve_ivp",
        rtol=1e-10,
        atol=1e-13,
    )
    assert np.array_equal(ref.t, te[k:])
    for name in STATES:
        assert _max_rel(r[name][k:], ref[name]) <= 1e-6, name


def test_t_eval_of_a_moving_shaft_equals_tight_solve_ivp_in_states_and_powers():
    rig = paper.test_rig(f_pwm=20e3)
    te = np.linspace(0.0, 1e-3, 201)
    kw = dict(u=0.3, t_span=(0.0, 1e-3), t_eval=te, initial_state={"shaft.speed": 18.0})
    r = cosim.simulate(rig, **kw)
    ref = cosim.simulate(rig, method="solve_ivp", rtol=1e-10, atol=1e-13, **kw)
    assert np.array_equal(r.t, te) and np.array_equal(ref.t, te)
    for name in STATES:
        assert _max_rel(r[name], ref[name]) <= 1e-6, name
    # Derived signals come from the configuration in force at each instant.
    assert _max_rel(r["p_rege"], ref["p_rege"]) <= 1e-5


def test_t_eval_inside_the_span_keeps_the_ledger_of_the_whole_run():
    rig = paper.test_rig(f_pwm=20e3)
    kw = dict(u=0.3, t_span=(0.0, 2e-3), initial_state={"shaft.speed": 18.0})
    full = cosim.simulate(rig, **kw)
    part = cosim.simulate(rig, t_eval=[5e-4, 1e-3], **kw)
    assert len(part.t) == 2
    # The ledger books the run from t0 to t_end, not from the first to the last row.
    assert part.ledger.E == pytest.approx(full.ledger.E, rel=1e-12)
    assert abs(part.ledger.residual) <= 1e-9 * part.ledger.E


@pytest.mark.slow
def test_default_output_resolves_every_period_and_passes_through_every_event():
    rig = paper.test_rig(f_pwm=20e3)
    r = cosim.simulate(rig, u=0.3, t_span=(0.0, 2e-3), initial_state={"shaft.speed": 18.0})
    periods = np.floor(r.t[:-1] / rig.pwm.period).astype(int)
    assert np.all(np.bincount(periods) >= 20)
    assert np.all(np.diff(r.t) > 0.0)
    assert np.isin(r.events.times, r.t).all()
    # A row at an event from the grid run equals the solve_ivp path's state there.
    ref = cosim.simulate(
        rig,
        u=0.3,
        t_span=(0.0, 2e-3),
        initial_state={"shaft.speed": 18.0},
        t_eval=r.t[::7],
        method="solve_ivp",
        rtol=1e-10,
        atol=1e-13,
    )
    assert _max_rel(r["damper.i"][::7], ref["damper.i"]) <= 1e-6


def test_max_step_bounds_the_output_spacing():
    rig = paper.test_rig(f_pwm=2e3)
    h = 1e-5
    r = cosim.simulate(rig, u=0.5, t_span=(0.0, 3e-3), max_step=h)
    assert r.t[0] == 0.0 and r.t[-1] == 3e-3
    assert np.max(np.diff(r.t)) <= h * (1 + 1e-9)


def test_numpy_path_samples_as_the_compiled_kernel(monkeypatch):
    import cosim.engines.kernel

    if cosim.engines.kernel.load() is None:
        pytest.skip("no C compiler: only the NumPy path exists here")
    rig = paper.test_rig(f_pwm=20e3)
    kw = dict(u=0.2, t_span=(0.0, 5e-4), initial_state={"shaft.speed": 18.0})
    compiled = cosim.simulate(rig, **kw)
    monkeypatch.setattr(cosim.engines.kernel, "_LIB", None)
    numpy_path = cosim.simulate(rig, **kw)
    # The same rows (event instants agree to the root finder's rounding).
    assert np.allclose(compiled.t, numpy_path.t, rtol=0.0, atol=1e-15)
    for name in (*STATES, "p_rege"):
        assert np.allclose(compiled[name], numpy_path[name], rtol=1e-9, atol=1e-12), name


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(t_eval=[2e-3]), "t_eval"),
        (dict(t_eval=[1e-4, 5e-5]), "strictly increasing"),
        (dict(t_eval=[np.nan]), "finite"),
        (dict(max_step=0.0), "max_step"),
        (dict(max_step=-1.0), "max_step"),
    ],
)
def test_bad_output_request_is_refused_by_name(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        cosim.simulate(paper.test_rig(), u=0.3, t_span=(0.0, 1e-3), **kw)
