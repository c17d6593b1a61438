"""The switched engine's exact path with its inner loop compiled (`cosim.engines.kernel`).

`_run_kernel` drives the C loop through ctypes: it answers the kernel's requests (a
diode check, a modal form, more room), relinearises nonlinear mechanics as they drift,
and assembles the result from the kernel's buffers. The forms it hands over are those
of `cosim.engines.switched_forms`, built in C (``build_modal``) where the kernel can.
"""

from __future__ import annotations

import time as _time
from threading import Lock

import numpy as np

from cosim.compiled import CompiledSystem
from cosim.engines.events import (
    DIODE_CURRENT_UNIT,
    I_HYST,
    PILE_LIMIT,
    PILE_WINDOW,
    shaft_mode,
)
from cosim.engines.run import Run
from cosim.engines.switched_common import SAMPLES_PER_PERIOD, kernel_events
from cosim.engines.switched_common import finish as _finish
from cosim.engines.switched_forms import (
    _DiodeCheck,
    _mech_parts,
    _NotModal,
    _segment_data,
    _segments_data,
    _static_rows,
)
from cosim.errors import ChatteringError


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
        import ctypes

        from cosim.engines.kernel import Ctx

        self.t_wall = _time.perf_counter()
        self.run, self.lib, self.relin_tol = run, lib, relin_tol
        cs = self.cs = run.compiled
        n, nd = cs.n, cs.diode_count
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
        # The diode checks, and (affine systems) the modal forms per input vector, are
        # shared by every run of this compiled system: a sweep, a shooting or the next
        # run meets the same configurations again.
        shared = _shared_tables(cs)
        self.check: _DiodeCheck = shared["check"]
        self.entries: list = shared["entries"]  # (cfg.key, Check, arrays, (gbits, dbits))
        self.entries_lock = shared["lock"]
        self.modal_cache: dict = shared["forms"]
        for _, e, _, (g, d) in self.entries:
            if lib.add_check(ctypes.byref(ctx), g, d, ctypes.byref(e)) != 0:
                raise _NoKernel("configuration table full")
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
        ctx.direction = shaft_mode(Xc[cs.shaft_index])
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
            cfg, d_on, _, _ = self.check.entry(g, self._gates(g), d)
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
        with self.entries_lock:  # runs in threads of one process share the entries
            e = Check(_as_ptr(a[0], dbl), _as_ptr(a[1], dbl), _as_ptr(a[2], it), len(self.entries))
            self.entries.append((cfg.key, e, a, (g, d)))
        if self.lib.add_check(ctypes.byref(ctx), g, d, ctypes.byref(e)) != 0:
            raise _NoKernel("configuration table full")

    def add_requested_form(self) -> None:
        """The modal form the kernel asks for."""
        ctx = self.ctx
        g = ctx.req_gbits
        self._gates(g)
        self._forms([(g, ctx.req_dbits, ctx.req_dir)])

    def _taken(self, name: str, n: int) -> np.ndarray:
        """Output buffer ``name`` cut to its first ``n`` rows, in place, and handed over.

        The buffers are sized for the run in advance; copying the rows out (what a slice
        would need to let the rest go) cost a tenth of a 1 s rig run, most of it page
        faults of the fresh copy. ``resize`` gives the tail back without moving the rows
        (``realloc``); the kernel and the other buffers hold no view of it.
        """
        a = self.bufs.pop(name)
        a.resize((n, *a.shape[1:]), refcheck=False)
        return a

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
        Tm, Xs, codes = (self._taken(name, rn) for name in ("rows_t", "rows_X", "rows_cfg"))
        out_t, Xc = self.out_t, self.Xc
        if out_t is not None and ctx.out_j < len(out_t):
            # Instants at the very end (within the last period's rounding) take the end state.
            rest = len(out_t) - ctx.out_j
            Tm = np.concatenate([Tm, out_t[ctx.out_j :]])
            Xs = np.vstack([Xs, np.repeat(Xc[None, :], rest, axis=0)])
            codes = np.concatenate([codes, np.full(rest, ctx.last_cfg, dtype=np.int32)])
        return _finish(
            self.run,
            Tm,
            Xs,
            codes,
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


def _shared_tables(cs: CompiledSystem) -> dict:
    """What the kernel runs of one compiled system share, kept on it.

    ``forms``: the modal forms of an affine system by input vector (at most
    SHARED_FORM_INPUTS of them, then it starts over); ``check``: the `_DiodeCheck` of the
    gate and diode patterns met; ``entries``: their kernel ``Check`` structs in index
    order, ``(cfg.key, Check, arrays, (gbits, dbits))``, appended under ``lock``.
    Building these is most of a short run's cost outside the compiled loop. A frozen
    copy of the system drops them (`cosim.engines.frozen`: its configurations are not
    the live ones).
    """
    shared = cs.__dict__.get("_kernel_forms")
    if shared is None:
        shared = {"forms": {}, "check": _DiodeCheck(cs), "entries": [], "lock": Lock()}
        shared = cs.__dict__.setdefault("_kernel_forms", shared)
    if len(shared["forms"]) > SHARED_FORM_INPUTS:
        shared["forms"].clear()
    return shared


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
