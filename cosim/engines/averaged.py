"""The averaged duty-cycle model, derived from the circuit (the L -> 0 limit).

Within one PWM period the gates pass through a sequence of on/off *patterns*; each
pattern lasts a known fraction of the period (from the duties, the alignment, the
resolution and the dead time). In the limit L -> 0 the armature current settles at once
in every pattern, so each cycle-average quantity is the fraction-weighted mean of its
steady value per pattern — the paper's averaging, applied to the real netlist (switch
on-resistances, body diodes and all). The model per gate pattern is
`cosim.engines.averaged_forms`; `derive_symbolic` (`cosim.engines.averaged_symbolic`) gives
the same averages as sympy expressions; with zero switch resistance they reduce to the
paper's closed forms. This module integrates the model.

Which diodes conduct in a pattern changes with the state (a rectifier starts when the
back-EMF reaches the storage voltage plus the diode drops; speed reversal), so the
averaged right-hand side has kinks. `simulate_averaged` holds each pattern's diodes
between state events and settles again where a held diode would become inconsistent, as
Modelica and Simscape tools treat mode changes: the right-hand side is smooth between
events and equal there to the unheld one.

Compiled: each configuration's L -> 0 solution is a set of affine maps of the slow
states (`PatternForm`), built once; a set of held patterns averages them
(`AveragedForm`: mean state and tableau affine, branch powers quadratic), and with
affine mechanics the whole right-hand side, ledger powers included, is one affine plus
quadratic map per held set. No right-hand side solves or searches; only a state event
settles again.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass

import numpy as np

from cosim.compiled import CompiledSystem
from cosim.engines.averaged_forms import AveragedForm, AveragedModel, HeldPattern, model_of
from cosim.engines.averaged_symbolic import derive_symbolic
from cosim.engines.events import (
    breakaway,
    breakaway_margins,
    shaft_mode,
    stop_margin,
)
from cosim.engines.run import Run
from cosim.errors import ChatteringError

__all__ = [
    "AveragedModel",
    "HeldPattern",
    "simulate_averaged",
    "derive_symbolic",
    "held_slow_rhs",
]


#: Hysteresis of the held-diode events [V; 1 µA of diode current counts as 1 mV]: the
#: event fires once a margin is this far below zero, so that the re-settled pattern sees
#: the violation and a pattern settled exactly at a boundary does not fire at once.
DIODE_HYST = 1e-9


#: Pattern-change events allowed between two command changes; beyond (or after
#: `MAX_STALLED_EVENTS` in a row that do not advance time) the rest of that interval is
#: integrated unheld, settling at every evaluation, which is slow at kinks but cannot stall.
MAX_DIODE_EVENTS = 200


MAX_STALLED_EVENTS = 20


def simulate_averaged(
    run: Run,
    *,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    max_step: float = np.inf,
    n_samples: int = 400,
    hold_diodes: bool = True,
    exact: bool = True,
):
    """Integrate the averaged model: in closed form where affine, else DOP853; state events.

    The state integrated is the mechanism's plus any capacitor voltages, together with
    the energy integrals of the ledger; inductor currents are algebraic (L -> 0).

    The consistent diode pattern of each gate pattern changes with the state (a
    rectifier starts conducting when the back-EMF reaches the storage voltage plus the
    diode drops; speed reversal), which makes the right-hand side non-smooth. As in
    Modelica/Simscape, the diodes of every gate pattern are held between events, so the
    right-hand side is smooth there; an event function (`AveragedModel.held_margin`, the
    conditions the settle step checks) stops the integration where a held diode would
    become inconsistent, and the patterns are settled again there. Between events the
    right-hand side equals the unheld one (the settled pattern is the held one).

    Parameters
    ----------
    run : Run
        System, schedule (the integration is split at every change), ``t_span`` [s] and
        initial state (`cosim.engines.run.make_run`); inductor currents are algebraic and
        start settled whatever ``run.x0`` says of them.
    rtol, atol : float
        Tolerances of ``solve_ivp``.
    max_step : float
        Largest step [s].
    n_samples : int
        Output samples over ``t_span``.
    hold_diodes : bool
        Hold the diode patterns between events (default). False: settle at every
        right-hand-side evaluation (the right-hand side then has kinks inside steps;
        for cross-checks).
    exact : bool
        Where the held right-hand side is affine (affine mechanics, no time-dependent
        source, shaft moving), propagate it in closed form (`_modal_form`: states,
        ledger integrals and event instants exact) instead of integrating (default).

    Returns
    -------
    Result
        ``stats`` has ``rhs_calls``, ``direction_events``, ``diode_events`` (held
        patterns that became inconsistent, located as events), ``diode_event_times``
        [s], ``settle_fallbacks`` (settles that found no consistent diode pattern and took
        the least violated one; not to be trusted there) and
        ``unheld_intervals`` (command intervals finished without holding, see
        `MAX_DIODE_EVENTS`) and ``exact_pieces`` (pieces propagated in closed form).
    """
    t_wall = _time.perf_counter()
    averaged = _AveragedRun(run, hold_diodes=hold_diodes, exact=exact)
    averaged.integrate(dict(rtol=rtol, atol=atol, max_step=max_step), n_samples)
    return averaged.result(t_wall)


class _AveragedRun:
    """The state of one `simulate_averaged` run, from its first instant to its result.

    Holds the integrated vector ``y`` (slow states, then energy integrals), the shaft
    mode (1 or -1 while moving, 0 while Coulomb friction holds it), the held patterns'
    compiled forms, the output pieces and the counters that become ``stats``.
    """

    #: The integrator between events (SciPy's name).
    method = "DOP853"

    def __init__(self, run: Run, *, hold_diodes: bool, exact: bool) -> None:
        self.run, self.hold_diodes, self.exact = run, hold_diodes, exact
        cs = self.cs = run.compiled
        self.model = model_of(cs)
        self.fallbacks0 = dict(self.model.fallbacks)
        cc = cs.circuit
        self.slow = slow = self.model.slow
        self.nslow = len(slow)
        self.X0 = run.x0.copy()
        cap = [
            (j, cc.state_branch_index[j]) for j, b in enumerate(cc.states) if b.kind == "capacitor"
        ]
        self.cap_s = np.array([list(slow).index(j) for j, _ in cap], dtype=int)
        self.cap_z = np.array([cc.nv + k for _, k in cap], dtype=int)
        self.cap_c = np.array([cc.dyn_values[j] for j, _ in cap])
        self.coup = np.array([c.state_index for c in cs.couplings], dtype=int)
        self.tpa = np.array([c.torque_per_amp for c in cs.couplings])
        self.sslow = list(slow).index(cs.shaft_index)
        self.sidx_m = cs.shaft_index - cs.ns
        self.src = cc.source_emf_at
        #: The held patterns' compiled averages (None: settle at every evaluation).
        self.form: AveragedForm | None = None
        #: With affine mechanics: the whole right-hand side as one affine + quadratic map.
        self.fused: tuple | None = None
        self.fused_memo: dict = {}
        self.modal_memo: dict = {}  # closed-form propagation of a fused map (None: not modal)
        n_pow = cc.nb + len(cs.mech_power_names) + len(cs.couplings)
        self.y = np.concatenate([self.X0[slow], np.zeros(n_pow)])
        self.ta = run.t_span[0]
        self.mode = shaft_mode(self.X0[cs.shaft_index])
        self.gate_dir = self.mode or 1  # the direction the gate patterns are averaged for
        #: Output pieces: (times, states, the held form or None, command inputs).
        self.pieces: list[tuple[np.ndarray, np.ndarray, AveragedForm | None, dict]] = []
        self.nfev = self.n_exact = self.n_events = self.n_diode = 0
        self.diode_times: list[float] = []
        self.stalled = 0  # consecutive pattern events that did not advance time
        self.unheld = 0  # command intervals finished unheld
        self.seg_diode = 0  # pattern events in the current command interval
        self.gave_up = False  # the current command interval is finished unheld
        self.ev_diode = self.diode_event()

    def accel(self, t: float, y: np.ndarray, inputs, uvec, dirn: int) -> float:
        """Shaft acceleration [rad/s²] if friction acted for direction ``dirn``."""
        cs = self.cs
        X = _full(self.X0, self.slow, y)
        Xa = self.model.average(X, inputs, dirn, t)[0]
        return float(cs.mech_rhs(X[cs.ns :], Xa[self.coup], uvec, dirn)[self.sidx_m])

    def rhs(self, t: float, y: np.ndarray, inputs: dict[str, float], uvec: np.ndarray, mode: int):
        """Derivatives of ``y``: slow states, then the ledger powers [SI]."""
        self.nfev += 1
        cs, nslow = self.cs, self.nslow
        ys = y[:nslow]
        if self.fused is not None:
            L, l0, Q = self.fused
            return L @ ys + l0 + Q @ np.outer(ys, ys).ravel()
        af = self.form
        if af is None:
            # mode 0: the shaft is held by Coulomb friction (speed 0, no acceleration).
            X = _full(self.X0, self.slow, ys)
            Xa, za, pa, _ = self.model.average(X, inputs, mode if mode != 0 else self.gate_dir, t)
            im, ic = Xa[self.coup], za[self.cap_z]
        else:
            (im, ic), pa = af.selected(ys, self.coup, self.cap_z), af.powers(ys)
        dy = np.empty(nslow)
        # Capacitor states: mean capacitor current over C.
        dy[self.cap_s] = ic / self.cap_c
        xm = ys[nslow - cs.nm :]
        dy[nslow - cs.nm :] = cs.mech_rhs(xm, im, uvec, mode)
        if mode == 0:
            dy[self.sslow] = 0.0
        mp = cs.mech_powers(xm, uvec, mode)
        return np.concatenate([dy, pa, mp, self.tpa * im * ys[self.sslow]])

    def shaft_events(self) -> list:
        """Terminal events of the shaft: speed reaching zero, or friction overcome."""
        if self.mode != 0:

            def ev(t, yy, *_args, m=self.mode):
                # `stop_margin` is offset: a shaft that broke away at zero speed starts
                # on the root, and a step that carries it forward and back again would
                # otherwise put the root at the segment's start, for ever.
                return stop_margin(m, yy[self.sslow])

            ev.direction = -1
            events = [ev]
        else:

            def ev_p(t, yy, inp, uv, _m):
                return breakaway_margins(self.accel(t, yy, inp, uv, 1), 0.0)[0]

            def ev_m(t, yy, inp, uv, _m):
                return breakaway_margins(0.0, self.accel(t, yy, inp, uv, -1))[1]

            ev_p.direction, ev_m.direction = 1, -1
            events = [ev_p, ev_m]
        for e in events:
            e.terminal = True
        return events

    def diode_event(self):
        """Terminal event where a held diode would become inconsistent."""

        def ev_diode(t, yy, *_args):
            return self.form.margin(yy[: self.nslow], t, self.src) + DIODE_HYST

        ev_diode.direction = -1
        ev_diode.terminal = True
        return ev_diode

    def integrate(self, tolerances: dict, n_samples: int) -> None:
        """Integrate over ``t_span``, split at every command change."""
        t0, t1 = self.run.t_span
        schedule = self.run.schedule
        breaks = [t for t in schedule.times if t0 < t < t1] + [t1]
        for tb in breaks:
            inputs = schedule.at(self.ta)
            uvec = self.cs.input_vector(inputs)
            self.seg_diode, self.gave_up = 0, False
            while self.ta < tb:
                te = np.linspace(self.ta, tb, max(int(n_samples * (tb - self.ta) / (t1 - t0)), 2))
                self.piece(tb, te, inputs, uvec, tolerances)

    def piece(
        self, tb: float, te: np.ndarray, inputs: dict, uvec: np.ndarray, tolerances: dict
    ) -> None:
        """Advance from ``ta`` towards ``tb`` under one held set, up to the first event."""
        if self.mode == 0:
            # Break away at once if the net torque already overcomes friction.
            a_fwd = self.accel(self.ta, self.y, inputs, uvec, 1)
            mode = breakaway(a_fwd, self.accel(self.ta, self.y, inputs, uvec, -1))
            if mode:
                self.mode = self.gate_dir = mode
        events = self.shaft_events()
        use_hold = self.hold(inputs, uvec)
        if use_hold:
            events.append(self.ev_diode)
        seg = self.modal(use_hold)
        if seg is not None:
            sol = _exact_piece(seg, self.y, self.ta, tb, te, self.nslow, len(events))
            self.n_exact += 1
        else:
            # Imported here: scipy.integrate is slow to import, and closed-form runs
            # never need it.
            from scipy.integrate import solve_ivp

            sol = solve_ivp(
                self.rhs,
                (self.ta, tb),
                self.y,
                method=self.method,
                t_eval=te,
                events=events,
                args=(inputs, uvec, self.mode),
                **tolerances,
            )
        if sol.status == -1:
            raise RuntimeError(f"averaged integration failed: {sol.message}")
        first = 0 if not self.pieces else 1
        self.pieces.append((sol.t[first:], sol.y.T[first:], self.form, inputs))
        self.y = sol.y[:, -1]
        if sol.status == 1:
            self.on_event(sol, diode=use_hold and self._event_index(sol) == len(events) - 1)
        else:
            self.ta = tb
            self.stalled = 0

    def hold(self, inputs: dict, uvec: np.ndarray) -> bool:
        """Settle every gate pattern at ``ta`` and compile the held set; True if diodes are held.

        Holding stops for the rest of a command interval after `MAX_STALLED_EVENTS`
        pattern events in a row that do not advance time, or `MAX_DIODE_EVENTS` in all;
        the form is then None (every evaluation settles), as with ``hold_diodes`` False.
        A circuit without diodes has nothing to hold and keeps its compiled form.
        """
        cs, cc = self.cs, self.cs.circuit
        has_diodes = cs.diode_count > 0
        use_hold = (
            self.hold_diodes
            and has_diodes
            and self.stalled < MAX_STALLED_EVENTS
            and self.seg_diode < MAX_DIODE_EVENTS
        )
        if self.hold_diodes and has_diodes and not use_hold and not self.gave_up:
            self.gave_up = True
            self.unheld += 1
        if use_hold or (self.hold_diodes and not has_diodes):
            X = _full(self.X0, self.slow, self.y)
            held = self.model.hold(X, inputs, self.mode or self.gate_dir, self.ta)
            self.form = self.model.averaged_form(held)
        else:
            self.form = None
        self.fused = None
        if self.form is not None and cs.mech_affine and not cc.time_dependent:
            fkey = (id(self.form), uvec.tobytes(), self.mode)
            self.fused = self.fused_memo.get(fkey)
            if self.fused is None:
                self.fused = self.fused_memo[fkey] = _fused_rhs(
                    cs, self.form, uvec, self.mode, self.slow
                )
        return use_hold

    def modal(self, use_hold: bool):
        """The closed-form propagation of the held set, or None (integrate instead)."""
        if not (self.exact and self.fused is not None and self.mode != 0):
            return None
        mkey = (id(self.fused), use_hold)
        if mkey not in self.modal_memo:
            self.modal_memo[mkey] = _modal_form(
                self.fused, self.form, self.nslow, self.sslow, self.mode, use_hold
            )
        return self.modal_memo[mkey]

    @staticmethod
    def _event_index(sol) -> int:
        return next(k for k, e in enumerate(sol.t_events) if len(e))

    def on_event(self, sol, *, diode: bool) -> None:
        """Restart at the event that stopped a piece: settle again, stick or break away."""
        j = self._event_index(sol)
        t_ev = float(sol.t_events[j][0])
        self.y = sol.y_events[j][0].copy()
        if diode:
            # A held diode became inconsistent: settle again from here.
            self.n_diode += 1
            self.seg_diode += 1
            self.diode_times.append(t_ev)
            ta = self.ta
            self.stalled = self.stalled + 1 if t_ev <= ta + 1e-15 * max(1.0, abs(ta)) else 0
            self.ta = t_ev
            return
        self.n_events += 1
        self.stalled = 0
        self.ta = t_ev
        if self.mode != 0:  # the speed reached zero: hold, then decide at once
            self.y[self.sslow] = 0.0
            self.mode = 0
        else:  # broke away
            self.mode = self.gate_dir = 1 if j == 0 else -1
        if self.n_events > 10000:
            raise ChatteringError(
                f"{self.run.system.name}: the shaft direction flipped more than 10000 times "
                f"before t = {self.ta:.6g} s (sticking?)"
            )

    def result(self, t_wall: float):
        """The run's `Result`; ``t_wall``: its start on `time.perf_counter` [s]."""
        from cosim.result import build_result

        cs, model = self.cs, self.model

        def direction_of(X: np.ndarray) -> int:
            return 1 if X[cs.shaft_index] >= 0 else -1

        T, X, Z, P, energy_integrals = _samples(model, self.X0, self.pieces, direction_of)
        stats = {
            "wall_time": _time.perf_counter() - t_wall,
            "rhs_calls": self.nfev,
            "direction_events": self.n_events,
            "diode_events": self.n_diode,
            "diode_event_times": self.diode_times,
            "settle_fallbacks": model.fallbacks["inconsistent"] - self.fallbacks0["inconsistent"],
            "unheld_intervals": self.unheld,
            "exact_pieces": self.n_exact,
            "configurations": cs.circuit.cache_size,
        }
        run = self.run
        return build_result(
            run.system,
            "averaged",
            T,
            X,
            Z,
            P,
            energy_integrals,
            run.schedule,
            stats,
            cycle=None,
            events=None,
        )


def _samples(model: AveragedModel, X0: np.ndarray, pieces, direction_of):
    """Output arrays ``(T, X, Z, P, energy integrals)`` from the integrated pieces.

    Pieces integrated with held patterns are evaluated by their compiled form at once
    (between events the held patterns are the settled ones); the others settle at every
    sample.
    """
    cc = model.cs.circuit
    ind, slow = model.ind, model.slow
    nslow = len(slow)
    T = np.concatenate([p[0] for p in pieces])
    Y = np.vstack([p[1] for p in pieces])
    X = np.repeat(X0[None, :], len(T), axis=0)
    X[:, slow] = Y[:, :nslow]
    Z = np.zeros((len(T), cc.nv + cc.nb))
    P = np.zeros((len(T), cc.nb))
    k = 0
    for t, yp, af, inputs in pieces:
        rows = slice(k, k + len(t))
        k += len(t)
        if not len(t):
            continue
        if af is not None:
            ys = yp[:, :nslow]
            X[rows, ind] = af.state(ys)[:, ind]
            Z[rows] = af.z(ys)
            P[rows] = af.powers(ys)
            continue
        for r, tt in zip(range(rows.start, rows.stop), t, strict=True):
            Xa, za, pa, _ = model.average(X[r], inputs, direction_of(X[r]), tt)
            X[r, ind] = Xa[ind]
            Z[r] = za
            P[r] = pa
    return T, X, Z, P, Y[:, nslow:]


def _fused_rhs(cs: CompiledSystem, af: AveragedForm, uvec: np.ndarray, mode: int, slow):
    """``(L, l0, Q)``: the averaged right-hand side ``L y + l0 + Q (y ⊗ y)`` of the slow
    states ``y`` and the ledger powers, for affine mechanics under fixed commands.

    Rows as `_AveragedRun.rhs`'s: slow-state derivatives (capacitor current over C, the
    mechanics `CompiledSystem.mech_linear` with the mean motor currents), then the mean
    branch powers, the mechanical powers (`CompiledSystem.mech_power_quadratics`) and
    each motor's shaft power ``τ ω``.
    """
    cc = cs.circuit
    ns = len(slow)
    pos = {j: k for k, j in enumerate(slow)}
    coup = np.array([c.state_index for c in cs.couplings], dtype=int)
    Mi, ci = af.Ma[coup], af.ca[coup]  # mean motor currents: Mi y + ci
    Sx = np.zeros((cs.nm, ns))  # mechanical states from y
    Sx[np.arange(cs.nm), [pos[cs.ns + k] for k in range(cs.nm)]] = 1.0
    sp_ = pos[cs.shaft_index]
    n_out = ns + cc.nb + len(cs.mech_power_names) + len(cs.couplings)
    L, l0, Q = np.zeros((n_out, ns)), np.zeros(n_out), np.zeros((n_out, ns, ns))
    for j, b in enumerate(cc.states):
        if b.kind == "capacitor":
            row = cc.nv + cc.state_branch_index[j]
            L[pos[j]] = af.Za[row] / cc.dyn_values[j]
            l0[pos[j]] = af.za0[row] / cc.dyn_values[j]
    jx, ji, bm = cs.mech_linear(uvec, mode)
    mrows = [pos[cs.ns + k] for k in range(cs.nm)]
    L[mrows] = jx @ Sx + ji @ Mi
    l0[mrows] = ji @ ci + bm
    if mode == 0:  # held by Coulomb friction
        L[sp_], l0[sp_] = 0.0, 0.0
    r = ns
    L[r : r + cc.nb] = af._g
    l0[r : r + cc.nb] = af._c
    Q[r : r + cc.nb] = af._Q.T.reshape(cc.nb, ns, ns)
    r += cc.nb
    for H, g, c in cs.mech_power_quadratics(uvec, mode):
        Q[r], L[r], l0[r] = Sx.T @ H @ Sx, g @ Sx, c
        r += 1
    for k, c in enumerate(cs.couplings):
        Q[r, sp_] = c.torque_per_amp * Mi[k]
        L[r, sp_] = c.torque_per_amp * ci[k]
        r += 1
    return L, l0, Q.reshape(n_out, ns * ns)


def _modal_form(fused, af: AveragedForm, ns: int, sslow: int, mode: int, diode_guards: bool):
    """Closed-form propagation of a fused right-hand side (`cosim.engines.propagator`).

    The slow states obey ``dy/dt = A y + b`` (the state rows of the fused map are
    affine); the ledger powers are quadratic forms of ``[y, 1]``. Guards (kept >= 0):
    the shaft speed's (``mode · ω + W_HYST``) and, with ``diode_guards``, every held
    diode margin plus `DIODE_HYST`, the same conditions as the events of the
    ``solve_ivp`` path. ``None`` where the modal form is refused.
    """
    from cosim.engines.events import W_HYST
    from cosim.engines.propagator import modal_segment

    L, l0, Q = fused
    if np.any(Q[:ns]):
        return None
    guards = [np.zeros(ns + 1)]
    guards[0][sslow], guards[0][-1] = mode, W_HYST
    if diode_guards and af._D is not None:
        if af._E is not None:
            return None
        guards += list(np.column_stack([af._D, af._d0 + DIODE_HYST]))
    n_pow = len(l0) - ns
    quad = np.zeros((n_pow, ns + 1, ns + 1))
    Qp = Q[ns:].reshape(n_pow, ns, ns)
    quad[:, :ns, :ns] = 0.5 * (Qp + Qp.transpose(0, 2, 1))
    quad[:, :ns, ns] = quad[:, ns, :ns] = 0.5 * L[ns:]
    quad[:, ns, ns] = l0[ns:]
    z_rows = np.column_stack([af.Za, af.za0])
    return modal_segment(L[:ns], l0[:ns], np.array(guards), quad, z_rows)


def held_slow_rhs(cs: CompiledSystem, X: np.ndarray, inputs: dict[str, float], direction: int):
    """The averaged slow dynamics at ``X`` with every pattern's diodes held as settled there.

    ``dy/dt = L y + l0 + Q (y ⊗ y)`` for the slow states ``y = X[slow]`` (everything but
    the inductor currents, in state order), the state rows of `_fused_rhs`; valid until
    a held diode becomes inconsistent (``AveragedForm.margin`` below zero) or the shaft
    reaches zero speed.

    Parameters
    ----------
    cs : CompiledSystem
        The system's numeric model.
    X : ndarray
        Full state [SI].
    inputs : dict
        Constant commands: ``u`` [1] and every mechanism input.
    direction : {1, -1}
        Direction of the shaft (the sign of its speed).

    Returns
    -------
    (L, l0, Q, slow, form) or None
        ``L`` [1/s], ``l0``, ``Q`` (rows of ``y ⊗ y``), the slow state indices and the
        held `AveragedForm`; None where the mechanics are not affine or a source is
        time-dependent.
    """
    if not cs.mech_affine or cs.circuit.time_dependent:
        return None
    model = model_of(cs)
    held = model.hold(X, inputs, direction)
    af = model.averaged_form(held)
    L, l0, Q = _fused_rhs(cs, af, cs.input_vector(inputs), direction, model.slow)
    ns = len(model.slow)
    return L[:ns], l0[:ns], Q[:ns], model.slow, af


@dataclass
class _Piece:
    """What `_exact_piece` returns, shaped as the ``solve_ivp`` result it replaces."""

    t: np.ndarray
    y: np.ndarray
    status: int
    t_events: list
    y_events: list
    message: str = ""


def _exact_piece(seg, y: np.ndarray, ta: float, tb: float, te: np.ndarray, ns: int, n_ev: int):
    """Propagate ``y`` (slow states, then energy integrals) exactly from ``ta`` to ``tb``.

    Stops at the first guard crossing; the samples are the ``te`` up to the stop, each
    computed from the piece's start (no accumulated error). Guard 0 (the speed) is event
    0; any diode guard is the last event (``n_ev - 1``), as in the ``solve_ivp`` path.
    """
    x0, e0 = y[:ns], y[ns:]
    w = seg.modal(x0)
    hit = seg.first_crossing(w, tb - ta)
    t_stop = tb if hit is None else ta + hit[0]

    def at(hs: np.ndarray) -> np.ndarray:
        xn, de = seg.advance_many(x0, w, hs)
        return np.hstack([xn, e0 + de])

    ts = te[te <= t_stop]
    Y = at(ts - ta).T
    Y[:, ts == ta] = y[:, None]  # the start itself, bit for bit
    t_events: list = [np.zeros(0)] * n_ev
    y_events: list = [np.zeros((0, len(y)))] * n_ev
    if hit is None:
        return _Piece(ts, Y, 0, t_events, y_events)
    j = 0 if hit[1] == 0 else n_ev - 1
    t_events[j] = np.array([t_stop])
    y_events[j] = at(np.array([hit[0]]))
    return _Piece(ts, Y, 1, t_events, y_events)


def _full(X0: np.ndarray, slow: np.ndarray, y: np.ndarray) -> np.ndarray:
    X = X0.copy()
    X[slow] = y[: len(slow)]
    return X
