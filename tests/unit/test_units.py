"""cosim.units: values with units converted to SI by pint, refused in one line when of
another dimension, and pint imported only where a unit is read."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys

import pytest

from cosim.errors import ParameterError, UnitError
from cosim.parameters import Parameter
from cosim.units import SIValue, factor_to, parse_value, si_unit


@pytest.mark.parametrize(
    ("text", "si", "unit"),
    [
        ("0.5 mH", 0.5e-3, "H"),
        ("0.5mH", 0.5e-3, "H"),
        ("2 kΩ", 2e3, "Ω"),
        ("2kohm", 2e3, "Ω"),
        ("3 µA", 3e-6, "A"),
        ("3 uA", 3e-6, "A"),
        ("150 rpm", 150 * 2 * math.pi / 60, "rad/s"),
        ("90 deg", math.pi / 2, "rad"),
        ("21.2 mN·m/A", 21.2e-3, "N·m/A"),
        ("2 g·m²", 2e-3, "kg·m²"),
        ("2 g*m**2", 2e-3, "kg·m²"),
        ("1 mJ", 1e-3, "J"),
        ("1 mN·m", 1e-3, "N·m"),
    ],
)
def test_a_value_with_a_unit_is_converted_to_the_si_unit_of_its_dimension(text, si, unit):
    v = parse_value(text, "x")
    assert isinstance(v, SIValue) and float(v) == pytest.approx(si, rel=1e-12)
    assert si_unit(v.given) == unit


def test_a_number_without_unit_is_si_and_a_target_unit_converts_and_checks():
    assert parse_value("50", "R") == 50.0 and not isinstance(parse_value("50", "R"), SIValue)
    assert parse_value("0.05 kΩ", "R", "Ω") == pytest.approx(50.0)
    assert factor_to("mH", "H") == pytest.approx(1e-3)
    with pytest.raises(UnitError, match="R: unit 'mH' has the wrong dimension: expected Ω"):
        parse_value("5 mH", "R", "Ω")


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ("2 V", "damper.inductance: unit 'V' has the wrong dimension: expected H"),
        ("2 blorp", "damper.inductance: unit 'blorp' is unknown"),
        ("20 degC", "damper.inductance: unit 'degC'"),
        ("abc", "damper.inductance = 'abc' is not a number"),
    ],
)
def test_a_parameter_refuses_a_unit_of_another_dimension_in_one_line(value, needle):
    p = Parameter("damper.inductance", 1e-3, "H", lower=0.0, lower_open=True)
    assert p.with_value("2 mH").value == pytest.approx(2e-3)
    assert p.with_value(parse_value("2 mH", "--param L")).value == pytest.approx(2e-3)
    with pytest.raises(ParameterError) as info:
        p.with_value(value if value == "abc" else parse_value(value, "damper.inductance"))
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_a_value_with_its_unit_survives_pickling_to_a_worker():
    v = pickle.loads(pickle.dumps(parse_value("0.5 mH", "L")))
    assert isinstance(v, SIValue) and v.given == "mH" and float(v) == pytest.approx(5e-4)


def test_pint_is_imported_only_where_a_unit_is_read():
    code = (
        "import sys, cosim.cli, cosim.models.paper as p\n"
        "from cosim.commands.common import parse_params\n"
        "cosim.cli.build_parser(); p.test_rig().with_parameters({'load.resistance': 30})\n"
        "parse_params(['R_l=50'])\n"
        "print('pint' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
