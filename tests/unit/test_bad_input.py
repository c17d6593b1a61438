"""Bad input gets one clear error naming the parameter and value."""

import math

import pytest
import sympy as sp
from cosim.models import get_system, mechanisms, paper
from cosim.models.components import Diode, Inductor, Mosfet, Resistor, VoltageSource
from cosim.models.dampers import IRF520

from cosim.circuit import Circuit
from cosim.cli import main
from cosim.control import PWM, ControlMap
from cosim.errors import CircuitError, ParameterError
from cosim.simulation import simulate


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda: Resistor("r", "a", "0", -1.0), "r.resistance = -1"),
        (lambda: Resistor("r", "a", "0", math.nan), "r.resistance = nan"),
        (lambda: PWM(0.0), "pwm.frequency = 0"),
        (lambda: ControlMap("hybrid").duties(1.5), "u = 1.5"),
        (lambda: ControlMap("nonsense"), "scheme = 'nonsense'"),
        (lambda: get_system("nope"), "system 'nope'"),
        (lambda: paper.test_rig().with_parameters({"damper.resistance": -2}), "damper.resistance"),
        (lambda: paper.test_rig().with_parameters({"damper.resistanse": 2}), "did you mean"),
        (lambda: simulate(paper.test_rig(), u=0.3, t_span=(0, 0)), "t_end = 0"),
        (lambda: simulate(paper.test_rig(), u=math.inf, t_span=(0, 1)), "u = inf"),
        (lambda: mechanisms.maccepa_vd(levr=0.04), "unknown parameter(s) levr"),
        (lambda: mechanisms.maccepa_vd(lever=-0.04), "link.lever = -0.04"),
    ],
)
def test_parameter_errors_are_one_line(make, needle):
    with pytest.raises(ParameterError) as info:
        make()
    msg = str(info.value)
    assert needle in msg
    assert "\n" not in msg


def test_cut_inductor_is_rejected():
    with pytest.raises(CircuitError, match="inductor 'l'"):
        # The diode blocks the only way back for current flowing a -> b.
        Circuit(
            [
                VoltageSource("v", "a", "0", 5.0),
                Inductor("l", "a", "b", 1e-3),
                Diode("d", "c", "b"),
                Resistor("r", "c", "0", 1.0),
            ]
        )


def test_mosfet_avalanche_is_a_path_for_an_inductor():
    # Channel and body diode off, the clamp still takes the current: the circuit is
    # accepted, and with the clamp conducting the inductor current is driven down by
    # the breakdown voltage less the source: di/dt = (V - V_BR - i (R + R_av)) / L.
    elements = [
        VoltageSource("v", "a", "0", 5.0),
        Inductor("l", "a", "b", 1e-3),
        Mosfet("m", "b", "c", "g", IRF520),
        Resistor("r", "c", "0", 1.0),
    ]
    circuit = Circuit(elements)
    values = {sp.Symbol(p.name, real=True): p.value for e in elements for p in e.parameters()}
    cc = circuit.compile(values, [])
    names = [circuit.branches[k].name for k in cc.switch_index]
    key = tuple(name == "m.avalanche" for name in names)
    cfg = cc.configuration(key)
    v_br = values[sp.Symbol("m.breakdown_voltage", real=True)]
    r_av = values[sp.Symbol("m.avalanche_resistance", real=True)]
    i = 2.0
    didt = cfg.Ae[0, 0] * i + cfg.be[0]
    # (the 1 MΩ leakage of the blocking branches in parallel shifts it by ~2e-6)
    assert didt == pytest.approx((5.0 - v_br - i * (1.0 + r_av)) / 1e-3, rel=1e-5)
    assert didt < 0.0


def test_source_loop_is_rejected():
    with pytest.raises(CircuitError, match="loop of voltage sources"):
        Circuit([VoltageSource("v1", "a", "0", 5.0), VoltageSource("v2", "a", "0", 3.0)])


def test_floating_node_is_rejected():
    with pytest.raises(CircuitError, match="floating node 'b'"):
        Circuit(
            [
                VoltageSource("v", "a", "0", 5.0),
                Resistor("r", "a", "0", 1.0),
                Resistor("r2", "a", "b", 1.0),
            ]
        )


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "nope"],
        ["simulate", "test_rig", "--u", "2"],
        ["simulate", "test_rig", "--t-end", "-1"],
        ["simulate", "test_rig", "--param", "load.resistance=-5"],
        ["simulate", "test_rig", "--f-pwm", "0"],
    ],
)
def test_cli_exit_status_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


@pytest.mark.parametrize("system", ["test_rig", "pendulum_ideal_via", "maccepa_vd"])
def test_zero_inductance_and_resistance_are_refused_in_one_line(system):
    # An inductor or resistor of zero value has no branch equation the tableau can hold
    # (L = 0 would be a different circuit, the averaged model's L -> 0 limit): refused
    # before any work, naming the parameter and the accepted range. Near-zero values are
    # simulated (tests/validation/test_ledger_fuzz.py closes their ledgers).
    base = get_system(system)
    names = [
        n
        for n, p in base.parameters.items()
        if p.unit in ("H", "Ω") and p.lower == 0.0 and p.lower_open
    ]
    assert any(n.endswith(".inductance") for n in names)
    for name in names:
        with pytest.raises(ParameterError) as info:
            base.with_parameters({name: 0.0})
        msg = str(info.value)
        assert "\n" not in msg and msg.startswith(f"{name} = 0") and "(0," in msg
        assert base.with_parameters({name: 1e-12}).value(name) == 1e-12


@pytest.mark.parametrize("name", ["damper.inductance", "driver.inductance"])
def test_an_inductance_below_the_floor_is_refused_with_its_reason(name):
    # Accepted by its range (> 0) but below cosim.compiled.MIN_INDUCTANCE: refused before
    # any work, naming the parameter and why (the fuzz test shows what runs above it).
    from cosim.compiled import MIN_INDUCTANCE

    system = paper.test_rig().with_parameters({name: MIN_INDUCTANCE / 1e3})
    with pytest.raises(ParameterError) as info:
        simulate(system, u=0.3, t_span=(0, 1e-3))
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{name} = ") and "commutations" in msg
    simulate(system.with_parameters({name: MIN_INDUCTANCE}), u=0.3, t_span=(0, 1e-3))


def test_a_shaft_without_inertia_is_refused_in_one_line():
    system = paper.test_rig().with_parameters(
        {"driver.rotor_inertia": 0.0, "damper.rotor_inertia": 0.0}
    )
    with pytest.raises(ParameterError) as info:
        simulate(system, u=0.3, t_span=(0, 1e-3))
    assert "inertia" in str(info.value) and "\n" not in str(info.value)
