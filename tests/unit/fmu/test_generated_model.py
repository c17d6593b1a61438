"""The FMU layer without a compiler: the generated C file and the model description.

Each case generates one export of the test rig (`cosim.fmu.export.generate_system_model`)
and checks what a tool would read before running it: the modelDescription.xml (FMI 2.0
and 3.0) parses, its variables are unique, typed and carry declared units, its states
have their derivatives and its parameters the system's values; the C file has balanced
braces, includes only runtime headers that exist, carries the description's token and
the engines' event constants, and holds no Python text (a formatting leftover of the
generator: a ``{name}`` placeholder, ``True``, ``None``, ``**``, ``math.``...).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import replace

import pytest
from cosim.fmu.build import RUNTIME_DIR
from cosim.fmu.export import generate_system_model
from cosim.fmu.model_description import model_description_xml
from cosim.models import paper

from cosim.engines import events
from cosim.native import NATIVE_DIR

CASES = [("switched", "system"), ("averaged", "system"), ("switched", "damper")]


@pytest.fixture(scope="module", params=CASES, ids=["-".join(c) for c in CASES])
def exported(request):
    fidelity, kind = request.param
    system = paper.test_rig()
    return system, generate_system_model(system, fidelity=fidelity, kind=kind)


def _description(model, version: str) -> ET.Element:
    xml = model_description_xml(model.description_spec, model.generated, fmi_version=version)
    return ET.fromstring(xml.split("\n", 1)[1])  # the declaration line off: ET takes str


def _code_only(code: str) -> str:
    """The C text without comments and string literals (where any text is allowed)."""
    code = re.sub(r"/\*.*?\*/", " ", code, flags=re.S)
    code = re.sub(r"//[^\n]*", " ", code)
    return re.sub(r'"(?:\\.|[^"\\])*"', '""', code)


def test_fmi2_description_variables(exported):
    system, model = exported
    root = _description(model, "2.0")
    assert root.get("guid") == model.token
    assert int(root.get("numberOfEventIndicators")) == model.n_indicators
    scalars = root.find("ModelVariables").findall("ScalarVariable")
    names = [v.get("name") for v in scalars]
    assert len(names) == len(set(names)) == len(model.variables)
    refs = [int(v.get("valueReference")) for v in scalars]
    assert refs == [v.value_reference for v in model.variables]
    assert len(set(refs)) == len(refs)
    declared = {u.get("name") for u in root.find("UnitDefinitions").findall("Unit")}
    for v in scalars:
        real = v.find("Real")
        if real is not None and real.get("unit"):
            assert real.get("unit") in declared, v.get("name")


def test_fmi2_states_have_derivatives_and_structure(exported):
    _, model = exported
    root = _description(model, "2.0")
    scalars = root.find("ModelVariables").findall("ScalarVariable")
    derivatives = root.find("ModelStructure").find("Derivatives").findall("Unknown")
    # ModelStructure indices are 1-based positions in ModelVariables.
    states = set()
    for unknown in derivatives:
        var = scalars[int(unknown.get("index")) - 1]
        of = int(var.find("Real").get("derivative"))
        states.add(of)
        assert scalars[of - 1].get("causality") in ("local", "output")
    n_states = sum(1 for v in model.variables if v.role == "state")
    assert len(states) == n_states > 0
    outputs = root.find("ModelStructure").find("Outputs").findall("Unknown")
    assert {scalars[int(u.get("index")) - 1].get("causality") for u in outputs} == {"output"}


def test_parameters_start_at_the_system_values(exported):
    system, model = exported
    params = [v for v in model.variables if v.role == "parameter"]
    assert params
    known = system.parameters
    matched = 0
    for v in params:
        if v.name in known:
            matched += 1
            assert math.isclose(float(v.start), known[v.name].value, rel_tol=1e-15), v.name
            assert v.unit == "" or v.unit, v.name
    assert matched >= len(params) // 2, "the exported parameters are the system's"


def test_fmi3_description_parses_with_the_same_variables(exported):
    _, model = exported
    root = _description(model, "3.0")
    assert root.get("instantiationToken") == model.token
    variables = list(root.find("ModelVariables"))
    assert [v.get("name") for v in variables] == [v.name for v in model.variables]


def test_c_includes_only_runtime_headers(exported):
    """Every header the generated C names is shipped: the FMU runtime's or the native
    core's (`cosim/native`), both copied into the FMU's sources."""
    _, model = exported
    homes = (RUNTIME_DIR, NATIVE_DIR)
    for header in re.findall(r'#include\s+"([^"]+)"', model.code):
        assert any((d / header).is_file() for d in homes), header
    for header in model.headers:
        assert any((d / header).is_file() for d in homes), header


def test_c_is_balanced_and_carries_the_token(exported):
    _, model = exported
    assert model.token in model.code
    code = _code_only(model.code)
    for a, b in ("{}", "()", "[]"):
        assert code.count(a) == code.count(b), a + b


PYTHON_LEFTOVERS = [
    r"\{[A-Za-z_][A-Za-z_0-9.]*(?:![rs])?(?::[^}]*)?\}",  # an unformatted f-string field
    r"\bTrue\b",
    r"\bFalse\b",
    r"\bNone\b",
    r"[\w)]\*\*[\w(]",  # a power (C has pow; ``char **p`` is spaced)
    r"\bmath\.(?!h\b)",
    r"\bnp\.",
    r"\bsp\.",
    r"\bnan\b",
    r"(?<![A-Za-z_])inf\b",
    r"\bzoo\b",
    r"\bI\*",
    r"\bPiecewise\b",
    r"\bHeaviside\b",
    r"\blambda\b",
    r"\belif\b",
    r"\bdef\b",
]


@pytest.mark.parametrize("pattern", PYTHON_LEFTOVERS)
def test_c_has_no_python_leftovers(exported, pattern):
    _, model = exported
    code = _code_only(model.code)
    hits = [m.group(0) for m in re.finditer(pattern, code)]
    assert hits == []


def _define(code: str, name: str) -> float:
    m = re.search(rf"#define {name} \(?([-+0-9.eE]+)\)?\s", code)
    assert m, name
    return float(m.group(1))


def test_event_constants_are_the_engines(exported):
    # The C reads the rule constants from the one Python home (cosim.engines.events).
    _, model = exported
    assert _define(model.code, "DIODE_CURRENT_UNIT") == events.DIODE_CURRENT_UNIT
    assert _define(model.code, "MAX_DIODE_FLIPS") == events.MAX_DIODE_FLIPS
    if "HAS_STICK 1" in model.code:
        assert _define(model.code, "A_HYST") == events.A_HYST


@pytest.mark.parametrize("speed", [0.0, 3.0, -3.0])
def test_stick_start_mode_follows_the_engines_rule(speed):
    # A shaft starting at rest starts held, one moving starts moving in its direction
    # (events.shaft_mode): the start modes of the direction and shaft switches.
    system = paper.test_rig()
    mech = system.mechanism
    initial = {**mech.initial, mech.shaft_speed: speed}
    system = replace(system, mechanism=replace(mech, initial=initial))
    model = generate_system_model(system)
    starts = re.search(r"model_switch_start\[\d+\] = \{([^}]*)\}", model.code).group(1)
    starts = [int(x) for x in starts.split(",")]
    modes = {v.name: starts[v.index] for v in model.variables if v.role == "mode"}
    mode = events.shaft_mode(speed)
    assert modes["mode.shaft"] == (1 if mode == 0 else 0)
    assert modes["mode.direction"] == (0 if mode < 0 else 1)


def _c_table(code: str, name: str) -> list[str]:
    body = re.search(rf"{name}\[\d+\] = \{{([^}}]*)\}};", code).group(1)
    return [v.strip() for v in body.split(",")]


def test_averaged_circuit_is_the_l_to_0_limit(exported):
    """The averaged FMU solves the circuit with every inductor shorted (kind 3: v = 0, its
    current a tableau unknown), the L -> 0 circuit of cosim.engines.averaged_forms; the
    switched one keeps each inductor current as a state (kind 1). No branch kind else
    differs, and a shorted inductor has neither resistance nor EMF."""
    system, model = exported
    fidelity = "switched" if "netlist_switched.h" in model.headers else "averaged"
    circuit = system.circuit
    if "damper" in model.name:
        pytest.skip("the damper module's circuit is a part of the system's")
    kinds = _c_table(model.code, "cc_branch_kind")
    expected = {"resistive": "0", "capacitor": "2"}
    expected["inductor"] = "1" if fidelity == "switched" else "3"
    assert kinds == [expected[b.kind] for b in circuit.branches]
    if fidelity == "averaged":
        for k, b in enumerate(circuit.branches):
            if b.kind == "inductor":
                for array in ("r_off", "r_on", "e_off", "e_on"):
                    assert f"    {array}[{k}] = 0;" in model.code


def test_generated_netlist_file_holds_no_control_flow(exported):
    """The generated file supplies tables and expressions only: every loop, branch and
    search is the runtime's (circuit_core.h, netlist_*.h, the native core), so no model
    carries its own copy of an algorithm."""
    _, model = exported
    code = _code_only(model.code)
    for keyword in ("for", "while", "if", "switch", "goto", "do"):
        assert not re.search(rf"\b{keyword}\s*\(", code), keyword


def test_generated_spec_file_holds_no_control_flow():
    """A SwitchedModelSpec's file too: its switching rules and the choice of a
    configuration's functions are runtime/spec_model.h's, the file gives tables."""
    from cosim.fmu.examples import rl_pwm_spec
    from cosim.fmu.generate import generate_model_c

    generated = generate_model_c(rl_pwm_spec())
    assert (RUNTIME_DIR / "spec_model.h").is_file()
    assert generated.code.rstrip().endswith('#include "spec_model.h"')
    code = _code_only(generated.code)
    for keyword in ("for", "while", "if", "switch", "goto", "do"):
        assert not re.search(rf"\b{keyword}\s*\(", code), keyword
