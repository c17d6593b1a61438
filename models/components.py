"""The component library: circuit elements with validated SI parameters.

Each element states its constitutive law once, as branches with symbolic values (see
`cosim.circuit`). Numeric assembly, the averaged model, SPICE netlists and FMU code are
all derived from these branches.
"""

from __future__ import annotations

import math

import sympy as sp

from cosim.circuit import Branch, Element
from cosim.errors import ParameterError
from cosim.parameters import Parameter

__all__ = [
    "Resistor",
    "Inductor",
    "Capacitor",
    "VoltageSource",
    "Diode",
    "Mosfet",
    "BidirectionalSwitch",
    "DCMotor",
    "Battery",
    "Supercapacitor",
    "MosfetRatings",
    "SATURATION_RESISTANCE_FRACTION",
]

INF = math.inf
T = sp.Symbol("t", real=True)


class _Base(Element):
    """Element with a parameter table; subclasses call `_param` in ``__init__``."""

    def __init__(self, name: str, nodes: tuple[str, ...]) -> None:
        if not isinstance(name, str) or not name or "." in name or " " in name:
            raise ParameterError(f"element name = {name!r} must be a non-empty word without dots")
        for n in nodes:
            if not isinstance(n, str) or not n:
                raise ParameterError(f"{name}: node name = {n!r} must be a non-empty string")
        self.name = name
        self.nodes = nodes
        self._params: dict[str, Parameter] = {}

    def _param(
        self,
        quantity: str,
        value: float,
        unit: str,
        description: str,
        source: str = "",
        lower: float = 0.0,
        upper: float = INF,
        *,
        lower_open: bool = True,
    ) -> sp.Symbol:
        p = Parameter(
            f"{self.name}.{quantity}",
            value,
            unit,
            description,
            source,
            lower,
            upper,
            lower_open=lower_open,
        )
        self._params[quantity] = p
        return self.symbol(quantity)

    def parameters(self) -> list[Parameter]:
        """The element's parameters, validated, with units and sources."""
        return list(self._params.values())

    def value(self, quantity: str) -> float:
        """Numeric value of one parameter, in SI units."""
        return self._params[quantity].value


class Resistor(_Base):
    """Linear resistor.

    Parameters
    ----------
    name : str
        Element name.
    pos, neg : str
        Nodes.
    resistance : float
        Resistance [Ω], > 0.
    role : str
        Ledger role: ``"resistor"`` (a loss) or ``"load"`` (energy delivered to a load).
    source : str
        Where the value comes from.
    """

    def __init__(
        self,
        name: str,
        pos: str,
        neg: str,
        resistance: float,
        *,
        role: str = "resistor",
        source: str = "",
    ) -> None:
        super().__init__(name, (pos, neg))
        self.R = self._param("resistance", resistance, "Ω", "resistance", source)
        self.role = role

    def branches(self) -> list[Branch]:
        a, b = self.nodes
        return [Branch(self.name, a, b, "resistive", self.role, self.name, resistance=(self.R,))]


class _Store(_Base):
    """A linear two-terminal store: its value parameter, and the state's initial value.

    Subclasses name the branch ``KIND``, the value parameter ``VALUE`` [``UNIT``] (also the
    branch's ledger role) and the initial state ``INITIAL`` [``INITIAL_UNIT``].
    """

    KIND: str
    VALUE: str
    UNIT: str
    INITIAL: str
    INITIAL_UNIT: str

    def __init__(self, name: str, pos: str, neg: str, value: float, initial: float) -> None:
        super().__init__(name, (pos, neg))
        self.store = self._param(self.VALUE, value, self.UNIT, self.VALUE)
        description = self.INITIAL.replace("_", " ")
        self.initial = self._param(
            self.INITIAL, initial, self.INITIAL_UNIT, description, lower=-INF
        )

    def branches(self) -> list[Branch]:
        a, b = self.nodes
        branch = Branch(
            self.name,
            a,
            b,
            self.KIND,
            self.VALUE,
            self.name,
            value=self.store,
            initial=self.initial,
        )
        return [branch]


class Inductor(_Store):
    """Linear inductor; its current is a state.

    Parameters
    ----------
    inductance : float
        Inductance [H], > 0.
    initial_current : float
        Current at t = 0 [A], from ``pos`` to ``neg``.
    """

    KIND, VALUE, UNIT, INITIAL, INITIAL_UNIT = "inductor", "inductance", "H", "initial_current", "A"

    def __init__(
        self, name: str, pos: str, neg: str, inductance: float, *, initial_current: float = 0.0
    ) -> None:
        super().__init__(name, pos, neg, inductance, initial_current)


class Capacitor(_Store):
    """Linear capacitor; its voltage is a state.

    Parameters
    ----------
    capacitance : float
        Capacitance [F], > 0.
    initial_voltage : float
        Voltage V(pos) - V(neg) at t = 0 [V].
    """

    KIND, VALUE, UNIT, INITIAL, INITIAL_UNIT = (
        "capacitor",
        "capacitance",
        "F",
        "initial_voltage",
        "V",
    )

    def __init__(
        self, name: str, pos: str, neg: str, capacitance: float, *, initial_voltage: float = 0.0
    ) -> None:
        super().__init__(name, pos, neg, capacitance, initial_voltage)


class VoltageSource(_Base):
    """Ideal voltage source, V(pos) - V(neg) = voltage.

    Parameters
    ----------
    voltage : float or sympy.Expr
        Source voltage [V]; a sympy expression in the time symbol ``t`` [s] for a
        time-varying source.
    """

    def __init__(self, name: str, pos: str, neg: str, voltage: float | sp.Expr) -> None:
        super().__init__(name, (pos, neg))
        if isinstance(voltage, sp.Expr) and voltage.free_symbols:
            if voltage.free_symbols - {T}:
                raise ParameterError(
                    f"{name}.voltage = {voltage} may depend on the time symbol t only"
                )
            self.V: sp.Expr = voltage
        else:
            self.V = self._param("voltage", voltage, "V", "source voltage", lower=-INF)

    def branches(self) -> list[Branch]:
        a, b = self.nodes
        return [Branch(self.name, a, b, "resistive", "source", self.name, emf=(self.V,))]


class Diode(_Base):
    """Piecewise-linear diode: off (leakage) or on (V_f plus R_on).

    Parameters
    ----------
    anode, cathode : str
        Nodes; forward current flows from anode to cathode.
    forward_voltage : float
        Threshold voltage V_f [V], >= 0.
    on_resistance : float
        Slope resistance when conducting [Ω], > 0.
    off_resistance : float
        Leakage resistance when blocking [Ω], > on_resistance.
    role : str
        Ledger role (``"diode"``, ``"body_diode"`` or ``"avalanche"``).
    """

    def __init__(
        self,
        name: str,
        anode: str,
        cathode: str,
        *,
        forward_voltage: float = 0.7,
        on_resistance: float = 0.01,
        off_resistance: float = 1e6,
        role: str = "diode",
        source: str = "",
    ) -> None:
        super().__init__(name, (anode, cathode))
        self.Vf = self._param(
            "forward_voltage", forward_voltage, "V", "threshold voltage", source, lower_open=False
        )
        self.Ron = self._param("on_resistance", on_resistance, "Ω", "on resistance", source)
        self.Roff = self._param("off_resistance", off_resistance, "Ω", "off resistance", source)
        if off_resistance <= on_resistance:
            raise ParameterError(
                f"{name}.off_resistance = {off_resistance:g} must exceed "
                f"on_resistance = {on_resistance:g} Ω"
            )
        self.role = role

    def branches(self) -> list[Branch]:
        a, c = self.nodes
        return [
            Branch(
                self.name,
                a,
                c,
                "resistive",
                self.role,
                self.name,
                control="diode",
                resistance=(self.Roff, self.Ron),
                emf=(sp.Integer(0), self.Vf),
            )
        ]


class MosfetRatings:
    """Datasheet figures of a MOSFET type, in SI units.

    Parameters
    ----------
    on_resistance : float
        R_DS(on) [Ω].
    breakdown_voltage : float
        |V_(BR)DSS| [V].
    body_diode_voltage : float
        Body-diode threshold [V] (PWL fit of V_SD).
    body_diode_resistance : float
        Body-diode slope resistance [Ω].
    avalanche_resistance : float
        Dynamic resistance of the avalanche clamp [Ω].
    off_resistance : float
        Leakage of channel, diode and clamp when blocking [Ω].
    source : str
        Datasheet reference.
    saturation_current : float, optional
        Conduction limit of the channel set by the gate drive [A] (see `Mosfet`); None:
        fully enhanced, no limit.
    saturation_resistance : float, optional
        Output resistance of the channel while limited [Ω] (see `Mosfet`).
    """

    def __init__(
        self,
        on_resistance: float,
        breakdown_voltage: float,
        body_diode_voltage: float,
        body_diode_resistance: float,
        avalanche_resistance: float = 1.0,
        off_resistance: float = 1e6,
        source: str = "",
        saturation_current: float | None = None,
        saturation_resistance: float | None = None,
    ) -> None:
        self.on_resistance = on_resistance
        self.breakdown_voltage = breakdown_voltage
        self.body_diode_voltage = body_diode_voltage
        self.body_diode_resistance = body_diode_resistance
        self.avalanche_resistance = avalanche_resistance
        self.off_resistance = off_resistance
        self.source = source
        self.saturation_current = saturation_current
        self.saturation_resistance = saturation_resistance

    def with_limit(
        self, saturation_current: float | None, saturation_resistance: float | None = None
    ) -> MosfetRatings:
        """A copy of these ratings with a conduction limit (None: without one).

        Parameters
        ----------
        saturation_current : float or None
            I_sat [A].
        saturation_resistance : float, optional
            Output resistance while limited [Ω]; default: see `Mosfet`.
        """
        return MosfetRatings(
            self.on_resistance,
            self.breakdown_voltage,
            self.body_diode_voltage,
            self.body_diode_resistance,
            self.avalanche_resistance,
            self.off_resistance,
            self.source,
            saturation_current,
            saturation_resistance,
        )


#: Default output resistance of a limited channel, as a fraction of its leakage R_off.
SATURATION_RESISTANCE_FRACTION = 1e-2
#: Slope of a conduction limit's diode branch, as a fraction of R_DS(on): the limiter's
#: share of the on-state resistance while it does not limit.
_LIMIT_DIODE_SLOPE = 0.1


class Mosfet(_Base):
    """MOSFET as three conduction paths: channel, body diode, avalanche clamp.

    The channel conducts both ways with R_DS(on) when the gate is on. The body diode
    conducts from source to drain (N-channel) or drain to source (P-channel). The
    avalanche clamp conducts the other way once |V_DS| exceeds V_(BR)DSS, through its
    dynamic resistance.

    **Conduction limit** (``saturation_current`` set): a gate drive that leaves the
    channel short of full enhancement caps its forward current (drain to source for
    N-channel, source to drain for P-channel) at I_sat = K (V_GS − V_th)² / 2, beyond
    which it has the output resistance R_s. The limit is made of the netlist's own
    primitives, so every engine, the ledger, the FMU and the ngspice export derive it
    with no rule of its own. In series with the channel, through internal nodes: a
    Norton source (a resistive branch ``R_s`` with EMF ``−R_s I_sat``) in parallel with
    an ideal-diode branch (no threshold, slope r_d = R_DS(on) / 10) against the forward
    current, and an EMF ``ρ I_sat`` (ρ = r_d ‖ R_s) that cancels the pair's offset.
    Below I_sat the diode carries the difference and the limiter is the resistance ρ,
    which the channel gives back (R_DS(on) − ρ): the MOSFET conducts exactly as without
    the limit. At I_sat the diode blocks (its conducting and blocking states meet there
    with no gap between them; a threshold would leave one, which the engines'
    commutation would chatter in) and the current rises only as ``v / R_s`` (plus the
    blocking diode's leakage ``v / R_off``). The limiter's branches have the role
    ``"limiter"``, a passive two-terminal whose power is booked as dissipation with the
    channel's (`cosim.ledger.LOSS_KINDS`): ρ i² while it does not limit, and what the
    limit drops across it when it does.

    The default ``R_s = R_off / 100`` (10 kΩ for the 1 MΩ leakage of the presets) keeps
    the plateau flat (0.1 mA per volt across the limiter) and the leakage's share of
    its slope at 1 %; its fast mode, ``L / R_s`` (0.14 µs with the A-max 22's 1.37 mH),
    is a hundred times slower than the nanosecond modes the blocking leakages already
    put in every configuration, which the exact propagator solves in closed form and the
    averaged engine (L → 0) does not see. Real power MOSFETs near threshold have output
    resistances of kΩ to tens of kΩ at milliamperes (1 / (λ I_D), λ ≈ 0.01 /V).

    Parameters
    ----------
    drain, source : str
        Nodes.
    gate : str
        Name of the gate signal (a PWM or logic channel of the system).
    ratings : MosfetRatings
        Datasheet figures.
    polarity : {"n", "p"}
        Channel type.
    saturation_current : float, optional
        I_sat [A], > 0 (default: the ratings'; None there: no limit).
    saturation_resistance : float, optional
        R_s [Ω], in (R_DS(on), R_off] (default: the ratings', else ``R_off / 100``).
    """

    def __init__(
        self,
        name: str,
        drain: str,
        source: str,
        gate: str,
        ratings: MosfetRatings,
        *,
        polarity: str = "n",
        saturation_current: float | None = None,
        saturation_resistance: float | None = None,
    ) -> None:
        super().__init__(name, (drain, source))
        if polarity not in ("n", "p"):
            raise ParameterError(f"{name}.polarity = {polarity!r}; accepted: 'n' or 'p'")
        src = ratings.source
        self.gate = gate
        self.polarity = polarity
        self.ratings = ratings
        self.Ron = self._param("on_resistance", ratings.on_resistance, "Ω", "R_DS(on)", src)
        self.Roff = self._param(
            "off_resistance", ratings.off_resistance, "Ω", "blocking leakage resistance", src
        )
        self.Vbr = self._param(
            "breakdown_voltage", ratings.breakdown_voltage, "V", "|V_(BR)DSS|", src
        )
        self.Rav = self._param(
            "avalanche_resistance", ratings.avalanche_resistance, "Ω", "avalanche slope", src
        )
        self.Vsd = self._param(
            "body_diode_voltage",
            ratings.body_diode_voltage,
            "V",
            "body-diode threshold",
            src,
            lower_open=False,
        )
        self.Rsd = self._param(
            "body_diode_resistance", ratings.body_diode_resistance, "Ω", "body-diode slope", src
        )
        if saturation_current is None:
            saturation_current = ratings.saturation_current
        if saturation_resistance is None:
            saturation_resistance = ratings.saturation_resistance
        #: ``(I_sat, R_s)`` symbols of the conduction limit, or None (fully enhanced).
        self.limit = _declare_limit(self, ratings, saturation_current, saturation_resistance)

    def branches(self) -> list[Branch]:
        d, s = self.nodes
        # N-channel: body diode source -> drain, clamp drain -> source; P-channel mirrored.
        fwd, rev = ((s, d), (d, s)) if self.polarity == "n" else ((d, s), (s, d))
        n = self.name
        zero = sp.Integer(0)
        return [
            *self._channel(),
            Branch(
                f"{n}.body_diode",
                fwd[0],
                fwd[1],
                "resistive",
                "body_diode",
                n,
                control="diode",
                resistance=(self.Roff, self.Rsd),
                emf=(zero, self.Vsd),
            ),
            Branch(
                f"{n}.avalanche",
                rev[0],
                rev[1],
                "resistive",
                "avalanche",
                n,
                control="diode",
                resistance=(self.Roff, self.Rav),
                emf=(zero, self.Vbr),
            ),
        ]

    def _channel(self) -> list[Branch]:
        """The channel (branch drain -> source) and, with a conduction limit, its limiter."""
        (d, s), n, zero = self.nodes, self.name, sp.Integer(0)
        if self.limit is None:
            ends, r_on, limiter = (d, s), self.Ron, []
        else:
            i_sat, r_s = self.limit
            r_d = _LIMIT_DIODE_SLOPE * self.Ron
            rho = r_d * r_s / (r_d + r_s)
            m, x = f"{n}.limiter", f"{n}.limiter_emf"
            # The limiter sits at the end the forward current leaves by (N: the source).
            ends, far = ((d, m), s) if self.polarity == "n" else ((m, s), d)
            r_on = self.Ron - rho

            def part(name: str, a: str, b: str, **kw) -> Branch:
                return Branch(f"{n}.{name}", a, b, "resistive", "limiter", n, **kw)

            limiter = [
                part("saturation", m, x, resistance=(r_s,), emf=(-r_s * i_sat,)),
                part(
                    "limit_diode",
                    x,
                    m,
                    control="diode",
                    resistance=(self.Roff, r_d),
                    emf=(zero, zero),
                ),
                # Cancels the offset -rho I_sat of the pair above: a passive limiter.
                part("limit_offset", x, far, resistance=(zero,), emf=(rho * i_sat,)),
            ]
        channel = Branch(
            f"{n}.channel",
            *ends,
            "resistive",
            "channel",
            n,
            control="gate",
            resistance=(self.Roff, r_on),
            emf=(zero, zero),
            gate=self.gate,
        )
        return [channel, *limiter]


def _declare_limit(
    part: _Base,
    ratings: MosfetRatings,
    saturation_current: float | None,
    saturation_resistance: float | None,
) -> tuple[sp.Symbol, sp.Symbol] | None:
    """Declare I_sat [A] and R_s [Ω] on ``part``; None when it has no conduction limit."""
    if saturation_current is None:
        if saturation_resistance is not None:
            raise ParameterError(
                f"{part.name}.saturation_resistance = {saturation_resistance!r} needs a "
                "saturation_current (the conduction limit it is the slope of)"
            )
        return None
    src = ratings.source
    r_s = (
        SATURATION_RESISTANCE_FRACTION * ratings.off_resistance
        if saturation_resistance is None
        else saturation_resistance
    )
    i_sat = part._param(
        "saturation_current", saturation_current, "A", "channel conduction limit (gate drive)", src
    )
    r_sym = part._param(
        "saturation_resistance",
        r_s,
        "Ω",
        "channel output resistance while limited",
        src
        if saturation_resistance is not None
        else f"cosim choice: {r_s / ratings.off_resistance:g} R_off",
        lower=ratings.on_resistance,
        upper=ratings.off_resistance,
    )
    return i_sat, r_sym


class BidirectionalSwitch(_Base):
    """Two N-channel MOSFETs back to back (common source): blocks both polarities.

    Both MOSFETs share the gate drive, hence one conduction limit
    (``<name>.saturation_current``, ``<name>.saturation_resistance``): the one carrying
    forward (drain-to-source) current limits it.

    Parameters
    ----------
    a, b : str
        The switch terminals (the two drains).
    gate : str
        Gate signal driving both MOSFETs.
    ratings : MosfetRatings
        Datasheet figures of each MOSFET (with its conduction limit, if any).
    """

    def __init__(self, name: str, a: str, b: str, gate: str, ratings: MosfetRatings) -> None:
        super().__init__(name, (a, b))
        mid = f"{name}.common_source"
        bare = ratings.with_limit(None)
        self.q1 = Mosfet(f"{name}_Q1", a, mid, gate, bare)
        self.q2 = Mosfet(f"{name}_Q2", b, mid, gate, bare)
        self.gate = gate
        self.ratings = ratings
        limit = _declare_limit(
            self, ratings, ratings.saturation_current, ratings.saturation_resistance
        )
        self.q1.limit = self.q2.limit = limit

    def branches(self) -> list[Branch]:
        return self.q1.branches() + self.q2.branches()

    def parameters(self) -> list[Parameter]:
        return self.q1.parameters() + self.q2.parameters() + list(self._params.values())


class DCMotor(_Base):
    """Permanent-magnet DC motor with gearhead: armature R-L, back-EMF, rotor inertia.

    Motoring sign convention: the armature current ``i`` enters terminal ``pos``;
    ``V(pos) - V(neg) = R i + L di/dt + k_b n ω`` and the torque on the output shaft is
    ``n k_t i`` (scaled by the gearhead efficiency, see `mode`). ``ω`` is the output
    (link-side) speed; the rotor turns ``n`` times faster.

    Parameters
    ----------
    resistance : float
        Terminal resistance [Ω].
    inductance : float
        Terminal inductance [H].
    torque_constant : float
        Torque constant [N·m/A]; equal to the back-EMF constant [V·s/rad] in SI.
    gear_ratio : float
        Gearhead reduction n [1] (rotor speed / output speed).
    gear_efficiency : float
        Gearhead efficiency η in (0, 1] [1].
    rotor_inertia : float
        Rotor inertia [kg·m²], reflected to the output as n² J.
    coulomb_friction : float
        Friction torque at the rotor [N·m], reflected as n τ_c, opposing motion.
    viscous_friction : float
        Viscous friction at the rotor [N·m·s/rad], reflected as n² b.
    mode : {"generator", "motor"}
        Direction of power flow the gearhead efficiency is applied for: a generator
        receives ``n k_t i / η`` of link torque for ``n k_t i`` at the rotor, a motor
        delivers ``η n k_t i``. The paper's damper generates and its driver motors.
    source : str
        Datasheet reference.
    """

    is_motor = True

    def __init__(
        self,
        name: str,
        pos: str,
        neg: str,
        *,
        resistance: float,
        inductance: float,
        torque_constant: float,
        gear_ratio: float = 1.0,
        gear_efficiency: float = 1.0,
        rotor_inertia: float = 0.0,
        coulomb_friction: float = 0.0,
        viscous_friction: float = 0.0,
        mode: str = "generator",
        source: str = "",
    ) -> None:
        super().__init__(name, (pos, neg))
        self.R = self._param("resistance", resistance, "Ω", "terminal resistance", source)
        self.L = self._param("inductance", inductance, "H", "terminal inductance", source)
        self.k = self._param(
            "torque_constant",
            torque_constant,
            "N·m/A",
            "torque constant = back-EMF constant",
            source,
        )
        self.n = self._param("gear_ratio", gear_ratio, "1", "gearhead reduction", source)
        self.eta = self._param(
            "gear_efficiency", gear_efficiency, "1", "gearhead efficiency", source, upper=1.0
        )
        self.J = self._param(
            "rotor_inertia", rotor_inertia, "kg·m²", "rotor inertia", source, lower_open=False
        )
        self.tau_c = self._param(
            "coulomb_friction",
            coulomb_friction,
            "N·m",
            "rotor friction torque",
            source,
            lower_open=False,
        )
        self.b = self._param(
            "viscous_friction",
            viscous_friction,
            "N·m·s/rad",
            "rotor viscous friction",
            source,
            lower_open=False,
        )
        if mode not in ("generator", "motor"):
            raise ParameterError(f"{name}.mode = {mode!r}; accepted: 'generator' or 'motor'")
        self.mode = mode
        #: Output-shaft speed this motor sees [rad/s]; the system binds it to a mechanism.
        self.speed = sp.Symbol(f"{name}.speed", real=True)

    @property
    def current_branch(self) -> str:
        """Name of the branch whose current is the armature current."""
        return f"{self.name}.inductance"

    def branches(self) -> list[Branch]:
        p, q = self.nodes
        n = self.name
        m1, m2 = f"{n}.winding_end", f"{n}.emf_start"
        return [
            Branch(f"{n}.winding", p, m1, "resistive", "winding", n, resistance=(self.R,)),
            Branch(f"{n}.inductance", m1, m2, "inductor", "inductance", n, value=self.L),
            Branch(f"{n}.emf", m2, q, "resistive", "emf", n, emf=(self.k * self.n * self.speed,)),
        ]

    def torque(self, current: sp.Expr) -> sp.Expr:
        """Electromagnetic torque on the output shaft [N·m] for armature current [A]."""
        factor = 1 / self.eta if self.mode == "generator" else self.eta
        return factor * self.n * self.k * current

    def reflected_inertia(self) -> sp.Expr:
        """Rotor inertia seen at the output shaft [kg·m²]."""
        return self.n**2 * self.J

    def friction_torque(self, speed: sp.Expr, direction: sp.Expr) -> sp.Expr:
        """Friction torque at the output opposing ``speed`` [N·m]; ``direction`` = ±1."""
        return self.n * self.tau_c * direction + self.n**2 * self.b * speed


class _SeriesCell(_Base):
    """A storage cell behind a series resistance: a battery, a supercapacitor."""

    def _cell_behind(self, resistor: str, resistance: sp.Symbol, kind: str, **cell) -> list[Branch]:
        """A storage cell of branch ``kind`` from an inner ``terminal`` node to ``neg``,
        behind a series resistance ``<name>.<resistor>`` from ``pos`` (a battery, a
        supercapacitor)."""
        p, q = self.nodes
        n = self.name
        m = f"{n}.terminal"
        return [
            Branch(f"{n}.{resistor}", p, m, "resistive", "resistor", n, resistance=(resistance,)),
            Branch(f"{n}.cell", m, q, kind, "storage", n, **cell),
        ]


class Battery(_SeriesCell):
    """Battery: open-circuit voltage behind an internal resistance; charge is counted.

    Parameters
    ----------
    open_circuit_voltage : float
        V_oc [V], >= 0.
    internal_resistance : float
        Series resistance [Ω], > 0.
    """

    def __init__(
        self,
        name: str,
        pos: str,
        neg: str,
        *,
        open_circuit_voltage: float,
        internal_resistance: float,
        source: str = "",
    ) -> None:
        super().__init__(name, (pos, neg))
        self.Voc = self._param(
            "open_circuit_voltage",
            open_circuit_voltage,
            "V",
            "open-circuit voltage",
            source,
            lower_open=False,
        )
        self.Ri = self._param(
            "internal_resistance", internal_resistance, "Ω", "internal resistance", source
        )

    def branches(self) -> list[Branch]:
        # Charging current flows pos -> neg through the battery.
        return self._cell_behind("internal", self.Ri, "resistive", emf=(self.Voc,))


class Supercapacitor(_SeriesCell):
    """Supercapacitor: capacitance C behind an equivalent series resistance.

    Parameters
    ----------
    capacitance : float
        C [F], > 0.
    esr : float
        Equivalent series resistance [Ω], > 0.
    initial_voltage : float
        Capacitor voltage at t = 0 [V].
    """

    def __init__(
        self,
        name: str,
        pos: str,
        neg: str,
        *,
        capacitance: float,
        esr: float,
        initial_voltage: float = 0.0,
        source: str = "",
    ) -> None:
        super().__init__(name, (pos, neg))
        self.C = self._param("capacitance", capacitance, "F", "capacitance", source)
        self.esr = self._param("esr", esr, "Ω", "equivalent series resistance", source)
        self.v0 = self._param(
            "initial_voltage", initial_voltage, "V", "initial voltage", source, lower=-INF
        )

    def branches(self) -> list[Branch]:
        return self._cell_behind("esr", self.esr, "capacitor", value=self.C, initial=self.v0)
