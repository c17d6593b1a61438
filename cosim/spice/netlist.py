"""The ngspice netlist of a `System`, written from the one definition.

The netlist is written by walking ``system.circuit.branches`` and the mechanism, with every
number obtained by substituting ``system.values`` into the branch expressions, so the SPICE
model cannot drift from the definition the cosim engines use. Mapping of the primitives:

- **resistive, fixed**: a voltage source carrying the branch EMF (zero-volt when none; it
  doubles as the branch ammeter) in series with ``R``. A back-EMF or time-dependent EMF
  becomes a behavioural source ``B ... V=k*n*v(speed)`` behind a zero-volt ammeter. A
  branch with both ``R`` and a constant EMF ``e`` (a MOSFET's conduction limit) is its
  Norton equivalent, ``R`` beside a current source ``−e / R``.
- **inductor / capacitor**: a zero-volt ammeter in series with ``L`` / ``C`` with ``IC``.
- **gate** (MOSFET channel): a voltage-controlled switch ``S`` with
  ``.model SW(Ron=r_on Roff=r_off Vt=0.5 Vh=0.1)`` driven by a 0/1 V ``PULSE`` built from
  ``system.pwm.on_interval(duty)``; duty 0 or 1 gives a constant 0 or 1 V.
- **diode** (body diodes, avalanche clamps, rectifiers): see *Diode model* below.
- **mechanics**, as an electrical analogue: every mechanical state is a node voltage on a
  capacitor to ground; the shaft-speed node carries ``C = J_total`` [F = kg·m²] (mechanism
  plus reflected rotor inertias) so that node current is torque [A = N·m]. Each motor
  injects ``B ... I=n*k_t*i(ammeter)`` (``/η`` or ``·η`` as `DCMotor.torque`), Coulomb
  friction is ``B ... I=n*tau_c*tanh(v(speed)/omega_s)`` (``omega_s`` = 1 mrad/s by
  default, the engines' sign function smoothed), viscous friction a conductance
  ``n² b`` to ground, the mechanism's own shaft torque and state derivatives are
  behavioural current sources translated from sympy.

Diode model
-----------
A PWL diode branch (off: ``r_off``; on: threshold ``e_on`` plus ``r_on``) becomes

``R_off`` in parallel with [``V = e_on`` in series with ``D(IS=1e-9, N=1e-3, RS=r_on)``].

With ``N = 1e-3`` the junction's thermal voltage is ``N V_T`` = 25.9 µV, so the junction
adds ``N V_T ln(I / IS)`` = 0.3-0.6 mV over 1 mA-1 A on top of ``e_on + r_on I``: below
0.1 % of the branch voltage of a 0.7 V body diode (and far less for a 100 V clamp).
``IS = 1e-9 A`` keeps the reverse saturation current a thousand times below the
``r_off`` = 1 MΩ leakage at a volt, and the parallel ``R_off`` adds ``v / r_off`` (< 1 µA
at 1 V) to the on-state current. Unlike a smoothed behavioural source, the ``D`` model
keeps ngspice's junction-voltage limiting, which is what makes the switched bridge
converge with such a sharp knee. The cosim branch's hysteresis (on while ``i > 0``)
is not reproduced; it only matters within ``e_on / r_off`` of the knee.

Gate edges are ramps of ``edge`` seconds (default ``1e-6`` of a period); the pulse
timing is shifted so that the switch flips (at 0.6 V rising, 0.4 V falling) exactly at
the instants `PWM.on_interval` gives.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import sympy as sp
from sympy.printing.str import StrPrinter

from cosim.circuit import Branch
from cosim.errors import CircuitError, ParameterError
from cosim.system import System

__all__ = ["to_netlist", "NGSPICE_MISSING", "DIODE_IS", "DIODE_N"]

#: Message of the error raised when the ngspice executable is not on PATH.
NGSPICE_MISSING = "ngspice not found: install it with `apt-get install ngspice` (Debian/Ubuntu)"
#: Saturation current of the ideal-ish junction of PWL diodes [A].
DIODE_IS = 1e-9
#: Emission coefficient of that junction [1] (N V_T = 25.9 µV at 27 °C).
DIODE_N = 1e-3
#: Switch threshold and hysteresis of the gate-driven channels [V].
SWITCH_VT, SWITCH_VH = 0.5, 0.1
#: Raw file the generated control block writes, relative to the run directory.
RAW_FILE = "cosim_spice.raw"

_T = sp.Symbol("t", real=True)


# -- names and numbers --------------------------------------------------------------
def _num(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ParameterError(f"netlist value = {x!r} is not finite; accepted: a finite number")
    return repr(x)


class _Names:
    """SPICE names: lower case (SPICE is case-insensitive), ``[a-z0-9_]``, unique."""

    def __init__(self) -> None:
        self.used: set[str] = {"0", "gnd"}

    def new(self, prefix: str, name: str) -> str:
        base = prefix + re.sub(r"[^0-9a-z_]", "_", name.lower())
        out, k = base, 2
        while out in self.used:
            out, k = f"{base}_{k}", k + 1
        self.used.add(out)
        return out


class _SpicePrinter(StrPrinter):
    """sympy -> ngspice B-source expression; symbols map to node voltages or ``time``."""

    _functions = {
        "sin": "sin",
        "cos": "cos",
        "tan": "tan",
        "asin": "asin",
        "acos": "acos",
        "atan": "atan",
        "sinh": "sinh",
        "cosh": "cosh",
        "tanh": "tanh",
        "exp": "exp",
        "log": "ln",
        "Abs": "abs",
        "sign": "sgn",
    }

    def __init__(self, symbols: Mapping[sp.Symbol, str]) -> None:
        super().__init__()
        self.symbol_map = dict(symbols)

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        if expr not in self.symbol_map:
            raise CircuitError(f"cannot write {expr} to SPICE: the symbol has no value or node")
        return self.symbol_map[expr]

    def _print_Float(self, expr: sp.Float) -> str:
        return _num(float(expr))

    def _print_Rational(self, expr: sp.Rational) -> str:
        return _num(float(expr))

    def _print_Integer(self, expr: sp.Integer) -> str:
        return _num(float(expr))

    def _print_Pi(self, expr: sp.Expr) -> str:
        return _num(math.pi)

    def _print_Exp1(self, expr: sp.Expr) -> str:
        return _num(math.e)

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:
        b, e = expr.as_base_exp()
        base = self.parenthesize(b, 1000)
        if e == sp.Rational(1, 2):
            return f"sqrt({self._print(b)})"
        if e.is_Integer and e < 0:
            return f"(1/({self._print(b**-e)}))"
        if e.is_Integer and 0 < e <= 4:
            return "(" + "*".join([base] * int(e)) + ")"
        return f"pow({self._print(b)},{self._print(e)})"

    def _print_Function(self, expr: sp.Function) -> str:
        name = type(expr).__name__
        if name not in self._functions:
            raise CircuitError(f"cannot write {expr} to SPICE: function {name} is not supported")
        return f"{self._functions[name]}({', '.join(self._print(a) for a in expr.args)})"

    _print_Abs = _print_Function
    _print_sign = _print_Function
    _print_exp = _print_Function
    _print_log = _print_Function


def _spice_expr(expr: sp.Expr, symbols: Mapping[sp.Symbol, str]) -> str:
    return _SpicePrinter(symbols).doprint(sp.sympify(expr))


def numeric_value(expr: sp.Expr, values: Mapping[sp.Symbol, float], what: str) -> float:
    """The number of a branch expression at ``values``; ``what`` names it in the error."""
    v = sp.sympify(expr).subs(values)
    if v.free_symbols:
        names = ", ".join(sorted(map(str, v.free_symbols)))
        raise CircuitError(f"{what}: symbols without value: {names}")
    return float(v)


# -- the netlist ------------------------------------------------------------------
@dataclass
class Deck:
    """A written netlist and where its results sit in the ngspice output (`build_deck`)."""

    text: str
    period: float
    node_vec: dict[str, str]  # circuit node -> vector ("0" for ground)
    current_vec: dict[str, str]  # branch name -> ammeter current vector
    state_vec: dict[str, str]  # mechanism state name -> node voltage vector
    shaft: str | None  # mechanism state name of the shaft speed
    inertia: float  # total shaft inertia [kg·m²]
    motors: list[dict] = field(default_factory=list)  # per motor: numbers for the ledger
    shaft_torque: sp.Expr | None = None  # mechanism's own torque, in state symbols
    friction_smoothing: float = 1e-3
    gate_duties: dict[str, float] = field(default_factory=dict)


def _gate_source(name: str, node: str, on: float, off: float, period: float, edge: float) -> str:
    """Gate drive: 0/1 V, the switch on over ``[on, off)`` of every period [s]."""
    if off <= on:
        return f"{name} {node} 0 DC 0"
    if off - on >= period:
        return f"{name} {node} 0 DC 1"
    # The switch flips at 0.6 V rising and 0.4 V falling: 0.6 edge after a ramp starts.
    lag = (SWITCH_VT + SWITCH_VH) * edge
    if on >= lag:
        td, pw = on - lag, off - on - edge
        v1, v2 = 0, 1
    else:  # on at the period start: an inverted pulse that falls at ``off``
        td, pw = off - lag, period - (off - on) - edge
        v1, v2 = 1, 0
    if pw <= 0:
        raise ParameterError(
            f"gate pulse of {name}: on time {off - on:g} s is not longer than the edge "
            f"{edge:g} s; accepted: a smaller edge"
        )
    args = " ".join(_num(x) for x in (v1, v2, td, edge, edge, pw, period))
    return f"{name} {node} 0 PULSE({args})"


def build_deck(
    system: System,
    *,
    u: float,
    t_stop: float,
    t_step: float,
    f_pwm: float | None = None,
    direction: int = 1,
    initial_speed: float | None = None,
    inputs: Mapping[str, float] | None = None,
    reltol: float = 1e-4,
    method: str = "gear",
    t_max: float | None = None,
    edge: float | None = None,
    friction_smoothing: float = 1e-3,
) -> Deck:
    """The netlist of `to_netlist` with the vector names `SpiceResult` reads."""
    if f_pwm is not None:
        system = system.with_parameters({"pwm.frequency": f_pwm})
    if t_stop <= 0 or t_step <= 0 or t_step > t_stop:
        raise ParameterError(
            f"t_stop = {t_stop!r}, t_step = {t_step!r}; accepted: 0 < t_step <= t_stop [s]"
        )
    if method not in ("gear", "trap"):
        raise ParameterError(f"method = {method!r}; accepted: 'gear' or 'trap'")
    period = system.pwm.period
    edge = 1e-6 * period if edge is None else edge
    deck = _DeckBuilder(system, inputs)
    duties = deck.gates(u, direction, edge)
    deck.circuit()
    if deck.has_mech:
        deck.mechanism(initial_speed, friction_smoothing)
    t_max = t_step if t_max is None else t_max
    head = [
        f"cosim {system.name}: u = {u:g}, f_pwm = {system.pwm.frequency:g} Hz, "
        f"direction = {direction:+d}",
        "* written by cosim.spice.to_netlist from the system's branches and values",
    ]
    tail = [
        *deck.models,
        f".options reltol={_num(reltol)} abstol=1e-12 vntol=1e-9 chgtol=1e-16 "
        f"method={method} maxord=2 itl4=100",
        f".tran {_num(t_step)} {_num(t_stop)} 0 {_num(t_max)} uic",
        ".control",
        "set filetype=binary",
        "run",
        f"write {RAW_FILE}",
        "quit",
        ".endc",
        ".end",
    ]
    return Deck(
        text="\n".join(head + deck.lines + tail) + "\n",
        period=period,
        node_vec=deck.node_vec,
        current_vec=deck.current_vec,
        state_vec={str(s): f"v({n})" for s, n in deck.state_node.items()},
        shaft=str(system.mechanism.shaft_speed) if deck.has_mech else None,
        inertia=deck.j_total,
        motors=deck.motor_info,
        shaft_torque=deck.shaft_torque,
        friction_smoothing=friction_smoothing,
        gate_duties={g: float(duties[g]) for g in system.circuit.gates},
    )


class _DeckBuilder:
    """The netlist's element lines, written section by section from one system."""

    def __init__(self, system: System, inputs: Mapping[str, float] | None) -> None:
        self.system = system
        self.values = dict(system.values)
        self.names = _Names()
        self.lines: list[str] = []
        self.models: list[str] = []
        self.node_vec: dict[str, str] = {}
        self.current_vec: dict[str, str] = {}
        self.state_node: dict[sp.Symbol, str] = {}
        self.sym_map: dict[sp.Symbol, str] = {_T: "time"}
        self.motor_info: list[dict] = []
        self.shaft_torque: sp.Expr | None = None
        mech = system.mechanism
        # Mechanism inputs other than u are held at their defaults (or the given values).
        given = dict(inputs or {})
        for spec in mech.inputs:
            self.values[spec.symbol] = float(given.pop(spec.name, spec.default))
        if given:
            raise ParameterError(
                f"inputs {sorted(given)} are unknown; accepted: {[i.name for i in mech.inputs]}"
            )
        for m in system.motors:
            self.values[m.speed] = mech.shaft_speed  # every motor turns with the shaft
        # Mechanical nodes (only when there is something to move).
        j_mech = numeric_value(mech.shaft_inertia, self.values, "shaft inertia")
        self.j_total = j_mech + sum(
            numeric_value(m.reflected_inertia(), self.values, m.name) for m in system.motors
        )
        self.has_mech = bool(system.motors) or j_mech > 0
        if self.has_mech:
            if self.j_total <= 0:
                raise ParameterError(
                    f"{system.name}: the shaft inertia is {self.j_total:g} kg·m²; accepted: > 0 "
                    "(it is the capacitance of the speed node)"
                )
            for s in mech.states:
                self.state_node[s] = self.names.new("m_", str(s))
                self.sym_map[s] = f"v({self.state_node[s]})"

    def gates(self, u: float, direction: int, edge: float) -> dict[str, float]:
        """Gate drives; returns the duty of every gate [1]."""
        system, names = self.system, self.names
        duties = system.damper.gate_duties(u, direction)
        self.gate_node: dict[str, str] = {}
        for g in system.circuit.gates:
            if g not in duties:
                raise CircuitError(
                    f"gate {g!r} has no duty in the damper's gate logic (it gives {sorted(duties)})"
                )
            on, off = system.pwm.on_interval(duties[g])
            self.gate_node[g] = names.new("g_", g)
            vname = names.new("v_gate_", g)
            self.lines.append(f"* gate {g}: duty {duties[g]:.6g}, on over [{on:.9g}, {off:.9g}) s")
            self.lines.append(
                _gate_source(vname, self.gate_node[g], on, off, system.pwm.period, edge)
            )
        return duties

    def _emf_text(self, e: sp.Expr) -> tuple[bool, str]:
        """(is constant, SPICE value or expression) of an EMF."""
        e = sp.sympify(e).subs(self.values)
        if not e.free_symbols:
            return True, _num(float(e))
        return False, _spice_expr(e, self.sym_map)

    def circuit(self) -> None:
        """Nodes (every ground is SPICE's node 0) and every branch behind its ammeter."""
        circuit = self.system.circuit
        self.spice_node: dict[str, str] = {}
        for n in circuit.nodes:
            if n in circuit.ground:
                self.spice_node[n], self.node_vec[n] = "0", "0"
            else:
                self.spice_node[n] = self.names.new("n_", n)
                self.node_vec[n] = f"v({self.spice_node[n]})"
        for b in circuit.branches:
            self._branch(b)

    def _branch(self, b) -> None:
        names, values, lines = self.names, self.values, self.lines
        p, q = self.spice_node[b.pos], self.spice_node[b.neg]
        ammeter = names.new("v_", b.name)
        self.current_vec[b.name] = f"i({ammeter})"
        lines.append(f"* {b.name} ({b.kind}, {b.role}, {b.control})")
        if b.kind in ("inductor", "capacitor"):
            what, letter, start = (
                ("inductance", "l_", "initial current")
                if b.kind == "inductor"
                else ("capacitance", "c_", "initial voltage")
            )
            mid = names.new("x_", b.name)
            val = numeric_value(b.value, values, f"{b.name} {what}")
            x0 = numeric_value(b.initial, values, f"{b.name} {start}")
            lines += [
                f"{ammeter} {p} {mid} DC 0",
                f"{names.new(letter, b.name)} {mid} {q} {_num(val)} IC={_num(x0)}",
            ]
            return
        if b.control != "fixed":
            lines += _switch_lines(b, values, p, q, ammeter, self.gate_node, names, self.models)
            return
        r = numeric_value(b.resistance[0], values, f"{b.name} resistance")
        const, e = self._emf_text(b.emf[0])
        if const and r != 0 and float(e) != 0:
            # Norton form: a large EMF against a large R i (a conduction limit's
            # -R_s I_sat) would cancel only to the solver's relative tolerance.
            mid = names.new("x_", b.name)
            lines += [
                f"{ammeter} {p} {mid} DC 0",
                f"{names.new('r_', b.name)} {mid} {q} {_num(r)}",
                f"{names.new('i_', b.name)} {mid} {q} DC {_num(-float(e) / r)}",
            ]
            return
        mid = names.new("x_", b.name) if r != 0 else q
        if const:
            lines.append(f"{ammeter} {p} {mid} DC {e}")
        else:  # back-EMF or time-dependent source behind an ammeter
            mid2 = names.new("y_", b.name)
            lines += [f"{ammeter} {p} {mid2} DC 0", f"{names.new('b_', b.name)} {mid2} {mid} V={e}"]
        if r != 0:
            lines.append(f"{names.new('r_', b.name)} {mid} {q} {_num(r)}")

    def mechanism(self, initial_speed: float | None, friction_smoothing: float) -> None:
        """Torque balance at the speed node (C = J_total), other states as integrators."""
        mech, names, values, lines = self.system.mechanism, self.names, self.values, self.lines
        shaft = mech.shaft_speed
        w = self.state_node[shaft]
        direction_sub = {mech.direction: sp.tanh(shaft / friction_smoothing)}
        x0 = dict(mech.initial)
        if initial_speed is not None:
            x0[shaft] = initial_speed
        lines.append(f"* mechanism {mech.name}: node voltage = state, shaft C = J_total [kg·m²]")
        for s in mech.states:
            c = self.j_total if s == shaft else 1.0
            lines.append(
                f"{names.new('c_', str(s))} {self.state_node[s]} 0 {_num(c)} "
                f"IC={_num(float(x0.get(s, 0.0)))}"
            )
            if s != shaft:
                rhs = sp.sympify(mech.rhs[s]).subs(values).subs(direction_sub)
                lines.append(
                    f"{names.new('b_', f'rhs_{s}')} 0 {self.state_node[s]} "
                    f"I={_spice_expr(rhs, self.sym_map)}"
                )
        tau = sp.sympify(mech.shaft_torque).subs(values).subs(direction_sub)
        if tau != 0:
            self.shaft_torque = tau
            lines.append(
                f"{names.new('b_', f'{mech.name}_torque')} 0 {w} I={_spice_expr(tau, self.sym_map)}"
            )
        for m in self.system.motors:
            self._motor(m, w, _num(friction_smoothing))

    def _motor(self, m, w: str, ws: str) -> None:
        """One motor's torque n k_t i and friction n tau_c sign(w) + n² b w on the shaft."""
        values, names = self.values, self.names
        kt = numeric_value(m.torque(1), values, f"{m.name} torque constant")
        ke = numeric_value(m.n * m.k, values, f"{m.name} back-EMF constant")
        tc = numeric_value(m.n * m.tau_c, values, f"{m.name} Coulomb friction")
        bv = numeric_value(m.n**2 * m.b, values, f"{m.name} viscous friction")
        amp = self.current_vec[m.current_branch]
        self.motor_info.append(
            {"name": m.name, "kt": kt, "ke": ke, "coulomb": tc, "viscous": bv, "current": amp}
        )
        self.lines.append(f"* {m.name}: torque n k_t i, friction n tau_c sign(w) + n^2 b w")
        self.lines.append(f"{names.new('b_', f'{m.name}_torque')} 0 {w} I={_num(kt)}*{amp}")
        if tc > 0:
            self.lines.append(
                f"{names.new('b_', f'{m.name}_coulomb')} {w} 0 I={_num(tc)}*tanh(v({w})/{ws})"
            )
        if bv > 0:
            self.lines.append(f"{names.new('r_', f'{m.name}_viscous')} {w} 0 {_num(1.0 / bv)}")


def _switch_lines(
    b: Branch,
    values: Mapping[sp.Symbol, float],
    p: str,
    q: str,
    ammeter: str,
    gate_node: Mapping[str, str],
    names: _Names,
    models: list[str],
) -> list[str]:
    """SPICE lines of a gate or diode branch (off state, then on state)."""
    r_off = numeric_value(b.resistance[0], values, f"{b.name} off resistance")
    r_on = numeric_value(b.resistance[-1], values, f"{b.name} on resistance")
    e_off = numeric_value(b.emf[0], values, f"{b.name} off EMF")
    e_on = numeric_value(b.emf[-1], values, f"{b.name} on EMF")
    if b.control == "gate":
        if e_off != e_on:
            raise CircuitError(f"{b.name}: a gate branch needs the same EMF in both states")
        model = names.new("swm_", b.name)
        models.append(
            f".model {model} SW(Ron={_num(r_on)} Roff={_num(r_off)} "
            f"Vt={_num(SWITCH_VT)} Vh={_num(SWITCH_VH)})"
        )
        mid = names.new("x_", b.name)
        return [
            f"{ammeter} {p} {mid} DC {_num(e_on)}",
            f"{names.new('s_', b.name)} {mid} {q} {gate_node[b.gate]} 0 {model}",  # type: ignore[index]
        ]
    if e_off != 0:
        raise CircuitError(f"{b.name}: a diode branch must have no EMF when off")
    model = names.new("dm_", b.name)
    models.append(f".model {model} D(IS={_num(DIODE_IS)} N={_num(DIODE_N)} RS={_num(r_on)})")
    a1 = names.new("x_", b.name)
    out = [f"{ammeter} {p} {a1} DC 0", f"{names.new('r_', b.name)} {a1} {q} {_num(r_off)}"]
    if e_on != 0:
        a2 = names.new("y_", b.name)
        out.append(f"{names.new('v_th_', b.name)} {a1} {a2} DC {_num(e_on)}")
    else:
        a2 = a1
    out.append(f"{names.new('d_', b.name)} {a2} {q} {model}")
    return out


def to_netlist(
    system: System,
    *,
    u: float,
    t_stop: float,
    t_step: float,
    f_pwm: float | None = None,
    direction: int = +1,
    initial_speed: float | None = None,
    **options: object,
) -> str:
    """Write a system as an ngspice netlist (see the module docstring for the mapping).

    Parameters
    ----------
    system : System
        The system; numbers come from ``system.values``.
    u : float
        Damper command in [0, 1] [1]; the gate duties follow from the damper's gate logic.
    t_stop : float
        End of the transient [s].
    t_step : float
        Print step, also the largest time step unless ``t_max`` is given [s].
    f_pwm : float, optional
        PWM carrier frequency [Hz] (default: the system's).
    direction : int
        Shaft direction ±1 for the bridge's gate logic.
    initial_speed : float, optional
        Shaft speed at t = 0 [rad/s] (default: the mechanism's initial value).
    **options
        ``inputs`` (mechanism inputs held constant), ``reltol`` (1e-4), ``method``
        ("gear" or "trap"), ``t_max`` [s], ``edge`` (gate ramp time [s]),
        ``friction_smoothing`` (speed scale of the Coulomb tanh [rad/s]).

    Returns
    -------
    str
        The netlist, with a ``.control`` block that runs the transient and writes every
        vector to the binary raw file ``cosim_spice.raw`` in the working directory.
    """
    return build_deck(
        system,
        u=u,
        t_stop=t_stop,
        t_step=t_step,
        f_pwm=f_pwm,
        direction=direction,
        initial_speed=initial_speed,
        **options,  # type: ignore[arg-type]
    ).text
