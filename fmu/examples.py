"""A small switched model written directly as a `SwitchedModelSpec`, with its closed form.

``rl_pwm``: an RL circuit driven by an edge-aligned PWM voltage; the duty is a held input
latched at each period start, the gate edges are time events. It shows how a model of
one's own becomes an FMU (`cosim.fmu.build_fmu`), and the runtime's tests compare its
FMUs with `rl_pwm_current`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import sympy as sp

from .spec import Input, Output, Parameter, PwmGate, State, Switch, SwitchedModelSpec

#: Parameter values of `rl_pwm_spec`: R [Ω], L [H], V [V], PWM period T [s].
RL_PWM = {"R": 10.0, "L": 1e-2, "V": 12.0, "T": 1e-3}


def rl_pwm_spec(name: str = "rl_pwm") -> SwitchedModelSpec:
    """The RL circuit with a PWM voltage source, L di/dt = g V - R i, g the gate (0 or 1).

    Parameters
    ----------
    name : str
        Model name (the FMU's model identifier).

    Returns
    -------
    SwitchedModelSpec
        States ``i`` [A]; parameters R, L, V, T (`RL_PWM`); held input ``duty`` [1];
        outputs ``current`` [A] and ``v_source`` [V].
    """
    i, R, L, V, T, d, g = sp.symbols("i R L V T d g")
    return SwitchedModelSpec(
        name=name,
        description="RL circuit driven by an edge-aligned PWM voltage",
        states=[State(i, 0.0, "A", "inductor current")],
        derivatives=[(g * V - R * i) / L],
        parameters=[
            Parameter(R, RL_PWM["R"], "Ohm", "resistance", lower=0.0, lower_open=True),
            Parameter(L, RL_PWM["L"], "H", "inductance", lower=0.0, lower_open=True),
            Parameter(V, RL_PWM["V"], "V", "supply voltage"),
            Parameter(T, RL_PWM["T"], "s", "PWM period", lower=0.0, lower_open=True),
        ],
        inputs=[Input(d, 0.5, "1", "duty cycle", lower=0.0, upper=1.0, sampled=True, name="duty")],
        outputs=[
            Output("current", i, "A", "inductor current"),
            Output("v_source", g * V, "V", "PWM voltage"),
        ],
        switches=[Switch("gate", g, gate=PwmGate(period=T, on=0, off=d * T))],
        sample_period=T,
    )


def rl_pwm_current(
    t: float, duties: Sequence[float], *, R: float = RL_PWM["R"], i0: float = 0.0
) -> float:
    """Closed-form current [A] of `rl_pwm_spec` at time ``t`` [s] from ``i0`` at 0 s.

    Parameters
    ----------
    t : float
        Time [s], at most ``len(duties)`` periods.
    duties : sequence of float
        The duty of each period (held from its start).
    R : float
        Resistance [Ω].
    i0 : float
        Initial current [A].
    """
    tau, T, v_r = RL_PWM["L"] / R, RL_PWM["T"], RL_PWM["V"] / R
    i = i0
    k = 0
    while k * T < t - 1e-15:
        d = duties[k]
        on = min(d * T, t - k * T)
        i = v_r + (i - v_r) * math.exp(-on / tau)
        off = min(T, t - k * T) - d * T
        if off > 0.0:
            i *= math.exp(-off / tau)
        k += 1
    return i
