"""The ``[mechanism]`` section of a model file: states, inputs, equations and the ledger.

The shaft state's equation may contain ``tau_damper``, the torque of the coupled motors
[N·m]; it is split into the shaft inertia and the mechanism's own torque. A mechanism
whose energy terms do not balance along its dynamics is refused.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

import sympy as sp
from cosim.models.expressions import parse_expression
from cosim.models.file_fields import TAU_DAMPER, FieldReader

from cosim.mechanism import InputSpec, Mechanism
from cosim.parameters import Parameter

__all__ = ["MechanismSection"]


_TAU = sp.Symbol(TAU_DAMPER, real=True)


class MechanismSection(FieldReader):
    """Reader of the ``[mechanism]`` section."""

    def mechanism(self, section: Any) -> Mechanism:
        f = "mechanism"
        self.table(
            section,
            f,
            (
                "name",
                "states",
                "inputs",
                "shaft",
                "parameters",
                "equations",
                "shaft_inertia",
                "shaft_torque",
                "work",
                "dissipation",
                "stored",
                "signals",
            ),
            ("name", "states", "shaft", "equations"),
        )
        mname = self.ident(section["name"], f"{f}.name")
        states = section["states"]
        if not isinstance(states, list) or not states:
            raise self.err(f"{f}.states", "must be a non-empty array of {name, unit, initial}")
        sym: dict[str, sp.Basic] = {}
        order, units, initial = self._mechanism_states(states, f, mname, sym)
        inputs = self._mechanism_inputs(section, f, sym, mname)
        # Parameters become mechanism parameters "<mechanism>.<name>" so they can be
        # overridden like any other; `parameters` adds ones no equation mentions.
        used = self._listed_parameters(section, f)
        used += [i.delay.split(".", 1)[1] for i in inputs if i.delay]
        psym = {p: sp.Symbol(f"{mname}.{p}", real=True) for p in self.values}
        direction = sp.Symbol(f"{mname}.direction", real=True)
        names = {**psym, **sym, "direction": direction}

        def expr(obj: Any, field: str, *, tau: bool = False) -> sp.Expr:
            e = parse_expression(obj, {**names, TAU_DAMPER: _TAU} if tau else names, where=field)
            for s in e.free_symbols:
                base = str(s).split(".", 1)[-1]
                if s in psym.values() and base not in used:
                    used.append(base)
            return e

        state_names = [str(s).split(".", 1)[1] for s in order]
        shaft_name = self.text(section["shaft"], f"{f}.shaft", tuple(state_names))
        shaft = sym[shaft_name]
        eqs = self.table(section["equations"], f"{f}.equations", tuple(state_names))
        rhs: dict[sp.Symbol, sp.Expr] = {}
        for sname in state_names:
            if sname == shaft_name:
                continue
            if sname not in eqs:
                raise self.err(f"{f}.equations", f"missing the equation of state {sname!r}")
            rhs[sym[sname]] = expr(eqs[sname], self.where(f"{f}.equations.{sname}"))
        inertia, torque = self._mechanism_shaft(
            section, f, eqs.get(shaft_name), shaft_name, expr, set(psym.values())
        )
        terms, signals = self._mechanism_terms(section, f, expr)
        parameters = self._mechanism_parameters(mname, used)
        mech = Mechanism(
            name=mname,
            states=order,
            units=units,
            shaft_speed=shaft,
            shaft_inertia=inertia,
            shaft_torque=torque,
            rhs=rhs,
            inputs=inputs,
            parameters=parameters,
            work=terms["work"],
            dissipation=terms["dissipation"],
            stored=terms["stored"],
            signals=signals,
            initial=initial,
        )
        self._check_ledger(mech, f)
        return mech

    def _listed_parameters(self, section: Any, f: str) -> list[str]:
        """The file's parameters that ``parameters`` names for the mechanism (ones no
        equation mentions)."""
        listed = section.get("parameters", [])
        if not isinstance(listed, list):
            raise self.err(f"{f}.parameters", "must be a list of parameter names")
        for pn in listed:
            if self.text(pn, f"{f}.parameters") not in self.values:
                raise self.err(f"{f}.parameters", f"{pn!r} is not a parameter of this file")
        return list(listed)

    def _mechanism_shaft(
        self, section: Any, f: str, equation: Any, shaft_name: str, expr, parameters: set
    ) -> tuple[sp.Expr, sp.Expr]:
        """Inertia [kg·m²] and torque [N·m] of the shaft: split from its equation, or as
        ``shaft_inertia`` and ``shaft_torque`` (either, not both)."""
        if equation is not None:
            if "shaft_inertia" in section or "shaft_torque" in section:
                raise self.err(
                    f"{f}.equations.{shaft_name}",
                    "give either the shaft equation or shaft_inertia and shaft_torque, not both",
                )
            return self._split_shaft(
                expr(equation, self.where(f"{f}.equations.{shaft_name}"), tau=True),
                f"{f}.equations.{shaft_name}",
                parameters,
            )
        if "shaft_inertia" not in section or "shaft_torque" not in section:
            raise self.err(
                f"{f}.equations",
                f"missing the equation of the shaft state {shaft_name!r} (or "
                "shaft_inertia and shaft_torque)",
            )
        inertia = expr(section["shaft_inertia"], self.where(f"{f}.shaft_inertia"))
        if inertia.free_symbols - parameters:
            raise self.err(f"{f}.shaft_inertia", "must depend on parameters only")
        return inertia, expr(section["shaft_torque"], self.where(f"{f}.shaft_torque"))

    def _mechanism_states(
        self, states: list, f: str, mname: str, sym: dict[str, sp.Basic]
    ) -> tuple[list[sp.Symbol], dict[sp.Symbol, str], dict[sp.Symbol, float]]:
        """The states in order, their units and initial values (``sym`` gains their names)."""
        order: list[sp.Symbol] = []
        units: dict[sp.Symbol, str] = {}
        initial: dict[sp.Symbol, float] = {}
        for k, st in enumerate(states):
            sf = f"{f}.states[{k}]"
            self.table(st, sf, ("name", "unit", "initial"), ("name", "unit"))
            sname = self.fresh(st["name"], f"{sf}.name", {*sym, *self.values})
            s = sp.Symbol(f"{mname}.{sname}", real=True)
            sym[sname] = s
            order.append(s)
            units[s] = self.text(st["unit"], f"{sf}.unit")
            initial[s] = float(self.number(st.get("initial", 0.0), f"{sf}.initial"))
        return order, units, initial

    def _mechanism_inputs(
        self, section: Any, f: str, sym: dict[str, sp.Basic], mname: str
    ) -> list[InputSpec]:
        """The mechanism's inputs with checked ranges and defaults (``sym`` gains them);
        ``delay`` names the file parameter that is the input's dead time [s]."""
        inputs: list[InputSpec] = []
        if not isinstance(section.get("inputs", []), list):
            raise self.err(f"{f}.inputs", "must be an array of {name, range, unit, default}")
        for k, spec in enumerate(section.get("inputs", [])):
            inf = f"{f}.inputs[{k}]"
            self.table(
                spec,
                inf,
                ("name", "range", "unit", "description", "default", "delay"),
                ("name", "range"),
            )
            iname = self.fresh(spec["name"], f"{inf}.name", {*sym, *self.values})
            rng = spec["range"]
            if not isinstance(rng, list) or len(rng) != 2:
                raise self.err(f"{inf}.range", f"{rng!r} must be [lower, upper]")
            lo, hi = (float(self.number(r, f"{inf}.range")) for r in rng)
            if not lo <= hi:
                raise self.err(f"{inf}.range", f"[{lo:g}, {hi:g}] is empty")
            default = float(self.number(spec.get("default", lo), f"{inf}.default"))
            if not lo <= default <= hi:
                raise self.err(f"{inf}.default", f"{default:g} is outside [{lo:g}, {hi:g}]")
            inputs.append(
                InputSpec(
                    iname,
                    lo,
                    hi,
                    self.text(spec.get("unit", "1"), f"{inf}.unit"),
                    self.text(spec.get("description", ""), f"{inf}.description"),
                    default,
                    delay=self._delay(spec, inf, mname),
                )
            )
            sym[iname] = inputs[-1].symbol
        return inputs

    def _mechanism_terms(
        self, section: Any, f: str, expr: Callable[..., sp.Expr]
    ) -> tuple[dict[str, dict[str, sp.Expr]], dict[str, tuple[sp.Expr, str]]]:
        """The ledger terms (work, dissipation, stored) and the extra signals."""
        terms: dict[str, dict[str, sp.Expr]] = {}
        for part in ("work", "dissipation", "stored"):
            sec = section.get(part, {})
            self.table(sec, f"{f}.{part}", tuple(sec) if isinstance(sec, dict) else ())
            terms[part] = {
                self.ident(k, f"{f}.{part}.{k}"): expr(v, self.where(f"{f}.{part}.{k}"))
                for k, v in sec.items()
            }
        signals: dict[str, tuple[sp.Expr, str]] = {}
        sig = section.get("signals", {})
        self.table(sig, f"{f}.signals", tuple(sig) if isinstance(sig, dict) else ())
        for k, spec in sig.items():
            sf = f"{f}.signals.{k}"
            self.ident(k, sf)
            self.table(spec, sf, ("expression", "unit"), ("expression",))
            signals[k] = (
                expr(spec["expression"], self.where(f"{sf}.expression")),
                self.text(spec.get("unit", "1"), f"{sf}.unit"),
            )
        return terms, signals

    def _delay(self, spec: dict, inf: str, mname: str) -> str:
        """``<mechanism>.<parameter>`` of an input's ``delay``, or "" (none)."""
        if "delay" not in spec:
            return ""
        name = self.text(spec["delay"], f"{inf}.delay", tuple(self.values))
        return f"{mname}.{name}"

    def _mechanism_parameters(self, mname: str, used: list[str]) -> list[Parameter]:
        """The file's parameters the mechanism uses, as ``<mechanism>.<name>``, file order."""
        parameters = []
        for pn in (p for p in self.values if p in used):
            meta = self.params[pn]
            parameters.append(
                Parameter(
                    f"{mname}.{pn}",
                    self.values[pn],
                    meta["unit"],
                    meta["description"],
                    meta["source"],
                    meta["lower"],
                    meta["upper"],
                )
            )
        return parameters

    def _split_shaft(self, e: sp.Expr, field: str, params: set) -> tuple[sp.Expr, sp.Expr]:
        # f = (τ_own + τ_damper) / I: I = 1 / (∂f/∂τ_damper), τ_own = f(τ_damper = 0) · I.
        if _TAU not in e.free_symbols:
            raise self.err(field, f"the shaft equation must contain {TAU_DAMPER} (motor torque)")
        c = sp.diff(e, _TAU)
        if c.free_symbols - params or c == 0:
            raise self.err(
                field,
                f"the shaft equation must be linear in {TAU_DAMPER} with a constant factor "
                "1/inertia",
            )
        inertia = 1 / c
        return inertia, sp.expand(e.subs(_TAU, 0) * inertia)

    def _check_ledger(self, mech: Mechanism, field: str) -> None:
        """Refuse a mechanism whose ledger cannot close.

        Along the dynamics, d(stored)/dt must equal work − dissipation + τ_damper·ω
        identically (with no inertia of its own the shaft passes its torque on, so work
        − dissipation = τ_own·ω). Checked at random states, inputs and torques.
        """
        vals = {sp.Symbol(p.name, real=True): p.value for p in mech.parameters}
        inertia = sp.sympify(mech.shaft_inertia).subs(vals)
        if inertia.free_symbols or not float(inertia) >= 0:
            raise self.err(f"{field}.shaft_inertia", f"{inertia} is not a constant >= 0 kg·m²")
        zero = sp.Integer(0)
        work = sum(mech.work.values(), zero)
        diss = sum(mech.dissipation.values(), zero)
        if float(inertia) > 0:
            tau = sp.Symbol("__tau", real=True)
            stored = sum(mech.stored.values(), zero)
            accel = (mech.shaft_torque + tau) / mech.shaft_inertia
            flows = {s: accel if s == mech.shaft_speed else mech.rhs[s] for s in mech.states}
            dE = sum((sp.diff(stored, s) * flows[s] for s in mech.states), zero)
            parts = [dE, -work, diss, -tau * mech.shaft_speed]
        else:
            parts = [work, -diss, -mech.shaft_torque * mech.shaft_speed]
        parts = [sp.sympify(e).subs(vals) for e in parts]
        free = sorted(set().union(*(e.free_symbols for e in parts)), key=str)
        fn = sp.lambdify(free, parts, "math")
        rng = random.Random(2026)
        for _ in range(6):
            point = [
                rng.choice((-1.0, 1.0)) if s == mech.direction else rng.uniform(-1.3, 1.3)
                for s in free
            ]
            try:
                terms = [float(x) for x in fn(*point)]
            except (ValueError, ZeroDivisionError, OverflowError, TypeError):
                continue
            if abs(sum(terms)) > 1e-9 * max(sum(abs(x) for x in terms), 1e-300):
                raise self.err(
                    field,
                    "the energy terms do not balance: d(stored)/dt - (work - dissipation + "
                    f"tau_damper*shaft) = {sum(terms):.3g} W at a test point (state every "
                    "work, dissipation and stored term of the equations)",
                )
