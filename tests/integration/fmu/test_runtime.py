"""The FMU runtime (fmu/runtime) proven on two small hand-made models.

(a) ``rl_pwm``: an RL circuit driven by a PWM voltage (time events at the edges, duty a
    held input latched at each period start); the inductor current at the end of each
    period is compared with the closed-form solution.
(b) ``rectifier``: a half-wave rectifier with a series RL load; the diode (off/on) is a
    switch commuted by two transitions (state events with hysteresis); the current is
    compared with the piecewise analytic solution, switching instants found by root
    finding on the closed forms.

Both are built through ``cosim.fmu.generate`` from sympy, as FMI 2.0 and 3.0 FMUs with
Model Exchange and Co-Simulation, and exercised through fmpy (and libcosimpy if
installed).
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from cosim.fmu import (
    Output,
    Parameter,
    State,
    Switch,
    SwitchedModelSpec,
    Transition,
    compile_binary,
)
from cosim.fmu.build import RUNTIME_DIR
from cosim.fmu.examples import RL_PWM, rl_pwm_current, rl_pwm_spec
from cosim.fmu.generate import generate_model_c
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from scipy.optimize import brentq

from cosim.codegen import c_expression

VERSIONS = ("2.0", "3.0")

# ---- model (a): RL circuit with PWM voltage ---------------------------------------------

RL = RL_PWM


def rl_spec() -> SwitchedModelSpec:
    return rl_pwm_spec()


def rl_period_ends(duties: list[float], R: float = RL["R"], i0: float = 0.0) -> np.ndarray:
    """Closed-form inductor current at the end of each period for the given duties."""
    ends = [k * RL["T"] for k in range(len(duties) + 1)]
    return np.array([rl_pwm_current(t, duties, R=R, i0=i0) for t in ends])


# ---- model (b): half-wave rectifier ---------------------------------------------------

RECT = {"Vm": 10.0, "f": 50.0, "R": 10.0, "L": 0.05, "Ron": 0.05, "Roff": 1e3, "Vf": 0.7}


def rectifier_spec() -> SwitchedModelSpec:
    i, Vm, f, R, L, Ron, Roff, Vf, m, t = sp.symbols("i Vm f R L Ron Roff Vf m t")
    vs = Vm * sp.sin(2 * sp.pi * f * t)
    positive = {"lower": 0.0, "lower_open": True}
    return SwitchedModelSpec(
        name="rectifier",
        description="Half-wave diode rectifier with RL load",
        states=[State(i, 0.0, "A", "load current", nominal=0.1)],
        derivatives={
            ("off",): [(vs - (R + Roff) * i) / L],
            ("on",): [(vs - Vf - (R + Ron) * i) / L],
        },
        parameters=[
            Parameter(Vm, RECT["Vm"], "V", "source amplitude"),
            Parameter(f, RECT["f"], "Hz", "source frequency", **positive),
            Parameter(R, RECT["R"], "Ohm", "load resistance", **positive),
            Parameter(L, RECT["L"], "H", "load inductance", **positive),
            Parameter(Ron, RECT["Ron"], "Ohm", "diode on resistance", lower=0.0),
            Parameter(Roff, RECT["Roff"], "Ohm", "diode off resistance", **positive),
            Parameter(Vf, RECT["Vf"], "V", "diode threshold", lower=0.0),
        ],
        outputs=[
            Output("current", i, "A"),
            Output("v_diode", {("off",): Roff * i, ("on",): Vf + Ron * i}, "V"),
            Output("conducting", m, "1"),
        ],
        switches=[Switch("D", m, ("off", "on"))],
        transitions=[
            Transition("D", "off", "on", Vf - Roff * i, nominal=1.0),
            Transition("D", "on", "off", i, nominal=0.1),
        ],
        time=t,
    )


def _rect_segment(mode: int, t0: float, i0: float, t: np.ndarray | float) -> np.ndarray:
    p = RECT
    w = 2 * math.pi * p["f"]
    rm = p["R"] + (p["Ron"] if mode else p["Roff"])
    e = p["Vf"] if mode else 0.0
    z = math.hypot(rm, w * p["L"])
    phi = math.atan2(w * p["L"], rm)

    def particular(s: np.ndarray | float) -> np.ndarray:
        return p["Vm"] / z * np.sin(w * np.asarray(s) - phi) - e / rm

    return particular(t) + (i0 - particular(t0)) * np.exp(-(np.asarray(t) - t0) * rm / p["L"])


def rectifier_reference(t_end: float) -> list[tuple[float, int, float]]:
    """Segments ``(t_start, mode, i_start)`` of the analytic solution up to ``t_end``."""
    segments = [(0.0, 0, 0.0)]
    while True:
        t0, mode, i0 = segments[-1]
        if mode == 0:

            def guard(s: float | np.ndarray, t0: float = t0, i0: float = i0) -> np.ndarray:
                return RECT["Vf"] - RECT["Roff"] * _rect_segment(0, t0, i0, s)
        else:

            def guard(s: float | np.ndarray, t0: float = t0, i0: float = i0) -> np.ndarray:
                return _rect_segment(1, t0, i0, s)

        grid = np.arange(t0 + 1e-7, t_end, 1e-5)
        negative = np.nonzero(guard(grid) < 0)[0]
        if len(negative) == 0:
            return segments
        k = negative[0]
        lo = grid[k - 1] if k > 0 else t0 + 1e-9
        ts = brentq(lambda s: float(guard(s)), lo, grid[k], xtol=1e-15, rtol=1e-15)
        segments.append((ts, 1 - mode, float(_rect_segment(mode, t0, i0, ts))))


def rectifier_current(segments: list[tuple[float, int, float]], times: np.ndarray) -> np.ndarray:
    out = np.empty(len(times))
    starts = np.array([s[0] for s in segments])
    for n, s in enumerate(times):
        k = int(np.searchsorted(starts, s, side="right")) - 1
        t0, mode, i0 = segments[k]
        out[n] = _rect_segment(mode, t0, i0, s)
    return out


def chatter_spec() -> SwitchedModelSpec:
    x, m = sp.symbols("x m")
    return SwitchedModelSpec(
        name="chatter",
        states=[State(x, 0.0)],
        derivatives=[-x],
        outputs=[Output("y", x)],
        switches=[Switch("s", m)],
        transitions=[
            Transition("s", 0, 1, sp.Integer(-1)),
            Transition("s", 1, 0, sp.Integer(-1)),
        ],
    )


# ---- fixtures ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fmus(fmu_builds) -> dict[tuple[str, str], Path]:
    """FMUs with both interfaces: keys (model, version)."""
    specs = (rl_spec(), rectifier_spec())
    return {(m.name, v): fmu_builds.spec(m, v) for m in specs for v in VERSIONS}


def period_end_samples(result: np.ndarray, name: str, n: int, period: float) -> np.ndarray:
    """Value at t = k * period (last record at that time: the right limit)."""
    t = result["time"]
    out = []
    for k in range(1, n + 1):
        idx = np.nonzero(np.abs(t - k * period) < 1e-12)[0]
        assert len(idx) > 0, f"no sample at t = {k * period}"
        out.append(result[name][idx[-1]])
    return np.array(out)


# ---- generator ---------------------------------------------------------------------------


def test_generated_code_uses_cse_and_contract_symbols() -> None:
    generated = generate_model_c(rectifier_spec())
    # The switching rules are the runtime's (spec_model.h), the file includes them.
    assert '#include "spec_model.h"' in generated.code
    code = generated.code + (RUNTIME_DIR / "spec_model.h").read_text(encoding="utf-8")
    for symbol in (
        "int model_derivatives(",
        "int model_outputs(",
        "int model_event_indicators(",
        "int model_update_modes(",
        "double model_next_time_event(",
        "double model_next_sample_time(",
        "int model_jacobian(",
        "const int model_range_vr[",
        "const ModelVariable model_variables[",
    ):
        assert symbol in code
    assert "static SpecF *const spec_f[2]" in code  # per-configuration derivatives
    assert generated.token in code and generated.token.startswith("{")
    x, y = sp.symbols("x y")
    assert c_expression(sp.pi * x, {x: "x[0]"}).endswith("*x[0]")
    assert "M_PI" not in c_expression(sp.pi * x, {x: "x[0]"})
    with pytest.raises(ValueError, match="unknown or inadmissible symbols"):
        SwitchedModelSpec(name="bad", states=[State(x, 0.0)], derivatives=[y])


# ---- packaging ---------------------------------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("interface", ["me", "cs", "both"])
def test_validate_fmu(fmu_builds, version: str, interface: str) -> None:
    path = fmu_builds.spec(rectifier_spec(), version, interface)
    assert validate_fmu(str(path)) == []
    md = read_model_description(path)
    assert (md.modelExchange is not None) == (interface in ("me", "both"))
    assert (md.coSimulation is not None) == (interface in ("cs", "both"))
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    state = "FMUstate" if version == "2.0" else "FMUState"
    flags = {
        f"canGetAndSet{state}": "true",
        f"canSerialize{state}": "true",
        "providesDirectionalDerivative" + ("" if version == "2.0" else "s"): "true",
        "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
    }
    for tag in ("ModelExchange", "CoSimulation"):
        element = root.find(tag)
        if element is None:
            continue
        for flag, value in flags.items():
            assert element.get(flag) == value, (tag, flag)
    if md.coSimulation is not None:
        assert md.coSimulation.canHandleVariableCommunicationStepSize
    if interface == "me":  # the binary refuses the interface it does not declare
        slave_class = FMU2Slave if version == "2.0" else FMU3Slave
        slave = slave_class(
            guid=md.guid,
            unzipDirectory=str(fmu_builds.unzipped(path)),
            modelIdentifier=md.modelExchange.modelIdentifier,
            instanceName="refused",
        )
        with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
            slave.instantiate()
        slave.freeLibrary()


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_contents_dependencies_and_rebuild(fmus: dict, build_dir: Path, version: str) -> None:
    path = fmus[("rl_pwm", version)]
    folder = "linux64" if version == "2.0" else "x86_64-linux"
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert f"binaries/{folder}/rl_pwm.so" in names
        assert "modelDescription.xml" in names
        prefix = "fmi2" if version == "2.0" else "fmi3"
        for src in ("model.c", "model.h", "instance.c", "solver.c", "timing.c"):
            assert f"sources/{src}" in names
        assert f"sources/{prefix}Functions.c" in names
        assert f"sources/{prefix}Functions.h" in names
        assert ("sources/buildDescription.xml" in names) == (version == "3.0")
        unpacked = build_dir / f"unpacked_{version}"
        zf.extractall(unpacked)
    library = unpacked / "binaries" / folder / "rl_pwm.so"

    # dynamic dependencies: libc and libm only
    if shutil.which("readelf"):
        dynamic = subprocess.run(
            ["readelf", "-d", str(library)], capture_output=True, text=True, check=True
        ).stdout
        needed = {
            line.split("[", 1)[1].rstrip("]") for line in dynamic.splitlines() if "(NEEDED)" in line
        }
        assert needed <= {"libc.so.6", "libm.so.6"}, needed
    if shutil.which("ldd"):
        ldd = subprocess.run(["ldd", str(library)], capture_output=True, text=True).stdout
        for line in ldd.splitlines():
            lib = line.split()[0]
            assert lib.startswith(("linux-vdso", "libc.so", "libm.so", "/lib", "/lib64")), line
            if lib.startswith("/"):
                assert "ld-linux" in lib, line
    if shutil.which("nm"):
        exported = subprocess.run(
            ["nm", "-D", "--defined-only", str(library)], capture_output=True, text=True
        ).stdout.split()
        functions = [s for s in exported if s.startswith(("fmi", "model_", "cosim_"))]
        assert functions and all(s.startswith(prefix) for s in functions)

    # the FMU rebuilds from its own sources
    rebuilt = compile_binary(unpacked / "sources", build_dir / f"rebuilt_{version}.so")
    lib = ctypes.CDLL(str(rebuilt))
    get_version = getattr(lib, f"{prefix}GetVersion")
    get_version.restype = ctypes.c_char_p
    assert get_version().decode() == version


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_rebuilds_the_binary_from_the_sources(
    fmus: dict, build_dir: Path, version: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """fmpy's own source build (SourceFiles / buildDescription.xml) reproduces the FMU."""
    from fmpy.build import build_platform_binary

    venv_bin = Path(sys.executable).parent
    monkeypatch.setenv("PATH", f"{venv_bin}{os.pathsep}{os.environ.get('PATH', '')}")
    if shutil.which("cmake") is None:
        pytest.skip("cmake is needed for fmpy's source build")
    folder = build_dir / f"fmpy_build_{version}"
    extract(fmus[("rl_pwm", version)], folder)
    shutil.rmtree(folder / "binaries")
    cmake_dir = build_dir / f"cmake_{version}"
    cmake_dir.mkdir()
    build_platform_binary(folder.resolve(), cmake_dir)
    result = simulate_fmu(str(folder), stop_time=5 * RL["T"], output_interval=RL["T"])
    expected = rl_period_ends([0.5] * 5)[-1]
    assert result["current"][-1] == pytest.approx(expected, abs=1e-6)


# ---- model (a): PWM-driven RL circuit -----------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize(
    ("kind", "rtol", "tolerance"),
    [("CoSimulation", None, 1e-6), ("ModelExchange", 1e-6, 1e-4)],
)
def test_rl_pwm_matches_closed_form(
    fmus: dict, version: str, kind: str, rtol: float | None, tolerance: float
) -> None:
    """The current at every period end [A]: Co-Simulation to 1e-6, Model Exchange under
    fmpy's CVODE at rtol 1e-6 to 1e-4."""
    n = 20
    result = simulate_fmu(
        str(fmus[("rl_pwm", version)]),
        fmi_type=kind,
        stop_time=n * RL["T"],
        output_interval=RL["T"],
        relative_tolerance=rtol,
        output=["current", "v_source"],
    )
    simulated = period_end_samples(result, "current", n, RL["T"])
    expected = rl_period_ends([0.5] * n)[1:]
    assert np.max(np.abs(simulated - expected)) < tolerance
    if kind == "ModelExchange":
        # the PWM edges are time events: the source voltage takes both levels
        assert set(np.unique(result["v_source"])) == {0.0, RL["V"]}


@pytest.mark.parametrize("version", VERSIONS)
def test_rl_pwm_duty_is_latched_at_period_start(fmu_session, fmus: dict, version: str) -> None:
    """A duty set mid-period takes effect at the next period start (command update)."""
    with fmu_session(fmus[("rl_pwm", version)], "CoSimulation") as s:
        s.initialize()
        quarter = RL["T"] / 4
        ends = []
        for k in range(1, 33):
            if k == 10:  # t = 2.25 T
                s.set(duty=0.8)
            s.step(quarter)
            if k % 4 == 0:
                ends.append(s.get("current")[0])
        expected = rl_period_ends([0.5, 0.5, 0.5] + [0.8] * 5)[1:]
        assert np.max(np.abs(np.array(ends) - expected)) < 1e-6


@pytest.mark.parametrize("version", VERSIONS)
def test_two_instances_are_independent(fmu_session, fmus: dict, version: str) -> None:
    with (
        fmu_session(fmus[("rl_pwm", version)], "CoSimulation") as a,
        fmu_session(fmus[("rl_pwm", version)], "CoSimulation") as b,
    ):
        b.set(R=5.0)
        a.initialize()
        b.initialize()
        ends_a, ends_b = [], []
        for _ in range(10):  # interleaved
            a.step(RL["T"])
            b.step(RL["T"] / 2)
            b.step(RL["T"] / 2)
            ends_a.append(a.get("current")[0])
            ends_b.append(b.get("current")[0])
        assert np.max(np.abs(np.array(ends_a) - rl_period_ends([0.5] * 10)[1:])) < 1e-6
        assert np.max(np.abs(np.array(ends_b) - rl_period_ends([0.5] * 10, R=5.0)[1:])) < 1e-6
        assert a.get("R") == [RL["R"]] and b.get("R") == [5.0]


@pytest.mark.parametrize("version", VERSIONS)
def test_reset_restores_start_values(fmu_session, fmus: dict, version: str) -> None:
    with fmu_session(fmus[("rl_pwm", version)], "CoSimulation") as s:
        s.set(R=7.0)
        s.initialize()
        for _ in range(5):
            s.step(RL["T"])
        first = s.get("current")[0]
        assert first > 0.1
        s.fmu.reset()
        assert s.get("R", "i") == [RL["R"], 0.0]
        s.set(R=7.0)
        s.initialize()
        for _ in range(5):
            s.step(RL["T"])
        assert s.get("current")[0] == first


# ---- model (b): rectifier with state events ------------------------------------------------


@pytest.fixture(scope="module")
def rectifier_segments() -> list[tuple[float, int, float]]:
    return rectifier_reference(0.06)


@pytest.mark.parametrize("version", VERSIONS)
def test_rectifier_cs_matches_analytic(fmus: dict, rectifier_segments: list, version: str) -> None:
    result = simulate_fmu(
        str(fmus[("rectifier", version)]),
        fmi_type="CoSimulation",
        stop_time=0.06,
        output_interval=2.5e-4,
        output=["current", "conducting"],
    )
    expected = rectifier_current(rectifier_segments, result["time"])
    assert np.max(np.abs(result["current"] - expected)) < 1e-6
    # the diode commutes: on during part of each positive half-wave only
    assert 0.2 < np.mean(result["conducting"]) < 0.8
    assert len(rectifier_segments) >= 6


@pytest.mark.parametrize("version", VERSIONS)
def test_rectifier_me_cvode_matches_analytic(
    fmus: dict, rectifier_segments: list, version: str
) -> None:
    log: list[str] = []
    result = simulate_fmu(
        str(fmus[("rectifier", version)]),
        fmi_type="ModelExchange",
        stop_time=0.06,
        output_interval=5e-4,
        relative_tolerance=1e-6,
        output=["current", "v_diode"],
        logger=lambda *args: log.append(str(args[-1])),
    )
    expected = rectifier_current(rectifier_segments, result["time"])
    assert np.max(np.abs(result["current"] - expected)) < 1e-4
    assert not log  # no warnings or errors


@pytest.mark.parametrize("version", VERSIONS)
def test_rectifier_event_indicators_carry_hysteresis(fmu_session, fmus: dict, version: str) -> None:
    with fmu_session(fmus[("rectifier", version)], "ModelExchange") as s:
        s.initialize()
        z = np.zeros(2)
        s.fmu.getEventIndicators(np.ctypeslib.as_ctypes(z), 2)
        # off -> on guard Vf - Roff i = 0.7 (+ 1e-9 * nominal 1); on -> off inactive (1.0)
        assert z[0] == pytest.approx(RECT["Vf"] + 1e-9, abs=1e-15)
        assert z[1] == pytest.approx(1.0 + 1e-10, abs=1e-15)
        assert s.get("indicator.D.off_to_on")[0] == z[0]
        modes = s.fmu.getInt32([s.vr["mode.D"]]) if s.v3 else s.fmu.getInteger([s.vr["mode.D"]])
        assert list(modes) == [0]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", ["rl_pwm", "rectifier"])
def test_fmu_state_and_serialization_round_trip(
    fmu_session, fmus: dict, model: str, version: str
) -> None:
    s = fmu_session(fmus[(model, version)], "CoSimulation")
    other = fmu_session(fmus[(model, version)], "CoSimulation")
    h = 2.5e-4 if model == "rl_pwm" else 1e-3
    try:
        s.initialize()
        for _ in range(9):
            s.step(h)
        start = s.time
        state = s.fmu.getFMUState()
        blob = s.fmu.serializeFMUState(state)

        def continuation(session) -> np.ndarray:
            session.time = start
            values = []
            for _ in range(25):
                session.step(h)
                values.append(session.get("current")[0])
            return np.array(values)

        reference = continuation(s)
        s.fmu.setFMUState(state)
        assert np.array_equal(continuation(s), reference)

        restored = s.fmu.deserializeFMUState(blob)
        s.fmu.setFMUState(restored)
        assert np.array_equal(continuation(s), reference)

        # a serialized state moves to another instance of the same FMU
        transplanted = other.fmu.deserializeFMUState(blob)
        other.fmu.setFMUState(transplanted)
        assert np.array_equal(continuation(other), reference)

        s.fmu.freeFMUState(state)
        s.fmu.freeFMUState(restored)
        other.fmu.freeFMUState(transplanted)
        with pytest.raises(FMICallException):  # a truncated blob is refused
            other.fmu.deserializeFMUState(blob[:-1])
        assert other.logged("bytes")
    finally:
        s.free()
        other.free()


@pytest.mark.parametrize("version", VERSIONS)
def test_me_state_round_trip(fmu_session, fmus: dict, version: str) -> None:
    with fmu_session(fmus[("rectifier", version)], "ModelExchange") as s:
        s.initialize()
        s.fmu.enterContinuousTimeMode()
        x = np.array([0.05])
        s.fmu.setTime(0.004)
        s.fmu.setContinuousStates(np.ctypeslib.as_ctypes(x), 1)
        state = s.fmu.getFMUState()
        blob = s.fmu.serializeFMUState(state)
        der_before = s.get("der(i)")
        x2 = np.array([0.2])
        s.fmu.setContinuousStates(np.ctypeslib.as_ctypes(x2), 1)
        assert s.get("der(i)") != der_before
        s.fmu.setFMUState(s.fmu.deserializeFMUState(blob))
        assert s.get("i", "der(i)", "time") == [0.05, der_before[0], 0.004]


@pytest.mark.parametrize("version", VERSIONS)
def test_directional_derivatives(fmu_session, fmus: dict, version: str) -> None:
    with fmu_session(fmus[("rectifier", version)], "ModelExchange") as s:
        s.initialize()
        unknowns = [s.vr["der(i)"], s.vr["v_diode"], s.vr["current"]]
        derivative = s.fmu.getDirectionalDerivative(unknowns, [s.vr["i"]], [1.0])
        off = -(RECT["R"] + RECT["Roff"]) / RECT["L"]
        assert derivative == pytest.approx([off, RECT["Roff"], 1.0], rel=1e-14)
        with pytest.raises(FMICallException):
            s.fmu.getDirectionalDerivative([s.vr["der(i)"]], [s.vr["R"]], [1.0])
        assert s.logged("known 'R' is a parameter")


# ---- errors -------------------------------------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
def test_out_of_range_parameter_is_refused_with_its_name(
    fmu_session, fmus: dict, version: str, kind: str
) -> None:
    with fmu_session(fmus[("rl_pwm", version)], kind) as s:
        with pytest.raises(FMICallException):
            s.set(L=-1.0)
        assert s.logged("parameter 'L'") and s.logged("(0, inf) H")
        with pytest.raises(FMICallException):
            s.set(duty=1.5)
        assert s.logged("input 'duty'")
        s.set(L=2e-2)  # a refused call changed nothing; a valid value is accepted
        assert s.get("L") == [2e-2]
    log: list[str] = []
    with pytest.raises(FMICallException):
        simulate_fmu(
            str(fmus[("rl_pwm", version)]),
            fmi_type=kind,
            stop_time=1e-3,
            start_values={"R": -3.0},
            logger=lambda *args: log.append(
                args[-1].decode() if isinstance(args[-1], bytes) else str(args[-1])
            ),
        )
    assert any("parameter 'R'" in m for m in log)


@pytest.mark.parametrize("version", VERSIONS)
def test_bad_value_references_and_wrong_states_are_refused(
    fmu_session, fmus: dict, version: str
) -> None:
    with fmu_session(fmus[("rl_pwm", version)], "CoSimulation") as s:
        with pytest.raises(FMICallException):
            s.fmu.getFloat64([9999]) if s.v3 else s.fmu.getReal([9999])
        assert s.logged("unknown value reference 9999")
        with pytest.raises(FMICallException):  # not a Real
            s.fmu.getFloat64([s.vr["mode.gate"]]) if s.v3 else s.fmu.getReal([s.vr["mode.gate"]])
        assert s.logged("'mode.gate'")
        with pytest.raises(FMICallException):  # outputs cannot be set
            s.set(current=1.0)
        assert s.logged("'current'")
        with pytest.raises(FMICallException):  # doStep before initialization
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        assert s.logged("not allowed in state Instantiated")
        s.initialize()
        with pytest.raises(FMICallException):  # fixed parameter after initialization
            s.set(R=1.0)
        assert s.logged("parameter 'R'") and s.logged("cannot be set in state Step Mode")
        with pytest.raises(FMICallException):  # communication point mismatch
            s.fmu.doStep(currentCommunicationPoint=1.0, communicationStepSize=1e-3)
        assert s.logged("currentCommunicationPoint")
        s.step(1e-3)  # refused calls left the instance usable
        assert s.get("current")[0] > 0.0
        s.fmu.setDebugLogging(True, ["logEvents"])
        with pytest.raises(FMICallException):
            s.fmu.setDebugLogging(True, ["logEverything"])
        assert s.logged("unknown log category 'logEverything'")
    with fmu_session(fmus[("rl_pwm", version)], "ModelExchange") as m:
        m.initialize()
        x = np.zeros(2)
        with pytest.raises(FMICallException):  # wrong array length
            m.fmu.getContinuousStates(np.ctypeslib.as_ctypes(x), 2)
        assert m.logged("nx = 2 but the model has 1")
        with pytest.raises(FMICallException):  # setContinuousStates in event mode
            m.fmu.setContinuousStates(np.ctypeslib.as_ctypes(x), 1)
        assert m.logged("not allowed in state Event Mode")


@pytest.mark.parametrize("version", VERSIONS)
def test_chattering_is_an_error(fmu_builds, fmu_session, version: str) -> None:
    with fmu_session(fmu_builds.spec(chatter_spec(), version), "CoSimulation") as s:
        with pytest.raises(FMICallException):
            s.initialize()
        assert s.logged("chattering")


# ---- libcosimpy ---------------------------------------------------------------------------


def test_libcosimpy_steps_the_fmi2_cs_fmu(fmus: dict) -> None:
    cosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    path = fmus[("rl_pwm", "2.0")]
    vr = {v.name: v.valueReference for v in read_model_description(path).modelVariables}
    ns = 1_000_000_000
    execution = cosim.CosimExecution.from_step_size(step_size=int(RL["T"] / 4 * ns))
    slave = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="rl"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    assert execution.real_initial_value(slave, vr["R"], RL["R"])
    assert execution.simulate_until(target_time=int(10 * RL["T"] * ns))
    current = observer.last_real_values(slave, [vr["current"]])[0]
    assert current == pytest.approx(rl_period_ends([0.5] * 10)[-1], abs=1e-6)
