"""Sweeps: many runs of the model over a grid of parameters and seeds, on Dask, resumable.

A :class:`SweepSpec` names a base market (any :class:`market.FarmerModel` keyword), a grid
(the cartesian product of lists of values) or a list of points, a number of seeds, the run
length and the measures to take of every run. It is written as TOML (``run.py sweep
SPEC.toml``; ``docs/sweep-example.toml`` is a documented example) or built in Python.

Cells and seeds
---------------
A cell is one (point, seed) pair. Its generator is
``numpy.random.SeedSequence(seed, spawn_key=(point, replicate))``: the child that
``SeedSequence(seed).spawn`` would give, addressed directly, so a cell's numbers do not
depend on how many cells there are, which worker ran it or in what order. Inside a cell the
stream is split once more into the model's and the measures'.

Storage and restarts
--------------------
Under ``out``: ``spec.json`` (the specification, checked on every rerun: another sweep in the
same folder is refused), ``cells/*.parquet`` (the rows of the cells of one finished task:
``<cell>.parquet`` for one cell, ``<first cell>+<count>.parquet`` for an ensemble; written
atomically and flushed to disk by the driver as the task's result arrives) and, at the end,
``table.parquet`` (every cell, in cell order). Rerunning the same sweep over the same folder
skips the cells that have a row in ``cells/``, so a sweep killed at any moment loses at most
the tasks in flight and computes no finished cell again; every cell has exactly one row. A
cell that raises is recorded with ``status = "failed"`` and its error, and does not stop the
others; ``retry_failed=True`` runs those again (their old rows are removed first).

Execution
---------
On a ``distributed`` cluster (:func:`scenarios.executor.dask_client`): by default a local one
with a worker process per core, or an existing one by address, or the caller's client. Short
cells run as ensembles (:func:`run_cells`, grouped by :func:`ensembles`): several cells, in
cell order, in one task, so that a sweep of 10^5-step cells does not pay the scheduler and a
file write per cell; the tasks shrink to one cell as the sweep ends. A worker that dies
mid-task loses that task, which the scheduler gives to another worker; an ensemble that kills
its workers is split and its cells run one by one, so that only the culprit is recorded as
failed. Each row records the worker that ran it.
"""

from __future__ import annotations

import importlib
import itertools
import json
import math
import os
import socket
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from market.io import atomic_path, json_digest, write_json
from market.model import ENGINES

__all__ = ["SweepSpec", "MEASURES", "load_spec", "run_sweep", "run_cell", "run_cells",
           "load_table", "cells_of", "ensembles", "ENGINES", "TASK_STEPS"]

#: FarmerModel keywords a sweep may set (the run options are the sweep's own).
PARAMETERS = ("value_investors", "trend_followers", "capital", "activity", "lag", "liquidity",
              "value_noise", "price_noise")


# ----------------------------------------------------------------------------- measures
def _returns(run) -> np.ndarray:
    return np.asarray(run["ret"], dtype=np.float64)


def _measure_lyapunov(run, rng, steps: int = 100_000):
    from market.lyapunov import largest_lyapunov

    res = largest_lyapunov(run["population"], steps=steps, rng=rng)
    return {"lyapunov": res.exponent, "lyapunov_stderr": res.stderr}


def _measure_tail_index(run, rng, k: int | None = None, tail: str = "abs"):
    from analysis.tails import hill_k, tail_index

    r = _returns(run)
    k = hill_k(r.size) if k is None else k
    res = tail_index(r, tail=tail, k=k)
    return {"tail_index": res.alpha, "tail_index_stderr": res.stderr, "tail_k": res.k}


def _acf_at(r, lags, absolute):
    from analysis.correlations import autocorrelation

    lags = [int(x) for x in lags]
    acf = autocorrelation(r, nlags=max(lags), absolute=absolute).acf
    return [float(acf[x]) for x in lags]


def _measure_acf(run, rng, lags=(1, 2, 5, 10)):
    return {f"acf_{x}": v for x, v in zip(lags, _acf_at(_returns(run), lags, False))}


def _measure_vol_acf(run, rng, lags=(1, 10, 100)):
    return {f"vol_acf_{x}": v for x, v in zip(lags, _acf_at(_returns(run), lags, True))}


def _measure_variance(run, rng):
    return {"variance": float(np.var(_returns(run)))}


def _measure_kurtosis(run, rng):
    r = _returns(run)
    d = r - r.mean()
    var = float(np.mean(d * d))
    return {"excess_kurtosis": float(np.mean(d**4) / var**2 - 3.0) if var > 0 else math.nan}


#: Built-in measures: ``name -> function(run, rng, **options) -> dict of columns``. ``run``
#: maps the series' columns (``"ret"``, ``"price"``, ...) to arrays and ``"population"`` to
#: the run's :class:`market.population.Population`.
MEASURES = {
    "lyapunov": _measure_lyapunov,
    "tail_index": _measure_tail_index,
    "acf": _measure_acf,
    "vol_acf": _measure_vol_acf,
    "variance": _measure_variance,
    "kurtosis": _measure_kurtosis,
}

#: Measures that need the run's series (the others need only its population).
NEEDS_SERIES = {"tail_index", "acf", "vol_acf", "variance", "kurtosis"}


def _resolve(name: str, options: dict):
    """The function of measure ``name``: built in, or ``"module:function"`` in options."""
    if name in MEASURES:
        return MEASURES[name]
    target = options.get("function")
    if not isinstance(target, str) or ":" not in target:
        raise ValueError(f"measures.{name}: unknown measure; built in are {sorted(MEASURES)}, "
                         "or give function = \"module:function\"")
    module, _, attr = target.partition(":")
    try:
        func = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"measures.{name}: cannot import {target!r} ({exc})") from None
    if not callable(func):
        raise ValueError(f"measures.{name}: {target!r} is not callable")
    return func


# ----------------------------------------------------------------------------- spec
@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs. Validated on construction; every error names its field.

    Attributes
    ----------
    base : dict
        FarmerModel keywords shared by every point.
    grid : dict
        ``parameter -> list of values``; the points are their cartesian product (in the
        order of the keys, last fastest). Ignored when ``points`` is given.
    points : list of dict
        Explicit parameter sets (each merged over ``base``).
    seeds : int
        Replicates per point.
    seed : int
        Root seed of every cell's generator.
    steps : int
        Steps per run (0: no simulation, only measures of the population, e.g. lyapunov).
    engine : str
        ``"auto"``, ``"agents"`` or ``"compiled"``.
    measures : dict
        ``name -> options``; a name not built in needs ``function = "module:function"``,
        called as ``function(run, rng, **other_options)`` and returning a dict of numbers.
    name : str
        A label.
    """

    base: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    points: list = field(default_factory=list)
    seeds: int = 1
    seed: int = 0
    steps: int = 100_000
    engine: str = "auto"
    measures: dict = field(default_factory=lambda: {"lyapunov": {}, "tail_index": {}})
    name: str = "sweep"

    def __post_init__(self):
        for key in ("base", "grid", "measures"):
            if not isinstance(getattr(self, key), dict):
                raise ValueError(f"{key}: expected a table (mapping), got "
                                 f"{type(getattr(self, key)).__name__}")
        if not isinstance(self.points, list):
            raise ValueError(f"points: expected a list of tables, got {self.points!r}")
        for where, params in [("base", self.base), ("grid", self.grid)] + [
                (f"points[{i}]", p) for i, p in enumerate(self.points)]:
            if not isinstance(params, dict):
                raise ValueError(f"{where}: expected a table, got {params!r}")
            unknown = sorted(set(params) - set(PARAMETERS))
            if unknown:
                raise ValueError(f"{where}: unknown parameter {unknown[0]!r}; known: "
                                 f"{list(PARAMETERS)}")
        for key, values in self.grid.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"grid.{key}: expected a non-empty list of values, got "
                                 f"{values!r}")
        if not self.points and not self.grid:
            raise ValueError("grid: empty; give a grid of values or a list of points")
        for key in ("seeds", "seed", "steps"):
            value = getattr(self, key)
            lo = 1 if key == "seeds" else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValueError(f"{key}: expected an integer >= {lo}, got {value!r}")
        if self.engine not in ENGINES:
            raise ValueError(f"engine: expected one of {ENGINES}, got {self.engine!r}")
        if not self.measures:
            raise ValueError("measures: empty; name at least one measure")
        for name, options in self.measures.items():
            if not isinstance(options, dict):
                raise ValueError(f"measures.{name}: expected a table of options, got "
                                 f"{options!r}")
            _resolve(name, options)
            if self.steps == 0 and name in NEEDS_SERIES:
                raise ValueError(f"measures.{name}: needs a simulated series, but steps = 0")
        # Every point must build a market: bad values fail here, before any work.
        from agents.market_maker import check_noise
        from market.population import build_population

        for i, params in enumerate(self.parameter_sets()):
            try:
                for noise in ("value_noise", "price_noise"):
                    if noise in params:
                        check_noise(noise, params[noise])
            except ValueError as exc:
                raise ValueError(f"point {i} ({params}): {exc}") from None
            kwargs = {k: _as_lag(v) if k == "lag" else v for k, v in params.items()
                      if k not in ("value_noise", "price_noise")}
            try:
                build_population(**kwargs, rng=0)
            except ValueError as exc:
                raise ValueError(f"point {i} ({params}): {exc}") from None
            except TypeError as exc:
                raise ValueError(f"point {i} ({params}): bad type ({exc})") from None

    def parameter_sets(self) -> list[dict]:
        """Every point's full FarmerModel keywords, in order."""
        if self.points:
            return [{**self.base, **p} for p in self.points]
        keys = list(self.grid)
        return [{**self.base, **dict(zip(keys, combo))}
                for combo in itertools.product(*(self.grid[k] for k in keys))]

    def to_dict(self) -> dict:
        """Every field as plain Python (what the sweep's ``spec.json`` holds)."""
        return asdict(self)

    @property
    def digest(self) -> str:
        """A hash of the specification: the identity of a sweep's folder."""
        return json_digest(self.to_dict())


def _as_lag(value):
    """TOML has no tuples: ``"1:100"`` or a two-element ``{min, max}`` table is a range."""
    if isinstance(value, str) and ":" in value:
        lo, _, hi = value.partition(":")
        try:
            return (int(lo), int(hi))
        except ValueError:
            raise ValueError(f"lag: expected MIN:MAX with integers, got {value!r}") from None
    if isinstance(value, dict) and set(value) == {"min", "max"}:
        return (value["min"], value["max"])
    if isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) for v in value):
        return tuple(value)
    return value


#: The public name of the reading of a TOML lag (``scenarios.daily`` reads lags the same way).
as_lag = _as_lag


def load_spec(path) -> SweepSpec:
    """Read a sweep specification from a TOML file (see ``docs/sweep-example.toml``)."""
    from .common import read_spec

    data, head = read_spec(path, {"sweep", "base", "grid", "points", "measures"}, "sweep",
                           {"name", "seeds", "seed", "steps", "engine"})
    return SweepSpec(base=data.get("base", {}), grid=data.get("grid", {}),
                     points=data.get("points", []), measures=data.get("measures", {
                         "lyapunov": {}, "tail_index": {}}), **head)


# ----------------------------------------------------------------------------- cells
def cells_of(spec: SweepSpec) -> list[tuple[str, int, int, dict]]:
    """``(cell id, point, replicate, parameters)`` of every cell, in order."""
    sets = spec.parameter_sets()
    width = max(4, len(str(len(sets) - 1)))
    return [(f"p{i:0{width}d}-s{j:03d}", i, j, params)
            for i, params in enumerate(sets) for j in range(spec.seeds)]


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"local:{socket.gethostname()}:{os.getpid()}"


#: The fields of a sweep's specification a cell reads (its parameters come with the cell):
#: what a task carries of it, not the whole grid or list of points once per task.
_CELL_FIELDS = ("seed", "steps", "engine", "measures")


def run_cell(spec_dict: dict, cell_id: str, point: int, replicate: int, params: dict) -> dict:
    """Run one cell and return its row (a task: any worker can run it; it never raises).

    ``spec_dict`` is the sweep's ``SweepSpec.to_dict()``, or only the fields a cell reads of
    it: ``seed``, ``steps``, ``engine`` and ``measures``.
    BLAS runs on one thread (:func:`scenarios.common.single_threaded`), so the row is the same
    to the bit on any worker and in this process.
    """
    from .common import single_threaded

    return single_threaded(_run_cell, spec_dict, cell_id, point, replicate, params)


def run_cells(spec_dict: dict, cells: list) -> list[dict]:
    """Run several cells in one task and return their rows, in order (it never raises).

    The ensemble task of a sweep of short cells: the replicates of a point (or consecutive
    points) one after the other on one worker, so that the scheduler's round trip, the
    result's transfer and the driver's write are paid once per task instead of once per cell.
    Each cell is exactly what :func:`run_cell` gives for it: its own generators, its own row.
    """
    from .common import single_threaded

    return single_threaded(_run_many, spec_dict, cells)


def _run_many(spec_dict, cells):
    return [_run_cell(spec_dict, *cell) for cell in cells]


def _run_cell(spec_dict, cell_id, point, replicate, params):
    from market import FarmerModel, MarketDivergence

    start = time.perf_counter()
    spec = spec_dict
    row = {"cell": cell_id, "point": point, "replicate": replicate,
           **{f"param_{k}": json.dumps(v) if isinstance(v, (list, dict)) else v
              for k, v in params.items()},
           "status": "ok", "error": None, "diverged_step": None, "worker": _worker_name()}
    try:
        model_ss, measure_ss = np.random.SeedSequence(
            spec["seed"], spawn_key=(point, replicate)).spawn(2)
        kwargs = {k: _as_lag(v) if k == "lag" else v for k, v in params.items()}
        model = FarmerModel(**kwargs, rng=np.random.default_rng(model_ss))
        if spec["steps"]:
            try:
                model.run(spec["steps"], progress=False, engine=spec["engine"])
            except MarketDivergence as exc:
                row["status"], row["diverged_step"] = "diverged", exc.step
        run = dict(model.datacollector.series)
        run["population"] = model.population
        rng = np.random.default_rng(measure_ss)
        for name, options in spec["measures"].items():
            options = dict(options)
            func = _resolve(name, options)
            options.pop("function", None)
            if row["status"] == "diverged" and name in NEEDS_SERIES:
                continue  # a series that exploded has no tail or correlation to measure
            values = func(run, rng, **options)
            if not isinstance(values, dict):
                values = {name: values}
            row.update({str(k): _number(v) for k, v in values.items()})
    except Exception as exc:  # recorded, so that one bad cell does not stop a sweep
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=5)
    row["seconds"] = time.perf_counter() - start
    return row


def _number(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return float(value)


# ----------------------------------------------------------------------------- storage
def _write_rows(path: Path, rows: list[dict]):
    """Write the rows of finished cells as one Parquet file, atomically and durably.

    Returns the Arrow table written, so that the driver need not read the file back.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist(rows)
    with atomic_path(path, durable=True) as tmp:
        pq.write_table(table, tmp)
    return table


def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _cell_files(folder: Path) -> dict:
    """``file -> cells it holds``; an unreadable file (a crash mid-write) is removed.

    A file holds the rows of one task: one cell (``<cell>.parquet``) or an ensemble
    (``<first cell>+<count>.parquet``). Only its ``cell`` column is read.
    """
    import pyarrow.parquet as pq

    files = {}
    for path in sorted(folder.glob("*.parquet")):
        try:
            cells = pq.read_table(path, columns=["cell"])["cell"].to_pylist()
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)
            continue
        files[path] = cells
    return files


def _file_for(folder: Path, rows: list[dict]) -> Path:
    """A new file's name for ``rows``: never one in use (a retried cell's old file may be)."""
    first = rows[0]["cell"]
    stem = first if len(rows) == 1 else f"{first}+{len(rows)}"
    path, k = folder / f"{stem}.parquet", 1
    while path.exists():
        path, k = folder / f"{stem}.{k}.parquet", k + 1
    return path


def _finished(folder: Path) -> set:
    """Cells whose row is on disk."""
    return {cell for cells in _cell_files(folder).values() for cell in cells}


def _drop_cells(folder: Path, drop: set) -> None:
    """Rewrite the files that hold cells of ``drop`` without their rows (atomically).

    Used before failed cells run again, so that a cell never has two rows; a kill in between
    leaves either file, and a cell whose row is gone is simply computed again.
    """
    import pyarrow.parquet as pq

    for path, cells in _cell_files(folder).items():
        if not drop.intersection(cells):
            continue
        keep = [c not in drop for c in cells]
        if any(keep):
            rows = pq.read_table(path).to_pylist()
            _write_rows(path, [r for r, k in zip(rows, keep) if k])
        else:
            path.unlink()
            _fsync_folder(path.parent)  # the removal too must survive a crash


def load_table(out):
    """Every finished cell under ``out`` as a DataFrame, in cell order."""
    return _table_of(_read_frames(sorted((Path(out) / "cells").glob("*.parquet"))))


def _read_frames(files) -> dict:
    """``file -> its rows as a DataFrame``."""
    import pyarrow.parquet as pq

    return {path: pq.read_table(path).to_pandas() for path in files}


def _table_of(frames: dict):
    """One table of the cell files' frames (``file -> frame``): joined in the order of the
    files' names, then sorted by cell; :func:`load_table` and a finishing sweep both build
    theirs here, so that a sweep returns what reading its folder gives."""
    import pandas as pd

    if not frames:
        return pd.DataFrame()
    table = pd.concat([frames[path] for path in sorted(frames)], ignore_index=True)
    return table.sort_values(["point", "replicate"]).reset_index(drop=True)


#: Steps of simulation an ensemble task aims at: cells shorter than this are grouped (see
#: :func:`ensembles`), so that a task lasts long enough for its fixed costs not to count.
TASK_STEPS = 2_000_000


def ensembles(cells: list, steps: int, workers: int, task_steps: int = TASK_STEPS) -> list:
    """Group cells (in order, so a point's replicates stay together) into tasks.

    Tasks shrink as the sweep goes on (factoring): a round of ``workers`` tasks shares half of
    the cells still ungrouped, each task at most ``task_steps // steps`` cells and at least
    one. The first tasks are long enough for their fixed costs not to count, and the last
    ones hold a cell each, so that a worker that finishes early waits for at most about one
    cell's run on another, not for a whole long task (equal tasks of four cells, 10^5 steps
    each, left that much of a worker idle whenever the two workers' shares did not end
    together).
    """
    per_task = max(1, task_steps // max(steps, 1))
    workers = max(1, workers)
    groups, start = [], 0
    while start < len(cells):
        size = max(1, min(per_task, math.ceil((len(cells) - start) / (2 * workers))))
        for _ in range(workers):
            if start < len(cells):
                groups.append(cells[start : start + size])
                start += size
    return groups


def _failed_row(cell, exc) -> dict:
    cell_id, point, replicate, params = cell
    return {"cell": cell_id, "point": point, "replicate": replicate,
            **{f"param_{k}": json.dumps(v) if isinstance(v, (list, dict)) else v
               for k, v in params.items()},
            "status": "failed", "error": f"{type(exc).__name__}: {exc}",
            "diverged_step": None, "worker": None, "seconds": math.nan}


def _prepare(spec: SweepSpec, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "cells").mkdir(exist_ok=True)
    stored = out / "spec.json"
    mine = {"digest": spec.digest, "spec": spec.to_dict()}
    if stored.exists():
        theirs = json.loads(stored.read_text())
        if theirs.get("digest") != spec.digest:
            raise ValueError(f"out: {str(out)!r} holds another sweep (spec digest "
                             f"{theirs.get('digest')}, this one {spec.digest}); use another "
                             "folder")
    else:
        write_json(stored, mine)


def run_sweep(spec: SweepSpec, out, *, client=None, scheduler: str | None = None,
              workers: int | None = None, retry_failed: bool = False, progress=None):
    """Run every cell not yet finished under ``out``; return the table of all cells.

    Parameters
    ----------
    spec : SweepSpec
    out : path
        The sweep's folder (see the module docstring).
    client, scheduler, workers
        Where to run: see :func:`scenarios.executor.dask_client`.
    retry_failed : bool
        Run again the cells recorded as failed.
    progress : bool, optional
        A bar counting cells; default only on a terminal.
    """
    import sys

    from market.model import progress_bar

    from .executor import dask_client

    if not isinstance(spec, SweepSpec):
        raise ValueError(f"spec: expected a SweepSpec, got {type(spec).__name__}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    out = Path(out)
    _prepare(spec, out)
    cells = cells_of(spec)
    done = _finished(out / "cells")
    if retry_failed and done:
        table = load_table(out)
        done -= set(table.loc[table["status"] == "failed", "cell"])
    todo = [c for c in cells if c[0] not in done]
    if retry_failed:
        _drop_cells(out / "cells", {c[0] for c in todo})
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = progress_bar(len(cells), show, desc=spec.name, unit="cell")
    if bar is not None:
        bar.update(len(cells) - len(todo))
    # Not the whole spec: 10^4 explicit points pickle to 260 kB (6 ms), once for every task.
    spec_dict = {k: v for k, v in spec.to_dict().items() if k in _CELL_FIELDS}
    digest, folder = spec.digest, out / "cells"
    frames = None  # file -> its rows, of every cell file: read once, kept as they are written
    try:
        if todo:
            from distributed import as_completed

            with dask_client(scheduler, workers, client) as ex:
                n_workers = len(ex.scheduler_info().get("workers", {})) or (workers or 1)

                def key(group):
                    return f"cells-{digest}-{group[0][0]}+{len(group)}"

                def submit(group):
                    return ex.submit(run_cells, spec_dict, group, pure=False, key=key(group))

                # One message for every task (they run in this order): submitted one by one,
                # the client batches them every 10 ms and the second worker starts its first
                # task that much after the first worker.
                groups = ensembles(todo, spec.steps, n_workers)
                futures = dict(zip(ex.map(run_cells, [spec_dict] * len(groups), groups,
                                          key=[key(g) for g in groups], pure=False), groups))
                pending = as_completed(list(futures))
                # The files of earlier runs are read while the workers compute, and the new
                # ones are kept as written: the table at the end reads nothing back.
                frames = _read_frames(sorted(folder.glob("*.parquet")))
                # The cells of an ensemble that killed its workers run again alone, one at a
                # time, so that a death is blamed on the cell that caused it, not on its
                # ensemble's other cells.
                solo, solo_future = [], None
                for future in pending:
                    group = futures.pop(future)
                    if future is solo_future:
                        solo_future = None
                    try:
                        rows = future.result()
                    except Exception as exc:  # the task killed its workers (crash, memory)
                        if len(group) > 1:
                            solo.extend(group)
                            rows = []
                        else:
                            rows = [_failed_row(group[0], exc)]
                    if rows:
                        path = _file_for(folder, rows)
                        frames[path] = _write_rows(path, rows).to_pandas()
                        if bar is not None:
                            bar.update(len(rows))
                    if solo and solo_future is None:
                        cell = solo.pop(0)
                        solo_future = submit([cell])
                        futures[solo_future] = [cell]
                        pending.add(solo_future)
    finally:
        if bar is not None:
            bar.close()
    table = load_table(out) if frames is None else _table_of(frames)
    import pyarrow as pa
    import pyarrow.parquet as pq

    for column in table.columns:
        kinds = {type(v) for v in table[column] if v is not None and v == v}
        if len(kinds) > 1 and not kinds <= {int, float}:
            # One grid mixing forms of a parameter (a lag and a lag range): as JSON text.
            table[column] = [None if v is None else json.dumps(v, default=str)
                             for v in table[column]]
    with atomic_path(out / "table.parquet") as tmp:
        pq.write_table(pa.Table.from_pandas(table, preserve_index=False), tmp)
    return table
