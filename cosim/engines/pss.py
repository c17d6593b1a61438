"""Periodic steady state: Newton shooting on the one-PWM-period map.

The periodic steady state is a fixed point of the one-period state map
``X(T) = Φ(X(0))``. A system with a slow mechanical pole (the test rig: ~40 ms) and fast
electrical ones (~65 µs) contracts by only ``1 − T/τ`` per period under plain iteration;
Newton's method on ``Φ(X) − X = 0`` converges in a few periods instead (PLECS's
steady-state analysis does the same).

The monodromy ``M = ∂Φ/∂X`` of a switched run is exact where every configuration is
affine (`CompiledSystem.full_matrices`): the product over the run's segments of each
segment's transition ``exp(A h)``, with the saltation matrix
``I + (f⁺ − f⁻) ∇gᵀ / (∇g · f⁻)`` at every commutation (a state event with guard ``g``;
PWM edges are time events and need none). The segments are those the engine took
(its samples, gate edges and logged commutations), and each one is checked against the
engine's own end state before it is used; where that check fails, or the mechanics are
not affine, ``M`` is built by forward differences. States no equation depends on (the
shaft angle) are left out of the fixed-point problem: they only drift.

The averaged model is time-invariant under a constant command, so its periodic steady
state is an equilibrium of the slow dynamics: `averaged_equilibrium` finds it by Newton
on the held right-hand side with its exact Jacobian (no period is simulated for it), and
the averaged monodromy is ``exp(J T)`` of the same held map (`averaged_monodromy`); one
period is then run from the equilibrium as the reported result and convergence check.

A point that has not converged is returned with ``converged=False``; callers must mark
it as such.
"""

from __future__ import annotations

import time as _time
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from cosim.compiled import CompiledSystem, compile_system
from cosim.engines.events import consistent_diodes, shaft_mode
from cosim.errors import ParameterError
from cosim.inputs import make_schedule
from cosim.parameters import check_value
from cosim.result import Result
from cosim.system import System

__all__ = [
    "PeriodicSteadyState",
    "averaged_equilibrium",
    "averaged_monodromy",
    "periodic_steady_state",
    "scale_floor",
    "switched_monodromy",
]

#: Floor of the per-state scale of the convergence test, by unit: a state near zero is
#: compared with this absolute size instead of its own magnitude (`scale_floor`; the
#: exported FMUs declare it as the states' nominal).
_SCALE_FLOOR = {"A": 1e-3, "V": 1e-3, "rad/s": 1e-2, "rad": 1e-3}


def scale_floor(unit: str) -> float:
    """The absolute scale [unit] below which a state of ``unit`` counts as near zero."""
    return _SCALE_FLOOR.get(unit, 1e-3)


#: Largest scaled mismatch between a reconstructed segment and the engine's end state
#: for the exact monodromy to be used [1].
_SEGMENT_CHECK = 1e-6
#: Step halvings of the damped Newton step before the search restarts (or gives up).
_MAX_HALVINGS = 4
#: Periods of the plain run that settles the fast states before the one restart.
WARM_UP_PERIODS = 50


@dataclass
class PeriodicSteadyState:
    """A periodic steady state found by shooting on the PWM period.

    Attributes
    ----------
    state : dict
        State at the start of a period [SI], by state name.
    result : Result
        One PWM period simulated from ``state``.
    periodic_states : list of str
        States of the fixed-point problem (the others, e.g. the shaft angle [rad], drift).
    iterations : int
        Newton iterations taken.
    residual : float
        ``max_j |Φ_j(X) − X_j| / s_j`` at ``state`` [1]; ``s_j = max(|X_j|, floor)``.
    distance : float
        Newton's estimate of the distance to the fixed point,
        ``max_j |((M − I)⁻¹ (Φ(X) − X))_j| / s_j`` [1]: the convergence criterion.
    tolerance : float
        Accepted ``distance`` [1].
    converged : bool
        Whether ``distance <= tolerance``.
    periods : int
        PWM periods simulated in all (Newton, finite differences, the final period).
    wall_time : float
        Wall-clock time of the search [s].
    monodromy : str
        How ``M`` was obtained: ``"exact"`` (switched: segments and saltation matrices;
        averaged: ``exp(J T)`` of the held slow dynamics) or ``"finite differences"``.
    """

    state: dict[str, float]
    result: Result
    periodic_states: list[str]
    iterations: int
    residual: float
    distance: float
    tolerance: float
    converged: bool
    periods: int
    wall_time: float
    monodromy: str = "finite differences"

    def diagnostics(self) -> dict[str, Any]:
        """The convergence report as a plain dict."""
        return {
            "criterion": "max_j |((M - I)^-1 (Phi(X) - X))_j| / max(|X_j|, floor_j) <= tolerance",
            "tolerance": self.tolerance,
            "distance": self.distance,
            "residual": self.residual,
            "iterations": self.iterations,
            "converged": self.converged,
            "periods": self.periods,
            "wall_time": self.wall_time,
            "monodromy": self.monodromy,
            "periodic_states": list(self.periodic_states),
        }


#: Eigen decompositions of the switched configurations per compiled system
#: (`switched_monodromy`'s cache).
_MODAL: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: `_cyclic_states` per compiled system.
_CYCLIC: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _cyclic_states(system: System) -> set[str]:
    """Mechanical states that no derivative and no branch of the circuit depends on."""
    cs = compile_system(system)
    if cs not in _CYCLIC:
        _CYCLIC[cs] = _find_cyclic(system, cs)
    return set(_CYCLIC[cs])


def _find_cyclic(system: System, cs: CompiledSystem) -> set[str]:
    used: set[sp.Symbol] = {system.mechanism.shaft_speed}
    for b in system.circuit.branches:
        for e in (*b.resistance, *b.emf):
            used |= sp.sympify(e).free_symbols
    states = set(system.mechanism.states)
    # The equations with parameters as symbols: substituting numbers can only remove
    # states (a zero coefficient), so only then are the numeric ones (slow: sympy) read.
    raw = set().union(*(sp.sympify(e).free_symbols for e in cs.topology.rhs))
    if (raw & states) - used:
        for e in cs.mech_rhs_exprs:
            used |= sp.sympify(e).free_symbols
    return {str(s) for s in states if s not in used}


def _expm(A: np.ndarray) -> np.ndarray:
    """``exp(A)`` of a small matrix: scaling and squaring of an 18-term Taylor series.

    (SciPy's ``expm`` costs ~15 ms on a 2 x 2 matrix; this, microseconds.)
    """
    norm = float(np.max(np.sum(np.abs(A), axis=0))) if A.size else 0.0
    k = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    B = A / 2.0**k
    E = term = np.eye(len(A))
    for j in range(1, 19):
        term = term @ B / j
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


def _transition(A: np.ndarray, b: np.ndarray, h: float, modal: dict, key) -> tuple:
    """``(Φ, c)`` with ``X(h) = Φ X(0) + c`` for ``dX/dt = A X + b``.

    By the eigen decomposition of the augmented matrix ``[[A, b], [0, 0]]`` (cached in
    ``modal`` under ``key``), or ``expm`` where that is ill-conditioned (defective).
    """
    n = len(b)
    form = modal.get(key)
    if form is None:
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n] = A, b
        lam, V = np.linalg.eig(aug)
        form = modal[key] = (lam, V, np.linalg.inv(V)) if np.linalg.cond(V) < 1e8 else aug
    if isinstance(form, tuple):
        lam, V, Vi = form
        E = ((V * np.exp(lam * h)) @ Vi).real
    else:
        from scipy.linalg import expm

        E = expm(form * h)
    return E[:n, :n], E[:n, n]


def switched_monodromy(
    cs: CompiledSystem, result: Result, inputs: Mapping[str, float], modal: dict | None = None
) -> np.ndarray | None:
    """Exact ``∂X(t_end)/∂X(t0)`` of a switched run of affine configurations, or ``None``.

    The run's segments are rebuilt from its samples, the gate edges and its logged
    commutations (the diodes made consistent at every segment start, as the engine
    does), and every segment is checked against the engine's end state; ``None`` when
    the check fails, when a configuration is not affine or when the shaft sticks or
    reverses (its events are not covered).

    Parameters
    ----------
    cs : CompiledSystem
        The system's numeric model.
    result : Result
        A switched run under constant commands.
    inputs : mapping
        The run's commands by name: ``u`` [1] and every mechanism input.
    modal : dict, optional
        Cache of the configurations' eigen decompositions (keyed by configuration,
        direction and mechanism inputs), for runs of the same compiled system.
    """
    modal = {} if modal is None else modal
    cc, system = cs.circuit, cs.system
    if not cs.mech_affine or cc.time_dependent or result.events is None:
        return None
    if any(":" not in k for k in result.events.kinds):
        return None  # a direction or break-away event
    names = [cc.circuit.branches[k].name for k in cc.diode_index]
    flips: dict[float, list[int]] = {}
    for t, kind in zip(result.events.times, result.events.kinds, strict=True):
        name, _ = kind.rsplit(":", 1)
        flips.setdefault(float(t), []).append(names.index(name))
    T = np.asarray(result.t, dtype=float)
    X = np.column_stack([np.asarray(result[n], dtype=float) for n in cs.state_names])
    direction = shaft_mode(X[0, cs.shaft_index])
    if direction == 0:
        return None
    pwm = system.pwm
    ivs = {
        g: pwm.on_interval(d) for g, d in system.damper.gate_duties(inputs["u"], direction).items()
    }
    # Sample intervals of positive length and their gate states (at their midpoints).
    ks = np.flatnonzero(T[1:] > T[:-1])
    tm = 0.5 * (T[ks] + T[ks + 1]) - T[0]
    if pwm.period > 0:
        tm = tm % pwm.period
    else:
        tm = np.zeros_like(tm)
    on = np.column_stack([(lo <= tm) & (tm < hi) for lo, hi in ivs.values()] or [np.zeros(len(ks))])
    ctx = _Chain(cs, X, T, flips, dict(zip(ivs, range(len(ivs)), strict=True)), direction)
    ctx.uvec = cs.input_vector(dict(inputs))
    # Segments of one configuration span several samples: merged, a segment is one
    # transition; the per-sample chain (each sample checked) is the fallback.
    starts = [0] + [
        i
        for i in range(1, len(ks))
        if float(T[ks[i]]) in flips or not np.array_equal(on[i], on[i - 1])
    ]
    merged = [
        (int(ks[i]), int(ks[j - 1]) + 1, on[i])
        for i, j in zip(starts, [*starts[1:], len(ks)], strict=True)
    ]
    M = ctx.chain(merged, modal) if len(merged) < len(ks) else None
    if M is None:
        M = ctx.chain([(int(k), int(k) + 1, on[i]) for i, k in enumerate(ks)], modal)
    if M is None:
        return None
    live = ctx.live
    # Rows of the states left out are not computed (NaN); their columns are unit ones.
    out = np.full((cs.n, cs.n), np.nan)
    out[np.ix_(live, live)] = M
    for j in np.setdiff1d(np.arange(cs.n), live):
        out[:, j] = 0.0
        out[j, :] = np.nan
        out[j, j] = 1.0
    return out


class _Chain:
    """The product of segment transitions and saltation matrices over a switched run."""

    def __init__(self, cs, X, T, flips, gate_pos, direction):
        self.cs, self.X, self.T, self.flips = cs, X, T, flips
        self.gate_pos, self.direction = gate_pos, direction
        self.scale = np.maximum(np.abs(X).max(axis=0), [scale_floor(u) for u in cs.state_units])
        self.live = None
        self.uvec = None

    def chain(self, segments, modal: dict) -> np.ndarray | None:
        """``M`` over ``segments`` = [(sample a, sample b, gate states)], or None.

        Each segment starts with the diodes made consistent (after the flips logged at
        its start, as the engine does) and its end is checked against the engine's.
        """
        cs, X, T, flips = self.cs, self.X, self.T, self.flips
        cc = cs.circuit
        dk = np.asarray(cc.diode_index, dtype=int)
        diodes = tuple([False] * cs.diode_count)
        live = None
        M = None
        prev = None  # (A, b, cfg, diodes) of the segment before
        for ka, kb, on in segments:
            ta = float(T[ka])
            gates = {g: bool(on[c]) for g, c in self.gate_pos.items()}
            d = list(diodes)
            for j in flips.get(ta, []):
                d[j] = not d[j]
            diodes, cfg = consistent_diodes(cs, X[ka], gates, tuple(d), ta)
            A, b = cs.full_matrices(cfg, self.uvec, self.direction)
            lv = np.flatnonzero(np.abs(A).max(axis=0) > 0)
            if live is None:
                # States nothing depends on (zero columns, e.g. the angle) stay out: they
                # would make the augmented matrix defective, and the rest does not see them.
                live = lv
            elif not np.array_equal(lv, live):
                return None
            Al, bl = A[np.ix_(live, live)], b[live]
            key = (cfg.key, self.direction, self.uvec.tobytes())
            Phi, c = _transition(Al, bl, float(T[kb]) - ta, modal, key)
            xl = X[ka, live]
            if np.max(np.abs(Phi @ xl + c - X[kb, live]) / self.scale[live]) > _SEGMENT_CHECK:
                return None
            if prev is not None and ta in flips:
                # A commutation: the saltation matrix of the first diode that flipped.
                pA, pb, pcfg, pd = prev
                j = flips[ta][0]
                if pd[j]:
                    grad = pcfg.G[cc.nv + dk[j]]  # conducting: its current reaches zero
                else:
                    grad = -(pcfg.v_rows[dk[j]] @ pcfg.G)  # blocking: e_on − v reaches zero
                grad = grad[live]
                f_minus, f_plus = pA @ xl + pb, Al @ xl + bl
                rate = float(grad @ f_minus)
                if rate == 0.0:
                    return None
                M = (np.eye(len(live)) + np.outer(f_plus - f_minus, grad) / rate) @ M
            M = Phi if M is None else Phi @ M
            prev = (Al, bl, cfg, diodes)
        self.live = live
        return M


def periodic_steady_state(
    system: System,
    *,
    u: float | None = None,
    inputs: Mapping[str, float] | None = None,
    fidelity: str = "switched",
    initial_state: Mapping[str, float] | None = None,
    tolerance: float = 1e-7,
    max_iterations: int = 12,
    rtol: float | None = None,
    atol: float | None = None,
) -> PeriodicSteadyState:
    """Solve ``Φ(X) = X`` for the one-PWM-period map by damped Newton iterations.

    The monodromy ``M = ∂Φ/∂X`` is exact for switched runs of affine configurations
    (`switched_monodromy`, rebuilt every iteration at no extra period); otherwise it is
    built by forward differences and reused (chord iterations) until an iteration
    contracts by less than a factor of 5. A step that does not lower the residual is
    halved (up to 4 times); if none does, the search restarts once from the end of a
    plain run of `WARM_UP_PERIODS` periods (far from the fixed point the commutation
    sequence differs and Newton is lost). Under the averaged fidelity the inductor currents are
    algebraic (L → 0) and are taken from the run, not solved for; the search starts at
    the averaged model's equilibrium (`averaged_equilibrium`, Newton steps counted in
    ``max_iterations``) and its monodromy is exact (`averaged_monodromy`) where the
    period holds one set of patterns.

    Parameters
    ----------
    system : System
        The system; its PWM period ``T`` [s] is the shooting interval.
    u : float, optional
        Constant damper command in [0, 1] (default: the system's).
    inputs : mapping, optional
        Constant mechanism inputs by name.
    fidelity : {"switched", "averaged", "cycle"}
        Engine of the state map (cycle: the equilibrium of its slow dynamics, which are
        time-invariant under constant commands).
    initial_state : mapping, optional
        Starting guess by state name [SI] (default: the system's initial state).
    tolerance : float
        Accepted Newton distance to the fixed point, relative per state [1].
    max_iterations : int
        Newton iterations before giving up (the result then has ``converged=False``).
    rtol, atol : float, optional
        Integrator tolerances passed to `cosim.simulate`.

    Returns
    -------
    PeriodicSteadyState
    """
    tolerance, max_iterations = _check_search(fidelity, tolerance, max_iterations)
    t_wall = _time.perf_counter()
    shoot = _Shooting(
        system,
        u=u,
        inputs=inputs,
        fidelity=fidelity,
        initial_state=initial_state,
        rtol=rtol,
        atol=atol,
    )
    x, iterations = shoot.x0, 0
    if fidelity == "cycle":
        return _cycle_steady_state(shoot, tolerance, max_iterations, t_wall)
    if shoot.averaged and shoot.solved and max_iterations > 0:
        # Time-invariant within a constant command: the periodic steady state is an
        # equilibrium, found by Newton on the held right-hand side (None: shoot).
        found = averaged_equilibrium(
            shoot.cs, shoot.commands, x, shoot.solved, shoot.floor, max_iterations
        )
        if found is not None:
            x, iterations = found
    x, res, iterations, residual, distance = _newton(
        shoot, x, iterations, tolerance, max_iterations
    )
    names = shoot.names
    if shoot.averaged:
        # The averaged run settles the inductor currents: report them at the start.
        x[shoot.inductors_idx] = np.array([res[names[j]][0] for j in shoot.inductors_idx])
    how = shoot.how
    monodromy = "exact" if how["exact"] and not how["fd"] else "finite differences"
    return _found(shoot, x, res, (iterations, residual, distance, tolerance), t_wall, monodromy)


def _found(shoot: _Shooting, x, res, search: tuple, t_wall: float, monodromy: str):
    """The `PeriodicSteadyState` at ``x``; ``search``: (iterations, residual, distance,
    tolerance) of the search that found it."""
    iterations, residual, distance, tolerance = search
    names = shoot.names
    return PeriodicSteadyState(
        state=dict(zip(names, map(float, x), strict=True)),
        result=res,
        periodic_states=[names[j] for j in shoot.solved],
        iterations=iterations,
        residual=residual,
        distance=distance,
        tolerance=tolerance,
        converged=bool(distance <= tolerance),
        periods=shoot.periods,
        wall_time=_time.perf_counter() - t_wall,
        monodromy=monodromy,
    )


def _cycle_steady_state(shoot: _Shooting, tolerance: float, max_iterations: int, t_wall: float):
    """The cycle model's steady state: the equilibrium of its slow dynamics (time-invariant
    under constant commands), then one period from there as the result and check."""
    from cosim.engines.cycle import ERROR_LIMIT, cycle_equilibrium, cycle_model

    model = cycle_model(shoot.system)
    x, iterations, distance = cycle_equilibrium(
        model,
        dict(shoot.commands),
        shoot.x0,
        shoot.solved,
        shoot.floor,
        tolerance,
        max(max_iterations, 1),
    )
    # The fast states at their cycle averages: the period run starts settled.
    w = x[shoot.cs.shaft_index]
    x[model.fast] = model.average(x, dict(shoot.commands), 1 if w >= 0 else -1)[0][model.fast]
    fx, res = shoot.phi(x)
    # A steady state reads period means: no lag, no phase within the period, and the
    # speed ripple only through its correlation with the switching, second order in it
    # (at 100 Hz on the test rig: ripple part 1.5 %, period means off by 0.05 %).
    parts = {k: v for k, v in res.stats["error_parts"].items() if k in ("table", "ripple")}
    parts["ripple"] = 8.0 * parts.get("ripple", 0.0) ** 2
    res.stats["error_parts"] = parts
    res.stats["error_estimate"] = est = float(sum(parts.values()))
    res.stats["trusted"] = est <= ERROR_LIMIT
    solved = shoot.solved
    residual = float(np.max(np.abs(fx[solved] - x[solved]) / shoot.scale(x))) if solved else 0.0
    names = shoot.names
    x[shoot.inductors_idx] = np.array([res[names[j]][0] for j in shoot.inductors_idx])
    search = (iterations, residual, distance, tolerance)
    return _found(shoot, x, res, search, t_wall, "cycle equilibrium (forward differences)")


def _check_search(fidelity: str, tolerance: float, max_iterations: int) -> tuple[float, int]:
    """The checked ``(tolerance, max_iterations)``; `ParameterError` names a bad one."""
    from cosim.engines.dispatch import check_fidelity

    check_fidelity(fidelity)
    tolerance = check_value("tolerance", tolerance, 0.0, 1.0, lower_open=True)
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int | np.integer):
        raise ParameterError(f"max_iterations = {max_iterations!r}; accepted: an integer >= 0")
    return tolerance, int(check_value("max_iterations", max_iterations, 0.0))


class _Shooting:
    """The one-PWM-period map ``Φ`` of a system under constant commands.

    Knows which states the fixed-point problem solves for (not the cyclic ones, nor,
    averaged, the algebraic inductor currents), their scale, and counts the periods
    simulated and the monodromies built each way.
    """

    def __init__(self, system: System, *, u, inputs, fidelity, initial_state, rtol, atol):
        self.system, self.u, self.inputs, self.fidelity = system, u, inputs, fidelity
        self.rtol, self.atol = rtol, atol
        cs = self.cs = compile_system(system)
        names = self.names = list(cs.state_names)
        units = list(cs.state_units)
        cyclic = _cyclic_states(system)
        inductors = {
            n for n, b in zip(names, cs.circuit.states, strict=False) if b.kind == "inductor"
        }
        self.inductors_idx = [names.index(n) for n in sorted(inductors)]
        # Averaged and cycle: the inductor currents are not states of the slow model.
        self.averaged = averaged = fidelity in ("averaged", "cycle")
        self.solved = [
            j for j, n in enumerate(names) if n not in cyclic and not (averaged and n in inductors)
        ]
        x = cs.x0.astype(float).copy()
        for k, v in (initial_state or {}).items():
            if k not in names:
                raise ParameterError(
                    f"initial_state {k!r} is unknown; accepted: {', '.join(names)}"
                )
            x[names.index(k)] = check_value(f"initial_state[{k}]", v)
        self.x0 = x
        self.T = system.pwm.period
        self.commands = make_schedule(system, (0.0, self.T), u=u, inputs=inputs).at(0.0)
        self.periods = 0
        self.how = {"exact": 0, "fd": 0}  # monodromies built each way
        self.modal = _MODAL.setdefault(cs, {})  # shared by every command of this system
        self.floor = np.array([scale_floor(units[j]) for j in self.solved])

    def _run(self, xv: np.ndarray, k: int) -> Result:
        """``k`` periods simulated from ``xv``."""
        from cosim.engines.dispatch import simulate

        self.periods += k
        return simulate(
            self.system,
            u=self.u,
            inputs=self.inputs,
            t_span=(0.0, k * self.T),
            fidelity=self.fidelity,
            initial_state=dict(zip(self.names, map(float, xv), strict=True)),
            rtol=self.rtol,
            atol=self.atol,
        )

    def _end(self, r: Result) -> np.ndarray:
        return np.array([r[n][-1] for n in self.names], dtype=float)

    def phi(self, xv: np.ndarray) -> tuple[np.ndarray, Result]:
        """``(Φ(xv), its run)``; averaged, ``xv``'s inductor currents become the run's."""
        r = self._run(xv, 1)
        fx = self._end(r)
        if self.averaged:  # the run settles the inductor currents
            xv[self.inductors_idx] = fx[self.inductors_idx]
        return fx, r

    def advance(self, xv: np.ndarray, k: int) -> np.ndarray:
        """The state ``k`` periods after ``xv``."""
        return self._end(self._run(xv, k))

    def scale(self, xv: np.ndarray) -> np.ndarray:
        """Per-state scale of the convergence test [SI]."""
        return np.maximum(np.abs(xv[self.solved]), self.floor)

    def exact(self, res: Result) -> np.ndarray | None:
        """The exact monodromy of the period ``res`` (solved rows and columns), or None."""
        solved = self.solved
        if self.averaged:
            m = averaged_monodromy(self.cs, res, self.commands, solved)
            if m is not None:
                self.how["exact"] += 1
            return m
        m = switched_monodromy(self.cs, res, self.commands, self.modal)
        m = None if m is None else m[np.ix_(solved, solved)]
        if m is None or not np.all(np.isfinite(m)):
            return None
        self.how["exact"] += 1
        return m

    def finite_differences(self, xv: np.ndarray, fx: np.ndarray) -> np.ndarray:
        """The monodromy at ``xv`` by forward differences (one period per state)."""
        # The map is close to affine (piecewise-affine circuit, linear shaft), so a
        # relative step of 1e-5 balances truncation and solver noise.
        solved = self.solved
        m = np.empty((len(solved), len(solved)))
        s = self.scale(xv)
        for c, j in enumerate(solved):
            xh = xv.copy()
            h = 1e-5 * s[c]
            xh[j] += h
            m[:, c] = (self.phi(xh)[0][solved] - fx[solved]) / h
        self.how["fd"] += 1
        return m


def _newton(
    shoot: _Shooting, x: np.ndarray, iterations: int, tolerance: float, max_iterations: int
):
    """Damped Newton on ``Φ(x) − x`` from ``x``, ``iterations`` already taken.

    Returns ``(x, its period's run, iterations, residual, distance)``; stops at
    ``distance <= tolerance`` or ``max_iterations``.
    """
    solved = shoot.solved
    fx, res = shoot.phi(x)
    M = shoot.exact(res) if solved else None
    use_exact = M is not None
    restarted = False
    distance = residual = np.inf
    last_distance = np.inf
    while True:
        s = shoot.scale(x)
        F = fx[solved] - x[solved]
        residual = float(np.max(np.abs(F) / s)) if solved else 0.0
        if not solved:
            distance = 0.0
            break
        if M is None:
            M = shoot.finite_differences(x, fx)
        step = np.linalg.solve(M - np.eye(len(solved)), -F)
        distance = float(np.max(np.abs(step) / s))
        if distance <= tolerance or iterations >= max_iterations:
            break
        if not use_exact and distance > 0.2 * last_distance:
            M = shoot.finite_differences(x, fx)  # slow contraction: the chord matrix is stale
            step = np.linalg.solve(M - np.eye(len(solved)), -F)
        last_distance = distance
        iterations += 1
        x, fx, res, ok = _damped_step(shoot.phi, x, solved, step, residual, shoot.scale)
        if not ok and not restarted:
            # Newton is lost (far from the fixed point the event sequence differs):
            # let a plain run settle the fast states, then shoot again from there.
            restarted = True
            x = shoot.advance(x, WARM_UP_PERIODS)
            fx, res = shoot.phi(x)
            M = shoot.exact(res) if use_exact else shoot.finite_differences(x, fx)
            use_exact = M is not None
            continue
        if use_exact:
            M = shoot.exact(res)  # the new period's own segments (None: differences from here)
            use_exact = M is not None
    return x, res, iterations, residual, distance


def averaged_equilibrium(
    cs: CompiledSystem,
    inputs: Mapping[str, float],
    x: np.ndarray,
    solved: list[int],
    floor: np.ndarray,
    max_iterations: int = 20,
) -> np.ndarray | None:
    """Equilibrium ``f(y) = 0`` of the averaged slow dynamics under constant commands.

    Newton with the exact Jacobian of the held right-hand side
    (`cosim.engines.averaged.held_slow_rhs`, affine in the slow states where the
    mechanics are: one step lands on the held model's equilibrium); the diodes are
    settled again at every iterate, so the search ends where the patterns held are the
    ones settled there. Only the states in ``solved`` are solved for (the others, e.g.
    the shaft angle, drift; their derivative is not zero).

    Parameters
    ----------
    cs : CompiledSystem
        The system's numeric model.
    inputs : mapping
        Constant commands: ``u`` [1] and every mechanism input.
    x : ndarray
        Starting state [SI].
    solved : list of int
        Indices of the states solved for (no inductor currents: they are algebraic).
    floor : ndarray
        Absolute scale floor of those states [SI].
    max_iterations : int
        Newton iterations before giving up.

    Returns
    -------
    (ndarray, int) or None
        The full state at the equilibrium (inductor currents as in ``x``: the run
        settles them) and the Newton steps taken; None where none was found within
        ``max_iterations`` (shaft at rest, not affine, or the patterns cycle), and the
        caller shoots instead.
    """
    from cosim.engines.averaged import held_slow_rhs

    x = x.astype(float).copy()
    form = None
    for k in range(max_iterations):
        mode = shaft_mode(x[cs.shaft_index])
        if mode == 0:  # held: no moving equilibrium to solve for
            return None
        held = held_slow_rhs(cs, x, dict(inputs), mode)
        if held is None:
            return None
        L, l0, Q, slow, af = held
        pos = [int(np.flatnonzero(slow == j)[0]) for j in solved]
        y = x[slow]
        ns = len(y)
        f = L @ y + l0 + Q @ np.outer(y, y).ravel()
        Q3 = Q.reshape(ns, ns, ns)
        J = L + (Q3 + Q3.transpose(0, 2, 1)) @ y
        try:
            step = np.linalg.solve(J[np.ix_(pos, pos)], -f[pos])
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        small = np.max(np.abs(step) / np.maximum(np.abs(y[pos]), floor)) <= 1e-12
        if small and af is form:
            return x, k  # the held patterns are the settled ones and f = 0 there
        form = af
        x[np.asarray(solved)] = y[pos] + step
    return None


def averaged_monodromy(
    cs: CompiledSystem, result: Result, inputs: Mapping[str, float], solved: list[int]
) -> np.ndarray | None:
    """Exact ``∂X(T)/∂X(0)`` of an averaged run (``solved`` rows and columns), or ``None``.

    Where the run held one set of patterns throughout (no diode or direction event),
    its slow dynamics are ``dy/dt = L y + l0 + Q (y ⊗ y)``; with ``Q = 0`` (affine
    mechanics) the transition is ``exp(L T)``. ``None`` otherwise (the caller then
    differences).
    """
    from cosim.engines.averaged import held_slow_rhs

    st = result.stats
    if st.get("diode_events", 1) or st.get("direction_events", 1):
        return None
    x0 = np.array([result[n][0] for n in cs.state_names], dtype=float)
    mode = shaft_mode(x0[cs.shaft_index])
    if mode == 0:
        return None
    held = held_slow_rhs(cs, x0, dict(inputs), mode)
    if held is None or np.any(held[2]):
        return None
    L, _, _, slow, _ = held
    pos = [int(np.flatnonzero(slow == j)[0]) for j in solved]
    span = float(result.t[-1] - result.t[0])
    # The solved states depend on no other slow state (the others are cyclic), so their
    # block propagates alone.
    return _expm(L[np.ix_(pos, pos)] * span)


def _damped_step(phi, x, solved, step, residual, scale):
    """``x + λ step`` with λ halved until the scaled residual falls.

    Returns ``(x, Φ(x), its run, ok)``; ``ok`` is False when no halving (up to
    `_MAX_HALVINGS`) lowered the residual (the last one is returned).
    """
    lam = 1.0
    for _ in range(_MAX_HALVINGS + 1):
        xn = x.copy()
        xn[solved] += lam * step
        fxn, resn = phi(xn)
        rn = float(np.max(np.abs(fxn[solved] - xn[solved]) / scale(xn)))
        if rn < residual:
            return xn, fxn, resn, True
        lam *= 0.5
    return xn, fxn, resn, False
