"""`Result.steady_state` says whether the run has settled; exports keep every signal."""

import json

import numpy as np
import pandas as pd
import pytest
from cosim.models import paper
from scipy.io import loadmat

from cosim.cli import main
from cosim.simulation import simulate


@pytest.fixture(scope="module")
def rig():
    return paper.test_rig()


def test_a_start_up_transient_is_not_settled(rig):
    # 10 ms from rest: the shaft is still accelerating (its time constant is ~0.1 s).
    r = simulate(rig.with_pwm(frequency=20e3), u=0.3, t_span=(0.0, 0.01), fidelity="switched")
    ss = r.steady_state()
    assert ss["settled"] is False and ss["drift"] > 0.01


def test_a_long_run_settles_to_the_same_speed_as_a_longer_one(rig):
    short = simulate(rig, u=0.3, t_span=(0.0, 1.0), fidelity="averaged").steady_state()
    long = simulate(rig, u=0.3, t_span=(0.0, 2.0), fidelity="averaged").steady_state()
    assert short["settled"] and long["settled"]
    # Settled means the speed no longer moves: twice as long gives the same mean.
    assert short["speed"] == pytest.approx(long["speed"], rel=0.01)


def test_cli_marks_an_unsettled_run(capsys):
    argv = ["simulate", "test_rig", "--fidelity", "switched", "--f-pwm", "20000", "--u", "0.3"]
    assert main([*argv, "--t-end", "0.01", "--json"]) == 0
    ss = json.loads(capsys.readouterr().out)["steady_state"]
    assert ss["settled"] is False
    assert main([*argv, "--t-end", "0.01"]) == 0
    text = capsys.readouterr().out
    assert "warning: not settled" in text
    assert "rad/s" in text and "N·m·s/rad" in text


def test_csv_and_mat_keep_the_switch_signals(rig, tmp_path):
    r = simulate(rig, u=0.3, t_span=(0.0, 0.005), fidelity="switched")
    switches = [n for n in r.data if n.startswith(("S1_", "S2_", "S3.", "S4."))]
    assert switches
    r.to_csv(tmp_path / "r.csv")
    r.to_mat(tmp_path / "r.mat")
    csv = pd.read_csv(tmp_path / "r.csv", index_col=0)
    mat = loadmat(tmp_path / "r.mat")
    for name in [*switches, "u", "damper.i"]:
        unit = r.signals.get(name, "")
        np.testing.assert_allclose(csv[f"{name} [{unit}]"].to_numpy(), r[name], rtol=1e-12)
        np.testing.assert_allclose(mat[name.replace(".", "_")].ravel(), r[name], rtol=1e-12)
    assert mat["event_times"].size == len(r.events.times)
