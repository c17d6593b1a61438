"""Calibration on synthetic records that look like the MACCEPA-VD rig's: servo dead
time, slew limit and offset; the bridge's S3/S4 conducting through their body diodes
(`diode_s34`) with S1/S2 under-driven (a conduction limit); a current sensor with a dead
zone, gain and bias; readings quantised (5.7 mrad, 0.1 mA) and sampled at 250 Hz with
jittered instants.

Recovery of each new structure element with coverage of its interval: the sensor's dead
zone (the model fixed, so one run per data set serves every evaluation) and the
conduction limit on the MACCEPA-VD. And a fit stopped after one evaluation from a
wrong start is reported as not converged, with exit status 1.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cosim.models.paper import MACCEPA_RIG

from cosim.calibration import calibrate
from cosim.cli import main
from cosim.experiments import load, synthesize

pytestmark = pytest.mark.slow

#: The rig's known values and the structure's truth [SI].
HARDWARE = {
    **MACCEPA_RIG,
    "link.servo_dead_time": 0.045,
    "link.servo_slew_time": 0.15,
    "link.servo_offset": 0.03,
}
LIMIT = {"S1.saturation_current": 0.02, "S2.saturation_current": 0.02}  # [A]
SENSOR = {"dead_zone": 1.5e-3, "bias": 1.1e-3, "gain": 0.6}  # [A], [A], [1]
STRUCTURE = {"gate_logic": "diode_s34", "saturation_current": 0.03, "clip_inputs": True}
QUANTUM = {"link.q": 0.0057, "load.i": 1e-4}  # [rad], [A]
NOISE = {"link.q": 1e-3, "load.i": 5e-5}  # [rad], [A], below the quanta as on the rig


def records(folder, seed, *, declared=tuple(HARDWARE) + tuple(LIMIT), n=2, **kw):
    """Two 1 s reaches of the rig-like truth, the files declaring ``declared``."""
    args = dict(
        n_experiments=n,
        duration=1.0,
        seed=seed,
        parameters={**HARDWARE, **LIMIT},
        noise=NOISE,
        u=0.5,
        u1_range=(-0.9, 0.9),
        u2_range=(0.2, 1.0),
        hold=(0.3, 0.6),
        structure=STRUCTURE,
        quantum=QUANTUM,
        jitter=0.12,
        sensors={"load.i": SENSOR},
        fit_sensors={"load.i": tuple(SENSOR)},
        rest_states=["link.q", "link.theta1"],
        declared=declared,
    )
    return synthesize(folder, "maccepa_vd", **{**args, **kw})


def _covered(cal, truth: dict[str, float]) -> dict[str, bool]:
    out = {}
    for name, value in truth.items():
        f = cal.fitted[name]
        assert np.isfinite(f["ci95"]) and not f["note"], (name, f)
        out[name] = abs(f["value"] - value) <= f["ci95"]
    return out


def test_the_current_sensor_dead_zone_is_recovered_within_its_interval(tmp_path):
    truth = {f"sensor.load.i.{k}": v for k, v in SENSOR.items()}
    hits = []
    for seed in range(8):
        data = load(records(tmp_path / f"s{seed}", seed))
        cal = calibrate(data, list(truth))
        assert cal.converged, cal.reasons
        hits.append(_covered(cal, truth))
        f = cal.fitted["sensor.load.i.dead_zone"]
        assert f["ci95"] < 0.5 * SENSOR["dead_zone"], f  # the interval says something
    dz = [h["sensor.load.i.dead_zone"] for h in hits]
    # An exact 95 % interval covers in at least 6 of 8 trials with probability 0.994.
    assert sum(dz) >= 6, dz
    assert np.mean([v for h in hits for v in h.values()]) >= 0.8, hits


def _recovered(tmp_path, truth, seed0: int, rel: float, **kw) -> None:
    """Four synthetic data sets: ``truth`` fitted in each with an interval narrower than
    ``rel`` of its value, and covered by it in at least 6 of the 8 or more intervals."""
    hits = []
    for seed in range(4):
        data = load(records(tmp_path / f"s{seed}", seed0 + seed, fit_sensors={}, **kw))
        cal = calibrate(data, list(truth))
        assert cal.converged, cal.reasons
        hits.append(_covered(cal, truth))
        for name, value in truth.items():
            assert cal.fitted[name]["ci95"] < rel * value, cal.fitted[name]
    flat = [v for h in hits for v in h.values()]
    # 8 intervals: an exact 95 % one misses more than 2 with probability 0.006.
    assert sum(flat) >= 6, hits


def test_the_conduction_limit_on_the_maccepa_vd_is_recovered_within_its_interval(tmp_path):
    # The files declare the hardware and the sensor but not the limit: the fit starts
    # from the structure's 30 mA. Several reaches each way: both switches carry current.
    _recovered(tmp_path, LIMIT, 10, 0.2, declared=tuple(HARDWARE), duration=1.6, hold=(0.25, 0.4))


def test_a_fit_stopped_at_its_start_is_reported_not_converged_and_exits_1(tmp_path, capsys):
    # A wrong start the data contradict (the link ten times heavier than the truth).
    root = records(tmp_path / "data", 3, n=3, declared=tuple(HARDWARE))
    for toml in root.glob("*/experiment.toml"):
        toml.write_text(
            toml.read_text().replace('"link.inertia" = 0.00319', '"link.inertia" = 0.0319')
        )
    code = main(
        [
            "calibrate",
            str(root),
            "--fit",
            "link.inertia,link.servo_dead_time",
            "--holdout",
            "0.34",
            "--max-nfev",
            "1",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 1
    assert out["converged"] is False
    assert "did not converge" in out["reason"]
    assert "exceeds the baseline" in out["reason"], out["reason"]


def test_the_servos_damping_ratio_and_slew_knee_are_recovered_within_their_intervals(tmp_path):
    """A hobby servo's position loop overshoots (ζ < 1) and its speed limit is nearly a
    hard clip (knee n = 6): both recovered from the joint and the current, the servo
    unseen (the sensor as the files declare it)."""
    truth = {"link.servo_damping_ratio": 0.6, "link.servo_slew_sharpness": 6.0}
    declared = tuple(HARDWARE) + tuple(LIMIT)
    _recovered(
        tmp_path, truth, 20, 0.15, declared=declared, parameters={**HARDWARE, **LIMIT, **truth}, n=1
    )
