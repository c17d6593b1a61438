"""cosim: co-simulation of PWM-switched regenerative variable-damping actuators."""

from cosim.errors import ChatteringError, CircuitError, CosimError, ParameterError

__version__ = "0.1.0"
__all__ = ["CosimError", "ParameterError", "CircuitError", "ChatteringError", "__version__"]
