"""Axis specifications, the Cartesian grid and stable point identifiers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.studies.grid import ACCEPTED_FORMS, AxisSpecError, Grid, parse_axis, point_id

ROOT = Path(__file__).resolve().parents[3]


# --------------------------------------------------------------------------------------
# parse_axis: every accepted form


def test_log_form_has_count_values_with_exact_ends_and_constant_ratio():
    values = parse_axis("f_pwm", "100:100000:log:13")
    assert values.dtype == np.float64
    assert len(values) == 13
    assert values[0] == 100.0 and values[-1] == 100000.0
    assert values[4] == 1000.0 and values[8] == 10000.0  # decades land exactly
    ratios = values[1:] / values[:-1]
    np.testing.assert_allclose(ratios, 10**0.25, rtol=1e-11)


def test_step_form_is_inclusive_and_exact_in_decimal():
    values = parse_axis("duty", "0:1:0.1")
    assert len(values) == 11
    # i / 10 is the double nearest to the decimal 0.i, what a user means by "0.3".
    assert values.tolist() == [i / 10 for i in range(11)]
    assert values[-1] == 1.0


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("0:0.3:0.1", [0.0, 0.1, 0.2, 0.3]),  # numpy.arange: 3 values, 0.30000000000000004
        ("0.05:0.35:0.1", [0.05, 0.15, 0.25, 0.35]),
        ("0:1:0.3", [0.0, 0.3, 0.6, 0.9]),  # stop not on the step: not included
        ("-1:1:0.5", [-1.0, -0.5, 0.0, 0.5, 1.0]),
        ("1e-3:3e-3:1e-3", [0.001, 0.002, 0.003]),
        ("5:5:1", [5.0]),
        (" 1 : 2 : 0.25 ", [1.0, 1.25, 1.5, 1.75, 2.0]),
    ],
)
def test_step_form_values(spec, expected):
    assert parse_axis("x", spec).tolist() == expected


def test_lin_form():
    values = parse_axis("L", "1e-3:1e-2:lin:5")
    assert values.tolist() == [0.001, 0.00325, 0.0055, 0.00775, 0.01]


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("100:1000:LOG:2", [100.0, 1000.0]),
        ("1:2:Lin:3", [1.0, 1.5, 2.0]),
        ("7:7:lin:1", [7.0]),
        ("3:3:log:1", [3.0]),
    ],
)
def test_spaced_forms_edge_cases(spec, expected):
    assert parse_axis("x", spec).tolist() == expected


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("0.2,0.5,0.8", [0.2, 0.5, 0.8]),
        (" 0.2 , 0.5,0.8 ", [0.2, 0.5, 0.8]),
        ("3,1,2", [3.0, 1.0, 2.0]),  # order kept
        ("-1e-3,2E2", [-0.001, 200.0]),
    ],
)
def test_list_form(spec, expected):
    assert parse_axis("x", spec).tolist() == expected


@pytest.mark.parametrize(("spec", "expected"), [("5", 5.0), (" -2.5e3 ", -2500.0), ("0", 0.0)])
def test_single_form(spec, expected):
    values = parse_axis("x", spec)
    assert values.shape == (1,) and values[0] == expected


# --------------------------------------------------------------------------------------
# parse_axis: every bad input


BAD_SPECS = [
    ("", "empty"),
    ("   ", "empty"),
    ("nan", "not finite"),
    ("inf", "not finite"),
    ("-inf", "not finite"),
    ("abc", "not a number"),
    ("1,nan", "not finite"),
    ("1,,2", "empty list item"),
    ("1,2,", "empty list item"),
    ("1,1", "repeat"),
    ("0:1:0", "step must be > 0"),
    ("0:1:-0.1", "step must be > 0"),
    ("0:nan:0.1", "not finite"),
    ("0:inf:0.1", "not finite"),
    ("0:1:x", "not a number"),
    ("1:0:0.1", "stop < start"),
    ("0:1e7:1e-7", "> 1000000"),
    ("0:1:log:5", "log bounds must be > 0"),
    ("-1:10:log:3", "log bounds must be > 0"),
    ("1:10:log:0", "count 0 is < 1"),
    ("1:10:lin:-2", "count -2 is < 1"),
    ("1:10:lin:2.5", "not an integer"),
    ("10:1:lin:3", "stop < start"),
    ("10:1:log:3", "stop < start"),
    ("1:nan:lin:3", "not finite"),
    ("1:2:lin:1", "count 1 needs start == stop"),
    ("2:2:lin:3", "start == stop needs count 1"),
    ("1:2", "not a known range form"),
    ("1:2:3:4", "not a known range form"),
    ("1:2:cubic:3", "not a known range form"),
]


@pytest.mark.parametrize(("spec", "reason"), BAD_SPECS)
def test_bad_spec_raises_one_line_value_error_naming_axis_spec_and_forms(spec, reason):
    with pytest.raises(AxisSpecError) as info:
        parse_axis("duty", spec)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "\n" not in message
    assert "'duty'" in message
    assert repr(spec) in message
    assert ACCEPTED_FORMS in message
    assert reason in message


def test_non_string_spec_is_rejected():
    with pytest.raises(AxisSpecError, match="expected a string"):
        parse_axis("x", 5)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# Grid


def test_grid_points_are_the_cartesian_product_in_c_order():
    grid = Grid({"a": [1.0, 2.0], "b": [10.0, 20.0, 30.0]}, units={"a": "m"})
    assert grid.names == ("a", "b")
    assert grid.shape == (2, 3)
    assert grid.size == len(grid) == 6
    assert grid.units == {"a": "m", "b": ""}
    points = list(grid.points())
    assert points == [{"a": a, "b": b} for a in (1.0, 2.0) for b in (10.0, 20.0, 30.0)]
    assert all(type(v) is float for p in points for v in p.values())
    assert [grid.index(p) for p in points] == list(np.ndindex(grid.shape))


def test_integer_axis_gives_python_ints():
    grid = Grid({"n": np.arange(3)})
    assert [p["n"] for p in grid.points()] == [0, 1, 2]
    assert all(type(p["n"]) is int for p in grid.points())


def test_grid_from_specs_and_copies_its_input():
    values = [0.2, 0.5]
    grid = Grid.from_specs({"f": "100:1000:log:2", "duty": "0.2,0.5"}, units={"f": "Hz"})
    assert grid.names == ("f", "duty")
    assert grid.axes["f"].tolist() == [100.0, 1000.0]
    assert grid.units == {"f": "Hz", "duty": ""}
    direct = Grid({"d": values})
    values.append(0.9)
    assert direct.axes["d"].tolist() == [0.2, 0.5]
    with pytest.raises(ValueError, match="read-only"):
        direct.axes["d"][0] = 1.0


@pytest.mark.parametrize(
    ("axes", "units", "match"),
    [
        ({}, {}, "at least one axis"),
        ({"1a": [1.0]}, {}, "not a Python identifier"),
        ({"a b": [1.0]}, {}, "not a Python identifier"),
        ({"lambda": [1.0]}, {}, "not a Python identifier"),
        ({"a": []}, {}, "non-empty"),
        ({"a": [[1.0, 2.0]]}, {}, "1-D"),
        ({"a": ["x", "y"]}, {}, "numeric"),
        ({"a": [True, False]}, {}, "numeric"),
        ({"a": [1.0, np.nan]}, {}, "NaN"),
        ({"a": [1.0, np.inf]}, {}, "NaN or infinite"),
        ({"a": [0.3, 0.1 + 0.2]}, {}, "repeated"),
        ({"a": [1.0]}, {"b": "m"}, "unknown axes"),
        ({"a": [1.0]}, {"a": 3}, "must be a string"),
    ],
)
def test_grid_rejects_bad_axes(axes, units, match):
    with pytest.raises(ValueError, match=match):
        Grid(axes, units)


def test_scalar_axis_becomes_one_value():
    assert Grid({"a": 5.0}).axes["a"].tolist() == [5.0]


def test_grid_dict_round_trip_through_json_and_equality():
    grid = Grid({"f": [100.0, 177.827941], "n": [1, 2]}, units={"f": "Hz"})
    again = Grid.from_dict(json.loads(json.dumps(grid.to_dict())))
    assert again == grid
    assert again.axes["n"].dtype.kind == "i"
    assert Grid({"f": [100.0, 177.827941], "n": [1, 3]}, units={"f": "Hz"}) != grid
    assert Grid({"f": [100.0, 177.827941], "n": [1, 2]}) != grid  # units differ


def test_superset_and_missing_values():
    small = Grid({"a": [1.0, 2.0], "b": [0.1]})
    big = Grid({"b": [0.3, 0.1 + 0.0], "a": [3.0, 2.0, 1.0]})  # any order, rounding
    assert big.issuperset(small)
    assert big.missing_values(small) == {}
    assert not small.issuperset(big)
    assert small.missing_values(big) == {"a": [3.0], "b": [0.3]}
    assert not big.issuperset(Grid({"a": [1.0]}))  # different axis names
    assert big.missing_values(Grid({"c": [1.0]})) == {"c": [1.0]}


# --------------------------------------------------------------------------------------
# point_id


def test_point_id_golden_values():
    # Changing these breaks resuming every existing store: only with a format version bump.
    assert point_id({"f_pwm": 1000.0, "duty": 0.5}) == "ff94f53e07f4538b"
    assert point_id({"a": 1}) == "78e30e0c5c360d75"


def test_point_id_ignores_order_rounding_sign_of_zero_and_int_vs_float():
    assert point_id({"a": 1.0, "b": 2.0}) == point_id({"b": 2.0, "a": 1.0})
    assert point_id({"a": 0.1 + 0.2}) == point_id({"a": 0.3})
    assert point_id({"a": -0.0}) == point_id({"a": 0.0}) == point_id({"a": 0})
    assert point_id({"a": 5}) == point_id({"a": np.float64(5.0)})
    assert point_id({"a": 0.3}) != point_id({"a": 0.30001})
    assert point_id({"a": 1.0}) != point_id({"b": 1.0})
    assert point_id({"a": 1.0, "b": 2.0}) != point_id({"a": 2.0, "b": 1.0})


def test_point_ids_of_a_grid_are_distinct_and_checked():
    grid = Grid.from_specs({"f": "100:100000:log:13", "duty": "0:1:0.1"})
    ids = [grid.point_id(p) for p in grid.points()]
    assert len(set(ids)) == grid.size == 143
    with pytest.raises(ValueError, match="axis names"):
        grid.point_id({"f": 100.0})


def test_point_id_is_stable_across_processes():
    code = (
        "from cosim.studies.grid import point_id;"
        "print(point_id({'f_pwm': 177.827941, 'duty': 0.1, 'L': 1e-3}))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip() == point_id({"L": 1e-3, "duty": 0.1, "f_pwm": 177.827941})
