"""FMU export, imported as ``cosim.fmu``.

`export` writes a native FMI 2.0 or 3.0 FMU (Model Exchange, Co-Simulation or both) of a
cosim `System` — the whole system or its damper module, switched or averaged — from the
same netlist and symbolic mechanism the engines compile (see `cosim.fmu.export`).
A switched model written directly in sympy (`SwitchedModelSpec`) becomes an FMU with
`build_fmu`. The model-independent C runtime lives in ``runtime/``; ``runtime/model.h``
documents the contract a generated model file fulfils.
"""

from .build import FmuBuildError, build_fmu, build_generated_fmu, compile_binary
from .export import export, generate_system_model
from .generate import generate_model_c
from .spec import (
    DefaultExperiment,
    Input,
    Output,
    Parameter,
    PwmGate,
    State,
    Switch,
    SwitchedModelSpec,
    Transition,
)

__all__ = [
    "DefaultExperiment",
    "FmuBuildError",
    "Input",
    "Output",
    "Parameter",
    "PwmGate",
    "State",
    "Switch",
    "SwitchedModelSpec",
    "Transition",
    "build_fmu",
    "build_generated_fmu",
    "export",
    "generate_system_model",
    "compile_binary",
    "generate_model_c",
]
