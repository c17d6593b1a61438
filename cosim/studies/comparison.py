"""The fast models against the switched circuit: three fidelities on identical inputs.

`compare` runs `cosim.simulate` three times — the PWM-resolved circuit, the paper's
duty-cycle averaged (L → 0) model and the cycle model (the slow states driven by the
switched circuit's exact cycle averages) — from the same initial state with the same
commands, and reports for every quantity each value and each fast model's relative
error ``(fast − switched) / |switched|`` (``relative_error`` for the averaged model,
``relative_error_cycle`` for the cycle model):

- cycle-average quantities over a final window of whole PWM periods: effective damping
  ``d = −⟨τ_damper⟩ / ⟨ω⟩`` [N·m·s/rad], regenerated power ``P_rege`` [W], mean shaft
  speed [rad/s] and damper current [A];
- whole-run energies from the two ledgers: ``E``, ``E_rege``, ``E_net`` [J], ``η`` [1]
  and the losses by kind (winding, channel, body diode, avalanche, friction, ...) [J];
- waveform quantities: damper current ripple (mean peak-to-peak per PWM period) [A],
  peak damper current [A] and peak switch voltage [V] (the averaged model has no ripple,
  and its peaks are those of cycle averages);
- the link trajectory: RMS and maximum error of every mechanical state (``q`` and
  ``q̇``; for the test rig the shaft angle and speed) of the averaged run against the
  switched one, interpolated onto the switched samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import ParameterError
from cosim.parameters import check_value
from cosim.result import Result
from cosim.system import System

__all__ = ["Comparison", "compare", "compare_results", "relative_error", "ERROR_DEFINITION"]

#: How every ``relative_error`` of a comparison is defined (printed beside the numbers).
ERROR_DEFINITION = (
    "relative_error = (averaged − switched)/|switched|, "
    "relative_error_cycle = (cycle − switched)/|switched| of each quantity"
)


def relative_error(value: float, reference: float, floor: float = 0.0) -> float:
    """``(value − reference) / |reference|`` [1].

    0 when both are within ``floor`` of 0 (numerical zeros, in their unit); ±inf when
    only the reference is; NaN if either is NaN.
    """
    if math.isnan(value) or math.isnan(reference):
        return math.nan
    if abs(reference) <= floor and abs(value) <= floor:
        return 0.0
    if reference == 0.0:
        return 0.0 if value == 0.0 else math.copysign(math.inf, value)
    return (value - reference) / abs(reference)


def _ripple(result: Result, name: str, ta: float, tb: float) -> float:
    """Mean peak-to-peak of a signal per PWM period within ``[ta, tb]`` [its unit].

    Samples are the segment ends (edges and commutations), where a first-order
    current takes its extremes; cycle-free (averaged) results have no ripple.
    """
    if result.cycle is None:
        return 0.0
    t, y = result.t, result[name]
    starts = result.cycle["t"]
    ends = np.append(starts[1:], t[-1])
    spans = []
    eps = 1e-12 * max(1.0, abs(tb))
    for a, b in zip(starts, ends, strict=True):
        if a < ta - eps or b > tb + eps:
            continue
        sel = (t >= a) & (t <= b)
        if np.count_nonzero(sel) >= 2:
            spans.append(float(np.ptp(y[sel])))
    return float(np.mean(spans)) if spans else 0.0


def _rms_error(t_ref: np.ndarray, y_ref: np.ndarray, t: np.ndarray, y: np.ndarray):
    """RMS (time-weighted) and max of ``y(t_ref) − y_ref``, and the RMS of ``y_ref``."""
    err = np.interp(t_ref, t, y) - y_ref
    span = t_ref[-1] - t_ref[0]
    if span <= 0:
        return float(abs(err[-1])), float(abs(err[-1])), float(abs(y_ref[-1]))
    rms = math.sqrt(float(np.trapezoid(err**2, t_ref)) / span)
    ref = math.sqrt(float(np.trapezoid(y_ref**2, t_ref)) / span)
    return rms, float(np.max(np.abs(err))), ref


@dataclass
class Comparison:
    """The averaged model against the switched circuit for one system, command and f_pwm.

    Attributes
    ----------
    system : str
        System name.
    f_pwm : float
        PWM frequency [Hz].
    window : tuple of float
        ``(t_a, t_end)`` [s]: whole PWM periods over which cycle-average quantities
        are taken.
    quantities : dict
        name -> ``{"unit", "switched", "averaged", "relative_error"}``, with
        ``"cycle"`` and ``"relative_error_cycle"`` where a cycle run was compared.
    trajectory : dict
        mechanical state -> ``{"unit", "rms_error", "max_error", "rms_switched",
        "relative_rms_error"}`` (averaged), with ``"cycle": {...}`` the same for the
        cycle run.
    switched, averaged : Result
        The two runs.
    cycle : Result or None
        The cycle run (its ``stats["error_estimate"]`` and ``trusted`` say how far the
        cycle model trusts itself).
    """

    system: str
    f_pwm: float
    window: tuple[float, float]
    quantities: dict[str, dict[str, Any]]
    trajectory: dict[str, dict[str, Any]]
    switched: Result
    averaged: Result
    info: dict[str, Any] = field(default_factory=dict)
    cycle: Result | None = None

    def relative_errors(self, fidelity: str = "averaged") -> dict[str, float]:
        """Quantity -> the relative error of ``fidelity`` ("averaged" or "cycle") [1]."""
        key = "relative_error" if fidelity == "averaged" else f"relative_error_{fidelity}"
        return {k: v[key] for k, v in self.quantities.items() if key in v}

    def table(self):
        """The quantities as a pandas DataFrame (index: quantity)."""
        import pandas as pd

        df = pd.DataFrame.from_dict(self.quantities, orient="index")
        df.index.name = "quantity"
        cols = ["unit", "switched", "averaged", "relative_error"]
        if self.cycle is not None:
            cols[3:3] = ["cycle"]
            cols.append("relative_error_cycle")
        return df[cols]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON (SI units)."""
        return {
            "system": self.system,
            "f_pwm": float(self.f_pwm),
            "window": [float(self.window[0]), float(self.window[1])],
            "quantities": self.quantities,
            "trajectory": self.trajectory,
            **self.info,
            **({"cycle": _cycle_info(self.cycle)} if self.cycle is not None else {}),
        }

    def over_threshold(self, threshold: float = 0.05, fidelity: str = "averaged") -> dict:
        """Quantities whose relative error (of ``fidelity``) exceeds ``threshold`` [1]."""
        errors = self.relative_errors(fidelity)
        return {k: e for k, e in errors.items() if not (abs(e) <= threshold)}

    def plot(self, path: str | Path | None = None):
        """Switched waveforms (current, torque, speed) over the averaged ones.

        Thin lines: the switched run; steps: its per-period cycle averages; dashed:
        the averaged model. Returns the figure; saved if ``path`` is given.
        """
        import matplotlib

        if path is not None:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        sw, av = self.switched, self.averaged
        ex = sw.extra
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7.0, 6.4))
        for ax, key in zip(axes, ("damper_current", "damper_torque", "speed"), strict=True):
            name = ex[key]
            ax.plot(sw.t, sw[name], lw=0.6, color="0.55", label="switched")
            if sw.cycle is not None and name in sw.cycle:
                ct = np.append(sw.cycle["t"], sw.t[-1])
                cv = np.append(sw.cycle[name], sw.cycle[name][-1])
                ax.step(ct, cv, where="post", lw=1.2, color="C0", label="switched, cycle average")
            ax.plot(av.t, av[name], "--", lw=1.2, color="C3", label="averaged (L → 0)")
            if self.cycle is not None:
                cy = self.cycle
                ax.plot(cy.t, cy[name], ":", lw=1.6, color="C1", label="cycle (exact averages)")
            ax.set_ylabel(f"{name} [{sw.signals.get(name, '')}]")
        axes[0].axvspan(*self.window, color="C2", alpha=0.08, lw=0)
        axes[0].legend(fontsize=7, loc="best")
        axes[0].set_title(f"{self.system} at f_pwm = {self.f_pwm:g} Hz")
        axes[-1].set_xlabel("t [s]")
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=120)
            plt.close(fig)
        return fig


def _quantity(unit: str, sw: float, av: float, floor: float = 0.0, cy=None) -> dict[str, Any]:
    q = {
        "unit": unit,
        "switched": float(sw),
        "averaged": float(av),
        "relative_error": relative_error(float(av), float(sw), floor),
    }
    if cy is not None:
        q["cycle"] = float(cy)
        q["relative_error_cycle"] = relative_error(float(cy), float(sw), floor)
    return q


def _cycle_info(cycle: Result) -> dict[str, Any]:
    """The cycle run's own error estimate and whether it trusts itself."""
    st = cycle.stats
    return {
        "error_estimate": st.get("error_estimate"),
        "error_parts": st.get("error_parts"),
        "trusted": st.get("trusted"),
    }


def _averaging_window(switched: Result, window: float, period: float) -> tuple[float, float]:
    """The last ``window`` of the run in whole PWM periods, on the switched run's boundaries."""
    t0, t_last = float(switched.t[0]), float(switched.t[-1])
    # The window is whole PWM periods: it ends at the last complete period.
    t1 = t_last
    if switched.cycle is not None:
        starts = switched.cycle["t"]
        ends = np.append(starts[1:], t_last)
        full = ends - starts >= period * (1 - 1e-9)
        if np.any(full):
            t1 = float(ends[full][-1])
    n_periods = max(1, math.ceil(window * (t1 - t0) / period - 1e-9))
    ta = max(t0, t1 - n_periods * period)
    if switched.cycle is not None:
        # Start the window on a period boundary of the switched run.
        starts = switched.cycle["t"]
        ta = float(
            starts[min(np.searchsorted(starts, ta - 1e-12 * max(1.0, abs(ta))), len(starts) - 1)]
        )
    return ta, t1


def _quantities(
    switched: Result, averaged: Result, ta: float, t1: float, cycle: Result | None = None
) -> dict[str, dict[str, Any]]:
    """The compared quantities: window means, ledger terms, ripple, peaks, losses."""
    ex = switched.extra
    runs = {"sw": switched, "av": averaged, **({"cy": cycle} if cycle is not None else {})}
    means = {}
    for tag, res in runs.items():
        w = res.mean(ex["speed"], ta, t1)
        tau = res.mean(ex["damper_torque"], ta, t1)
        means[tag] = {
            "speed": w,
            "damper_current": res.mean(ex["damper_current"], ta, t1),
            "damping": -tau / w if w != 0 else 0.0,
            "p_rege": res.mean(ex["p_rege"], ta, t1),
        }

    def q3(unit, fn, floor=0.0):
        vals = {tag: fn(res) for tag, res in runs.items()}
        return _quantity(unit, vals["sw"], vals["av"], floor, vals.get("cy"))

    units = {"damping": "N·m·s/rad", "p_rege": "W", "speed": "rad/s", "damper_current": "A"}
    q: dict[str, dict[str, Any]] = {}
    for k, unit in units.items():
        q[k] = q3(unit, lambda res, k=k: means[next(t for t, r in runs.items() if r is res)][k])
    for k in ("E", "E_rege", "E_net"):
        q[k] = q3("J", lambda res, k=k: getattr(res.ledger, k))
    q["eta"] = q3("1", lambda res: res.ledger.eta)
    name_i = ex["damper_current"]
    q["current_ripple"] = q3("A", lambda res: _ripple(res, name_i, ta, t1))
    q["peak_current"] = q3("A", lambda res: np.max(np.abs(res[name_i])))
    switch_v = [n for n in switched.data if n.endswith(".channel.v")]
    if switch_v:
        q["peak_voltage"] = q3(
            "V", lambda res: max(float(np.max(np.abs(res[n]))) for n in switch_v)
        )
    losses = {tag: res.ledger.losses_by_kind() for tag, res in runs.items()}
    ls = switched.ledger
    # Losses below 1e-9 of the energy turned over are rounding (an ideal gearhead's).
    e_floor = 1e-9 * max(
        abs(ls.E), abs(averaged.ledger.E), sum(abs(v) for v in losses["sw"].values())
    )
    for kind in sorted(set().union(*losses.values())):
        q[f"loss.{kind}"] = q3(
            "J",
            lambda res, kind=kind: losses[next(t for t, r in runs.items() if r is res)].get(
                kind, 0.0
            ),
            e_floor,
        )
    return q


def _trajectory_errors(
    switched: Result,
    averaged: Result,
    mechanical_states: Sequence[str] | None,
    cycle: Result | None = None,
) -> dict[str, dict[str, Any]]:
    """RMS and largest differences of the link trajectory (default: non-electrical states)."""
    traj = {}
    if mechanical_states is None:
        mechanical_states = [
            n for n in switched.state_names if switched.signals.get(n) not in ("A", "V")
        ]
    for n in mechanical_states:
        traj[n] = {"unit": switched.signals.get(n, ""), **_state_error(switched, averaged, n)}
        if cycle is not None:
            traj[n]["cycle"] = _state_error(switched, cycle, n)
    return traj


def _state_error(switched: Result, other: Result, n: str) -> dict[str, float]:
    rms, mx, ref = _rms_error(switched.t, switched[n], other.t, other[n])
    return {
        "rms_error": rms,
        "max_error": mx,
        "rms_switched": ref,
        "relative_rms_error": rms / ref if ref > 0 else (0.0 if rms == 0 else math.inf),
    }


def compare_results(
    switched: Result,
    averaged: Result,
    cycle: Result | None = None,
    *,
    window: float = 0.2,
    period: float | None = None,
    mechanical_states: Sequence[str] | None = None,
) -> Comparison:
    """Compare two runs of one system (switched first) on their common time span.

    Parameters
    ----------
    switched, averaged : Result
        Runs of the same system from the same initial state and inputs.
    cycle : Result, optional
        The cycle run of the same inputs: a third column.
    window : float
        Fraction of the run, rounded up to whole PWM periods, over which cycle-average
        quantities are taken [1], in (0, 1].
    period : float, optional
        PWM period [s] (default: from the switched run's cycle starts).
    mechanical_states : sequence of str, optional
        States of the link trajectory (default: the states not in A or V).
    """
    window = check_value("window", window, 0.0, 1.0, lower_open=True)
    if switched.system != averaged.system:
        raise ParameterError(
            f"averaged.system = {averaged.system!r} differs from switched.system = "
            f"{switched.system!r}; accepted: runs of one system"
        )
    t0, t_last = float(switched.t[0]), float(switched.t[-1])
    if period is None:
        ct = switched.cycle["t"] if switched.cycle is not None else np.array([t0])
        period = float(ct[1] - ct[0]) if len(ct) > 1 else t_last - t0
    ta, t1 = _averaging_window(switched, window, period)
    q = _quantities(switched, averaged, ta, t1, cycle)
    traj = _trajectory_errors(switched, averaged, mechanical_states, cycle)
    ls, la = switched.ledger, averaged.ledger
    f_pwm = switched.parameters.get("pwm.frequency", 1.0 / period)
    info = {
        "t_span": [t0, t_last],
        "ledger_residual": {"switched": ls.residual, "averaged": la.residual},
        "events": switched.events.summary() if switched.events else {},
        "wall_time": {
            "switched": switched.stats.get("wall_time"),
            "averaged": averaged.stats.get("wall_time"),
            **({"cycle": cycle.stats.get("wall_time")} if cycle is not None else {}),
        },
    }
    return Comparison(
        system=switched.system,
        f_pwm=float(f_pwm),
        window=(ta, t1),
        quantities=q,
        trajectory=traj,
        switched=switched,
        averaged=averaged,
        info=info,
        cycle=cycle,
    )


def compare(
    system: System | Result,
    averaged: Result | None = None,
    *,
    f_pwm: float | Sequence[float] | None = None,
    u: Any = None,
    t_span: tuple[float, float] = (0.0, 0.02),
    inputs: Mapping[str, Any] | None = None,
    initial_state: Mapping[str, float] | None = None,
    window: float = 0.2,
    rtol: float | None = None,
    atol: float | None = None,
    cycle: bool = True,
) -> Comparison | list[Comparison]:
    """Run a system switched, averaged and cycle on identical inputs; compare them.

    Parameters
    ----------
    system : System or Result
        The system; or a switched `Result`, compared with ``averaged`` as they are.
    averaged : Result, optional
        The averaged run, when ``system`` is a switched `Result`.
    f_pwm : float or sequence of float, optional
        PWM frequency [Hz] (default: the system's); a sequence gives one comparison
        per frequency, as a list.
    u : float, sequence or callable, optional
        Damper command in [0, 1] (default: the system's), as for `simulate`.
    t_span : tuple of float
        ``(t0, t_end)`` [s].
    inputs : mapping, optional
        Mechanism inputs by name, as for `simulate`.
    initial_state : mapping, optional
        Initial values by state name [SI], the same for both runs.
    window : float
        Final fraction of the run (rounded up to whole PWM periods) for the cycle-average
        quantities [1].
    rtol, atol : float, optional
        Integrator tolerances.
    cycle : bool
        Run the cycle fidelity too (a third column).

    Returns
    -------
    Comparison or list of Comparison
    """
    from cosim.compiled import compile_system
    from cosim.simulation import simulate

    if isinstance(system, Result):
        if averaged is None or not isinstance(averaged, Result):
            raise ParameterError(
                "averaged = None: comparing a switched Result needs the averaged Result too"
            )
        return compare_results(system, averaged, window=window)
    if averaged is not None:
        raise ParameterError(
            "averaged is given with a System; accepted: a System alone or two Results"
        )
    many = f_pwm is not None and not np.isscalar(f_pwm)
    freqs = list(f_pwm) if many else [f_pwm]  # type: ignore[arg-type]
    if many and not freqs:
        raise ParameterError("f_pwm = [] is empty; accepted: one or more values in (0, inf) Hz")
    out = []
    for f in freqs:
        sys_f = system
        if f is not None:
            f = check_value("f_pwm", f, 0.0, math.inf, lower_open=True, upper_open=True, unit="Hz")
            sys_f = system.with_parameters({"pwm.frequency": f})
        kw = dict(
            u=u, inputs=inputs, t_span=t_span, initial_state=initial_state, rtol=rtol, atol=atol
        )
        sw = simulate(sys_f, fidelity="switched", **kw)
        av = simulate(sys_f, fidelity="averaged", **kw)
        cy = None
        if cycle:
            cy = simulate(sys_f, fidelity="cycle", **{**kw, "rtol": None, "atol": None})
        cs = compile_system(sys_f)
        mech = cs.state_names[cs.ns :]
        out.append(
            compare_results(
                sw, av, cy, window=window, period=sys_f.pwm.period, mechanical_states=mech
            )
        )
    return out if many else out[0]
