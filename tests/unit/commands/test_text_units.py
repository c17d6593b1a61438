"""Text outputs carry units beside their numbers."""

import re
import shutil

import pytest

from cosim.cli import main

NUMBER = r"[-+]?\d[\d.]*(?:e[-+]?\d+)?"


def _number_unit_pairs(text: str) -> list[str]:
    return re.findall(rf"{NUMBER} (rad/s|A|W|J|N·m·s/rad|rad|Hz|s)\b", text)


@pytest.mark.skipif(shutil.which("ngspice") is None, reason="ngspice is not installed")
def test_spice_prints_each_average_with_its_unit(capsys):
    assert main(["spice", "test_rig", "--f-pwm", "20000", "--u", "0.2"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  ")]
    averages = [ln for ln in lines if not ln.strip().startswith("waveform")]
    assert averages
    for line in averages:
        # Both the switched and the ngspice value are followed by a unit.
        assert len(_number_unit_pairs(line)) == 2, line


def test_simulate_and_compare_print_units(capsys):
    assert main(["simulate", "test_rig", "--t-end", "0.01", "--fidelity", "averaged"]) == 0
    units = set(_number_unit_pairs(capsys.readouterr().out))
    assert {"rad/s", "A", "N·m·s/rad", "W", "J"} <= units
    assert main(["compare", "test_rig", "--t-end", "0.005"]) == 0
    units = set(_number_unit_pairs(capsys.readouterr().out))
    assert {"rad/s", "rad"} <= units
