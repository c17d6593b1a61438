"""Model Exchange in importers that restart their integrator only when told to.

Importers such as Reference-FMUs' ``fmusim`` reinitialise CVODE after an event only when
the FMU reports ``valuesOfContinuousStatesChanged`` (FMI 2.0 ``fmi2EventInfo``, FMI 3.0
``fmi3UpdateDiscreteStates``); integrating on with the old history across a PWM edge or
a commutation gives a wrong trajectory. Checked here by a fake importer (fmpy's CVODE
wrapper driven by hand, restarted only on the flag) and, when the environment variable
``COSIM_FMUSIM`` names an ``fmusim`` binary, by the stock ``fmusim`` at its default
tolerance.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
from pathlib import Path

import cosim.models.paper as paper
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model
from fmpy.simulation import simulate_fmu
from fmpy.sundials import CVodeSolver

from cosim.simulation import simulate

F_PWM = 490.2
U = 0.3
SPAN = 0.3  # s


@pytest.fixture(scope="module")
def rig(fmu_builds) -> dict[str, Path]:
    """The switched test rig at 490.2 Hz (FMI 2.0 and 3.0) and its damper module."""
    requests = [
        {"name": "test_rig", "f_pwm": F_PWM, "fmi": "2"},
        {"name": "test_rig", "f_pwm": F_PWM, "fmi": "3"},
        {"name": "test_rig", "f_pwm": F_PWM, "kind": "damper"},
    ]
    return dict(zip(("2", "3", "damper"), fmu_builds.many(requests), strict=True))


def _in_process_speed(span: float) -> float:
    """Shaft speed [rad/s] of the in-process switched engine after ``span`` [s]."""
    result = simulate(paper.test_rig(f_pwm=F_PWM), u=U, t_span=(0.0, span), fidelity="switched")
    return float(result.data["shaft.speed"][-1])


class _NoInput:
    """fmpy's solver applies inputs in its root function; these FMUs get none."""

    def apply(self, time: float, **_options: object) -> None:
        pass


def _fake_importer(path: Path, folder: Path, span: float) -> tuple[float, int, int]:
    """Model Exchange of the FMI 2.0 or 3.0 FMU ``path`` with CVODE (fmpy's wrapper,
    rtol 1e-6), restarted after an event only if the FMU says so, as fmusim does. Asserts
    at every event that the flag is set exactly when a mode changed (a PWM edge, a
    commutation, stick or slip). Returns the shaft speed [rad/s] at ``span`` [s], the PWM
    edges and the solver restarts."""
    md = read_model_description(path)
    v3 = md.fmiVersion.startswith("3")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    modes = [v.valueReference for v in md.modelVariables if v.name.startswith("mode.")]
    pwm = [vr[n] for n in vr if n.startswith("mode.pwm_")]
    fmu = (FMU3Model if v3 else FMU2Model)(
        guid=md.guid,
        unzipDirectory=str(folder),
        modelIdentifier=md.modelExchange.modelIdentifier,
        instanceName="fake_importer",
    )
    integers = fmu.getInt32 if v3 else fmu.getInteger
    update = fmu.updateDiscreteStates if v3 else fmu.newDiscreteStates
    fmu.instantiate()
    try:
        if v3:
            fmu.setFloat64([vr["u"]], [U])
            fmu.enterInitializationMode(startTime=0.0)
        else:
            fmu.setupExperiment(startTime=0.0)
            fmu.setReal([vr["u"]], [U])
            fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        info = update()
        fmu.enterContinuousTimeMode()
        solver = CVodeSolver(
            nx=md.numberOfContinuousStates,
            nz=md.numberOfEventIndicators,
            get_x=fmu.getContinuousStates,
            set_x=fmu.setContinuousStates,
            get_dx=fmu.getContinuousStateDerivatives if v3 else fmu.getDerivatives,
            get_z=fmu.getEventIndicators,
            get_nominals=fmu.getNominalsOfContinuousStates,
            set_time=fmu.setTime,
            input=_NoInput(),
            startTime=0.0,
            relativeTolerance=1e-6,
            maxNumSteps=100_000,
        )
        time, edges, restarts = 0.0, 0, 0
        while time < span and not math.isclose(time, span, abs_tol=1e-12):
            _, next_defined, next_time = info[3], info[4], info[5]
            target = min(next_time, span) if next_defined else span
            state_event, _roots, time = solver.step(time, target)
            fmu.setTime(time)
            time_event = next_defined and math.isclose(time, next_time, abs_tol=1e-12)
            if not (state_event or time_event):
                continue
            before = list(integers(modes))
            gates = list(integers(pwm))
            fmu.enterEventMode()
            info = update()
            assert not info[0]  # one call settles every mode
            fmu.enterContinuousTimeMode()
            changed = list(integers(modes)) != before
            assert bool(info[3]) == changed, f"t = {time}: modes changed {changed}"
            edges += list(integers(pwm)) != gates
            if info[3]:
                solver.reset(time)
                restarts += 1
        (speed,) = (fmu.getFloat64 if v3 else fmu.getReal)([vr["shaft.speed"]])
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return speed, edges, restarts


@pytest.mark.parametrize("version", ["2", "3"])
def test_fake_importer_restarts_at_every_pwm_edge(rig, fmu_builds, version: str) -> None:
    """Driven as fmusim drives it, the rig FMU flags every PWM edge; restarted there,
    CVODE ends where the in-process engine does."""
    span = 0.05
    path = rig[version]
    speed, edges, restarts = _fake_importer(path, fmu_builds.unzipped(path), span)
    # Two edges per PWM period at u = 0.3 (0 < D < 1), a flag at each.
    assert edges >= 2 * math.floor(span * F_PWM) - 1
    assert restarts >= edges
    reference = _in_process_speed(span)
    assert speed == pytest.approx(reference, rel=1e-4)


def _fmusim(binary: str, path: Path, out: Path, interface: str, names: list[str], start):
    """Runs fmusim at its default solver tolerance; the last row of ``names``."""
    command = [binary, "--interface-type", interface, "--solver", "cvode"]
    command += ["--stop-time", str(SPAN), "--output-file", str(out)]
    for name, value in start.items():
        command += ["--start-value", name, str(value)]
    for name in names:
        command += ["--output-variable", name]
    run = subprocess.run([*command, str(path)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["time"]) == pytest.approx(SPAN, abs=1e-12)
    return {n: float(rows[-1][n]) for n in names}


@pytest.fixture(scope="module")
def fmusim() -> str:
    """The fmusim binary named by COSIM_FMUSIM (built from Reference-FMUs v0.0.39)."""
    binary = os.environ.get("COSIM_FMUSIM")
    if not binary:
        pytest.skip("COSIM_FMUSIM is not set (path of a Reference-FMUs fmusim binary)")
    if not os.access(binary, os.X_OK):
        pytest.skip(f"COSIM_FMUSIM = {binary!r} is not an executable file")
    return binary


@pytest.mark.parametrize("version", ["2", "3"])
def test_fmusim_model_exchange_ends_at_the_in_process_speed(
    rig, fmusim, tmp_path, version: str
) -> None:
    """Stock fmusim, CVODE at its default tolerance, 0.3 s at 490.2 Hz and u = 0.3: the
    rig FMU's speed ends within 1e-3 of the in-process engine's."""
    out = _fmusim(fmusim, rig[version], tmp_path / "me.csv", "me", ["shaft.speed"], {"u": U})
    reference = _in_process_speed(SPAN)
    assert out["shaft.speed"] == pytest.approx(reference, rel=1e-3)


def test_fmusim_damper_module_regenerates_what_co_simulation_does(rig, fmusim, tmp_path) -> None:
    """The damper module at a held 18 rad/s: fmusim's Model Exchange E_rege after 0.3 s
    is within 1e-3 of the FMU's exact Co-Simulation run."""
    start = {"shaft_speed": 18.0, "u": U}
    out = _fmusim(fmusim, rig["damper"], tmp_path / "me.csv", "me", ["E_rege"], start)
    exact = simulate_fmu(
        str(rig["damper"]),
        fmi_type="CoSimulation",
        stop_time=SPAN,
        output_interval=1.0 / F_PWM,
        start_values=start,
        output=["E_rege"],
    )
    assert exact["E_rege"][-1] > 0.0
    assert out["E_rege"] == pytest.approx(exact["E_rege"][-1], rel=1e-3)


@pytest.mark.parametrize("version", ["2", "3"])
def test_an_importer_late_at_a_time_event_is_told(rig, fmu_session, version: str) -> None:
    """Entering Event Mode after nextEventTime (as fmusim does when an output point lies
    within its 1e-5 s time resolution of a PWM edge) switches the gates late: the FMU
    warns at the first such event and counts them at fmi*Terminate; entering on time
    stays silent."""
    with fmu_session(rig[version], "ModelExchange") as s:
        s.set(u=U)
        s.initialize()
        fmu = s.fmu
        update = fmu.updateDiscreteStates if s.v3 else fmu.newDiscreteStates
        info = update()
        for lateness in (0.0, 1e-6, 2e-6):
            fmu.enterContinuousTimeMode()
            assert info[4]
            fmu.setTime(info[5] + lateness)
            fmu.enterEventMode()
            info = update()
            assert s.logged("late") == (lateness > 0.0)
        assert sum("late" in m for m in s.log) == 1  # one warning, not one per event
        fmu.terminate()
        assert s.logged("2 time events were handled late, by up to 2e-06 s")
