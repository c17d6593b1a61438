"""Recorded experiments: a folder format any lab can write, read by `load`.

An experiment is a folder with ``experiment.toml`` and CSV files; several experiment
folders under one directory form a data set::

    system = "maccepa_vd"                   # a built-in name or a model file
    [parameters]                            # optional overrides, by parameter name
    "pwm.frequency" = 490.2
    [inputs]
    file = "command.csv"
    time = "t"                              # [s] (time_unit = "ms" for milliseconds)
    hold = "zoh"                            # commands held between samples
    columns = { u1 = "u1", u2 = { column = "u2", unit = "deg" }, u = "u3" }
    [measured]
    file = "record.csv"
    time = "header"
    "link.q" = { column = "joint_position", unit = "rad" }
    "load.i" = { column = "rege_current", unit = "mA", bias = "fit", saturation = 0.023 }
    [initial_state]                         # optional; else from the first samples
    "link.q" = 0.0
    "link.theta1" = "link.q"                # a measured signal's first reading
    "link.theta2" = "u2"                    # an input's first command
    [structure]                             # optional model structure on the system
    gate_logic = "diode_s34"                # a gate logic of cosim.models.dampers
    saturation_current = 0.03               # [A] S1/S2 conduction limit (fit by name)
    clip_inputs = true                      # clip commands to the declared range

Values are converted to SI on load (mA -> A, deg -> rad). A measured signal may declare
a sensor model (`Sensor`): ``dead_zone`` (readings of true values below it are zero)
[signal unit], ``bias`` [signal unit], ``gain`` [1], ``saturation`` (a clip at ± a
plateau) [signal unit], each a number or ``"fit"``, and ``quantum`` (the reading's
resolution) [signal unit]; numbers in the file are in the column's unit.

``[structure]`` selects model structure on top of the named system: ``gate_logic``
(`cosim.models.dampers.GATE_LOGICS`), ``saturation_current`` (the conduction limit of
S1/S2 [A], `cosim.models.dampers.limit_conduction`; fitted as
``S1.saturation_current``) and ``clip_inputs``: a command outside its input's declared
range is clipped to it, as a servo's end stops do, and reported, instead of refusing
the experiment. ``baseline``
names the input whose value is the signal's commanded equilibrium (or ``"zero"``).

Bad files raise `ParameterError` with one line naming the file, the column and the row
(rows are counted as lines of the file, the header being row 1).
"""

from __future__ import annotations

import csv
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import ParameterError

__all__ = [
    "Sensor",
    "Measured",
    "Experiment",
    "DataSet",
    "load",
    "load_experiment",
    "noise_level",
    "resolution",
    "structured_system",
    "synthesize",
]

EXPERIMENT_FILE = "experiment.toml"

#: Sensor fields that may be ``"fit"``, with the bounds of a fit [SI].
FITTABLE = {
    "dead_zone": (0.0, math.inf),
    "bias": (-math.inf, math.inf),
    "gain": (0.0, math.inf),
    "saturation": (0.0, math.inf),
}
#: Values of the sensor fields that leave a reading unchanged.
NEUTRAL = {"dead_zone": 0.0, "bias": 0.0, "gain": 1.0, "saturation": None}
#: Keys of an experiment's ``[structure]`` table, with their types.
STRUCTURE = {"gate_logic": str, "saturation_current": float, "clip_inputs": bool}
FIT = "fit"


def _unit(unit: object, where: str) -> tuple[str, float]:
    """A column's unit -> (its SI unit, factor to SI), by `cosim.units` (pint): any unit
    pint knows (``mA``, ``deg``, ``rpm``, ``mN·m``, ``kohm``); radians are dimensionless."""
    from cosim.units import factor_to, si_unit

    if not isinstance(unit, str):
        raise ParameterError(f"{where}: unit {unit!r} must be text")
    try:
        si = si_unit(unit)
        return si, factor_to(unit, si, where)
    except ParameterError as exc:
        raise type(exc)(f"{where}: {exc}") from None


@dataclass(frozen=True)
class Sensor:
    """What a sensor does to the true signal: ``clip(gain·dz(x) + bias, ±saturation)``.

    ``dz(x) = sign(x)·max(|x| − dead_zone, 0)``: a reading that stays at its bias until
    the true value passes the dead zone, then grows with it (continuous in every field,
    so a fit sees continuous residuals). The dead zone is in the measured quantity, not
    in a joint speed: the speed threshold of a regenerated current is the circuit's own
    (the back-EMF must pass the body-diode drops of the bridge, ``diode_s34``: 0.7 V
    over k_t n = 0.85 V·s/rad on the MACCEPA-VD rig, 0.83 rad/s), and what is left is
    the sensor's offset band, which a sensor model must not tie to the mechanics.

    Parameters
    ----------
    dead_zone : float or "fit"
        Half-width of the band of true values read as zero [SI unit of the signal].
    bias : float or "fit"
        Reading at zero [SI unit of the signal].
    gain : float or "fit"
        Scale factor [1].
    saturation : float, "fit" or None
        Plateau of the reading (a clip at ± this value) [SI]; None: no clip.
    quantum : float
        Resolution of the reading [SI]; 0: continuous. It sets a floor on the noise
        estimate (quantum²/12) but the prediction is not rounded: rounding would make the
        residuals piecewise constant in the parameters.
    """

    dead_zone: float | str = 0.0
    bias: float | str = 0.0
    gain: float | str = 1.0
    saturation: float | str | None = None
    quantum: float = 0.0

    @property
    def free(self) -> tuple[str, ...]:
        """The fields marked ``"fit"``."""
        return tuple(f for f in FITTABLE if getattr(self, f) == FIT)

    def resolved(self, values: Mapping[str, float]) -> Sensor:
        """A copy with every ``"fit"`` field taken from ``values`` (field -> value [SI])."""
        return replace(self, **{f: float(values[f]) for f in self.free})

    def apply(self, x: np.ndarray, values: Mapping[str, float] | None = None) -> np.ndarray:
        """The reading of true values ``x`` [SI]; ``"fit"`` fields from ``values``.

        A field in ``values`` overrides the sensor's (a replay of fitted values sets
        fields the file fixed); a ``"fit"`` field missing from ``values`` takes its
        neutral value (`NEUTRAL`: no dead zone, bias 0, gain 1, no saturation).
        """
        vals = dict(values or {})
        unknown = sorted(set(vals) - set(FITTABLE))
        if unknown:
            raise ParameterError(
                f"sensor field(s) {', '.join(unknown)} unknown; accepted: {', '.join(FITTABLE)}"
            )
        got = {f: vals.get(f, NEUTRAL[f]) for f in self.free}
        s = replace(self, **{**got, **vals})
        x = np.asarray(x, dtype=float)
        if float(s.dead_zone) > 0.0:
            x = np.sign(x) * np.maximum(np.abs(x) - float(s.dead_zone), 0.0)
        y = float(s.gain) * x + float(s.bias)
        if s.saturation is not None:
            y = np.clip(y, -float(s.saturation), float(s.saturation))
        return y


@dataclass(frozen=True)
class Measured:
    """One measured signal of an experiment, in SI units.

    The readings ``y`` at the times ``t`` of a `Sensor` on the model signal ``name``,
    converted from the CSV column's unit.

    Parameters
    ----------
    name : str
        Model signal it measures (``"link.q"``).
    column : str
        CSV column it came from.
    unit : str
        SI unit of ``y``.
    t : numpy.ndarray
        Sample times [s].
    y : numpy.ndarray
        Readings [SI].
    sensor : Sensor
        The sensor model.
    baseline : str
        Input whose value is this signal's commanded equilibrium, ``"zero"``, or ``""``
        (decided from the system: the shaft angle follows the first input in rad).
    """

    name: str
    column: str
    unit: str
    t: np.ndarray
    y: np.ndarray
    sensor: Sensor = field(default_factory=Sensor)
    baseline: str = ""


@dataclass(frozen=True)
class Experiment:
    """One recorded experiment.

    What `load_experiment` reads from one folder: the system and its overrides, the
    commands held between the update instants, the measured signals and the known
    initial state.

    Parameters
    ----------
    name : str
        Folder name.
    path : pathlib.Path
        Folder.
    system : str
        Built-in system name or model file path.
    parameters : dict
        Parameter overrides [SI].
    times : numpy.ndarray
        Command update instants [s], uniform at ``control_rate``.
    inputs : dict
        Input name -> commanded values at ``times`` [SI] (zero-order hold).
    control_rate : float
        Command rate [Hz].
    measured : dict
        Signal name -> `Measured`.
    initial_state : dict
        Initial values by state name [SI] (declared ones only; a name in the file is
        resolved on load to the first reading or command it names).
    structure : dict
        The ``[structure]`` table (`STRUCTURE`): gate logic, conduction limit [A],
        whether commands are clipped to their declared ranges.
    """

    name: str
    path: Path
    system: str
    parameters: dict[str, float]
    times: np.ndarray
    inputs: dict[str, np.ndarray]
    control_rate: float
    measured: dict[str, Measured]
    initial_state: dict[str, float]
    structure: dict[str, Any] = field(default_factory=dict)

    @property
    def t_span(self) -> tuple[float, float]:
        """From the first command to the last sample [s]."""
        t_end = max(float(m.t[-1]) for m in self.measured.values())
        return float(self.times[0]), max(t_end, float(self.times[-1]) + 1.0 / self.control_rate)

    def command(self, name: str, t: np.ndarray) -> np.ndarray:
        """Commanded value of input ``name`` at times ``t`` [s] (zero-order hold)."""
        k = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 1)
        return self.inputs[name][k]


@dataclass(frozen=True)
class DataSet:
    """Experiments read from one directory.

    Parameters
    ----------
    path : pathlib.Path
        The directory (or the single experiment folder).
    experiments : list of Experiment
        In folder-name order.
    """

    path: Path
    experiments: list[Experiment]

    @property
    def signals(self) -> list[str]:
        """Measured signal names, in first-seen order."""
        out: list[str] = []
        for e in self.experiments:
            out += [n for n in e.measured if n not in out]
        return out


# -- reading ---------------------------------------------------------------------------
def read_csv(path: Path, columns: Sequence[str]) -> dict[str, np.ndarray]:
    """Named columns of a CSV file as floats; one-line errors name file, column, row."""
    if not path.is_file():
        raise ParameterError(f"{path}: file not found")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ParameterError(f"{path}: file is empty (expected a header row)")
    header = [h.strip() for h in rows[0]]
    index = {}
    for col in columns:
        if col not in header:
            raise ParameterError(
                f"{path}: column {col!r} not found; columns: {', '.join(header) or '(none)'}"
            )
        index[col] = header.index(col)
    data = {c: np.empty(len(rows) - 1) for c in columns}
    for r, row in enumerate(rows[1:], start=2):
        for col, j in index.items():
            cell = row[j].strip() if j < len(row) else ""
            try:
                x = float(cell)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise ParameterError(
                    f"{path}: column {col!r}, row {r}: {cell!r} is not a finite number"
                )
            data[col][r - 2] = x
    if len(rows) < 3:
        raise ParameterError(f"{path}: needs at least two data rows, has {len(rows) - 1}")
    return data


def check_time(path: Path, col: str, t: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        r = int(bad[0]) + 3
        raise ParameterError(
            f"{path}: column {col!r}, row {r}: time {t[r - 2]:g} does not increase "
            f"(previous {t[r - 3]:g})"
        )


class _Reader:
    """Reads one experiment folder; `err` prefixes every message with the file."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.toml = folder / EXPERIMENT_FILE
        try:
            self.data = tomllib.loads(self.toml.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParameterError(f"{self.toml}: file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"{self.toml}: not valid TOML ({exc})") from None

    def err(self, what: str) -> ParameterError:
        return ParameterError(f"{self.toml}: {what}")

    def table(self, key: str, required: bool = True) -> dict[str, Any]:
        sec = self.data.get(key, {})
        if key not in self.data and required:
            raise self.err(f"section [{key}] is missing")
        if not isinstance(sec, dict):
            raise self.err(f"{key} must be a table")
        return sec

    def number(self, value: object, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.err(f"{where} = {value!r} is not a number")
        if not math.isfinite(value):
            raise self.err(f"{where} = {value!r} is not finite")
        return float(value)

    def time_column(self, sec: dict, key: str) -> tuple[str, float]:
        col = sec.get("time")
        if not isinstance(col, str):
            raise self.err(f"[{key}] time must name the time column, got {col!r}")
        si, factor = _unit(sec.get("time_unit", "s"), f"{self.toml}: [{key}] time_unit")
        if si != "s":
            raise self.err(f"[{key}] time_unit {sec.get('time_unit')!r} is not a time unit")
        return col, factor

    def read(self) -> Experiment:
        allowed = {
            "system",
            "parameters",
            "inputs",
            "measured",
            "initial_state",
            "structure",
            "description",
        }
        unknown = sorted(set(self.data) - allowed)
        if unknown:
            raise self.err(f"key {unknown[0]!r} is unknown; accepted: {', '.join(sorted(allowed))}")
        system = self.data.get("system")
        if not isinstance(system, str) or not system:
            raise self.err("system must name a built-in system or a model file")
        if system.endswith(".toml"):
            system = str((self.folder / system).resolve())
        params = {
            k: self.number(v, f"parameters.{k}") for k, v in self.table("parameters", False).items()
        }
        times, inputs, rate = self.inputs()
        measured = self.measured()
        init = {
            k: self.initial(k, v, inputs, measured)
            for k, v in self.table("initial_state", False).items()
        }
        return Experiment(
            self.folder.name,
            self.folder,
            system,
            params,
            times,
            inputs,
            rate,
            measured,
            init,
            self.structure(),
        )

    def initial(self, state: str, value: object, inputs: dict, measured: dict) -> float:
        """An initial value: a number, or the name of a measured signal (its first
        reading, through the sensor's declared bias and gain) or of an input (its first
        command): a servo at rest where the joint starts, a pretension at its command."""
        if not isinstance(value, str):
            return self.number(value, f"initial_state.{state}")
        if value in measured:
            m = measured[value]
            s = m.sensor
            bias = 0.0 if s.bias == FIT else float(s.bias)
            gain = 1.0 if s.gain == FIT else float(s.gain)
            return (float(m.y[0]) - bias) / gain
        if value in inputs:
            return float(inputs[value][0])
        raise self.err(
            f"initial_state.{state} = {value!r} names no measured signal or input; "
            f"accepted: a number, {', '.join([*measured, *inputs])}"
        )

    def structure(self) -> dict[str, Any]:
        sec = self.table("structure", False)
        out: dict[str, Any] = {}
        for key, value in sec.items():
            kind = STRUCTURE.get(key)
            if kind is None:
                raise self.err(f"structure.{key} is unknown; accepted: {', '.join(STRUCTURE)}")
            if kind is float:
                out[key] = self.number(value, f"structure.{key}")
                if out[key] <= 0:
                    raise self.err(f"structure.{key} = {value!r} must be > 0")
            elif not isinstance(value, kind):
                raise self.err(f"structure.{key} = {value!r} must be a {kind.__name__}")
            else:
                out[key] = value
        return out

    def inputs(self) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
        sec = self.table("inputs")
        hold = sec.get("hold", "zoh")
        if hold != "zoh":
            raise self.err(f"[inputs] hold = {hold!r} is not supported; accepted: 'zoh'")
        cols = sec.get("columns")
        if not isinstance(cols, dict) or not cols:
            raise self.err("[inputs] columns must map input names to CSV columns")
        spec = {}
        for name, c in cols.items():
            if isinstance(c, str):
                c = {"column": c}
            if not isinstance(c, dict) or not isinstance(c.get("column"), str):
                raise self.err(f"[inputs] columns.{name} must be a column name or {{column, unit}}")
            spec[name] = (c["column"], _unit(c.get("unit", "1"), f"{self.toml}: inputs {name}"))
        tcol, tfac = self.time_column(sec, "inputs")
        path = self.folder / str(sec.get("file", ""))
        data = read_csv(path, [tcol, *(c for c, _ in spec.values())])
        t = data[tcol] * tfac
        check_time(path, tcol, t)
        # The engines hold commands on a uniform grid: a logger's jitter is absorbed by
        # holding, at each grid instant, the command in force there.
        dt = float(np.median(np.diff(t)))
        grid = t[0] + dt * np.arange(max(int(round((t[-1] - t[0]) / dt)) + 1, 1))
        k = np.clip(np.searchsorted(t, grid + 1e-9 * dt, side="right") - 1, 0, len(t) - 1)
        values = {n: data[c][k] * unit[1] for n, (c, unit) in spec.items()}
        return grid, values, 1.0 / dt

    def measured(self) -> dict[str, Measured]:
        sec = dict(self.table("measured"))
        tcol, tfac = self.time_column(sec, "measured")
        path = self.folder / str(sec.pop("file", ""))
        for key in ("time", "time_unit"):
            sec.pop(key, None)
        if not sec:
            raise self.err("[measured] names no signal")
        specs = {}
        for name, s in sec.items():
            if not isinstance(s, dict) or not isinstance(s.get("column"), str):
                raise self.err(f"[measured] {name!r} must be a table with a column")
            specs[name] = s
        data = read_csv(path, [tcol, *(s["column"] for s in specs.values())])
        t = data[tcol] * tfac
        check_time(path, tcol, t)
        return {name: self.signal(name, s, t, data[s["column"]]) for name, s in specs.items()}

    def signal(self, name: str, s: dict, t: np.ndarray, raw: np.ndarray) -> Measured:
        allowed = {"column", "unit", "baseline", "quantum", *FITTABLE}
        unknown = sorted(set(s) - allowed)
        if unknown:
            raise self.err(
                f"[measured] {name}.{unknown[0]} is unknown; accepted: {', '.join(sorted(allowed))}"
            )
        si, factor = _unit(s.get("unit", "1"), f"{self.toml}: measured {name}")
        fields: dict[str, Any] = {}
        for f in (*FITTABLE, "quantum"):
            if f not in s:
                continue
            v = s[f]
            if v == FIT and f in FITTABLE:
                fields[f] = FIT
                continue
            x = self.number(v, f"measured.{name}.{f}")
            # bias and plateau are in the column's unit; gain is dimensionless.
            fields[f] = x if f == "gain" else x * factor
            if f in ("dead_zone", "saturation", "quantum", "gain") and fields[f] < 0:
                raise self.err(f"measured.{name}.{f} = {x:g} must be >= 0")
        baseline = s.get("baseline", "")
        if not isinstance(baseline, str):
            raise self.err(f"measured.{name}.baseline must name an input or be 'zero'")
        return Measured(name, s["column"], si, t, raw * factor, Sensor(**fields), baseline)


def load_experiment(folder: str | Path) -> Experiment:
    """Read one experiment folder (``experiment.toml`` and its CSV files).

    Raises
    ------
    ParameterError
        One line naming the file, and for CSV data the column and row.
    """
    return _Reader(Path(folder)).read()


def load(path: str | Path) -> DataSet:
    """Read a data set: one experiment folder, or a directory of experiment folders.

    Parameters
    ----------
    path : str or pathlib.Path
        A folder holding ``experiment.toml``, or a directory whose sub-folders do.
    """
    root = Path(path)
    if not root.is_dir():
        raise ParameterError(f"{root}: data set folder not found")
    if (root / EXPERIMENT_FILE).is_file():
        return DataSet(root, [load_experiment(root)])
    folders = sorted(p for p in root.iterdir() if (p / EXPERIMENT_FILE).is_file())
    if not folders:
        raise ParameterError(f"{root}: no {EXPERIMENT_FILE} in it or in its sub-folders")
    return DataSet(root, [load_experiment(p) for p in folders])


def resolution(y: np.ndarray) -> float:
    """The reading's resolution seen in samples ``y`` [their unit], 0 if none shows.

    A quantised reading takes few distinct values, each a whole number of steps apart:
    the step is the smallest gap between distinct values that recurs (a median of the
    gaps no larger than twice the smallest, so one odd value does not set it). A
    continuous reading (more distinct values than half the samples) has none.
    """
    y = np.asarray(y, dtype=float)
    values = np.unique(y)
    if values.size < 3 or values.size > y.size / 2:
        return 0.0
    gaps = np.diff(values)
    gaps = gaps[gaps > 1e-12 * max(float(np.max(np.abs(values))), 1e-300)]
    if not gaps.size:
        return 0.0
    return float(np.median(gaps[gaps <= 2.0 * gaps.min()]))


def noise_level(y: np.ndarray, quantum: float = 0.0) -> float:
    """Standard deviation of the noise on samples ``y``, estimated from the data.

    Second differences remove a signal that is smooth at the sample rate and leave
    ``6 σ²`` of white noise; the median absolute deviation makes the estimate ignore
    the few samples at steps. The quantisation noise ``q²/12`` is a floor, with ``q``
    the declared ``quantum`` or, if none is declared, the `resolution` seen in the
    data: on a quantised reading the second differences are mostly zero, and a noise
    estimate of zero would give its residuals infinite weight.
    """
    y = np.asarray(y, dtype=float)
    d2 = np.diff(y, 2)
    mad = float(np.median(np.abs(d2 - np.median(d2)))) if d2.size else 0.0
    sigma = 1.4826 * mad / math.sqrt(6.0)
    floor = (quantum or resolution(y)) / math.sqrt(12.0)
    tiny = 1e-9 * max(float(np.max(np.abs(y))) if y.size else 0.0, 1e-30)
    return max(sigma, floor, tiny)


def structured_system(name: str, structure: Mapping[str, Any]) -> Any:
    """The system ``name`` with an experiment's ``[structure]`` applied.

    ``gate_logic`` replaces the bridge's gate table; ``saturation_current`` [A] puts the
    MOSFET conduction limit on S1 and S2 (`cosim.models.dampers.limit_conduction`).
    """
    from cosim.models import dampers, get_system

    system = get_system(name)
    if "gate_logic" in structure:
        system = system.with_gate_logic(structure["gate_logic"])
    if "saturation_current" in structure:
        system = dampers.limit_conduction(system, float(structure["saturation_current"]))
    return system


# -- synthetic data --------------------------------------------------------------------
def synthesize(
    folder: str | Path,
    system: str,
    *,
    n_experiments: int = 3,
    duration: float = 1.0,
    seed: int = 0,
    parameters: Mapping[str, float] | None = None,
    noise: Mapping[str, float] | None = None,
    sample_rate: float = 250.0,
    control_rate: float = 50.0,
    u1_range: tuple[float, float] = (-0.6, 0.6),
    u: float = 0.0,
    hold: tuple[float, float] = (0.2, 0.5),
    fidelity: str = "averaged",
    inputs: Mapping[str, float] | None = None,
    sensors: Mapping[str, Mapping[str, float]] | None = None,
    rest_states: Sequence[str] | None = None,
    structure: Mapping[str, Any] | None = None,
    quantum: Mapping[str, float] | None = None,
    jitter: float = 0.0,
    fit_sensors: Mapping[str, Sequence[str]] | None = None,
    u2_range: tuple[float, float] | None = None,
    declared: Sequence[str] = (),
) -> Path:
    """Write a synthetic data set: reaching moves of a model with known parameters.

    Every experiment holds random equilibrium commands ``u1`` (uniform in ``u1_range``
    [rad], each held ``hold`` [s]) at ``control_rate`` [Hz], simulates ``system`` with
    ``parameters`` (the truth), and records each signal of ``noise`` (name -> noise
    standard deviation [SI]) at ``sample_rate`` [Hz] with Gaussian noise, through the
    sensor of ``sensors`` (name -> {bias, gain, saturation} [SI]) when given. Other
    inputs are held at ``inputs`` (name -> value [SI]) and the damper command at ``u``.
    The states of ``rest_states`` (default: the mechanism's first) start at the first
    command, the others at the model's initial values. The experiment files declare
    the system, the commands and the initial state, not the truth.

    Like a real logger: ``structure`` (an experiment's ``[structure]`` table, written
    to the files and applied to the truth), ``quantum`` (name -> resolution [SI]: the
    readings are rounded to it and the files declare it), ``jitter`` (standard
    deviation of the sample instants about the ``sample_rate`` grid, as a fraction of
    its period [1]: the recorded times are the jittered ones), ``fit_sensors`` (name ->
    sensor fields the files mark ``"fit"``) and ``u2_range`` (the second input drawn
    per hold like ``u1`` [rad], else held at ``inputs``). The truth's parameters named
    in ``declared`` are written to the files' ``[parameters]`` (known hardware values).

    Returns
    -------
    pathlib.Path
        The data set directory (one sub-folder per experiment).
    """
    from cosim.simulation import simulate

    root = Path(folder)
    rng = np.random.default_rng(seed)
    noise = dict(noise or {"link.q": 0.01})
    fixed = dict(inputs or {})
    structure = dict(structure or {})
    truth = structured_system(system, structure).with_parameters(dict(parameters or {}))
    quantum = dict(quantum or {})
    rest = list(rest_states or [truth.mechanism.states[0].name])
    n_cmd = int(round(duration * control_rate))
    for k in range(n_experiments):
        cmd = np.empty(n_cmd)
        i = 0
        while i < n_cmd:
            n = max(int(rng.uniform(*hold) * control_rate), 1)
            cmd[i : i + n] = rng.uniform(*u1_range)
            i += n
        commands = {**{n: np.full(n_cmd, float(v)) for n, v in fixed.items()}, "u1": cmd}
        if u2_range is not None:
            # The pretension changes with the equilibrium, as in a planned reach.
            edges = np.flatnonzero(np.diff(cmd, prepend=np.nan) != 0)
            u2 = np.empty(n_cmd)
            for a, b in zip(edges, [*edges[1:], n_cmd], strict=True):
                u2[a:b] = rng.uniform(*u2_range)
            commands["u2"] = u2
        commands["u"] = np.full(n_cmd, float(u))
        init = {s: float(cmd[0]) for s in rest}
        res = simulate(
            truth,
            u=commands["u"],
            inputs={n: v for n, v in commands.items() if n != "u"},
            t_span=(0.0, duration),
            fidelity=fidelity,
            control_rate=control_rate,
            initial_state=init,
        )
        t_meas = np.arange(int(round(duration * sample_rate)) + 1) / sample_rate
        if jitter > 0:
            t_meas = t_meas + rng.normal(0.0, jitter / sample_rate, t_meas.size)
            t_meas = np.clip(np.sort(t_meas), 0.0, duration)
            t_meas[1:] = np.maximum(t_meas[1:], t_meas[:-1] + 1e-6 / sample_rate)
        exp = root / f"exp{k:02d}"
        exp.mkdir(parents=True, exist_ok=True)
        _write_csv(exp / "command.csv", {"t": np.arange(n_cmd) / control_rate, **commands})
        rec = {"time": t_meas}
        for name, sigma in noise.items():
            x = np.interp(t_meas, res.t, res[name])
            sens = Sensor(**(sensors or {}).get(name, {}))
            y = sens.apply(x) + rng.normal(0.0, sigma, x.size)
            if quantum.get(name):
                y = quantum[name] * np.round(y / quantum[name])
            rec[name.replace(".", "_")] = y
        _write_csv(exp / "record.csv", rec)
        columns = ", ".join(f'{n} = "{n}"' for n in commands)
        lines = [f'system = "{system}"', ""]
        if declared:
            lines += ["[parameters]", *(f'"{n}" = {truth.value(n)!r}' for n in declared), ""]
        if structure:
            lines += ["[structure]", *(f"{k} = {_toml_value(v)}" for k, v in structure.items())]
            lines.append("")
        lines += ["[inputs]", 'file = "command.csv"', 'time = "t"']
        lines += ['hold = "zoh"', f"columns = {{ {columns} }}", "", "[measured]"]
        lines += ['file = "record.csv"', 'time = "time"']
        for name in noise:
            unit = res.signals.get(name, "1")
            free = tuple((fit_sensors or {}).get(name, ()))
            extra = "".join(f', {f} = "fit"' for f in free)
            # A sensor field not fitted is declared: the files say what the sensor does.
            known = {f: v for f, v in (sensors or {}).get(name, {}).items() if f not in free}
            extra += "".join(f", {f} = {float(v)!r}" for f, v in known.items())
            if quantum.get(name):
                extra += f", quantum = {quantum[name]!r}"
            col = name.replace(".", "_")
            lines.append(f'"{name}" = {{ column = "{col}", unit = "{unit}"{extra} }}')
        lines += ["", "[initial_state]", *(f'"{s}" = {v!r}' for s, v in init.items())]
        (exp / EXPERIMENT_FILE).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return root


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    return repr(float(v))


def _write_csv(path: Path, cols: Mapping[str, np.ndarray]) -> None:
    names = list(cols)
    arr = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
    np.savetxt(path, arr, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
