"""Event rules shared by every engine and the FMU export.

One home for the margins that keep a located event from firing again at once on
rounding error, for the diode-consistency search (`consistent_diodes`, `search_diodes`:
one flip order, one termination rule) and for the shaft's stick/slip rule
(`shaft_mode`, `breakaway`, `stop_margin`, `breakaway_margins`). The switched engine
(both paths), the averaged engine, the periodic-steady-state search and the generated
FMU C read them from here.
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
    "diode_flip_limit",
    "search_diodes",
    "diode_margins",
    "consistent_diodes",
    "shaft_mode",
    "breakaway",
    "stop_margin",
    "breakaway_margins",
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
#: ``diode_flip_limit(nd)`` flips (``4 nd + 8``, never more than MAX_DIODE_FLIPS) before
#: the circuit is declared chattering.
DIODE_CURRENT_UNIT = 1e-3
MAX_DIODE_FLIPS = 200


def diode_violation(on, forward_current, overvoltage):
    """How far diodes are from consistency: positive, inconsistent; the largest flips first.

    The one rule of every engine (the C kernel and the FMUs include it as
    ``cosim/native/diode_rule.h``): a conducting diode or clamp is violated by reverse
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


def diode_flip_limit(n_diodes: int) -> int:
    """Most flips one diode-consistency search makes before it declares chattering.

    ``4 nd + 8`` (each diode may need to flip more than once when flipping one changes
    another's current; a few spare flips for clamps), capped at `MAX_DIODE_FLIPS`.
    """
    return min(4 * int(n_diodes) + 8, MAX_DIODE_FLIPS)


def search_diodes(violations, bits: int, n_diodes: int, system: str, t: float):
    """The diode-consistency search of every Python path: the most violated flips first.

    Parameters
    ----------
    violations : callable
        ``violations(bits) -> (viol, payload)``: `diode_violation` of every diode in the
        pattern ``bits`` (bit ``j``: diode ``j`` conducts), and whatever the caller
        wants back with the consistent pattern (its configuration).
    bits : int
        Pattern to start from.
    n_diodes : int
        Number of diodes and clamps.
    system : str
        Name of the system, for the error message.
    t : float
        Instant [s], for the error message.

    Returns
    -------
    tuple
        ``(bits, payload)`` of the first pattern with no positive violation.

    Raises
    ------
    ChatteringError
        After `diode_flip_limit` flips without a consistent pattern.
    """
    limit = diode_flip_limit(n_diodes)
    flips = 0
    while True:
        viol, payload = violations(bits)
        if n_diodes == 0:
            return bits, payload
        j = int(np.argmax(viol))
        if not viol[j] > 0.0:
            return bits, payload
        if flips == limit:
            raise ChatteringError(
                f"{system}: no consistent diode/clamp state at t = {t:.9g} s after "
                f"{flips} flips (the circuit chatters)"
            )
        bits ^= 1 << j
        flips += 1


def diode_margins(cs, z: np.ndarray, cfg, diodes) -> np.ndarray:
    """Consistency margin of every diode/clamp of ``cs`` at the circuit solution ``z``.

    Minus `diode_violation`: a conducting one must carry forward current, a blocking one
    see less than its threshold; all >= 0: consistent.

    Parameters
    ----------
    cs : cosim.compiled.CompiledSystem
        The compiled system.
    z : numpy.ndarray
        Node voltages then branch currents of configuration ``cfg`` [V, A].
    cfg : cosim.circuit.Configuration
        The configuration ``z`` solves.
    diodes : sequence of bool
        Conducting, per diode/clamp.
    """
    cc = cs.circuit
    k = np.asarray(cc.diode_index, dtype=int)
    i = z[cc.nv + k]
    v = cfg.v_rows[k] @ z
    return -diode_violation(np.asarray(diodes, dtype=bool), i, v - cc.e_states[k, 1])


def consistent_diodes(cs, X: np.ndarray, gates: dict[str, bool], diodes, t: float = 0.0):
    """Diode states consistent with the state ``X`` under ``gates`` (`search_diodes`).

    Parameters
    ----------
    cs : cosim.compiled.CompiledSystem
        The compiled system.
    X : numpy.ndarray
        Full state [SI].
    gates : dict
        Gate name -> on.
    diodes : sequence of bool
        Diode states to start the search from.
    t : float
        Instant [s] (time-dependent sources; the error message).

    Returns
    -------
    tuple
        ``(diodes, cfg)``: the consistent states (tuple of bool) and their configuration.
    """
    cc = cs.circuit
    nd = len(diodes)

    def violations(bits: int):
        d = tuple(bool((bits >> j) & 1) for j in range(nd))
        cfg = cc.configuration(cs.key(gates, d))
        z = cfg.G @ X + cfg.h
        if cc.time_dependent:
            z = z + cfg.emf_response @ cc.source_emf_at(t)
        return -diode_margins(cs, z, cfg, d), (d, cfg)

    start = sum(1 << j for j, on in enumerate(diodes) if on)
    _, (d, cfg) = search_diodes(violations, start, nd, cs.system.name, t)
    return d, cfg


# -- the shaft's stick / slip rule ------------------------------------------------------
def shaft_mode(speed: float) -> int:
    """Mode of a shaft at ``speed`` [rad/s]: +1 / -1 moving, 0 held (a shaft at rest
    starts held; the break-away rule decides at once whether it moves)."""
    return 0 if speed == 0.0 else (1 if speed > 0.0 else -1)


def breakaway(a_forward: float, a_backward: float) -> int:
    """The mode a held shaft takes: +1 if it would accelerate forwards with friction
    acting backwards (``a_forward`` [rad/s²] beyond `A_HYST`), -1 if backwards
    (``a_backward`` below ``-A_HYST``), 0 if friction holds it."""
    if a_forward > A_HYST:
        return 1
    if a_backward < -A_HYST:
        return -1
    return 0


def stop_margin(mode: int, speed):
    """Guard of a moving shaft (mode ±1): positive while it moves, crossing zero downwards
    where its speed [rad/s] reaches zero. Offset by `W_HYST`: a shaft that broke away at
    zero speed starts on the root, and must not stop again there at once."""
    return mode * speed + W_HYST


def breakaway_margins(a_forward, a_backward):
    """Guards of a held shaft: ``(forward, backward)``, each crossing zero where
    `breakaway` would leave mode 0 (the forward one upwards, the backward one downwards)."""
    return a_forward - A_HYST, a_backward + A_HYST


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
