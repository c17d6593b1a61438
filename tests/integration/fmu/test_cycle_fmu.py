"""The cycle FMU equals the in-process cycle run (issue 19, item 6).

The test rig at 490.2 Hz (FMI 2.0) and 20 kHz (FMI 3.0), both interfaces, through the
demo's command step u 0.2 -> 0.8 at 0.05 s from rest: the regenerated, supplied and lost
energies and the shaft speed must equal the in-process cycle run's to 1e-6 relative. The
in-process run uses the same system object as the export, so it reads the same tables
(the FMU's cover its export's speed range; a run of another reach would select tables of
another size, equal only to their interpolation error). The FMU is a smooth slow model:
fmpy's Model Exchange run meets no time event; a speed beyond its tables is marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim.fmu import export
from cosim.models import paper
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Model
from fmpy.validation import validate_fmu
from scipy.interpolate import CubicSpline

from cosim.compiled import compile_system
from cosim.engines.cycle import cycle_model
from cosim.simulation import simulate

T_END = 0.1  # the span [s]
#: The command step [s], on a PWM period start: the cycle model, as the switched
#: engine, latches a command at the next period start (`cycle_run.latched`).
T_STEPS = {490.2: 25 / 490.2, 20e3: 0.05}
ENERGIES = ("E_rege", "E_in", "E_loss")
CASES = {490.2: "2", 20e3: "3"}


@pytest.fixture(scope="module")
def cycle_fmus(tmp_path_factory: pytest.TempPathFactory):
    """``{f_pwm: (system, fmu path, in-process result)}``."""
    folder = Path(tmp_path_factory.mktemp("cycle_fmu"))
    out = {}
    for f_pwm, fmi in CASES.items():
        rig = paper.test_rig(f_pwm=f_pwm)
        path = export(rig, folder / f"rig_{int(f_pwm)}.fmu", fidelity="cycle", fmi=fmi)
        ref = simulate(
            rig,
            u=[0.2, 0.8],
            control_rate=1.0 / T_STEPS[f_pwm],
            t_span=(0.0, T_END),
            fidelity="cycle",
            rtol=1e-11,
            atol=1e-12,
        )
        out[f_pwm] = (rig, path, ref)
    return out


def _run(path, fmi_type: str, t_step: float = T_STEPS[20e3], **kw):
    step = np.array(
        [(0.0, 0.2), (t_step, 0.2), (t_step, 0.8), (T_END, 0.8)],
        dtype=[("time", float), ("u", float)],
    )
    return simulate_fmu(
        str(path),
        fmi_type=fmi_type,
        stop_time=T_END,
        output_interval=2.5e-4,
        input=step,
        relative_tolerance=1e-10,
        start_values={"u": 0.2},
        output=["q_dot", *ENERGIES, "cycle.out_of_table", "cycle.speed_ripple"],
        **kw,
    )


@pytest.mark.parametrize("fmi_type", ["ModelExchange", "CoSimulation"])
@pytest.mark.parametrize("f_pwm", list(CASES))
def test_cycle_fmu_equals_the_in_process_run(cycle_fmus, f_pwm, fmi_type) -> None:
    rig, path, ref = cycle_fmus[f_pwm]
    r = _run(path, fmi_type, T_STEPS[f_pwm])
    ledger = ref.ledger
    want = {
        "E_rege": ledger.E_rege,
        "E_in": sum(ledger.inputs.values()),
        "E_loss": sum(ledger.dissipated.values()),
    }
    for name in ENERGIES:
        assert r[name][-1] == pytest.approx(want[name], rel=1e-6), name
    # The speed on the reference's rows: the FMU's rows interpolated within each smooth
    # piece (the command step is a kink).
    w_ref = np.asarray(ref["shaft.speed"])
    scale = np.max(np.abs(w_ref))
    t = r["time"]
    for lo, hi in ((0.0, T_STEPS[f_pwm]), (T_STEPS[f_pwm], T_END)):
        rows = (t >= lo) & (t <= hi)
        keep = np.concatenate([[True], np.diff(t[rows]) > 0])  # an event row repeats a time
        spline = CubicSpline(t[rows][keep], r["q_dot"][rows][keep])
        sel = (ref.t >= lo + 1e-3) & (ref.t <= hi - 1e-3)
        assert np.max(np.abs(spline(ref.t[sel]) - w_ref[sel])) < 1e-6 * scale
    assert np.all(r["cycle.out_of_table"] == 0.0)
    ripple = np.asarray(ref["cycle.ripple"])[-1] / compile_system(rig).inertia
    assert r["cycle.speed_ripple"][-1] == pytest.approx(ripple, rel=1e-6)


@pytest.mark.parametrize("f_pwm", list(CASES))
def test_cycle_fmu_passes_fmpy_validation(cycle_fmus, f_pwm) -> None:
    _rig, path, _ref = cycle_fmus[f_pwm]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    names = {v.name for v in md.modelVariables}
    assert {"cycle.table_error", "cycle.speed_ripple", "cycle.out_of_table"} <= names


def test_cycle_fmu_has_no_time_events(cycle_fmus) -> None:
    """No next event time is announced after initialization, and at a constant command
    fmpy's Model Exchange result has the output grid's rows only (an event adds rows)."""
    _rig, path, _ref = cycle_fmus[490.2]  # FMI 2.0
    md = read_model_description(str(path))
    fmu = FMU2Model(
        guid=md.guid,
        unzipDirectory=extract(str(path)),
        modelIdentifier=md.modelExchange.modelIdentifier,
        instanceName="events",
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    # fmpy: (newDiscreteStatesNeeded, terminateSimulation, nominalsOfContinuousStatesChanged,
    # valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime)
    info = fmu.newDiscreteStates()
    assert not info[4]
    fmu.terminate()
    fmu.freeInstance()
    r = simulate_fmu(
        str(path),
        fmi_type="ModelExchange",
        stop_time=0.2,
        output_interval=1e-3,
        start_values={"u": 0.3, "shaft.speed": 18.0},
        output=["q_dot"],
        record_events=True,
    )
    assert len(r) == 201
    assert len(np.unique(r["time"])) == len(r)


def test_cycle_fmu_marks_a_speed_beyond_its_tables(cycle_fmus) -> None:
    rig, path, _ref = cycle_fmus[490.2]
    top = float(np.max(np.abs(cycle_model(rig).tables[1].axes[0].nodes)))
    r = simulate_fmu(
        str(path),
        fmi_type="CoSimulation",
        stop_time=0.3,
        output_interval=1e-3,
        start_values={"u": 0.3, "shaft.speed": 1.5 * top},
        output=["q_dot", "cycle.out_of_table"],
    )
    beyond = np.abs(r["q_dot"]) > top
    assert beyond[0] and not beyond[-1]  # starts beyond the tables, settles inside
    assert np.array_equal(r["cycle.out_of_table"] == 1.0, beyond)


def test_cycle_fmu_refuses_another_circuit(cycle_fmus) -> None:
    """The tables are the export's circuit's: another load resistance is refused."""
    rig, path, _ref = cycle_fmus[490.2]
    value = rig.parameters["load.resistance"].value
    with pytest.raises(Exception, match="status 3"):
        simulate_fmu(str(path), stop_time=0.01, start_values={"load.resistance": 2.0 * value})
