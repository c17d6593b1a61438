"""The paper's mechanisms, each stated once symbolically.

Sources: Wu & Howard, *A Hybrid Dynamic-regenerative Damping Scheme for Energy
Regeneration in Variable Impedance Actuators* (the paper): §Evaluation (simple pendulum,
MACCEPA-VD) and §Experiment (test rig).
"""

from __future__ import annotations

import math

import sympy as sp

from cosim.errors import ParameterError
from cosim.mechanism import InputSpec, Mechanism
from cosim.parameters import Parameter

__all__ = ["ideal_via_pendulum", "maccepa_vd", "coupled_shafts"]

PI = math.pi


def _p(mech: str, name: str, value: float, unit: str, description: str, source: str, **kw):
    return Parameter(f"{mech}.{name}", value, unit, description, source, **kw)


def ideal_via_pendulum(
    *,
    mass: float = 1.0,
    length: float = 1.0,
    friction: float = 0.01,
    max_stiffness: float = 200.0,
    name: str = "link",
) -> Mechanism:
    """Pendulum actuated by an ideal VIA (paper eq. simple-pendulum).

    ``m l² q̈ + b q̇ = k̄ u2 (u1 − q) + τ_damper``: the paper's equation has no gravity
    term, and its damping torque is ``d(u3)·q̇`` (the printed equation omits ``q̇``).

    Parameters
    ----------
    mass : float
        m [kg] (paper: 1 kg).
    length : float
        l [m] (paper: 1 m).
    friction : float
        Viscous friction b [N·m·s/rad] (paper: 0.01).
    max_stiffness : float
        k̄ [N·m/rad] (paper: 200).
    """
    src = "paper §Evaluation, simple pendulum"
    params = [
        _p(name, "mass", mass, "kg", "pendulum mass", src, lower=0, lower_open=True),
        _p(name, "length", length, "m", "pendulum length", src, lower=0, lower_open=True),
        _p(name, "friction", friction, "N·m·s/rad", "viscous friction b", src, lower=0),
        _p(name, "max_stiffness", max_stiffness, "N·m/rad", "maximum stiffness k̄", src, lower=0),
    ]
    q, qd = sp.symbols(f"{name}.q {name}.q_dot", real=True)
    m, ll, b, kbar = (sp.Symbol(p.name, real=True) for p in params)
    u1, u2 = sp.symbols("u1 u2", real=True)
    k = kbar * u2
    spring = k * (u1 - q)
    return Mechanism(
        name=name,
        states=[q, qd],
        units={q: "rad", qd: "rad/s"},
        shaft_speed=qd,
        shaft_inertia=m * ll**2,
        shaft_torque=spring - b * qd,
        rhs={q: qd},
        inputs=[
            InputSpec("u1", -PI / 2, PI / 2, "rad", "VIA equilibrium position", PI / 3),
            InputSpec("u2", 0.0, 1.0, "1", "VIA stiffness command, k = k̄ u2", 0.5),
        ],
        parameters=params,
        work={"actuator": spring * qd},
        dissipation={"friction": b * qd**2},
        stored={"kinetic": m * ll**2 * qd**2 / 2},
        signals={"stiffness": (k, "N·m/rad"), "spring_torque": (spring, "N·m")},
        initial={q: 0.0, qd: 0.0},
    )


_MACCEPA_SOURCES = {
    "paper": "paper §MACCEPA-VD, Fig. MACCEPA-VD caption",
    "hardware": "hardware structure (off by default)",
    "paper_servo": "paper §MACCEPA-VD (critically damped servos: ζ = 1); hardware: fit",
}
_POSITIVE = {"lower": 0, "lower_open": True}
#: The MACCEPA-VD's parameters in `maccepa_vd`'s order: quantity, default value [unit],
#: unit, description, source (a key of _MACCEPA_SOURCES), admissible range.
_MACCEPA_PARAMETERS = [
    ("lever", 0.036, "m", "lever length B", "paper", _POSITIVE),
    ("base", 0.135, "m", "pivot distance C", "paper", _POSITIVE),
    ("drum_radius", 0.015, "m", "pretension drum radius r", "paper", {"lower": 0}),
    ("spring_constant", 394.0, "N/m", "spring constant κ", "paper", {"lower": 0}),
    ("inertia", 0.0015, "kg·m²", "link inertia m", "paper", _POSITIVE),
    ("friction", 0.0023, "N·m·s/rad", "link viscous friction b", "paper", {"lower": 0}),
    ("servo_bandwidth", 30.0, "1/s", "servo bandwidth β", "paper", _POSITIVE),
    (
        "servo_damping_ratio",
        1.0,
        "1",
        "servo damping ratio ζ",
        "paper_servo",
        {"lower": 0.05, "upper": 5},
    ),
    ("servo_dead_time", 0.0, "s", "servo dead time", "hardware", {"lower": 0, "upper": 0.5}),
    (
        "servo_slew_time",
        0.0,
        "s/rad",
        "servo slew time 1/ω_max",
        "hardware",
        {"lower": 0, "upper": 10},
    ),
    (
        "servo_slew_sharpness",
        2.0,
        "1",
        "servo slew clip sharpness n",
        "hardware",
        # n >= 2: |v s|^n has a finite derivative where the servo is on its target.
        {"lower": 2, "upper": 50},
    ),
    (
        "servo_offset",
        0.0,
        "rad",
        "equilibrium servo offset",
        "hardware",
        {"lower": -0.5, "upper": 0.5},
    ),
    ("coulomb_friction", 0.0, "N·m", "link Coulomb friction", "hardware", {"lower": 0, "upper": 1}),
]


def _servo(beta, zeta, slew, sharp, target, th, thd):
    """A servo's acceleration ``2 ζ β (v g − θ̇)``: its speed loop drives it towards the
    speed ``v = β e / (2 ζ)`` of the position error ``e``, clipped smoothly at 1/s by
    ``g = (1 + |v s|ⁿ)^(−1/n)`` (exactly 1 when the slew time s = 0; n = 2 is a soft
    knee, a large n a hard clip). At ζ = 1 and s = 0 this is the paper's critically
    damped ``β² e − 2 β θ̇``."""
    e = target - th
    v = beta * e / (2 * zeta)
    g = (1 + ((v * slew) ** 2) ** (sharp / 2)) ** (-1 / sharp)
    return 2 * zeta * beta * (v * g - thd)


def _maccepa_spring_torque(B, C, r, kappa, phi, th2):
    """τ_s = κ B C sin φ (1 + (r θ2 − |C − B|) / A), A = sqrt(B² + C² − 2 B C cos φ), of
    the lever angle φ = θ1 − q [rad] and the pretension servo angle θ2 [rad]."""
    A = sp.sqrt(B**2 + C**2 - 2 * B * C * sp.cos(phi))
    return kappa * B * C * sp.sin(phi) * (1 + (r * th2 - sp.Abs(C - B)) / A)


def _maccepa_inputs(dead_time: str) -> list[InputSpec]:
    """The servo commands (delayed by the parameter ``dead_time``) and the load torque."""
    return [
        InputSpec(
            "u1", -PI / 3, PI / 3, "rad", "equilibrium servo command θ1*", PI / 4, delay=dead_time
        ),
        InputSpec(
            "u2", 0.0, PI / 3, "rad", "pretension servo command θ2*", PI / 6, delay=dead_time
        ),
        InputSpec("tau_ext", -10.0, 10.0, "N·m", "external load torque on the joint", 0.0),
    ]


def maccepa_vd(*, name: str = "link", **values: float) -> Mechanism:
    """MACCEPA with variable damping: the paper's six-state model.

    States ``(q, q̇, θ1, θ2, θ̇1, θ̇2)``; servos are second-order systems with
    bandwidth β, critically damped in the paper. Hobby servos add what the paper leaves
    out, each off at its default (the equations then reduce exactly to the paper's): a
    damping ratio ζ other than 1 (their position loops overshoot), a dead time τ_d on
    both commands (a shift of the held commands, applied where the schedule is built:
    exact, and no extra states), a slew-rate limit, a position offset δ of the
    equilibrium servo, and a Coulomb friction τ_c of the link. A servo is
    ``θ̈ = 2 ζ β (v g − θ̇)`` with ``v = β (θ* − θ) / (2 ζ)`` and
    ``g = (1 + |v s|ⁿ)^(−1/n)``: the speed v it would settle to passes a smooth clip
    at ``1/s`` (s: the slew time [s/rad], as servo datasheets give it; n its
    sharpness), smooth so that a fit sees smooth residuals. The spring torque is
    ``τ_s = κ B C sin(θ1 − q) (1 + (r θ2 − |C − B|) / A)`` with
    ``A = sqrt(B² + C² − 2 B C cos(θ1 − q))``. The stiffness is derived as
    ``k = −∂τ_s/∂q`` (signal ``stiffness``) rather than typed from the paper.

    Parameters
    ----------
    name : str
        The mechanism's name (prefix of its states and parameters).
    **values : float
        Parameter values by quantity, each defaulting to the paper's (or to 0, off, for
        the hardware additions); an unknown quantity is refused:
    lever : float
        B [m] (paper: 3.6 cm).
    base : float
        C [m] (paper: 13.5 cm).
    drum_radius : float
        r [m] (paper: 1.5 cm).
    spring_constant : float
        κ [N/m] (paper: 394).
    inertia : float
        Link inertia m [kg·m²] (paper: 0.0015), identified with the damper attached.
    friction : float
        Link viscous friction b [N·m·s/rad] (paper: 0.0023).
    servo_bandwidth : float
        β [1/s] (paper: 30).
    servo_damping_ratio : float
        ζ [1], in [0.05, 5] (paper: 1, critically damped; a hobby servo overshoots).
    servo_dead_time : float
        τ_d [s], in [0, 0.5] (0: none).
    servo_slew_time : float
        s = 1/ω_max [s/rad], in [0, 10] (0: no slew-rate limit).
    servo_slew_sharpness : float
        n [1], in [2, 50]: the knee of the slew clip (2: soft; a hobby servo's speed
        limit is closer to a hard clip, n of 8 or more).
    servo_offset : float
        δ [rad], in [-0.5, 0.5]: the equilibrium servo settles at θ1* + δ.
    coulomb_friction : float
        τ_c [N·m], in [0, 1]: link friction ``τ_c sign(q̇)`` (sticks below it).
    """
    defaults = {row[0]: row[1] for row in _MACCEPA_PARAMETERS}
    unknown = sorted(set(values) - set(defaults))
    if unknown:
        raise ParameterError(
            f"maccepa_vd: unknown parameter(s) {', '.join(unknown)}; accepted: "
            f"{', '.join(defaults)}"
        )
    values = {**defaults, **values}
    params = [
        _p(name, quantity, values[quantity], unit, description, _MACCEPA_SOURCES[src], **bounds)
        for quantity, _default, unit, description, src, bounds in _MACCEPA_PARAMETERS
    ]
    B, C, r, kappa, m, b, beta, zeta, dead, slew, sharp, offset, tau_c = (
        sp.Symbol(p.name, real=True) for p in params
    )
    q, qd, th1, th2, th1d, th2d = sp.symbols(
        f"{name}.q {name}.q_dot {name}.theta1 {name}.theta2 {name}.theta1_dot {name}.theta2_dot",
        real=True,
    )
    u1, u2, tau_ext = sp.symbols("u1 u2 tau_ext", real=True)
    tau_s = _maccepa_spring_torque(B, C, r, kappa, th1 - q, th2)
    stiffness = -sp.diff(tau_s, q)
    direction = sp.Symbol(f"{name}.direction", real=True)

    friction = b * qd + tau_c * direction
    return Mechanism(
        name=name,
        states=[q, qd, th1, th2, th1d, th2d],
        units={q: "rad", qd: "rad/s", th1: "rad", th2: "rad", th1d: "rad/s", th2d: "rad/s"},
        shaft_speed=qd,
        shaft_inertia=m,
        shaft_torque=tau_s - friction - tau_ext,
        rhs={
            q: qd,
            th1: th1d,
            th2: th2d,
            th1d: _servo(beta, zeta, slew, sharp, u1 + offset, th1, th1d),
            th2d: _servo(beta, zeta, slew, sharp, u2, th2, th2d),
        },
        inputs=_maccepa_inputs(dead.name),
        parameters=params,
        work={"actuator": tau_s * qd, "external": -tau_ext * qd},
        dissipation={"friction": friction * qd},
        stored={"kinetic": m * qd**2 / 2},
        signals={"stiffness": (stiffness, "N·m/rad"), "spring_torque": (tau_s, "N·m")},
        initial={s: 0.0 for s in (q, qd, th1, th2, th1d, th2d)},
    )


def coupled_shafts(*, gear_coupling: float = 1.0, name: str = "shaft") -> Mechanism:
    """The test rig's mechanics: two gearhead outputs coupled 1:1 by spur gears.

    The shaft has no inertia or friction of its own; both motors add their reflected
    rotor inertia and friction (paper §Experiment).

    Parameters
    ----------
    gear_coupling : float
        Spur-gear ratio between the two output shafts [1] (paper: 1).
    """
    src = "paper §Experiment"
    params = [
        _p(name, "gear_coupling", gear_coupling, "1", "spur-gear ratio", src, lower=1, upper=1)
    ]
    angle, speed = sp.symbols(f"{name}.angle {name}.speed", real=True)
    return Mechanism(
        name=name,
        states=[angle, speed],
        units={angle: "rad", speed: "rad/s"},
        shaft_speed=speed,
        shaft_inertia=sp.Integer(0),
        shaft_torque=sp.Integer(0),
        rhs={angle: speed},
        parameters=params,
        initial={angle: 0.0, speed: 0.0},
    )
