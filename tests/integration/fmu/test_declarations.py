"""Model descriptions that hold: what each FMU declares is what its runtime does.

Checked against the built FMUs (their runtime, through fmpy) and against the system:
state nominals from the engines' scale floors, the calculated start energy, the
dependencies of the period means, min/max exactly the accepted values, unit "1" on
dimensionless variables (and a definition for every unit used), one name and meaning per
quantity across the system and damper FMUs.
"""

from __future__ import annotations

import ctypes
import math
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest

from cosim.engines.pss import scale_floor

F_PWM = 20e3
BUILDS = {
    "system2": {"fidelity": "switched", "fmi": "2"},
    "system3": {"fidelity": "switched", "fmi": "3"},
    "averaged2": {"fidelity": "averaged", "fmi": "2"},
    "damper2": {"fidelity": "switched", "fmi": "2", "kind": "damper"},
    "damper3": {"fidelity": "switched", "fmi": "3", "kind": "damper"},
}


@pytest.fixture(scope="module")
def fmus(fmu_builds) -> dict[str, Path]:
    """The test rig at 20 kHz: system (FMI 2.0, 3.0), averaged, damper module (2.0, 3.0)."""
    requests = [{"name": "test_rig", "f_pwm": F_PWM, **b} for b in BUILDS.values()]
    return dict(zip(BUILDS, fmu_builds.many(requests), strict=True))


def _description(path: Path) -> ET.Element:
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def _variables(root: ET.Element) -> dict[str, dict[str, str]]:
    """Name -> attributes (FMI 2.0: of the ScalarVariable and its type element merged)."""
    out = {}
    for v in root.find("ModelVariables"):
        attributes = dict(v.attrib)
        for child in v:
            attributes.update(child.attrib)
            attributes.setdefault("type", child.tag)
        attributes.setdefault("type", v.tag)
        out[v.get("name")] = attributes
    return out


def _states(root: ET.Element) -> list[str]:
    """Names of the continuous states (the variables that have a derivative)."""
    variables = list(root.find("ModelVariables"))
    fmi2 = root.get("fmiVersion") == "2.0"
    by_vr = {v.get("valueReference"): v.get("name") for v in variables}
    states = []
    for v in variables:
        element = v.find("Real") if fmi2 else v
        ref = element.get("derivative") if element is not None else None
        if ref is not None:
            states.append(variables[int(ref) - 1].get("name") if fmi2 else by_vr[ref])
    return states


def _structure(root: ET.Element, tag: str) -> dict[str, list[str] | None]:
    """Name -> dependency names of the ModelStructure entries ``tag`` (None: all)."""
    variables = list(root.find("ModelVariables"))
    structure = root.find("ModelStructure")
    if root.get("fmiVersion") == "2.0":
        name = {str(i + 1): v.get("name") for i, v in enumerate(variables)}
        entries = structure.find(tag)
        entries = [] if entries is None else list(entries)
        key = "index"
    else:
        name = {v.get("valueReference"): v.get("name") for v in variables}
        entries = structure.findall({"Outputs": "Output"}.get(tag, "InitialUnknown"))
        key = "valueReference"
    out = {}
    for e in entries:
        deps = e.get("dependencies")
        out[name[e.get(key)]] = None if deps is None else [name[k] for k in deps.split()]
    return out


@pytest.mark.parametrize("key", list(BUILDS))
def test_state_nominals_are_the_engines_scales(fmus, key: str) -> None:
    """Every state declares a nominal (importers take abstol = rtol * nominal): currents,
    voltages, speeds and angles the scale floor of the engines' convergence test, the
    integral states the floors' power, current or damper torque over one PWM period."""
    root = _description(fmus[key])
    variables = _variables(root)
    rig = paper.test_rig(f_pwm=F_PWM)
    period = 1.0 / F_PWM
    torque_per_ampere = rig.parameters["damper.torque_constant"].value * (
        rig.parameters["damper.gear_ratio"].value
    )
    integrals = {
        "J": scale_floor("V") * scale_floor("A") * period,
        "A.s": scale_floor("A") * period,
        "N.m.s": torque_per_ampere * scale_floor("A") * period,
    }
    states = _states(root)
    assert states
    for name in states:
        v = variables[name]
        assert "nominal" in v, name  # the default 1.0 is no scale of these states
        expected = integrals.get(v["unit"]) or scale_floor(v["unit"])
        assert float(v["nominal"]) == pytest.approx(expected, rel=1e-12), name


@pytest.mark.parametrize("key", ["system2", "system3", "damper2"])
def test_start_energy_is_calculated_at_initialization(fmus, fmu_session, key: str) -> None:
    """ledger.E_stored_start is computed when initialization ends: declared initial
    "calculated" without a start value and listed as an initial unknown; its value is the
    stored energy at the start, which a rig started at 18 rad/s has (declared 0 before)."""
    root = _description(fmus[key])
    v = _variables(root)["ledger.E_stored_start"]
    assert v.get("initial") == "calculated" and "start" not in v
    assert "ledger.E_stored_start" in _structure(root, "InitialUnknowns")
    start = {"shaft.speed": 18.0} if key.startswith("system") else {}
    with fmu_session(fmus[key]) as s:
        s.set(**start)
        s.initialize()
        e_start, e_stored = s.get("ledger.E_stored_start", "E_stored")
    assert e_start == e_stored
    if start:
        assert e_start > 0.0


@pytest.mark.parametrize("key", ["system2", "system3", "damper2"])
def test_period_means_depend_on_their_integrals(fmus, fmu_session, key: str) -> None:
    """Until the first PWM period completes a mean is (integral - 0) / t: each `*_avg`
    output declares the state it is the rate of, and moves when that state moves."""
    root = _description(fmus[key])
    outputs = _structure(root, "Outputs")
    averages = [n for n in outputs if n.endswith("_avg")]
    assert len(averages) == 3
    integral = {n: f"period.{n.removesuffix('_avg')}_integral" for n in averages}
    integral["P_rege_avg"] = "ledger.E_rege"
    for name in averages:
        assert outputs[name] == [integral[name]], name
    # The runtime: in Model Exchange, a quarter period in, the mean is the integral / t.
    states = _states(root)
    with fmu_session(fmus[key], "ModelExchange") as s:
        s.initialize()
        fmu = s.fmu
        (fmu.updateDiscreteStates if s.v3 else fmu.newDiscreteStates)()
        fmu.enterContinuousTimeMode()
        t = 0.25 / F_PWM
        fmu.setTime(t)
        x = np.arange(1.0, len(states) + 1.0) * 1e-6
        fmu.setContinuousStates((ctypes.c_double * len(x))(*x), len(x))
        for name in averages:
            (value,) = s.get(name)
            assert value == pytest.approx(x[states.index(integral[name])] / t, rel=1e-12)


@pytest.mark.parametrize("key", ["system2", "damper3"])
def test_bounds_are_exactly_the_accepted_values(fmus, fmu_session, key: str) -> None:
    """min and max are inclusive in FMI: a parameter accepts its declared min and max and
    refuses the next double outside (an open bound such as a resistance's (0, inf) is
    declared as the smallest positive double, not 0)."""
    root = _description(fmus[key])
    bounded = {
        n: v
        for n, v in _variables(root).items()
        if v.get("causality") == "parameter" and ("min" in v or "max" in v)
    }
    assert bounded
    with fmu_session(fmus[key]) as s:
        for name, v in bounded.items():
            for bound, outward in (("min", -math.inf), ("max", math.inf)):
                if bound not in v:
                    continue
                value = float(v[bound])
                s.set(**{name: value})  # raises if refused
                with pytest.raises(Exception):  # noqa: B017 (fmpy's FMICallException)
                    s.set(**{name: math.nextafter(value, outward)})
                s.set(**{name: float(v["start"])})


@pytest.mark.parametrize("key", list(BUILDS))
def test_units_are_declared_and_dimensionless_is_1(fmus, key: str) -> None:
    """Every Real variable but the time and the event indicators (guards of mixed units)
    has a unit, each defined in UnitDefinitions; the system's dimensionless parameters,
    the command u and the duties carry unit "1", whose definition has all exponents 0."""
    root = _description(fmus[key])
    definitions = {u.get("name"): u for u in root.find("UnitDefinitions")}
    one = definitions["1"].find("BaseUnit")
    assert one is not None and not {k for k in one.attrib if k != "factor"}
    rig = paper.test_rig(f_pwm=F_PWM)
    dimensionless = {n for n, p in rig.parameters.items() if p.unit == "1"} | {"u", "D_r", "D_d"}
    variables = _variables(root)
    for name, v in variables.items():
        if v["type"] not in ("Real", "Float64") or name.startswith("indicator."):
            continue
        assert v.get("unit") in definitions, name
        if name in dimensionless:
            assert v["unit"] == "1", name
    assert dimensionless & set(variables) >= {"u", "D_r", "D_d"}


@pytest.mark.parametrize("version", ["2", "3"])
def test_one_name_one_meaning_across_system_and_damper(fmus, version: str) -> None:
    """A name present in both the system and the damper FMU has one unit and one
    description there; every `X_avg` is the mean of the output `X` of its own FMU."""
    system = _variables(_description(fmus[f"system{version}"]))
    damper = _variables(_description(fmus[f"damper{version}"]))
    shared = set(system) & set(damper)
    assert {"damper.current", "damper.current_avg", "P_rege_avg"} <= shared
    for name in shared:
        for attribute in ("unit", "description", "causality"):
            assert system[name].get(attribute) == damper[name].get(attribute), (name, attribute)
    for variables in (system, damper):
        for name, v in variables.items():
            if name.endswith("_avg"):
                signal = name.removesuffix("_avg")
                assert variables[signal]["causality"] == "output", name
                assert v["description"].startswith(f"mean of {signal} "), name
