"""The averaged model, derived from the netlist, against the paper's closed forms."""

import numpy as np
import pytest
import sympy as sp
from cosim.models import paper

from cosim.control import ControlMap
from cosim.engines.averaged import derive_symbolic


@pytest.fixture(scope="module")
def ideal():
    d = derive_symbolic(paper.test_rig(), zero_switch_resistance=True)
    eta1 = {sp.Symbol("damper.gear_efficiency", real=True): 1}
    return {k: (sp.sympify(v).subs(eta1) if isinstance(v, sp.Expr) else v) for k, v in d.items()}


def test_damping_equals_paper_hybrid_form(ideal):
    d, Dr, Dd = ideal["damping"], ideal["D_r"], ideal["D_d"]
    paper_form = ideal["d_bar2"] * Dr + ideal["alpha"] * ideal["d_bar1"] * Dd
    assert sp.simplify(d - paper_form) == 0


def test_p_rege_equals_paper_form(ideal):
    p, Dr, Dd, w = ideal["p_rege"], ideal["D_r"], ideal["D_d"], ideal["omega"]
    assert sp.simplify(p - ideal["alpha"] * ideal["d_bar2"] * w**2 * (Dr - Dd)) == 0


def test_constants_limits(ideal):
    Dr, Dd = ideal["D_r"], ideal["D_d"]
    d = ideal["damping"]
    # Scheme 1 limit: both on -> d̄1; Scheme 2: D_d = 0 -> d̄2 D_r.
    assert sp.simplify(d.subs({Dr: 1, Dd: 1}) - ideal["d_bar1"]) == 0
    assert sp.simplify(d.subs({Dd: 0}) - ideal["d_bar2"] * Dr) == 0
    # Pure dynamic braking (both switches closed) regenerates nothing.
    assert sp.simplify(ideal["p_rege"].subs({Dr: 1, Dd: 1})) == 0


def test_hybrid_map_gives_linear_damping_when_u_r_is_one_minus_alpha(ideal):
    rig = paper.test_rig()
    vals = rig.values
    alpha = float(ideal["alpha"].subs(vals))
    cmap = ControlMap("hybrid", u_r=1 - alpha)
    dfun = sp.lambdify((ideal["D_r"], ideal["D_d"]), ideal["damping"].subs(vals))
    d3 = float(ideal["d_bar1"].subs(vals))
    for u in np.linspace(0, 1, 21):
        assert dfun(*cmap.duties(u)) == pytest.approx(d3 * u, rel=1e-12, abs=1e-15)


def test_p_rege_peaks_at_d_bar2_for_fixed_speed(ideal):
    rig = paper.test_rig()
    vals = rig.values
    cmap = ControlMap("hybrid", u_r=0.5)
    pf = sp.lambdify((ideal["D_r"], ideal["D_d"], ideal["omega"]), ideal["p_rege"].subs(vals))
    df = sp.lambdify((ideal["D_r"], ideal["D_d"]), ideal["damping"].subs(vals))
    us = np.linspace(0, 1, 201)
    p = np.array([pf(*cmap.duties(u), 10.0) for u in us])
    d = np.array([df(*cmap.duties(u)) for u in us])
    k = int(np.argmax(p))
    assert us[k] == pytest.approx(0.5)
    assert d[k] == pytest.approx(float(ideal["d_bar2"].subs(vals)), rel=1e-12)


def test_switch_resistance_lowers_damping():
    rig = paper.test_rig()
    real = derive_symbolic(rig)
    ideal = derive_symbolic(rig, zero_switch_resistance=True)
    v = rig.values
    sub = {real["D_r"]: 1, real["D_d"]: 0.5}
    d_real = float(real["damping"].subs(sub).subs(v))
    d_ideal = float(ideal["damping"].subs({ideal["D_r"]: 1, ideal["D_d"]: 0.5}).subs(v))
    assert 0.9 * d_ideal < d_real < d_ideal
