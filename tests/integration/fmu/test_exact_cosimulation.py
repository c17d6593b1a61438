"""The exported rig FMU's Co-Simulation step propagates exactly between events.

Three importers (fmpy, libcosim through libcosimpy, ecos through ecospy) step the same
FMU at communication steps of 1 ms and 2.04 ms (not a multiple of the PWM period), with
whatever tolerance they pass; the regenerated energy, the states at the end and the
ledger must agree with the in-process exact engine (an independent implementation of
the same closed form, from cosim.compiled's MNA matrices) to 1e-9.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

F_PWM = 20e3
SPAN = 0.204  # [s]: 204 steps of 1 ms, 100 of 2.04 ms
STEPS = (1e-3, 2.04e-3)  # communication steps [s]
SPEED0 = 18.0  # [rad/s]
U = 0.3
# FMU output -> in-process signal, compared at the end of the run.
STATES = {"q_dot": "shaft.speed", "driver.current": "driver.i", "damper.current": "damper.i"}
REL = 1e-9
START = {"shaft.speed": SPEED0, "u": U}
NAMES = ["E_rege", *STATES]


@pytest.fixture(scope="module")
def rig_fmus(fmu_builds) -> dict[str, Path]:
    """The switched test rig as FMI 2.0 and 3.0 FMUs (ME + CS)."""
    return {v: fmu_builds.system("test_rig", f_pwm=F_PWM, fmi=v) for v in "23"}


@pytest.fixture(scope="module")
def reference(rig_switched_run):
    """The in-process exact engine over the same span, from the same start."""
    return rig_switched_run(SPAN, F_PWM, U, SPEED0)


def fmpy_run(path: Path, step: float, rtol: float | None, u: float = U, span: float = SPAN):
    return simulate_fmu(
        str(path),
        fmi_type="CoSimulation",
        stop_time=span,
        output_interval=step,
        relative_tolerance=rtol,
        start_values={**START, "u": u},
        output=["E_rege", "E_in", "ledger.residual", *STATES],
    )


def assert_matches(got: dict[str, float], ref, what: str) -> None:
    assert got["E_rege"] == pytest.approx(ref.ledger.E_rege, rel=REL), what
    for ours, theirs in STATES.items():
        scale = np.max(np.abs(ref[theirs]))  # currents pass through zero every period
        assert abs(got[ours] - ref[theirs][-1]) <= REL * scale, (what, ours)


@pytest.mark.parametrize("step", STEPS)
def test_fmpy_equals_the_engine_whatever_the_tolerance(rig_fmus, reference, step) -> None:
    """A loose and a tight tolerance give the same run, equal to the in-process one."""
    runs = {rtol: fmpy_run(rig_fmus["2"], step, rtol) for rtol in (1e-3, 1e-10)}
    assert runs[1e-3]["time"][-1] == pytest.approx(SPAN)
    for rtol, r in runs.items():
        assert_matches({n: r[n][-1] for n in r.dtype.names}, reference, f"fmpy rtol {rtol}")
    assert runs[1e-3]["E_rege"][-1] == runs[1e-10]["E_rege"][-1]


@pytest.mark.parametrize("step", STEPS)
def test_libcosim_equals_the_engine(rig_fmus, reference, libcosim_run, step) -> None:
    got = libcosim_run(rig_fmus["2"], step, SPAN, START, NAMES)
    assert_matches(got, reference, "libcosim")


@pytest.mark.parametrize("step", STEPS)
def test_ecos_equals_the_engine(rig_fmus, reference, ecos_run, step) -> None:
    assert_matches(ecos_run(rig_fmus["3"], step, SPAN, START, NAMES), reference, "ecos")


def test_fmi3_fmu_in_fmpy_equals_the_fmi2_fmu(rig_fmus) -> None:
    """Same runtime behind both FMI layers: the same numbers."""
    a, b = (fmpy_run(rig_fmus[v], 2.04e-3, None) for v in "23")
    assert a["E_rege"][-1] == pytest.approx(b["E_rege"][-1], rel=1e-12)


def test_ledger_closes_at_u_one_half(rig_fmus) -> None:
    """Energy in = regenerated + lost + stored change, to 1e-9 of the energy moved."""
    r = fmpy_run(rig_fmus["2"], 1e-3, 1e-4, u=0.5, span=0.2)
    moved = abs(r["E_in"][-1])
    assert moved > 0.0
    assert np.max(np.abs(r["ledger.residual"])) <= 1e-9 * moved
