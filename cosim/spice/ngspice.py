"""Running ngspice in batch mode on a netlist of `cosim.spice.netlist`, and its results.

`run_ngspice` runs any netlist and reads the binary raw file it writes; `simulate_spice`
writes a system's netlist, runs it and returns a `SpiceResult`: the waveforms on
ngspice's own time points, their cycle averages and an energy ledger computed from them.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import tempfile
import time as _time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy as sp

from cosim.errors import ParameterError
from cosim.ledger import account
from cosim.spice.netlist import NGSPICE_MISSING, RAW_FILE, Deck, build_deck, numeric_value
from cosim.system import System

__all__ = ["run_ngspice", "simulate_spice", "SpiceResult"]


# -- running ngspice ---------------------------------------------------------------
def _read_raw(path: Path) -> dict[str, np.ndarray]:
    """Vectors of the first plot of an ngspice raw file (binary or ASCII, real data)."""
    data = path.read_bytes()
    names: list[str] = []
    n_vars = n_points = 0
    pos = 0
    while True:
        end = data.index(b"\n", pos)
        line = data[pos:end].decode("latin-1").rstrip("\r")
        pos = end + 1
        key = line.split(":", 1)[0].strip().lower()
        if key == "flags" and "complex" in line.lower():
            raise RuntimeError("ngspice raw file holds complex data; only real data is read")
        if key == "no. variables":
            n_vars = int(line.split(":", 1)[1])
        elif key == "no. points":
            n_points = int(line.split(":", 1)[1])
        elif key == "variables":
            rest = line.split(":", 1)[1].split()
            if rest:  # first variable on the same line
                names.append(rest[1].lower())
            while len(names) < n_vars:
                end = data.index(b"\n", pos)
                names.append(data[pos:end].decode("latin-1").split()[1].lower())
                pos = end + 1
        elif key == "binary":
            arr = np.frombuffer(data, dtype="<f8", count=n_vars * n_points, offset=pos)
            arr = arr.reshape(n_points, n_vars)
            break
        elif key == "values":
            tokens = data[pos:].decode("latin-1").split()
            vals = []
            k = 0
            for _ in range(n_points):
                k += 1  # point index
                vals.append([float(x) for x in tokens[k : k + n_vars]])
                k += n_vars
            arr = np.array(vals).reshape(n_points, n_vars)
            break
    return {n: np.array(arr[:, j]) for j, n in enumerate(names)}


def run_ngspice(
    netlist: str, vectors: Sequence[str] | None = None, *, timeout: float = 300.0
) -> dict[str, np.ndarray]:
    """Run ngspice in batch mode on a netlist and return vectors of the transient.

    Parameters
    ----------
    netlist : str
        A netlist. With a ``.control`` block it must write ``cosim_spice.raw`` (as
        `to_netlist` does); without one, a block running the analysis and writing the
        requested vectors is added.
    vectors : sequence of str, optional
        Vector names (``"v(n_a)"``, ``"i(v_load)"``; case-insensitive). Default: all.
    timeout : float
        Wall-clock limit of the run [s].

    Returns
    -------
    dict of str to numpy.ndarray
        ``"time"`` [s] and every requested vector (V or A), keyed by lower-case name.

    Raises
    ------
    RuntimeError
        If ngspice is not on PATH, fails, times out or writes no results.
    """
    exe = shutil.which("ngspice")
    if exe is None:
        raise RuntimeError(NGSPICE_MISSING)
    want = [v.lower() for v in vectors] if vectors is not None else None
    if ".control" not in netlist.lower():
        body = netlist.rstrip()
        if body.lower().endswith(".end"):
            body = body[:-4].rstrip()
        block = ["set filetype=binary", "run", f"write {RAW_FILE} {' '.join(want or [])}", "quit"]
        netlist = "\n".join([body, ".control", *block, ".endc", ".end"]) + "\n"
    with tempfile.TemporaryDirectory(prefix="cosim_spice_") as tmp:
        deck = Path(tmp) / "circuit.cir"
        deck.write_text(netlist)
        try:
            proc = subprocess.run(
                [exe, "-b", deck.name],
                cwd=tmp,
                capture_output=True,
                text=True,
                timeout=timeout,
                check=False,
            )
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"ngspice did not finish within {timeout:g} s") from exc
        raw = Path(tmp) / RAW_FILE
        log = (proc.stdout + proc.stderr).strip()
        errors = [ln for ln in log.splitlines() if re.search(r"error|too small|aborted", ln, re.I)]
        if proc.returncode != 0 or not raw.exists() or errors:
            tail = "\n".join((errors or log.splitlines())[-15:])
            raise RuntimeError(f"ngspice failed (exit status {proc.returncode}):\n{tail}")
        out = _read_raw(raw)
    if want is None:
        return out
    missing = [v for v in want if v not in out]
    if missing:
        raise RuntimeError(
            f"ngspice wrote no vector {missing}; it has: {', '.join(sorted(out)[:40])}"
        )
    return {"time": out["time"], **{v: out[v] for v in want}}


# -- results -----------------------------------------------------------------------
def _integral(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> float:
    """Trapezoid integral of samples ``x(t)`` over ``[t0, t1]`` (ends interpolated)."""
    inside = (t > t0) & (t < t1)
    tt = np.concatenate([[t0], t[inside], [t1]])
    xx = np.concatenate([[np.interp(t0, t, x)], x[inside], [np.interp(t1, t, x)]])
    return float(np.sum(0.5 * (xx[1:] + xx[:-1]) * np.diff(tt)))


@dataclass
class SpiceResult:
    """One ngspice transient of a system, on ngspice's own (non-uniform) time points.

    Attributes
    ----------
    time : numpy.ndarray
        Time points [s] (strictly increasing; ngspice's accepted steps).
    speed : numpy.ndarray
        Shaft speed [rad/s] (zeros when the system has no mechanics).
    currents : dict of str to numpy.ndarray
        Armature current of every motor [A], entering its ``pos`` terminal.
    load_current : numpy.ndarray
        Current into the damper's storage element at its ``pos`` terminal [A].
    load_power : numpy.ndarray
        Power absorbed by the storage element, all its branches [W].
    states : dict of str to numpy.ndarray
        Every mechanism state by name.
    period : float
        PWM period [s].
    gate_duties : dict of str to float
        Duty of every gate [1].
    netlist : str
        The netlist that was run.
    runtime : float
        Wall-clock time of the ngspice run [s].
    """

    time: np.ndarray
    speed: np.ndarray
    currents: dict[str, np.ndarray]
    load_current: np.ndarray
    load_power: np.ndarray
    states: dict[str, np.ndarray]
    period: float
    gate_duties: dict[str, float]
    netlist: str
    runtime: float
    system: System = field(repr=False)
    vectors: dict[str, np.ndarray] = field(repr=False)
    _deck: Deck = field(repr=False)

    # -- branch signals ---------------------------------------------------------------
    def node_voltage(self, node: str) -> np.ndarray:
        """Voltage of a circuit node to ground [V]."""
        vec = self._deck.node_vec[node]
        return np.zeros_like(self.time) if vec == "0" else self.vectors[vec]

    def branch_current(self, branch: str) -> np.ndarray:
        """Current of a branch from its ``pos`` to its ``neg`` node [A]."""
        return self.vectors[self._deck.current_vec[branch]]

    def branch_voltage(self, branch: str) -> np.ndarray:
        """``V(pos) - V(neg)`` of a branch [V]."""
        b = next(b for b in self.system.circuit.branches if b.name == branch)
        return self.node_voltage(b.pos) - self.node_voltage(b.neg)

    def branch_power(self, branch: str) -> np.ndarray:
        """Power absorbed by a branch, ``v i`` [W]."""
        return self.branch_voltage(branch) * self.branch_current(branch)

    @property
    def supply_power(self) -> np.ndarray:
        """Power delivered by the branches of role ``"source"`` [W]."""
        srcs = [b.name for b in self.system.circuit.branches if account(b) == "input"]
        return -sum((self.branch_power(b) for b in srcs), np.zeros_like(self.time))

    # -- averages and energy ------------------------------------------------------------
    def _window(self, t_start: float | None) -> tuple[float, float]:
        t_end = float(self.time[-1])
        if t_start is None:
            t_start = 0.5 * t_end
        T = self.period
        k0 = math.ceil(t_start / T - 1e-9)
        k1 = math.floor(t_end / T + 1e-9)
        if k1 <= k0:
            raise ParameterError(
                f"t_start = {t_start:g} s leaves no whole PWM period (T = {T:g} s) before "
                f"the end of the run at {t_end:g} s"
            )
        return k0 * T, k1 * T

    def cycle_averages(self, t_start: float | None = None) -> dict[str, float]:
        """Means over the whole PWM periods between ``t_start`` and the end of the run.

        Parameters
        ----------
        t_start : float, optional
            Start of the window [s], rounded up to a period boundary (default: half the run).

        Returns
        -------
        dict of str to float
            ``"speed"`` [rad/s], ``"<motor>.current"`` [A], ``"load_current"`` [A],
            ``"load_power"`` [W], ``"supply_power"`` [W], and the window ``"t0"``, ``"t1"``
            [s].
        """
        t0, t1 = self._window(t_start)
        t = self.time

        def mean(x: np.ndarray) -> float:
            return _integral(t, x, t0, t1) / (t1 - t0)

        out = {"speed": mean(self.speed)}
        out.update({f"{m}.current": mean(i) for m, i in self.currents.items()})
        out["load_current"] = mean(self.load_current)
        out["load_power"] = mean(self.load_power)
        out["supply_power"] = mean(self.supply_power)
        out["t0"], out["t1"] = t0, t1
        return out

    def energy_ledger(self, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
        """Energy flows over ``[t0, t1]`` from the ngspice waveforms [J].

        Resistive branches are booked by role as ``∫ v i dt`` (``"source"`` as energy
        *delivered*, i.e. ``-∫ v i dt``); windings as ``∫ R i² dt``; inductors and
        capacitors as their change of stored energy; the mechanics as the change of
        kinetic energy ``J ω² / 2``, motor friction ``∫ τ_f ω dt``, gearhead loss
        ``∫ (n k_b - n k_t/η) i ω dt`` and the mechanism's own absorbed work
        ``-∫ τ_mech ω dt``. Every term is computed separately, so
        ``"residual"`` = source - the rest is a check of the run's accuracy.

        Parameters
        ----------
        t0, t1 : float, optional
            Interval [s] (default: the whole run).

        Returns
        -------
        dict of str to float
            Energies by role and mechanical term, ``"residual"`` and ``"relative"``
            (residual over the source energy).
        """
        t = self.time
        t0 = float(t[0]) if t0 is None else t0
        t1 = float(t[-1]) if t1 is None else t1
        values = self.system.values

        def integ(x: np.ndarray) -> float:
            return _integral(t, x, t0, t1)

        def delta(x: np.ndarray) -> float:
            return float(np.interp(t1, t, x) - np.interp(t0, t, x))

        out: dict[str, float] = {}

        def book(role: str, e: float) -> None:
            out[role] = out.get(role, 0.0) + e

        for b in self.system.circuit.branches:
            booked = account(b)
            if booked == "converted":
                continue  # converted to mechanical energy: booked below
            i = self.branch_current(b.name)
            if b.kind == "inductor":
                lval = numeric_value(b.value, values, b.name)
                book(b.role, delta(0.5 * lval * i**2))
            elif b.kind == "capacitor":
                cval = numeric_value(b.value, values, b.name)
                book(b.role, delta(0.5 * cval * self.branch_voltage(b.name) ** 2))
            elif b.role == "winding":
                book("winding", integ(numeric_value(b.resistance[0], values, b.name) * i**2))
            elif booked == "input":
                book("source", -integ(self.branch_power(b.name)))
            else:
                book(b.role, integ(self.branch_power(b.name)))
        if self._deck.shaft is not None:
            w = self.speed
            out["kinetic"] = delta(0.5 * self._deck.inertia * w**2)
            fr = np.zeros_like(t)
            gear = np.zeros_like(t)
            ws = self._deck.friction_smoothing
            for m in self._deck.motors:
                fr += (m["coulomb"] * np.tanh(w / ws) + m["viscous"] * w) * w
                gear += (m["ke"] - m["kt"]) * self.vectors[m["current"]] * w
            out["friction"] = integ(fr)
            out["gear"] = integ(gear)
            if self._deck.shaft_torque is not None:
                syms = list(self.system.mechanism.states)
                fn = sp.lambdify(syms, self._deck.shaft_torque, "numpy")
                tau = np.broadcast_to(fn(*(self.states[str(s)] for s in syms)), t.shape)
                out["mechanism"] = -integ(tau * w)
        source = out.get("source", 0.0)
        rest = sum(v for k, v in out.items() if k != "source")
        out["residual"] = source - rest
        out["relative"] = out["residual"] / source if source else math.nan
        return out


def simulate_spice(
    system: System,
    *,
    u: float,
    t_stop: float,
    f_pwm: float | None = None,
    t_step: float | None = None,
    direction: int = +1,
    initial_speed: float | None = None,
    timeout: float = 300.0,
    **options: object,
) -> SpiceResult:
    """Simulate a system with ngspice.

    Parameters
    ----------
    system : System
        The system.
    u : float
        Damper command [1].
    t_stop : float
        Simulated time [s].
    f_pwm : float, optional
        PWM frequency [Hz] (default: the system's).
    t_step : float, optional
        Print step and largest time step [s] (default: a fiftieth of a PWM period).
    direction : int
        Shaft direction ±1 for the gate logic.
    initial_speed : float, optional
        Shaft speed at t = 0 [rad/s].
    timeout : float
        Wall-clock limit of the ngspice run [s].
    **options
        Passed to `to_netlist` (``inputs``, ``reltol``, ``method``, ``t_max``, ``edge``,
        ``friction_smoothing``).

    Returns
    -------
    SpiceResult
        Waveforms on ngspice's time points, with `SpiceResult.cycle_averages` and
        `SpiceResult.energy_ledger`.
    """
    if f_pwm is not None:
        system = system.with_parameters({"pwm.frequency": f_pwm})
    if t_step is None:
        t_step = system.pwm.period / 50
    deck = build_deck(
        system,
        u=u,
        t_stop=t_stop,
        t_step=min(t_step, t_stop),
        direction=direction,
        initial_speed=initial_speed,
        **options,  # type: ignore[arg-type]
    )
    start = _time.perf_counter()
    vec = run_ngspice(deck.text, timeout=timeout)
    runtime = _time.perf_counter() - start
    t = vec["time"]
    # Drop repeated time points (ngspice can emit one at a breakpoint).
    keep = np.concatenate([[True], np.diff(t) > 0])
    vec = {k: np.ascontiguousarray(v[keep]) for k, v in vec.items()}
    t = vec["time"]
    states = {s: vec[n] for s, n in deck.state_vec.items()}
    speed = states[deck.shaft] if deck.shaft is not None else np.zeros_like(t)
    currents = {m["name"]: vec[m["current"]] for m in deck.motors}
    result = SpiceResult(
        time=t,
        speed=speed,
        currents=currents,
        load_current=np.zeros_like(t),
        load_power=np.zeros_like(t),
        states=states,
        period=deck.period,
        gate_duties=deck.gate_duties,
        netlist=deck.text,
        runtime=runtime,
        system=system,
        vectors=vec,
        _deck=deck,
    )
    storage = system.damper.storage
    sb = [b for b in system.circuit.branches if b.element == storage]
    if sb:
        element = system.circuit.element_map[storage]
        pos = getattr(element, "nodes", (sb[0].pos,))[0]
        first = next((b for b in sb if b.pos == pos), sb[0])
        result.load_current = result.branch_current(first.name)
        result.load_power = sum((result.branch_power(b.name) for b in sb), np.zeros_like(t))
    return result
