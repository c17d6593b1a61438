"""The averaged model's L -> 0 solution per gate pattern, compiled (`AveragedModel`).

Each configuration's settled solution is a set of affine maps of the slow states
(`PatternForm`, built once); a set of held patterns averages them (`AveragedForm`: mean
state and tableau affine, branch powers quadratic). `AveragedModel.settle` finds the
consistent diodes of a gate pattern at a state; `AveragedModel.average` weights the
patterns of a PWM period by their fractions (`cosim.control.PWM.pattern`). The engine that
integrates it is `cosim.engines.averaged`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from cosim.compiled import CompiledSystem
from cosim.engines.events import (
    diode_violation,
    search_diodes,
)
from cosim.errors import ChatteringError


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
    `cosim.engines.events.diode_margins`, plus ``E e(t)`` for time-dependent source EMFs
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
        #: ``inconsistent``: settles where no consistent diode pattern was found (the
        #: least violated one met is used).
        self.fallbacks = {"inconsistent": 0}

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
        # The margins of `cosim.engines.events.diode_margins` (minus the violations), affine in X.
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

    # -- settling ------------------------------------------------------------------------
    def settle(self, X: np.ndarray, gates: dict[str, bool], t: float = 0.0) -> PatternState:
        """Settle the inductor currents of ``X`` under one gate pattern (L -> 0).

        The diodes are those consistent in the L -> 0 limit: every candidate pattern is
        judged by its own settled solution (its compiled form's margins, never a held
        current), and the most violated diode flips first, by the one search and its
        termination rule (`cosim.engines.events.search_diodes`). The search starts from
        the pattern last found for these gates, then from all blocking; if both give up,
        the least violated pattern met is taken and counted (``fallbacks``).
        """
        cs, cc = self.cs, self.cs.circuit
        nd = cs.diode_count
        memo_key = tuple(sorted(gates.items())) + (X[cs.shaft_index] >= 0,)
        # A pattern not met yet starts from the last one settled: diodes that conduct in
        # every gate pattern (a conduction limiter's, a clamp held on) need no search.
        seed = self._diodes_memo.get(memo_key, self._last_diodes)
        met: list[tuple[float, tuple[bool, ...]]] = []

        def violations(bits: int):
            d = tuple(bool((bits >> j) & 1) for j in range(nd))
            pf = self.form(gates, d)
            viol = -pf.margins(X, t, cc.source_emf_at)
            met.append((float(np.max(viol, initial=0.0)), d))
            return viol, pf

        for start in (seed, (False,) * nd):
            try:
                bits = sum(1 << j for j, on in enumerate(start) if on)
                pf = search_diodes(violations, bits, nd, cs.system.name, t)[1]
                break
            except ChatteringError:
                continue
        else:
            self.fallbacks["inconsistent"] += 1
            pf = self.form(gates, min(met, key=lambda m: m[0])[1])
        self._diodes_memo[memo_key] = self._last_diodes = pf.diodes
        return pf.pattern_state(X, cc.nv)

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


#: One `AveragedModel` per compiled system, so that its compiled forms serve every run.
_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def model_of(cs: CompiledSystem) -> AveragedModel:
    """The `AveragedModel` of ``cs`` (one per compiled system, its forms kept)."""
    model = _MODELS.get(cs)
    if model is None:
        model = _MODELS[cs] = AveragedModel(cs)
    return model
