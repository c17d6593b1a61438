"""PWM modulators and the paper's damper control map.

PWM edges are *computed* from the carrier, never searched for: for every period the
switch-on and switch-off instants of each gate follow from its duty, the alignment, the
duty resolution and the dead time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cosim.errors import ParameterError
from cosim.parameters import check_value

__all__ = ["PWM", "ControlMap", "SCHEMES", "Window"]

#: Damping schemes of the paper: 1 dynamic, 2 regenerative, 3 hybrid; plus a smooth map.
SCHEMES = ("dynamic", "regenerative", "hybrid", "smooth")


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
        check_value("pwm.frequency", self.frequency, 0.0, lower_open=True, unit="Hz")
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


@dataclass(frozen=True)
class ControlMap:
    """The paper's single-input damper command ``u -> (D_r, D_d)``.

    Parameters
    ----------
    scheme : {"dynamic", "regenerative", "hybrid", "smooth"}
        ``dynamic`` (Scheme 1): ``D_r = 1``, ``D_d = u``; ``regenerative`` (Scheme 2):
        ``D_r = u``, ``D_d = 0``; ``hybrid`` (Scheme 3): the piecewise map of paper
        eq. (D1D2); ``smooth``: a differentiable map with the same ``d(u) = d̄3 u`` (see
        `smooth_duties`).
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

    def duties(self, u: float) -> tuple[float, float]:
        """Duty cycles ``(D_r, D_d)`` for command ``u`` in [0, 1]."""
        u = check_value("u", u, 0.0, 1.0)
        if self.scheme == "dynamic":
            return (1.0, u)
        if self.scheme == "regenerative":
            return (u, 0.0)
        if self.scheme == "hybrid":
            if u <= self.u_r:
                return (u / self.u_r, 0.0)
            return (1.0, (u - self.u_r) / (1.0 - self.u_r))
        return self.smooth_duties(u)

    def smooth_duties(self, u: float) -> tuple[float, float]:
        """A smooth map keeping ``d = d̄2 D_r + α d̄3 D_d = d̄3 u`` exactly.

        With ``d̄2 = (1 − α) d̄3``: ``D_r = tanh(c u) / tanh(c)`` rises smoothly to 1 and
        ``D_d = (u − (1 − α) D_r) / α`` supplies the rest. The steepness ``c`` solves
        ``c / tanh(c) = 1 / (1 − α)``, the largest value for which ``D_d >= 0`` for all u
        (``D_d`` then starts with zero slope and is convex).
        """
        a = self.alpha
        c = self._smooth_steepness(a)
        dr = math.tanh(c * u) / math.tanh(c)
        dd = (u - (1.0 - a) * dr) / a
        return (dr, min(max(dd, 0.0), 1.0))

    @staticmethod
    def _smooth_steepness(alpha: float) -> float:
        target = 1.0 / (1.0 - alpha)
        c = math.sqrt(3.0 * (target - 1.0)) + 1e-12  # c/tanh(c) ~ 1 + c^2/3 for small c
        for _ in range(60):
            th = math.tanh(c)
            f = c / th - target
            df = (th - c * (1.0 - th * th)) / (th * th)
            c -= f / df
        return c
