"""Stick / slip of the shaft in exported FMUs: the rig from rest and a coasting stop.

The FMUs carry the shaft mode of the Python engines (``mode.shaft``: 0 moving, 1 held by
Coulomb friction; ``mode.direction`` keeps the last moving direction). Started from rest
they break away once instead of chattering, and a coasting shaft stops and stays
stopped, as `cosim.simulate` does. Switched spans are short while the Python
switched engine is slow; the FMUs are built once per run (`fmu_builds`).
"""

from __future__ import annotations

from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest
from fmpy import simulate_fmu

from cosim.simulation import simulate

F_PWM = 20e3
PERIOD = 1.0 / F_PWM
SPAN = 2e-3  # 40 PWM periods at 20 kHz (from rest)
F_COAST = 490.2  # the paper's slow PWM: a whole coasting stop in few periods
COAST_SPAN = 0.06  # the shaft stops after about 42 ms
COAST = {"supply.voltage": 0.0, "shaft.speed": 2.0, "u": 0.3}
KINDS = ("CoSimulation", "ModelExchange")


@pytest.fixture(scope="module")
def rig_fmus(fmu_builds) -> dict[str, Path]:
    """The whole test rig at 20 kHz as FMUs (ME + CS): FMI 2.0 per fidelity, and FMI 3.0
    switched (key ``"switched3"``)."""
    builds = {"switched": ("switched", "2"), "averaged": ("averaged", "2")}
    builds["switched3"] = ("switched", "3")
    return {
        key: fmu_builds.system("test_rig", f_pwm=F_PWM, fidelity=fid, fmi=v)
        for key, (fid, v) in builds.items()
    }


def run(path: Path, kind: str, stop: float, interval: float, start: dict, rtol: float):
    return simulate_fmu(
        str(path),
        fmi_type=kind,
        stop_time=stop,
        output_interval=interval,
        relative_tolerance=rtol,
        start_values=start,
        output=[
            "q_dot",
            "damper.current",
            "mode.shaft",
            "mode.direction",
            "ledger.residual",
            "E_stored",
        ],
    )


def stop_interval(t: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Samples [s] around the stop: last with the speed [rad/s] nonzero, first of the
    exactly zero speed that lasts to the end."""
    moving = np.nonzero(w != 0.0)[0]
    assert 0 < len(moving) < len(w), "the shaft did not stop"
    return float(t[moving[-1]]), float(t[moving[-1] + 1])


def assert_same_stop(a: tuple[float, float], b: tuple[float, float], slack: float) -> float:
    """The two stop intervals [s] overlap (within ``slack`` [s]); returns the FMU's stop."""
    assert a[0] - slack <= b[1] and b[0] - slack <= a[1], (a, b)
    return a[1]


def held_then_moving(mode: np.ndarray) -> bool:
    """Held (1) at the start, then moving (0) to the end with a single change."""
    return mode[0] == 1 and mode[-1] == 0 and np.count_nonzero(np.diff(mode)) == 1


@pytest.fixture(scope="module")
def switched_from_rest():
    """In-process switched rig from rest (held at t = 0, breaks away once)."""
    r = simulate(paper.test_rig(f_pwm=F_PWM), u=0.3, t_span=(0.0, SPAN), fidelity="switched")
    assert r.events.summary().get("breakaway") == 1
    return r


@pytest.mark.parametrize("kind", KINDS)
def test_switched_rig_from_rest_breaks_away_once(
    rig_fmus, switched_from_rest, kind, cycle_means
) -> None:
    # CS samples only the communication points: fine enough for the current's PWM jumps.
    per_period = 1000 if kind == "CoSimulation" else 100
    r = run(rig_fmus["switched"], kind, SPAN, PERIOD / per_period, {"u": 0.3}, 1e-9)
    # Held at rest at the start, then moving forward for good: no direction chatter.
    assert held_then_moving(r["mode.shaft"]) and np.all(r["mode.direction"] == 1)
    assert np.all(r["q_dot"] >= 0.0) and r["q_dot"][-1] > 0.0
    n = int(round(SPAN / PERIOD))
    for ours, theirs in (("damper.current", "damper.i"), ("q_dot", "shaft.speed")):
        _, ref = switched_from_rest.cycle_average(theirs)
        got = cycle_means(r, ours, PERIOD, n)
        assert np.max(np.abs(got - ref[:n])) < 0.01 * np.max(np.abs(ref)), ours


@pytest.mark.parametrize("kind", KINDS)
def test_averaged_rig_from_rest_matches_the_python_engine(rig_fmus, kind) -> None:
    t_end = 5e-3
    ref = simulate(paper.test_rig(f_pwm=F_PWM), u=0.3, t_span=(0.0, t_end), fidelity="averaged")
    r = run(rig_fmus["averaged"], kind, t_end, 1e-4, {"u": 0.3}, 1e-10)
    # L -> 0: the drive current, hence its torque, is there at once; the shaft breaks
    # away at t = 0 (as in cosim.engines.averaged) and never comes back to rest.
    assert np.all(r["mode.shaft"] == 0) and np.all(r["mode.direction"] == 1)
    assert np.all(r["q_dot"] >= 0.0) and r["q_dot"][-1] > 0.0
    for ours, theirs in (("q_dot", "shaft.speed"), ("damper.current", "damper.i")):
        expected = np.interp(r["time"], ref.t, ref[theirs])
        assert np.max(np.abs(r[ours] - expected)) < 1e-4 * np.max(np.abs(expected)), ours


@pytest.mark.parametrize("kind", KINDS)
def test_averaged_coasting_shaft_stops_and_stays_stopped(rig_fmus, kind) -> None:
    t_end = 0.08
    rig = paper.test_rig(f_pwm=F_PWM, supply_voltage=0.0)
    ref = simulate(
        rig, u=0.3, t_span=(0.0, t_end), fidelity="averaged", initial_state={"shaft.speed": 2.0}
    )
    r = run(rig_fmus["averaged"], kind, t_end, 1e-4, COAST, 1e-10)
    ref_stop = stop_interval(ref.t, ref["shaft.speed"])
    t_fmu = assert_same_stop(stop_interval(r["time"], r["q_dot"]), ref_stop, 1e-6)
    # Held for good once stopped: friction exceeds what the circuit can still push.
    assert np.all(r["mode.shaft"][r["time"] > t_fmu] == 1)
    assert ref_stop[1] < 0.75 * t_end
    # Away from the stop's kink, which linear interpolation of the reference cuts.
    t = r["time"]
    away = (t <= ref_stop[0]) | (t >= ref_stop[1])
    expected = np.interp(t[away], ref.t, ref["shaft.speed"])
    assert np.max(np.abs(r["q_dot"][away] - expected)) < 1e-4 * 2.0
    scale = np.max(np.abs(r["damper.current"]))
    assert abs(r["damper.current"][-1]) < 1e-6 * scale  # no EMF at rest, no current


@pytest.mark.parametrize("fmu", ["switched", "switched3"])
@pytest.mark.parametrize("kind", KINDS)
def test_switched_coasting_shaft_stops_like_the_python_engine(
    rig_fmus, kind, fmu, cycle_means
) -> None:
    period = 1.0 / F_COAST
    rig = paper.test_rig(f_pwm=F_COAST, supply_voltage=0.0)
    ref = simulate(
        rig,
        u=0.3,
        t_span=(0.0, COAST_SPAN),
        fidelity="switched",
        initial_state={"shaft.speed": 2.0},
    )
    assert ref.events.summary().get("direction") == 1 and "breakaway" not in ref.events.summary()
    start = dict(COAST, **{"pwm.frequency": F_COAST})
    r = run(rig_fmus[fmu], kind, COAST_SPAN, period / 50, start, 1e-9)
    ref_stop = stop_interval(ref.t, ref["shaft.speed"])
    t_fmu = assert_same_stop(stop_interval(r["time"], r["q_dot"]), ref_stop, 1e-6)
    assert np.all(r["mode.shaft"][r["time"] > t_fmu] == 1)
    n = int(COAST_SPAN / period)
    _, ref_w = ref.cycle_average("shaft.speed")
    got = cycle_means(r, "q_dot", period, n)
    assert np.max(np.abs(got - ref_w[:n])) < 0.01 * 2.0
    # The ledger closes across the stop (setting the speed exactly to rest makes no energy).
    assert np.max(np.abs(r["ledger.residual"])) < 1e-4 * r["E_stored"][0]
