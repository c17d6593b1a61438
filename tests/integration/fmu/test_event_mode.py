"""FMI 3.0 Co-Simulation Event Mode of the exported FMUs (``hasEventMode``).

With ``eventModeUsed`` the FMU stops at its events (PWM edges and held-input sampling
instants = time events; diode/avalanche commutations = state events) and leaves them to
the importer's Event Mode; with ``earlyReturnAllowed`` it returns from ``fmi3DoStep`` at
each event instant. Checked here:

- the switched test rig gives the same run with and without Event Mode, agrees with the
  in-process switched engine on cycle averages, and returns at exactly the events that
  the carrier (edges, period starts) and the Python engine (commutations) predict;
- the PWM-driven RL circuit of ``test_runtime.py`` matches its closed form, also at the
  event instants themselves (getters in Event Mode);
- a command set in Event Mode is latched at a sampling instant and not elsewhere;
- calls in the wrong state are refused with a message.

Spans are short (1 ms at 20 kHz for the rig, a few periods of the RL model).
"""

from __future__ import annotations

import math
from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest
from cosim.fmu.examples import RL_PWM, rl_pwm_current, rl_pwm_spec
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

F_PWM = 20e3
PERIOD = 1.0 / F_PWM
SPAN = 1e-3
RIG_START = {"shaft.speed": 18.0, "u": 0.3}
OUTPUT_STEP = PERIOD / 100

# The RL circuit with an edge-aligned PWM voltage (cosim.fmu.examples; duty held per period).
RL = RL_PWM


def rl_current(t: float, duties: list[float]) -> float:
    """Closed-form inductor current at time ``t`` [s] for per-period duties, from i = 0 [A]."""
    return rl_pwm_current(t, duties)


# ---- fixtures ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rig_fmu(fmu_builds) -> Path:
    """The switched test rig at 20 kHz as an FMI 3.0 FMU (ME + CS)."""
    return fmu_builds.system("test_rig", f_pwm=F_PWM, fmi="3")


@pytest.fixture(scope="module")
def rl_fmu(fmu_builds) -> Path:
    return fmu_builds.spec(rl_pwm_spec(), "3.0")


@pytest.fixture(scope="module")
def rig_runs(rig_fmu: Path) -> dict[str, np.ndarray]:
    """fmpy runs of the rig: without Event Mode, with it (early return or not)."""
    runs = {}
    for key, event_mode, early in (
        ("step", False, False),
        ("early", True, True),
        ("late", True, False),
    ):
        runs[key] = simulate_fmu(
            str(rig_fmu),
            fmi_type="CoSimulation",
            stop_time=SPAN,
            output_interval=OUTPUT_STEP,
            relative_tolerance=1e-9,
            start_values=RIG_START,
            output=["q_dot", "damper.current", "E_rege"],
            use_event_mode=event_mode,
            early_return_allowed=early,
        )
    return runs


@pytest.fixture(scope="module")
def rig_reference(rig_switched_run):
    """The in-process switched engine on the same run."""
    return rig_switched_run(SPAN, F_PWM, RIG_START["u"], RIG_START["shaft.speed"])


def event_instants(result: np.ndarray) -> np.ndarray:
    """Times at which fmpy entered Event Mode: it records once after fmi3DoStep and once
    after the event iteration, at the same time."""
    t = result["time"]
    return t[1:][np.diff(t) == 0.0]


def carrier_events(system, u: float, span: float) -> np.ndarray:
    """Time events in (0, span] from the carrier alone: period starts (held command
    sampled) and every gate edge of the duties of command ``u``."""
    period = system.pwm.period
    times = []
    for k in range(int(round(span / period)) + 1):
        times.append(k * period)
        for duty in system.damper.control.duties(u):
            on, off = system.pwm.on_interval(duty)
            if 0.0 < off - on < period:  # a modulated gate: two edges per period
                times += [k * period + on, k * period + off]
    times = np.unique(np.array(times))
    return times[(times > 0.0) & (times <= span * (1 + 1e-12))]


@pytest.fixture
def instance(fmu_session):
    """``instance(path, event_mode=..., early=...)``: an FMI 3.0 CS `Session` with or
    without Event Mode and early return."""

    def make(path: Path, *, event_mode: bool, early: bool):
        return fmu_session(path, event_mode_used=event_mode, early_return_allowed=early)

    return make


# ---- capability flags ---------------------------------------------------------------------


def test_fmi3_cs_declares_event_mode_and_validates(rig_fmu: Path, rl_fmu: Path) -> None:
    for path in (rig_fmu, rl_fmu):
        assert validate_fmu(str(path)) == []
        cs = read_model_description(path).coSimulation
        assert cs.hasEventMode
        assert cs.mightReturnEarlyFromDoStep
        # No intermediate update callback: the importer cannot force an early return.
        assert not cs.canReturnEarlyAfterIntermediateUpdate
        assert not cs.providesIntermediateUpdate


# ---- the switched test rig ------------------------------------------------------------------


def test_rig_with_event_mode_equals_the_run_without(rig_runs) -> None:
    """Event Mode changes where events are handled, not the trajectory: on the output
    grid (the extra event records aside) the runs agree to integration tolerance."""
    step = rig_runs["step"]
    for key in ("early", "late"):
        run = rig_runs[key]
        last = {t: k for k, t in enumerate(run["time"])}  # right limit at repeated times
        rows = [last[t] for t in step["time"]]
        for name in ("damper.current", "q_dot", "E_rege"):
            scale = np.max(np.abs(step[name]))
            assert np.max(np.abs(run[name][rows] - step[name])) < 1e-6 * scale, (key, name)


def test_rig_with_event_mode_matches_the_python_engine(
    rig_runs, rig_reference, cycle_means
) -> None:
    n = int(round(SPAN / PERIOD))
    run = rig_runs["early"]
    for ours, theirs in (("damper.current", "damper.i"), ("q_dot", "shaft.speed")):
        _, ref = rig_reference.cycle_average(theirs)
        got = cycle_means(run, ours, PERIOD, n)
        assert np.max(np.abs(got - ref[:n])) < 0.01 * np.max(np.abs(ref)), ours
    assert run["E_rege"][-1] == pytest.approx(rig_reference.ledger.E_rege, rel=1e-2)


def test_rig_returns_at_every_edge_sample_and_commutation(rig_runs, rig_reference) -> None:
    """With early return, one event return per PWM edge, per period start (held command
    sampled) and per commutation, at the instant the carrier and the Python engine give."""
    rig = paper.test_rig(f_pwm=F_PWM)
    time_events = carrier_events(rig, 0.3, SPAN)
    commutations = rig_reference.events.times
    commutations = commutations[(commutations > 0.0) & (commutations <= SPAN)]
    expected = np.sort(np.concatenate([time_events, commutations]))
    assert len(time_events) == 3 * int(round(SPAN / PERIOD))  # 2 edges + 1 period start
    assert len(commutations) >= 2 * int(round(SPAN / PERIOD))  # diode on, clamp off per period
    got = np.sort(event_instants(rig_runs["early"]))
    assert len(got) == len(expected)
    # Located as precisely as the internal handling (and the Python engine) does.
    assert np.max(np.abs(got - expected)) < 1e-9  # [s], 2e-5 of a period

    # Without early return the events inside a step are handled there and reported at
    # its end: Event Mode only at communication points, once per step that had events.
    late = event_instants(rig_runs["late"])
    assert np.all(np.abs(late / OUTPUT_STEP - np.round(late / OUTPUT_STEP)) < 1e-6)
    steps_with_events = np.unique(np.ceil(expected / OUTPUT_STEP - 1e-6))
    assert len(late) == len(steps_with_events)


# ---- the RL circuit: closed form ----------------------------------------------------------------


@pytest.mark.parametrize("early", [True, False])
def test_rl_pwm_with_event_mode_matches_closed_form(rl_fmu: Path, early: bool) -> None:
    n = 10
    result = simulate_fmu(
        str(rl_fmu),
        fmi_type="CoSimulation",
        stop_time=n * RL["T"],
        output_interval=RL["T"] / 4,
        relative_tolerance=1e-10,
        output=["current"],
        use_event_mode=True,
        early_return_allowed=early,
    )
    t = result["time"]
    expected = np.array([rl_current(s, [0.5] * n) for s in t])
    assert np.max(np.abs(result["current"] - expected)) < 1e-6
    # Period starts (edge on + sample) and mid-period edges (off): 2 events per period,
    # all on the output grid here, so both variants enter Event Mode at each of them.
    events = event_instants(result)
    assert np.allclose(events, 0.5 * RL["T"] * np.arange(1, 2 * n + 1), rtol=0, atol=1e-12)


# ---- commands set in Event Mode ---------------------------------------------------------------


def test_duty_set_in_event_mode_is_latched_at_the_sampling_instant(rl_fmu: Path, instance) -> None:
    """A duty set in Event Mode at a period start acts from that instant; one set at a
    mid-period edge waits for the next period start. Getters in Event Mode give the
    values at the event instant (closed form)."""
    T = RL["T"]
    duties = [0.5, 0.5, 0.5, 0.8, 0.8, 0.8, 0.2, 0.2]
    with instance(rl_fmu, event_mode=True, early=True) as s:
        s.initialize(1e-10)
        s.fmu.updateDiscreteStates()
        s.fmu.enterStepMode()
        t = 0.0
        ends = []
        events = []
        while t < len(duties) * T - 1e-12:
            target = (math.floor(t / T + 1e-9) + 1) * T  # next period end
            needed, _, early, t_last = s.fmu.doStep(
                currentCommunicationPoint=t, communicationStepSize=target - t
            )
            t = t_last if early else target
            assert needed  # every period end and mid-period edge is an event here
            s.fmu.enterEventMode()
            now, current = s.get("time", "current")
            assert now == pytest.approx(t, abs=1e-15)
            assert current == pytest.approx(rl_current(t, duties), abs=1e-6)
            events.append(t)
            if abs(t - 3 * T) < 1e-12:
                s.set(duty=0.8)  # at a period start: this period already
            if 5.0 * T + 1e-12 < t < 6.0 * T - 1e-12:
                s.set(duty=0.2)  # at the off edge 5.8 T: from the next period start
            need_update, _, _, _, defined, next_time = s.fmu.updateDiscreteStates()
            assert not need_update and defined
            k = math.floor(t / T + 1e-9)
            if abs(t - k * T) < 1e-12:  # period start: next event is the off edge
                d = duties[k] if k < len(duties) else duties[-1]
                assert next_time == pytest.approx((k + d) * T, abs=1e-12)
            else:  # off edge: next event is the period start
                assert next_time == pytest.approx((k + 1) * T, abs=1e-12)
            s.fmu.enterStepMode()
            if abs(t - target) < 1e-12:
                ends.append(s.get("current")[0])
        assert len(events) == 2 * len(duties)
        expected = [rl_current((k + 1) * T, duties) for k in range(len(duties))]
        assert np.max(np.abs(np.array(ends) - expected)) < 1e-6


def test_damper_command_set_in_event_mode_retimes_the_gates(rig_fmu: Path, instance) -> None:
    """The rig's command u set in Event Mode at a period start moves that period's edges
    (the next time event is the new switch-on edge); set at any other event it waits for
    the next period start."""
    rig = paper.test_rig(f_pwm=F_PWM)
    on_new = rig.pwm.on_interval(rig.damper.control.duties(0.45)[0])[0]
    on_old = rig.pwm.on_interval(rig.damper.control.duties(0.3)[0])[0]
    assert on_new != pytest.approx(on_old)
    with instance(rig_fmu, event_mode=True, early=True) as s:
        s.set(**RIG_START)
        s.initialize(1e-10)
        s.fmu.updateDiscreteStates()
        s.fmu.enterStepMode()
        t = 0.0
        plan = {}  # event time -> next time event after the update
        while t < 4 * PERIOD - 1e-12:
            target = min(t + PERIOD / 4, 4 * PERIOD)
            _, _, early, t_last = s.fmu.doStep(
                currentCommunicationPoint=t, communicationStepSize=target - t
            )
            t = t_last if early else target
            s.fmu.enterEventMode()
            if abs(t - 2 * PERIOD) < 1e-12:
                s.set(u=0.45)
            if 2.5 * PERIOD < t < 3 * PERIOD and s.get("u")[0] == 0.45:
                s.set(u=0.3)  # not a sampling instant: 0.45 still acts until 3 T
            *_, next_time = s.fmu.updateDiscreteStates()
            plan[t] = next_time
            s.fmu.enterStepMode()
        starts = {
            k: next(v for t_, v in plan.items() if abs(t_ - k * PERIOD) < 1e-12) for k in (1, 2, 3)
        }
        assert starts[1] == pytest.approx(PERIOD + on_old, abs=1e-12)
        assert starts[2] == pytest.approx(2 * PERIOD + on_new, abs=1e-12)
        assert starts[3] == pytest.approx(3 * PERIOD + on_old, abs=1e-12)
        off_new = rig.pwm.on_interval(rig.damper.control.duties(0.45)[0])[1]
        assert any(abs(t_ - (2 * PERIOD + off_new)) < 1e-12 for t_ in plan)  # 0.45 acted


# ---- state machine --------------------------------------------------------------------------------


def test_wrong_state_calls_are_refused(rl_fmu: Path, instance) -> None:
    with instance(rl_fmu, event_mode=False, early=False) as plain:
        plain.initialize(1e-10)  # straight into Step Mode
        for call in (
            plain.fmu.enterEventMode,
            plain.fmu.updateDiscreteStates,
            plain.fmu.enterStepMode,
        ):
            with pytest.raises(FMICallException):
                call()
        assert plain.logged("eventModeUsed = false")
        needed, _, early, t_last = plain.fmu.doStep(
            currentCommunicationPoint=0.0, communicationStepSize=2.5 * RL["T"]
        )
        assert not needed and not early and t_last == 2.5 * RL["T"]  # events inside
        assert plain.get("current")[0] == pytest.approx(rl_current(2.5 * RL["T"], [0.5] * 3))

    with instance(rl_fmu, event_mode=True, early=True) as s:
        with pytest.raises(FMICallException):  # before initialization
            s.fmu.enterEventMode()
        assert s.logged("not allowed in state Instantiated")
        s.initialize(1e-10)  # into Event Mode
        with pytest.raises(FMICallException):
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
        assert s.logged("fmi3DoStep: not allowed in state Event Mode")
        with pytest.raises(FMICallException):
            s.fmu.enterEventMode()
        assert s.logged("fmi3EnterEventMode: not allowed in state Event Mode")
        s.fmu.updateDiscreteStates()
        s.fmu.enterStepMode()
        with pytest.raises(FMICallException):
            s.fmu.enterStepMode()
        assert s.logged("fmi3EnterStepMode: not allowed in state Step Mode")
        with pytest.raises(FMICallException):
            s.fmu.updateDiscreteStates()
        assert s.logged("fmi3UpdateDiscreteStates: not allowed in state Step Mode")
        # The refused calls changed nothing: the step returns at the off edge T/2.
        needed, _, early, t_last = s.fmu.doStep(
            currentCommunicationPoint=0.0, communicationStepSize=RL["T"]
        )
        assert needed and early and t_last == pytest.approx(0.5 * RL["T"], abs=1e-15)
        s.fmu.enterEventMode()
        s.fmu.terminate()  # allowed in Event Mode


def test_fmu_state_taken_in_event_mode_round_trips(rl_fmu: Path, instance) -> None:
    """A state saved at an event (Event Mode, before the update) replays identically; an
    instance without Event Mode refuses it."""
    s = instance(rl_fmu, event_mode=True, early=True)
    plain = instance(rl_fmu, event_mode=False, early=False)
    T = RL["T"]

    def finish_period() -> float:
        s.fmu.updateDiscreteStates()
        s.fmu.enterStepMode()
        s.fmu.doStep(currentCommunicationPoint=0.5 * T, communicationStepSize=0.5 * T)
        return s.get("current")[0]

    try:
        s.initialize(1e-10)
        s.fmu.updateDiscreteStates()
        s.fmu.enterStepMode()
        _, _, early, t_last = s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=T)
        assert early and t_last == pytest.approx(0.5 * T, abs=1e-15)
        s.fmu.enterEventMode()
        state = s.fmu.getFMUState()
        blob = s.fmu.serializeFMUState(state)
        first = finish_period()
        assert first == pytest.approx(rl_current(T, [0.5]), abs=1e-6)
        s.fmu.setFMUState(state)  # back in Event Mode at T / 2
        assert finish_period() == first
        s.fmu.freeFMUState(state)

        plain.initialize(1e-10)
        foreign = plain.fmu.deserializeFMUState(blob)
        with pytest.raises(FMICallException):
            plain.fmu.setFMUState(foreign)
        assert plain.logged("taken in Event Mode")
        plain.fmu.freeFMUState(foreign)
    finally:
        s.free()
        plain.free()
