"""The switched engine against ngspice on the paper's test rig.

Both simulators run the same system definition (cosim.spice writes the netlist from it)
from the same state: the averaged model's steady shaft speed with both armature currents
at zero. After the electrical transient (a few L/R = 65 µs) the cycle averages over the
same whole PWM periods are compared: driver current I₁, damper current I₂, load current
I_r and load power must agree within 1 %. u = 0.5 holds every gate constant (no
switching, a DC check of the same netlist); u = 0.2 and 0.8 switch S1 and S2.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cosim.models import paper

from cosim.cli import main
from cosim.simulation import simulate
from cosim.spice import simulate_spice

pytestmark = pytest.mark.slow  # left out by `make check`

# (PWM frequency [Hz], periods simulated): the window is the second half of the run,
# which starts > 5 L/R after t = 0 in both cases.
RUNS = [(paper.ARDUINO_PWM_HZ, 8), (20e3, 30)]
U = [0.2, 0.5, 0.8]


@pytest.fixture(scope="module")
def steady_speeds() -> dict[float, float]:
    """Averaged-model steady shaft speed [rad/s] of the rig for every u."""
    rig = paper.test_rig()
    out = {}
    for u in U:
        r = simulate(rig, u=u, t_span=(0.0, 0.6), fidelity="averaged")
        out[u] = float(r["shaft.speed"][-1])
    return out


def _switched(rig, u: float, t_end: float, w0: float):
    """The switched engine from ngspice's start: shaft speed ``w0`` [rad/s], both armature
    currents at zero, over (0, t_end) [s]."""
    return simulate(
        rig,
        u=u,
        t_span=(0.0, t_end),
        fidelity="switched",
        initial_state={"shaft.speed": w0, "driver.i": 0.0, "damper.i": 0.0},
    )


def _window_mean(result, name: str, t0: float, t1: float, period: float) -> float:
    """Mean of a switched run's per-period averages over the periods inside [t0, t1]."""
    start = result.cycle["t"]
    inside = (start >= t0 - 1e-9 * period) & (start + period <= t1 + 1e-9 * period)
    assert inside.sum() >= 2
    return float(np.mean(result.cycle[name][inside]))


@pytest.mark.requires_ngspice
@pytest.mark.parametrize("u", U)
@pytest.mark.parametrize(("f_pwm", "periods"), RUNS)
def test_cycle_averages_agree_with_ngspice(f_pwm, periods, u, steady_speeds):
    rig = paper.test_rig(f_pwm=f_pwm)
    period = rig.pwm.period
    t_end = periods * period
    w0 = steady_speeds[u]
    spice = simulate_spice(rig, u=u, t_stop=t_end, initial_speed=w0)
    ref = spice.cycle_averages(t_end / 2)
    t0, t1 = ref["t0"], ref["t1"]
    sw = _switched(rig, u, t_end, w0)
    pairs = {
        "I1 (driver)": ("driver.i", "driver.current"),
        "I2 (damper)": ("damper.i", "damper.current"),
        "I_r (load)": ("load.i", "load_current"),
        "load power": ("load.p", "load_power"),
    }
    errors = {}
    for label, (ours, theirs) in pairs.items():
        mine = _window_mean(sw, ours, t0, t1, period)
        errors[label] = (mine - ref[theirs]) / abs(ref[theirs])
    assert all(abs(e) < 0.01 for e in errors.values()), errors
    # The window is a near-periodic state: speed and currents are non-trivial.
    assert ref["driver.current"] > 0 and ref["damper.current"] < 0 < ref["load_power"]


@pytest.mark.requires_ngspice
@pytest.mark.parametrize("u", [0.2, 0.8])
def test_damper_current_waveform_agrees_with_ngspice_at_490_hz(u, steady_speeds):
    """Within the PWM period too: the damper-current waveform, not only its average.

    The switched result is sampled at its segment ends (every PWM edge and commutation:
    the corners of the waveform); ngspice's dense output (400 points a period) is
    interpolated there.
    """
    rig = paper.test_rig()
    period = rig.pwm.period
    t_end = 4 * period
    w0 = steady_speeds[u]
    spice = simulate_spice(rig, u=u, t_stop=t_end, initial_speed=w0, t_step=period / 400)
    sw = _switched(rig, u, t_end, w0)
    keep = sw.t >= 2 * period
    assert keep.sum() >= 2 * 2  # at least the two gate edges of each period
    mine = sw["damper.i"][keep]
    theirs = np.interp(sw.t[keep], spice.time, spice.currents["damper"])
    scale = float(np.max(np.abs(spice.currents["damper"][spice.time >= 2 * period])))
    rms = float(np.sqrt(np.mean((mine - theirs) ** 2)))
    assert scale > 0.01
    assert rms < 0.01 * scale, (rms, scale)


@pytest.mark.requires_ngspice
def test_cli_spice_writes_netlist_and_reports_agreement(tmp_path, capsys):
    code = main(["spice", "test_rig", "--u", "0.8", "--out", str(tmp_path), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["periods"] >= 2 and out["window"][0] >= out["t_end"] / 2
    for name in ("driver.current", "damper.current", "load_current", "load_power"):
        assert abs(out["averages"][name]["relative"]) < 0.01, (name, out["averages"][name])
    for row in out["waveforms"].values():
        assert row["rms_relative"] < 0.01
    assert ".tran" in (tmp_path / "test_rig.cir").read_text()
    assert {"netlist", "table", "figure"} <= set(out["files"])


def test_cli_spice_without_ngspice_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", "")
    args = ["spice", "test_rig", "--initial-speed", "15", "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "apt-get install ngspice" in err
    assert len(err.splitlines()) == 1
    assert (tmp_path / "test_rig.cir").exists()  # the netlist is still written
