"""cosim: co-simulation of PWM-switched regenerative variable-damping actuators."""

from importlib import import_module
from typing import Any

from cosim.errors import ChatteringError, CircuitError, CosimError, ParameterError

__version__ = "0.2.0"

# Studies are imported on first use: `import cosim` stays light.
_LAZY = {
    "simulate": "cosim.simulation",
    "compare": "cosim.studies.comparison",
    "sweep": "cosim.studies.pwm_study",
    "rig_experiment": "cosim.studies.rig",
    "optimize": "cosim.optimal.cases",
    "design": "cosim.studies.design",
}

__all__ = [
    "CosimError",
    "ParameterError",
    "CircuitError",
    "ChatteringError",
    "__version__",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
