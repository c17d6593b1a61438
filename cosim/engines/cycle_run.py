"""One cycle-fidelity run: the averaged engine's slow integrator reading the cycle tables.

The averaged engine integrates the slow states (mechanics, capacitor voltages) and the
ledger's energy integrals, with the shaft's stick/slip as events and the integration
split at every command change. Its circuit averages come from a model with an
``average(X, inputs, direction, t)`` method; here that model is the `CycleModel` (exact
cycle averages of the switched circuit) instead of the L → 0 pattern average. Nothing
else differs, so the two fast fidelities differ only where the physics does.
"""

from __future__ import annotations

import time as _time

import numpy as np

from cosim.engines.averaged import _AveragedRun
from cosim.engines.cycle import CycleModel, error_estimate

__all__ = ["CycleRun"]


class CycleRun(_AveragedRun):
    """`_AveragedRun` with the cycle tables as its circuit average (no held patterns)."""

    def __init__(self, run, model: CycleModel) -> None:
        super().__init__(run, hold_diodes=False, exact=False)
        self.model = model  # type: ignore[assignment]
        self._memo: dict = {}

    def result(self, t_wall: float):
        """The run's `Result` (``fidelity == "cycle"``) with its error estimate."""
        from cosim.result import build_result

        cs, model = self.cs, self.model
        T, X, Z, P, ripple, energy = self._samples()
        stats = {
            "wall_time": 0.0,
            "rhs_calls": self.nfev,
            "direction_events": self.n_events,
            "tables": {
                ("+" if s > 0 else "-"): {**tab.stats, "error": tab.error}
                for s, tab in model.tables.items()
            },
        }
        run = self.run
        result = build_result(
            run.system, "cycle", T, X, Z, P, energy, run.schedule, stats, cycle=None, events=None
        )
        result.data.put("cycle.ripple", ripple)
        result.signals["cycle.ripple"] = "N·m·s"
        stats.update(error_estimate(model, result, run.schedule))
        stats["wall_time"] = _time.perf_counter() - t_wall
        return result

    def _samples(self):
        """Output arrays ``(T, X, Z, P, ripple, energy integrals)`` of the pieces."""
        model, cs = self.model, self.cs
        slow, nslow = self.slow, self.nslow
        L = model.layout
        T = np.concatenate([p[0] for p in self.pieces])
        Y = np.vstack([p[1] for p in self.pieces])
        X = np.repeat(self.X0[None, :], len(T), axis=0)
        X[:, slow] = Y[:, :nslow]
        cols = np.empty((len(T), L["ripple"].stop))
        r = 0
        for t, _y, _form, inputs in self.pieces:
            for k in range(len(t)):
                sign = 1 if X[r + k, cs.shaft_index] >= 0 else -1
                cols[r + k] = model.columns(X[r + k], float(inputs["u"]), sign)
            r += len(t)
        fast = model.fast
        X[:, fast] = cols[:, L["X"]][:, fast]
        return T, X, cols[:, L["z"]], cols[:, L["p"]], cols[:, L["ripple"]][:, 0], Y[:, nslow:]
