"""FMU export, imported as ``cosim.fmu``.

A switched model written in sympy (`SwitchedModelSpec`) becomes an FMI 2.0 or 3.0 FMU
(Model Exchange, Co-Simulation or both) with `build_fmu`. The model-independent C
runtime lives in ``runtime/``; ``runtime/model.h`` documents the contract the generated
model file fulfils.
"""

from .build import FmuBuildError, build_fmu, compile_binary
from .generate import (
    DefaultExperiment,
    Input,
    Output,
    Parameter,
    PwmGate,
    State,
    Switch,
    SwitchedModelSpec,
    Transition,
    generate_model_c,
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
    "compile_binary",
    "generate_model_c",
]
