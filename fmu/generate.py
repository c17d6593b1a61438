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

import hashlib
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import sympy as sp

from cosim.codegen import c_expression

from .c_text import (
    _TOKEN_PLACEHOLDER,
    _c_comment,
    _c_double,
    _c_string,
    c_assignments,
    c_check_parameter,
    c_switch_tables,
    c_variable_table,
)
from .spec import (
    Interface,
    PwmGate,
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

    def header(self, interface: Interface) -> str:
        spec = self.spec
        return f"""/*
 * Model {spec.name}: generated by cosim.fmu.generate -- do not edit.
 * {_c_comment(spec.description or "Switched model")}
 * Contract: model.h.
 */
#include <math.h>
#include <string.h>

#include "model.h"

const char model_identifier[] = {_c_string(spec.name)};
const char model_instantiation_token[] = "{_TOKEN_PLACEHOLDER}";
const int model_provides_model_exchange = {1 if interface in ("me", "both") else 0};
const int model_provides_co_simulation = {1 if interface in ("cs", "both") else 0};

const int model_n_states = {len(spec.states)};
const int model_n_outputs = {len(spec.outputs)};
const int model_n_inputs = {len(spec.inputs)};
const int model_n_params = {len(spec.parameters)};
const int model_n_switches = {len(spec.switches)};
const int model_n_indicators = {len(spec.transitions)};
const int model_workspace_doubles = 0;
const int model_stiff = 0;
const int model_exact = 0; /* integrated between events (no exact propagation) */
const int model_energy_states[1] = {{0}};
const int model_n_exact_fractions = 1;
const double model_exact_fractions[1] = {{1.0}};
const double model_exact_max_condition = 0.0;
const int model_n_period_means = 0;
const int model_period_mean_state[1] = {{0}};
const int model_period_mean_output[1] = {{0}};

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{{
    (void)p; (void)u; (void)mode; (void)t; (void)x;
    return 0;
}}
"""

    def tables(self, variables: list[VariableInfo]) -> str:
        spec = self.spec
        parts = [
            f"const int model_n_variables = {len(variables)};",
            *c_variable_table(variables),
            "",
            *c_switch_tables(
                [_c_double(x.nominal) for x in spec.states],
                [_c_double(t.nominal) for t in spec.transitions],
                [u.sampled for u in spec.inputs],
                [s.name for s in spec.switches],
                [s.modes for s in spec.switches],
                [s.start for s in spec.switches],
                [_indicator_name(spec, t) for t in spec.transitions],
            ),
        ]
        return "\n".join(parts) + "\n"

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

    def indicators(self) -> str:
        spec = self.spec
        lines = [
            "int model_event_indicators(const double *p, const double *u, const int *mode,",
            "                           double t, const double *x, double *g)",
            "{",
            "    (void)p; (void)u; (void)mode; (void)t; (void)x; (void)g;",
        ]
        for j, tr in enumerate(spec.transitions):
            k = next(i for i, s in enumerate(spec.switches) if s.name == tr.switch)
            sw = spec.switches[k]
            src = spec.mode_index(sw, tr.source)
            guard = sp.sympify(tr.guard).xreplace({sw.symbol: sp.Integer(src)})
            lines.append(f"    /* {_c_comment(_indicator_name(spec, tr))} */")
            lines.append(f"    if (mode[{k}] == {src}) {{")
            lines.append(c_assignments([f"g[{j}]"], [guard], self.symbols, indent="        "))
            lines.append("    } else {")
            lines.append(f"        g[{j}] = 1.0;")
            lines.append("    }")
        lines.append("    return 0;")
        lines.append("}")
        return "\n".join(lines) + "\n"

    def gate_call(self, function: str, gate: PwmGate) -> str:
        args = ", ".join(
            c_expression(e, self.symbols) for e in (gate.period, gate.phase, gate.on, gate.off)
        )
        return f"{function}(t, {args})"

    def update_modes(self) -> str:
        spec = self.spec
        ns = max(len(spec.switches), 1)
        nz = max(len(spec.transitions), 1)
        lines = [
            "int model_update_modes(const double *p, const double *u, int *mode, double t,",
            "                       double *x, const double *band, int max_passes)",
            "{",
            f"    double g[{nz}];",
            f"    int next[{ns}];",
            "    int total = 0;",
            "    int pass;",
            "    int k;",
            "",
            "    (void)p; (void)u; (void)t; (void)x; (void)band; (void)g;",
            "    for (k = 0; k < model_n_switches; k++) {",
            "        if (mode[k] < 0 || mode[k] >= model_switch_n_modes[k]) {",
            "            return -2;",
            "        }",
            "    }",
            "    for (pass = 0; pass < max_passes; pass++) {",
            "        int changes = 0;",
            "        for (k = 0; k < model_n_switches; k++) {",
            "            next[k] = mode[k];",
            "        }",
        ]
        for k, s in enumerate(spec.switches):
            if s.gate is not None:
                lines.append(f"        next[{k}] = {self.gate_call('cosim_pwm_gate', s.gate)};")
        if spec.transitions:
            lines.append("        if (model_event_indicators(p, u, mode, t, x, g) != 0) {")
            lines.append("            return -3;")
            lines.append("        }")
        for j, tr in enumerate(spec.transitions):
            k = next(i for i, s in enumerate(spec.switches) if s.name == tr.switch)
            sw = spec.switches[k]
            src = spec.mode_index(sw, tr.source)
            dst = spec.mode_index(sw, tr.target)
            lines.append(
                f"        if (mode[{k}] == {src} && next[{k}] == {src} && g[{j}] < -band[{j}]) {{"
            )
            lines.append(f"            next[{k}] = {dst};")
            lines.append("        }")
        lines += [
            "        for (k = 0; k < model_n_switches; k++) {",
            "            if (next[k] != mode[k]) {",
            "                mode[k] = next[k];",
            "                changes++;",
            "            }",
            "        }",
            "        if (changes == 0) {",
            "            return total;",
            "        }",
            "        total += changes;",
            "    }",
            "    return -1;",
            "}",
        ]
        return "\n".join(lines) + "\n"

    def time_events(self) -> str:
        spec = self.spec
        lines = [
            "double model_next_time_event(const double *p, const double *u, double t)",
            "{",
            "    double next = INFINITY;",
            "    double edge;",
            "",
            "    (void)p; (void)u; (void)t; (void)edge;",
        ]
        for s in spec.switches:
            if s.gate is None:
                continue
            lines.append(
                f"    edge = {self.gate_call('cosim_pwm_next_edge', s.gate)}; /* {s.name} */"
            )
            lines.append("    if (edge < next) {")
            lines.append("        next = edge;")
            lines.append("    }")
        lines += ["    return next;", "}", ""]
        lines += ["double model_next_sample_time(const double *p, double t)", "{"]
        if spec.sample_period is None:
            lines += ["    (void)p; (void)t;", "    return INFINITY;"]
        else:
            period = c_expression(spec.sample_period, self.symbols)
            phase = c_expression(spec.sample_phase, self.symbols)
            lines.append(f"    return cosim_clock_next(t, {period}, {phase});")
        lines.append("}")
        return "\n".join(lines) + "\n"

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
        return c_check_parameter(ranges)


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
        emitter.header(interface),
        emitter.tables(variables),
        emitter.configuration_function(),
        emitter.derivatives(),
        emitter.outputs(),
        emitter.indicators(),
        emitter.update_modes(),
        emitter.time_events(),
        emitter.jacobian(),
        emitter.check_parameter(variables),
    ]
    code = "\n".join(s for s in sections if s)
    digest = hashlib.sha256(code.encode("utf-8")).digest()
    token = "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"
    return GeneratedModel(
        code=code.replace(_TOKEN_PLACEHOLDER, token), token=token, variables=variables
    )
