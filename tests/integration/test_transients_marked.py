"""A window shorter than a PWM period, or not at steady state, is warned about and marked."""

from __future__ import annotations

import json

from cosim import cli


def _run(capsys, *argv):
    status = cli.main(list(argv))
    captured = capsys.readouterr()
    assert status == 0, captured.err
    return captured.out


def test_compare_default_window_says_it_is_a_transient(capsys):
    text = _run(capsys, "compare", "test_rig")
    assert "warning: not settled" in text
    # ... and where the steady state is: the averaged model's equilibrium speed.
    assert "--init shaft.speed=" in text
    steady = json.loads(_run(capsys, "compare", "test_rig", "--json"))["comparisons"][0]["steady"]
    assert steady["transient"] is True and steady["settled"] is False


def test_compare_window_shorter_than_a_period(capsys):
    out = json.loads(_run(capsys, "compare", "test_rig", "--t-end", "1e-4", "--json"))
    c = out["comparisons"][0]
    assert c["steady"]["window_periods"] < 1 and c["steady"]["transient"] is True
    assert any("shorter than one PWM period" in w for w in c["warnings"])


def test_compare_at_steady_state_is_not_marked(capsys):
    # Started at the averaged equilibrium and run long enough for the switched one.
    argv = ["compare", "test_rig", "--init", "shaft.speed=15.68", "--t-end", "0.4", "--json"]
    c = json.loads(_run(capsys, *argv))["comparisons"][0]
    assert c["steady"]["settled"] is True and c["steady"]["transient"] is False
    assert c["warnings"] == []


def test_simulate_tiny_t_end_is_not_presented_as_a_steady_state(capsys):
    text = _run(capsys, "simulate", "test_rig", "--t-end", "1e-6")
    assert "NOT a steady state" in text and "shorter than one PWM period" in text
    out = json.loads(_run(capsys, "simulate", "test_rig", "--t-end", "1e-6", "--json"))
    assert out["steady_state"]["transient"] is True and out["warnings"]
    out = json.loads(_run(capsys, "simulate", "test_rig", "--t-end", "0.5", "--json"))
    assert out["steady_state"]["transient"] is False and out["warnings"] == []
