"""The sweep store: one folder per sweep, one Parquet file per finished point.

Store layout
------------
A store is a directory::

    store/
        manifest.json          grid (axes, values, units), result units, format version
        points/<point_id>.parquet
                               one file per finished point: point_id, coordinates,
                               results, wall_time [s], status ("ok"/"error"), error,
                               traceback

Why one small Parquet file per point:

* Append-friendly and crash-safe. A point is written to a temporary name and moved into
  place with `os.replace`, which is atomic, so a Ctrl-C or a kill of the sweep leaves
  every finished point complete and nothing half-written. Nothing is ever rewritten, so
  there is no shared file to corrupt and no lock between the writer and a reader.
* Resumable. On a re-run the ``points/`` listing tells which points are done; points
  with status ``"ok"`` are skipped, failed ones are tried again.
* Typed and portable. Parquet keeps float64 exactly and the column types, unlike CSV,
  and opens with plain ``pandas.read_parquet`` (one file, or the ``points/`` folder as a
  dataset when all points share their columns) without this package.
* Labelled N-D on demand. `SweepResult.to_xarray` assembles the points into an
  `xarray.Dataset` with one dimension per grid axis and units in the attributes, which
  can be saved as netCDF/Zarr for plotting; the per-point files stay the source of truth.

Temporary files start with ``.`` so that readers (including pyarrow datasets) skip them.
"""

from __future__ import annotations

import json
import math
import os
import uuid
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.errors import CosimError
from cosim.studies.grid import Grid

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr

__all__ = [
    "FORMAT_VERSION",
    "RESERVED_COLUMNS",
    "PointError",
    "StoreMismatchError",
    "SweepResult",
    "load_sweep",
    "with_unit_headers",
]


FORMAT_VERSION = 1


FORMAT_NAME = "cosim-sweep"


MANIFEST = "manifest.json"


POINTS = "points"


#: Columns of a point file besides the coordinates and the results.
RESERVED_COLUMNS = ("point_id", "wall_time", "status", "error", "traceback")


class StoreMismatchError(CosimError, ValueError):
    """The store holds a sweep whose grid is not contained in the requested grid."""


@dataclass(frozen=True)
class PointError:
    """A point whose evaluation raised an exception."""

    point_id: str
    point: dict[str, Any]
    message: str
    traceback: str = field(default="", repr=False)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_point(points_dir: Path, record: Mapping[str, Any]) -> None:
    """Store one point's record as ``<point_id>.parquet``, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([dict(record)])
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    _write_atomic(points_dir / f"{record['point_id']}.parquet", sink.getvalue().to_pybytes())


def _read_point(path: Path) -> dict[str, Any] | None:
    import pyarrow.parquet as pq

    try:
        rows = pq.read_table(path).to_pylist()
    except Exception as exc:  # unreadable file: recompute the point rather than fail
        warnings.warn(f"ignoring unreadable point file {path}: {exc}", RuntimeWarning, stacklevel=3)
        return None
    if len(rows) != 1 or rows[0].get("point_id") != path.stem or "status" not in rows[0]:
        warnings.warn(f"ignoring malformed point file {path}", RuntimeWarning, stacklevel=3)
        return None
    return rows[0]


def read_points(points_dir: Path) -> dict[str, dict[str, Any]]:
    """Every readable point record of the folder, by point id (unreadable files warn)."""
    from concurrent.futures import ThreadPoolExecutor

    paths = sorted(p for p in points_dir.glob("*.parquet") if not p.name.startswith("."))
    if not paths:
        return {}
    # Parquet decoding releases the GIL: threads make reading thousands of files faster.
    with ThreadPoolExecutor(max_workers=min(8, len(paths))) as pool:
        rows = list(pool.map(_read_point, paths))
    return {row["point_id"]: row for row in rows if row is not None}


def _read_manifest(store: Path) -> dict[str, Any]:
    path = store / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{store} is not a sweep store: no {MANIFEST}") from None
    except json.JSONDecodeError as exc:
        raise StoreMismatchError(f"{path} is not valid JSON: {exc}") from None
    if manifest.get("format") != FORMAT_NAME or manifest.get("format_version") != FORMAT_VERSION:
        raise StoreMismatchError(
            f"{path}: format {manifest.get('format')!r} version "
            f"{manifest.get('format_version')!r}, this version reads {FORMAT_NAME!r} "
            f"version {FORMAT_VERSION}"
        )
    return manifest


def _merge_units(old: Mapping[str, str], new: Mapping[str, str], what: str) -> dict[str, str]:
    merged = dict(old)
    for name, unit in new.items():
        if unit and merged.get(name) and merged[name] != unit:
            raise StoreMismatchError(
                f"{what} {name!r}: unit {unit!r} differs from the store's {merged[name]!r}"
            )
        if unit or name not in merged:
            merged[name] = unit
    return merged


def _function_name(function: Callable[..., Any]) -> str:
    inner = getattr(function, "func", function)  # functools.partial
    return f"{getattr(inner, '__module__', '?')}.{getattr(inner, '__qualname__', repr(inner))}"


def open_store(
    store: Path, grid: Grid, units: Mapping[str, str], function: Callable[..., Any]
) -> tuple[Grid, dict[str, str]]:
    """Create or check the store; return the grid and result units it now records."""
    if (store / MANIFEST).exists():
        manifest = _read_manifest(store)
        old = Grid.from_dict(manifest)
        if set(old.names) != set(grid.names):
            raise StoreMismatchError(
                f"store {store} holds a sweep over axes {list(old.names)}, not "
                f"{list(grid.names)}: use another store"
            )
        missing = grid.missing_values(old)
        if missing:
            shown = {n: v[:5] + (["..."] if len(v) > 5 else []) for n, v in missing.items()}
            raise StoreMismatchError(
                f"store {store} holds a different grid: the new grid lacks its values "
                f"{shown} (a stored grid can only grow): include them or use another store"
            )
        axis_units = _merge_units(old.units, grid.units, "axis")
        grid = Grid(grid.axes, {n: axis_units.get(n, "") for n in grid.names})
        result_units = _merge_units(manifest.get("result_units", {}), units, "result")
        created = manifest.get("created", _now())
    else:
        if store.exists() and not store.is_dir():
            raise NotADirectoryError(f"store {store} exists and is not a directory")
        if store.exists() and any(store.iterdir()):
            raise StoreMismatchError(
                f"store {store} is a non-empty directory without {MANIFEST}: use another store"
            )
        result_units, created = dict(units), _now()
    (store / POINTS).mkdir(parents=True, exist_ok=True)
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        **grid.to_dict(),
        "result_units": result_units,
        "function": _function_name(function),
        "created": created,
        "updated": _now(),
    }
    _write_atomic(store / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
    return grid, result_units


@dataclass(frozen=True, eq=False)
class SweepResult:
    """Points of a sweep, as stored.

    Attributes
    ----------
    store : pathlib.Path
        The store directory.
    grid : Grid
        The grid of the sweep (the store's grid, with units).
    result_units : Mapping[str, str]
        Result name to unit text.
    wall_time : float
        Elapsed seconds of the `run_sweep` call; NaN for `load_sweep`.
    skipped : int
        Points found already done in the store and not recomputed.
    computed : int
        Points evaluated by this call (ok or error).
    records : tuple of dict
        One record per stored point, in grid order (the rows of `to_pandas`).
    """

    store: Path
    grid: Grid
    result_units: Mapping[str, str]
    wall_time: float
    skipped: int = 0
    computed: int = 0
    records: tuple[dict[str, Any], ...] = field(default=(), repr=False)

    @property
    def result_names(self) -> tuple[str, ...]:
        """Names of the results, in order of first appearance."""
        skip = {*self.grid.names, *RESERVED_COLUMNS}
        names = dict.fromkeys(k for r in self.records for k in r if k not in skip)
        return tuple(names)

    @property
    def errors(self) -> tuple[PointError, ...]:
        """The points whose evaluation raised, with their messages."""
        return tuple(
            PointError(
                r["point_id"],
                {n: r[n] for n in self.grid.names},
                r.get("error") or "",
                r.get("traceback") or "",
            )
            for r in self.records
            if r["status"] != "ok"
        )

    @property
    def missing(self) -> int:
        """Number of grid points without a stored record (interrupted sweep)."""
        return self.grid.size - len(self.records)

    def to_pandas(self) -> pd.DataFrame:
        """One row per stored point, in grid order.

        Columns: ``point_id``, the axes, the results (NaN where a point failed),
        ``wall_time`` [s], ``status``, ``error`` and ``traceback``.
        """
        import pandas as pd

        results = list(self.result_names)
        columns = ["point_id", *self.grid.names, *results, *RESERVED_COLUMNS[1:]]
        frame = pd.DataFrame.from_records(list(self.records), columns=columns)
        for name in results:
            frame[name] = frame[name].astype("float64")
        frame.attrs["units"] = self.column_units()
        return frame

    def column_units(self) -> dict[str, str]:
        """The unit of every numeric column of `to_pandas`: axes, results, ``wall_time``."""
        return {**self.grid.units, **self.result_units, "wall_time": "s"}

    def to_xarray(self) -> xr.Dataset:
        """The results as an N-D labelled dataset.

        Returns
        -------
        xarray.Dataset
            One dimension per grid axis (coordinates = axis values), one float64
            variable per result plus ``wall_time``, NaN where a point is missing or
            failed. ``attrs["units"]`` is set on every variable and coordinate (``""``
            when unknown).
        """
        import xarray as xr

        shape = self.grid.shape
        names = [*self.result_names, "wall_time"]
        data = {name: np.full(shape, np.nan) for name in names}
        for record in self.records:
            index = self.grid.index(record)
            ok = record["status"] == "ok"
            for name in names:
                value = record.get(name)
                if value is not None and (ok or name == "wall_time"):
                    data[name][index] = value
        dims = self.grid.names
        units = {**self.result_units, "wall_time": "s"}
        counts = [r["status"] for r in self.records]
        return xr.Dataset(
            {n: (dims, data[n], {"units": units.get(n, "")}) for n in names},
            coords={
                n: (n, np.asarray(v), {"units": self.grid.units[n]})
                for n, v in self.grid.axes.items()
            },
            attrs={
                "store": str(self.store),
                "format_version": FORMAT_VERSION,
                "points_ok": counts.count("ok"),
                "points_error": len(counts) - counts.count("ok"),
                "points_missing": self.missing,
            },
        )


def with_unit_headers(frame: pd.DataFrame, units: Mapping[str, str]) -> pd.DataFrame:
    """``frame`` with every column that has a unit renamed ``name [unit]`` (for CSV).

    Columns without a unit (``status``, ``point_id``, text) keep their names.
    """
    return frame.rename(columns={c: f"{c} [{units[c]}]" for c in frame.columns if units.get(c)})


def collect(
    store: Path,
    grid: Grid,
    result_units: Mapping[str, str],
    records: Mapping[str, dict[str, Any]],
    **kwargs: Any,
) -> SweepResult:
    """The `SweepResult` of ``records`` (by point id), in grid order."""
    ordered = tuple(records[pid] for p in grid.points() if (pid := grid.point_id(p)) in records)
    return SweepResult(store, grid, dict(result_units), records=ordered, **kwargs)


def load_sweep(store: str | os.PathLike[str]) -> SweepResult:
    """Open a sweep store written by `run_sweep`, finished or not.

    Parameters
    ----------
    store : path-like
        The store directory.

    Returns
    -------
    SweepResult
        With ``wall_time`` NaN and ``skipped == computed == 0``.
    """
    store = Path(store)
    manifest = _read_manifest(store)
    grid = Grid.from_dict(manifest)
    records = read_points(store / POINTS)
    return collect(store, grid, manifest.get("result_units", {}), records, wall_time=math.nan)
