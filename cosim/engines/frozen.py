"""The switched circuit at a frozen slow state: the cycle fidelity's source of truth.

Over one PWM period the mechanical states (and a large storage capacitor's voltage)
barely move while the circuit settles within a few armature time constants. Holding
them fixed turns the switched system into a periodic circuit driven by constant
back-EMFs; its periodic steady state gives the exact cycle averages of every current,
voltage, power and loss at that slow state. This module derives that frozen system from
the compiled one — the same tableau, the same guards, the same switched engine — by
zeroing the derivative rows of the slow states; nothing of the circuit is written again.

`frozen_run` runs it for a sequence of commands, each held for enough periods to settle,
and returns the cycle averages of the last period of each, with how far each was from
settled.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from cosim.compiled import CompiledSystem, compile_system
from cosim.engines.run import Run
from cosim.inputs import make_schedule
from cosim.system import System

__all__ = ["FrozenCycles", "frozen_run", "frozen_system", "slow_indices"]

#: Settling target of the fast states: the extrapolated distance of the last period's
#: averages from the periodic steady state, relative to their scale [1].
SETTLE_TOL = 1e-6
#: Periods held per command when the circuit's slowest time constant is unknown.
MIN_PERIODS = 3
#: Most periods held per command (a circuit slower than this is not "fast").
MAX_PERIODS = 2000


def slow_indices(cs: CompiledSystem) -> np.ndarray:
    """Indices of the slow states in ``X``: capacitor voltages, then the mechanism's.

    The same split as the averaged model's (`cosim.engines.averaged.AveragedModel`):
    inductor currents are the fast states, everything else moves slowly.
    """
    cc = cs.circuit
    caps = [j for j, b in enumerate(cc.states) if b.kind == "capacitor"]
    return np.array(caps + list(range(cs.ns, cs.n)), dtype=int)


class _FrozenCircuit:
    """A compiled circuit whose capacitor voltages do not move (rows of ``Ae`` zero)."""

    def __init__(self, cc, frozen: list[int]) -> None:
        self._cc, self._frozen = cc, frozen
        self._cache: dict = {}

    def __getattr__(self, name):
        return getattr(self._cc, name)

    def configuration(self, key):
        cfg = self._cache.get(key)
        if cfg is None:
            base = self._cc.configuration(key)
            Ae, be = base.Ae.copy(), base.be.copy()
            Ae[self._frozen], be[self._frozen] = 0.0, 0.0
            cfg = self._cache[key] = dataclasses.replace(base, Ae=Ae, be=be)
        return cfg

    @property
    def cache_size(self) -> int:
        return len(self._cache)


def _frozen_compiled(cs: CompiledSystem) -> CompiledSystem:
    """``cs`` with every slow state's derivative zero (a shallow copy; tables shared)."""
    fz = copy.copy(cs)
    # The kernel's forms kept on the system (`switched_kernel._shared_tables`) are of the live
    # mechanics: the frozen copy must not share them.
    fz.__dict__.pop("_kernel_forms", None)
    nm, nc = cs.nm, len(cs.couplings)
    zero = (np.zeros((nm, nm)), np.zeros((nm, nc)), np.zeros(nm))
    fz.mech_linear = lambda u, d: zero
    fz.mech_rhs = lambda xm, i, u, d: np.zeros(nm)
    fz.mech_affine = True
    fz.nonlinear_states = []
    # A frozen mechanism does no work: its ledger rows are zero (only the circuit's are
    # read), whatever its own power expressions (nonlinear ones have no quadratic form).
    npw = len(cs.mech_power_names)
    fz.mech_power_quadratics = lambda u, d: [(np.zeros((nm, nm)), np.zeros(nm), 0.0)] * npw
    fz.mech_powers = lambda xm, u, d: np.zeros(npw)
    fz.mech_energies = lambda xm, u, d: np.zeros(len(cs.mech_stored))
    caps = [j for j, b in enumerate(cs.circuit.states) if b.kind == "capacitor"]
    if caps:
        fz.circuit = _FrozenCircuit(cs.circuit, caps)
    return fz


def frozen_system(system: System) -> System:
    """``system`` with continuous duties and frozen slow states, for `frozen_run`.

    The duty resolution is left out: the cycle tables are smooth in the command, and the
    modulator's rounding is applied where they are read (`cosim.engines.cycle`).
    """
    pwm = dataclasses.replace(system.pwm, resolution_bits=None)
    fs = dataclasses.replace(system, pwm=pwm)
    # The compiled tables do not depend on the carrier: the system's own serve.
    fz = _frozen_compiled(compile_system(system))
    fz.system = fs
    object.__setattr__(fs, "_compiled", fz)
    return fs


@dataclass
class FrozenCycles:
    """Cycle averages of the frozen circuit, one row per command.

    Attributes
    ----------
    X : numpy.ndarray
        ``(k, n)`` mean state over the last period [SI].
    z : numpy.ndarray
        ``(k, nv + nb)`` mean tableau solution (node voltages [V], branch currents [A]).
    p : numpy.ndarray
        ``(k, nb)`` mean power absorbed by every branch [W].
    x_start : numpy.ndarray
        ``(k, n)`` state at the start of the last period [SI] (a warm start).
    ripple : numpy.ndarray
        ``(k,)`` peak-to-peak of ``∫(τ − τ̄) dt`` over the last period, ``τ`` the motors'
        total shaft torque [N·m·s]: divided by the shaft inertia, the speed ripple the
        frozen model leaves out.
    ripple_rege : numpy.ndarray
        ``(k,)`` the same of the regenerated power [J]: how far the regenerated energy
        at an instant inside a period departs from the mean rate's.
    unsettled : numpy.ndarray
        ``(k,)`` extrapolated distance of the last period's averages from the periodic
        steady state, relative to their scale [1].
    """

    X: np.ndarray
    z: np.ndarray
    p: np.ndarray
    x_start: np.ndarray
    ripple: np.ndarray
    ripple_rege: np.ndarray
    unsettled: np.ndarray


def frozen_run(
    fs: System,
    slow_values: np.ndarray,
    us: np.ndarray,
    *,
    periods: int,
    x_start: np.ndarray | None = None,
    inputs: dict[str, float] | None = None,
) -> FrozenCycles:
    """Hold each command of ``us`` for ``periods`` PWM periods at the frozen slow state.

    Parameters
    ----------
    fs : System
        A `frozen_system`.
    slow_values : numpy.ndarray
        Values of the slow states (`slow_indices` order) [SI].
    us : numpy.ndarray
        Commands in [0, 1], run one after the other (each starts where the last ended).
    periods : int
        Periods per command (>= 2).
    x_start : numpy.ndarray, optional
        Full initial state [SI] (default: the model's, with ``slow_values``).
    inputs : dict, optional
        Constant mechanism inputs by name (they do not reach the circuit).
    """
    from cosim.engines.switched import simulate_switched

    cs = compile_system(fs)
    T = fs.pwm.period
    k = len(us)
    span = (0.0, k * periods * T)
    sched = make_schedule(fs, span, u=list(us), inputs=inputs, control_rate=1.0 / (periods * T))
    x0 = cs.x0.astype(float).copy() if x_start is None else np.array(x_start, dtype=float)
    x0[slow_indices(cs)] = slow_values
    res = simulate_switched(Run(fs, cs, sched, span, x0))
    CX, CZ, CE = res.extra["cycle_means"]
    nb = cs.circuit.nb
    last = np.arange(1, k + 1) * periods - 1
    prev = last - 1
    fast = _fast_indices(cs)
    # Plain iteration contracts by rho per period; the last change times rho/(1-rho)
    # bounds the distance left (rho from the last two changes).
    d1 = np.abs(CX[last][:, fast] - CX[prev][:, fast]).max(axis=1, initial=0.0)
    d2 = np.abs(CX[prev][:, fast] - CX[prev - 1][:, fast]).max(axis=1, initial=0.0)
    rho = np.clip(np.where(d2 > 0, d1 / np.where(d2 > 0, d2, 1.0), 0.0), 0.0, 0.999)
    scale = np.abs(CX[last][:, fast]).max(axis=1, initial=0.0) + 1e-12
    # Changes at the rounding level are settled, whatever their ratio.
    noise = d1 <= 1e-13 * scale
    unsettled = np.where(
        noise, 0.0, d1 * rho / (1.0 - rho) / scale + np.where(rho >= 0.999, np.inf, 0.0)
    )
    starts = res.cycle["t"]
    return FrozenCycles(
        X=CX[last],
        z=CZ[last],
        p=CE[last][:, :nb],
        x_start=_period_starts(res, starts[last]),
        ripple=_ripples(res.t, _torque(res, cs), starts, last, T),
        ripple_rege=_ripples(res.t, np.asarray(res["p_rege"]), starts, last, T),
        unsettled=unsettled,
    )


def _fast_indices(cs: CompiledSystem) -> np.ndarray:
    slow = set(slow_indices(cs).tolist())
    return np.array([j for j in range(cs.n) if j not in slow], dtype=int)


def _period_starts(res, t_starts: np.ndarray) -> np.ndarray:
    """States at the given period starts (output rows fall on every PWM edge)."""
    t = res.t
    idx = np.clip(np.searchsorted(t, t_starts - 1e-15 * np.maximum(1.0, t_starts)), 0, len(t) - 1)
    return np.column_stack([res[n][idx] for n in res.state_names])


def _torque(res, cs: CompiledSystem) -> np.ndarray:
    """The motors' total shaft torque at every output row [N·m]."""
    return np.asarray(
        sum(c.torque_per_amp * res[cs.state_names[c.state_index]] for c in cs.couplings)
    )


def _ripples(t: np.ndarray, y: np.ndarray, starts, last, T) -> np.ndarray:
    """Peak-to-peak of ``∫(y − ȳ) dt`` over each listed period [y's unit · s]."""
    out = np.zeros(len(last))
    lo = np.searchsorted(t, starts[last] - 1e-12 * T)
    hi = np.searchsorted(t, starts[last] + T * (1 + 1e-12), side="right")
    for r in range(len(last)):
        tt, yy = t[lo[r] : hi[r]], y[lo[r] : hi[r]]
        if len(tt) < 2:
            continue
        q = np.concatenate([[0.0], np.cumsum(0.5 * (yy[1:] + yy[:-1]) * np.diff(tt))])
        q -= (q[-1] / (tt[-1] - tt[0])) * (tt - tt[0])
        out[r] = float(q.max() - q.min())
    return out
