"""`cosim replay` and `cosim calibrate` on synthetic recordings of the MACCEPA-VD."""

from __future__ import annotations

import json

import pytest

from cosim.calibration import calibrate, split_holdout
from cosim.cli import main
from cosim.experiments import load

from .conftest import NOISE, TRUTH

pytestmark = pytest.mark.slow  # left out by `make check`


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_replay_reports_model_and_baseline_errors(capsys, synthetic_dataset):
    code, out, _ = run_cli(capsys, "replay", str(synthetic_dataset), "--json")
    assert code == 0
    rep = json.loads(out)
    assert set(rep["experiments"]) == {"exp00", "exp01", "exp02"}
    e = rep["experiments"]["exp00"]["link.q"]
    assert set(e["model"]) == set(e["baseline"]) == {"rms", "max", "final"}
    assert rep["trusted"] and all(r["trusted"] for r in rep["runs"].values())
    # The paper's link is lighter and has no offset: its error is well above the noise.
    assert rep["model"]["link.q"] > 3 * NOISE["link.q"]


def test_calibrate_recovers_the_truth_and_writes_a_model_simulate_loads(
    capsys, tmp_path, synthetic_dataset
):
    model = tmp_path / "fitted.toml"
    code, out, _ = run_cli(
        capsys,
        "calibrate",
        str(synthetic_dataset),
        "--fit",
        "link.inertia,link.servo_offset",
        "--holdout",
        "0.34",
        "--model-file",
        str(model),
        "--json",
    )
    assert code == 0
    cal = json.loads(out)
    assert set(cal) >= {"fitted", "train", "holdout", "baseline", "model_file"}
    for name, truth in TRUTH.items():
        f = cal["fitted"][name]
        assert abs(f["value"] - truth) <= f["ci95"], (name, f)
        assert f["ci95"] < 0.1 * abs(truth)  # and the interval says something
    # Right structure: the held-out error is the noise; the baseline is far worse.
    assert cal["holdout"]["link.q"] == pytest.approx(NOISE["link.q"], rel=0.2)
    assert cal["baseline"]["link.q"] > 3 * cal["holdout"]["link.q"]
    code, out, _ = run_cli(capsys, "simulate", cal["model_file"], "--json", "--t-end", "0.05")
    assert code == 0
    params = json.loads(out)["parameters"]
    assert params["link.inertia"] == pytest.approx(cal["fitted"]["link.inertia"]["value"])


def test_a_wrong_structure_shows_in_the_held_out_error(synthetic_dataset):
    """Without the servo offset the fit absorbs what it can into the inertia, and the
    held-out error stays well above the noise."""
    data = load(synthetic_dataset)
    wrong = calibrate(data, ["link.inertia"], holdout=0.34)
    assert wrong.holdout.model["link.q"] > 2 * NOISE["link.q"]
    assert wrong.fit.s2 > 4  # the weighted residuals say so too


def test_bad_input_fails_before_any_run(capsys, tmp_path, synthetic_dataset):
    code, _, err = run_cli(capsys, "calibrate", str(synthetic_dataset), "--fit", "link.inertai")
    assert code == 2 and "link.inertia" in err and err.count("\n") == 1
    code, _, err = run_cli(capsys, "replay", str(tmp_path / "none"))
    assert code == 2 and "not found" in err
    with pytest.raises(ValueError, match="leaves no experiment"):
        split_holdout(load(synthetic_dataset).experiments, 0.9)
    assert not list(synthetic_dataset.glob("fitted.toml"))


def test_sensor_bias_and_plateau_are_fitted_with_the_model_fixed(tmp_path):
    """The regenerated current read through a sensor with a bias and a plateau: both
    fields declared "fit" and recovered within their intervals (the model itself is
    the truth here, so one compiled system serves every evaluation)."""
    from cosim.experiments import synthesize

    bias, plateau, sigma = 1.1e-3, 8e-3, 2e-4  # [A]
    root = synthesize(
        tmp_path / "current",
        "maccepa_vd",
        n_experiments=2,
        duration=0.6,
        seed=3,
        noise={"load.i": sigma},
        inputs={"u2": 0.5},
        u=0.3,
        rest_states=["link.q", "link.theta1"],
        sensors={"load.i": {"bias": bias, "saturation": plateau}},
        fit_sensors={"load.i": ("bias", "saturation")},
    )
    data = load(root)
    assert data.experiments[0].measured["load.i"].sensor.free == ("bias", "saturation")
    cal = calibrate(data, ["sensor.load.i.bias", "sensor.load.i.saturation"])
    for name, truth in (("sensor.load.i.bias", bias), ("sensor.load.i.saturation", plateau)):
        f = cal.fitted[name]
        assert abs(f["value"] - truth) <= f["ci95"] < 0.2 * truth, (name, f)
    assert cal.train.model["load.i"] == pytest.approx(sigma, rel=0.2)


def test_worker_processes_give_the_same_fit_to_the_bit(synthetic_dataset):
    """Runs in two worker processes (`--jobs 2`) are the runs of this process: the fit
    and its held-out errors are identical, not merely close."""
    data = load(synthetic_dataset)
    one = calibrate(data, ["link.inertia"], holdout=0.34, max_nfev=3)
    two = calibrate(data, ["link.inertia"], holdout=0.34, max_nfev=3, jobs=2)
    assert list(two.fit.values) == list(one.fit.values)
    assert two.holdout.model == one.holdout.model
    assert two.fit.nfev == one.fit.nfev


def test_a_bad_number_of_jobs_is_refused_before_any_run(capsys, synthetic_dataset):
    code, _, err = run_cli(
        capsys, "calibrate", str(synthetic_dataset), "--fit", "link.inertia", "--jobs", "0"
    )
    assert code == 2 and "--jobs" in err and err.count("\n") == 1
    with pytest.raises(ValueError, match="jobs = 1.5"):
        calibrate(load(synthetic_dataset), ["link.inertia"], jobs=1.5)
