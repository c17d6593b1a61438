"""`cosim.calibration.calibrate` on the simulator itself: 20 seeded synthetic data sets of
the test rig (the damper command stepping at random, shaft speed and load current
recorded with white noise), each fitted from the shipped parameter values. The 95 %
intervals must contain the truth for at least 19 of 20 trials, pooled over the fitted
parameters and, per trial, for both parameters at once (the fit's 95 % confidence
ellipse, chi-squared with two degrees of freedom); and the rig's MOSFET conduction limit
is fitted like any parameter. (Even an exact interval passes a 19-of-20 test with
probability 0.74 only: a change of engine or seed can flip it without a bug.)

The rig's mechanics are affine and its speed never reverses, so the averaged engine
propagates each held command in closed form: a fit costs about a second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim.models import get_system
from scipy import stats

from cosim.calibration import calibrate
from cosim.experiments import load
from cosim.simulation import simulate

pytestmark = pytest.mark.slow

NOISE = {"load.i": 5e-4, "shaft.speed": 0.05}  # [A], [rad/s]
RATE, STEPS, SAMPLE_RATE, W0 = 10.0, 5, 1000.0, 17.0  # [Hz], [1], [Hz], [rad/s]
RIG_FILE = Path(__file__).resolve().parents[2] / "models" / "examples" / "test_rig.toml"


def _record(folder: Path, system: str, truth: dict[str, float], seed: int) -> Path:
    """Write one experiment of ``system`` with parameters ``truth``, in the recorded format."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.05, 0.95, STEPS)
    t_end = STEPS / RATE
    res = simulate(
        get_system(system).with_parameters(truth),
        u=u,
        t_span=(0.0, t_end),
        fidelity="averaged",
        control_rate=RATE,
        initial_state={"shaft.speed": W0},
    )
    t = np.arange(int(round(t_end * SAMPLE_RATE)) + 1) / SAMPLE_RATE
    rec = {n: np.interp(t, res.t, res[n]) + rng.normal(0.0, sd, t.size) for n, sd in NOISE.items()}
    folder.mkdir(parents=True)
    cmd = np.column_stack([np.arange(STEPS) / RATE, u])
    np.savetxt(folder / "command.csv", cmd, delimiter=",", header="t,u", comments="")
    cols = ",".join(["time", *(n.replace(".", "_") for n in rec)])
    table = np.column_stack([t, *rec.values()])
    np.savetxt(folder / "record.csv", table, delimiter=",", header=cols, comments="")
    measured = "\n".join(
        f'"{n}" = {{ column = "{n.replace(".", "_")}", unit = "{res.signals[n]}" }}' for n in rec
    )
    (folder / "experiment.toml").write_text(
        f'system = "{system}"\n[inputs]\nfile = "command.csv"\ntime = "t"\nhold = "zoh"\n'
        'columns = { u = "u" }\n[measured]\nfile = "record.csv"\ntime = "time"\n'
        f'{measured}\n[initial_state]\n"shaft.speed" = {W0}\n',
        encoding="utf-8",
    )
    return folder


def test_intervals_contain_the_truth_in_19_of_20_simulator_fits(tmp_path):
    truth = {"load.resistance": 30.0, "driver.resistance": 20.0}  # shipped: 25, 21.2 Ω
    hits, joint = [], []
    for seed in range(20):
        _record(tmp_path / f"trial{seed:02d}" / "exp", "test_rig", truth, seed)
        cal = calibrate(load(tmp_path / f"trial{seed:02d}"), list(truth))
        assert cal.fit.success
        for name, value in truth.items():
            f = cal.fitted[name]
            assert f["ci95"] < 0.01 * value  # the intervals say something
            hits.append(abs(f["value"] - value) <= f["ci95"])
        # Per trial, both parameters at once: the 95 % confidence ellipse of the fit.
        err = cal.fit.values - np.array([truth[n] for n in cal.fit.names])
        joint.append(err @ np.linalg.solve(cal.fit.covariance, err) <= stats.chi2.ppf(0.95, 2))
    assert np.mean(hits) >= 19 / 20, np.reshape(hits, (20, -1)).sum(axis=0)
    assert sum(joint) >= 19, joint


def test_the_conduction_limit_is_fitted_like_any_parameter(tmp_path):
    # The rig of the model file with S1, S2 under-driven (a [ratings] table).
    model = tmp_path / "weak_rig.toml"
    text = RIG_FILE.read_text(encoding="utf-8").replace('s12 = "IRF520"', 's12 = "WEAK"')
    text += (
        "\n[ratings.WEAK]\non_resistance = 0.27\nbreakdown_voltage = 100.0\n"
        "body_diode_voltage = 0.7\nbody_diode_resistance = 0.09\nsaturation_current = 0.05\n"
    )
    model.write_text(text, encoding="utf-8")
    truth = {"S1.saturation_current": 0.03}  # [A]: the limit binds in every gate pattern
    _record(tmp_path / "data" / "exp", str(model), truth, seed=1)
    cal = calibrate(load(tmp_path / "data"), list(truth))
    f = cal.fitted["S1.saturation_current"]
    assert abs(f["value"] - 0.03) <= f["ci95"] < 0.01 * 0.03, f
    assert cal.train.model["load.i"] == pytest.approx(NOISE["load.i"], rel=0.2)
