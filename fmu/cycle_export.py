"""The cycle fidelity's part of a system FMU: its tables (bicubic patches over speed and
command, `cosim.engines.cycle_table.patch_table`) as C arrays, and its outputs."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from cosim.errors import ParameterError
from cosim.mechanism import shaft_equation

from .c_text import _array, _c_double, _function

#: Outputs of a cycle FMU after the common ones (name, unit, description).
_CYCLE_OUTPUTS = [
    ("cycle.table_error", "1", "estimated interpolation error of the cycle tables (relative)"),
    (
        "cycle.speed_ripple",
        "rad/s",
        "peak-to-peak speed ripple over a PWM period that the frozen circuit leaves out"
        " (torque ripple over the shaft inertia)",
    ),
    (
        "cycle.out_of_table",
        "1",
        "1 where the shaft speed lies beyond the exported tables (read at their edge:"
        " the result is not to be trusted), else 0",
    ),
]


def _cycle_tables(system, kind: str, speed_max: float | None) -> SimpleNamespace:
    """The system's cycle tables of both shaft directions covering ``speed_max``."""
    from cosim.engines.cycle import cycle_model

    if kind != "system":
        raise ParameterError(
            f"kind = {kind!r} with fidelity = 'cycle' is not supported yet; accepted: 'system'"
        )
    model = cycle_model(system)
    if model.caps:
        raise ParameterError(
            f"{system.name}: fidelity = 'cycle' FMUs of systems with capacitor states are not"
            " supported yet (their tables have a voltage axis); accepted: no capacitors"
        )
    if speed_max is None:
        speed_max = _cycle_reach(system)
    if not (math.isfinite(speed_max) and speed_max > 0.0):
        raise ParameterError(f"speed_max = {speed_max!r} is out of range; accepted: (0, inf) rad/s")
    tables = {sign: model.table(sign, sign * float(speed_max)) for sign in (-1, 1)}
    return SimpleNamespace(
        model=model,
        tables=tables,
        staircase={sign: model.command_staircase(sign) for sign in (-1, 1)},
        speed_max=float(speed_max),
    )


def _cycle_reach(system) -> float:
    """The largest shaft speed of in-process cycle runs at u = 0 and u = 1 [rad/s]."""
    from cosim.compiled import compile_system
    from cosim.simulation import simulate

    cs = compile_system(system)
    shaft = cs.state_names[cs.shaft_index]
    top = 0.0
    for u in (0.0, 1.0):
        res = simulate(system, u=u, t_span=(0.0, 0.5), fidelity="cycle")
        top = max(top, float(np.max(np.abs(res[shaft]))))
    return top


def _cycle_rows(g: SimpleNamespace) -> np.ndarray:
    """The table columns netlist_cycle.h reads, as rows over the model's columns."""
    d, model = g.d, g.cycle.model
    L = model.layout
    m = max(s.stop for s in L.values())
    cc = model.cs.circuit
    if [b.name for b in cc.circuit.branches] != [b.name for b in g.branches]:
        raise ParameterError(f"{g.system.name}: the FMU's branches are not the model's")
    names = list(model.cs.state_names)
    store_all = g.store_all
    roles = [d.storage_branches, d.loss_branches, d.source_branches, d.motor_emf]
    flat = [k for r in roles for k in r]
    if len(flat) != len(set(flat)):
        raise ParameterError(f"{g.system.name}: a branch in two ledger roles")
    rows = []

    def row(cols, weights=None):
        r = np.zeros(m)
        for c, w in zip(cols, weights or [1.0] * len(cols), strict=True):
            r[c] += w
        rows.append(r)

    for j in range(d.nxc):
        row([L["X"].start + names.index(d.cstate_names[j])])
    p0 = L["p"].start
    for ks in (d.storage_branches, d.loss_branches, d.source_branches):
        row([p0 + k for k in ks])
    for k in d.motor_emf:
        row([p0 + k])
    z0 = L["z"].start
    node = {n: i for i, n in enumerate(cc.node_names)}
    cols, weights = [], []
    for k in store_all:
        b = g.branches[k]
        for n, w in ((b.pos, 1.0), (b.neg, -1.0)):
            if n in node:
                cols.append(z0 + node[n])
                weights.append(w)
    row(cols, weights)
    row([L["ripple"].start])
    return np.array(rows)


def _c_cycle_tables(g: SimpleNamespace) -> str:
    """C: the patch tables of both directions, the table error and the shaft inertia."""
    from cosim.engines.cycle_table import patch_table

    d, cyc = g.d, g.cycle
    rows = _cycle_rows(g)
    out = [
        '#include "cycle_table.h"',
        f"#define NCYCLE_Y {len(_CYCLE_OUTPUTS)}",
        f"#define CYCLE_SPEED_ARG {g.shaft_full}",
        "#define CYCLE_U_ARG (A_U + NIN - 1)",
    ]
    entries, tops = [], []
    for sign in (-1, 1):
        pt = patch_table(cyc.tables[sign], rows, cyc.staircase[sign])
        tag = "m" if sign < 0 else "p"
        out.append(_array("double", f"cycle_speed_{tag}", [_c_double(v) for v in pt.speed]))
        out.append(_array("double", f"cycle_ubreak_{tag}", [_c_double(v) for v in pt.u_breaks]))
        out.append(_array("double", f"cycle_t0_{tag}", [_c_double(v) for v in pt.t0]))
        out.append(_array("double", f"cycle_dt_{tag}", [_c_double(v) for v in pt.dt]))
        out.append(_array("int", f"cycle_piece_{tag}", [str(int(v)) for v in pt.piece]))
        out.append(_array("double", f"cycle_coef_{tag}", [_c_double(v) for v in pt.coef.ravel()]))
        entries.append(
            f"{{{len(pt.speed)}, cycle_speed_{tag}, {len(pt.piece)}, cycle_ubreak_{tag},"
            f" cycle_t0_{tag}, cycle_dt_{tag}, cycle_piece_{tag}, {rows.shape[0]},"
            f" cycle_coef_{tag}}}"
        )
        tops.append(_c_double(float(np.max(np.abs(pt.speed)))))
    out.append(f"static const CyclePatches cycle_tables[2] = {{{', '.join(entries)}}};")
    out.append(f"static const double cycle_speed_top[2] = {{{', '.join(tops)}}};")
    error = max(tab.error for tab in cyc.tables.values())
    out.append(f"static const double cycle_table_error = {_c_double(float(error))};")
    _accel, inertia = shaft_equation(g.system.mechanism, d.motors, d.I_syms, d.omega, d.dirn)
    out.append(
        _function(
            "static double cycle_inertia_(const double *p, const double *u, const double *X,"
            " double *J)",
            ["J[0]"],
            [inertia],
            g.symbols,
            "(void)p; (void)u; (void)X;",
        ).replace("static double", "static void", 1)
    )
    out.append(
        "static double cycle_inertia(const double *p, const double *u, const double *X)\n"
        "{\n    double J;\n    cycle_inertia_(p, u, X, &J);\n    return J;\n}\n"
    )
    return "\n".join(out) + "\n"


def _declare_cycle_outputs(g: SimpleNamespace, variables, first: int) -> list[tuple]:
    """The cycle FMU's outputs after the common ones, with their dependencies."""
    table = variables.variables
    state_vr = {v.index: v.value_reference for v in table if v.role == "state"}
    input_vr = {v.index: v.value_reference for v in table if v.role == "input"}
    shaft = state_vr[[j for *_r, j in g.fmu_states].index(g.d.nxc + g.d.mstates.index(g.d.omega))]
    command = input_vr[len(g.d.inputs) - 1]
    deps = [(), (shaft, command), (shaft,)]
    outs = []
    for k, (name, unit, desc) in enumerate(_CYCLE_OUTPUTS):
        info = variables.output(first + k, name, unit, desc)
        pos = table.index(info)
        table[pos] = replace(info, dependencies=tuple(sorted(deps[k])))
        outs.append((name, unit, desc))
    return outs
