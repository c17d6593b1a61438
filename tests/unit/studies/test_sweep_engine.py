"""The generic sweep engine: storage, resume, errors and the three executors.

The functions swept are module-level so that worker processes can import them. Calls are
counted through files written in a temporary folder, never through globals, because the
calls happen in other processes.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import types
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from cosim.studies.grid import Grid
from cosim.studies.sweep_engine import PointErrorWarning, SweepAborted, run_sweep
from cosim.studies.sweep_store import RESERVED_COLUMNS, StoreMismatchError, load_sweep

# Worker processes unpickle the functions below by importing this module by its name:
# make its import root reachable whatever the import mode pytest used (appended, so that
# it never shadows an installed package).
_IMPORT_ROOT = str(Path(__file__).resolve().parents[__name__.count(".")])
if _IMPORT_ROOT not in sys.path:
    sys.path.append(_IMPORT_ROOT)

A_VALUES = [1.0, 2.0, 3.0]
B_VALUES = [0.5, 10.0, 20.0, 40.0]
UNITS = {"y": "m^2", "z": "m"}


def make_grid(a=A_VALUES, b=B_VALUES) -> Grid:
    return Grid({"a": a, "b": b}, units={"a": "m", "b": "m"})


# --------------------------------------------------------------------------------------
# Functions swept (module level: picklable by reference)


def analytic(a: float, b: float) -> dict[str, float]:
    return {"y": a * b, "z": a + b}


def counted(
    a: float,
    b: float,
    *,
    calls: str,
    interrupt_after: int | None = None,
    fail_at: tuple[float, float] | None = None,
) -> dict[str, float]:
    """`analytic`, leaving one file per call in `calls`.

    With `interrupt_after`, the calls after that many raise KeyboardInterrupt, as a
    Ctrl-C in the middle of a sweep does.
    """
    folder = Path(calls)
    (folder / f"{a!r}_{b!r}_{uuid.uuid4().hex}").touch()
    if interrupt_after is not None and len(os.listdir(folder)) > interrupt_after:
        raise KeyboardInterrupt
    if fail_at is not None and (a, b) == fail_at:
        raise ValueError(f"no convergence at a={a}, b={b}")
    return analytic(a, b)


def run_counted(calls, grid, store, *, interrupt_after=None, **options):
    """`run_sweep` of `counted` (calls recorded in ``calls``), without a progress bar."""
    function = functools.partial(counted, calls=str(calls), interrupt_after=interrupt_after)
    return run_sweep(function, grid, store, progress=False, **options)


def calls_per_point(calls: Path) -> dict[tuple[float, float], int]:
    counts: dict[tuple[float, float], int] = {}
    for name in os.listdir(calls):
        a, b, _ = name.split("_")
        key = (float(a), float(b))
        counts[key] = counts.get(key, 0) + 1
    return counts


def returns_bad_results(a: float, b: float) -> dict:
    if a == 1.0:
        return [a, b]  # not a mapping
    if a == 2.0:
        return {"a": 1.0}  # clashes with an axis
    return {"y": np.array([1.0, 2.0])}  # not a scalar


def dies_at(a: float, b: float, *, a_dead: float) -> dict[str, float]:
    if a == a_dead:
        os._exit(3)  # a crash of the simulator (segfault, OOM kill) as the pool sees it
    return analytic(a, b)


def calls_dir(tmp_path: Path, name: str) -> Path:
    folder = tmp_path / name
    folder.mkdir()
    return folder


def stored_ids(store: Path) -> set[str]:
    return {p.stem for p in (store / "points").glob("*.parquet")}


def comparable(result) -> pd.DataFrame:
    """The frame of a sweep without what legitimately differs between runs."""
    return result.to_pandas().drop(columns=["wall_time", "traceback"])


def assert_analytic(result, grid: Grid) -> None:
    frame = result.to_pandas()
    assert len(frame) == grid.size
    assert (frame["status"] == "ok").all()
    assert (frame["error"] == "").all()
    expected = [(p["a"], p["b"]) for p in grid.points()]
    assert list(zip(frame["a"], frame["b"], strict=True)) == expected
    # a * b and a + b are exact in float64 for these values: compare exactly.
    assert frame["y"].tolist() == [a * b for a, b in expected]
    assert frame["z"].tolist() == [a + b for a, b in expected]


# --------------------------------------------------------------------------------------
# Values, layout, formats


def test_serial_sweep_gives_the_analytic_values_in_pandas_and_xarray(tmp_path):
    grid = make_grid()
    result = run_sweep(
        analytic, grid, tmp_path / "s", executor="serial", progress=False, units=UNITS
    )
    assert (result.skipped, result.computed, result.missing, result.errors) == (0, 12, 0, ())
    assert np.isfinite(result.wall_time)
    assert result.store == tmp_path / "s"
    assert_analytic(result, grid)
    frame = result.to_pandas()
    assert list(frame.columns) == ["point_id", "a", "b", "y", "z", *RESERVED_COLUMNS[1:]]
    assert frame["point_id"].tolist() == [grid.point_id(p) for p in grid.points()]

    ds = result.to_xarray()
    assert isinstance(ds, xr.Dataset)
    assert ds["y"].dims == ("a", "b") and ds.sizes == {"a": 3, "b": 4}
    assert ds["a"].values.tolist() == A_VALUES and ds["b"].values.tolist() == B_VALUES
    a, b = np.meshgrid(A_VALUES, B_VALUES, indexing="ij")
    np.testing.assert_array_equal(ds["y"].values, a * b)
    np.testing.assert_array_equal(ds["z"].values, a + b)
    assert ds["y"].sel(a=2.0, b=40.0).item() == 80.0
    assert {n: ds[n].attrs["units"] for n in ("a", "b", "y", "z", "wall_time")} == {
        "a": "m",
        "b": "m",
        "y": "m^2",
        "z": "m",
        "wall_time": "s",
    }
    assert ds.attrs["points_ok"] == 12 and ds.attrs["points_missing"] == 0


def test_store_holds_a_manifest_and_one_plain_parquet_file_per_point(tmp_path):
    store = tmp_path / "s"
    grid = make_grid()
    run_sweep(analytic, grid, store, executor="serial", progress=False, units=UNITS)

    manifest = json.loads((store / "manifest.json").read_text())
    assert manifest["format"] == "cosim-sweep" and manifest["format_version"] == 1
    assert manifest["axes"] == [
        {"name": "a", "values": A_VALUES, "unit": "m"},
        {"name": "b", "values": B_VALUES, "unit": "m"},
    ]
    assert manifest["result_units"] == UNITS
    assert manifest["function"].endswith(".analytic")

    files = sorted((store / "points").iterdir())
    assert [f.name for f in files] == sorted(f"{grid.point_id(p)}.parquet" for p in grid.points())
    one = pd.read_parquet(store / "points" / f"{grid.point_id({'a': 3.0, 'b': 20.0})}.parquet")
    assert one.shape[0] == 1
    row = one.iloc[0]
    assert (row["a"], row["b"], row["y"], row["z"], row["status"]) == (3.0, 20.0, 60.0, 23.0, "ok")
    folder = pd.read_parquet(store / "points").sort_values(["a", "b"], ignore_index=True)
    assert folder["y"].tolist() == [a * b for a in A_VALUES for b in B_VALUES]


def test_load_sweep_reads_back_what_run_sweep_returned(tmp_path):
    result = run_sweep(analytic, make_grid(), tmp_path / "s", executor="serial", progress=False)
    loaded = load_sweep(tmp_path / "s")
    pd.testing.assert_frame_equal(loaded.to_pandas(), result.to_pandas())
    xr.testing.assert_identical(loaded.to_xarray(), result.to_xarray())
    assert loaded.grid == result.grid
    assert np.isnan(loaded.wall_time) and loaded.skipped == loaded.computed == 0
    with pytest.raises(FileNotFoundError, match="not a sweep store"):
        load_sweep(tmp_path / "nothing")


# --------------------------------------------------------------------------------------
# Interruption and resume


def test_interrupt_then_resume_computes_only_the_missing_points(tmp_path):
    store, grid = tmp_path / "s", make_grid()
    first = calls_dir(tmp_path, "first")
    with pytest.raises(KeyboardInterrupt):
        run_counted(first, grid, store, interrupt_after=5, executor="serial")
    assert len(stored_ids(store)) == 5  # every finished point is on disk
    partial = load_sweep(store)
    assert partial.missing == 7 and len(partial.records) == 5
    assert int(partial.to_xarray()["y"].notnull().sum()) == 5
    done = {(r["a"], r["b"]) for r in partial.records}

    second = calls_dir(tmp_path, "second")
    result = run_counted(second, grid, store, executor="serial")
    assert (result.skipped, result.computed) == (5, 7)
    counts = calls_per_point(second)
    assert set(counts).isdisjoint(done)  # finished points were not recomputed
    assert set(counts) | done == {(p["a"], p["b"]) for p in grid.points()}
    assert all(n == 1 for n in counts.values())
    assert_analytic(result, grid)


def test_interrupt_in_worker_processes_then_resume(tmp_path):
    store, grid = tmp_path / "s", make_grid()
    first = calls_dir(tmp_path, "first")
    with pytest.raises(KeyboardInterrupt):
        run_counted(first, grid, store, interrupt_after=4, executor="processes", workers=2)
    done = {(r["a"], r["b"]) for r in load_sweep(store).records}
    assert 0 < len(done) < grid.size

    second = calls_dir(tmp_path, "second")
    result = run_counted(second, grid, store, executor="processes", workers=2)
    counts = calls_per_point(second)
    assert set(counts).isdisjoint(done)
    assert len(counts) == grid.size - len(done) and all(n == 1 for n in counts.values())
    assert (result.skipped, result.computed) == (len(done), grid.size - len(done))
    assert_analytic(result, grid)


def test_partial_grid_then_superset_grid_reuses_the_stored_points(tmp_path):
    store = tmp_path / "s"
    first, second = calls_dir(tmp_path, "first"), calls_dir(tmp_path, "second")
    small = make_grid(a=[2.0, 1.0])
    run_counted(first, small, store, executor="processes", workers=2)
    assert len(calls_per_point(first)) == 8

    grid = make_grid()
    result = run_counted(second, grid, store, executor="processes", workers=2)
    assert (result.skipped, result.computed) == (8, 4)
    assert set(calls_per_point(second)) == {(3.0, b) for b in B_VALUES}
    assert_analytic(result, grid)
    assert load_sweep(store).grid == grid  # the manifest grew with the grid


def test_temporary_and_corrupt_point_files_are_ignored_and_recomputed(tmp_path):
    store, grid = tmp_path / "s", make_grid()
    run_sweep(analytic, grid, store, executor="serial", progress=False)
    victim = store / "points" / f"{grid.point_id({'a': 1.0, 'b': 0.5})}.parquet"
    victim.write_bytes(b"PAR1 truncated by a crash")
    (store / "points" / f".{victim.name}.123.abcd.tmp").write_bytes(b"half written")

    with pytest.warns(RuntimeWarning, match="unreadable point file"):
        partial = load_sweep(store)
    assert partial.missing == 1
    calls = calls_dir(tmp_path, "calls")
    with pytest.warns(RuntimeWarning, match="unreadable point file"):
        result = run_counted(calls, grid, store, executor="serial")
    assert calls_per_point(calls) == {(1.0, 0.5): 1}
    assert_analytic(result, grid)


# --------------------------------------------------------------------------------------
# Errors


@pytest.mark.parametrize("executor", ["serial", "processes"])
def test_an_error_in_one_point_is_recorded_and_the_others_finish(tmp_path, executor):
    store, grid = tmp_path / "s", make_grid()
    calls = calls_dir(tmp_path, "calls")
    failing = functools.partial(counted, calls=str(calls), fail_at=(2.0, 10.0))
    with pytest.warns(PointErrorWarning, match="1 of 12 sweep points failed"):
        result = run_sweep(failing, grid, store, executor=executor, workers=2, progress=False)

    assert len(result.errors) == 1
    error = result.errors[0]
    assert error.point == {"a": 2.0, "b": 10.0}
    assert error.point_id == grid.point_id({"a": 2.0, "b": 10.0})
    assert error.message == "ValueError: no convergence at a=2.0, b=10.0"
    assert "Traceback" in error.traceback and "no convergence" in error.traceback
    frame = result.to_pandas().set_index(["a", "b"])
    assert frame.loc[(2.0, 10.0), "status"] == "error"
    assert np.isnan(frame.loc[(2.0, 10.0), "y"])
    ok = frame.drop(index=(2.0, 10.0))
    assert (ok["status"] == "ok").all() and len(ok) == 11
    assert (ok["y"] == [a * b for a, b in ok.index]).all()
    ds = result.to_xarray()
    assert np.isnan(ds["y"].sel(a=2.0, b=10.0).item())
    assert int(ds["y"].notnull().sum()) == 11 and ds.attrs["points_error"] == 1
    stored = pd.read_parquet(store / "points" / f"{error.point_id}.parquet").iloc[0]
    assert stored["status"] == "error" and stored["error"] == error.message
    assert load_sweep(store).errors == result.errors

    # Failed points are not "done": a re-run retries exactly them.
    retry = calls_dir(tmp_path, "retry")
    fixed = run_counted(retry, grid, store, executor="serial")
    assert calls_per_point(retry) == {(2.0, 10.0): 1}
    assert fixed.errors == () and (fixed.skipped, fixed.computed) == (11, 1)
    assert_analytic(fixed, grid)


def test_bad_results_are_point_errors_with_a_clear_message(tmp_path):
    grid = Grid({"a": [1.0, 2.0, 3.0], "b": [0.0]})
    with pytest.warns(PointErrorWarning, match="3 of 3"):
        result = run_sweep(
            returns_bad_results, grid, tmp_path / "s", executor="serial", progress=False
        )
    messages = [e.message for e in result.errors]
    assert "expected a mapping of result names to floats" in messages[0]
    assert "'a' clashes with an axis" in messages[1]
    assert "not a scalar" in messages[2]


def test_a_dead_worker_aborts_the_sweep_and_keeps_the_finished_points(tmp_path):
    store, grid = tmp_path / "s", make_grid(a=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
    with pytest.raises(SweepAborted, match="worker process died"):
        run_sweep(
            functools.partial(dies_at, a_dead=8.0),
            grid,
            store,
            executor="processes",
            workers=2,
            progress=False,
        )
    records = load_sweep(store).records
    assert all(r["status"] == "ok" and r["a"] != 8.0 for r in records)
    result = run_sweep(analytic, grid, store, executor="serial", progress=False)
    assert result.skipped == len(records)
    assert_analytic(result, grid)


def test_a_function_the_workers_cannot_import_aborts_with_a_clear_message(tmp_path):
    # Picklable by reference in this process only, like a function of an unsaved notebook.
    ghost = types.ModuleType("ghost_module_of_this_test")
    exec("def f(a, b):\n    return {'y': a * b}\n", ghost.__dict__)
    sys.modules[ghost.__name__] = ghost
    try:
        with pytest.raises(SweepAborted, match="cannot load the function.*ghost_module"):
            run_sweep(ghost.f, make_grid(), tmp_path / "s", workers=2, progress=False)
    finally:
        del sys.modules[ghost.__name__]
    assert stored_ids(tmp_path / "s") == set()


def test_an_unpicklable_function_fails_before_any_work(tmp_path):
    with pytest.raises(TypeError, match="cannot be pickled.*executor='serial'"):
        run_sweep(lambda a, b: {"y": a}, make_grid(), tmp_path / "s", workers=2, progress=False)
    # The same function is fine in-process.
    result = run_sweep(
        lambda a, b: {"y": a * b}, make_grid(), tmp_path / "s", executor="serial", progress=False
    )
    assert result.to_xarray()["y"].sel(a=3.0, b=40.0).item() == 120.0


# --------------------------------------------------------------------------------------
# Store compatibility and options


def test_a_store_with_a_different_grid_is_refused(tmp_path):
    store = tmp_path / "s"
    run_sweep(analytic, make_grid(), store, executor="serial", progress=False, units=UNITS)
    before = sorted(os.listdir(store / "points"))

    with pytest.raises(StoreMismatchError, match=r"over axes \['a', 'b'\], not \['a', 'c'\]"):
        run_sweep(analytic, Grid({"a": A_VALUES, "c": [1.0]}), store, executor="serial")
    with pytest.raises(StoreMismatchError, match=r"lacks its values \{'b': \[0.5\]\}"):
        run_sweep(analytic, make_grid(b=B_VALUES[1:]), store, executor="serial")
    with pytest.raises(StoreMismatchError, match="unit 'mm' differs"):
        run_sweep(analytic, Grid({"a": A_VALUES, "b": B_VALUES}, units={"a": "mm"}), store)
    with pytest.raises(StoreMismatchError, match="result 'y': unit 'W'"):
        run_sweep(analytic, make_grid(), store, executor="serial", units={"y": "W"})
    assert sorted(os.listdir(store / "points")) == before
    assert Grid.from_dict(json.loads((store / "manifest.json").read_text())) == make_grid()

    other = tmp_path / "not_a_store"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(StoreMismatchError, match="non-empty directory"):
        run_sweep(analytic, make_grid(), other, executor="serial")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"executor": "threads"}, "executor 'threads'"),
        ({"executor": "dask"}, "needs scheduler"),
        ({"workers": 0}, "positive integer"),
        ({"workers": 1.5}, "positive integer"),
        ({"scheduler": 42}, "address string or a distributed.Client"),
    ],
)
def test_bad_options_are_value_errors(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_sweep(analytic, make_grid(), tmp_path / "s", progress=False, **kwargs)
    assert not (tmp_path / "s").exists()  # checked before touching the disk


def test_reserved_axis_names_are_refused(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        run_sweep(analytic, Grid({"status": [1.0]}), tmp_path / "s", executor="serial")


# --------------------------------------------------------------------------------------
# Executors agree


def test_processes_executor_gives_the_same_results_as_serial(tmp_path):
    grid = make_grid()
    serial = run_sweep(analytic, grid, tmp_path / "serial", executor="serial", progress=False)
    pool = run_sweep(analytic, grid, tmp_path / "pool", workers=2, progress=False, units=None)
    pd.testing.assert_frame_equal(comparable(pool), comparable(serial))
    xr.testing.assert_identical(
        pool.to_xarray().drop_vars("wall_time").drop_attrs(deep=False),
        serial.to_xarray().drop_vars("wall_time").drop_attrs(deep=False),
    )
    assert_analytic(pool, grid)


@pytest.mark.dask
def test_dask_cluster_gives_the_same_results_as_serial(tmp_path):
    distributed = pytest.importorskip("distributed")
    grid = make_grid()
    serial = run_sweep(analytic, grid, tmp_path / "serial", executor="serial", progress=False)
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        by_address = run_sweep(
            analytic,
            grid,
            tmp_path / "address",
            scheduler=cluster.scheduler_address,
            progress=False,
        )
        with distributed.Client(cluster, set_as_default=False) as client:
            calls = calls_dir(tmp_path, "calls")
            by_client = run_sweep(
                functools.partial(counted, calls=str(calls)),
                grid,
                tmp_path / "client",
                scheduler=client,
                progress=False,
            )
            assert client.status == "running"  # a given client is left open
    for result in (by_address, by_client):
        pd.testing.assert_frame_equal(comparable(result), comparable(serial))
        xr.testing.assert_identical(
            result.to_xarray().drop_vars("wall_time").drop_attrs(deep=False),
            serial.to_xarray().drop_vars("wall_time").drop_attrs(deep=False),
        )
    assert sum(calls_per_point(calls).values()) == grid.size
