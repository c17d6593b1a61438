"""ngspice netlists written from the system definition, checked against closed forms.

(a) an RL circuit behind a MOSFET, gate held on or PWM-switched, against the
piecewise-exponential solution; (b) the PWL diode law at operating points from leakage
to 1 A; (c) the paper's test rig run to mechanical steady state: plausible cycle averages
and a closed energy balance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cosim.models.components import Diode, Inductor, Mosfet, Resistor, VoltageSource
from cosim.models.dampers import IRF520
from cosim.models.mechanisms import coupled_shafts
from cosim.models.paper import test_rig as make_test_rig

from cosim.circuit import Circuit
from cosim.control import PWM, ControlMap
from cosim.spice import NGSPICE_MISSING, run_ngspice, simulate_spice, to_netlist
from cosim.system import Damper, System

#: The bridge's IRF520 ratings (cosim.models.dampers): the closed forms read its values.
SWITCH = IRF520


def _bare_system(elements, *, f_pwm: float = 1e3, alignment: str = "edge") -> System:
    """A system around a plain circuit: one gate ``g`` with duty ``u``, no motors."""
    return System(
        name="bare",
        description="test circuit",
        circuit=Circuit(elements, ground=("0",)),
        mechanism=coupled_shafts(),
        damper=Damper(
            "none",
            "R",
            ControlMap("regenerative", 0.5, 0.5),
            lambda d_r, d_d, direction, scheme: {"g": d_r},
        ),
        pwm=PWM(f_pwm, alignment=alignment),
    )


# -- (a) RL circuit ---------------------------------------------------------------------
V, R, L, VF, RD = 10.0, 10.0, 10e-3, 0.7, 0.05


def _rl_system(alignment: str = "edge") -> System:
    return _bare_system(
        [
            VoltageSource("vs", "in", "0", V),
            Mosfet("Q", "in", "sw", "g", SWITCH),
            Resistor("R", "sw", "m", R),
            Inductor("L", "m", "0", L),
            Diode("Dfw", "0", "sw", forward_voltage=VF, on_resistance=RD),
        ],
        alignment=alignment,
    )


def _rl_analytic(t: np.ndarray, on: float, off: float, period: float) -> np.ndarray:
    """Piecewise-exponential current: channel on over [on, off) of every period, else the
    freewheel diode carries the decaying current until it reaches zero."""
    r_on = R + SWITCH.on_resistance
    r_off = R + RD
    out = np.empty_like(t)
    i0, k = 0.0, 0  # current at the start of period k
    for j, tj in enumerate(t):
        while tj >= (k + 1) * period:  # advance whole periods
            i0 = _rl_period(i0, on, off, period, period, r_on, r_off)
            k += 1
        out[j] = _rl_period(i0, on, off, period, tj - k * period, r_on, r_off)
    return out


def _rl_period(i0, on, off, period, tau, r_on, r_off) -> float:
    """Current at ``tau`` into a period starting at ``i0`` [A]."""
    segments = [(0.0, on, False), (on, off, True), (off, period, False)]
    i = i0
    for a, b, conducting in segments:
        if tau <= a:
            break
        dt = min(tau, b) - a
        if dt <= 0:
            continue
        i_inf, tc = (V / r_on, L / r_on) if conducting else (-VF / r_off, L / r_off)
        i = i_inf + (i - i_inf) * math.exp(-dt / tc)
        if not conducting:
            i = max(i, 0.0)  # the freewheel diode blocks once the current reaches zero
    return i


@pytest.mark.requires_ngspice
def test_rl_gate_held_on_matches_exponential():
    sys_ = _rl_system()
    res = simulate_spice(sys_, u=1.0, t_stop=5e-3, t_step=2e-6)
    t, i = res.time, res.branch_current("L")
    r_tot = R + SWITCH.on_resistance
    ana = V / r_tot * (1 - np.exp(-t * r_tot / L))
    err = np.max(np.abs(i - ana)) / (V / r_tot)
    assert err < 5e-3, err


@pytest.mark.requires_ngspice
@pytest.mark.parametrize("alignment", ["edge", "center"])
def test_rl_pwm_gate_matches_piecewise_exponential(alignment):
    sys_ = _rl_system(alignment)
    duty = 0.5
    on, off = sys_.pwm.on_interval(duty)
    res = simulate_spice(sys_, u=duty, t_stop=10e-3, t_step=5e-6)
    t, i = res.time, res.branch_current("L")
    ana = _rl_analytic(t, on, off, sys_.pwm.period)
    err = np.max(np.abs(i - ana)) / (V / (R + SWITCH.on_resistance))
    assert err < 5e-3, err
    # The current through the freewheel diode is the inductor's while the channel is off.
    phase = np.mod(t, sys_.pwm.period)
    off_state = (phase < on - 1e-6) | (phase > off + 1e-6)
    assert np.allclose(res.branch_current("Dfw")[off_state], i[off_state], atol=1e-3)


# -- (b) PWL diode --------------------------------------------------------------------
RS = 100.0
DIODE = {"forward_voltage": 0.7, "on_resistance": 0.09, "off_resistance": 1e6}
CLAMP = {"forward_voltage": 100.0, "on_resistance": 1.0, "off_resistance": 1e6}
# (supply voltage [V], diode parameters): reverse, leakage below the knee, then forward
# currents of about 1 mA, 10 mA, 0.1 A and 1 A; an avalanche-like clamp at 0.5 A.
POINTS = [
    (-5.0, DIODE),
    (0.5, DIODE),
    (0.8, DIODE),
    (1.7, DIODE),
    (10.7, DIODE),
    (100.7, DIODE),
    (150.0, CLAMP),
]


def _pwl(v_supply: float, p: dict) -> tuple[float, float]:
    """PWL current [A] and diode voltage [V] behind the series resistor RS."""
    i_on = (v_supply - p["forward_voltage"]) / (RS + p["on_resistance"])
    i = i_on if i_on > 0 else v_supply / (RS + p["off_resistance"])
    return i, v_supply - RS * i


@pytest.mark.requires_ngspice
def test_pwl_diode_law_at_operating_points():
    elements = []
    for k, (vs, p) in enumerate(POINTS):
        elements += [
            VoltageSource(f"v{k}", f"a{k}", "0", vs),
            Resistor(f"r{k}", f"a{k}", f"d{k}", RS),
            Diode(f"D{k}", f"d{k}", "0", **p),
        ]
    res = simulate_spice(_bare_system(elements), u=0.0, t_stop=1e-6, t_step=1e-7)
    for k, (vs, p) in enumerate(POINTS):
        i_ref, v_ref = _pwl(vs, p)
        i = res.branch_current(f"D{k}")[-1]
        v = res.branch_voltage(f"D{k}")[-1]
        assert i == pytest.approx(i_ref, rel=1e-2), (vs, i, i_ref)
        assert v == pytest.approx(v_ref, rel=1e-2), (vs, v, v_ref)


# -- (c) the test rig ---------------------------------------------------------------------
@pytest.mark.requires_ngspice
@pytest.mark.parametrize("u", [0.5, 0.25, 0.75])
def test_rig_steady_state_is_plausible_and_energy_closes(u):
    # u = 0.5 holds every gate constant (hybrid map: D_r = 1, D_d = 0); 0.25 and 0.75
    # switch S1 and S2 at 490.2 Hz.
    res = simulate_spice(make_test_rig(), u=u, t_stop=0.3, f_pwm=490.2, initial_speed=15.0)
    avg = res.cycle_averages(0.2)
    assert 5.0 < avg["speed"] < 25.0
    assert -0.5 < avg["damper.current"] < 0.0
    assert avg["driver.current"] > 0.0
    assert avg["load_power"] > 0.0
    # Steady state: the last 50 ms average as the 100 ms window does.
    assert res.cycle_averages(0.25)["speed"] == pytest.approx(avg["speed"], rel=5e-3)
    ledger = res.energy_ledger()
    assert abs(ledger["relative"]) < 0.02, ledger
    assert res.runtime < 60.0
    for x in (res.time, res.speed, res.load_current, res.load_power, *res.currents.values()):
        assert x.shape == res.time.shape and np.all(np.isfinite(x))
    assert np.all(np.diff(res.time) > 0)


# -- netlist and runner -------------------------------------------------------------------
def test_netlist_derives_from_values_and_sanitises_names():
    sys_ = make_test_rig().with_parameters({"load.resistance": 30.0})
    text = to_netlist(sys_, u=0.25, t_stop=1e-3, t_step=1e-5)
    circuit = text.split(".control")[0].splitlines()[1:]  # after the title line
    lines = [ln for ln in circuit if ln and not ln.startswith(("*", "."))]
    assert "r_load x_load 0 30.0" in lines
    assert any(ln.startswith("b_damper_emf ") and "0.424*v(m_shaft_speed)" in ln for ln in lines)
    assert any("PULSE(" in ln for ln in lines)  # S1 modulated at D_r = 0.5
    for ln in lines:  # instance and node names: lower case, no dots
        for name in ln.split()[:3]:
            assert "." not in name and name == name.lower(), ln
    assert ".tran" in text and "uic" in text and "method=gear" in text


@pytest.mark.requires_ngspice
def test_run_ngspice_adds_a_control_block():
    deck = "rc\nV1 in 0 DC 1\nR1 in out 1k\nC1 out 0 1u IC=0\n.tran 1e-5 5e-3 uic\n.end\n"
    out = run_ngspice(deck, ["v(out)"])
    t, v = out["time"], out["v(out)"]
    assert np.max(np.abs(v - (1 - np.exp(-t / 1e-3)))) < 5e-3


def test_missing_ngspice_raises_clear_error(monkeypatch):
    monkeypatch.setenv("PATH", "")
    with pytest.raises(RuntimeError) as exc:
        run_ngspice("x\n.end\n", ["v(a)"])
    assert str(exc.value) == NGSPICE_MISSING
