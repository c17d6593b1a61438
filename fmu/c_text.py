"""C text from Python values: assignments by the one sympy printer, literals, arrays and the
model.h tables (variables, switches, range checks) every generated model file carries."""

from __future__ import annotations

import hashlib
import math
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import sympy as sp

from cosim.codegen import c_expression
from cosim.engines.propagator import MAX_CONDITION, SAMPLE_FRACTIONS
from cosim.parameters import range_text

from .variable_table import VariableInfo

_TOKEN_PLACEHOLDER = "@@INSTANTIATION_TOKEN@@"


def _array(ctype: str, name: str, values: list[str], dummy: str = "0") -> str:
    return c_array(ctype, name, values, dummy, storage="static ")


def _function(signature: str, targets: list[str], exprs: list, symbols, unused: str) -> str:
    body = c_assignments(targets, exprs, symbols, indent="    ") if targets else ""
    return f"{signature}\n{{\n    {unused}\n{body}\n}}\n"


def _jacobian_function(
    signature: str, blocks: list[tuple[str, list]], args: list, symbols, unused: str
) -> str:
    """C function filling row-major Jacobian blocks ``name[row * NA + a]`` by sympy.

    Derivatives are taken almost everywhere: a Dirac delta (the derivative of a sign or a
    step, e.g. of Coulomb friction) is zero away from its kink, where the engines switch
    modes by events instead.
    """
    targets, exprs = [], []
    for name, rows in blocks:
        for r, e in enumerate(rows):
            e = sp.sympify(e)
            for a, sym in enumerate(args):
                de = sp.diff(e, sym)
                if de.has(sp.DiracDelta):
                    de = de.replace(sp.DiracDelta, lambda *_a: sp.Integer(0))
                if de != 0:
                    targets.append(f"{name}[{r} * NA + {a}]")
                    exprs.append(de)
    clear = "".join(f"    memset({name}, 0, sizeof({name}));\n" for name, _rows in blocks)
    body = c_assignments(targets, exprs, symbols, indent="    ") if targets else ""
    return f"{signature}\n{{\n    {unused}\n{clear}{body}\n}}\n"


def c_assignments(
    targets: Sequence[str],
    exprs: Sequence[object],
    symbols: Mapping[sp.Symbol, str],
    *,
    indent: str = "    ",
    temp_prefix: str = "w",
    comments: Sequence[str] | None = None,
) -> str:
    """C statements assigning ``exprs`` to ``targets`` after common-subexpression elimination.

    Parameters
    ----------
    targets : sequence of str
        C lvalues, e.g. ``["dx[0]", "dx[1]"]``.
    exprs : sequence of sympy.Expr
        Expressions, one per target.
    symbols : mapping of sympy.Symbol to str
        C text for each symbol.
    indent : str
        Indentation of every line.
    temp_prefix : str
        Prefix of the ``const double`` temporaries.
    comments : sequence of str, optional
        A trailing comment per assignment.

    Returns
    -------
    str
        The statements, one per line.
    """
    if len(targets) != len(exprs):
        raise ValueError("targets and exprs differ in length")
    if not targets:
        return ""
    mapped = [sp.sympify(e).xreplace({s: sp.Symbol(c) for s, c in symbols.items()}) for e in exprs]
    replacements, reduced = sp.cse(mapped, symbols=sp.numbered_symbols(temp_prefix))
    lines = [
        f"{indent}const double {c_expression(t)} = {c_expression(v)};" for t, v in replacements
    ]
    for k, (target, value) in enumerate(zip(targets, reduced, strict=True)):
        comment = f" /* {comments[k]} */" if comments else ""
        lines.append(f"{indent}{target} = {c_expression(value)};{comment}")
    return "\n".join(lines)


def _c_string(text: str) -> str:
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in ('"', "\\"):
            out.append("\\" + ch)
        elif 32 <= byte < 127 and ch != "?":
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _c_double(value: float) -> str:
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    text = repr(float(value))
    return text


def _c_comment(text: str) -> str:
    return text.replace("*/", "* /")


def c_array(ctype: str, name: str, values: list[str], dummy: str, storage: str = "") -> str:
    """A C array definition; an empty one holds ``dummy`` (C has no zero-size arrays)."""
    body = ", ".join(values) if values else f"{dummy} /* unused */"
    return f"{storage}const {ctype} {name}[{max(len(values), 1)}] = {{{body}}};"


def c_variable_table(variables: Sequence[VariableInfo]) -> list[str]:
    """Lines of the ``model_variables`` table of ``model.h``."""
    rows = [f"const ModelVariable model_variables[{len(variables)}] = {{"]
    for v in variables:
        start = v.start if v.start is not None else 0.0
        rows.append(
            f"    {{{_c_string(v.name)}, {v.value_reference}u, {_ROLE_ENUM[v.role]}, "
            f"{v.index}, {_CAUSALITY_ENUM[v.causality]}, {_VARIABILITY_ENUM[v.variability]}, "
            f"{'MODEL_TYPE_INTEGER' if v.type == 'Integer' else 'MODEL_TYPE_REAL'}, "
            f"{_c_string(v.unit)}, {_c_string(v.description)}, {_c_double(float(start))}}},"
        )
    return [*rows, "};"]


def c_switch_tables(
    state_nominals: list[str],
    indicator_nominals: list[str],
    sampled: Sequence[bool],
    switch_names: Sequence[str],
    switch_modes: Sequence[Sequence[str]],
    switch_start: Sequence[int],
    indicator_names: Sequence[str],
) -> list[str]:
    """Lines of the nominal, sampled-input, switch, mode and indicator tables of ``model.h``."""
    offsets = [str(sum(len(m) for m in switch_modes[:k])) for k in range(len(switch_modes))]
    return [
        c_array("double", "model_state_nominals", state_nominals, "1.0"),
        c_array("double", "model_indicator_nominals", indicator_nominals, "1.0"),
        c_array("int", "model_input_sampled", ["1" if s else "0" for s in sampled], "0"),
        c_array("int", "model_switch_n_modes", [str(len(m)) for m in switch_modes], "2"),
        c_array("int", "model_switch_start", [str(s) for s in switch_start], "0"),
        c_array("char *const", "model_switch_names", [_c_string(s) for s in switch_names], '""'),
        c_array("int", "model_switch_mode_offset", offsets, "0"),
        c_array(
            "char *const",
            "model_mode_names",
            [_c_string(m) for modes in switch_modes for m in modes],
            '""',
        ),
        c_array(
            "char *const", "model_indicator_names", [_c_string(s) for s in indicator_names], '""'
        ),
    ]


@dataclass(frozen=True)
class ModelMetadata:
    """What model.h's metadata tables say of one model file (`c_metadata` writes them).

    ``exact``: Co-Simulation propagates every configuration in closed form (the ledger
    states ``energy_states``); ``period_means``: (integral state, output) pairs; nominals
    default to 1.
    """

    name: str
    interface: str
    variables: Sequence[VariableInfo]
    n_states: int
    n_outputs: int
    n_inputs: int
    n_params: int
    sampled: Sequence[bool]
    switch_names: Sequence[str]
    switch_modes: Sequence[Sequence[str]]
    switch_start: Sequence[int]
    indicator_names: Sequence[str]
    state_nominals: Sequence[float] = ()
    indicator_nominals: Sequence[float] = ()
    workspace: str = "0"
    stiff: bool = False
    exact: bool = False
    energy_states: Sequence[int] = ()
    period_means: Sequence[tuple[int, int]] = ()


def c_metadata(m: ModelMetadata) -> str:
    """model.h's metadata: sizes, interfaces, exact-propagation tables (the sampling rule is
    the in-process engine's), period means, the variable and switch tables."""
    energy = ["1" if i in set(m.energy_states) else "0" for i in range(m.n_states)]
    fractions = [_c_double(float(f)) for f in SAMPLE_FRACTIONS]
    means = m.period_means
    nominals = [_c_double(v) for v in m.state_nominals] or ["1.0"] * m.n_states
    guards = [_c_double(v) for v in m.indicator_nominals] or ["1.0"] * len(m.indicator_names)
    lines = [
        f"const char model_identifier[] = {_c_string(m.name)};",
        f'const char model_instantiation_token[] = "{_TOKEN_PLACEHOLDER}";',
        f"const int model_provides_model_exchange = {int(m.interface in ('me', 'both'))};",
        f"const int model_provides_co_simulation = {int(m.interface in ('cs', 'both'))};",
        f"const int model_n_states = {m.n_states};",
        f"const int model_n_outputs = {m.n_outputs};",
        f"const int model_n_inputs = {m.n_inputs};",
        f"const int model_n_params = {m.n_params};",
        f"const int model_n_switches = {len(m.switch_names)};",
        f"const int model_n_indicators = {len(m.indicator_names)};",
        f"const int model_n_variables = {len(m.variables)};",
        f"const int model_workspace_doubles = {m.workspace};",
        f"const int model_stiff = {int(m.stiff)};",
        f"const int model_exact = {int(m.exact)};",
        c_array("int", "model_energy_states", energy, "0"),
        f"const int model_n_exact_fractions = {len(fractions)};",
        c_array("double", "model_exact_fractions", fractions, "1.0"),
        f"const double model_exact_max_condition = {_c_double(MAX_CONDITION)};",
        f"const int model_n_period_means = {len(means)};",
        c_array("int", "model_period_mean_state", [str(a) for a, _b in means], "0"),
        c_array("int", "model_period_mean_output", [str(b) for _a, b in means], "0"),
        *c_variable_table(m.variables),
        *c_switch_tables(
            nominals,
            guards,
            m.sampled,
            m.switch_names,
            m.switch_modes,
            m.switch_start,
            m.indicator_names,
        ),
    ]
    return "\n".join(lines) + "\n"


def with_token(code: str, hashed: str = "") -> tuple[str, str]:
    """``code`` with its instantiation token (a UUID from the hash of ``code + hashed``:
    a changed model, or included header, is another model), and the token."""
    digest = hashlib.sha256((code + hashed).encode("utf-8")).digest()
    token = "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"
    return code.replace(_TOKEN_PLACEHOLDER, token), token


_ROLE_ENUM = {
    "time": "MODEL_ROLE_TIME",
    "parameter": "MODEL_ROLE_PARAMETER",
    "input": "MODEL_ROLE_INPUT",
    "output": "MODEL_ROLE_OUTPUT",
    "state": "MODEL_ROLE_STATE",
    "derivative": "MODEL_ROLE_DERIVATIVE",
    "indicator": "MODEL_ROLE_INDICATOR",
    "mode": "MODEL_ROLE_MODE",
}


_CAUSALITY_ENUM = {
    "independent": "MODEL_CAUSALITY_INDEPENDENT",
    "parameter": "MODEL_CAUSALITY_PARAMETER",
    "input": "MODEL_CAUSALITY_INPUT",
    "output": "MODEL_CAUSALITY_OUTPUT",
    "local": "MODEL_CAUSALITY_LOCAL",
}


_VARIABILITY_ENUM = {
    "constant": "MODEL_VARIABILITY_CONSTANT",
    "fixed": "MODEL_VARIABILITY_FIXED",
    "tunable": "MODEL_VARIABILITY_TUNABLE",
    "discrete": "MODEL_VARIABILITY_DISCRETE",
    "continuous": "MODEL_VARIABILITY_CONTINUOUS",
}


def c_range_tables(ranges: Sequence[tuple[int, str, float, float, bool, bool, str]]) -> str:
    """C: model.h's range tables of the settable variables (the runtime checks a value
    against them before it is set, variables.c).

    Parameters
    ----------
    ranges : sequence of tuple
        ``(value reference, name, lower, upper, lower_open, upper_open, unit)`` of each
        parameter and input; one without a finite bound is not checked.

    Returns
    -------
    str
        The tables; a refused value gets the range as text (`range_text`, infinite
        bounds open).
    """
    rows = [r for r in ranges if math.isfinite(r[2]) or math.isfinite(r[3])]
    texts = [
        range_text(lo, hi, lo_open, hi_open, unit, open_at_infinity=True)
        for _vr, _n, lo, hi, lo_open, hi_open, unit in rows
    ]
    return "\n".join(
        [
            f"const int model_n_ranges = {len(rows)};",
            c_array("int", "model_range_vr", [str(r[0]) for r in rows], "0"),
            c_array("double", "model_range_lower", [_c_double(r[2]) for r in rows], "0.0"),
            c_array("double", "model_range_upper", [_c_double(r[3]) for r in rows], "0.0"),
            c_array("int", "model_range_open", [str(int(r[4]) + 2 * int(r[5])) for r in rows], "0"),
            c_array("char *const", "model_range_text", [_c_string(s) for s in texts], '""'),
            "",
        ]
    )
