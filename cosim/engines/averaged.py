"""The averaged duty-cycle model, derived from the circuit (the L -> 0 limit).

Within one PWM period the gates pass through a sequence of on/off *patterns*; each
pattern lasts a known fraction of the period (from the duties, the alignment, the
resolution and the dead time). In the limit L -> 0 the armature current settles at once
in every pattern, so each cycle-average quantity is the fraction-weighted mean of its
steady value per pattern — the paper's averaging, applied to the real netlist (switch
on-resistances, body diodes and all). `derive_symbolic` gives the same averages as sympy
expressions; with zero switch resistance they reduce to the paper's closed forms.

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
import weakref
from dataclasses import dataclass

import numpy as np
import sympy as sp

from cosim.compiled import CompiledSystem, compile_system
from cosim.engines.events import diode_violation
from cosim.engines.run import Run
from cosim.errors import ChatteringError
from cosim.system import System

__all__ = [
    "AveragedModel",
    "HeldPattern",
    "simulate_averaged",
    "derive_symbolic",
    "held_slow_rhs",
]


@dataclass
class PatternState:
    """Steady (L -> 0) solution of one gate pattern."""

    fraction: float
    X: np.ndarray  # full state with the settled inductor currents
    z: np.ndarray  # node voltages, branch currents
    power: np.ndarray  # absorbed power per branch [W]
    diodes: tuple[bool, ...]


@dataclass(frozen=True)
class HeldPattern:
    """One gate pattern of a PWM period with its diode/clamp states held fixed.

    Between two events of `simulate_averaged` every pattern keeps the diodes it was
    settled with, so the averaged right-hand side is smooth there (affine in the
    electrical state); `AveragedModel.held_margin` says when a held diode becomes
    inconsistent.
    """

    gates: tuple[tuple[str, bool], ...]
    fraction: float
    diodes: tuple[bool, ...]


@dataclass(frozen=True)
class PatternForm:
    """The L -> 0 solution of one configuration, as affine maps of the full state ``X``.

    With the inductor currents settled (zero inductor voltage), everything in one
    configuration is affine in the other states: the settled state ``Xs = P X + q``,
    the tableau solution ``z = Z X + z0`` (node voltages [V], branch currents [A]),
    the branch voltages ``V X + v0`` [V] (branch powers are their products with the
    currents) and the diode/clamp margins ``D X + d0`` of
    `CompiledSystem.diode_margins`, plus ``E e(t)`` for time-dependent source EMFs
    ``e(t)``. Columns of inductor currents are zero: the settled solution does not
    depend on them. Built once per configuration, so no right-hand side solves again.
    """

    diodes: tuple[bool, ...]
    P: np.ndarray
    q: np.ndarray
    Z: np.ndarray
    z0: np.ndarray
    V: np.ndarray
    v0: np.ndarray
    D: np.ndarray
    d0: np.ndarray
    E: np.ndarray | None

    def margins(self, X: np.ndarray, t: float, source_emf) -> np.ndarray:
        """Diode/clamp margins at the settled state (``>= 0``: consistent) [V or mA]."""
        m = self.D @ X + self.d0
        return m if self.E is None else m + self.E @ source_emf(t)

    def pattern_state(self, X: np.ndarray, nv: int) -> PatternState:
        """The settled solution at ``X`` (fraction left 0)."""
        z = self.Z @ X + self.z0
        return PatternState(
            0.0, self.P @ X + self.q, z, (self.V @ X + self.v0) * z[nv:], self.diodes
        )


class AveragedForm:
    """Cycle averages of one set of held patterns as affine (and quadratic) maps.

    For held patterns with fractions ``f_k`` and forms ``(P_k, q_k, Z_k, ...)``, the
    cycle-average state ``Xa``, tableau solution ``za`` and branch powers ``pa`` are
    ``Σ f_k (P_k X + q_k)``, ``Σ f_k (Z_k X + z0_k)`` and ``Σ f_k v_k ∘ i_k``, functions
    of the slow states ``y`` (everything but the inductor currents) alone. Every method
    takes ``y`` as a vector or as rows of a matrix (vectorised output sampling).
    """

    def __init__(self, forms: list[PatternForm], fractions: list[float], slow: np.ndarray, nv: int):
        f = np.asarray(fractions, dtype=float)
        self.Ma = sum(fk * pf.P[:, slow] for fk, pf in zip(f, forms, strict=True))
        self.ca = sum(fk * pf.q for fk, pf in zip(f, forms, strict=True))
        self.Za = sum(fk * pf.Z[:, slow] for fk, pf in zip(f, forms, strict=True))
        self.za0 = sum(fk * pf.z0 for fk, pf in zip(f, forms, strict=True))
        # Branch powers as quadratic forms of y: p_b = y·Q_b y + g_b·y + c_b.
        ns = len(slow)
        self._Q = np.zeros((ns * ns, len(forms[0].v0)))
        self._g = np.zeros((len(forms[0].v0), ns))
        self._c = np.zeros(len(forms[0].v0))
        for fk, pf in zip(f, forms, strict=True):
            V, v0, Ib, i0 = pf.V[:, slow], pf.v0, pf.Z[nv:, slow], pf.z0[nv:]
            self._Q += fk * np.einsum("bi,bj->ijb", V, Ib).reshape(ns * ns, -1)
            self._g += fk * (V * i0[:, None] + Ib * v0[:, None])
            self._c += fk * v0 * i0
        live = [pf for fk, pf in zip(f, forms, strict=True) if fk > 0.0 and len(pf.diodes)]
        self._D = np.vstack([pf.D[:, slow] for pf in live]) if live else None
        self._d0 = np.concatenate([pf.d0 for pf in live]) if live else None
        es = [pf.E for pf in live]
        self._E = np.vstack(es) if live and es[0] is not None else None
        self._rows: dict[tuple, tuple[np.ndarray, ...]] = {}

    def selected(self, y: np.ndarray, x_rows, z_rows) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``x_rows`` of `state` and ``z_rows`` of `z` alone (cheaper, for the RHS)."""
        key = (tuple(x_rows), tuple(z_rows))
        m = self._rows.get(key)
        if m is None:
            m = self._rows[key] = (
                self.Ma[x_rows],
                self.ca[x_rows],
                self.Za[z_rows],
                self.za0[z_rows],
            )
        return m[0] @ y + m[1], m[2] @ y + m[3]

    def state(self, y: np.ndarray) -> np.ndarray:
        """Cycle-average full state (inductor currents: their mean settled values)."""
        return y @ self.Ma.T + self.ca

    def z(self, y: np.ndarray) -> np.ndarray:
        """Cycle-average node voltages [V] and branch currents [A]."""
        return y @ self.Za.T + self.za0

    def powers(self, y: np.ndarray) -> np.ndarray:
        """Cycle-average absorbed power of every branch [W]."""
        yy = (y[..., :, None] * y[..., None, :]).reshape(*y.shape[:-1], y.shape[-1] ** 2)
        return yy @ self._Q + y @ self._g.T + self._c

    def margin(self, y: np.ndarray, t: float, source_emf) -> float:
        """Smallest held diode margin (``< 0``: a held diode is inconsistent)."""
        if self._D is None:
            return np.inf
        m = self._D @ y + self._d0
        if self._E is not None:
            m = m + self._E @ source_emf(t)
        return float(np.min(m))


class AveragedModel:
    """Cycle-average electrical response of a compiled system at a given state."""

    def __init__(self, cs: CompiledSystem) -> None:
        self.cs = cs
        cc = cs.circuit
        self.ind = np.array([j for j, b in enumerate(cc.states) if b.kind == "inductor"], dtype=int)
        self._not_ind = ~np.isin(np.arange(cs.n), self.ind)
        self.slow = np.flatnonzero(self._not_ind)
        self._diodes_memo: dict[tuple, tuple[bool, ...]] = {}
        self._last_diodes: tuple[bool, ...] = (False,) * cs.diode_count
        self._forms: dict[tuple, PatternForm] = {}
        self._averaged_forms: dict[tuple, AveragedForm] = {}
        self._fractions_memo: dict[tuple, list] = {}
        #: Settles whose held-current diode search cycled and that were redone by the
        #: L -> 0 search (`_settle_limit`); ``inconsistent``: of those, the ones where no
        #: consistent pattern was found (the least violated one is used).
        self.fallbacks = {"settle": 0, "inconsistent": 0}

    # -- compiled forms -----------------------------------------------------------------
    def form(self, gates: dict[str, bool], diodes: tuple[bool, ...]) -> PatternForm:
        """`PatternForm` of a gate pattern with the given diodes (built once, cached)."""
        cs, cc = self.cs, self.cs.circuit
        key = cs.key(gates, diodes)
        pf = self._forms.get(key)
        if pf is not None:
            return pf
        cfg = cc.configuration(key)
        ind = self.ind
        P, q = np.eye(cs.n), np.zeros(cs.n)
        if len(ind):
            A = cfg.Ae[ind][:, ind]
            P[ind] = -np.linalg.solve(A, cfg.Ae[ind] * self._not_ind[None, :])
            q[ind] = -np.linalg.solve(A, cfg.be[ind])
        Z, z0 = cfg.G @ P, cfg.G @ q + cfg.h
        V, v0 = cfg.v_rows @ Z, cfg.v_rows @ z0
        k = np.asarray(cc.diode_index, dtype=int)
        on = np.asarray(diodes, dtype=bool)
        # The margins of `CompiledSystem.diode_margins` (minus the violations), affine in X.
        D = -diode_violation(on[:, None], Z[cc.nv + k], V[k])
        d0 = -diode_violation(on, z0[cc.nv + k], v0[k] - cc.e_states[k, 1])
        E = None
        if cc.time_dependent:
            emf = cfg.emf_response
            E = -diode_violation(on[:, None], emf[cc.nv + k], cfg.v_rows[k] @ emf)
        pf = PatternForm(tuple(diodes), P, q, Z, z0, V, v0, D, d0, E)
        self._forms[key] = pf
        return pf

    def averaged_form(self, held: list[HeldPattern]) -> AveragedForm:
        """`AveragedForm` of a set of held patterns (built once, cached)."""
        key = tuple(held)
        af = self._averaged_forms.get(key)
        if af is None:
            forms = [self.form(dict(hp.gates), hp.diodes) for hp in held]
            af = AveragedForm(forms, [hp.fraction for hp in held], self.slow, self.cs.circuit.nv)
            self._averaged_forms[key] = af
        return af

    # -- one configuration -------------------------------------------------------------
    def _settle_currents(self, Xs: np.ndarray, cfg) -> None:
        """Set the inductor currents of ``Xs`` (in place) to their L -> 0 values in ``cfg``."""
        if len(self.ind):
            A = cfg.Ae[self.ind][:, self.ind]
            rest = cfg.Ae[self.ind] @ np.where(self._not_ind, Xs, 0.0)
            Xs[self.ind] = np.linalg.solve(A, -(rest + cfg.be[self.ind]))

    def _state(self, Xs: np.ndarray, cfg, diodes: tuple[bool, ...]) -> PatternState:
        cc = self.cs.circuit
        z = cfg.G @ Xs + cfg.h
        v = cfg.v_rows @ z
        i = z[cc.nv :]
        return PatternState(0.0, Xs, z, v * i, diodes)

    def _margins(self, Xs: np.ndarray, cfg, diodes: tuple[bool, ...], t: float) -> np.ndarray:
        """`CompiledSystem.diode_margins` at the settled state ``Xs``."""
        cc = self.cs.circuit
        z = cfg.G @ Xs + cfg.h
        if cc.time_dependent:
            z = z + cfg.emf_response @ cc.source_emf_at(t)
        return self.cs.diode_margins(z, cfg, diodes)

    # -- settling ------------------------------------------------------------------------
    def settle(self, X: np.ndarray, gates: dict[str, bool], t: float = 0.0) -> PatternState:
        """Settle the inductor currents of ``X`` under one gate pattern (L -> 0).

        First the pattern last found for these gates is checked by its compiled form
        (consistent with its own settled solution: done). Otherwise the search
        alternates settling the currents and making the diodes consistent with them
        (`CompiledSystem.consistent_diodes`, which holds the inductor currents). That
        search can cycle: holding a current that the next pattern cannot carry forces an
        avalanche clamp on, whose settled current then forces the first pattern back
        (seen on the pendulum at speed reversal). A repeated pattern is a cycle; the
        pattern is then found by the L -> 0 search (`_settle_limit`) instead.
        """
        cs, cc = self.cs, self.cs.circuit
        memo_key = tuple(sorted(gates.items())) + (X[cs.shaft_index] >= 0,)
        # A pattern not met yet starts from the last one settled: diodes that conduct in
        # every gate pattern (a conduction limiter's, a clamp held on) need no search.
        seed = self._diodes_memo.get(memo_key, self._last_diodes)
        pf = self.form(gates, seed)
        if np.all(pf.margins(X, t, cc.source_emf_at) >= 0.0):
            return pf.pattern_state(X, cc.nv)
        diodes = seed
        Xs = X.copy()
        seen = {diodes}
        settled = False
        try:
            for _ in range(50):
                cfg = cc.configuration(cs.key(gates, diodes))
                self._settle_currents(Xs, cfg)
                new, cfg = cs.consistent_diodes(Xs, gates, diodes, t)
                if new == diodes:
                    settled = True
                    break
                diodes = new
                if diodes in seen:
                    break  # the deterministic search has entered a cycle
                seen.add(diodes)
        except ChatteringError:
            pass
        if not settled:
            self.fallbacks["settle"] += 1
            diodes, Xs, cfg = self._settle_limit(X, gates, seed, t)
        self._diodes_memo[memo_key] = self._last_diodes = diodes
        return self._state(Xs, cfg, diodes)

    def _settle_limit(
        self, X: np.ndarray, gates: dict[str, bool], seed: tuple[bool, ...], t: float
    ) -> tuple[tuple[bool, ...], np.ndarray, object]:
        """Diodes consistent in the L -> 0 limit: flip the worst one, re-settle, repeat.

        Every candidate pattern is judged by its own settled solution (never by a held
        current), from ``seed`` and then from all blocking. If both searches cycle, the
        least violated pattern met is returned and counted as inconsistent.
        """
        cs, cc = self.cs, self.cs.circuit
        best = None
        for start in (seed, tuple([False] * cs.diode_count)):
            d = start
            seen: set[tuple[bool, ...]] = set()
            while d not in seen:
                seen.add(d)
                cfg = cc.configuration(cs.key(gates, d))
                Xs = X.copy()
                self._settle_currents(Xs, cfg)
                m = self._margins(Xs, cfg, d, t)
                j = int(np.argmin(m)) if len(m) else -1
                if j < 0 or m[j] >= 0.0:
                    return d, Xs, cfg
                if best is None or m[j] > best[0]:
                    best = (m[j], d, Xs, cfg)
                d = d[:j] + (not d[j],) + d[j + 1 :]
        self.fallbacks["inconsistent"] += 1
        return best[1], best[2], best[3]

    # -- cycle averages ------------------------------------------------------------------
    def average(
        self, X: np.ndarray, inputs: dict[str, float], direction: int, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[PatternState]]:
        """Cycle averages at state ``X``: ``(X with mean currents, mean z, mean branch power)``."""
        states = []
        for gates, frac in self.patterns(inputs["u"], direction):
            ps = self.settle(X, gates, t)
            ps.fraction = frac
            states.append(ps)
        return self._weighted(X, states)

    @staticmethod
    def _weighted(X, states):
        Xa = np.zeros_like(X)
        za = None
        pa = None
        for ps in states:
            frac = ps.fraction
            Xa += frac * ps.X
            za = frac * ps.z if za is None else za + frac * ps.z
            pa = frac * ps.power if pa is None else pa + frac * ps.power
        return Xa, za, pa, states  # type: ignore[return-value]

    def hold(
        self, X: np.ndarray, inputs: dict[str, float], direction: int, t: float = 0.0
    ) -> list[HeldPattern]:
        """Settle every gate pattern at ``X`` and return the patterns with their diodes."""
        out = []
        for gates, frac in self.patterns(inputs["u"], direction):
            ps = self.settle(X, gates, t)
            out.append(HeldPattern(tuple(gates.items()), frac, ps.diodes))
        return out

    def average_held(
        self, X: np.ndarray, held: list[HeldPattern]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[PatternState]]:
        """As `average`, with each pattern's diodes held as in ``held`` (no search).

        Where ``held`` is what `settle` finds at ``X``, the values are `average`'s (the
        same compiled forms).
        """
        nv = self.cs.circuit.nv
        states = []
        for hp in held:
            ps = self.form(dict(hp.gates), hp.diodes).pattern_state(X, nv)
            ps.fraction = hp.fraction
            states.append(ps)
        return self._weighted(X, states)

    def held_margin(self, X: np.ndarray, held: list[HeldPattern], t: float = 0.0) -> float:
        """Smallest consistency margin of the held diodes at ``X`` (< 0: one is inconsistent).

        Margins as in `_margins` (1 mA of forward current weighs as 1 V below threshold);
        patterns of zero fraction are skipped. A continuous, piecewise-smooth function of
        the state: its root is where a held diode would commute.
        """
        af = self.averaged_form(held)
        return af.margin(X[self.slow], t, self.cs.circuit.source_emf_at)

    def patterns(self, u: float, direction: int) -> list[tuple[dict[str, bool], float]]:
        """`PWM.pattern` of the damper's gate duties at command ``u`` (memoised)."""
        key = (float(u), int(direction))
        out = self._fractions_memo.get(key)
        if out is None:
            system = self.cs.system
            out = system.pwm.pattern(system.damper.gate_duties(u, direction))
            self._fractions_memo[key] = out
        return out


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
        [s], ``settle_fallbacks`` (settles redone by the L -> 0 search) and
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
        self.model = _model_of(cs)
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
        w0 = self.X0[cs.shaft_index]
        self.mode = 0 if w0 == 0.0 else (1 if w0 > 0 else -1)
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
        from cosim.engines.events import A_HYST, W_HYST

        if self.mode != 0:

            def ev(t, yy, *_args, m=self.mode):
                # Offset by W_HYST: a shaft that broke away at zero speed starts on
                # the root, and a step that carries it forward and back again would
                # otherwise put the root at the segment's start, for ever.
                return m * yy[self.sslow] + W_HYST

            ev.direction = -1
            events = [ev]
        else:

            def ev_p(t, yy, inp, uv, _m):
                return self.accel(t, yy, inp, uv, 1) - A_HYST

            def ev_m(t, yy, inp, uv, _m):
                return self.accel(t, yy, inp, uv, -1) + A_HYST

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
        from cosim.engines.events import A_HYST

        if self.mode == 0:
            # Break away at once if the net torque already overcomes friction.
            if self.accel(self.ta, self.y, inputs, uvec, 1) > A_HYST:
                self.mode = self.gate_dir = 1
            elif self.accel(self.ta, self.y, inputs, uvec, -1) < -A_HYST:
                self.mode = self.gate_dir = -1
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
            "settle_fallbacks": model.fallbacks["settle"] - self.fallbacks0["settle"],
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
    model = _model_of(cs)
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


#: One `AveragedModel` per compiled system, so that its compiled forms serve every run.
_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _model_of(cs: CompiledSystem) -> AveragedModel:
    model = _MODELS.get(cs)
    if model is None:
        model = _MODELS[cs] = AveragedModel(cs)
    return model


def _full(X0: np.ndarray, slow: np.ndarray, y: np.ndarray) -> np.ndarray:
    X = X0.copy()
    X[slow] = y[: len(slow)]
    return X


# -- symbolic derivation ---------------------------------------------------------------
def derive_symbolic(
    system: System,
    *,
    direction: int = 1,
    speed: float | None = None,
    zero_switch_resistance: bool = False,
) -> dict[str, sp.Expr]:
    """Averaged damping and regeneration power as sympy expressions of the duties.

    For each gate pattern of the damper (S1..S4 on/off as the bridge logic sets them), the
    conducting diodes are found numerically at a reference shaft speed, then the
    resistive network with inductors shorted (L -> 0) and blocking branches open is solved
    symbolically. Averaging over the patterns with the edge-aligned overlap fractions
    (``D_r`` and ``D_d`` pulses start together) gives

    - ``damping``: cycle-average damper torque over speed, ``-τ/ω`` [N·m·s/rad];
    - ``p_rege``: cycle-average power into the storage element [W], in terms of ω;
    - ``d_bar1``, ``d_bar2``, ``alpha``: the paper's constants for this circuit.

    Parameters
    ----------
    system : System
        The system whose damper is derived.
    direction : int
        Shaft direction ±1 (the bridge logic swaps S1/S2 roles for −1).
    speed : float, optional
        Reference speed magnitude used to decide which diodes conduct [rad/s].
    zero_switch_resistance : bool
        Set every channel and diode on-resistance and threshold to zero (the paper's
        ideal switches).
    """
    cs = compile_system(system)
    circuit = system.circuit
    values = system.values
    damper = next(m for m in system.motors if m.name == system.damper.motor)
    omega = sp.Symbol("omega", real=True)
    Dr, Dd = sp.symbols("D_r D_d", nonnegative=True)
    ref = (
        speed
        if speed is not None
        else 10.0 / max(float(damper.n.subs(values)) * float(damper.k.subs(values)), 1e-12) * 0.5
    )
    other_motors = [m for m in system.motors if m.name != damper.name]
    storage = system.damper.storage

    def pattern(dr_on: bool, dd_on: bool) -> dict[str, bool]:
        duties = system.damper.gate_logic(
            float(dr_on), float(dd_on), direction, system.damper.control.scheme
        )
        return {g: d >= 0.5 for g, d in duties.items()}

    results = {}
    for label, (a, b) in {
        "both": (1, 1),
        "r_only": (1, 0),
        "d_only": (0, 1),
        "none": (0, 0),
    }.items():
        gates = pattern(bool(a), bool(b))
        X = cs.x0.copy()
        X[cs.shaft_index] = direction * ref
        model = AveragedModel(cs)
        ps = model.settle(X, gates)
        on_state = {}
        it = iter(ps.diodes)
        for k in cs.circuit.switch_index:
            br = circuit.branches[k]
            on_state[br.name] = gates[br.gate] if br.control == "gate" else next(it)
        results[label] = _solve_pattern(
            circuit,
            on_state,
            damper,
            other_motors,
            storage,
            omega,
            zero_switch_resistance,
            system.mechanism.shaft_speed,
        )
    tau = {k: v[0] for k, v in results.items()}
    pst = {k: v[1] for k, v in results.items()}
    # Edge-aligned overlap: both on for min(Dr, Dd); with the paper's map Dd <= Dr.
    frac = {"both": Dd, "r_only": Dr - Dd, "none": 1 - Dr}
    damping = sp.cancel(-sum(frac[k] * tau[k] for k in frac) / omega)
    p_rege = sp.cancel(sum(frac[k] * pst[k] for k in frac))
    R_m = damper.R
    n, k = damper.n, damper.k
    R_l = sp.Symbol(f"{storage}.resistance", real=True)
    return {
        "damping": damping,
        "p_rege": p_rege,
        "omega": omega,
        "D_r": Dr,
        "D_d": Dd,
        "d_bar1": n**2 * k**2 / R_m,
        "d_bar2": n**2 * k**2 / (R_m + R_l),
        "alpha": R_l / (R_m + R_l),
        "tau_patterns": tau,
    }


def _solve_pattern(circuit, on_state, damper, other_motors, storage, omega, zero_r, shaft):
    """Symbolic L -> 0 solution of one conduction pattern: (damper torque, storage power)."""
    live = []
    for b in circuit.branches:
        if b.element in {m.name for m in other_motors} or b.role == "source":
            continue  # the damper loop is electrically separate from the driver
        if b.switchable and not on_state[b.name]:
            continue  # blocking: open in the limit R_off -> oo
        live.append(b)
    # Keep the part connected to the damper motor.
    nodes = {damper.nodes[0]}
    changed = True
    while changed:
        changed = False
        for b in live:
            if (b.pos in nodes) != (b.neg in nodes):
                nodes |= {b.pos, b.neg}
                changed = True
    live = [b for b in live if b.pos in nodes]
    ground = sorted(nodes)[0]
    free = [n for n in sorted(nodes) if n != ground]
    V = {n: sp.Symbol(f"V_{n}") for n in free}
    V[ground] = sp.Integer(0)
    currents = {b.name: sp.Symbol(f"I_{b.name}") for b in live}
    eqs = []
    for n in free:
        eqs.append(
            sum(currents[b.name] for b in live if b.pos == n)
            - sum(currents[b.name] for b in live if b.neg == n)
        )
    for b in live:
        v = V[b.pos] - V[b.neg]
        if b.kind == "inductor":
            eqs.append(v)  # shorted in the L -> 0 limit
            continue
        if b.kind == "capacitor":
            raise NotImplementedError("symbolic averaging with capacitor storage")
        idx = 1 if b.switchable else 0
        r = b.resistance[idx]
        e = b.emf[idx]
        if zero_r and b.role in ("channel", "body_diode", "avalanche", "diode"):
            r, e = sp.Integer(0), sp.Integer(0)
        e = sp.sympify(e).subs({damper.speed: omega})
        eqs.append(v - r * currents[b.name] - e)
    unknowns = [V[n] for n in free] + list(currents.values())
    sol = sp.solve(eqs, unknowns, dict=True)
    if len(sol) != 1:
        return sp.Integer(0), sp.Integer(0)
    s = sol[0]
    i_m = (
        s.get(currents.get(f"{damper.name}.inductance"), sp.Integer(0))
        if f"{damper.name}.inductance" in currents
        else sp.Integer(0)
    )
    tau = damper.torque(i_m)
    p = sp.Integer(0)
    for b in live:
        if b.element == storage:
            vb = (V[b.pos] - V[b.neg]).subs(s)
            p += vb * s[currents[b.name]]
    # cancel: a rational normal form, orders of magnitude faster than simplify here.
    return sp.cancel(tau), sp.cancel(p)
