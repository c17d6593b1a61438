"""Break-away from rest: the solve_ivp path against the exact one, at the same instants.

A shaft at rest starts held (`cosim.engines.events.shaft_mode`) and breaks away where
the net torque overcomes friction (`events.breakaway`); both propagators of the switched
engine apply that one rule. From rest, at u = 0.3 over 1 ms, the independent solve_ivp
integration (Radau at rtol 1e-11) must give the exact path's states at 201 instants
to 1e-6 of each state's scale.
"""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

import cosim
from cosim.compiled import compile_system
from cosim.engines.events import shaft_mode

T_EVAL = np.linspace(0.0, 1e-3, 201)
#: Smallest scale of a state by unit [SI]: a state that barely moves over the run (a
#: link at rest, 1e-11 A in a winding) is compared to this, not to its own size.
SCALE_FLOOR = {"A": 1e-3, "V": 1e-3, "rad": 1e-3, "rad/s": 1e-3}
TOL = 1e-6


@pytest.mark.parametrize("name", ["test_rig", "pendulum_ideal_via", "maccepa_vd"])
def test_solve_ivp_from_rest_equals_the_exact_path(name):
    system = getattr(paper, name)()
    kw = {"u": 0.3, "t_span": (0.0, 1e-3), "t_eval": T_EVAL}
    exact = cosim.simulate(system, method="auto", **kw)
    ivp = cosim.simulate(system, method="solve_ivp", rtol=1e-11, atol=1e-14, **kw)
    assert ivp.stats["method"] == "solve_ivp"
    assert not exact.stats["method"].startswith("solve_ivp")
    cs = compile_system(system)
    units = dict(zip(cs.state_names, cs.state_units, strict=True))
    assert shaft_mode(float(exact[cs.state_names[cs.shaft_index]][0])) == 0, "at rest"
    assert "breakaway" in ivp.events.counts, "the shaft breaks away within the run"
    np.testing.assert_array_equal(ivp.t, exact.t)
    worst = {}
    for n in exact.state_names:
        a, b = np.asarray(exact[n]), np.asarray(ivp[n])
        scale = max(float(np.max(np.abs(a))), SCALE_FLOOR.get(units[n], 1e-3))
        worst[n] = float(np.max(np.abs(a - b))) / scale
    assert max(worst.values()) <= TOL, worst
