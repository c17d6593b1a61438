"""The paper's three systems, each defined once.

Every parameter carries its SI unit and its source: the paper (Wu & Howard, hybrid
dynamic-regenerative damping for VIAs) or a datasheet (maxon A-max 22 110125, IRF520,
IRF9520, Arduino Mega 2560), or a stated cosim choice where the paper is silent.

Copy one of these functions to build your own variant: another motor, other MOSFETs, a
`Battery` or `Supercapacitor` instead of the load resistor.
"""

from __future__ import annotations

from cosim.models import mechanisms
from cosim.models.components import DCMotor, Resistor, VoltageSource
from cosim.models.dampers import (
    IRF520,
    IRF9520,
    NEAR_IDEAL_SWITCH,
    bridge_gate_logic,
    hybrid_bridge,
)

from cosim.circuit import Circuit
from cosim.control import PWM, ControlMap
from cosim.mechanism import Mechanism
from cosim.system import Damper, System

__all__ = [
    "test_rig",
    "pendulum_ideal_via",
    "maccepa_vd",
    "amax22",
    "ARDUINO_PWM_HZ",
    "MACCEPA_RIG",
]

#: Arduino Mega 2560 pins 5 and 6: 490.2 Hz phase-correct (centre-aligned) 8-bit PWM.
ARDUINO_PWM_HZ = 490.2

AMAX22 = "maxon A-max 22 110125 datasheet (24 V winding)"
AMAX22_RESISTANCE = 21.2  # terminal resistance [Ω]
#: No-load current 8.81 mA at the torque constant 21.2 mN·m/A: 0.187 mN·m of friction.
AMAX22_FRICTION = 0.0212 * 8.81e-3


def amax22(
    name: str,
    pos: str,
    neg: str,
    *,
    gear_ratio: float = 20.0,
    mode: str = "generator",
    gear_efficiency: float = 1.0,
    friction: bool = True,
) -> DCMotor:
    """A maxon A-max 22 110125 with an ideal gearhead (paper §Experiment: n_d = 20).

    R = 21.2 Ω, k_t = k_b = 21.2 mN·m/A, L = 1.37 mH (L/R = 64.6 µs), rotor inertia
    4.2 g·cm²; Coulomb friction from the no-load current (8.81 mA). A maxon GP 22 L of
    19.22:1 with efficiency about 0.70 is the likely real gearhead; the paper assumes an
    ideal one.
    """
    return DCMotor(
        name,
        pos,
        neg,
        resistance=AMAX22_RESISTANCE,
        inductance=1.37e-3,
        torque_constant=0.0212,
        gear_ratio=gear_ratio,
        gear_efficiency=gear_efficiency,
        rotor_inertia=4.2e-7,
        coulomb_friction=AMAX22_FRICTION if friction else 0.0,
        mode=mode,
        source=AMAX22,
    )


def _on_hybrid_bridge(
    name: str,
    description: str,
    circuit: Circuit,
    mechanism: Mechanism,
    *,
    alpha: float,
    pwm: PWM,
    u: float,
) -> System:
    """A system whose motor ``damper`` sits on the hybrid H-bridge into ``load``, under
    the paper's hybrid map with u_r = 0.5 and ``alpha`` = R_l / (R_m + R_l) [1]."""
    control = ControlMap("hybrid", 0.5, alpha)
    return System(
        name=name,
        description=description,
        circuit=circuit,
        mechanism=mechanism,
        damper=Damper("damper", "load", control, bridge_gate_logic),
        pwm=pwm,
        u=u,
    )


def test_rig(
    *,
    f_pwm: float = ARDUINO_PWM_HZ,
    u: float = 0.5,
    load_resistance: float = 25.0,
    supply_voltage: float = 10.0,
    resolution_bits: int | None = 8,
) -> System:
    """The paper's damping test rig (§Experiment).

    A driver motor on ``V_bb = 10 V`` turns a damper motor through 1:1 spur gears; both
    are A-max 22 110125 with n_d = 20 gearheads. The damper sits on the hybrid
    H-bridge (S1, S2: back-to-back IRF520 pairs; S3, S4: IRF9520) with a 25 Ω load.
    PWM: the Arduino Mega's 490.2 Hz, centre-aligned, 8-bit duty.
    """
    exp = "paper §Experiment"
    supply = VoltageSource("supply", "vbb", "0", supply_voltage)
    driver = amax22("driver", "vbb", "0", mode="motor")
    damper = amax22("damper", "A", "B")
    load = Resistor("load", "X", "Y", load_resistance, role="load", source=exp + " (R_l = 25 Ω)")
    circuit = Circuit(
        [supply, driver, *hybrid_bridge(damper, load, s12=IRF520, s34=IRF9520)], ground=("0", "Y")
    )
    return _on_hybrid_bridge(
        "test_rig",
        "Damping test rig of the paper's experiment: driver motor on 10 V turning the damper "
        "motor (A-max 22, n = 20) on the hybrid H-bridge with R_l = 25 Ω.",
        circuit,
        mechanisms.coupled_shafts(),
        alpha=load_resistance / (AMAX22_RESISTANCE + load_resistance),
        pwm=PWM(f_pwm, resolution_bits=resolution_bits, alignment="center"),
        u=u,
    )


def pendulum_ideal_via(*, f_pwm: float = 20e3, u: float = 0.5) -> System:
    """The simple pendulum with an ideal VIA (paper §Evaluation, simple pendulum).

    The paper gives only d̄3 = 50 N·m·s/rad, d̄2 = 25 N·m·s/rad and α = 0.5 for its
    damper. cosim realises them with a motor of R_m = 2 Ω, k_t = 0.1 N·m/A behind a
    100:1 ideal gearhead (n²k²/R_m = 50) and R_l = R_m = 2 Ω (α = 0.5), inductance
    0.5 mH (L/R = 0.25 ms), no rotor inertia or friction, and 1 mΩ switches.
    """
    choice = "cosim choice realising the paper's d̄3 = 50, α = 0.5"
    r_m = r_l = 2.0  # [Ω]
    damper = DCMotor(
        "damper",
        "A",
        "B",
        resistance=r_m,
        inductance=0.5e-3,
        torque_constant=0.1,
        gear_ratio=100.0,
        source=choice,
    )
    load = Resistor("load", "X", "Y", r_l, role="load", source=choice)
    circuit = Circuit(
        hybrid_bridge(damper, load, s12=NEAR_IDEAL_SWITCH, s34=NEAR_IDEAL_SWITCH), ground=("Y",)
    )
    return _on_hybrid_bridge(
        "pendulum_ideal_via",
        "Simple pendulum (m = 1 kg, l = 1 m) with an ideal VIA, k = 200 u2, and a hybrid "
        "damper realising d̄3 = 50, d̄2 = 25 N·m·s/rad, α = 0.5.",
        circuit,
        mechanisms.ideal_via_pendulum(),
        alpha=r_l / (r_m + r_l),
        pwm=PWM(f_pwm),
        u=u,
    )


def maccepa_vd(*, f_pwm: float = 20e3, u: float = 0.5, variant: str = "test_rig_damper") -> System:
    """The MACCEPA-VD (paper §MACCEPA-VD) with a damper on the hybrid H-bridge.

    The paper does not give the MACCEPA-VD's damper. Variants: ``"test_rig_damper"``
    (A-max 22 110125, n = 20, R_l = 25 Ω, IRF520/IRF9520 as in the experiment) and
    ``"strong"`` (n = 50 with R_l = R_m, as in the authors' public simulation code).
    The damper's rotor inertia and friction are taken as included in the identified link
    inertia and friction.
    """
    if variant == "test_rig_damper":
        n, rl = 20.0, 25.0
    elif variant == "strong":
        n, rl = 50.0, AMAX22_RESISTANCE
    else:
        from cosim.errors import ParameterError

        raise ParameterError(
            f"variant = {variant!r} is unknown; accepted: 'test_rig_damper', 'strong'"
        )
    damper = DCMotor(
        "damper",
        "A",
        "B",
        resistance=AMAX22_RESISTANCE,
        inductance=1.37e-3,
        torque_constant=0.0212,
        gear_ratio=n,
        source=AMAX22,
    )
    load = Resistor("load", "X", "Y", rl, role="load", source=f"variant {variant}")
    circuit = Circuit(hybrid_bridge(damper, load), ground=("Y",))
    return _on_hybrid_bridge(
        "maccepa_vd",
        f"MACCEPA with variable damping (paper §MACCEPA-VD), damper variant {variant!r}: "
        f"A-max 22, n = {n:g}, R_l = {rl:g} Ω on the hybrid H-bridge.",
        circuit,
        mechanisms.maccepa_vd(),
        alpha=rl / (AMAX22_RESISTANCE + rl),
        pwm=PWM(f_pwm),
        u=u,
    )


#: Registry used by the CLI: name -> factory.
#: The MACCEPA-VD rig as its authors give it for their published reaching records
#: (FrankieWOO/EOC), by cosim parameter name [SI]: PWM on the Arduino's pins, a 40:1
#: gearhead, a 25.3 Ω load, the link's identified inertia, friction and servo bandwidth.
MACCEPA_RIG = {
    "pwm.frequency": ARDUINO_PWM_HZ,
    "damper.gear_ratio": 40.0,
    "load.resistance": 25.3,
    "link.inertia": 0.00319,
    "link.friction": 0.004,
    "link.servo_bandwidth": 25.0,
}

SYSTEMS = {"test_rig": test_rig, "pendulum_ideal_via": pendulum_ideal_via, "maccepa_vd": maccepa_vd}
