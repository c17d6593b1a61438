"""The structure layouts that Python shares with the native C, from one description.

Each structure is a list of field groups ``(C type, names, note)`` (a longer note in
`_NOTES`, by the group's first name, and the group without its note); from it `c_header`
writes the C ``typedef struct`` declarations (prepended to the kernel's C file when it is
compiled, see `cosim.engines.kernel`) and `ctypes_structures` the matching
`ctypes.Structure` classes, so neither side is kept by hand.

A C type ``addr T *`` is a pointer that Python sets from an address
(``ndarray.ctypes.data``): ``c_void_p`` on the ctypes side, ``T *`` in C. Other pointers
to ``double`` / ``int`` are typed pointers on both sides; any other pointer is an address.
A name ``x[N]`` is a fixed array of N elements, N a name of `CONSTANTS`.
"""

from __future__ import annotations

import ctypes as C
import re

from cosim.engines.events import MAX_DIODE_FLIPS

__all__ = ["CONSTANTS", "STRUCTS", "c_header", "ctypes_structures"]

#: Sizes the structures fix (C ``#define`` and Python constant alike).
CONSTANTS = {
    "HASH_SIZE": 4096,  # open-addressing tables of checks and modal forms
    "MAX_CUTS": 80,  # PWM edges of one period, both bridge directions
    "MAX_DIODE_FLIPS": MAX_DIODE_FLIPS,  # the diode search's limit (cosim/native/diode_rule.h)
}

_MODAL = [
    ("int", "m nr ni nh ng has_held", ""),
    ("addr const int *", "r integ held", ""),
    ("addr const double complex *", "lam V Vinv gV T inv_lam inv_pair"),
    ("addr const double *", "m_integ zr g_held lam_zero pair_zero", ""),
    ("addr const double *", "gY", "ng x m: guard rows on Y = [X_r, 1], their value at s = 0"),
    ("addr const double *", "Q2", "ne x m x m: Q + Q^T of each power on Y (increment form)"),
    ("long", "used", "set when a segment is propagated with it (Python reads it)"),
]

_CHECK = [
    ("const double *", "C c0", "(2 nd) x n and 2 nd: diode currents then voltage margins"),
    ("const int *", "d_on", "nd flags"),
    ("int", "index", "Python's index of this configuration"),
]

_CTX = [
    ("int", "n nd ne nz ngb sidx nf", "sizes"),
    ("double", "T t0 t1 pile_window i_hyst i_unit", "i_unit: diode current margin unit [A]"),
    ("int", "pile_limit", ""),
    ("const int *", "gate_of_branch", "ngb: gate index of each gated branch"),
    ("const double *", "on_p off_p on_m off_m", "per gate, offsets in the period [s]"),
    ("const double *", "fractions", "nf sample fractions of a segment"),
    ("double", "t", "resumable state"),
    ("long", "k_period", ""),
    ("int", "in_period icut ncuts", ""),
    ("double", "cuts[MAX_CUTS]", ""),
    ("double *", "X E E_start iX_sum iz_sum", ""),
    ("int", "dbits direction gate_dir", ""),
    ("double", "pile_t", ""),
    ("int", "pile_n flips", ""),
    ("uint64_t", "diode_seen[MAX_DIODE_FLIPS]"),
    ("uint64_t", "check_keys[HASH_SIZE]", "hash tables (key + 1; 0 = empty)"),
    ("const Check *", "checks[HASH_SIZE]", ""),
    ("uint64_t", "modal_keys[HASH_SIZE]", ""),
    ("const Modal *", "modals[HASH_SIZE]", ""),
    ("int", "req_gbits req_dbits req_dir", "request"),
    ("long", "rows_n rows_cap", "outputs"),
    ("double *", "rows_t rows_X", ""),
    ("int *", "rows_cfg", ""),
    ("long", "ev_n ev_cap", ""),
    ("double *", "ev_t", ""),
    ("int *", "ev_code", ""),
    ("long", "cyc_n cyc_cap", ""),
    ("double *", "cyc_t cyc_X cyc_z cyc_E", ""),
    ("long", "segments", ""),
    ("const double *", "about drift_scale"),
    ("double", "drift_tol", ""),
    ("int", "n_drift", "0: never (affine systems)"),
    ("const int *", "drift_index", ""),
    ("double", "t_lin h_min t_check h_check"),
    ("int", "out_mode"),
    ("double", "out_t0 out_dt", ""),
    ("const double *", "out_t", ""),
    ("long", "out_n out_j", ""),
    ("double", "last_row_t", "time of the last row written (rows strictly increase)"),
    ("int", "last_cfg", "configuration index of the last segment"),
    ("long", "rows_need", "BUFFER_FULL: rows the next segment may need"),
    ("const double *", "psi_series"),
    ("int", "psi_order", ""),
    ("double", "series_limit", ""),
]

#: The longer notes of field groups, by the group's first field (a C comment above it).
_NOTES = {
    "lam": (
        "T: ne x m x m, each power's V^T Q V folded onto its upper triangle (T_ij + T_ji "
        "above the diagonal, T_ii on it, zero below): it meets the symmetric w_i w_j psi_ij"
    ),
    "diode_seen": ("patterns the diode search has left (diode_rule.h)"),
    "about": (
        "nonlinear mechanics: relinearise when some state has drifted from the point the "
        "modal forms were built about by more than drift_tol * drift_scale"
    ),
    "t_lin": (
        "drift checks [s]: after every segment from t_lin + h_min on (t_lin: the last "
        "linearisation), and segments end at t_check, from then on every h_check"
    ),
    "out_mode": (
        "output samples: OUT_GRID every out_dt from out_t0, OUT_TIMES at the out_n sorted "
        "instants out_t, OUT_ENDS at every segment end (PWM edges, events)"
    ),
    "psi_series": (
        "integrals in increment form: below series_limit in |lambda h| the double series "
        "psi(x, y) / h = sum_{k,l>=1} psi_series[(k-1) order + l-1] x^k y^l is used"
    ),
}

#: The shared structures, in the order C declares them (Ctx points to Check and Modal).
STRUCTS = {"Modal": _MODAL, "Check": _CHECK, "Ctx": _CTX}

_SCALARS = {
    "int": C.c_int,
    "long": C.c_long,
    "double": C.c_double,
    "uint64_t": C.c_uint64,
}
_NAME = re.compile(r"^(\w+)(?:\[(\w+)\])?$")


def _ctype(c_type: str):
    """The ctypes type of one C field type (see the module note on ``addr``)."""
    if c_type in _SCALARS:
        return _SCALARS[c_type]
    base = c_type.removeprefix("const ").rstrip(" *")
    if not c_type.startswith("addr ") and base in ("double", "int"):
        return C.POINTER(_SCALARS[base])
    return C.c_void_p


def _fields(groups):
    """(name, C type, array length or None) of every field, in order."""
    for c_type, names, *_note in groups:
        for word in names.split():
            name, count = _NAME.match(word).groups()
            yield name, c_type, CONSTANTS[count] if count else None


def c_header() -> str:
    """The C declarations of `CONSTANTS` and `STRUCTS` (a header's text)."""
    lines = [
        "/* Generated by cosim/engines/kernel/layout.py (the one description of the structures",
        "   Python shares with the kernel through ctypes) -- do not edit. */",
        "#ifndef COSIM_KERNEL_LAYOUT_H",
        "#define COSIM_KERNEL_LAYOUT_H",
        "#include <complex.h>",
        "#include <stdint.h>",
        *(f"#define {k} {v}" for k, v in CONSTANTS.items()),
    ]
    for struct, groups in STRUCTS.items():
        lines.append("typedef struct {")
        for c_type, names, *note in groups:
            note = note[0] if note else _NOTES.get(_NAME.match(names.split()[0]).group(1), "")
            if note:
                lines.append(f"    /* {note} */")
            base = c_type.removeprefix("addr ")
            star = "*" if base.endswith("*") else ""
            words = [star + w for w in names.split()]
            lines.append(f"    {base.rstrip(' *')} {', '.join(words)};")
        lines.append(f"}} {struct};")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def ctypes_structures() -> dict[str, type[C.Structure]]:
    """One `ctypes.Structure` class per entry of `STRUCTS`, same layout as `c_header`."""
    out: dict[str, type[C.Structure]] = {}
    for struct, groups in STRUCTS.items():
        fields = []
        for name, c_type, count in _fields(groups):
            t = _ctype(c_type)
            fields.append((name, t * count if count else t))
        out[struct] = type(struct, (C.Structure,), {"_fields_": fields})
    return out
