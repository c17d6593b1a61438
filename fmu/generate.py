"""Turn a switched model written in sympy into the model C file of the FMU runtime.

The runtime in ``fmu/runtime`` is model independent; ``model.h`` there states the
contract a model file fulfils. This module writes that file from a `SwitchedModelSpec`:
states, inputs, parameters and switches as sympy symbols, derivative and output
expressions (one list for all configurations, possibly using the switch symbols, or one
list per configuration), PWM gates whose edges are time events, and transitions whose
guards are event indicators.

The C code comes from the one printer, `cosim.codegen.c_expression`, after common-subexpression
elimination (`sympy.cse`); Jacobians for directional derivatives are differentiated
symbolically.

Example
-------
>>> import sympy as sp
>>> i, R, L, V, T, d, g = sp.symbols("i R L V T d g")
>>> spec = SwitchedModelSpec(
...     name="rl_pwm",
...     states=[State(i, 0.0, "A", "inductor current")],
...     derivatives=[(g * V - R * i) / L],
...     parameters=[Parameter(R, 10.0, "Ohm", lower=0.0, lower_open=True),
...                 Parameter(L, 1e-2, "H", lower=0.0, lower_open=True),
...                 Parameter(V, 12.0, "V"), Parameter(T, 1e-3, "s", lower=0.0, lower_open=True)],
...     inputs=[Input(d, 0.5, "1", lower=0.0, upper=1.0, sampled=True)],
...     switches=[Switch("gate", g, gate=PwmGate(period=T, on=0, off=d * T))],
...     sample_period=T,
... )
>>> code = generate_model_c(spec).code
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import sympy as sp

from cosim.codegen import c_expression

from .c_text import (
    ModelMetadata,
    _array,
    _c_comment,
    c_assignments,
    c_metadata,
    c_range_tables,
    with_token,
)
from .spec import (
    Interface,
    SwitchedModelSpec,
    _indicator_name,
)
from .variable_table import VariableInfo, variable_table

__all__ = ["GeneratedModel", "generate_model_c"]


@dataclass(frozen=True)
class GeneratedModel:
    """Result of `generate_model_c`."""

    code: str
    token: str
    variables: list[VariableInfo]


class _Emitter:
    def __init__(self, spec: SwitchedModelSpec) -> None:
        self.spec = spec
        self.symbols: dict[sp.Symbol, str] = {spec.time: "t"}
        for i, p in enumerate(spec.parameters):
            self.symbols[p.symbol] = f"p[{i}]"
        for i, u in enumerate(spec.inputs):
            self.symbols[u.symbol] = f"u[{i}]"
        for i, x in enumerate(spec.states):
            self.symbols[x.symbol] = f"x[{i}]"
        for k, s in enumerate(spec.switches):
            self.symbols[s.symbol] = f"mode[{k}]"
        self.configurations = spec.configurations
        self.radix = [len(s.modes) for s in spec.switches]

    # -- helpers --------------------------------------------------------------------------

    def config_index(self, config: tuple[int, ...]) -> int:
        index = 0
        for k in reversed(range(len(config))):
            index = index * self.radix[k] + config[k]
        return index

    def fix_modes(self, expr: object, config: tuple[int, ...]) -> sp.Expr:
        return sp.sympify(expr).xreplace(
            {s.symbol: sp.Integer(m) for s, m in zip(self.spec.switches, config, strict=True)}
        )

    def per_configuration(
        self, items: Sequence[object]
    ) -> dict[tuple[int, ...] | None, list[sp.Expr]]:
        """Expressions per configuration (key None: one list for all)."""
        if not any(isinstance(it, Mapping) for it in items):
            return {None: [sp.sympify(it) for it in items]}
        result: dict[tuple[int, ...] | None, list[sp.Expr]] = {}
        normalized = []
        for it in items:
            if isinstance(it, Mapping):
                normalized.append({self.spec.configuration_key(k): v for k, v in it.items()})
            else:
                normalized.append(it)
        for c in self.configurations:
            result[c] = [
                self.fix_modes(it[c] if isinstance(it, dict) else it, c) for it in normalized
            ]
        return result

    def derivative_lists(self) -> dict[tuple[int, ...] | None, list[sp.Expr]]:
        d = self.spec.derivatives
        if isinstance(d, Mapping):
            items = {self.spec.configuration_key(k): list(v) for k, v in d.items()}
            return {c: [self.fix_modes(e, c) for e in items[c]] for c in self.configurations}
        return {None: [sp.sympify(e) for e in d]}

    def dispatch(
        self,
        lists: Mapping[tuple[int, ...] | None, list[sp.Expr]],
        body: Callable[[list[sp.Expr], str], str],
    ) -> str:
        """Code running ``body(exprs, indent)`` for the current configuration."""
        if None in lists:
            return body(lists[None], "    ") + "\n    return 0;"
        lines = ["    switch (configuration(mode)) {"]
        for c in self.configurations:
            modes = ", ".join(
                f"{s.name}={s.modes[m]}" for s, m in zip(self.spec.switches, c, strict=True)
            )
            lines.append(f"    case {self.config_index(c)}: {{ /* {_c_comment(modes)} */")
            text = body(lists[c], "        ")
            if text:
                lines.append(text)
            lines.append("        return 0;")
            lines.append("    }")
        lines.append("    default:")
        lines.append("        return -2;")
        lines.append("    }")
        return "\n".join(lines)

    # -- sections -------------------------------------------------------------------------

    def header(self) -> str:
        spec = self.spec
        return f"""/*
 * Model {spec.name}: generated by cosim.fmu.generate -- do not edit.
 * {_c_comment(spec.description or "Switched model")}
 * Contract: model.h.
 */
#include <math.h>
#include <string.h>

#include "model.h"

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{{
    (void)p; (void)u; (void)mode; (void)t; (void)x;
    return 0;
}}
"""

    def tables(self, variables: list[VariableInfo], interface: Interface) -> str:
        spec = self.spec
        return c_metadata(
            ModelMetadata(
                name=spec.name,
                interface=interface,
                variables=variables,
                n_states=len(spec.states),
                n_outputs=len(spec.outputs),
                n_inputs=len(spec.inputs),
                n_params=len(spec.parameters),
                sampled=[u.sampled for u in spec.inputs],
                switch_names=[s.name for s in spec.switches],
                switch_modes=[s.modes for s in spec.switches],
                switch_start=[s.start for s in spec.switches],
                indicator_names=[_indicator_name(spec, t) for t in spec.transitions],
                state_nominals=[x.nominal for x in spec.states],
                indicator_nominals=[t.nominal for t in spec.transitions],
            )
        )

    def uses_configurations(self) -> bool:
        return isinstance(self.spec.derivatives, Mapping) or any(
            isinstance(y.expr, Mapping) for y in self.spec.outputs
        )

    def configuration_function(self) -> str:
        if not self.spec.switches or not self.uses_configurations():
            return ""
        terms = "mode[0]"
        stride = 1
        for k in range(1, len(self.spec.switches)):
            stride *= self.radix[k - 1]
            terms += f" + {stride} * mode[{k}]"
        return (
            "/* Index of the configuration, first switch fastest. */\n"
            "static int configuration(const int *mode)\n{\n"
            f"    return {terms};\n}}\n"
        )

    def derivatives(self) -> str:
        names = [f"der({x.variable_name})" for x in self.spec.states]
        return self._vector_function("model_derivatives", "dx", self.derivative_lists(), names)

    def outputs(self) -> str:
        lists = self.per_configuration([y.expr for y in self.spec.outputs])
        return self._vector_function(
            "model_outputs", "y", lists, [y.name for y in self.spec.outputs]
        )

    def _vector_function(self, function: str, target: str, lists, names: list[str]) -> str:
        """``int function(p, u, mode, t, x, target)`` filling ``target[i]`` per configuration."""

        def body(exprs: list[sp.Expr], indent: str) -> str:
            return c_assignments(
                [f"{target}[{i}]" for i in range(len(exprs))],
                exprs,
                self.symbols,
                indent=indent,
                comments=names,
            )

        align = " " * len(f"int {function}(")
        return (
            f"int {function}(const double *p, const double *u, const int *mode, double t,\n"
            f"{align}const double *x, double *{target})\n{{\n"
            f"    (void)p; (void)u; (void)mode; (void)t; (void)x; (void){target};\n"
            f"{self.dispatch(lists, body)}\n}}\n"
        )

    def switching(self) -> str:
        """The tables and expressions ``runtime/spec_model.h`` reads (its switching rules:
        indicators, mode updates, time events, the sampling clock), and its inclusion."""
        spec, symbols = self.spec, self.symbols
        index = {s.name: k for k, s in enumerate(spec.switches)}
        rows = [(index[tr.switch], spec.switches[index[tr.switch]], tr) for tr in spec.transitions]
        src = [spec.mode_index(sw, tr.source) for _k, sw, tr in rows]
        dst = [spec.mode_index(sw, tr.target) for _k, sw, tr in rows]
        guards = [
            sp.sympify(tr.guard).xreplace({sw.symbol: sp.Integer(s)})
            for (_k, sw, tr), s in zip(rows, src, strict=True)
        ]
        gated = [(k, s.gate) for k, s in enumerate(spec.switches) if s.gate is not None]
        gate_t, gate_e = [], []
        for j, (_k, gate) in enumerate(gated):
            for name, e in zip(
                ("period", "phase", "on", "off"),
                (gate.period, gate.phase, gate.on, gate.off),
                strict=True,
            ):
                gate_t.append(f"{name}[{j}]")
                gate_e.append(sp.sympify(e))
        clock = [spec.sample_period, spec.sample_phase] if spec.sample_period is not None else []
        return "\n".join(
            [
                f"#define SPEC_NS {len(spec.switches)}",
                f"#define SPEC_NT {len(rows)}",
                f"#define SPEC_NG {len(gated)}",
                f"#define SPEC_SAMPLED {1 if clock else 0}",
                _array("int", "spec_tr_switch", [str(k) for k, _s, _t in rows]),
                _array("int", "spec_tr_source", [str(s) for s in src]),
                _array("int", "spec_tr_target", [str(s) for s in dst]),
                _array("int", "spec_gate_switch", [str(k) for k, _g in gated]),
                "static void spec_guards(const double *p, const double *u, const int *mode,"
                " double t,\n                        const double *x, double *g)\n{\n"
                "    (void)p; (void)u; (void)mode; (void)t; (void)x; (void)g;\n"
                + c_assignments([f"g[{j}]" for j in range(len(rows))], guards, symbols)
                + "\n}",
                "static void spec_gates(const double *p, const double *u, double *period,"
                " double *phase,\n                       double *on, double *off)\n{\n"
                "    (void)p; (void)u; (void)period; (void)phase; (void)on; (void)off;\n"
                + c_assignments(gate_t, gate_e, symbols)
                + "\n}",
                "static void spec_sample(const double *p, double *period, double *phase)\n{\n"
                "    (void)p; (void)period; (void)phase;\n"
                + c_assignments(["*period", "*phase"][: len(clock)], clock, symbols)
                + "\n}",
                '#include "spec_model.h"',
                "",
            ]
        )

    def jacobian(self) -> str:
        spec = self.spec
        xs = [x.symbol for x in spec.states]
        us = [u.symbol for u in spec.inputs]
        nx, nu, ny = len(xs), len(us), len(spec.outputs)
        f_lists = self.derivative_lists()
        y_lists = self.per_configuration([y.expr for y in spec.outputs])
        keys = [None] if (None in f_lists and None in y_lists) else self.configurations

        def pick(lists: Mapping, c: tuple[int, ...] | None) -> list[sp.Expr]:
            if None in lists:
                exprs = lists[None]
                return [self.fix_modes(e, c) for e in exprs] if c is not None else exprs
            return lists[c]

        def body(c: tuple[int, ...] | None, indent: str) -> str:
            f = pick(f_lists, c)
            y = pick(y_lists, c)
            targets: list[str] = []
            exprs: list[sp.Expr] = []
            blocks = [
                ("dfdx", f, xs, nx),
                ("dfdu", f, us, nu),
                ("dydx", y, xs, nx),
                ("dydu", y, us, nu),
            ]
            for name, rows, cols, ncols in blocks:
                for i, e in enumerate(rows):
                    for j, s in enumerate(cols):
                        d = sp.diff(e, s)
                        if d != 0:
                            targets.append(f"{name}[{i * ncols + j}]")
                            exprs.append(d)
            if not targets:
                return ""
            mapped = [e.xreplace({s: sp.Symbol(v) for s, v in self.symbols.items()}) for e in exprs]
            replacements, reduced = sp.cse(mapped, symbols=sp.numbered_symbols("w"))
            lines = [
                f"{indent}const double {c_expression(t)} = {c_expression(v)};"
                for t, v in replacements
            ]
            for target, value in zip(targets, reduced, strict=True):
                array = target.split("[", 1)[0]
                lines.append(f"{indent}if ({array} != NULL) {target} = {c_expression(value)};")
            return "\n".join(lines)

        lines = [
            "int model_jacobian(const double *p, const double *u, const int *mode, double t,",
            "                   const double *x, double *dfdx, double *dfdu, double *dydx,",
            "                   double *dydu)",
            "{",
            "    (void)p; (void)u; (void)mode; (void)t; (void)x;",
            f"    if (dfdx != NULL) memset(dfdx, 0, sizeof(double) * {nx * nx});",
            f"    if (dfdu != NULL) memset(dfdu, 0, sizeof(double) * {nx * nu});",
            f"    if (dydx != NULL) memset(dydx, 0, sizeof(double) * {ny * nx});",
            f"    if (dydu != NULL) memset(dydu, 0, sizeof(double) * {ny * nu});",
        ]
        if keys == [None]:
            text = body(None, "    ")
            if text:
                lines.append(text)
            lines.append("    return 0;")
        else:
            lines.append("    switch (configuration(mode)) {")
            for c in self.configurations:
                lines.append(f"    case {self.config_index(c)}: {{")
                text = body(c, "        ")
                if text:
                    lines.append(text)
                lines.append("        return 0;")
                lines.append("    }")
            lines += ["    default:", "        return -2;", "    }"]
        lines.append("}")
        return "\n".join(lines) + "\n"

    def check_parameter(self, variables: list[VariableInfo]) -> str:
        spec = self.spec
        ranges = []
        for v in variables:
            if v.role in ("parameter", "input"):
                item = (spec.parameters if v.role == "parameter" else spec.inputs)[v.index]
                bounds = (item.lower, item.upper, item.lower_open, item.upper_open)
                ranges.append((v.value_reference, v.name, *bounds, item.unit))
        return c_range_tables(ranges)


def generate_model_c(spec: SwitchedModelSpec, *, interface: Interface = "both") -> GeneratedModel:
    """Write the model C file for ``spec``.

    Parameters
    ----------
    spec : SwitchedModelSpec
        The model.
    interface : {"me", "cs", "both"}
        FMI interfaces the FMU declares (the binary refuses the others).

    Returns
    -------
    GeneratedModel
        The C code, its instantiation token (a UUID derived from the code) and the
        variable table.
    """
    if interface not in ("me", "cs", "both"):
        raise ValueError(f"interface = {interface!r}; accepted: 'me', 'cs', 'both'")
    emitter = _Emitter(spec)
    variables = variable_table(spec)
    sections = [
        emitter.header(),
        emitter.tables(variables, interface),
        emitter.configuration_function(),
        emitter.derivatives(),
        emitter.outputs(),
        emitter.switching(),
        emitter.jacobian(),
        emitter.check_parameter(variables),
    ]
    # The token covers the included rules too: a changed header is another model.
    rules = (Path(__file__).parent / "runtime" / "spec_model.h").read_text(encoding="utf-8")
    code, token = with_token("\n".join(s for s in sections if s), rules)
    return GeneratedModel(code=code, token=token, variables=variables)
