"""PWM modulators and the paper's damper control map.

PWM edges are *computed* from the carrier, never searched for: for every period the
switch-on and switch-off instants of each gate follow from its duty, the alignment, the
duty resolution and the dead time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from cosim.errors import ParameterError
from cosim.parameters import check_value

__all__ = ["PWM", "ControlMap", "SCHEMES", "MAX_FREQUENCY", "Window", "check_frequency"]

#: Damping schemes of the paper: 1 dynamic, 2 regenerative, 3 hybrid; plus a smooth map.
SCHEMES = ("dynamic", "regenerative", "hybrid", "smooth")

#: Highest PWM carrier frequency the device models support [Hz]. Their switching
#: transitions (gate charge, rise and fall times, reverse recovery) are not modelled:
#: switches change state instantly, which holds while a period is long against them.
MAX_FREQUENCY = 1e6


def check_frequency(value: object, name: str = "pwm.frequency") -> float:
    """``value`` as a PWM frequency in ``(0, MAX_FREQUENCY]`` [Hz], or a one-line error."""
    try:
        return check_value(name, value, 0.0, MAX_FREQUENCY, lower_open=True, unit="Hz")
    except ParameterError as exc:
        raise ParameterError(
            f"{exc} (the device models' switching transitions are not modelled, so "
            f"frequencies above {MAX_FREQUENCY:g} Hz are not supported)"
        ) from None


class Window(float):
    """A gate's on-time laid from the period start: on over ``[start, stop)`` of the period.

    Its float value is the duty ``stop - start`` [1], so code that reads a duty reads
    this one; `PWM.on_interval` places it (gate logics whose gates switch on after the
    period start, see `cosim.models.dampers.GateTable`).

    Parameters
    ----------
    start, stop : float
        Window bounds as fractions of the period, ``0 <= start <= stop <= 1`` [1].
    """

    start: float
    stop: float

    def __new__(cls, start: float, stop: float) -> Window:
        start, stop = float(start), float(stop)
        if not 0.0 <= start <= stop <= 1.0:
            raise ParameterError(
                f"gate window [{start:g}, {stop:g}) must lie in [0, 1] with start <= stop"
            )
        w = super().__new__(cls, stop - start)
        w.start, w.stop = start, stop
        return w

    def __repr__(self) -> str:
        return f"Window({self.start!r}, {self.stop!r})"

    def __reduce__(self):
        return (Window, (self.start, self.stop))


@dataclass(frozen=True)
class PWM:
    """A PWM carrier shared by the gates of one damper.

    Parameters
    ----------
    frequency : float
        Carrier frequency [Hz], > 0.
    resolution_bits : int or None
        Duty resolution; duties are rounded to multiples of ``1 / (2**bits - 1)`` as an
        8-bit Arduino ``analogWrite`` does (None: exact duties).
    alignment : {"edge", "center"}
        Edge-aligned pulses start at the period start; center-aligned (phase-correct)
        pulses are centred in the period.
    dead_time : float
        Delay of every switch-on edge [s], >= 0 and below one period.
    """

    frequency: float
    resolution_bits: int | None = None
    alignment: str = "edge"
    dead_time: float = 0.0

    def __post_init__(self) -> None:
        check_frequency(self.frequency)
        if self.resolution_bits is not None:
            if not isinstance(self.resolution_bits, int) or not 1 <= self.resolution_bits <= 32:
                raise ParameterError(
                    f"pwm.resolution_bits = {self.resolution_bits!r} is out of range; "
                    "accepted: an integer in [1, 32] or None"
                )
        if self.alignment not in ("edge", "center"):
            raise ParameterError(
                f"pwm.alignment = {self.alignment!r}; accepted: 'edge' or 'center'"
            )
        check_value(
            "pwm.dead_time", self.dead_time, 0.0, 1.0 / self.frequency, upper_open=True, unit="s"
        )

    @property
    def period(self) -> float:
        """Carrier period [s]."""
        return 1.0 / self.frequency

    def quantize(self, duty: float) -> float:
        """Duty as the modulator realises it (rounded to the resolution) [1]."""
        if self.resolution_bits is None:
            return duty
        steps = 2**self.resolution_bits - 1
        return round(duty * steps) / steps

    def on_interval(self, duty: float) -> tuple[float, float]:
        """On interval ``(t_on, t_off)`` of one gate within a period, from the period start [s].

        ``t_on == t_off`` means the gate stays off; ``(0, period)`` means always on. A
        `Window` is placed from the period start (its bounds quantised as duties), the
        dead time delaying its switch-on edge.
        """
        T = self.period
        if isinstance(duty, Window):
            a, b = self.quantize(duty.start), self.quantize(duty.stop)
            if b <= a:
                return (0.0, 0.0)
            if a <= 0.0 and b >= 1.0:
                return (0.0, T)
            on = a * T + self.dead_time
            return (min(on, b * T), b * T)
        d = self.quantize(duty)
        if d <= 0.0:
            return (0.0, 0.0)
        if d >= 1.0:
            return (0.0, T)
        if self.alignment == "edge":
            on, off = 0.0, d * T
        else:
            on, off = 0.5 * (1.0 - d) * T, 0.5 * (1.0 + d) * T
        on = min(on + self.dead_time, off)
        return (on, off)

    def edges(
        self, duties: dict[str, float], t_start: float = 0.0
    ) -> tuple[list[float], dict[str, tuple[float, float]]]:
        """Switching instants of one period and every gate's on interval [s].

        Parameters
        ----------
        duties : dict
            Gate name -> duty in [0, 1] (or a `Window`).
        t_start : float
            Start of the period [s].

        Returns
        -------
        cuts : list of float
            Sorted distinct instants in ``[t_start, t_start + period]`` [s] where some gate
            switches, with both period bounds.
        intervals : dict
            Gate name -> ``(t_on, t_off)`` [s], absolute.
        """
        intervals = {}
        for g, d in duties.items():
            on, off = self.on_interval(d)
            intervals[g] = (t_start + on, t_start + off)
        cuts = {t_start, t_start + self.period}
        for iv in intervals.values():
            cuts.update(iv)
        return sorted(cuts), intervals

    @staticmethod
    def gates_at(intervals: dict[str, tuple[float, float]], t: float) -> dict[str, bool]:
        """Which gates are on at ``t`` [s], from their on ``intervals`` [s] (see `edges`)."""
        return {g: on <= t < off for g, (on, off) in intervals.items()}

    def pattern(self, duties: dict[str, float]) -> list[tuple[dict[str, bool], float]]:
        """Gate patterns of one period and the fraction of the period each lasts.

        Parameters
        ----------
        duties : dict
            Gate name -> duty in [0, 1] (or a `Window`).

        Returns
        -------
        list of (dict, float)
            ``(gate states, fraction)``, one entry per distinct pattern; fractions sum to one.
        """
        cuts, intervals = self.edges(duties)
        out: dict[tuple, float] = {}
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if b > a:
                key = tuple(self.gates_at(intervals, 0.5 * (a + b)).items())
                out[key] = out.get(key, 0.0) + (b - a) / self.period
        return [(dict(k), f) for k, f in out.items()]


@dataclass(frozen=True)
class ControlMap:
    """The paper's single-input damper command ``u -> (D_r, D_d)``.

    Parameters
    ----------
    scheme : {"dynamic", "regenerative", "hybrid", "smooth"}
        ``dynamic`` (Scheme 1): ``D_r = 1``, ``D_d = u``; ``regenerative`` (Scheme 2):
        ``D_r = u``, ``D_d = 0``; ``hybrid`` (Scheme 3): the piecewise map of paper
        eq. (D1D2); ``smooth``: a differentiable map with the same ``d(u) = d̄3 u`` (see
        `smooth_steepness`).
    u_r : float
        Hand-over point of the hybrid map, in (0, 1) [1] (paper: 0.5; ``d(u) = d̄3 u``
        holds when ``u_r = 1 − α``).
    alpha : float
        ``R_l / (R_m + R_l)`` of the damper [1], used by the smooth map only.
    """

    scheme: str = "hybrid"
    u_r: float = 0.5
    alpha: float = 0.5

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ParameterError(
                f"scheme = {self.scheme!r} is unknown; accepted: {', '.join(SCHEMES)}"
            )
        check_value("control.u_r", self.u_r, 0.0, 1.0, lower_open=True, upper_open=True)
        check_value("control.alpha", self.alpha, 0.0, 1.0, lower_open=True, upper_open=True)

    def duty_expressions(self, u: sp.Symbol, u_r: sp.Expr | None = None) -> tuple[sp.Expr, sp.Expr]:
        """``(D_r, D_d)`` as sympy expressions of the command ``u`` [1].

        The one definition of the map: `duties` evaluates it, the optimiser
        differentiates it and the FMU export prints it to C. ``u_r`` may be a symbol (a
        tunable hand-over point); by default it is this map's value. No clamp is needed:
        every scheme maps [0, 1] into [0, 1]² exactly (for the smooth map see
        `smooth_steepness`); `duties` clamps only against rounding.
        """
        if self.scheme == "dynamic":
            return sp.Integer(1), u
        if self.scheme == "regenerative":
            return u, sp.Integer(0)
        if self.scheme == "hybrid":
            ur = sp.Float(self.u_r) if u_r is None else u_r
            return (
                sp.Piecewise((u / ur, u <= ur), (sp.Integer(1), True)),
                sp.Piecewise((sp.Integer(0), u <= ur), ((u - ur) / (1 - ur), True)),
            )
        a = sp.Float(self.alpha)
        c = sp.Float(self.smooth_steepness(self.alpha))
        dr = sp.tanh(c * u) / sp.tanh(c)
        return dr, (u - (1 - a) * dr) / a

    @cached_property
    def _duty_function(self):
        u = sp.Symbol("u", real=True)
        return sp.lambdify([u], self.duty_expressions(u), "math")

    def duties(self, u: float) -> tuple[float, float]:
        """Duty cycles ``(D_r, D_d)`` for command ``u`` in [0, 1] (see `duty_expressions`)."""
        u = check_value("u", u, 0.0, 1.0)
        dr, dd = self._duty_function(u)
        return (min(max(float(dr), 0.0), 1.0), min(max(float(dd), 0.0), 1.0))

    @staticmethod
    def smooth_steepness(alpha: float) -> float:
        """Steepness ``c`` of the smooth map: the root of ``c / tanh(c) = 1 / (1 − α)``.

        The smooth map keeps ``d = d̄2 D_r + α d̄3 D_d = d̄3 u`` exactly (with
        ``d̄2 = (1 − α) d̄3``): ``D_r = tanh(c u) / tanh(c)`` rises smoothly to 1 and
        ``D_d = (u − (1 − α) D_r) / α`` supplies the rest. This ``c`` is the largest for
        which ``D_d >= 0`` for all u (``D_d`` then starts with zero slope and is convex).
        """
        target = 1.0 / (1.0 - alpha)
        c = math.sqrt(3.0 * (target - 1.0)) + 1e-12  # c/tanh(c) ~ 1 + c^2/3 for small c
        for _ in range(60):
            th = math.tanh(c)
            f = c / th - target
            df = (th - c * (1.0 - th * th)) / (th * th)
            c -= f / df
        return c
