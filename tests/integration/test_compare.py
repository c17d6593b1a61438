"""`cosim.compare` and `cosim compare` / `cosim rig` / the demo report, end to end."""

import json
import math
import subprocess
import sys

import pytest
from cosim.models import paper

import cosim
from cosim.errors import ParameterError
from cosim.simulation import simulate
from cosim.studies.comparison import Comparison, relative_error

START = {"shaft.speed": 18.0}


@pytest.fixture(scope="module")
def comparisons():
    rig = paper.test_rig()
    return cosim.compare(
        rig, f_pwm=[paper.ARDUINO_PWM_HZ, 20e3], u=0.3, t_span=(0.0, 0.01), initial_state=START
    )


def test_one_comparison_per_frequency(comparisons):
    assert [type(c) for c in comparisons] == [Comparison, Comparison]
    assert [c.f_pwm for c in comparisons] == [paper.ARDUINO_PWM_HZ, 20e3]
    for c in comparisons:
        assert c.switched.parameters["pwm.frequency"] == c.f_pwm
        assert c.switched.fidelity == "switched" and c.averaged.fidelity == "averaged"
        # Identical inputs: the same command and the same initial state.
        assert c.switched["u"][0] == c.averaged["u"][0] == 0.3
        assert c.switched["shaft.speed"][0] == c.averaged["shaft.speed"][0] == 18.0


def test_reported_values_are_those_of_the_runs(comparisons):
    for c in comparisons:
        q = c.quantities
        for res, col in ((c.switched, "switched"), (c.averaged, "averaged")):
            led = res.ledger
            assert q["E_rege"][col] == pytest.approx(led.E_rege, rel=1e-12)
            assert q["E"][col] == pytest.approx(led.E, rel=1e-12)
            assert q["eta"][col] == pytest.approx(led.E_rege / led.E, rel=1e-12)
            losses = sum(v[col] for k, v in q.items() if k.startswith("loss."))
            assert losses == pytest.approx(sum(led.dissipated.values()), rel=1e-9)
            # Energy bookkeeping of both runs closes.
            assert abs(led.residual) < 1e-6 * led.E
        # The window holds whole PWM periods ending at t_end.
        periods = (c.window[1] - c.window[0]) * c.f_pwm
        assert periods == pytest.approx(round(periods), abs=1e-6) and round(periods) >= 1
        starts = c.switched.cycle["t"]
        sel = (starts >= c.window[0] - 1e-12) & (starts < c.window[1] - 1e-12)
        w = c.switched.cycle["shaft.speed"][sel].mean()
        tau = c.switched.cycle["damper.torque"][sel].mean()
        assert q["damping"]["switched"] == pytest.approx(-tau / w, rel=1e-9)
        assert q["p_rege"]["switched"] == pytest.approx(
            c.switched.cycle["p_rege"][sel].mean(), rel=1e-9
        )


def test_relative_errors_are_consistent_with_the_values(comparisons):
    for c in comparisons:
        for name, v in c.quantities.items():
            sw, av, err = v["switched"], v["averaged"], v["relative_error"]
            if name.startswith("loss.") and abs(sw) < 1e-12 and abs(av) < 1e-12:
                assert err == 0.0  # rounding-level losses (ideal gearhead)
            elif sw != 0:
                assert err == pytest.approx((av - sw) / abs(sw), rel=1e-12, abs=1e-15)
        assert c.quantities["current_ripple"]["averaged"] == 0.0  # L -> 0: no ripple
        assert c.quantities["current_ripple"]["switched"] > 0.0
        for tr in c.trajectory.values():
            assert 0 <= tr["rms_error"] <= tr["max_error"]
            assert tr["relative_rms_error"] == pytest.approx(tr["rms_error"] / tr["rms_switched"])
    assert relative_error(1.1, 1.0) == pytest.approx(0.1)
    assert relative_error(0.0, 0.0) == 0.0 and relative_error(1.0, 0.0) == math.inf


def test_averaged_is_exact_where_nothing_switches():
    # u = 0.5: D_r = 1, D_d = 0, the bridge is a fixed circuit. Started with the inductor
    # currents the L -> 0 model implies, the fidelities differ only by the inductors' lag
    # behind the decelerating shaft: of order τ_e / τ_mech ≈ 65 µs / 40 ms ≈ 2e-3.
    rig = paper.test_rig()
    settled = simulate(rig, u=0.5, t_span=(0.0, 1e-6), fidelity="averaged", initial_state=START)
    start = {n: float(settled[n][0]) for n in settled.state_names}
    c = cosim.compare(rig, u=0.5, t_span=(0.0, 0.01), initial_state=start)
    assert abs(c.quantities["speed"]["switched"] - 18.0) > 0.01  # a mechanical transient
    for k in ("damping", "p_rege", "speed", "damper_current", "E", "E_rege"):
        assert abs(c.quantities[k]["relative_error"]) < 1e-3
    assert c.trajectory["shaft.speed"]["relative_rms_error"] < 1e-4


def test_compare_two_results_and_figure(tmp_path):
    rig = paper.test_rig()
    kw = dict(u=0.3, t_span=(0.0, 0.006), initial_state=START)
    sw = simulate(rig, fidelity="switched", **kw)
    av = simulate(rig, fidelity="averaged", **kw)
    c = cosim.compare(sw, av)
    assert isinstance(c, Comparison)
    assert set(c.table().columns) == {"unit", "switched", "averaged", "relative_error"}
    d = json.loads(json.dumps(c.to_dict()))
    assert d["system"] == "test_rig" and "damping" in d["quantities"]
    fig = c.plot(tmp_path / "cmp.png")
    assert (tmp_path / "cmp.png").stat().st_size > 0 and len(fig.axes) == 3
    with pytest.raises(ParameterError, match="averaged"):
        cosim.compare(sw)
    with pytest.raises(ParameterError, match="f_pwm"):
        cosim.compare(rig, f_pwm=-1.0, **kw)
    with pytest.raises(ParameterError, match="window"):
        cosim.compare(sw, av, window=0.0)


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_compare_json(tmp_path):
    p = _cli(
        "compare",
        "test_rig",
        "--f-pwm",
        "490.2,20000",
        "--u",
        "0.3",
        "--t-end",
        "0.004",
        "--init",
        "shaft.speed=18",
        "--json",
        "--out",
        str(tmp_path),
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["system"] == "test_rig"
    assert [c["f_pwm"] for c in out["comparisons"]] == [490.2, 20000.0]
    for c in out["comparisons"]:
        assert {"damping", "p_rege", "E_rege", "eta", "current_ripple", "peak_current"} <= set(
            c["quantities"]
        )
        assert {"shaft.angle", "shaft.speed"} == set(c["trajectory"])
    assert all((tmp_path / f.rsplit("/", 1)[-1]).exists() for f in out["files"].values())


def test_cli_rig_json(tmp_path):
    p = _cli("rig", "--u", "0.2,0.8", "--json", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert set(out) == {"system", "runs"}
    assert [(r["f_pwm"], r["fidelity"]) for r in out["runs"]] == [
        (490.2, "switched"),
        (490.2, "averaged"),
        (490.2, "cycle"),
    ]
    assert (tmp_path / "rig.png").exists() and (tmp_path / "rig.csv").exists()


@pytest.mark.parametrize(
    "args, name",
    [
        (("compare", "test_rig", "--f-pwm", "0"), "--f-pwm"),
        (("compare", "test_rig", "--f-pwm", "abc"), "--f-pwm"),
        (("compare", "test_rig", "--u", "2"), "--u"),
        (("compare", "test_rig", "--t-end", "-1"), "--t-end"),
        (("compare", "test_rig", "--param", "damper.resistance=-1"), "damper.resistance"),
        (("rig", "--f-pwm", "-490"), "--f-pwm"),
        (("rig", "--u", "1.5"), "u"),
    ],
)
def test_cli_bad_input(args, name):
    p = _cli(*args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and name in lines[0]


def test_demo_quick_report(tmp_path):
    from cosim.demo import run_demo

    out = run_demo(tmp_path, quick=True)
    for f in ("rig.png", "rig.csv", "rig.json", "summary.txt", "compare.json"):
        assert (tmp_path / f).exists()
    assert "490.2 Hz" in out["text"] and "20000.0 Hz" in out["text"]
    assert len(out["compare"]) == 2
    json.loads((tmp_path / "summary.json").read_text())
