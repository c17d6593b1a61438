"""Grid axes as a CLI user types them, and the Cartesian grid of a parameter study.

An axis is given by a short text specification:

``5``
    a single value;
``0.2,0.5,0.8``
    a list of values, kept in the order given;
``0:1:0.1``
    ``START:STOP:STEP``, like `numpy.arange` but inclusive of ``STOP`` and computed in
    decimal arithmetic, so ``0:1:0.1`` is exactly the 11 values 0.0, 0.1, ..., 1.0;
``1e-3:1e-2:lin:5``
    ``START:STOP:lin:N``, N evenly spaced values including both ends;
``100:100000:log:13``
    ``START:STOP:log:N``, N log-spaced values including both ends (bounds > 0).

`Grid` holds the ordered axes, iterates the points of their Cartesian product and gives
each point a stable identifier (`point_id`), used by the sweep engine to name the stored
result of a point and to recognise it when a sweep is resumed.
"""

from __future__ import annotations

import hashlib
import json
import keyword
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from itertools import product
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cosim.errors import ParameterError

__all__ = [
    "ACCEPTED_FORMS",
    "MAX_AXIS_POINTS",
    "AxisSpecError",
    "Grid",
    "parse_axis",
    "point_id",
]

ACCEPTED_FORMS = "VALUE | V1,V2,... | START:STOP:STEP | START:STOP:lin:N | START:STOP:log:N"

#: Upper bound on the number of values of one axis: a typo such as ``0:1e6:1e-6`` should
#: fail at once instead of allocating a grid that can never be computed.
MAX_AXIS_POINTS = 1_000_000

# Values are compared and hashed after rounding to this many significant digits, so that
# 0.1 + 0.2 and 0.3, or a value computed on another platform, name the same point.
_SIGNIFICANT_DIGITS = 12


class AxisSpecError(ParameterError):
    """An axis specification cannot be parsed or describes an invalid axis."""


def _fail(name: str, spec: str, reason: str) -> AxisSpecError:
    return AxisSpecError(
        f"axis {name!r}: bad spec {spec!r} ({reason}); accepted forms: {ACCEPTED_FORMS}"
    )


def _round(value: float) -> float:
    """Round to the significant digits used for comparison (and turn -0.0 into 0.0)."""
    return float(f"{value:.{_SIGNIFICANT_DIGITS}g}") + 0.0


def _key(value: Any) -> str:
    """Canonical text of a coordinate value: equal for values equal after rounding."""
    return f"{float(value) + 0.0:.{_SIGNIFICANT_DIGITS}g}"


def _parse_number(name: str, spec: str, text: str, what: str, number: type = float) -> Any:
    """``text`` as a finite ``number`` (float, or Decimal for exact steps)."""
    text = text.strip()
    try:
        value = number(text)
    except (ValueError, InvalidOperation):
        raise _fail(name, spec, f"{what} {text!r} is not a number") from None
    if not (value.is_finite() if isinstance(value, Decimal) else math.isfinite(value)):
        raise _fail(name, spec, f"{what} {text!r} is not finite")
    return value


def _parse_count(name: str, spec: str, text: str) -> int:
    try:
        count = int(text.strip())
    except ValueError:
        raise _fail(name, spec, f"count {text.strip()!r} is not an integer") from None
    if count < 1:
        raise _fail(name, spec, f"count {count} is < 1")
    if count > MAX_AXIS_POINTS:
        raise _fail(name, spec, f"count {count} is > {MAX_AXIS_POINTS}")
    return count


def _check_unique(name: str, spec: str, values: np.ndarray) -> np.ndarray:
    keys = [_key(v) for v in values]
    if len(set(keys)) != len(keys):
        raise _fail(name, spec, "values repeat")
    return values


def _parse_step(name: str, spec: str, parts: list[str]) -> np.ndarray:
    # Decimal arithmetic: 0:1:0.1 must give 1.0 as its last value and 0.3 as float("0.3"),
    # which float arithmetic (numpy.arange) does not guarantee.
    start = _parse_number(name, spec, parts[0], "start", Decimal)
    stop = _parse_number(name, spec, parts[1], "stop", Decimal)
    step = _parse_number(name, spec, parts[2], "step", Decimal)
    if step <= 0:
        raise _fail(name, spec, "step must be > 0")
    if stop < start:
        raise _fail(name, spec, "stop < start")
    # A stop a hair below a multiple of the step (typed with rounding) still counts.
    count = int((stop - start) / step + Decimal("1e-9")) + 1
    if count > MAX_AXIS_POINTS:
        raise _fail(name, spec, f"{count} values is > {MAX_AXIS_POINTS}")
    return np.array([float(start + i * step) for i in range(count)])


def _parse_spaced(name: str, spec: str, parts: list[str]) -> np.ndarray:
    start = _parse_number(name, spec, parts[0], "start")
    stop = _parse_number(name, spec, parts[1], "stop")
    kind = parts[2].strip().lower()
    count = _parse_count(name, spec, parts[3])
    if stop < start:
        raise _fail(name, spec, "stop < start")
    if kind == "log" and (start <= 0 or stop <= 0):
        raise _fail(name, spec, "log bounds must be > 0")
    if count == 1 and start != stop:
        raise _fail(name, spec, "count 1 needs start == stop")
    if count > 1 and start == stop:
        raise _fail(name, spec, "start == stop needs count 1")
    values = (np.geomspace if kind == "log" else np.linspace)(start, stop, count)
    # Rounded so that the values (and the point identifiers derived from them) do not
    # depend on the last bits of the platform's exp/log.
    return _check_unique(name, spec, np.array([_round(v) for v in values]))


def parse_axis(name: str, spec: str) -> np.ndarray:
    """Parse the specification of one grid axis.

    Parameters
    ----------
    name : str
        Name of the axis, used in error messages only.
    spec : str
        ``VALUE``, ``V1,V2,...``, ``START:STOP:STEP``, ``START:STOP:lin:N`` or
        ``START:STOP:log:N`` (see the module docstring).

    Returns
    -------
    numpy.ndarray
        The axis values, 1-D float64, in the order given (ascending for ranges).

    Raises
    ------
    AxisSpecError
        A `ValueError` with a one-line message naming the axis, the spec and the accepted
        forms, on an empty spec, a non-number, NaN or infinity, a step <= 0, log bounds
        <= 0, a count < 1, stop < start or repeated values.
    """
    if not isinstance(spec, str):
        raise _fail(name, str(spec), f"expected a string, got {type(spec).__name__}")
    text = spec.strip()
    if not text:
        raise _fail(name, spec, "empty")
    if "," in text:
        items = text.split(",")
        if any(not item.strip() for item in items):
            raise _fail(name, spec, "empty list item")
        values = np.array([_parse_number(name, spec, item, "value") for item in items])
        return _check_unique(name, spec, values)
    if ":" in text:
        parts = text.split(":")
        if len(parts) == 3:
            return _parse_step(name, spec, parts)
        if len(parts) == 4 and parts[2].strip().lower() in ("lin", "log"):
            return _parse_spaced(name, spec, parts)
        raise _fail(name, spec, "not a known range form")
    return np.array([_parse_number(name, spec, text, "value")])


def point_id(point: Mapping[str, Any]) -> str:
    """Stable identifier of a grid point.

    Parameters
    ----------
    point : Mapping[str, float]
        Axis name to coordinate value.

    Returns
    -------
    str
        16 hexadecimal digits of the SHA-256 of the names and the values rounded to 12
        significant digits. It does not depend on the order of the names, on the process
        or on the run (unlike `hash`), and ``-0.0``, ``0.0`` and ``0`` give the same id.
    """
    canonical = json.dumps(sorted((str(k), _key(v)) for k, v in point.items()))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class Grid:
    """Ordered axes of a parameter study and the Cartesian product of their values.

    Parameters
    ----------
    axes : Mapping[str, ArrayLike]
        Axis name to values, in the order of the grid dimensions. Names must be Python
        identifiers (they are passed as keyword arguments); values are 1-D, numeric, finite
        and distinct after rounding to 12 significant digits.
    units : Mapping[str, str], optional
        Axis name to unit text (for example ``"Hz"``); axes without one have unit ``""``.

    Examples
    --------
    >>> grid = Grid.from_specs({"f_pwm": "100:1000:log:2", "duty": "0.2,0.8"},
    ...                        units={"f_pwm": "Hz"})
    >>> grid.shape, grid.size
    ((2, 2), 4)
    >>> next(grid.points())
    {'f_pwm': 100.0, 'duty': 0.2}
    """

    axes: Mapping[str, ArrayLike]
    units: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.axes:
            raise ParameterError("grid: needs at least one axis")
        axes: dict[str, np.ndarray] = {}
        for name, raw in self.axes.items():
            if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
                raise ParameterError(f"grid: axis name {name!r} is not a Python identifier")
            values = np.array(raw, copy=True)
            if values.ndim == 0:
                values = values.reshape(1)
            if values.ndim != 1 or values.size == 0:
                raise ParameterError(f"grid: axis {name!r} must be 1-D and non-empty")
            if values.dtype.kind not in "iuf":
                raise ParameterError(
                    f"grid: axis {name!r} must be numeric, got dtype {values.dtype}"
                )
            if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
                raise ParameterError(f"grid: axis {name!r} has NaN or infinite values")
            keys = [_key(v) for v in values]
            if len(set(keys)) != len(keys):
                raise ParameterError(f"grid: axis {name!r} has repeated values")
            values.flags.writeable = False
            axes[name] = values
        units = dict(self.units)
        unknown = sorted(set(units) - set(axes))
        if unknown:
            raise ParameterError(f"grid: units given for unknown axes {unknown}")
        for name, unit in units.items():
            if not isinstance(unit, str):
                raise ParameterError(f"grid: unit of axis {name!r} must be a string")
        # Frozen dataclass: normalised copies replace the caller's (mutable) mappings.
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "units", {name: units.get(name, "") for name in axes})
        object.__setattr__(
            self, "_index", {n: {k: i for i, k in enumerate(map(_key, v))} for n, v in axes.items()}
        )

    @classmethod
    def from_specs(
        cls, specs: Mapping[str, str], *, units: Mapping[str, str] | None = None
    ) -> Grid:
        """Build a grid from axis specifications (see `parse_axis`).

        Parameters
        ----------
        specs : Mapping[str, str]
            Axis name to specification, in the order of the grid dimensions.
        units : Mapping[str, str], optional
            Axis name to unit text.
        """
        return cls({name: parse_axis(name, spec) for name, spec in specs.items()}, units or {})

    @property
    def names(self) -> tuple[str, ...]:
        """Axis names, in dimension order."""
        return tuple(self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of values of each axis."""
        return tuple(len(v) for v in self.axes.values())

    @property
    def size(self) -> int:
        """Number of points of the grid."""
        return math.prod(self.shape)

    def __len__(self) -> int:
        return self.size

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Grid):
            return NotImplemented
        return (
            self.names == other.names
            and self.units == other.units
            and all(np.array_equal(self.axes[n], other.axes[n]) for n in self.names)
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays: equal grids need not hash

    def points(self) -> Iterator[dict[str, Any]]:
        """Iterate the points, last axis fastest (C order, like `numpy.ndindex`).

        Yields
        ------
        dict[str, float]
            Axis name to a Python scalar (float, or int for an integer axis).
        """
        names = self.names
        for combo in product(*(v.tolist() for v in self.axes.values())):
            yield dict(zip(names, combo, strict=True))

    def point_id(self, point: Mapping[str, Any]) -> str:
        """Stable identifier of a point of this grid (see the module function `point_id`).

        Raises
        ------
        ValueError
            The point's names are not the grid's axis names.
        """
        if set(point) != set(self.axes):
            raise ParameterError(
                f"grid: point names {sorted(point)} are not the axis names {sorted(self.axes)}"
            )
        return point_id(point)

    def index(self, point: Mapping[str, Any]) -> tuple[int, ...]:
        """N-D index of a point (values matched after rounding).

        Raises
        ------
        KeyError
            A coordinate is not a value of its axis.
        """
        index: dict[str, dict[str, int]] = self._index  # type: ignore[attr-defined]
        return tuple(index[name][_key(point[name])] for name in self.names)

    def issuperset(self, other: Grid) -> bool:
        """Whether every point of `other` is a point of this grid.

        True when both have the same axis names (in any order) and each axis of `other`
        has only values of the same axis here (after rounding).
        """
        return set(self.names) == set(other.names) and not self.missing_values(other)

    def missing_values(self, other: Grid) -> dict[str, list[Any]]:
        """Values of the axes of `other` that the same axis of this grid lacks.

        Axes of `other` that this grid does not have are reported with all their values.
        """
        index: dict[str, dict[str, int]] = self._index  # type: ignore[attr-defined]
        missing = {
            n: [v for v in other.axes[n].tolist() if _key(v) not in index.get(n, {})]
            for n in other.names
        }
        return {n: v for n, v in missing.items() if v}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: ``{"axes": [{"name", "values", "unit"}, ...]}``."""
        return {
            "axes": [
                {"name": n, "values": v.tolist(), "unit": self.units[n]}
                for n, v in self.axes.items()
            ]
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Grid:
        """Inverse of `to_dict`."""
        axes = data["axes"]
        return cls(
            {a["name"]: a["values"] for a in axes}, {a["name"]: a.get("unit", "") for a in axes}
        )
