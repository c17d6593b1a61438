"""The switched engine: the circuit at PWM resolution, coupled to the link.

Between two known instants (PWM edges, computed in advance from the carrier; command
updates) the configuration of the gates and diodes is fixed and the state is affine in
time-invariant linear dynamics, so it is propagated in closed form (`cosim.engines.propagator`)
up to the first diode, clamp or shaft guard that crosses, located exactly. Energies are
integrated alongside, so every result carries a ledger whose residual measures the error.
The loop runs compiled (`_run_kernel`, `cosim.engines.kernel`), or in NumPy where no C
compiler is found (`_run_exact`). Systems that are not affine take the ``solve_ivp``
path (`cosim.engines.switched_ivp`), which is also the exact paths' reference.
"""

from __future__ import annotations

import time as _time

import numpy as np

from cosim.compiled import CompiledSystem
from cosim.engines.events import (
    A_HYST,
    DIODE_CURRENT_UNIT,
    I_HYST,
    MAX_DIODE_FLIPS,
    PILE_LIMIT,
    PILE_WINDOW,
    V_HYST,
    W_HYST,
    EventBook,
    diode_violation,
)
from cosim.engines.run import Run
from cosim.engines.switched_common import (
    SAMPLES_PER_PERIOD,
    CycleSums,
    Sampler,
    kernel_events,
    period_cuts,
    periods,
)
from cosim.engines.switched_common import finish as _finish
from cosim.errors import ChatteringError
from cosim.result import Result

__all__ = ["simulate_switched"]


def _run_solve_ivp(run: Run, *, rtol: float, atol: float) -> Result:
    """The general path, `cosim.engines.switched_ivp`.

    Imported only when taken: it needs SciPy's integrators (~0.5 s to import), which the
    exact path (most runs) never does.
    """
    from cosim.engines.switched_ivp import run_solve_ivp

    return run_solve_ivp(run, rtol=rtol, atol=atol)


class _NotModal(Exception):
    """A configuration the exact propagator cannot take (the engine falls back)."""


def simulate_switched(
    run: Run,
    *,
    rtol: float = 1e-8,
    atol: float = 1e-11,
    method: str = "auto",
):
    """Simulate the switched circuit and mechanism over ``t_span`` [s].

    Parameters
    ----------
    run : Run
        System, schedule, ``t_span`` [s] and initial state (`cosim.engines.run.make_run`).
    rtol, atol : float
        Tolerances of ``solve_ivp`` (the exact propagator needs none).
    method : {"auto", "exact", "solve_ivp"}
        ``exact``: closed-form propagation of each affine configuration (see
        `cosim.engines.propagator`); ``solve_ivp``: Radau with the exact Jacobian, for any system;
        ``auto``: exact when the system is affine in every configuration, else solve_ivp.
    """
    from cosim.errors import ParameterError

    if method not in ("auto", "exact", "solve_ivp"):
        raise ParameterError(f"method = {method!r} is unknown; accepted: auto, exact, solve_ivp")
    system, cs = run.system, run.compiled
    exact_ok = cs.mech_affine and not cs.circuit.time_dependent
    if method == "exact" and not exact_ok:
        raise ParameterError(
            f"method = 'exact' needs a system affine in every configuration; {system.name} "
            "has nonlinear mechanics or time-dependent sources (use 'solve_ivp' or 'auto')"
        )
    if method == "auto" and not cs.mech_affine and not cs.circuit.time_dependent:
        # Nonlinear mechanics: exact circuit, mechanics relinearised as they drift (see
        # RELIN_TOL; compiled kernel only; its error is validated against solve_ivp in
        # the tests).
        from cosim.engines.kernel import load

        lib = load()
        if lib is not None:
            try:
                return _run_kernel(run, lib)
            except (_NoKernel, _NotModal) as exc:
                result = _run_solve_ivp(run, rtol=rtol, atol=atol)
                result.stats["method"] = f"solve_ivp (fallback: {exc})"
                return result
    if method != "solve_ivp" and exact_ok:
        try:
            from cosim.engines.kernel import load

            lib = load()
            if lib is not None:
                try:
                    return _run_kernel(run, lib)
                except _NoKernel:
                    pass
            return _run_exact(run)
        except _NotModal as exc:
            if method == "exact":
                raise ParameterError(f"method = 'exact' is not possible here: {exc}") from None
            result = _run_solve_ivp(run, rtol=rtol, atol=atol)
            result.stats["method"] = f"solve_ivp (fallback: {exc})"
            return result
    return _run_solve_ivp(run, rtol=rtol, atol=atol)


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


def _kernel_forms(lib, cs: CompiledSystem, items, uvec, about, mech_cache, static, pool: list):
    """Modal forms of ``items = [(cfg, diodes, dirn, split)]`` built by the compiled kernel.

    Linearised mechanics and a moving shaft, no integrator states: the kernel's
    ``build_modal`` (the decomposition in C) on the inputs `_stacked_inputs` gives the
    NumPy path, split as `cosim.engines.propagator.modal_segments` splits, as ``Modal``
    structs that hold their buffer (``md.buf``; taken from ``pool``, the buffers of
    forms no longer in use, when it has one). ``None`` for every other item and for a
    form the kernel refuses (ill-conditioned): the caller takes the NumPy path.
    """
    import ctypes

    from cosim.engines.kernel import Modal
    from cosim.engines.propagator import MAX_CONDITION, SPLIT_STEPS, split_modes

    out: list = [None] * len(items)
    n, ns = cs.n, cs.ns
    addr = _address
    for j, (cfg, diodes, dirn, split) in enumerate(items):
        if dirn == 0:
            continue
        Mm, Qm = _mech_parts(cs, uvec, dirn, about, mech_cache)
        M = Mm.copy()  # the mechanical rows are shared, the circuit's are the configuration's
        M[:ns, :n], M[:ns, n] = cfg.Ae, cfg.be
        if not M[:n, :n].any(axis=0).all():
            continue  # an integrator state: the NumPy path sorts it out
        if split:
            M = split_modes(M, SPLIT_STEPS[0])
        guards, quads, Gy = _static_rows(cs, cfg, diodes, dirn, static)
        ng, nq, nz = len(guards), len(quads), len(Gy)
        size = lib.modal_size(n + 1, ng, nq, nz)
        buf = pool.pop() if pool and len(pool[-1]) == size else np.empty(size)
        md = Modal()
        rc = lib.build_modal(
            n + 1, addr(M), ng, addr(guards), nq, addr(quads), addr(Qm), nz, addr(Gy),
            MAX_CONDITION**2, addr(buf), ctypes.byref(md),
        )  # fmt: skip
        if rc == 0:
            md.buf = buf  # alive as long as the form is
            out[j] = md
        else:
            pool.append(buf)
    return out


def _address(a: np.ndarray) -> int:
    """Address of a C-contiguous array's data (``ndarray.ctypes`` is slow)."""
    return a.__array_interface__["data"][0]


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
    """Vectorised diode-state consistency (`CompiledSystem.consistent_diodes`, fast form)."""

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
        seen = 0
        for _ in range(MAX_DIODE_FLIPS):
            entry = self.entry(gbits, gates, dbits)
            cfg, d, C, c0 = entry
            y = C @ X + c0
            viol = diode_violation(d, y[:nd], y[nd:])  # rows: currents, then overvoltages
            j = int(np.argmax(viol))
            if viol[j] <= 0.0:
                return dbits, entry
            seen += 1
            if seen > 4 * nd + 8:
                break
            dbits ^= 1 << j
        raise ChatteringError(
            f"{self.cs.system.name}: no consistent diode/clamp state at t = {t:.9g} s (the "
            "circuit chatters)"
        )


def _run_exact(run: Run):
    """The fast path: closed-form propagation between edges and located commutations."""
    return _ExactRun(run).result()


class _ExactRun:
    """The state of one run on the NumPy exact path: state, energies, diodes, shaft mode.

    Diode and clamp states are a bit mask (bit ``j``: diode ``j`` conducts); the shaft
    mode is +1 / -1 moving, 0 held by friction (a shaft at rest starts held). Modal forms
    are cached by gate and diode pattern, input vector and shaft mode.
    """

    def __init__(self, run: Run) -> None:
        self.t_wall = _time.perf_counter()
        self.run = run
        cs = self.cs = run.compiled
        cc = cs.circuit
        self.X = run.x0.copy()
        self.E = np.zeros(cc.nb + len(cs.mech_power_names) + len(cs.couplings))
        self.dbits = 0
        w0 = self.X[cs.shaft_index]
        self.direction = 0 if w0 == 0.0 else (1 if w0 > 0 else -1)
        self.gate_dir = self.direction or 1  # the bridge logic needs a direction even when held
        self.out = Sampler(run)
        self.key = None
        self.book = EventBook(run.system.name, run.system.pwm.period)
        self.stats = {"segments": 0, "events": 0, "rhs_calls": 0, "pwm_periods": 0}
        self.cycles = CycleSums()
        self.names = [cc.circuit.branches[k].name for k in cc.diode_index]
        self.cache: dict = {}
        self.check = _DiodeCheck(cs)
        self.ivs: dict[str, tuple[float, float]] = {}
        self.iX_sum = np.zeros(cs.n)
        self.iz_sum = np.zeros(cc.nv + cc.nb)

    def period(self, t_period: float, p_end: float) -> None:
        """Propagate one PWM period ``[t_period, p_end]`` [s] and book its cycle averages."""
        system, cs = self.run.system, self.cs
        inputs = self.run.schedule.at(t_period)
        uvec = cs.input_vector(inputs)
        ukey = uvec.tobytes()
        duties = system.damper.gate_duties(inputs["u"], self.gate_dir)
        cuts, self.ivs = system.pwm.edges(duties, t_period)
        E_start = self.E.copy()
        self.iX_sum = np.zeros(cs.n)
        self.iz_sum = np.zeros(cs.circuit.nv + cs.circuit.nb)
        for ta, tb in period_cuts(cuts, p_end):
            t = ta
            while t < tb:
                t = self.piece(t, tb, uvec, ukey, inputs, t_period)
        self.stats["pwm_periods"] += 1
        self.cycles.add(t_period, p_end - t_period, self.iX_sum, self.iz_sum, self.E - E_start)

    def piece(self, t: float, tb: float, uvec, ukey: bytes, inputs, t_period: float) -> float:
        """Propagate from ``t`` to the edge ``tb`` or the first commutation before it [s];
        its end."""
        cs, X = self.cs, self.X
        tm = 0.5 * (t + tb)
        gl = [self.ivs[g][0] <= tm < self.ivs[g][1] for g in cs.gate_names]
        gbits = sum(1 << i for i, on in enumerate(gl) if on)
        self.dbits, (cfg, d_on, _, _) = self.check(X, gbits, np.array(gl), self.dbits, t)
        ck = (gbits, self.dbits, ukey, self.direction)
        seg = self.cache.get(ck)
        if seg is None:
            seg = self.cache[ck] = _segment_data(cs, cfg, d_on, uvec, self.direction)
        w = seg.modal(X)
        hit = seg.first_crossing(w, tb - t)
        h = tb - t if hit is None else hit[0]
        t_new = tb if hit is None else t + h
        ts = self.out.take(t_new)
        if len(ts):
            Xs = np.array([seg.advance(X, w, s)[0] for s in ts - t])
            self.out.add(ts, Xs, cfg.key)
        Xn, iX, dE, iY = seg.advance(X, w, h)
        self.stats["segments"] += 1
        self.E = self.E + dE
        self.iX_sum += iX
        self.iz_sum += seg.z_rows @ iY
        self.X = Xn
        if hit is not None:
            self.commute(hit[1], d_on, t_new, inputs, t_period)
        self.out.end(t_new, self.X, cfg.key)
        self.key = cfg.key
        return t_new

    def commute(self, j: int, d_on, t_new: float, inputs, t_period: float) -> None:
        """Guard ``j`` crossed at ``t_new`` [s]: book it and flip its diode or shaft mode.

        Guards ``0 .. nd-1`` are the diodes and clamps; then the shaft's direction (moving)
        or its two break-away guards, forwards and backwards (held).
        """
        nd = len(self.names)
        if j < nd:
            kind = f"{self.names[j]}:{'off' if d_on[j] else 'on'}"
        elif self.direction == 0:
            kind = "breakaway"
        else:
            kind = "direction"
        self.book.record(t_new, kind)
        self.stats["events"] += 1
        if kind == "direction":
            # Speed reached zero: hold the shaft; the break-away guards decide
            # at once whether it reverses or sticks.
            self.direction = 0
            self.X[self.cs.shaft_index] = 0.0
        elif kind == "breakaway":
            self.direction = 1 if j == nd else -1
            if self.direction != self.gate_dir:
                self.gate_dir = self.direction
                system = self.run.system
                duties = system.damper.gate_duties(inputs["u"], self.gate_dir)
                _, self.ivs = system.pwm.edges(duties, t_period)
        else:
            self.dbits ^= 1 << j

    def result(self) -> Result:
        """Propagate every period of the run and assemble its `Result`."""
        for t_period, p_end in periods(self.run):
            self.period(t_period, p_end)
        cs = self.cs
        self.stats["method"] = "exact"
        self.stats["modal_forms"] = len(self.cache)
        key = self.key
        if key is None:
            final = tuple(bool((self.dbits >> j) & 1) for j in range(cs.diode_count))
            key = cs.key({g: False for g in cs.gate_names}, final)
        return _finish(
            self.run,
            *self.out.result(self.X, key),
            self.E,
            self.X.copy(),
            self.stats,
            self.t_wall,
            self.cycles.lists(),
            self.book.log(),
        )


class _NoKernel(Exception):
    """The compiled kernel cannot take this system (the NumPy exact path does)."""


def _as_ptr(a: np.ndarray, ctype):
    import ctypes

    return a.ctypes.data_as(ctypes.POINTER(ctype))


#: Offsets of the arrays in `_pack_modal`'s buffers, by the sizes that fix them.
_PACK_LAYOUT: dict = {}


def _folded(T: np.ndarray, m: int) -> np.ndarray:
    """``(ne, m*m)`` forms ``VᵀQV`` folded onto their upper triangles, as the kernel reads
    them (``T_ij + T_ji`` above the diagonal, ``T_ii`` on it, zero below: they meet the
    symmetric ``w_i w_j ψ_ij``)."""
    T = T.reshape(-1, m, m)
    return np.triu(T + np.swapaxes(T, 1, 2), 1) + T * np.eye(m)


def _pack_modal(seg, keep: list):
    """A `ModalSegment` as the C struct ``Modal`` (its arrays kept alive in ``keep``).

    The arrays go into one buffer per element type (three copies, not one per field):
    building a form is on the path of every relinearisation.
    """
    from cosim.engines.kernel import Modal

    m = len(seg.lam)
    ng = seg.guards_V.shape[0]
    has_held = seg.g_held is not None
    lam_zero = np.zeros(m)
    if seg.lam_zero is not None:
        lam_zero[seg.lam_zero] = 1.0
    pair_zero = np.zeros(m * m) if seg.pair_zero is None else seg.pair_zero.astype(float)
    ni = len(seg.integ)
    ints = (seg.r, seg.integ if ni else (0,), seg.held if has_held else (0,))
    cplx = (seg.lam, seg.V, seg.Vinv, seg.guards_V, _folded(seg.energy_T, m), seg.inv_lam)
    cplx = (*cplx, seg.inv_pair)
    reals = (
        seg.m_integ if ni else np.zeros(m),
        seg.z_rows,
        seg.g_held if has_held else np.zeros(ng),
        lam_zero,
        pair_zero,
        seg.guards_Y,
        seg.energy_Q,
    )
    # The struct itself on a NumPy buffer: six ints, the 17 addresses in field order and
    # the kernel's use flag
    # (each a buffer's start plus an offset that depends on the sizes only: cached).
    counts = (m, len(seg.r), ni, len(seg.held) if has_held else 0, ng, has_held)
    shape = (*counts, seg.z_rows.shape[0], seg.energy_T.shape[0])
    layout = _PACK_LAYOUT.get(shape)
    if layout is None:
        offsets = []
        for parts, size in ((ints, 4), (cplx, 16), (reals, 8)):
            offsets.extend(size * np.cumsum([0] + [np.size(p) for p in parts[:-1]]))
        layout = _PACK_LAYOUT[shape] = (np.array(offsets, dtype=np.int64), (3, 7, 7))
    offsets, groups = layout
    bufs = [
        np.concatenate(parts, axis=None, dtype=dtype)
        for parts, dtype in ((ints, np.int32), (cplx, np.complex128), (reals, float))
    ]
    keep.extend(bufs)
    head = np.empty(21, dtype=np.int64)  # addresses fit: user space is below 2**47
    head[:3].view(np.int32)[:] = counts
    starts = [bf.__array_interface__["data"][0] for bf in bufs]  # (ndarray.ctypes is slow)
    head[3:20] = offsets + np.repeat(starts, groups)
    head[20] = 0  # `used`: the kernel sets it
    keep.append(head)
    md = Modal.from_buffer(head)
    keep.append(md)
    return md


#: Nonlinear mechanics: the mechanical states may drift from the point their equations
#: were linearised about by RELIN_TOL times max(|x|, RELIN_FLOOR) [SI] before they are
#: linearised again, and at least every RELIN_EVERY [s]. The drift is checked after every
#: segment, and at least every RELIN_MAX [s] (a segment ends where the drift is expected
#: to leave the band), not only at the end of a PWM period, which at 490 Hz (2 ms) is
#: several drift times of a fast link; but not sooner than RELIN_MIN [s] after the last
#: linearisation (a 20 kHz period, the granularity the tolerance was validated at) unless
#: the shaft changes mode. With MEAN_CORRECTION (see `_mean_corrected`) the reach is
#: closer to a RELIN_TOL = 1e-4 reference at these settings than it was at 2e-3 without
#: it, refreshed every 5 ms (cycle signals 2.2e-6 against 3.1e-6 of their range over
#: 0.5 s; ledger residual 1e-8 against 4e-7 of E). Validated against a tight solve_ivp
#: reference in tests/validation/test_exact_propagator.py and
#: tests/validation/test_maccepa_linearised_replay.py.
RELIN_TOL = 3e-3
RELIN_FLOOR = 0.05
RELIN_MAX = 5e-3
RELIN_EVERY = 0.05
RELIN_MIN = 5e-5
MEAN_CORRECTION = True


def _run_kernel(run: Run, lib, relin_tol: float = RELIN_TOL):
    """The exact propagator with its inner loop compiled (`cosim.engines.kernel`).

    Nonlinear mechanics are linearised about the current state whenever a mechanical
    state has drifted by ``relin_tol`` (relative, see RELIN_TOL) since the last
    linearisation: the circuit stays exact, the mechanics take a locally linear model
    whose error the ledger residual reports.
    """
    import ctypes

    k = _KernelRun(run, lib, relin_tol)
    system, cs, ctx = run.system, run.compiled, k.ctx
    for ga, gb in zip(k.bounds[:-1], k.bounds[1:], strict=True):
        k.start_interval(ga, gb)
        while True:
            tk = _time.perf_counter()
            rc = lib.run(ctypes.byref(ctx))
            k.kernel_time += _time.perf_counter() - tk
            if rc == 0:
                break
            if rc == 7:
                k.relinearize()
                k.relins += 1
            elif rc == 1:
                k.add_check()
            elif rc == 2:
                k.add_requested_form()
            elif rc == 3:
                k.grow()
            elif rc in (4, 5):
                T = system.pwm.period
                what = (
                    f"{ctx.pile_n} commutations, each within {PILE_WINDOW * T:.3g} s of the last"
                    if rc == 4
                    else "no consistent diode/clamp state"
                )
                raise ChatteringError(
                    f"{system.name}: {what}, at t = {ctx.t:.9g} s; the circuit chatters"
                )
            elif rc == 8:
                # A locally linearised model ran away (a stale linearisation of an
                # unstable mode): the caller falls back to solve_ivp.
                raise _NotModal(f"the linearised propagation diverged at t = {ctx.t:.9g} s")
            else:
                raise _NoKernel("system too large for the compiled kernel")
    return k.finish(cs)


class _KernelRun:
    """The state of one compiled-kernel run: its ctypes context, buffers and tables.

    The kernel asks for what it lacks (a diode check, a modal form, room); the methods
    here answer, and `relinearize` replaces the modal forms when nonlinear mechanics
    have drifted (or the inputs change).
    """

    def __init__(self, run: Run, lib, relin_tol: float) -> None:
        from cosim.engines.kernel import Ctx

        self.t_wall = _time.perf_counter()
        self.run, self.lib, self.relin_tol = run, lib, relin_tol
        cs = self.cs = run.compiled
        n, nd = cs.n, cs.diode_count
        self.check = _DiodeCheck(cs)
        self.gates_u = list(dict.fromkeys(cs.gate_names))
        ngb = len(cs.gate_names)
        if n + 1 > 16 or nd > 30 or ngb > 20 or 4 * len(self.gates_u) + 2 > 80:
            raise _NoKernel("system too large for the compiled kernel")
        self.keep: list = []  # arrays the kernel points into
        self.ctx = ctx = Ctx()
        self._set_context()
        t0, t1 = run.t_span
        T = run.system.pwm.period
        self.K = K = max(int(np.ceil((t1 - t0) / T - 1e-9)), 1)
        self.bufs: dict[str, np.ndarray] = {}
        self.out_t = _set_output(ctx, run)
        if self.out_t is not None:
            self.keep.append(self.out_t)
            rows0 = len(self.out_t) + 16
        else:
            from cosim.engines.kernel import OUT_GRID

            per_period = int(min(T / ctx.out_dt, 1e6)) if ctx.out_mode & OUT_GRID else 0
            rows0 = min(K * (per_period + 6) + 16, 1 << 22)
        self.alloc(rows0, K * 4 + 16, K + 2)
        self.entries: list = []  # check entries in index order: (cfg.key, Check, arrays)
        # Affine systems: the forms per input vector, shared by every run of this
        # compiled system (a sweep or a shooting meets the same configurations again).
        self.modal_cache: dict = _shared_forms(cs)
        self.defective: set = set()
        self.gate_arrays: dict[int, np.ndarray] = {}
        self.starts = t0 + np.arange(K) * T
        sched = run.schedule
        idx = np.maximum(np.searchsorted(sched.times, self.starts, side="right") - 1, 0)
        self.bounds = [0, *(np.flatnonzero(np.diff(idx)) + 1).tolist(), K]
        self.linear = cs.mech_affine
        self.relins = 0
        if not self.linear:
            self._set_drift()
        self.kernel_time = 0.0  # [s] inside the compiled loop
        self.last: list = [None, None]  # state and shaft mode at the last linearisation
        self.mech_cache: dict = {}  # the mechanics' linearisation about `about`, per shaft mode
        self.static: dict = {}  # configuration-only rows of the modal forms
        self.forms: dict = {}  # nonlinear mechanics: the forms about `about`, by key
        self.store = self.forms  # where new forms go (affine systems: the cache per input)
        self.used: list = []  # the configurations met in the last linearisation interval
        self.pool: list = []  # buffers of forms no longer in use (`_kernel_forms`)
        self.built = 0  # modal forms built
        self.about = None

    def _arr(self, size, dtype=float) -> np.ndarray:
        a = np.zeros(size, dtype=dtype)
        self.keep.append(a)
        return a

    def _set_context(self) -> None:
        """Sizes, constants, the PWM offsets and the state arrays of the context."""
        import ctypes

        from cosim.engines.propagator import PSI_SERIES, SAMPLE_FRACTIONS, SERIES_LIMIT

        run, cs, ctx = self.run, self.cs, self.ctx
        cc = cs.circuit
        dbl, it = ctypes.c_double, ctypes.c_int
        n = cs.n
        ne = cc.nb + len(cs.mech_power_names) + len(cs.couplings)
        nz = cc.nv + cc.nb
        ctx.n, ctx.nd, ctx.ne, ctx.nz = n, cs.diode_count, ne, nz
        ctx.ngb, ctx.sidx = len(cs.gate_names), cs.shaft_index
        fr = np.ascontiguousarray(SAMPLE_FRACTIONS, dtype=float)
        psi = np.ascontiguousarray(PSI_SERIES, dtype=float)
        self.keep.extend((fr, psi))
        ctx.nf, ctx.fractions = len(fr), _as_ptr(fr, dbl)
        ctx.psi_series, ctx.psi_order, ctx.series_limit = _as_ptr(psi, dbl), len(psi), SERIES_LIMIT
        T = run.system.pwm.period
        ctx.T, ctx.t0, ctx.t1 = T, run.t_span[0], run.t_span[0]
        ctx.pile_window, ctx.pile_limit, ctx.i_hyst = PILE_WINDOW * T, PILE_LIMIT, I_HYST
        ctx.i_unit = DIODE_CURRENT_UNIT
        gob = np.array([self.gates_u.index(g) for g in cs.gate_names], dtype=np.int32)
        self.keep.append(gob)
        ctx.gate_of_branch = _as_ptr(gob, it)
        self.offs = {k: self._arr(len(self.gates_u)) for k in ("on_p", "off_p", "on_m", "off_m")}
        for name, a in self.offs.items():
            setattr(ctx, name, _as_ptr(a, dbl))
        self.Xc = Xc = np.ascontiguousarray(run.x0.copy())
        self.work = {k: self._arr(size) for k, size in (("E", ne), ("E_start", ne))}
        self.work.update(iX=self._arr(n), iz=self._arr(nz))
        ctx.X, ctx.E = _as_ptr(Xc, dbl), _as_ptr(self.work["E"], dbl)
        ctx.E_start = _as_ptr(self.work["E_start"], dbl)
        ctx.iX_sum, ctx.iz_sum = _as_ptr(self.work["iX"], dbl), _as_ptr(self.work["iz"], dbl)
        w0 = Xc[cs.shaft_index]
        ctx.direction = 0 if w0 == 0.0 else (1 if w0 > 0 else -1)
        ctx.gate_dir = ctx.direction or 1
        ctx.pile_t = -np.inf

    def _set_drift(self) -> None:
        """Nonlinear mechanics: the drift band of the kernel, and a bound every RELIN_EVERY."""
        import ctypes

        cs, ctx = self.cs, self.ctx
        step = max(1, int(round(RELIN_EVERY / self.run.system.pwm.period)))
        self.bounds = sorted(set(self.bounds) | set(range(0, self.K, step)))
        self.about_arr, self.scale_arr = self._arr(cs.n), self._arr(cs.n)
        self.drift_idx = np.array(cs.nonlinear_states or range(cs.ns, cs.n), dtype=np.int32)
        self.keep.append(self.drift_idx)
        ctx.about = _as_ptr(self.about_arr, ctypes.c_double)
        ctx.drift_scale = _as_ptr(self.scale_arr, ctypes.c_double)
        ctx.drift_index = _as_ptr(self.drift_idx, ctypes.c_int)
        ctx.n_drift, ctx.drift_tol = len(self.drift_idx), self.relin_tol

    def alloc(self, rows_cap: int, ev_cap: int, cyc_cap: int) -> None:
        """(Re)allocate the output buffers, keeping what they hold."""
        import ctypes

        n, ctx = self.cs.n, self.ctx
        old = dict(self.bufs)
        spec = {
            "rows_t": (rows_cap,),
            "rows_X": (rows_cap, n),
            "rows_cfg": (rows_cap,),
            "ev_t": (ev_cap,),
            "ev_code": (ev_cap,),
            "cyc_t": (cyc_cap,),
            "cyc_X": (cyc_cap, n),
            "cyc_z": (cyc_cap, ctx.nz),
            "cyc_E": (cyc_cap, ctx.ne),
        }
        for name, shape in spec.items():
            dtype = np.int32 if name in ("rows_cfg", "ev_code") else float
            a = np.zeros(shape, dtype=dtype)
            if name in old:
                a[: len(old[name])] = old[name]
            self.bufs[name] = a
            setattr(ctx, name, _as_ptr(a, ctypes.c_int if dtype is np.int32 else ctypes.c_double))
        ctx.rows_cap, ctx.ev_cap, ctx.cyc_cap = rows_cap, ev_cap, cyc_cap

    def grow(self) -> None:
        """More room: the rows alone when only they ran out, else every buffer."""
        ctx = self.ctx
        rows = max(ctx.rows_cap, ctx.rows_need) if ctx.rows_need > ctx.rows_cap else 0
        ctx.rows_need = 0
        if rows:
            self.alloc(2 * rows, ctx.ev_cap, ctx.cyc_cap)
        else:
            self.alloc(2 * ctx.rows_cap, 2 * ctx.ev_cap, 2 * ctx.cyc_cap)

    def start_interval(self, ga: int, gb: int) -> None:
        """Inputs, PWM offsets and end of the periods ``ga`` to ``gb``; then linearise."""
        system, ctx = self.run.system, self.ctx
        inputs = self.run.schedule.at(float(self.starts[ga]))
        self.uvec = self.cs.input_vector(inputs)
        self.ukey = self.uvec.tobytes()
        for sign, (on_name, off_name) in ((1, ("on_p", "off_p")), (-1, ("on_m", "off_m"))):
            duties = system.damper.gate_duties(inputs["u"], sign)
            for gi, g in enumerate(self.gates_u):
                self.offs[on_name][gi], self.offs[off_name][gi] = system.pwm.on_interval(duties[g])
        t0, t1 = self.run.t_span
        ctx.t1 = t1 if gb == self.K else float(t0 + gb * system.pwm.period)
        self.about = None
        self.relinearize()

    def relinearize(self) -> None:
        """Replace the kernel's modal forms: cached ones (affine), or new ones about the state."""
        import ctypes

        lib, ctx = self.lib, self.ctx
        lib.clear_modals(ctypes.byref(ctx))
        if self.linear:
            cached = self.store = self.modal_cache.setdefault(self.ukey, {})
            for (g, d, dr), md in cached.items():
                lib.add_modal(ctypes.byref(ctx), g, d, dr, ctypes.byref(md))
            return
        if self.forms:
            self.used[:] = [k for k, md in self.forms.items() if md.used]
            # The kernel has forgotten these forms: their buffers serve the next ones.
            self.pool.extend(md.buf for md in self.forms.values() if hasattr(md, "buf"))
        self._new_point()
        self.forms.clear()
        self.prefetch()

    def _new_point(self) -> None:
        """The point of the next linearisation, its drift band and the first drift check."""
        cs, ctx, Xc, last = self.cs, self.ctx, self.Xc, self.last
        self.mech_cache.clear()
        about = self.about = Xc.copy()
        # Centre the next interval: linearise half a drift ahead, where the last
        # interval's drift points (not across a change of shaft mode).
        if last[0] is not None and ctx.direction == last[1]:
            span = np.zeros(cs.n)
            span[cs.ns :] = Xc[cs.ns :] - last[0][cs.ns :]
            about += 0.5 * span
            if MEAN_CORRECTION:
                self.mech_cache["span"] = span
        last[0], last[1] = Xc.copy(), ctx.direction
        self.about_arr[:] = about
        self.scale_arr[:] = np.maximum(np.abs(about), RELIN_FLOOR)
        # The kernel checks the drift after every segment (from RELIN_MIN on) and ends
        # one where the state is expected to leave the band: a PWM period at 490 Hz is
        # several times that for a fast link.
        rate = cs.mech_rhs(Xc[cs.ns :], cs.motor_currents(Xc), self.uvec, ctx.direction or 1)
        rate, a, x = rate.tolist(), about.tolist(), Xc.tolist()  # a few states: floats
        h = RELIN_MAX
        for k in self.drift_idx.tolist():
            r = abs(rate[k - cs.ns])
            if r > 0.0:  # time to the band's edge at this rate
                h = min(h, (self.relin_tol * max(abs(a[k]), RELIN_FLOOR) + abs(a[k] - x[k])) / r)
        ctx.h_check = max(RELIN_MIN, h)
        # (between periods the kernel resumes at the next period's start)
        T = self.run.system.pwm.period
        now = ctx.t if ctx.in_period else float(self.run.t_span[0] + ctx.k_period * T)
        ctx.t_lin, ctx.h_min = now, RELIN_MIN
        ctx.t_check = now + ctx.h_check

    def register(self, key, md, split: bool = False) -> None:
        """Hand the kernel the modal form ``md`` (a ``Modal``) of configuration ``key``."""
        import ctypes

        if split:
            self.defective.add(key)  # skip the plain attempt next time
        self.store[key] = md
        self.built += 1
        if self.lib.add_modal(ctypes.byref(self.ctx), *key, ctypes.byref(md)) != 0:
            raise _NoKernel("modal table full")

    def _forms(self, keys) -> None:
        """Build and register the forms of ``keys = [(gbits, dbits, dir)]``."""
        items = []
        for g, d, dr in keys:
            cfg, d_on, _, _ = self.check.entry(g, self.gate_arrays[g], d)
            items.append((cfg, d_on, dr, (g, d, dr) in self.defective))
        args = (self.cs, items, self.uvec, self.about, self.mech_cache, self.static)
        mds = _kernel_forms(self.lib, *args, self.pool) if not self.linear else [None] * len(items)
        rest = [j for j, md in enumerate(mds) if md is None]
        if rest:
            sub = [items[j] for j in rest]
            if self.linear:  # one form at a time, as the kernel requests them
                ((cfg, d_on, dr, split),) = sub
                segs = [
                    _segment_data(self.cs, cfg, d_on, self.uvec, dr, None, split, None, self.static)
                ]
            else:
                segs = _segments_data(self.cs, sub, *args[2:])
            for j, seg in zip(rest, segs, strict=True):
                owned: list = []
                mds[j] = _pack_modal(seg, owned)
                mds[j].owned = owned  # its arrays, alive as long as the form is
                items[j] = (*items[j][:3], seg.split)
        for key, md, item in zip(keys, mds, items, strict=True):
            self.register(key, md, item[3])

    def prefetch(self) -> None:
        """The next interval meets the configurations of the last one (PWM on and off,
        the same diodes): their forms in one stacked build, not one request each."""
        keys = [k for k in self.used if k[2] == self.ctx.direction]
        if keys:
            try:
                self._forms(keys)
            except _NotModal:
                pass  # a configuration that is met again raises when it is requested

    def _gates(self, g: int) -> np.ndarray:
        gates = self.gate_arrays.get(g)
        if gates is None:
            ngb = len(self.cs.gate_names)
            gates = np.array([(g >> b) & 1 for b in range(ngb)], dtype=bool)
            self.gate_arrays[g] = gates
        return gates

    def add_check(self) -> None:
        """The diode check of the requested gate and diode pattern."""
        import ctypes

        from cosim.engines.kernel import Check

        ctx = self.ctx
        g, d = ctx.req_gbits, ctx.req_dbits
        cfg, d_on, Cm, c0 = self.check.entry(g, self._gates(g), d)
        a = [np.ascontiguousarray(Cm), np.ascontiguousarray(c0)]
        a.append(np.ascontiguousarray(d_on, dtype=np.int32))
        dbl, it = ctypes.c_double, ctypes.c_int
        e = Check(_as_ptr(a[0], dbl), _as_ptr(a[1], dbl), _as_ptr(a[2], it), len(self.entries))
        self.entries.append((cfg.key, e, a))
        if self.lib.add_check(ctypes.byref(ctx), g, d, ctypes.byref(e)) != 0:
            raise _NoKernel("configuration table full")

    def add_requested_form(self) -> None:
        """The modal form the kernel asks for."""
        ctx = self.ctx
        g = ctx.req_gbits
        self._gates(g)
        self._forms([(g, ctx.req_dbits, ctx.req_dir)])

    def finish(self, cs: CompiledSystem):
        """The result (`_finish`) from the kernel's buffers."""
        ctx, bufs = self.ctx, self.bufs
        rn, en, cn = ctx.rows_n, ctx.ev_n, ctx.cyc_n
        names = [cs.circuit.circuit.branches[k].name for k in cs.circuit.diode_index]
        stats = {
            "segments": int(ctx.segments),
            "events": int(en),
            "rhs_calls": 0,
            "pwm_periods": int(cn),
            "method": "exact",
            "kernel": "compiled",
            "kernel_time": self.kernel_time,
            "modal_forms": sum(len(v) for v in self.modal_cache.values()),
        }
        if not self.linear:
            stats["method"] = "exact (mechanics linearised)"
            stats["modal_forms"] = self.built  # over all linearisations
            stats["linearisations"] = self.relins + len(self.bounds) - 1
        Tm, Xs, codes = bufs["rows_t"][:rn], bufs["rows_X"][:rn], bufs["rows_cfg"][:rn]
        out_t, Xc = self.out_t, self.Xc
        if out_t is not None and ctx.out_j < len(out_t):
            # Instants at the very end (within the last period's rounding) take the end state.
            rest = len(out_t) - ctx.out_j
            Tm = np.concatenate([Tm, out_t[ctx.out_j :]])
            Xs = np.vstack([Xs, np.repeat(Xc[None, :], rest, axis=0)])
            codes = np.concatenate([codes, np.full(rest, ctx.last_cfg, dtype=np.int32)])
        return _finish(
            self.run,
            Tm.copy(),
            Xs.copy(),
            codes.astype(np.intp),
            [e[0] for e in self.entries],
            self.work["E"].copy(),
            Xc.copy(),
            stats,
            self.t_wall,
            (bufs["cyc_t"][:cn], bufs["cyc_X"][:cn], bufs["cyc_z"][:cn], bufs["cyc_E"][:cn]),
            kernel_events(bufs["ev_t"][:en].copy(), bufs["ev_code"][:en], names),
        )


#: Input vectors whose forms a compiled system keeps across runs (then it starts over).
SHARED_FORM_INPUTS = 64


def _shared_forms(cs: CompiledSystem) -> dict:
    """The modal forms of an affine compiled system by input vector, kept on it."""
    cache = cs.__dict__.setdefault("_kernel_forms", {})
    if len(cache) > SHARED_FORM_INPUTS:
        cache.clear()
    return cache


def _set_output(ctx, run: Run) -> np.ndarray | None:
    """Set the kernel's output sampling from ``run``; returns the ``t_eval`` array kept alive.

    ``t_eval``: exactly those instants. Otherwise a regular grid from ``t0`` with spacing
    ``max_step`` (default: a PWM period over `SAMPLES_PER_PERIOD`) and every segment end.
    """
    import ctypes

    from cosim.engines.kernel import OUT_ENDS, OUT_GRID, OUT_TIMES

    ctx.out_t0, ctx.last_row_t, ctx.out_j = run.t_span[0], -np.inf, 0
    if run.t_eval is not None:
        te = np.ascontiguousarray(run.t_eval, dtype=float)
        ctx.out_mode, ctx.out_t, ctx.out_n = OUT_TIMES, _as_ptr(te, ctypes.c_double), len(te)
        return te
    ctx.out_dt = run.max_step or run.system.pwm.period / SAMPLES_PER_PERIOD
    ctx.out_mode = OUT_GRID | OUT_ENDS
    return None
