"""Generic, resumable parameter sweep: evaluate a function at every point of a `Grid`.

The engine knows nothing about physics. It calls ``function(**point)``, which returns a
mapping of result names to scalars, at every point of a grid, in-process, in a pool of
processes or on a Dask cluster, and keeps each finished point on disk at once.

The store (layout, reading, `SweepResult`, `load_sweep`) is `cosim.studies.sweep_store`.

Executors
---------
``"serial"`` runs in the calling process (any callable). ``"processes"`` uses a
`concurrent.futures.ProcessPoolExecutor` started with the ``forkserver`` method (``spawn``
where there is none): never ``fork``, which is unsafe in a process that runs threads
(the progress bar, BLAS, Dask). A Dask ``scheduler`` (an address or a
`distributed.Client`) sends the points to a cluster. In the last two cases the function
must be picklable (a module-level function or a `functools.partial` of one), the script
that calls `run_sweep` must guard it with ``if __name__ == "__main__":``, and only the
calling process writes to the store, as each point completes.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Literal

from cosim.errors import CosimError, ParameterError
from cosim.studies.grid import Grid
from cosim.studies.sweep_store import (
    POINTS,
    RESERVED_COLUMNS,
    SweepResult,
    collect,
    open_store,
    read_points,
    write_point,
)

__all__ = ["PointErrorWarning", "SweepAborted", "connect_scheduler", "run_sweep"]


Executor = Literal["serial", "processes", "dask"]


class SweepAborted(CosimError, RuntimeError):
    """The sweep stopped for a reason that is not one point's error (dead worker, the
    function cannot be loaded in a worker). Finished points are stored: re-run to resume."""


class PointErrorWarning(RuntimeWarning):
    """Some points of a sweep failed; their messages are in `SweepResult.errors`."""


class _FunctionLoadError(Exception):
    """Raised in a worker process that cannot unpickle the function."""


# --------------------------------------------------------------------------------------
# Evaluation of one point (runs in the worker)


def _as_results(out: Any, taken: Iterable[str]) -> dict[str, float]:
    if not isinstance(out, Mapping):
        raise TypeError(
            f"function returned {type(out).__name__}, expected a mapping of result names to floats"
        )
    taken = set(taken)
    results: dict[str, float] = {}
    for name, value in out.items():
        if not isinstance(name, str) or not name:
            raise TypeError(f"result name {name!r} is not a non-empty string")
        if name in taken:
            raise ValueError(f"result name {name!r} clashes with an axis or a reserved column")
        try:
            results[name] = float(value)
        except (TypeError, ValueError):
            raise TypeError(
                f"result {name!r} is {type(value).__name__}, not a scalar convertible to float"
            ) from None
    return results


def _evaluate(function: Callable[..., Mapping[str, Any]], pid: str, point: dict[str, Any]) -> dict:
    """Call the function at one point and return the record to store.

    Exceptions of the function become an ``"error"`` record; `BaseException`
    (KeyboardInterrupt, SystemExit) propagates, because it means "stop", not "bad point".
    """
    start = time.perf_counter()
    try:
        results = _as_results(function(**point), (*point, *RESERVED_COLUMNS))
        status, message, tb = "ok", "", ""
    except Exception as exc:
        results, status = {}, "error"
        message, tb = f"{type(exc).__name__}: {exc}", traceback.format_exc()
    wall = time.perf_counter() - start
    return {
        "point_id": pid,
        **point,
        **results,
        "wall_time": wall,
        "status": status,
        "error": message,
        "traceback": tb,
    }


# The pickled function travels once per worker (pool initializer) instead of once per
# point, and is unpickled lazily so that a failure is reported, not a crashed pool.
_worker_payload: bytes | None = None
_worker_function: Callable[..., Mapping[str, Any]] | None = None


def _init_worker(payload: bytes) -> None:
    global _worker_payload, _worker_function
    _worker_payload, _worker_function = payload, None
    # Ctrl-C is handled by the parent, which stops the workers; without this every
    # worker would also print a KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_evaluate(pid: str, point: dict[str, Any]) -> dict:
    global _worker_function
    if _worker_function is None:
        try:
            _worker_function = pickle.loads(_worker_payload)  # noqa: S301 - our own payload
        except Exception as exc:
            raise _FunctionLoadError(
                f"worker process cannot load the function: {type(exc).__name__}: {exc} "
                "(it must be importable there: a module-level function, not one defined "
                "in __main__ of an interactive session or in a test run by path)"
            ) from None
    return _evaluate(_worker_function, pid, point)


# --------------------------------------------------------------------------------------
# Executors


def _unguarded_main_script() -> str | None:
    """The main script's path if it starts work at its top level without the guard.

    Worker processes (forkserver or spawn) import the main script again; a script without
    ``if __name__ == "__main__":`` would start the sweep again in every worker, which
    multiprocessing refuses (the workers die at start-up). Returns None when there is no
    main script (``python -c``, a notebook kernel's launcher has the guard) or it has one.
    """
    import ast

    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if not path or not os.path.isfile(path) or multiprocessing.parent_process() is not None:
        return None
    try:
        tree = ast.parse(Path(path).read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError, ValueError):
        return None
    for node in tree.body:
        if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
            return None
    return str(path)


def _mp_context() -> multiprocessing.context.BaseContext:
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    return multiprocessing.get_context(method)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    # shutdown() alone lets running points finish, which can take minutes of simulation;
    # an interrupted sweep must stop now. _processes is private but stable since 3.2.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)


def _result_of(future: Any, point: Mapping[str, Any]) -> dict:
    try:
        return future.result()
    except _FunctionLoadError as exc:
        raise SweepAborted(str(exc)) from None
    except BrokenProcessPool as exc:
        raise SweepAborted(
            f"a worker process died (while computing {dict(point)} or a point next to it): "
            f"{exc}; finished points are stored, re-run to resume"
        ) from exc
    except Exception as exc:
        raise SweepAborted(
            f"evaluating {dict(point)} failed outside the function: {type(exc).__name__}: "
            f"{exc}; finished points are stored, re-run to resume"
        ) from exc


_Todo = list[tuple[str, dict[str, Any]]]
_OnRecord = Callable[[dict[str, Any]], None]


def _run_serial(function: Callable[..., Any], todo: _Todo, on_record: _OnRecord) -> None:
    for pid, point in todo:
        on_record(_evaluate(function, pid, point))


def _run_processes(
    function: Callable[..., Any], todo: _Todo, on_record: _OnRecord, workers: int
) -> None:
    try:
        payload = pickle.dumps(function)
    except Exception as exc:
        raise TypeError(
            f"function {function!r} cannot be pickled for the 'processes' executor "
            f"({type(exc).__name__}: {exc}); use a module-level function or a "
            "functools.partial of one, or executor='serial'"
        ) from None
    workers = min(workers, len(todo))
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=_mp_context(), initializer=_init_worker, initargs=(payload,)
    )
    # A bounded window keeps memory flat for big grids and lets an interrupt cancel
    # only a few queued points.
    window = 2 * workers
    pending = iter(todo)
    in_flight: dict[Future, dict[str, Any]] = {}

    def fill() -> None:
        for pid, point in pending:
            try:
                future = pool.submit(_worker_evaluate, pid, point)
            except BrokenProcessPool as exc:
                raise SweepAborted(
                    f"a worker process died: {exc}; finished points are stored, re-run to resume"
                ) from exc
            in_flight[future] = point
            if len(in_flight) >= window:
                return

    try:
        fill()
        while in_flight:
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            # Successes first: a failure in the same batch must not lose them.
            for future in sorted(done, key=lambda f: f.exception() is not None):
                on_record(_result_of(future, in_flight.pop(future)))
            fill()
    except BaseException:
        _stop_pool(pool)
        _harvest(in_flight, on_record)
        raise
    pool.shutdown(wait=True)


def _harvest(in_flight: Mapping[Any, Any], on_record: _OnRecord) -> None:
    """Store the points that finished but were not collected when the sweep stopped."""
    for future in list(in_flight):
        try:
            if future.done() and not future.cancelled() and future.exception() is None:
                on_record(future.result())
        except BaseException:  # best effort while already stopping
            pass


def _check_scheduler(scheduler: Any) -> None:
    if isinstance(scheduler, str):
        return
    try:
        from distributed import Client
    except ImportError:
        Client = ()  # noqa: N806 - nothing can be a Client without distributed
    if not isinstance(scheduler, Client):
        raise ParameterError(
            f"scheduler must be an address string or a distributed.Client, got {scheduler!r}"
        )


#: Seconds a sweep waits for a Dask scheduler given by address before it gives up.
CONNECT_TIMEOUT = 10.0


def connect_scheduler(address: str, timeout: float | None = None) -> Any:
    """A `distributed.Client` of the scheduler at ``address``, within ``timeout`` [s].

    ``timeout`` defaults to `CONNECT_TIMEOUT`.

    Called before the store is touched, so a sweep that cannot reach its scheduler
    leaves nothing behind.

    Raises
    ------
    SweepAborted
        One line naming the address, the timeout and the reason.
    """
    import logging

    from distributed import Client

    # distributed logs every failed attempt with a traceback; the error below says it all.
    timeout = CONNECT_TIMEOUT if timeout is None else timeout
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        return Client(address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SweepAborted(
            f"scheduler {address}: cannot connect within {timeout:g} s ({why[:160]}); "
            "start a Dask scheduler there or run without a scheduler"
        ) from None
    finally:
        quiet.setLevel(level)


def _run_dask(
    function: Callable[..., Any], todo: _Todo, on_record: _OnRecord, scheduler: Any
) -> None:
    from distributed import as_completed

    client = scheduler
    in_flight: dict[Any, dict[str, Any]] = {}
    try:
        # Bounded like the process pool, but wide enough to keep a growing cluster busy.
        window = max(64, 4 * sum(client.nthreads().values()))
        pending = iter(todo)
        completed = as_completed(loop=client.loop)

        def fill() -> None:
            for pid, point in pending:
                future = client.submit(_evaluate, function, pid, point, pure=False)
                in_flight[future] = point
                completed.add(future)
                if len(in_flight) >= window:
                    return

        fill()
        for future in completed:
            on_record(_result_of(future, in_flight.pop(future)))
            fill()
    except BaseException:
        if in_flight:
            client.cancel([f for f in in_flight if not f.done()])
            _harvest(in_flight, on_record)
        raise


# --------------------------------------------------------------------------------------
# Entry point


def _check_run_options(
    grid: Grid, executor: str, workers: int | None, scheduler: Any
) -> tuple[str, int]:
    """The executor and worker count of a sweep, checked before the store is touched."""
    if not isinstance(grid, Grid):
        raise ParameterError(f"grid must be a cosim.studies.grid.Grid, got {type(grid).__name__}")
    if scheduler is not None:
        executor = "dask"
    if executor not in ("serial", "processes", "dask"):
        raise ParameterError(f"executor {executor!r} is not one of 'serial', 'processes', 'dask'")
    if executor == "dask" and scheduler is None:
        raise ParameterError("executor 'dask' needs scheduler= (an address or a Client)")
    if scheduler is not None:
        _check_scheduler(scheduler)
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"workers {workers!r} must be a positive integer")
    clash = sorted(set(grid.names) & set(RESERVED_COLUMNS))
    if clash:
        raise ParameterError(f"axis names {clash} are reserved columns of the store")
    script = _unguarded_main_script() if executor == "processes" else None
    if script is not None:  # before the store is touched: nothing is half-written
        raise SweepAborted(
            f"{script} starts a sweep with worker processes at its top level; put that code "
            'under `if __name__ == "__main__":` (worker processes import the script again) '
            "or use executor='serial'"
        )
    return executor, workers


def run_sweep(
    function: Callable[..., Mapping[str, float]],
    grid: Grid,
    store: str | os.PathLike[str],
    *,
    executor: Executor = "processes",
    workers: int | None = None,
    scheduler: Any = None,
    progress: bool = True,
    units: Mapping[str, str] | None = None,
) -> SweepResult:
    """Evaluate `function` at every point of `grid`, storing each point as it finishes.

    Parameters
    ----------
    function : callable
        ``function(**point) -> Mapping[str, float]``: keyword arguments are the axis
        names; the result names must differ from the axis names and from
        `RESERVED_COLUMNS`. Must be picklable unless ``executor="serial"``.
    grid : Grid
        The points to evaluate.
    store : path-like
        Store directory, created if needed. If it already holds a sweep, its grid must be
        contained in `grid`; its points with status ``"ok"`` are not recomputed.
    executor : {"processes", "serial", "dask"}
        Where to evaluate: a local process pool, the calling process, or the Dask cluster
        of `scheduler` (implied when `scheduler` is given).
    workers : int, optional
        Number of worker processes for ``"processes"``; default `os.cpu_count`.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``"tcp://127.0.0.1:8786"``) or a connected client.
        A client created from an address (connected within `CONNECT_TIMEOUT` seconds,
        before the store is touched) is closed at the end; a given one is not.
    progress : bool
        Show a tqdm progress bar.
    units : Mapping[str, str], optional
        Result name to unit text, recorded in the manifest and the xarray attributes.

    Returns
    -------
    SweepResult
        All stored points of the grid (computed now or before).

    Raises
    ------
    StoreMismatchError
        The store holds a sweep over other axes or values not in `grid`.
    SweepAborted
        The scheduler cannot be reached (nothing is written), or a worker died or cannot
        load the function (finished points are kept).
    KeyboardInterrupt
        Propagated after stopping the workers; finished points are kept.

    Warns
    -----
    PointErrorWarning
        Some points raised; the sweep went on and ``result.errors`` has the messages.
    """
    started = time.perf_counter()
    executor, workers = _check_run_options(grid, executor, workers, scheduler)
    units = dict(units or {})
    owned = None
    if isinstance(scheduler, str):  # connected before the store is made (see above)
        scheduler = owned = connect_scheduler(scheduler)
    try:
        where = (executor, workers, scheduler)
        return _run_sweep(function, grid, store, where, (units, progress), started)
    finally:
        if owned is not None:
            owned.close()


def _run_sweep(function, grid, store, where, options, started) -> SweepResult:
    """`run_sweep` after its checks, with a connected scheduler if any."""
    units, progress = options

    store = Path(store)
    grid, result_units = open_store(store, grid, units, function)
    points_dir = store / POINTS
    records = {
        pid: rec for pid, rec in read_points(points_dir).items() if rec.get("status") == "ok"
    }
    # Resume: points stored as ok are done; failed and missing ones are (re)computed.
    todo = [(pid, p) for p in grid.points() if (pid := grid.point_id(p)) not in records]
    skipped = grid.size - len(todo)
    computed = _run_points(
        function,
        todo,
        (points_dir, records),
        where,
        _progress_bar(grid.size, skipped, progress),
    )
    result = collect(
        store,
        grid,
        result_units,
        records,
        wall_time=time.perf_counter() - started,
        skipped=skipped,
        computed=computed,
    )
    errors = result.errors
    if errors:
        first = errors[0]
        warnings.warn(
            f"{len(errors)} of {grid.size} sweep points failed (first {first.point}: "
            f"{first.message}); see SweepResult.errors",
            PointErrorWarning,
            stacklevel=2,
        )
    return result


def _progress_bar(total: int, done: int, shown: bool):
    """A tqdm bar over ``total`` points starting at ``done`` (hidden unless ``shown``)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, unit="pt", desc="sweep", disable=None if shown else True)


def _run_points(
    function: Callable[..., Any],
    todo: _Todo,
    store: tuple[Path, dict[str, dict[str, Any]]],
    where: tuple[str, int, Any],
    bar: Any,
) -> int:
    """Evaluate ``todo`` and store each point as it finishes; returns how many were.

    ``store`` is the points folder and the records by point id (updated); ``where`` the
    checked executor, worker count and scheduler. The bar advances per point and is
    closed at the end, also when the sweep is stopped.
    """
    points_dir, records = store
    executor, workers, scheduler = where
    computed = 0

    def on_record(record: dict[str, Any]) -> None:
        nonlocal computed
        write_point(points_dir, record)
        records[record["point_id"]] = record
        computed += 1
        bar.update(1)

    try:
        if not todo:
            pass
        elif executor == "serial":
            _run_serial(function, todo, on_record)
        elif executor == "processes":
            _run_processes(function, todo, on_record, workers)
        else:
            _run_dask(function, todo, on_record, scheduler)
    finally:
        bar.close()
    return computed
