"""Bad input gets one clear error naming the parameter and value."""

import math

import pytest
from cosim.models import get_system, paper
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
    # Channel off, the clamp still takes the current: not ill-posed.
    Circuit(
        [
            VoltageSource("v", "a", "0", 5.0),
            Inductor("l", "a", "b", 1e-3),
            Mosfet("m", "b", "c", "g", IRF520),
            Resistor("r", "c", "0", 1.0),
        ]
    )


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
