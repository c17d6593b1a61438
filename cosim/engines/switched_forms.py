"""Configuration forms of the switched engine's exact paths: diode checks and modal forms.

Per circuit configuration (gate and diode pattern) and shaft mode: the rows that say
which diode and clamp states are consistent (`_DiodeCheck`), and the inputs of the modal
form on ``[X, 1]`` (guards, power quadratics, tableau rows; linearised mechanics about a
state) with the form itself (`cosim.engines.propagator.modal_segment`). The NumPy exact
path (`cosim.engines.switched`) and the compiled kernel's driver
(`cosim.engines.switched_kernel`) both take them from here.
"""

from __future__ import annotations

import numpy as np

from cosim.compiled import CompiledSystem
from cosim.engines.events import (
    A_HYST,
    I_HYST,
    V_HYST,
    W_HYST,
    diode_violation,
    search_diodes,
)


class _NotModal(Exception):
    """A configuration the exact propagator cannot take (the engine falls back)."""


def _mech_linearisation(cs: CompiledSystem, uvec, dirn, about, span=None):
    """Mechanical rows and power forms about ``about`` [SI], per shaft direction used.

    The same in every circuit configuration, so the kernel computes them once per
    linearisation: ``{d: ((A_m, b_m), power forms)}`` for ``d`` in the directions that
    the shaft mode ``dirn`` needs (both for a held shaft, and its power forms at 0).
    ``span``: the drift expected over the interval [SI], if known; a moving shaft's rows
    then take the mean of their curvature error over it (`_mean_corrected`).
    """
    if dirn == 0:
        about = about.copy()
        about[cs.shaft_index] = 0.0  # a held shaft: linearise where it is, at rest
    dirs = (1, -1) if dirn == 0 else (dirn,)
    # A kink of the mechanism (e.g. a slack spring, |x| at 0) has no derivative at
    # one point: step off it by a relative 1e-9.
    for _ in range(3):
        rows = {d: cs.mech_linearized(uvec, d, about) for d in dirs}
        if all(np.all(np.isfinite(a)) and np.all(np.isfinite(b)) for a, b in rows.values()):
            break
        about = about + 1e-9 * (1.0 + np.abs(about))
    else:
        raise _NotModal("the mechanism has no derivative at this state")
    if span is not None and dirn != 0:
        rows[dirn] = _mean_corrected(cs, uvec, dirn, about, span, *rows[dirn])
    out = {d: (rows[d], cs.mech_power_quadratics_at(uvec, d, about[cs.ns :])) for d in dirs}
    if dirn == 0:  # the held shaft's powers (its speed terms are dropped anyway)
        out[0] = (None, cs.mech_power_quadratics_at(uvec, 0, about[cs.ns :]))
    return out


def _mean_corrected(cs: CompiledSystem, uvec, dirn, about, span, A_m, b_m):
    """``(A_m, b_m)`` shifted so that the model's error has zero mean over the interval.

    The tangent model about the interval's centre ``about`` errs by ``½ s² DᵀHD`` at
    ``about + s D`` (``D``: the expected drift ``span`` over the interval, s in [-½, ½]),
    always of one sign: a bias that the trajectory integrates. Its mean over the interval,
    ``(f(about + D/2) + f(about - D/2) - 2 f(about)) / 6``, is moved into ``b_m``: what is
    left changes sign within the interval and mostly cancels.
    """
    ns = cs.ns
    f = [
        cs.mech_rhs(x[ns:], cs.motor_currents(x), uvec, dirn)
        for x in (about + 0.5 * span, about - 0.5 * span)
    ]
    shift = (f[0] + f[1] - 2.0 * (A_m @ about + b_m)) / 6.0
    if not np.all(np.isfinite(shift)):
        return A_m, b_m
    return A_m, b_m + shift


def _static_rows(cs: CompiledSystem, cfg, diodes, dirn, cache=None):
    """The parts of `_segment_data` that depend on the configuration only, on ``[X, 1]``.

    ``(guards, quads, Gy)``: diode / clamp guards and the shaft guard (break-away rows
    left zero for a held shaft), branch and motor-shaft power forms (mechanism power
    rows left zero) and the tableau rows; cached in ``cache`` by configuration and shaft
    mode. Callers copy what they modify.
    """
    key = (cfg.key, dirn)
    hit = None if cache is None else cache.get(key)
    if hit is not None:
        return hit
    cc = cs.circuit
    n, nv, nb = cs.n, cc.nv, cc.nb
    sidx = cs.shaft_index
    Gy = np.hstack([cfg.G, cfg.h[:, None]])
    VG = cfg.v_rows @ Gy  # branch voltages on [X, 1]
    dk = cc.diode_index
    guards = np.zeros((len(dk) + (2 if dirn == 0 else 1), n + 1))
    for j, k in enumerate(dk):
        if diodes[j]:
            guards[j] = Gy[nv + k]
            guards[j, n] += I_HYST
        else:
            guards[j] = -VG[k]
            guards[j, n] += cc.e_states[k, 1] + V_HYST
    if dirn != 0:
        guards[-1, sidx] = dirn  # the speed keeps its sign
        guards[-1, n] = W_HYST
    nmp = len(cs.mech_power_names)
    quads = np.zeros((nb + nmp + len(cs.couplings), n + 1, n + 1))
    quads[:nb] = VG[:, :, None] * Gy[nv:, None, :]  # branch powers v_k i_k, all at once
    for m, c in enumerate(cs.couplings):
        quads[nb + nmp + m, c.state_index, sidx] = c.torque_per_amp
    if dirn == 0:  # every term with the speed vanishes while the shaft is held
        quads[:, sidx, :] = 0.0
        quads[:, :, sidx] = 0.0
        Gy[:, sidx] = 0.0
    out = (guards, quads, Gy)
    if cache is not None:
        cache[key] = out
    return out


def _segment_data(
    cs: CompiledSystem,
    cfg,
    diodes,
    uvec,
    dirn,
    about=None,
    split=False,
    mech_cache=None,
    static=None,
    inputs_only=False,
):
    """Guards, power quadratics and tableau rows of one configuration, on ``[X, 1]``.

    ``about``: for nonlinear mechanics, the state [SI] about which they are linearised;
    ``mech_cache``: a dict kept for as long as ``about`` is (see `_mech_linearisation`);
    ``static``: a dict kept for the run (see `_static_rows`); ``inputs_only``: return
    ``(A, b, guards, quads, Gy)``, the arguments of the modal form, not the form.
    """
    from cosim.engines.propagator import modal_segment

    cc = cs.circuit
    n, ns = cs.n, cs.ns
    sidx = cs.shaft_index
    if about is None:

        def matrices(d):
            return cs.full_matrices(cfg, uvec, d)

        def power_forms(d):
            return cs.mech_power_quadratics(uvec, d)
    else:
        lin = None if mech_cache is None else mech_cache.get(dirn)
        if lin is None:
            span = None if mech_cache is None else mech_cache.get("span")
            lin = _mech_linearisation(cs, uvec, dirn, about, span)
            if mech_cache is not None:
                mech_cache[dirn] = lin

        def matrices(d):
            A = np.zeros((n, n))
            b = np.zeros(n)
            A[:ns], b[:ns] = cfg.Ae, cfg.be
            A[ns:], b[ns:] = lin[d][0]
            return A, b

        def power_forms(d):
            return lin[d][1]

    if dirn == 0:
        # Stuck shaft (Coulomb friction holds it): zero acceleration until the net torque
        # overcomes friction one way or the other (the break-away guards below).
        A, b = matrices(1)
        Am, bm = matrices(-1)
        a_plus = np.append(A[sidx], b[sidx])
        a_minus = np.append(Am[sidx], bm[sidx])
        A[sidx], b[sidx] = 0.0, 0.0
        A[:, sidx] = 0.0  # the speed is exactly zero while held
    else:
        A, b = matrices(dirn)
    guards, quads, Gy = _static_rows(cs, cfg, diodes, dirn, static)
    guards, quads = guards.copy(), quads.copy()
    if dirn == 0:
        guards[-2] = -a_plus  # breaks away forwards when a_plus > A_HYST
        guards[-1] = a_minus  # breaks away backwards when a_minus < -A_HYST
        guards[-2:, n] += A_HYST
    mech = slice(ns, n)
    for r, (H, g, c) in enumerate(power_forms(dirn), start=cc.nb):
        quads[r, mech, mech] = H
        quads[r, mech, n] = g
        quads[r, n, n] = c
    if dirn == 0:  # every term with the speed vanishes while the shaft is held
        quads[:, sidx, :] = 0.0
        quads[:, :, sidx] = 0.0
    if inputs_only:
        return A, b, guards, quads, Gy
    return _checked(cs, cfg, modal_segment(A, b, guards, quads, Gy, split=split))


def _checked(cs: CompiledSystem, cfg, seg):
    """``seg``, or `_NotModal` naming the configuration when it has no modal form."""
    if seg is None:
        cc = cs.circuit
        on = [
            cc.circuit.branches[k].name for k, s in zip(cc.switch_index, cfg.key, strict=True) if s
        ]
        raise _NotModal(f"configuration with {', '.join(on) or 'nothing'} on is (nearly) defective")
    return seg


def _segments_data(cs: CompiledSystem, items, uvec, about, mech_cache, static):
    """`_segment_data` of several configurations, ``items = [(cfg, diodes, dirn, split)]``.

    Those of one shaft mode and split flag share one stacked `modal_segments` call.
    """
    from cosim.engines.propagator import modal_segments

    out: list = [None] * len(items)
    groups: dict = {}
    for j, (_, _, dirn, split) in enumerate(items):
        groups.setdefault((dirn, split), []).append(j)
    for (dirn, split), idx in groups.items():
        if dirn != 0:  # a moving shaft: the mechanical rows are shared, set them once
            stacked = _stacked_inputs(
                cs, [items[j][:2] for j in idx], uvec, dirn, about, mech_cache, static
            )
        else:
            rows = [
                _segment_data(
                    cs, items[j][0], items[j][1], uvec, dirn, about, split, mech_cache, static, True
                )
                for j in idx
            ]
            stacked = [np.stack(parts) for parts in zip(*rows, strict=True)]
        for j, seg in zip(idx, modal_segments(*stacked, split=split), strict=True):
            out[j] = _checked(cs, items[j][0], seg)
    return out


def _stacked_inputs(cs: CompiledSystem, items, uvec, dirn, about, mech_cache, static):
    """`_segment_data`'s ``(A, b, guards, quads, Gy)`` for ``items = [(cfg, diodes)]``, stacked.

    Linearised mechanics, a moving shaft (``dirn`` = ±1): the same values, with the rows
    that all configurations share (mechanics, mechanical powers) set once.
    """
    lin = mech_cache.get(dirn)
    if lin is None:
        span = mech_cache.get("span")
        lin = mech_cache[dirn] = _mech_linearisation(cs, uvec, dirn, about, span)
    (Am, bm), power_forms = lin[dirn]
    n, ns, k = cs.n, cs.ns, len(items)
    A, b = np.empty((k, n, n)), np.empty((k, n))
    A[:, ns:], b[:, ns:] = Am, bm
    rows = []
    for q, (cfg, diodes) in enumerate(items):
        A[q, :ns], b[q, :ns] = cfg.Ae, cfg.be
        rows.append(_static_rows(cs, cfg, diodes, dirn, static))
    guards, quads, Gy = (np.stack(parts) for parts in zip(*rows, strict=True))
    mech = slice(ns, n)
    for r, (H, g, c) in enumerate(power_forms, start=cs.circuit.nb):
        quads[:, r, mech, mech] = H
        quads[:, r, mech, n] = g
        quads[:, r, n, n] = c
    return A, b, guards, quads, Gy


def _mech_parts(cs: CompiledSystem, uvec, dirn, about, mech_cache):
    """The rows of the modal forms' inputs that linearised mechanics give, per shaft mode.

    ``(Mm, Qm)``: ``M = [[A, b], [0, 1]]`` with only the mechanical rows set, and the
    power forms on ``[X, 1]`` with only the mechanical powers' rows set (the rest are the
    configuration's, `_static_rows`); cached in ``mech_cache`` with the linearisation.
    """
    hit = mech_cache.get(("parts", dirn))
    if hit is not None:
        return hit
    lin = mech_cache.get(dirn)
    if lin is None:
        span = mech_cache.get("span")
        lin = mech_cache[dirn] = _mech_linearisation(cs, uvec, dirn, about, span)
    (Am, bm), power_forms = lin[dirn]
    n, ns, nb = cs.n, cs.ns, cs.circuit.nb
    Mm = np.zeros((n + 1, n + 1))
    Mm[ns:n, :n], Mm[ns:n, n] = Am, bm
    nq = nb + len(cs.mech_power_names) + len(cs.couplings)
    Qm = np.zeros((nq, n + 1, n + 1))
    for r, (H, g, c) in enumerate(power_forms, start=nb):
        Qm[r, ns:n, ns:n], Qm[r, ns:n, n], Qm[r, n, n] = H, g, c
    out = mech_cache[("parts", dirn)] = (Mm, Qm)
    return out


class _DiodeCheck:
    """Vectorised diode-state consistency: `cosim.engines.events.search_diodes` over cached
    rows of every pattern met (the fast form of `events.consistent_diodes`)."""

    def __init__(self, cs: CompiledSystem) -> None:
        cc = cs.circuit
        self.cs, self.cc = cs, cc
        self.dk = np.asarray(cc.diode_index, dtype=int)
        self.ef = cc.e_states[self.dk, 1]
        self.nd = len(self.dk)
        kinds = [cc.circuit.branches[k].control for k in cc.switch_index]
        self.gate_pos = np.array([j for j, c in enumerate(kinds) if c == "gate"], dtype=int)
        self.diode_pos = np.array([j for j, c in enumerate(kinds) if c == "diode"], dtype=int)
        self.n_key = len(kinds)
        self.rows: dict = {}

    def key(self, gates: np.ndarray, d: np.ndarray) -> tuple[bool, ...]:
        k = np.empty(self.n_key, dtype=bool)
        k[self.gate_pos] = gates
        k[self.diode_pos] = d
        return tuple(k.tolist())

    def entry(self, gbits: int, gates: np.ndarray, dbits: int):
        """``(cfg, d_on, C, c0)`` of one gate and diode pattern (cached)."""
        entry = self.rows.get((gbits, dbits))
        if entry is None:
            cc, nd = self.cc, self.nd
            d = np.array([(dbits >> j) & 1 for j in range(nd)], dtype=bool)
            cfg = cc.configuration(self.key(gates, d))
            nv, dk = cc.nv, self.dk
            C = np.vstack([cfg.G[nv + dk], cfg.v_rows[dk] @ cfg.G])
            c0 = np.concatenate([cfg.h[nv + dk], cfg.v_rows[dk] @ cfg.h - self.ef])
            entry = self.rows[(gbits, dbits)] = (cfg, d, C, c0)
        return entry

    def __call__(self, X, gbits: int, gates: np.ndarray, dbits: int, t: float):
        """Consistent ``(dbits, entry)`` for the gate pattern; ``entry = (cfg, d, C, c0)``.

        Gate and diode patterns are integer bit masks (bit ``j`` = diode ``j`` on), so that
        the configurations met are found by one dictionary lookup.
        """
        cc, nd = self.cc, self.nd
        if nd == 0:  # nothing commutes on its own
            entry = self.rows.get((gbits, 0))
            if entry is None:
                cfg = cc.configuration(self.key(gates, np.zeros(0, dtype=bool)))
                entry = self.rows[(gbits, 0)] = (cfg, np.zeros(0, dtype=bool), None, None)
            return 0, entry

        def violations(bits: int):
            entry = self.entry(gbits, gates, bits)
            _, d, C, c0 = entry
            y = C @ X + c0
            return diode_violation(d, y[:nd], y[nd:]), entry  # rows: currents, overvoltages

        return search_diodes(violations, dbits, nd, self.cs.system.name, t)
