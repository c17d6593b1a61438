"""Recorded-experiment files, sensor models, the noise estimate, the lag baseline and the
least-squares core's confidence intervals (no simulator runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.calibration import fit_least_squares, lag_response
from cosim.errors import ParameterError
from cosim.experiments import Sensor, load, noise_level

TOML = """system = "maccepa_vd"
[parameters]
"pwm.frequency" = 490.2
[inputs]
file = "command.csv"
time = "t"
columns = {{ u1 = {{ column = "u1", unit = "deg" }}, u = "u3" }}
[measured]
file = "record.csv"
time = "header"
"link.q" = {{ column = "joint_position", unit = "rad" }}
"load.i" = {{ column = "rege_current", unit = "mA", bias = 1.1, saturation = 23 {extra}}}
"""


def write(folder, *, command=None, record=None, extra=""):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "experiment.toml").write_text(TOML.format(extra=extra))
    (folder / "command.csv").write_text(command or "t,u1,u3\n0,0,0.5\n0.02,30,0.5\n0.04,30,0.5\n")
    rows = "".join(f"{0.004 * k:.3f},{0.01 * k},{2.0}\n" for k in range(11))
    (folder / "record.csv").write_text(record or "header,joint_position,rege_current\n" + rows)
    return folder


def test_units_are_converted_and_sensor_fields_are_si(tmp_path):
    exp = load(write(tmp_path / "e")).experiments[0]
    assert exp.inputs["u1"][1] == pytest.approx(math.pi / 6)
    m = exp.measured["load.i"]
    assert m.unit == "A" and m.y[0] == pytest.approx(2e-3)
    assert m.sensor.bias == pytest.approx(1.1e-3) and m.sensor.saturation == pytest.approx(0.023)
    assert exp.control_rate == pytest.approx(50.0) and exp.parameters == {"pwm.frequency": 490.2}


def test_a_data_set_is_the_experiment_folders_under_a_directory(tmp_path):
    write(tmp_path / "b")
    write(tmp_path / "a")
    (tmp_path / "notes").mkdir()
    assert [e.name for e in load(tmp_path).experiments] == ["a", "b"]


def test_jittered_command_times_are_held_on_a_uniform_grid(tmp_path):
    cmd = "t,u1,u3\n0,0,0\n0.0203,10,0\n0.0398,20,0\n0.0601,30,0\n"
    exp = load(write(tmp_path / "e", command=cmd)).experiments[0]
    assert np.allclose(np.diff(exp.times), np.diff(exp.times)[0])
    recorded_t, recorded = [0, 0.0203, 0.0398, 0.0601], [0, 10, 20, 30]
    held = [
        recorded[max(i for i, tr in enumerate(recorded_t) if tr <= g + 1e-12)] for g in exp.times
    ]
    assert np.allclose(np.degrees(exp.inputs["u1"]), held)


@pytest.mark.parametrize(
    ("record", "command", "extra", "expect"),
    [
        ("header,joint_position\n0,0\n0.1,0\n", None, "", "column 'rege_current' not found"),
        (
            "header,joint_position,rege_current\n0,0,1\n0.1,x,1\n0.2,0,1\n",
            None,
            "",
            "column 'joint_position', row 3: 'x' is not a finite number",
        ),
        (
            "header,joint_position,rege_current\n0,0,1\n0.1,0,1\n0.1,0,1\n",
            None,
            "",
            "column 'header', row 4: time 0.1 does not increase",
        ),
        (None, "t,u1,u3\n0,0,0\n0.02,,0\n", "", "column 'u1', row 3: '' is not a finite"),
        (None, None, ', quantum = "fit"', "measured.load.i.quantum = 'fit' is not a number"),
        (None, None, ", offset = 2", "load.i.offset is unknown"),
    ],
)
def test_bad_files_give_one_line_naming_file_column_row(tmp_path, record, command, extra, expect):
    folder = write(tmp_path / "e", record=record, command=command, extra=extra)
    with pytest.raises(ParameterError) as info:
        load(folder)
    msg = str(info.value)
    assert expect in msg and "\n" not in msg
    assert str(folder) in msg


def test_unknown_unit_and_missing_folder(tmp_path):
    folder = write(tmp_path / "e")
    text = (folder / "experiment.toml").read_text().replace('unit = "mA"', 'unit = "blorp"')
    (folder / "experiment.toml").write_text(text)
    with pytest.raises(ParameterError, match="unit 'blorp' is unknown"):
        load(folder)
    with pytest.raises(ParameterError, match="not found"):
        load(tmp_path / "nothing")


@pytest.mark.parametrize(
    ("unit", "si", "factor"),
    [("kA", "A", 1e3), ("µA", "A", 1e-6), ("mN·m", "N·m", 1e-3), ("kohm", "Ω", 1e3)],
)
def test_any_unit_pint_knows_is_converted_not_only_a_table(tmp_path, unit, si, factor):
    # The readings are 2.0 in the column's unit; the bias 1.1 too.
    folder = write(tmp_path / "e")
    text = (folder / "experiment.toml").read_text().replace('unit = "mA"', f'unit = "{unit}"')
    (folder / "experiment.toml").write_text(text)
    m = load(folder).experiments[0].measured["load.i"]
    assert m.unit == si
    assert m.y[0] == pytest.approx(2.0 * factor) and m.sensor.bias == pytest.approx(1.1 * factor)


def test_input_columns_convert_rpm_and_a_measured_unit_of_another_dimension_is_refused(tmp_path):
    from cosim.calibration import check_measured

    folder = write(tmp_path / "e")
    text = (folder / "experiment.toml").read_text()
    text = text.replace('unit = "deg"', 'unit = "rpm"').replace('unit = "mA"', 'unit = "furlong"')
    (folder / "experiment.toml").write_text(text)
    exp = load(folder).experiments[0]
    assert exp.inputs["u1"][1] == pytest.approx(30 * 2 * math.pi / 60)
    assert exp.measured["load.i"].unit == "m"  # a length: read, then refused against the model
    with pytest.raises(ParameterError, match="load.i is in m, the model's signal in A"):
        check_measured(exp, {"link.q": "rad", "load.i": "A"})


def test_sensor_is_gain_bias_then_clip_and_fit_fields_come_from_values():
    s = Sensor(bias="fit", gain=2.0, saturation=1.0)
    x = np.array([-1.0, 0.0, 0.2, 3.0])
    assert np.allclose(s.apply(x, {"bias": 0.1}), [-1.0, 0.1, 0.5, 1.0])
    assert np.allclose(s.apply(x), [-1.0, 0.0, 0.4, 1.0])  # neutral bias until fitted
    assert s.free == ("bias",)


def test_a_value_given_for_a_fixed_sensor_field_is_applied_not_dropped():
    # A replay of fitted values (a saturation fitted elsewhere) on a file that fixed it.
    s = Sensor(gain=1.0)
    x = np.array([-3.0, 0.5, 3.0])
    assert np.allclose(s.apply(x, {"saturation": 1.0, "gain": 2.0}), [-1.0, 1.0, 1.0])
    with pytest.raises(ParameterError, match="sensor field.*offset.*unknown"):
        s.apply(x, {"offset": 1.0})


@pytest.mark.parametrize("sigma", [1e-3, 0.05])
def test_noise_estimate_recovers_white_noise_on_a_smooth_signal_with_steps(sigma):
    rng = np.random.default_rng(3)
    t = np.linspace(0, 4, 1001)
    clean = np.sin(2 * t) + (t > 2.0)  # smooth, plus one step
    est = noise_level(clean + rng.normal(0, sigma, t.size))
    assert est == pytest.approx(sigma, rel=0.1)


def test_noise_estimate_has_the_quantisation_floor():
    y = np.round(np.linspace(0, 1, 500) / 0.1) * 0.1
    assert noise_level(y, quantum=0.1) >= 0.1 / math.sqrt(12)


def test_lag_of_a_held_command_matches_solve_ivp():
    times = np.array([0.0, 0.02, 0.04, 0.3])
    cmd = np.array([0.5, -0.2, 0.1, 0.4])
    t = np.linspace(0.0, 0.5, 77)
    tau, y0 = 0.07, 0.3
    got = lag_response(times, cmd, tau, y0, t)

    def rhs(tt, y):
        k = max(np.searchsorted(times, tt, side="right") - 1, 0)
        return (cmd[k] - y) / tau

    ref = solve_ivp(rhs, (0, 0.5), [y0], t_eval=t, rtol=1e-11, atol=1e-13, max_step=1e-3)
    assert np.allclose(got, ref.y[0], atol=1e-7)


def test_confidence_intervals_have_their_nominal_coverage():
    """A lag time constant and an offset fitted to noisy lag responses: the 95 %
    intervals from (JᵀJ)⁻¹ s² contain the truth in 19 of 20 trials (pooled over both
    parameters), and in 90-99 % of 100 trials each (the binomial range of an exact 95 %
    interval; 19 of 20 alone happens only with probability 0.74 even then)."""
    times = np.arange(0.0, 2.0, 0.02)
    cmd = np.where((times // 0.4) % 2 == 0, 0.5, -0.3)
    t = np.arange(0.0, 2.0, 0.004)
    truth = np.array([0.12, 0.05])  # tau [s], offset [rad]
    hits = []
    for seed in range(100):
        rng = np.random.default_rng(seed)
        y = lag_response(times, cmd + truth[1], truth[0], 0.0, t) + rng.normal(0, 0.02, t.size)
        sd = noise_level(y)

        def res(x, y=y, sd=sd):
            return (lag_response(times, cmd + x[1], x[0], 0.0, t) - y) / sd

        f = fit_least_squares(res, [0.3, 0.0], [1e-3, -1.0], [5.0, 1.0], ["tau", "offset"])
        hits.append(np.abs(f.values - truth) <= f.ci95)
    hits = np.array(hits)
    assert hits[:20].mean() >= 19 / 20, hits[:20].sum(axis=0)
    assert ((hits.mean(axis=0) >= 0.90) & (hits.mean(axis=0) <= 0.99)).all(), hits.mean(axis=0)


def test_an_unidentifiable_parameter_gets_an_unbounded_interval():
    t = np.linspace(0, 1, 50)
    y = 2.0 * t

    def res(x):
        return (x[0] * t + 0.0 * x[1]) - y

    f = fit_least_squares(res, [1.0, 1.0], [-10, -10], [10, 10], ["slope", "ghost"])
    assert f.values[0] == pytest.approx(2.0)
    assert math.isinf(f.ci95[1])


def test_a_term_that_is_off_at_its_bound_is_still_fitted():
    """A structure term starts at 0, on its lower bound, where the residuals are flat in
    it (as a slew limit is): the fit still finds it."""
    t = np.linspace(0.0, 1.0, 200)
    rng = np.random.default_rng(0)
    y = np.tanh(3 * t) / np.sqrt(1 + (0.4 * 3 * t) ** 2) + rng.normal(0, 0.01, t.size)

    def res(x):
        return (np.tanh(3 * t) / np.sqrt(1 + (x[0] * 3 * t) ** 2) - y) / 0.01

    f = fit_least_squares(res, [0.0], [0.0], [10.0], ["slew"])
    assert abs(f.values[0] - 0.4) <= f.ci95[0] < 0.05


def test_fitted_override_files_load_through_get_system(tmp_path):
    import shutil
    from pathlib import Path

    from cosim.models import get_system

    examples = Path(__file__).resolve().parents[2] / "models" / "examples"
    shutil.copy(examples / "test_rig.toml", tmp_path / "rig.toml")
    (tmp_path / "fitted.toml").write_text(
        'system = "rig.toml"\n[parameters]\n"load.resistance" = 30.0\n'
    )
    rig = get_system(str(tmp_path / "fitted.toml"))
    assert rig.value("load.resistance") == 30.0
    assert get_system(str(tmp_path / "rig.toml")).value("load.resistance") == 25.0
    (tmp_path / "bad.toml").write_text('system = "maccepa_vd"\n[parameters]\n"link.inertia" = -1\n')
    with pytest.raises(ParameterError, match="link.inertia = -1 is out of range"):
        get_system(str(tmp_path / "bad.toml"))
    (tmp_path / "odd.toml").write_text('system = "maccepa_vd"\nsolver = "x"\n')
    with pytest.raises(ParameterError, match="odd.toml: an override file has"):
        get_system(str(tmp_path / "odd.toml"))
