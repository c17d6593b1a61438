"""Results of a run: named signals with units, cycle averages, events, ledger, stats."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.ledger import account, delivered_branches, kind_of_role

__all__ = [
    "Result",
    "Ledger",
    "EventLog",
    "Signals",
    "CircuitSamples",
    "build_result",
    "finite",
    "window_marks",
]


def finite(x: Any) -> Any:
    """JSON-safe copy: non-finite floats become None, NumPy scalars plain floats."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, float | np.floating):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


class Signals(Mapping):
    """Signals by name, each computed from the sampled states on first access.

    Long switched runs hold many rows (20 per PWM period); every branch current,
    voltage and power of every row would be most of the memory and time of a run, so
    they are derived only when asked for, then kept. Pickles as a plain dict.
    """

    def __init__(self) -> None:
        self._values: dict[str, np.ndarray] = {}
        self._makers: dict[str, Callable[[], np.ndarray]] = {}
        self._order: list[str] = []

    def put(self, name: str, value: np.ndarray) -> None:
        """Add a computed signal."""
        if name not in self._values and name not in self._makers:
            self._order.append(name)
        self._values[name] = value

    def lazy(self, name: str, maker: Callable[[], np.ndarray]) -> None:
        """Add a signal computed by ``maker()`` when first read."""
        if name not in self._values and name not in self._makers:
            self._order.append(name)
        self._makers[name] = maker

    def __getitem__(self, name: str) -> np.ndarray:
        v = self._values.get(name)
        if v is None:
            maker = self._makers.pop(name)  # KeyError for an unknown name
            v = self._values[name] = maker()
        return v

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._values or name in self._makers

    def __reduce__(self):
        return (dict, (dict(self.items()),))


class CircuitSamples:
    """Circuit signals of sampled states, from the configuration in force at each row.

    Every branch current and voltage is an affine form of the state within one
    configuration and every branch power a product of two, so a signal costs one
    matrix-vector product per configuration met over all rows at once.

    Parameters
    ----------
    X : numpy.ndarray
        ``(rows, n)`` sampled states [SI].
    codes : numpy.ndarray
        Configuration index of each row.
    configurations : list
        `cosim.circuit.Configuration` of each index.
    circuit : cosim.circuit.CompiledCircuit
        Their circuit (``nv``, ``inc``).
    """

    def __init__(self, X: np.ndarray, codes: np.ndarray, configurations: list, circuit) -> None:
        self.X, self.cc = X, circuit
        self.cfgs = configurations
        self.codes = codes

    @functools.cached_property
    def groups(self) -> list[tuple[int, np.ndarray]]:
        """``(configuration index, its rows in increasing order)`` of every index met.

        Sorted when the first signal is read, not when the run ends: a run whose circuit
        signals are never read never pays for it.
        """
        codes = np.asarray(self.codes)
        counts = np.bincount(codes, minlength=len(self.cfgs))
        # Stable sort of a narrow integer type is a radix sort: linear in the rows.
        narrow = codes.astype(np.uint16) if len(counts) <= 1 << 16 else codes
        order = np.argsort(narrow, kind="stable")
        bounds = np.concatenate([[0], np.cumsum(counts)])
        return [(int(c), order[bounds[c] : bounds[c + 1]]) for c in np.flatnonzero(counts)]

    def _affine(self, rows: Callable) -> np.ndarray:
        out = np.empty(len(self.X))
        for code, idx in self.groups:
            g, h = rows(self.cfgs[code])
            out[idx] = self.X[idx] @ g + h
        return out

    def current(self, k: int) -> np.ndarray:
        """Current of branch ``k`` [A]."""
        j = self.cc.nv + k
        return self._affine(lambda cfg: (cfg.G[j], cfg.h[j]))

    def voltage(self, k: int) -> np.ndarray:
        """Voltage across branch ``k`` from the node voltages [V]."""
        nv, inc = self.cc.nv, self.cc.inc[k]
        if not nv:
            return np.zeros(len(self.X))
        return self._affine(lambda cfg: (inc @ cfg.G[:nv], inc @ cfg.h[:nv]))

    def conducting(self, s: int) -> np.ndarray:
        """1 where the ``s``-th switchable branch (``switch_index`` order) conducts, else 0."""
        out = np.empty(len(self.X))
        for code, idx in self.groups:
            out[idx] = float(self.cfgs[code].key[s])
        return out

    def power(self, k: int) -> np.ndarray:
        """Power absorbed by branch ``k`` [W]."""
        j = self.cc.nv + k
        out = np.empty(len(self.X))
        for code, idx in self.groups:
            cfg = self.cfgs[code]
            Xi = self.X[idx]
            v = Xi @ (cfg.v_rows[k] @ cfg.G) + cfg.v_rows[k] @ cfg.h
            out[idx] = v * (Xi @ cfg.G[j] + cfg.h[j])
        return out


class _DenseCircuit:
    """`CircuitSamples` of signals already computed: ``Z`` rows and branch powers ``P``."""

    def __init__(self, Z: np.ndarray, P: np.ndarray, circuit) -> None:
        self.Z, self.P, self.cc = Z, P, circuit

    def current(self, k: int) -> np.ndarray:
        return self.Z[:, self.cc.nv + k]

    def voltage(self, k: int) -> np.ndarray:
        nv = self.cc.nv
        return self.cc.inc[k] @ self.Z[:, :nv].T if nv else np.zeros(len(self.Z))

    def power(self, k: int) -> np.ndarray:
        return self.P[:, k]


@dataclass
class Ledger:
    """Energy by element and domain over a run [J].

    ``inputs`` are energies entering (supplies, actuator work), ``stored`` the changes of
    stored energy (inductors, capacitors, kinetic), ``dissipated`` the losses and
    ``delivered`` the energy into the load or storage. ``residual`` is
    ``Σ inputs − Σ stored − Σ dissipated − Σ delivered``: zero for exact bookkeeping, so
    it measures the integration error.
    """

    inputs: dict[str, float]
    stored: dict[str, float]
    dissipated: dict[str, float]
    delivered: dict[str, float]
    E: float
    E_rege: float

    @property
    def residual(self) -> float:
        """Energy balance residual [J]."""
        return (
            sum(self.inputs.values())
            - sum(self.stored.values())
            - sum(self.dissipated.values())
            - sum(self.delivered.values())
        )

    @property
    def E_net(self) -> float:
        """Net energy cost ``E − E_rege`` [J]."""
        return self.E - self.E_rege

    @property
    def eta(self) -> float:
        """Regenerated fraction ``E_rege / E`` [1] (NaN-free: 0 when E = 0)."""
        return self.E_rege / self.E if self.E != 0 else 0.0

    def losses_by_kind(self) -> dict[str, float]:
        """Dissipation summed by kind: the `cosim.ledger.LOSS_KINDS` kinds (winding, channel
        with its conduction limit, diode, avalanche), other roles (friction, ...) by role."""
        out: dict[str, float] = {}
        for name, val in self.dissipated.items():
            role = name.rsplit(":", 1)[-1]
            kind = kind_of_role(role) or role
            out[kind] = out.get(kind, 0.0) + val
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for JSON."""
        return {
            "E": self.E,
            "E_rege": self.E_rege,
            "E_net": self.E_net,
            "eta": self.eta,
            "residual": self.residual,
            "inputs": self.inputs,
            "stored": self.stored,
            "dissipated": self.dissipated,
            "delivered": self.delivered,
        }


@dataclass
class EventLog:
    """Commutations and edges of a switched run."""

    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kinds: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, int]:
        """Event counts by kind."""
        return dict(self.counts)


@dataclass
class Result:
    """Time series of one run.

    Index it by signal name (``result["damper.i"]``); ``signals`` maps names to units.
    Unpacks as ``t, y = result`` with ``y`` the state matrix.
    """

    system: str
    fidelity: str
    t: np.ndarray
    data: Mapping[str, np.ndarray]
    signals: dict[str, str]
    ledger: Ledger
    stats: dict[str, Any]
    parameters: dict[str, float]
    cycle: dict[str, np.ndarray] | None = None
    events: EventLog | None = None
    state_names: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[name]
        except KeyError:
            raise KeyError(
                f"no signal {name!r}; available: {', '.join(sorted(self.data))}"
            ) from None

    def __iter__(self):
        yield self.t
        yield np.column_stack([self.data[n] for n in self.state_names])

    def cycle_average(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Per-PWM-period averages ``(period start times [s], values)`` of one signal."""
        if self.cycle is None:
            return self.t, self.data[name]
        return self.cycle["t"], self.cycle[name]

    def mean(self, name: str, t0: float | None = None, t1: float | None = None) -> float:
        """Time-weighted mean of one signal over ``[t0, t1]`` [its unit].

        A switched run's PWM periods that lie wholly inside the window are averaged
        exactly (their cycle averages weighted by their lengths); otherwise, and for
        averaged runs, the samples are integrated by trapezoids (linear in between).

        Parameters
        ----------
        name : str
            Signal name.
        t0, t1 : float, optional
            Window [s] (default: the whole run); ``t1 <= t0`` gives the value at ``t1``.
        """
        t = self.t
        ta = float(t[0]) if t0 is None else float(t0)
        tb = float(t[-1]) if t1 is None else float(t1)
        if self.cycle is not None and name in self.cycle:
            starts = self.cycle["t"]
            ends = np.append(starts[1:], t[-1])
            eps = 1e-12 * max(1.0, abs(tb))
            sel = (starts >= ta - eps) & (ends <= tb + eps)
            if np.any(sel):
                return float(np.average(self.cycle[name][sel], weights=(ends - starts)[sel]))
        return time_mean(t, self[name], ta, tb)

    def steady_state(self, fraction: float = 0.2, tolerance: float = 0.01) -> dict[str, Any]:
        """Means over the last ``fraction`` of the run, and whether the run has settled.

        The means are `Result.mean`'s: weighted by time, over the whole PWM periods in
        the window if switched.

        Parameters
        ----------
        fraction : float
            Length of the averaging window as a fraction of the run, in (0, 1] [1].
        tolerance : float
            Largest accepted drift [1]: the change of the speed, current and torque means
            from the window before the last to the last, relative to the larger of the
            two (floored at 1e-3 of the signal's peak so that a quantity near zero does
            not count as drifting).

        Returns
        -------
        dict
            ``speed`` [rad/s], ``damper_current`` [A], ``damper_torque`` [N·m],
            ``p_rege`` [W], ``damping`` [N·m·s/rad]; ``drift`` [1], the largest relative
            drift (NaN when two windows do not fit in the run: ``fraction > 0.5``), and
            ``settled``, ``drift <= tolerance``. An unsettled result is a transient, not
            the steady state.
        """
        from cosim.parameters import check_value

        fraction = check_value("fraction", fraction, 0.0, 1.0, lower_open=True)
        tolerance = check_value("tolerance", tolerance, 0.0)
        t0, t1 = float(self.t[0]), float(self.t[-1])
        width = fraction * (t1 - t0)
        # The window before the last must lie inside the run to measure a drift.
        two_windows = width > 0 and t1 - 2 * width >= t0 - 1e-12 * max(1.0, abs(t1))
        out: dict[str, Any] = {}
        drifts = []
        for k in ("speed", "damper_current", "damper_torque", "p_rege"):
            if k not in self.extra:
                continue
            name = self.extra[k]
            out[k] = self.mean(name, t1 - width, t1)
            if k != "p_rege" and two_windows:
                prev = self.mean(name, t1 - 2 * width, t1 - width)
                src = self.cycle if self.cycle is not None and name in self.cycle else self.data
                peak = float(np.max(np.abs(np.asarray(src[name], dtype=float))))
                scale = max(abs(out[k]), abs(prev), 1e-3 * peak)
                drifts.append(abs(out[k] - prev) / scale if scale > 0 else 0.0)
        if "speed" in out and "damper_torque" in out:
            w = out["speed"]
            out["damping"] = -out["damper_torque"] / w if w != 0 else 0.0
        out["drift"] = max(drifts) if drifts else float("nan")
        out["settled"] = bool(drifts) and out["drift"] <= tolerance
        return out

    def export_columns(self) -> list[str]:
        """Every time series of the run (states, branches and switches, signals, ``u``)."""
        return [k for k, v in self.data.items() if len(v) == len(self.t)]

    def to_csv(self, path, columns=None, rows=None) -> None:
        """Write time series to a CSV file, headers ``name [unit]``, index ``t [s]``.

        Switch branches (channels, body diodes, clamps) and the command ``u`` are kept.

        Parameters
        ----------
        path : path-like
            The file.
        columns : sequence of str, optional
            Signals to write (default: `export_columns`).
        rows : index array or slice, optional
            Rows to write (default: all).
        """
        cols = list(columns) if columns is not None else self.export_columns()
        sel = slice(None) if rows is None else rows
        t = self.t[sel]
        import pandas as pd

        frame = pd.DataFrame({c: np.asarray(self.data[c])[sel] for c in cols})
        frame.index = pd.Index(t, name="t [s]")
        frame.to_csv(path, header=[f"{c} [{self.signals.get(c, '')}]" for c in cols])

    def to_mat(self, path, columns=None, rows=None) -> None:
        """Write time series, the units and the event log to a MATLAB ``.mat`` file.

        Names have ``.`` replaced by ``_`` (MATLAB identifiers); ``units`` maps those names
        to units, ``event_times`` [s] and ``event_kinds`` are the commutations.
        ``columns`` and ``rows`` choose what is written, as for `to_csv`.
        """
        from scipy.io import savemat

        cols = list(columns) if columns is not None else self.export_columns()
        sel = slice(None) if rows is None else rows
        key = {c: c.replace(".", "_") for c in cols}
        data: dict[str, Any] = {"t": self.t[sel], **{key[c]: self.data[c][sel] for c in cols}}
        data["units"] = {key[c]: self.signals.get(c, "") for c in cols}
        if self.events is not None:
            data["event_times"] = np.asarray(self.events.times, dtype=float)
            data["event_kinds"] = np.array(self.events.kinds, dtype=object)
        savemat(path, data)

    def to_pandas(self):
        """The time series as a pandas DataFrame indexed by time [s]."""
        import pandas as pd

        df = pd.DataFrame({k: v for k, v in self.data.items() if len(v) == len(self.t)})
        df.index = pd.Index(self.t, name="t [s]")
        return df

    def plot(self, names: list[str] | None = None, ax=None):
        """Plot some signals against time; returns the matplotlib axes."""
        import matplotlib.pyplot as plt

        names = names or self.state_names
        if ax is None:
            _, ax = plt.subplots(len(names), 1, sharex=True, figsize=(7, 1.8 * len(names)))
        axes = np.atleast_1d(ax)
        for a, n in zip(axes, names, strict=False):
            a.plot(self.t, self.data[n], lw=0.8)
            a.set_ylabel(f"{n} [{self.signals.get(n, '')}]")
        axes[-1].set_xlabel("t [s]")
        return ax


def window_marks(
    steady: Mapping[str, Any], window: tuple[float, float], period: float | None
) -> tuple[dict[str, Any], list[str]]:
    """What makes an averaging window's means untrustworthy, as JSON marks and text lines.

    Parameters
    ----------
    steady : mapping
        `Result.steady_state` over that window (its ``settled`` and ``drift``).
    window : tuple of float
        ``(t_a, t_b)`` [s].
    period : float or None
        PWM period [s] (None: no PWM).

    Returns
    -------
    marks : dict
        ``window`` [s], ``window_periods`` [1], ``settled``, ``drift`` [1] and
        ``transient`` (the window is shorter than a PWM period or not settled).
    warnings : list of str
        One ``warning: ...`` line per reason.
    """
    width = window[1] - window[0]
    periods = width / period if period else math.inf
    drift = steady.get("drift", math.nan)
    settled = bool(steady.get("settled", False))
    lines: list[str] = []
    if periods < 1:
        lines.append(
            f"warning: the averaging window ({width:.3g} s) is shorter than one PWM period "
            f"({period:.3g} s): its means are over part of a period, not cycle averages"
        )
    if not settled:
        how = "cannot tell" if drift is None or math.isnan(drift) else f"{100 * drift:.3g} % drift"
        lines.append(
            "warning: not settled: the means still change between the last two windows "
            f"({how}, tolerance 1 %); this is a transient, not the steady state"
        )
    marks = {
        "window": [float(window[0]), float(window[1])],
        "window_periods": periods,
        "settled": settled,
        "drift": drift,
        "transient": bool(lines),
    }
    return marks, lines


def _conduction_signals(data: Signals, units: dict[str, str], circ: CircuitSamples, cc) -> None:
    """``<branch>.on`` of every switchable branch and ``gate.<name>`` of every gate [1].

    A switched run's rows each lie in one configuration, so what conducts there is known
    exactly (a gate's signal is its channel's, which follows the gate).
    """
    branches = cc.circuit.branches
    for s, k in enumerate(cc.switch_index):
        name = f"{branches[k].name}.on"
        data.lazy(name, lambda s=s: circ.conducting(s))
        units[name] = "1"
    for gate in dict.fromkeys(cc.gate_of):
        s = cc.switch_index.index(cc.gate_index[cc.gate_of.index(gate)])
        data.lazy(f"gate.{gate}", lambda s=s: circ.conducting(s))
        units[f"gate.{gate}"] = "1"


def time_mean(t: np.ndarray, y: np.ndarray, ta: float, tb: float) -> float:
    """Mean of a sampled signal over ``[ta, tb]`` (trapezoids, linear in between)."""
    if tb <= ta:
        return float(np.interp(tb, t, y))
    inner = t[(t > ta) & (t < tb)]
    grid = np.concatenate([[ta], inner, [tb]])
    return float(np.trapezoid(np.interp(grid, t, y), grid) / (tb - ta))


def _ledger(cs, system, fidelity, schedule, energy_integrals, T, X, ends) -> Ledger:
    """The run's energy ledger: branch energies booked by `cosim.ledger.account`, the
    mechanical work and friction, the gearhead loss, and the changes of stored energy."""
    cc = cs.circuit
    dmp = system.damper.motor
    E_end = energy_integrals[-1] - energy_integrals[0]
    nb = cc.nb
    nmp = len(cs.mech_power_names)
    br = cc.circuit.branches
    inputs, stored, dissipated, delivered = {}, {}, {}, {}
    for k, b in enumerate(br):
        e = float(E_end[k])
        booked = account(b)
        if booked == "input":
            inputs[b.name] = -e
        elif booked == "delivered":
            delivered[b.name] = e
        elif booked == "dissipated":
            dissipated[f"{b.name}:{b.role}"] = e
        # "stored": booked from the states below; "converted": on the shaft side
    for j, (name, kind) in enumerate(zip(cs.mech_power_names, cs.mech_power_kinds, strict=True)):
        e = float(E_end[nb + j])
        if kind == "work":
            inputs[name] = e
        else:
            dissipated[f"{name}:friction"] = e
    emf_energy = {b.element: float(E_end[k]) for k, b in enumerate(br) if account(b) == "converted"}
    for m, c in enumerate(cs.couplings):
        shaft_work = float(E_end[nb + nmp + m])
        dissipated[f"{c.name}.gearhead:gear"] = emf_energy.get(c.name, 0.0) - shaft_work
    # The ledger runs from the run's start to its end, whatever instants are output.
    (ta, xa), (tb, xb) = ends if ends is not None else ((T[0], X[0]), (T[-1], X[-1]))
    Ee0 = cs.stored_electrical(xa)
    Ee1 = cs.stored_electrical(xb)
    for j, b in enumerate(cc.states):
        key = b.name
        if fidelity in ("averaged", "cycle") and b.kind == "inductor":
            # L -> 0, or the cycle average: a periodic current's energy returns every
            # period, so the slow models book none.
            continue
        if b.role == "storage":
            delivered[key] = float(Ee1[j] - Ee0[j])
        else:
            stored[key] = float(Ee1[j] - Ee0[j])
    u0 = cs.input_vector(schedule.at(ta))
    u1 = cs.input_vector(schedule.at(tb))
    d0 = 1 if xa[cs.shaft_index] >= 0 else -1
    Em0 = cs.mech_energies(xa[cs.ns :], u0, d0)
    Em1 = cs.mech_energies(xb[cs.ns :], u1, d0)
    for name, a, b in zip(cs.mech_stored, Em0, Em1, strict=True):
        stored[name] = float(b - a)
    work_names = [
        n for n, k in zip(cs.mech_power_names, cs.mech_power_kinds, strict=True) if k == "work"
    ]
    actuator = [n for n in work_names if n.endswith(".actuator")]
    if actuator:
        E = sum(inputs[n] for n in actuator)
    else:
        E = sum(float(E_end[nb + nmp + m]) for m, c in enumerate(cs.couplings) if c.name != dmp)
    E_rege = sum(delivered.values())
    return Ledger(inputs, stored, dissipated, delivered, E, E_rege)


def build_result(
    system,
    fidelity: str,
    T: np.ndarray,
    X: np.ndarray,
    Z: np.ndarray | CircuitSamples,
    P: np.ndarray | None,
    energy_integrals: np.ndarray,
    schedule,
    stats: dict[str, Any],
    *,
    cycle: dict[str, np.ndarray] | None,
    events: EventLog | None,
    ends: tuple[tuple[float, np.ndarray], tuple[float, np.ndarray]] | None = None,
) -> Result:
    """Assemble a `Result` from sampled states and the energy integrals.

    ``Z`` and ``P``: tableau solutions and branch powers of every row, or ``Z`` a
    `CircuitSamples` (``P`` None) that derives them per signal when first read.
    ``energy_integrals`` columns: absorbed power of every branch, then the mechanism's
    work and dissipation terms, then the shaft power ``τ ω`` of every motor; only its
    first and last rows are read (the ledger is their difference). ``ends``: ``((t0,
    X0), (t1, X1))``, the run's first and last instant [s] and state [SI], when the
    output rows need not include them (default: the first and last row).
    """
    from cosim.compiled import compile_system

    cs = compile_system(system)
    cc = cs.circuit
    circ = Z if isinstance(Z, CircuitSamples) else _DenseCircuit(Z, P, cc)
    data = Signals()
    units: dict[str, str] = {}
    for j, (n, u) in enumerate(zip(cs.state_names, cs.state_units, strict=True)):
        data.put(n, X[:, j])
        units[n] = u
    for k, b in enumerate(cc.circuit.branches):
        data.lazy(f"{b.name}.i", lambda k=k: circ.current(k))
        data.lazy(f"{b.name}.v", lambda k=k: circ.voltage(k))
        data.lazy(f"{b.name}.p", lambda k=k: circ.power(k))
        units.update({f"{b.name}.i": "A", f"{b.name}.v": "V", f"{b.name}.p": "W"})
    if isinstance(circ, CircuitSamples):
        _conduction_signals(data, units, circ, cc)
    for c in cs.couplings:
        data.lazy(f"{c.name}.torque", lambda c=c: c.torque_per_amp * X[:, c.state_index])
        units[f"{c.name}.torque"] = "N·m"
    dmp = system.damper.motor
    storage = system.damper.storage
    st_idx = delivered_branches(cc.circuit.branches, storage)
    data.lazy("p_rege", lambda: sum((circ.power(k) for k in st_idx), np.zeros(len(T))))
    units["p_rege"] = "W"
    ledger = _ledger(cs, system, fidelity, schedule, energy_integrals, T, X, ends)
    # The inputs at every row, looked up when a signal that needs them is first read.
    at = functools.cache(lambda: schedule.values_at(T))
    if cs.signals:
        # The lambdified signals broadcast over samples (constants come back as scalars);
        # all of them come from one call, made when the first is read.
        @functools.cache
        def mech_signals():
            u_rows = [at()[i.name] for i in cs.mech.inputs]
            vals = cs._mech_signals(list(X[:, cs.ns :].T), u_rows, 1)
            return [np.broadcast_to(np.asarray(v, dtype=float), (len(T),)).copy() for v in vals]

        for j, name in enumerate(cs.signals):
            data.lazy(name, lambda j=j: mech_signals()[j])
            units[name] = cs.signals[name][1]
    data.lazy("u", lambda: at()["u"])
    units["u"] = "1"
    extra = {
        "speed": cs.state_names[cs.shaft_index],
        "damper_current": f"{dmp}.i",
        "damper_torque": f"{dmp}.torque",
        "p_rege": "p_rege",
    }
    if cycle is not None:
        cycle = dict(cycle)
    return Result(
        system=system.name,
        fidelity=fidelity,
        t=T,
        data=data,
        signals=units,
        ledger=ledger,
        stats=stats,
        parameters={n: p.value for n, p in system.parameters.items()},
        cycle=cycle,
        events=events,
        state_names=list(cs.state_names),
        extra=extra,
    )
