"""Exceptions raised by cosim.

Every error a user can cause with bad input is a `ValueError` subclass whose message is
one line naming the offending parameter, its value and what is accepted, so that the CLI
can print it as is and exit with status 2.
"""

from __future__ import annotations

__all__ = [
    "CosimError",
    "ParameterError",
    "UnitError",
    "CircuitError",
    "ChatteringError",
    "ModelFileError",
]


class CosimError(Exception):
    """Base class of every error raised by cosim."""


class ParameterError(CosimError, ValueError):
    """A parameter, input or option has a bad value (sign, range, NaN, unknown name)."""


class UnitError(ParameterError):
    """A unit is unknown, has an offset, or is of another dimension than the quantity it
    sets (see `cosim.units`)."""


class CircuitError(CosimError, ValueError):
    """A netlist is ill-posed: floating node, source/capacitor loop, cut inductor."""


class ModelFileError(CosimError, ValueError):
    """A model file is malformed or tries to run code."""


class ChatteringError(CosimError, RuntimeError):
    """State events pile up at one instant: the switched model cannot advance."""
