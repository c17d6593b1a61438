"""modelDescription.xml (FMI 2.0 and 3.0) and buildDescription.xml (FMI 3.0).

The capability flags written here describe what the runtime in ``fmu/runtime`` does:
FMU state get/set and serialization, directional derivatives, variable communication
step sizes (Co-Simulation integrates internally and event-accurately, with an adaptive
Dormand-Prince 5(4) method, or for stiff models an L-stable Rosenbrock-W 2(3) pair),
several instances per process, no execution tool, no clocks, no input interpolation or
output derivatives. FMI 3.0 Co-Simulation has an Event Mode (``hasEventMode``): with
``eventModeUsed`` the FMU leaves PWM edges, held-input sampling instants and commutations
to the importer's Event Mode, and with ``earlyReturnAllowed`` it returns from
``fmi3DoStep`` at each of them (``mightReturnEarlyFromDoStep``); it provides no
intermediate update, so it cannot be asked to return early from a callback
(``canReturnEarlyAfterIntermediateUpdate`` is false).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Literal

from .generate import GeneratedModel
from .spec import Interface, SwitchedModelSpec
from .variable_table import VariableInfo

__all__ = [
    "FmiVersion",
    "LOG_CATEGORIES",
    "model_description_xml",
    "build_description_xml",
    "unit_base_exponents",
]

FmiVersion = Literal["2.0", "3.0"]

#: Log categories of the runtime (errors are always reported).
LOG_CATEGORIES = {
    "logEvents": "Time and state events, mode changes, sampling of held inputs",
    "logStatusWarning": "Warnings",
    "logStatusError": "Errors (always reported)",
}

_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: SI exponents (kg, m, s, A, K, mol, cd, rad) of known unit symbols.
_UNITS: dict[str, tuple[int, ...]] = {
    "kg": (1, 0, 0, 0, 0, 0, 0, 0),
    "g": (1, 0, 0, 0, 0, 0, 0, 0),
    "m": (0, 1, 0, 0, 0, 0, 0, 0),
    "s": (0, 0, 1, 0, 0, 0, 0, 0),
    "A": (0, 0, 0, 1, 0, 0, 0, 0),
    "K": (0, 0, 0, 0, 1, 0, 0, 0),
    "mol": (0, 0, 0, 0, 0, 1, 0, 0),
    "cd": (0, 0, 0, 0, 0, 0, 1, 0),
    "rad": (0, 0, 0, 0, 0, 0, 0, 1),
    "Hz": (0, 0, -1, 0, 0, 0, 0, 0),
    "N": (1, 1, -2, 0, 0, 0, 0, 0),
    "J": (1, 2, -2, 0, 0, 0, 0, 0),
    "W": (1, 2, -3, 0, 0, 0, 0, 0),
    "C": (0, 0, 1, 1, 0, 0, 0, 0),
    "V": (1, 2, -3, -1, 0, 0, 0, 0),
    "Ohm": (1, 2, -3, -2, 0, 0, 0, 0),
    "\u03a9": (1, 2, -3, -2, 0, 0, 0, 0),
    "S": (-1, -2, 3, 2, 0, 0, 0, 0),
    "F": (-1, -2, 4, 2, 0, 0, 0, 0),
    "H": (1, 2, -2, -2, 0, 0, 0, 0),
    "Wb": (1, 2, -2, -1, 0, 0, 0, 0),
    "T": (1, 0, -2, -1, 0, 0, 0, 0),
    "Pa": (1, -1, -2, 0, 0, 0, 0, 0),
    "1": (0, 0, 0, 0, 0, 0, 0, 0),
}
_FACTORS = {"g": 1e-3}
_TOKEN = re.compile(r"([A-Za-z\u03a9]+|1)(?:\^?(-?\d+))?\Z")


def unit_base_exponents(unit: str) -> tuple[tuple[int, ...], float] | None:
    """SI base exponents and factor of a simple unit string, or None if unknown.

    Accepts products with ``.``, ``*`` or ``·`` and quotients with ``/``, each factor a
    known symbol with an optional integer exponent (``m2``, ``s^-1``), e.g. ``"N.m"``,
    ``"V/s"``, ``"rad/s2"``.
    """
    parts = unit.split("/")
    total = [0] * len(_BASE)
    factor = 1.0
    for k, part in enumerate(parts):
        sign = 1 if k == 0 else -1
        for token in re.split(r"[.*\u00b7]", part):
            match = _TOKEN.match(token.strip())
            if not match or match.group(1) not in _UNITS:
                return None
            power = int(match.group(2) or 1) * sign
            for i, e in enumerate(_UNITS[match.group(1)]):
                total[i] += e * power
            factor *= _FACTORS.get(match.group(1), 1.0) ** power
    return tuple(total), factor


def _number(value: float) -> str:
    text = repr(float(value))
    return text


def _units_element(variables: Sequence[VariableInfo]) -> ET.Element | None:
    names = sorted({v.unit for v in variables if v.unit})
    if not names:
        return None
    root = ET.Element("UnitDefinitions")
    for name in names:
        unit = ET.SubElement(root, "Unit", name=name)
        parsed = unit_base_exponents(name)
        if parsed is None:
            continue
        exponents, factor = parsed
        attributes = {b: str(e) for b, e in zip(_BASE, exponents, strict=True) if e != 0}
        if factor != 1.0:
            attributes["factor"] = _number(factor)
        ET.SubElement(unit, "BaseUnit", attributes)
    return root


def _log_categories() -> ET.Element:
    root = ET.Element("LogCategories")
    for name, description in LOG_CATEGORIES.items():
        ET.SubElement(root, "Category", name=name, description=description)
    return root


def _default_experiment(spec: SwitchedModelSpec) -> ET.Element | None:
    de = spec.default_experiment
    if de is None:
        return None
    attributes = {}
    for key, value in (
        ("startTime", de.start_time),
        ("stopTime", de.stop_time),
        ("tolerance", de.tolerance),
        ("stepSize", de.step_size),
    ):
        if value is not None:
            attributes[key] = _number(value)
    return ET.Element("DefaultExperiment", attributes)


def _bool(value: bool) -> str:
    return "true" if value else "false"


def _common_attributes(spec: SwitchedModelSpec) -> dict[str, str]:
    attributes = {
        "modelName": spec.name,
        "description": spec.description or f"Switched model {spec.name}",
        "generationTool": "cosim.fmu",
        "generationDateAndTime": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "variableNamingConvention": "structured",
    }
    return attributes


def _real_attributes(v: VariableInfo, version: FmiVersion) -> dict[str, str]:
    attributes: dict[str, str] = {}
    if v.role in ("parameter", "input", "state") and v.start is not None:
        attributes["start"] = _number(v.start)
    if v.unit:
        attributes["unit"] = v.unit
    if v.nominal is not None and v.nominal != 1.0:
        attributes["nominal"] = _number(v.nominal)
    if v.min is not None and math.isfinite(v.min):
        attributes["min"] = _number(v.min)
    if v.max is not None and math.isfinite(v.max):
        attributes["max"] = _number(v.max)
    if v.derivative_of is not None:
        # FMI 2.0: 1-based index of the state in ModelVariables; FMI 3.0: its value reference.
        attributes["derivative"] = str(v.derivative_of + 1 if version == "2.0" else v.derivative_of)
    return attributes


def _variable_attributes(v: VariableInfo) -> dict[str, str]:
    attributes = {
        "name": v.name,
        "valueReference": str(v.value_reference),
        "causality": v.causality,
        "variability": v.variability,
    }
    # initial: omitted where the default of the causality/variability is meant.
    if v.initial is not None and v.causality in ("local", "output"):
        attributes["initial"] = v.initial
    if v.description:
        attributes["description"] = v.description
    return attributes


def model_description_xml(
    spec: SwitchedModelSpec,
    generated: GeneratedModel,
    *,
    fmi_version: FmiVersion = "2.0",
    interface: Interface = "both",
    source_files: Sequence[str] = (),
) -> str:
    """The ``modelDescription.xml`` of an FMU of ``spec``.

    Parameters
    ----------
    spec : SwitchedModelSpec
        The model.
    generated : GeneratedModel
        Output of `cosim.fmu.generate.generate_model_c` (token and variable table).
    fmi_version : {"2.0", "3.0"}
        FMI version.
    interface : {"me", "cs", "both"}
        Declared interfaces.
    source_files : sequence of str
        C files of ``sources/`` (FMI 2.0 lists them in ``SourceFiles``; FMI 3.0 uses
        buildDescription.xml instead).

    Returns
    -------
    str
        The XML document (UTF-8 declaration included).
    """
    if fmi_version not in ("2.0", "3.0"):
        raise ValueError(f"fmi_version = {fmi_version!r}; accepted: '2.0', '3.0'")
    if interface not in ("me", "cs", "both"):
        raise ValueError(f"interface = {interface!r}; accepted: 'me', 'cs', 'both'")
    variables = generated.variables
    me = interface in ("me", "both")
    cs = interface in ("cs", "both")
    attributes = {"fmiVersion": fmi_version}
    attributes.update(_common_attributes(spec))
    if fmi_version == "2.0":
        attributes["guid"] = generated.token
        attributes["numberOfEventIndicators"] = str(len(spec.transitions))
        root = ET.Element("fmiModelDescription", attributes)
        _interfaces_fmi2(root, spec.name, me, cs, source_files)
    else:
        attributes["instantiationToken"] = generated.token
        root = ET.Element("fmiModelDescription", attributes)
        _interfaces_fmi3(root, spec.name, me, cs)
    units = _units_element(variables)
    if units is not None:
        root.append(units)
    root.append(_log_categories())
    experiment = _default_experiment(spec)
    if experiment is not None:
        root.append(experiment)
    _model_variables(root, variables, fmi_version)
    if fmi_version == "2.0":
        _model_structure_fmi2(root, variables)
    else:
        _model_structure_fmi3(root, variables, me)
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _capabilities(model_identifier: str) -> dict[str, str]:
    """The attributes both versions' interface elements share."""
    return {
        "modelIdentifier": model_identifier,
        "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
    }


def _interfaces_fmi2(
    root: ET.Element, name: str, me: bool, cs: bool, source_files: Sequence[str]
) -> None:
    caps = {
        **_capabilities(name),
        "canNotUseMemoryManagementFunctions": "false",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "true",
    }
    if me:
        element = ET.SubElement(
            root, "ModelExchange", {**caps, "completedIntegratorStepNotNeeded": "true"}
        )
        _source_files(element, source_files)
    if cs:
        element = ET.SubElement(
            root,
            "CoSimulation",
            {
                **caps,
                "canHandleVariableCommunicationStepSize": "true",
                "canInterpolateInputs": "false",
                "maxOutputDerivativeOrder": "0",
                "canRunAsynchronuously": "false",
            },
        )
        _source_files(element, source_files)


def _interfaces_fmi3(root: ET.Element, name: str, me: bool, cs: bool) -> None:
    caps = {
        **_capabilities(name),
        "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true",
        "providesDirectionalDerivatives": "true",
        "providesAdjointDerivatives": "false",
        "providesPerElementDependencies": "false",
    }
    if me:
        me_caps = {
            "needsCompletedIntegratorStep": "false",
            "providesEvaluateDiscreteStates": "false",
        }
        ET.SubElement(root, "ModelExchange", {**caps, **me_caps})
    if cs:
        ET.SubElement(
            root,
            "CoSimulation",
            {
                **caps,
                "canHandleVariableCommunicationStepSize": "true",
                "maxOutputDerivativeOrder": "0",
                "providesIntermediateUpdate": "false",
                "mightReturnEarlyFromDoStep": "true",
                "canReturnEarlyAfterIntermediateUpdate": "false",
                "hasEventMode": "true",
                "providesEvaluateDiscreteStates": "false",
            },
        )


def _model_variables(
    root: ET.Element, variables: Sequence[VariableInfo], fmi_version: FmiVersion
) -> None:
    model_variables = ET.SubElement(root, "ModelVariables")
    for v in variables:
        attributes = _variable_attributes(v)
        if fmi_version == "2.0":
            scalar = ET.SubElement(model_variables, "ScalarVariable", attributes)
            if v.type == "Integer":
                ET.SubElement(scalar, "Integer")
            else:
                ET.SubElement(scalar, "Real", _real_attributes(v, fmi_version))
        elif v.type == "Integer":
            ET.SubElement(model_variables, "Int32", attributes)
        else:
            attributes.update(_real_attributes(v, fmi_version))
            ET.SubElement(model_variables, "Float64", attributes)


def _unknowns(variables: Sequence[VariableInfo]):
    """Outputs, derivatives, event indicators and initial unknowns (these and the states
    the FMU calculates at initialization), in table order."""
    outputs = [v for v in variables if v.role == "output"]
    derivatives = [v for v in variables if v.role == "derivative"]
    indicators = [v for v in variables if v.role == "indicator"]
    calculated = [v for v in variables if v.role == "state" and v.initial == "calculated"]
    initial = sorted(outputs + derivatives + calculated, key=lambda v: v.value_reference)
    return outputs, derivatives, indicators, initial


def _model_structure_fmi2(root: ET.Element, variables: Sequence[VariableInfo]) -> None:
    outputs, derivatives, _indicators, initial = _unknowns(variables)
    structure = ET.SubElement(root, "ModelStructure")
    for tag, items in (
        ("Outputs", outputs),
        ("Derivatives", derivatives),
        ("InitialUnknowns", initial),
    ):
        if items:
            group = ET.SubElement(structure, tag)
            for v in items:
                attrs = {"index": str(v.value_reference + 1)}
                if tag != "InitialUnknowns" and v.dependencies is not None:
                    # FMI 2.0 counts ScalarVariables from 1.
                    attrs["dependencies"] = " ".join(str(k + 1) for k in v.dependencies)
                ET.SubElement(group, "Unknown", attrs)


def _model_structure_fmi3(root: ET.Element, variables: Sequence[VariableInfo], me: bool) -> None:
    outputs, derivatives, indicators, initial = _unknowns(variables)
    structure = ET.SubElement(root, "ModelStructure")
    for tag, items in (("Output", outputs), ("ContinuousStateDerivative", derivatives)):
        for v in items:
            attrs = {"valueReference": str(v.value_reference)}
            if v.dependencies is not None:
                attrs["dependencies"] = " ".join(str(k) for k in v.dependencies)
            ET.SubElement(structure, tag, attrs)
    for v in initial:
        ET.SubElement(structure, "InitialUnknown", valueReference=str(v.value_reference))
    if me:
        for v in indicators:
            ET.SubElement(structure, "EventIndicator", valueReference=str(v.value_reference))


def _source_files(element: ET.Element, source_files: Sequence[str]) -> None:
    if not source_files:
        return
    files = ET.SubElement(element, "SourceFiles")
    for name in source_files:
        ET.SubElement(files, "File", name=name)


def build_description_xml(model_identifier: str, source_files: Sequence[str]) -> str:
    """The FMI 3.0 ``sources/buildDescription.xml``.

    Parameters
    ----------
    model_identifier : str
        Model identifier.
    source_files : sequence of str
        C files in ``sources/`` (compiled together, C99, headers in ``sources/``).

    Returns
    -------
    str
        The XML document.
    """
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    configuration = ET.SubElement(root, "BuildConfiguration", modelIdentifier=model_identifier)
    file_set = ET.SubElement(configuration, "SourceFileSet", language="C99")
    for name in source_files:
        ET.SubElement(file_set, "SourceFile", name=name)
    ET.SubElement(file_set, "IncludeDirectory", name=".")
    ET.SubElement(
        configuration, "Library", name="m", description="C math library (libm)", external="true"
    )
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
