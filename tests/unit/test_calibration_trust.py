"""What makes a fit trustworthy, without the simulator: the sensor's dead zone, the
resolution-based noise floor, the verdict on a fit that did not move or lost to the
baseline, interval notes, the correlation of the estimates, and commands outside their
declared range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.calibration import (
    CORRELATION_FLAG,
    Fit,
    Replay,
    fit_least_squares,
    input_range,
)
from cosim.calibration.fitting import _verdict
from cosim.errors import ParameterError
from cosim.experiments import Sensor, load, noise_level, resolution

from .test_experiments import write


def test_dead_zone_reads_bias_inside_and_grows_with_gain_outside():
    s = Sensor(dead_zone=2e-3, bias=1e-3, gain=0.5, saturation=6e-3)
    x = np.array([-9e-3, -3e-3, -1e-3, 0.0, 1.9e-3, 2e-3, 4e-3, 30e-3])
    y = s.apply(x)
    inside = np.abs(x) <= 2e-3
    assert np.all(y[inside] == 1e-3)  # the bias alone
    outside = ~inside & (np.abs(0.5 * (np.abs(x) - 2e-3)) + 1e-3 < 6e-3)
    slope = (y[outside] - 1e-3) / (np.sign(x[outside]) * (np.abs(x[outside]) - 2e-3))
    assert np.allclose(slope, 0.5)
    assert y[-1] == 6e-3  # the plateau
    # Continuous at the edge of the band, and a "fit" field comes from the values.
    free = Sensor(dead_zone="fit")
    assert free.free == ("dead_zone",)
    assert free.apply(np.array([2e-3 + 1e-12]), {"dead_zone": 2e-3})[0] == pytest.approx(0.0)
    assert free.apply(np.array([5e-3]))[0] == 5e-3  # neutral: no dead zone


def test_the_noise_floor_comes_from_the_resolution_seen_in_the_data():
    rng = np.random.default_rng(1)
    t = np.arange(500) * 0.004
    q = 0.0057  # an encoder's step [rad]
    y = q * np.round((0.4 * np.sin(3 * t) + rng.normal(0, 1e-4, t.size)) / q)
    assert resolution(y) == pytest.approx(q, rel=1e-9)
    # Most second differences are zero: without the floor the weight would be huge.
    assert noise_level(y) >= q / math.sqrt(12) * (1 - 1e-12)
    assert resolution(np.sin(t)) == 0.0  # a continuous reading has none


def _fit(**kw) -> Fit:
    base = dict(
        names=["a"],
        values=np.array([1.0]),
        ci95=np.array([0.1]),
        covariance=np.eye(1),
        s2=1.0,
        n=10,
        nfev=5,
        success=True,
        message="ok",
        cost_start=10.0,
        cost=1.0,
        moved=True,
        notes=[""],
    )
    return Fit(**{**base, **kw})


def _replay(model: float, baseline: float) -> Replay:
    return Replay({}, {"link.q": model}, {"link.q": baseline}, 0.1, units={"link.q": "rad"})


def test_the_verdict_names_every_reason_a_fit_is_not_to_be_trusted():
    assert _verdict(_fit(), _replay(0.02, 0.2)) == []
    bad = _verdict(
        _fit(nfev=1, success=False, message="max_nfev", moved=False, cost=10.0),
        _replay(1.04, 0.24),
    )
    text = "; ".join(bad)
    for part in ("did not converge", "moved", "did not decrease", "exceeds the baseline"):
        assert part in text, text


def test_a_fit_stopped_after_one_evaluation_is_not_converged():
    t = np.linspace(0, 1, 50)

    def res(x):
        return (x[0] * t - 2 * t) / 0.01

    f = fit_least_squares(res, [1.0], [0.0], [10.0], ["slope"], max_nfev=1)
    assert not f.success or not f.moved or f.cost >= f.cost_start
    assert _verdict(f, _replay(0.01, 0.02))  # reported, whatever the replay says


def test_notes_say_at_a_bound_and_correlation_flags_an_inseparable_pair():
    t = np.linspace(0.0, 1.0, 100)
    rng = np.random.default_rng(2)
    y = 3.0 * t - 0.05 + rng.normal(0, 0.01, t.size)

    def res(x):  # a + b enter only as their sum: the data cannot separate them
        return ((x[0] + x[1]) * t + x[2] - y) / 0.01

    f = fit_least_squares(res, [1.0, 1.0, 0.5], [0, 0, 0], [10, 10, 10], ["a", "b", "c"])
    assert "unidentifiable" in f.notes[0] and "unidentifiable" in f.notes[1]
    assert f.notes[2] == "at a bound"  # the true offset is below the lower bound

    def res2(x):  # nearly the same, but barely separable by a tiny curvature
        return ((x[0] + x[1]) * t + 1e-3 * x[1] * t**2 - (y + 0.05)) / 0.01

    g = fit_least_squares(res2, [1.0, 1.0], [-10, -10], [10, 10], ["a", "b"])
    assert abs(g.correlation[0, 1]) > CORRELATION_FLAG


def test_a_command_outside_its_range_names_record_and_sample_or_is_clipped(tmp_path):
    from cosim.models import get_system

    cmd = "t,u1,u3\n0,0,0.5\n0.02,70,0.5\n0.04,30,0.5\n"  # 70° > π/3
    exp = load(write(tmp_path / "rec7", command=cmd)).experiments[0]
    system = get_system("maccepa_vd")
    with pytest.raises(ParameterError, match=r"rec7.*input u1 = 1\.22.*sample 1.*clip_inputs"):
        input_range(exp, system)
    clipped = load(write(tmp_path / "rec8", command=cmd, extra="")).experiments[0]
    clipped = type(clipped)(**{**clipped.__dict__, "structure": {"clip_inputs": True}})
    values, count = input_range(clipped, system)
    assert count == {"u1": 1}
    assert values["u1"].max() == pytest.approx(math.pi / 3)


def test_the_report_prints_the_correlation_and_flags_inseparable_pairs(capsys):
    from cosim.calibration import Calibration
    from cosim.commands.calibrate import print_summary

    cov = np.array([[1.0, 0.99, 0.0], [0.99, 1.0, 0.1], [0.0, 0.1, 1.0]])
    fit = _fit(
        names=["a", "b", "c"],
        values=np.ones(3),
        ci95=np.ones(3),
        covariance=cov * 4e-6,
        notes=["", "", ""],
    )
    rep = _replay(0.01, 0.02)
    cal = Calibration(fit, rep, rep, rep, rep.baseline, "fitted.toml")
    assert cal.correlated() == [("a", "b", pytest.approx(0.99))]
    out = cal.to_dict()
    assert [f[:2] for f in out["correlation"]["flagged"]] == [["a", "b"]]
    print_summary(out, report=True)
    text = capsys.readouterr().out
    assert "correlation of the fitted parameters" in text
    assert "NOT SEPARATED: a and b (correlation +0.990)" in text
    assert text.count("  1.00") == 3  # the diagonal
