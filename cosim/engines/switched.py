"""The switched engine: the circuit at PWM resolution, coupled to the link.

Between two known instants (PWM edges, computed in advance from the carrier; command
updates) the configuration of the gates and diodes is fixed and the state is affine in
time-invariant linear dynamics, so it is propagated in closed form (`cosim.engines.propagator`)
up to the first diode, clamp or shaft guard that crosses, located exactly. Energies are
integrated alongside, so every result carries a ledger whose residual measures the error.
The loop runs compiled (`cosim.engines.switched_kernel`, `cosim.engines.kernel`), or in
NumPy where no C compiler is found (`_run_exact`); both take their diode checks and
modal forms from `cosim.engines.switched_forms`. Systems that are not affine take the ``solve_ivp``
path (`cosim.engines.switched_ivp`), which is also the exact paths' reference.
"""

from __future__ import annotations

import time as _time

import numpy as np

from cosim.control import PWM
from cosim.engines.events import EventBook, shaft_mode
from cosim.engines.run import Run
from cosim.engines.switched_common import CycleSums, Sampler, period_cuts, periods
from cosim.engines.switched_common import finish as _finish
from cosim.engines.switched_forms import _DiodeCheck, _NotModal, _segment_data
from cosim.engines.switched_kernel import _NoKernel, _run_kernel
from cosim.result import Result

__all__ = ["simulate_switched"]


def _run_solve_ivp(run: Run, *, rtol: float, atol: float) -> Result:
    """The general path, `cosim.engines.switched_ivp`.

    Imported only when taken: it needs SciPy's integrators (~0.5 s to import), which the
    exact path (most runs) never does.
    """
    from cosim.engines.switched_ivp import run_solve_ivp

    return run_solve_ivp(run, rtol=rtol, atol=atol)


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
        self.direction = shaft_mode(self.X[cs.shaft_index])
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
        on = PWM.gates_at(self.ivs, tm)  # the carrier's one rule
        gl = [on[g] for g in cs.gate_names]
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
