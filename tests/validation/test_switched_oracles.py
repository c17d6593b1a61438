"""The switched engine against analytic oracles.

Small circuits are run through the public API: a `System` whose mechanism is a shaft of
huge inertia (a speed source the circuit does not load) and whose single gate ``G``
follows the damper command as its duty. Expected values are closed forms of first-order
circuits, written out here from the element values, independent of the engine's tableau.
"""

import math
import signal
from contextlib import contextmanager

import numpy as np
import pytest
import sympy as sp
from cosim.models import paper
from cosim.models.components import (
    Capacitor,
    DCMotor,
    Diode,
    Inductor,
    Mosfet,
    Resistor,
    VoltageSource,
)
from cosim.models.dampers import IRF520

from cosim.circuit import Circuit
from cosim.control import PWM, ControlMap
from cosim.errors import CircuitError
from cosim.mechanism import Mechanism
from cosim.simulation import simulate
from cosim.system import Damper, System

#: The bridge's IRF520 ratings (cosim.models.dampers): the closed forms read its values.
FET = IRF520
R_OFF = FET.off_resistance  # leakage of every blocking channel, diode and clamp [Ω]


def shaft(*, inertia: float = 1e30, speed: float = 0.0, torque: float = 0.0) -> Mechanism:
    """A bare shaft [kg·m²] under a constant torque [N·m]; a huge inertia makes it a
    speed source [rad/s]."""
    angle, w = sp.symbols("shaft.angle shaft.speed", real=True)
    return Mechanism(
        name="shaft",
        states=[angle, w],
        units={angle: "rad", w: "rad/s"},
        shaft_speed=w,
        shaft_inertia=sp.Float(inertia),
        shaft_torque=sp.Float(torque),
        rhs={angle: w},
        work={"load": sp.Float(torque) * w},
        # A speed source's kinetic energy is no part of the circuit's ledger.
        stored={"kinetic": sp.Float(inertia) * w**2 / 2} if inertia < 1e6 else {},
        initial={angle: 0.0, w: speed},
    )


def one_gate(d_r: float, d_d: float, direction: int, scheme: str) -> dict[str, float]:
    """Gate ``G`` takes the duty D_r = u of the regenerative map."""
    return {"G": d_r}


def circuit_system(elements, *, f_pwm: float, storage: str, mechanism=None, ground=("0",)):
    return System(
        name="oracle",
        description="analytic test circuit",
        circuit=Circuit(elements, ground=ground),
        mechanism=mechanism or shaft(),
        damper=Damper("none", storage, ControlMap("regenerative"), one_gate),
        pwm=PWM(f_pwm),
    )


def parallel(*rs: float) -> float:
    return 1.0 / sum(1.0 / r for r in rs)


def first_order(i0: float, i_inf: float, tau: float, t):
    """``i(t)`` of ``L di/dt = R (i_inf - i)`` from ``i0`` [A]."""
    return i_inf + (i0 - i_inf) * np.exp(-np.asarray(t) / tau)


# -- (b) RL step and RL PWM train -----------------------------------------------------------
V, R, L = 10.0, 10.0, 1e-3


@pytest.mark.parametrize("method", ["auto", "solve_ivp"])
@pytest.mark.parametrize("i0", [0.0, -0.5])
def test_rl_step_matches_its_closed_form(i0, method):
    system = circuit_system(
        [
            VoltageSource("V", "a", "0", V),
            Resistor("R", "a", "b", R, role="load"),
            Inductor("L", "b", "0", L, initial_current=i0),
        ],
        f_pwm=20e3,
        storage="R",
    )
    t_end = 8 * L / R
    r = simulate(system, u=0.0, t_span=(0.0, t_end), fidelity="switched", method=method)
    tau, i_inf = L / R, V / R
    assert len(r.t) >= 10
    exact = first_order(i0, i_inf, tau, r.t)
    assert np.max(np.abs(r["L.i"] - exact)) <= 1e-6 * i_inf
    # Energies: source ∫V i dt, resistor ∫R i² dt, in closed form.
    a, b = i_inf, i0 - i_inf
    e1 = 1.0 - math.exp(-t_end / tau)
    e2 = 1.0 - math.exp(-2 * t_end / tau)
    q = a * t_end + b * tau * e1
    i2 = a * a * t_end + 2 * a * b * tau * e1 + b * b * tau / 2 * e2
    led = r.ledger
    assert led.inputs["V"] == pytest.approx(V * q, rel=1e-6)
    assert led.delivered["R"] == pytest.approx(R * i2, rel=1e-6)
    assert abs(led.residual) <= 1e-9 * abs(V * q)


def buck(duty: float, f_pwm: float):
    """Source, high-side MOSFET, free-wheeling diode, R-L load: a PWM-driven RL circuit."""
    diode = dict(forward_voltage=0.7, on_resistance=0.02, off_resistance=R_OFF)
    system = circuit_system(
        [
            VoltageSource("V", "vs", "0", V),
            Mosfet("M", "vs", "sw", "G", FET),
            Diode("D", "0", "sw", **diode),
            Resistor("R", "sw", "m", R, role="load"),
            Inductor("L", "m", "0", L),
        ],
        f_pwm=f_pwm,
        storage="R",
    )
    # Thevenin source behind the R-L load, by hand. Gate on: channel ∥ two blocking
    # paths of the MOSFET from vs, the diode's leakage to ground. Gate off: three
    # blocking paths from vs, the conducting diode (-V_f behind R_on) to ground.
    rp = parallel(FET.on_resistance, R_OFF, R_OFF)
    on = (V * R_OFF / (rp + R_OFF), parallel(rp, R_OFF))
    r1, rd = R_OFF / 3, diode["on_resistance"]
    off = ((V / r1 - diode["forward_voltage"] / rd) / (1 / r1 + 1 / rd), parallel(r1, rd))
    phases = []
    for (vth, rth), h in ((on, duty / f_pwm), (off, (1 - duty) / f_pwm)):
        phases.append(((vth / (rth + R)), L / (rth + R), h))
    return system, phases


def buck_oracle(phases, n_periods: int):
    """Exact per-period recursion: current at every edge, and every period's mean."""
    i, edges, means = 0.0, [0.0], []
    for _ in range(n_periods):
        total = 0.0
        for i_inf, tau, h in phases:
            total += i_inf * h + (i - i_inf) * tau * (1 - math.exp(-h / tau))
            i = float(first_order(i, i_inf, tau, h))
            edges.append(i)
        means.append(total / sum(p[2] for p in phases))
    return np.array(edges), np.array(means)


def test_rl_pwm_train_matches_the_exact_recursion_and_the_ripple_formula():
    duty, f_pwm, n = 0.4, 20e3, 200
    system, phases = buck(duty, f_pwm)
    T = 1 / f_pwm
    r = simulate(system, u=duty, t_span=(0.0, n * T), fidelity="switched")
    edges, means = buck_oracle(phases, n)
    edge_times = np.sort(np.concatenate([np.arange(n + 1) * T, (np.arange(n) + duty) * T]))
    scale = np.max(np.abs(edges))
    # The engine records every PWM edge: compare the current there.
    idx = np.searchsorted(r.t, edge_times - 1e-6 * T)
    assert np.allclose(r.t[idx], edge_times, rtol=0, atol=1e-9 * T)
    assert np.max(np.abs(r["L.i"][idx] - edges)) <= 1e-6 * scale
    _, mean = r.cycle_average("L.i")
    assert np.max(np.abs(mean - means)) <= 1e-6 * scale
    # Periodic steady state: the fixed point of the period map, in closed form.
    (a_on, tau_on, h_on), (a_off, tau_off, h_off) = phases
    e1, e2 = math.exp(-h_on / tau_on), math.exp(-h_off / tau_off)
    i_min = (a_off * (1 - e2) + a_on * (1 - e1) * e2) / (1 - e1 * e2)
    i_max = a_on + (i_min - a_on) * e1
    assert r["L.i"][idx[-1]] == pytest.approx(i_min, rel=1e-6)
    assert r["L.i"][idx[-2]] == pytest.approx(i_max, rel=1e-6)
    ripple = r["L.i"][idx[-2]] - r["L.i"][idx[-3]]
    assert ripple == pytest.approx(i_max - i_min, rel=1e-6)
    # Continuous conduction throughout: the diode took over at every turn-off.
    assert r.ledger.losses_by_kind()["diode"] > 0
    assert abs(r.ledger.residual) <= 1e-6 * r.ledger.inputs["V"]


# -- (d) avalanche energy of an interrupted inductive current --------------------------------
def test_avalanche_takes_the_inductive_energy_plus_the_source_share():
    vs, rs, ind, i0 = 24.0, 2.0, 1e-3, 2.0
    system = circuit_system(
        [
            VoltageSource("V", "vs", "0", vs),
            Resistor("R", "vs", "a", rs, role="load"),
            Inductor("L", "a", "d", ind, initial_current=i0),
            Mosfet("M", "d", "0", "G", FET),
        ],
        f_pwm=1e3,
        storage="R",
    )
    # Gate off from t = 0 (u = 0): the clamp holds V_DS = V_BR + R_av i until i = 0.
    vbr, rav = FET.breakdown_voltage, FET.avalanche_resistance
    i_inf, tau = (vs - vbr) / (rs + rav), ind / (rs + rav)
    t_clamp = tau * math.log((i0 - i_inf) / -i_inf)
    r = simulate(system, u=0.0, t_span=(0.0, 3 * t_clamp), fidelity="switched")
    e = math.exp(-t_clamp / tau)
    charge = i_inf * t_clamp + tau * i0
    i_sq = i_inf**2 * t_clamp + 2 * i_inf * (i0 - i_inf) * tau * (1 - e)
    i_sq += (i0 - i_inf) ** 2 * tau / 2 * (1 - e * e)
    source_share = vs * charge - rs * i_sq
    expected = 0.5 * ind * i0**2 + source_share
    assert source_share > 0.2 * expected  # the source's share matters at this 1 % check
    e_av = r.ledger.losses_by_kind()["avalanche"]
    assert e_av == pytest.approx(expected, rel=0.01)
    off = [t for t, k in zip(r.events.times, r.events.kinds, strict=True) if k == "M.avalanche:off"]
    assert len(off) == 1 and off[0] == pytest.approx(t_clamp, rel=1e-3)
    assert abs(r.ledger.residual) <= 1e-6 * expected


# -- (f) ill-posed circuits, beyond tests/unit/test_bad_input.py -----------------------------
@pytest.mark.parametrize(
    "elements, ground, needle",
    [
        (  # a capacitor straight across a voltage source
            [
                VoltageSource("v", "a", "0", 5.0),
                Capacitor("c", "a", "0", 1e-6),
                Resistor("r", "a", "0", 1.0),
            ],
            ("0",),
            "loop of voltage sources and capacitors: c, v",
        ),
        (  # two capacitors in parallel: a loop of capacitors only
            [
                Resistor("r", "a", "0", 1.0),
                Capacitor("c1", "a", "b", 1e-6),
                Capacitor("c2", "a", "b", 2e-6),
                Resistor("r2", "b", "0", 1.0),
            ],
            ("0",),
            "loop of voltage sources and capacitors: c1, c2",
        ),
        (  # a source between the two ground nodes
            [
                VoltageSource("v", "g1", "g2", 5.0),
                Resistor("r", "g1", "g2", 1.0),
            ],
            ("g1", "g2"),
            "joins two ground nodes",
        ),
        (  # an island with no ground node
            [
                VoltageSource("v", "a", "0", 5.0),
                Resistor("r", "a", "0", 1.0),
                Resistor("r3", "x", "y", 1.0),
                Resistor("r4", "y", "x", 1.0),
            ],
            ("0",),
            "has no ground node",
        ),
        (  # diodes back to back in series with an inductor: no path in either direction
            [
                VoltageSource("v", "a", "0", 5.0),
                Inductor("l", "a", "b", 1e-3),
                Diode("d1", "b", "c"),
                Diode("d2", "0", "c"),
            ],
            ("0",),
            "inductor 'l'",
        ),
        (  # two inductors whose only link is each other: KCL fixes one current by the
            # other, so the two currents cannot both be states (an inductor cut-set)
            [
                VoltageSource("v", "a", "0", 5.0),
                Resistor("r", "a", "b", 1.0),
                Inductor("l1", "b", "m", 1e-3),
                Inductor("l2", "m", "0", 1e-3),
            ],
            ("0",),
            "inductors l1, l2 form a cut-set",
        ),
        (  # a loop of a source, a capacitor and a second source: only those are named
            [
                VoltageSource("v", "a", "0", 5.0),
                Resistor("r", "a", "b", 1.0),
                Capacitor("c1", "b", "0", 1e-3),
                VoltageSource("v2", "b", "0", 1.0),
            ],
            ("0",),
            "loop of voltage sources and capacitors: c1, v2 ",
        ),
    ],
)
def test_ill_posed_circuit_gets_one_clear_line(elements, ground, needle):
    with pytest.raises(CircuitError) as info:
        Circuit(elements, ground=ground)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


# -- (g) the chattering guard ----------------------------------------------------------------
@contextmanager
def deadline(seconds: int):
    def fail(*_):
        raise TimeoutError(f"no result within {seconds} s: the engine hangs")

    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def coasting_motor(
    friction: float, *, speed: float, torque: float = 0.0, k: float = 0.01, load: float = 10.0
):
    """A light motor on a ``load`` resistor [Ω], coasting against its Coulomb friction
    [N·m] from ``speed`` [rad/s] under a constant ``torque`` [N·m]."""
    motor = DCMotor(
        "m",
        "a",
        "0",
        resistance=10.0,
        inductance=1e-4,
        torque_constant=k,
        coulomb_friction=friction,
    )
    # The diode never conducts (the EMF stays far below 0.7 V); it keeps the circuit
    # off the engine's no-diode path (see NO_DIODE_BUG).
    return circuit_system(
        [
            motor,
            Resistor("r", "a", "0", load, role="load"),
            Diode("d", "0", "a"),
        ],
        f_pwm=20e3,
        storage="r",
        mechanism=shaft(inertia=1e-6, speed=speed, torque=torque),
    )


@pytest.mark.parametrize("friction", [1e-2, 1e-3], ids=["hard", "soft"])
def test_solve_ivp_path_sticks_a_coasting_motor(friction):
    # The solve_ivp propagator applies the engines' stick/slip rule
    # (cosim.engines.events): once Coulomb friction stops the shaft it is held, no
    # sliding mode of direction events, and it agrees with the exact path.
    system = coasting_motor(friction, speed=0.05)
    with deadline(20):
        r = simulate(system, u=0.0, t_span=(0.0, 0.01), fidelity="switched", method="solve_ivp")
        ref = simulate(system, u=0.0, t_span=(0.0, 0.01), fidelity="switched", method="exact")
    assert r.events.counts.get("direction") == 1 == ref.events.counts.get("direction")
    assert "breakaway" not in r.events.summary()
    (t_stop,) = [t for t, k in zip(r.events.times, r.events.kinds, strict=True) if k == "direction"]
    (t_ref,) = [
        t for t, k in zip(ref.events.times, ref.events.kinds, strict=True) if k == "direction"
    ]
    assert t_stop == pytest.approx(t_ref, rel=1e-6)
    assert np.all(r["shaft.speed"][r.t > t_stop * (1 + 1e-6)] == 0.0)


def test_coulomb_friction_stops_the_shaft_at_the_closed_form_instant_and_holds_it():
    # A torque below the friction cannot turn a stopped shaft: the default propagator
    # sticks (no chattering) at t = ω0 J / (τ_c − τ). The winding sees a 1 MΩ load, so
    # the electrical torque is ~1e-10 of the friction.
    tau_c, tau, J, w0 = 1e-3, 4e-4, 1e-6, 0.05
    system = coasting_motor(tau_c, speed=w0, torque=tau, k=1e-3, load=1e6)
    t_stop = w0 * J / (tau_c - tau)
    with deadline(20):
        r = simulate(system, u=0.0, t_span=(0.0, 4 * t_stop), fidelity="switched")
    stops = [t for t, k in zip(r.events.times, r.events.kinds, strict=True) if k == "direction"]
    assert len(stops) == 1 and stops[0] == pytest.approx(t_stop, rel=1e-6)
    assert "breakaway" not in r.events.summary()
    w = r["shaft.speed"]
    assert np.all(np.abs(w[r.t > t_stop * (1 + 1e-6)]) <= 1e-12)
    led = r.ledger
    assert led.losses_by_kind()["friction"] == pytest.approx(tau_c * w0 * t_stop / 2, rel=1e-6)
    assert led.inputs["shaft.load"] == pytest.approx(tau * w0 * t_stop / 2, rel=1e-6)
    assert abs(led.residual) <= 1e-6 * J * w0**2 / 2


# -- (c) the ledger closes for every paper system ------------------------------------------
@pytest.mark.parametrize(
    "make, kw",
    [
        pytest.param(
            lambda: paper.test_rig().with_parameters({"pwm.frequency": 20e3}),
            dict(u=0.8, t_span=(0, 0.004), initial_state={"shaft.speed": 18.0}),
            id="test_rig-hybrid-dynamic",
        ),
        pytest.param(
            lambda: paper.test_rig(supply_voltage=-10.0).with_parameters({"pwm.frequency": 20e3}),
            dict(u=0.3, t_span=(0, 0.004), initial_state={"shaft.speed": -18.0}),
            id="test_rig-reverse",
        ),
        pytest.param(
            lambda: paper.pendulum_ideal_via(),
            dict(u=0.3, t_span=(0, 0.005)),
            id="pendulum_ideal_via-regenerative",
        ),
        pytest.param(
            lambda: paper.pendulum_ideal_via(),
            dict(u=0.7, t_span=(0, 0.005)),
            id="pendulum_ideal_via-hybrid",
        ),
        pytest.param(
            lambda: paper.maccepa_vd(f_pwm=5e3),
            dict(
                u=0.3,
                t_span=(0, 0.004),
                initial_state={"link.theta1": 0.5, "link.theta2": 0.5},
            ),
            id="maccepa_vd",
        ),
    ],
)
def test_switched_ledger_closes_for_each_paper_system(make, kw):
    r = simulate(make(), fidelity="switched", **kw)
    led = r.ledger
    assert led.E > 0
    assert abs(led.residual) <= 1e-6 * led.E
    # Every joule of actuator work is accounted for: stored, lost or delivered.
    assert led.E_rege > 0 and sum(led.dissipated.values()) > 0
