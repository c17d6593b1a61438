"""``cosim simulate --out``: outputs sized before the run, chosen rows, exact averages beside."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from cosim.models import get_system

import cosim
from cosim import cli


def _main(capsys, *argv):
    status = cli.main(list(argv))
    out = capsys.readouterr()
    return status, out.out, [ln for ln in out.err.splitlines() if ln.strip()]


def test_t_end_1e9_is_refused_in_one_line_with_the_memory(capsys):
    status, _, err = _main(capsys, "simulate", "test_rig", "--t-end", "1e9")
    assert status == 2 and len(err) == 1
    assert err[0].startswith("error: --t-end 1e+09 s") and "in memory" in err[0]


def test_an_export_above_the_limit_is_refused_before_the_run(tmp_path, capsys):
    out = tmp_path / "sim"
    argv = ["simulate", "test_rig", "--f-pwm", "20000", "--u", "0.2", "--t-end", "0.3"]
    status, _, err = _main(capsys, *argv, "--out", str(out))
    assert status == 2 and len(err) == 1 and "--max-rows" in err[0], err
    assert not out.exists()
    sel = ["--signals", "damper.i,load.i,shaft.speed", "--max-rows", "5000", "--json"]
    status, text, err = _main(capsys, *argv, "--out", str(out), *sel)
    assert status == 0, err
    files = json.loads(text)["files"]
    frame = pd.read_csv(files["csv"])
    assert list(frame.columns) == ["t [s]", "damper.i [A]", "load.i [A]", "shaft.speed [rad/s]"]
    assert len(frame) <= 5001
    total = sum((tmp_path / "sim" / f).stat().st_size for f in ("test_rig_switched.csv",))
    assert total < 100e6


def test_window_and_every_choose_the_rows(tmp_path, capsys):
    out = tmp_path / "sim"
    argv = ["simulate", "test_rig", "--u", "0.2", "--t-end", "0.1", "--out", str(out)]
    status, text, err = _main(capsys, *argv, "--window", "0.05:0.06", "--every", "4", "--json")
    assert status == 0, err
    t = pd.read_csv(json.loads(text)["files"]["csv"])["t [s]"].to_numpy()
    period = 1 / get_system("test_rig").pwm.frequency
    assert t[0] >= 0.05 and t[-1] <= 0.06 + 1e-12
    assert np.allclose(np.diff(t)[:-1], 4 * period / 20)


def test_coarse_samples_are_flagged_and_the_cycle_averages_are_exact(tmp_path, capsys):
    """At 490.2 Hz the default rows do not resolve L/R; the averages file is exact."""
    out = tmp_path / "sim"
    argv = ["simulate", "test_rig", "--fidelity", "switched", "--u", "0.2", "--t-end", "0.3"]
    status, text, err = _main(capsys, *argv, "--out", str(out), "--json")
    assert status == 0, err
    files = json.loads(text)["files"]
    assert files["export"]["resolves_fastest"] is False
    cyc = pd.read_csv(files["cycle_averages"])
    last = cyc.iloc[-6:-1]  # 5 whole periods before the last, partial one
    t0, t1 = float(last["t_start [s]"].iloc[0]), float(last["t_end [s]"].iloc[-1])
    span = (last["t_end [s]"] - last["t_start [s]"]).to_numpy()
    exact = float(np.average(last["damper.torque [N·m]"], weights=span))
    # Independent of the cycle integrals: trapezoids on 20000 exact rows per period (the
    # diode commutations are ns-fast steps, which trapezoids smear over one row).
    system = get_system("test_rig")
    fine = np.linspace(t0, t1, 20000 * 5 + 1)
    run = cosim.simulate(system, u=0.2, t_span=(0, 0.3), fidelity="switched", t_eval=fine)
    reference = np.trapezoid(run["damper.torque"], run.t) / (t1 - t0)
    assert exact == pytest.approx(reference, rel=2e-5)
    rows = pd.read_csv(files["csv"])
    t = rows["t [s]"].to_numpy()
    inside = (t >= t0) & (t <= t1)
    coarse = np.trapezoid(rows["damper.torque [N·m]"][inside], t[inside]) / (t1 - t0)
    assert abs(coarse / reference - 1) > 5e-3  # why the averages file is there


def test_the_figure_shows_the_ripple_of_both_currents_and_the_whole_run():
    from cosim.timeseries import RIPPLE_PERIODS, run_figure

    system = get_system("test_rig")
    run = cosim.simulate(system, u=0.2, t_span=(0, 0.05), fidelity="switched")
    fig = run_figure(run, system.damper.storage)
    assert len(fig.axes) == 4
    (damper, load), (speed, torque) = (fig.axes[0], fig.axes[2]), (fig.axes[1], fig.axes[3])
    assert "damper.i" in damper.get_ylabel() and "load.i" in load.get_ylabel()
    period_ms = 1e3 / system.pwm.frequency
    for ax in (damper, load):  # a few PWM periods, in ms from the zoom's start
        x = ax.get_lines()[0].get_xdata()
        assert 0 < x.max() - x.min() <= (RIPPLE_PERIODS + 1) * period_ms
        assert np.ptp(ax.get_lines()[0].get_ydata()) > 0  # the ripple is there
    for ax in (speed, torque):  # the whole run [s]
        x = ax.get_lines()[0].get_xdata()
        assert x.min() == 0.0 and x.max() >= 0.05 - 2 / system.pwm.frequency


@pytest.mark.parametrize(
    "extra",
    [["--every", "3"], ["--out", "x", "--every", "0"], ["--out", "x", "--window", "3:4"]],
)
def test_row_options_are_checked_in_one_line(extra, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    status, _, err = _main(capsys, "simulate", "test_rig", *extra)
    assert status == 2 and len(err) == 1 and err[0].startswith("error: --")
    assert not (tmp_path / "x").exists()
