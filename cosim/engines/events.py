"""Event rules shared by every engine and the FMU export: commutation and stick/slip hysteresis.

One home for the margins that keep a located event from firing again at once on
rounding error. The switched engine, the averaged engine and the generated FMU C read
them from here.
"""

from __future__ import annotations

import numpy as np

from cosim.errors import ChatteringError
from cosim.result import EventLog

__all__ = [
    "I_HYST",
    "V_HYST",
    "A_HYST",
    "W_HYST",
    "PILE_WINDOW",
    "PILE_LIMIT",
    "DIODE_CURRENT_UNIT",
    "MAX_DIODE_FLIPS",
    "diode_violation",
    "EventBook",
]

#: Hysteresis of diode commutation: current [A] and voltage [V] margins.
I_HYST = 1e-9
V_HYST = 1e-9
#: Hysteresis of the shaft's stick / slip logic: acceleration [rad/s²] and speed [rad/s]
#: margins, so that a shaft that just broke away does not stick again on rounding error.
A_HYST = 1e-6
W_HYST = 1e-12
#: Events closer together than this fraction of a PWM period count as piling up.
PILE_WINDOW = 1e-9
PILE_LIMIT = 60
#: Diode-consistency search, in every engine and the FMU: the most violated diode flips
#: first, a conducting diode's reverse current counted in units of DIODE_CURRENT_UNIT [A]
#: against a blocking one's overvoltage in volts (1 mA weighs as 1 V), for at most
#: MAX_DIODE_FLIPS flips before the circuit is declared chattering.
DIODE_CURRENT_UNIT = 1e-3
MAX_DIODE_FLIPS = 200


def diode_violation(on, forward_current, overvoltage):
    """How far diodes are from consistency: positive, inconsistent; the largest flips first.

    The one rule of every engine (the C kernel and the FMUs include it as
    ``fmu/runtime/diode_rule.h``): a conducting diode or clamp is violated by reverse
    current, counted in units of `DIODE_CURRENT_UNIT`; a blocking one by the voltage above
    its threshold [V].

    Parameters
    ----------
    on : array_like of bool
        Conducting.
    forward_current : array_like
        Current through each, forwards [A] (read where ``on``).
    overvoltage : array_like
        Voltage above each one's threshold [V] (read where not ``on``).

    Returns
    -------
    numpy.ndarray
        The violations, in the units above (broadcast of the arguments).
    """
    return np.where(on, -np.asarray(forward_current) / DIODE_CURRENT_UNIT, overvoltage)


class EventBook:
    """The events located in one run, with the chattering guard over them.

    Parameters
    ----------
    system : str
        Name of the system, for the error message.
    period : float
        PWM period [s]; events closer than ``PILE_WINDOW * period`` pile up.
    """

    def __init__(self, system: str, period: float) -> None:
        self.times: list[float] = []
        self.kinds: list[str] = []
        self.counts: dict[str, int] = {}
        self._system, self._window = system, PILE_WINDOW * period
        self._last, self._chain = -np.inf, 0

    def record(self, t: float, kind: str) -> None:
        """Book one event at ``t`` [s]; raise `ChatteringError` past `PILE_LIMIT` in a pile."""
        self.times.append(t)
        self.kinds.append(kind)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        # A pile is a chain of events, each close to the last.
        self._chain = self._chain + 1 if t - self._last < self._window else 0
        self._last = t
        if self._chain > PILE_LIMIT:
            raise ChatteringError(
                f"{self._system}: {self._chain} commutations, each within "
                f"{self._window:.3g} s of the last, at t = {t:.9g} s ({kind}); "
                "the circuit chatters"
            )

    def log(self) -> EventLog:
        """The events as the result's `EventLog`."""
        return EventLog(np.array(self.times), self.kinds, self.counts)
