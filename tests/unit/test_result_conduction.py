"""A switched result records what conducts at every row: gates follow their PWM windows."""

from __future__ import annotations

import numpy as np
import pandas as pd
from cosim.models import paper

import cosim


def test_gate_signals_follow_the_computed_pwm_windows_and_reach_the_csv(tmp_path):
    rig = paper.test_rig(f_pwm=20e3)
    u = 0.3
    r = cosim.simulate(rig, u=u, t_span=(0.0, 1e-3), initial_state={"shaft.speed": 18.0})
    period = rig.pwm.period
    phase = np.mod(r.t, period)
    for gate, duty in rig.damper.gate_duties(u, 1).items():
        on, off = rig.pwm.on_interval(duty)
        # Rows on an edge belong to either side; every other row is inside one window.
        inside = (np.abs(phase - on) > 1e-9 * period) & (np.abs(phase - off) > 1e-9 * period)
        want = (phase >= on) & (phase < off)
        assert np.array_equal(r[f"gate.{gate}"][inside] == 1.0, want[inside]), gate
    # An open channel carries only leakage: far below the current it carries when on.
    closed = r["gate.S1"] == 1.0
    assert np.abs(r["S1_Q1.channel.i"][~closed]).max() < 0.1 * np.abs(r["damper.i"]).max()
    path = tmp_path / "run.csv"
    r.to_csv(path)
    columns = pd.read_csv(path, nrows=0).columns
    assert {"gate.S1 [1]", "S4.body_diode.on [1]", "S1_Q1.avalanche.on [1]"} <= set(columns)
