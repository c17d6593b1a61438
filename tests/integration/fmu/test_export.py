"""FMUs exported from cosim systems (cosim.fmu.export), checked against physics and the
in-process engines.

Spans are kept short (2 ms of switched simulation) while the Python switched engine is
slow; the FMUs are built once per run (`fmu_builds`).
"""

from __future__ import annotations

import re
import subprocess
import zipfile
from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest
from cosim.fmu import compile_binary
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from cosim.simulation import simulate

SYSTEMS = ("test_rig", "pendulum_ideal_via", "maccepa_vd")
FIDELITIES = ("switched", "averaged")
VERSIONS = ("2", "3")
F_PWM = 20e3
PERIOD = 1.0 / F_PWM
SPAN = 2e-3
RIG_START = {"shaft.speed": 18.0, "u": 0.3}


@pytest.fixture(scope="module")
def fmus(fmu_builds) -> dict[tuple[str, str, str], Path]:
    """Whole-system FMUs (ME + CS): keys (system, fidelity, FMI version)."""
    keys = [(n, f, v) for n in SYSTEMS for f in FIDELITIES for v in VERSIONS]
    requests = [
        {"name": n, "fidelity": f, "fmi": v, "f_pwm": F_PWM if n == "test_rig" else None}
        for n, f, v in keys
    ]
    return dict(zip(keys, fmu_builds.many(requests), strict=True))


@pytest.fixture(scope="module")
def damper_fmu(fmu_builds) -> Path:
    return fmu_builds.system("test_rig", f_pwm=F_PWM, kind="damper")


@pytest.fixture(scope="module")
def rig_switched(rig_switched_run):
    """The in-process switched test rig at 20 kHz, u = 0.3, from 18 rad/s."""
    return rig_switched_run(SPAN, F_PWM, RIG_START["u"], RIG_START["shaft.speed"])


# ---- packaging and standard conformance -----------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("fidelity", FIDELITIES)
@pytest.mark.parametrize("name", SYSTEMS)
def test_fmpy_validates_and_simulates(fmus, name, fidelity, version) -> None:
    path = fmus[(name, fidelity, version)]
    assert validate_fmu(str(path)) == []
    md = read_model_description(path)
    names = {v.name for v in md.modelVariables}
    for wanted in ("q", "q_dot", "damper.torque", "P_rege", "E_rege", "E_loss", "ledger.residual"):
        assert wanted in names
    for v in md.modelVariables:
        assert v.causality and v.variability and v.description
    # The rig starts turning (from rest it is held by friction first: test_stick.py).
    start = RIG_START if name == "test_rig" else {}
    for kind in ("ModelExchange", "CoSimulation"):
        r = simulate_fmu(
            str(path),
            fmi_type=kind,
            stop_time=SPAN,
            output_interval=1e-4,
            relative_tolerance=1e-8,
            start_values=start,
        )
        # Energy balance: the residual is far below the energy that went through.
        scale = max(abs(r["E_in"][-1]), abs(r["E_loss"][-1]), abs(r["E_stored"][-1]), 1e-9)
        assert abs(r["ledger.residual"][-1]) < 1e-3 * scale + 1e-12


def test_binary_is_self_contained_and_rebuilds(fmus, build_dir: Path) -> None:
    path = fmus[("test_rig", "switched", "2")]
    folder = Path(extract(path, build_dir / "rig_unzipped"))
    binary = folder / "binaries" / "linux64" / "test_rig_system_switched.so"
    dynamic = subprocess.run(["readelf", "-d", str(binary)], capture_output=True, text=True)
    needed = set(re.findall(r"Shared library: \[(.+?)\]", dynamic.stdout))
    assert needed <= {"libc.so.6", "libm.so.6"}, needed
    symbols = subprocess.run(
        ["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True
    )
    exported = set(re.findall(r" T (fmi2\w+)", symbols.stdout))
    header = (folder / "sources" / "fmi2FunctionTypes.h").read_text()
    declared = set(re.findall(r"typedef\s+fmi2Status\s+(fmi2\w+)TYPE", header))
    declared |= set(re.findall(r"typedef\s+\w+\*?\s+(fmi2\w+)TYPE", header))
    assert declared and declared <= exported, declared - exported
    with zipfile.ZipFile(fmus[("test_rig", "switched", "3")]) as zf:
        assert "sources/buildDescription.xml" in zf.namelist()
    # Rebuild from sources/ and check it computes the same.
    before = simulate_fmu(
        str(path), fmi_type="CoSimulation", stop_time=5e-4, start_values=RIG_START
    )
    compile_binary(folder / "sources", binary)
    after = simulate_fmu(
        str(folder), fmi_type="CoSimulation", stop_time=5e-4, start_values=RIG_START
    )
    assert np.array_equal(before["E_rege"], after["E_rege"])


# ---- agreement with the in-process engines ----------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
def test_switched_rig_matches_the_python_engine(
    fmus, rig_switched, kind, version, cycle_means
) -> None:
    n = int(round(SPAN / PERIOD))
    r = simulate_fmu(
        str(fmus[("test_rig", "switched", version)]),
        fmi_type=kind,
        stop_time=SPAN,
        output_interval=PERIOD / 100,
        relative_tolerance=1e-9,
        start_values=RIG_START,
        output=["q_dot", "damper.current", "E_rege"],
    )
    for ours, theirs in (("damper.current", "damper.i"), ("q_dot", "shaft.speed")):
        _, ref = rig_switched.cycle_average(theirs)
        got = cycle_means(r, ours, PERIOD, n)
        scale = np.max(np.abs(ref))
        assert np.max(np.abs(got - ref[:n])) < 0.01 * scale, ours
    # P_rege per period from the integrated energy (exact, unlike sampling its jumps).
    t = r["time"]
    ends = [r["E_rege"][np.nonzero(np.abs(t - k * PERIOD) < 1e-12)[0][-1]] for k in range(n + 1)]
    got = np.diff(ends) / PERIOD
    _, ref = rig_switched.cycle_average("p_rege")
    assert np.max(np.abs(got - ref[:n])) < 0.01 * np.max(np.abs(ref))


def test_switched_energy_matches_the_python_ledger(fmus, rig_switched) -> None:
    r = simulate_fmu(
        str(fmus[("test_rig", "switched", "2")]),
        fmi_type="CoSimulation",
        stop_time=SPAN,
        relative_tolerance=1e-9,
        start_values=RIG_START,
        output=["E_rege"],
    )
    assert r["E_rege"][-1] == pytest.approx(rig_switched.ledger.E_rege, rel=1e-3)


@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
def test_averaged_rig_matches_the_python_engine(fmus, kind) -> None:
    t_end = 0.3
    ref = simulate(paper.test_rig(f_pwm=F_PWM), u=0.3, t_span=(0.0, t_end), fidelity="averaged")
    r = simulate_fmu(
        str(fmus[("test_rig", "averaged", "2")]),
        fmi_type=kind,
        stop_time=t_end,
        output_interval=1e-2,
        relative_tolerance=1e-10,
        start_values={"u": 0.3},
        output=["q_dot", "damper.current", "P_rege", "E_rege"],
    )
    for ours, theirs in (
        ("q_dot", "shaft.speed"),
        ("damper.current", "damper.i"),
        ("P_rege", "p_rege"),
    ):
        expected = np.interp(r["time"], ref.t, ref[theirs])
        scale = np.max(np.abs(expected))
        assert np.max(np.abs(r[ours] - expected)) < 1e-4 * scale, ours
    assert r["E_rege"][-1] == pytest.approx(ref.ledger.E_rege, rel=1e-4)


# ---- other importers ---------------------------------------------------------------------------


def fmpy_e_rege(path: Path) -> float:
    """E_rege [J] at the end of fmpy's run: the importers below leave the tolerance
    undefined, the runtime then uses 1e-9."""
    r = simulate_fmu(
        str(path),
        fmi_type="CoSimulation",
        stop_time=SPAN,
        relative_tolerance=1e-9,
        start_values=RIG_START,
    )
    return r["E_rege"][-1]


def test_libcosimpy_steps_the_fmi2_cs_fmu(fmus, libcosim_run) -> None:
    path = fmus[("test_rig", "switched", "2")]
    got = libcosim_run(path, PERIOD, SPAN, RIG_START, ["E_rege"])
    assert got["E_rege"] == pytest.approx(fmpy_e_rege(path), rel=1e-3)


def test_ecospy_runs_the_fmi3_cs_fmu(fmus, ecos_run) -> None:
    path = fmus[("test_rig", "switched", "3")]
    got = ecos_run(path, PERIOD, SPAN, RIG_START, ["E_rege"])
    assert got["E_rege"] == pytest.approx(fmpy_e_rege(path), rel=1e-3)


# ---- the damper module in a co-simulation loop ------------------------------------------------


def test_damper_fmu_cosimulated_with_the_rig_shafts(damper_fmu, fmu_session, rig_switched) -> None:
    """Driver motor and shafts in Python, the damper as an FMU: the rig within 2 %."""
    assert validate_fmu(str(damper_fmu)) == []
    damper = fmu_session(damper_fmu)
    rig = paper.test_rig(f_pwm=F_PWM)
    v = {name: rig.value(name) for name in rig.parameters}
    R, L, k, n = (
        v[f"driver.{q}"] for q in ("resistance", "inductance", "torque_constant", "gear_ratio")
    )
    eta, tau_c = v["driver.gear_efficiency"], v["driver.coulomb_friction"]
    supply = v["supply.voltage"]
    damper.set(u=0.3, shaft_speed=18.0)
    damper.initialize(1e-9)
    inertia = n**2 * v["driver.rotor_inertia"] + damper.get("reflected_inertia")[0]
    w, i = 18.0, 0.0
    h = PERIOD / 20
    sub = 10
    currents = []
    for _ in range(int(round(SPAN / h))):
        damper.set(shaft_speed=w)
        damper.step(h)
        tau_d, i_d = damper.get("torque", "damper.current")
        currents.append(i_d)
        for _ in range(sub):  # driver R-L and the shaft, held damper torque (explicit midpoint)
            dt = h / sub

            def f(i_, w_, tau_d=tau_d):
                di = (supply - R * i_ - k * n * w_) / L
                dw = (eta * n * k * i_ - n * tau_c * np.sign(w_) + tau_d) / inertia
                return di, dw

            k1 = f(i, w)
            k2 = f(i + 0.5 * dt * k1[0], w + 0.5 * dt * k1[1])
            i, w = i + dt * k2[0], w + dt * k2[1]
    e_rege, residual, e_in = damper.get("E_rege", "ledger.residual", "E_in")
    damper.fmu.terminate()
    damper.free()
    speed = rig_switched["shaft.speed"]
    # The speed change integrates driver torque minus damper torque over the span.
    assert (w - 18.0) == pytest.approx(speed[-1] - 18.0, rel=0.02)
    assert e_rege == pytest.approx(rig_switched.ledger.E_rege, rel=0.02)
    assert abs(residual) < 1e-4 * e_in
    assert np.mean(currents) < 0.0  # generating: the current leaves the motor's + terminal


# ---- instances, state, errors -------------------------------------------------------------------


def test_two_instances_reset_and_state_round_trips(fmus, fmu_session) -> None:
    path = fmus[("test_rig", "switched", "2")]
    with fmu_session(path) as a, fmu_session(path) as b:
        a.set(**RIG_START)
        b.set(**{**RIG_START, "u": 0.8})
        a.initialize(1e-9)
        b.initialize(1e-9)
        for _ in range(10):
            a.step(PERIOD)
            b.step(PERIOD)
        ea, eb = a.get("E_rege")[0], b.get("E_rege")[0]
        assert ea != pytest.approx(eb, rel=1e-2)  # independent instances
        state = a.fmu.getFMUstate()
        serialized = a.fmu.serializeFMUstate(state)
        t_state = a.time
        for _ in range(10):
            a.step(PERIOD)
        first = a.get("E_rege", "q_dot", "damper.current")
        a.fmu.setFMUstate(state)
        a.time = t_state
        for _ in range(10):
            a.step(PERIOD)
        assert a.get("E_rege", "q_dot", "damper.current") == first
        restored = a.fmu.deSerializeFMUstate(serialized)
        a.fmu.setFMUstate(restored)
        a.time = t_state
        for _ in range(10):
            a.step(PERIOD)
        assert a.get("E_rege", "q_dot", "damper.current") == first
        a.fmu.freeFMUstate(state)
        a.fmu.freeFMUstate(restored)
        a.fmu.reset()
        a.set(**RIG_START)
        a.initialize(1e-9)
        for _ in range(10):
            a.step(PERIOD)
        assert a.get("E_rege")[0] == ea


def test_out_of_range_parameter_is_refused_with_its_name(fmus, fmu_session) -> None:
    with fmu_session(fmus[("test_rig", "switched", "2")]) as s:
        with pytest.raises(FMICallException):
            s.set(**{"load.resistance": -1.0})
        assert any("load.resistance" in m and "accepted" in m for m in s.log), s.log
        # Refused: the value is unchanged and the instance still works.
        assert s.get("load.resistance") == [25.0]


def test_tunable_load_resistance_between_steps(fmus, fmu_session) -> None:
    """R_l is tunable: a step change mid-run keeps the energy ledger balanced; the
    inductance is fixed and refused after initialization."""
    path = fmus[("test_rig", "switched", "2")]
    md = read_model_description(path)
    variability = {v.name: v.variability for v in md.modelVariables}
    assert variability["load.resistance"] == "tunable"
    assert variability["damper.inductance"] == "fixed"
    with fmu_session(path) as a, fmu_session(path) as b:
        for s in (a, b):
            s.set(**RIG_START)
            s.initialize(1e-9)
            for _ in range(20):
                s.step(PERIOD)
        a.set(**{"load.resistance": 50.0})
        with pytest.raises(FMICallException):
            a.set(**{"damper.inductance": 2e-3})
        for _ in range(20):
            a.step(PERIOD)
            b.step(PERIOD)
        e_a, residual, e_in = a.get("E_rege", "ledger.residual", "E_in")
        e_b = b.get("E_rege")[0]
        assert abs(e_a - e_b) > 0.01 * e_b  # the change acts
        assert abs(residual) < 1e-5 * abs(e_in)
        assert a.get("load.resistance")[0] == 50.0


def test_cli_exports_and_refuses_bad_input(tmp_path: Path, capsys) -> None:
    import json

    from cosim.cli import main

    target = tmp_path / "rig.fmu"
    argv = ["export-fmu", "test_rig", "--fidelity", "averaged", "--fmi", "3", "-o", str(target)]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fmu"] == str(target) and out["bytes"] == target.stat().st_size
    assert validate_fmu(str(target)) == []
    assert main(["export-fmu", "test_rig", "--fmi", "4", "-o", str(target)]) == 2
    assert "fmi = '4'" in capsys.readouterr().err
    bad = ["export-fmu", "test_rig", "--param", "load.resistance=-1", "-o", str(target)]
    assert main(bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "load.resistance" in err[0] and "accepted" in err[0]


@pytest.mark.parametrize("fidelity", FIDELITIES)
def test_pendulum_damper_module_gives_the_paper_damping(fmu_builds, fidelity) -> None:
    """Closed form (paper): with u_r = 1 - alpha the hybrid map gives d(u) = d3 u, with
    d3 = n^2 k^2 / R_m = 50 N.m.s/rad for the pendulum's damper. The averaged module
    reproduces it for every u; the switched one where no gate is modulated (u = u_r
    and u = 1). Torque from the shaft energy over the last 20 samples: tau = -dE_in / (w dt)."""
    system = paper.pendulum_ideal_via()
    d3 = system.value("damper.gear_ratio") ** 2 * system.value("damper.torque_constant") ** 2
    d3 /= system.value("damper.resistance")
    path = fmu_builds.system("pendulum_ideal_via", kind="damper", fidelity=fidelity)
    w = 10.0
    commands = (0.2, 0.5, 0.9, 1.0) if fidelity == "averaged" else (0.5, 1.0)
    for u in commands:
        r = simulate_fmu(
            str(path),
            fmi_type="CoSimulation",
            stop_time=3e-3,
            output_interval=5e-5,
            relative_tolerance=1e-8,
            start_values={"shaft_speed": w, "u": u},
            output=["E_in", "torque"],
        )
        tau = -(r["E_in"][-1] - r["E_in"][-21]) / (w * 20 * 5e-5)
        assert tau == pytest.approx(-d3 * u * w, rel=5e-3), u
        assert r["torque"][-1] == pytest.approx(tau, rel=5e-3)


@pytest.mark.parametrize(
    ("name", "inputs"),
    [("pendulum_ideal_via", {"u1": 1.0}), ("maccepa_vd", {"u1": 1.0, "tau_ext": 0.5})],
)
def test_switched_link_systems_match_the_python_engine(fmus, name, inputs) -> None:
    """The pendulum and the MACCEPA-VD (nonlinear spring, a direction reversal) from rest."""
    ref = simulate(paper.SYSTEMS[name](), inputs=inputs, t_span=(0.0, SPAN), fidelity="switched")
    r = simulate_fmu(
        str(fmus[(name, "switched", "2")]),
        fmi_type="CoSimulation",
        stop_time=SPAN,
        relative_tolerance=1e-9,
        start_values=inputs,
        output=["q", "q_dot", "E_rege"],
    )
    assert r["q_dot"][-1] == pytest.approx(ref["link.q_dot"][-1], rel=1e-3)
    assert r["q"][-1] == pytest.approx(ref["link.q"][-1], rel=1e-3)
    assert r["E_rege"][-1] == pytest.approx(ref.ledger.E_rege, rel=1e-2)
