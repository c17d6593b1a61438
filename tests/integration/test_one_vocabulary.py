"""Errors in percent in text, fractions with units in files; which operating point."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from cosim import cli


def _run(capsys, *argv):
    status = cli.main(list(argv))
    captured = capsys.readouterr()
    assert status == 0, captured.err
    return captured.out


def test_compare_text_in_percent_files_in_fractions_with_units(tmp_path, capsys):
    argv = ["compare", "test_rig", "--f-pwm", "20000", "--u", "0.2", "--out", str(tmp_path)]
    text = _run(capsys, *argv)
    assert "error [%]" in text
    out = json.loads((tmp_path / "compare_test_rig.json").read_text())
    assert out["units"]["relative_error"] == "1"
    csv = pd.read_csv(tmp_path / "compare_test_rig_20000Hz.csv", index_col=0)
    assert "relative_error [1]" in csv.columns and "unit" in csv.columns
    fraction = out["comparisons"][0]["quantities"]["damping"]["relative_error"]
    assert csv.loc["damping", "relative_error [1]"] == pytest.approx(fraction)
    shown = [ln for ln in text.splitlines() if ln.startswith("damping ")][0].split()
    fast = [k for k in ("averaged", "cycle") if k in out["comparisons"][0]["quantities"]["damping"]]
    # quantity, unit, switched, the fast models' values, then their errors [%]
    assert float(shown[3 + len(fast)]) == pytest.approx(100 * fraction, rel=1e-5)


def test_sweep_csv_headers_carry_units_and_the_operating_point_is_said(tmp_path, capsys):
    argv = ["sweep", "test_rig", "--f-pwm", "20000", "--u", "0.2", "--workers", "1"]
    text = _run(capsys, *argv, "--no-progress", "--no-figures", "--out", str(tmp_path))
    assert "operating point" in text and "speed_switched" in text
    header = pd.read_csv(tmp_path / "points.csv").columns
    for name in ("f_pwm [Hz]", "u [1]", "err_damping [1]", "speed_switched [rad/s]"):
        assert name in header
    numeric = [c for c in header if c not in ("point_id", "status", "error")]
    assert all(c.endswith("]") for c in numeric), numeric
    out = json.loads(_run(capsys, *argv, "--no-progress", "--json", "--out", str(tmp_path)))
    assert "averaged model's steady speed" in out["operating_point"]
    assert out["units"]["err_damping"] == "1"


def test_rig_says_each_fidelity_is_at_its_own_steady_state(tmp_path, capsys):
    argv = ["rig", "--f-pwm", "20000", "--u", "0.2", "--out", str(tmp_path)]
    text = _run(capsys, *argv)
    assert "operating point" in text and "ω [rad/s]" in text
    out = json.loads(_run(capsys, *argv, "--json"))
    assert "own periodic steady state" in out["operating_point"]
    speeds = {r["fidelity"]: r["points"][0]["speed"] for r in out["runs"]}
    assert speeds["switched"] != speeds["averaged"]  # two operating points, both stated


def test_design_csv_headers_carry_units_and_the_summary_names_the_grid(tmp_path, capsys):
    argv = ["design", "test_rig", "--gear-ratio", "20", "--load-resistance", "25"]
    text = _run(capsys, *argv, "--f-pwm", "20000", "--workers", "1", "--out", str(tmp_path))
    assert "none of the grid's" not in text
    header = pd.read_csv(tmp_path / "design.csv").columns
    for name in ("gear_ratio [1]", "load_resistance [Ω]", "f_pwm [Hz]", "averaged_error [1]"):
        assert name in header
