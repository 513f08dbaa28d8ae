"""What every scenario shares: the result base class, figures, sizes and one model run.

A scenario result is a frozen dataclass (:class:`ScenarioResult`) whose fields are the numbers
the scenario measured; ``to_dict()`` is its ``summary.json`` and ``summary()`` a short text.
Figures are drawn next to their scenario and written through :func:`save_figure` (atomic, like
every file written here).
"""

from __future__ import annotations

import math
import numbers
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from analysis.inference import mean_and_stderr
from analysis.results import Result
from market import FarmerModel, MarketDivergence
from market.io import atomic_write, versions, write_json
from market.model import progress_bar

from .sizes import check_sizes  # noqa: F401  (here for the scenarios that import it from here)

__all__ = ["ScenarioResult", "save_figure", "pyplot", "check_sizes", "run_model", "bar",
           "Timer", "mean_and_stderr", "fmt", "spawn", "map_tasks", "FIGURE_LOCK", "LineProgress",
           "elapsed_text", "progress_line"]


@dataclass(frozen=True, eq=False, kw_only=True)
class ScenarioResult(Result):
    """Common fields of every scenario's result.

    Attributes
    ----------
    parameters : dict
        The model parameters the scenario ran with.
    wall_seconds : float
        Wall time of the whole scenario, figures included.
    versions : dict
        Python and library versions.
    figures : tuple of str
        File names of the figures written (empty without ``out``).
    """

    #: The scenario's name as ``run.py`` spells it.
    name = "scenario"

    parameters: dict
    wall_seconds: float = math.nan
    versions: dict = field(default_factory=versions)
    figures: tuple = ()

    def to_dict(self) -> dict:
        """What ``summary.json`` holds: the scenario's name and every field as plain JSON."""
        return {"scenario": self.name, **super().to_dict()}

    def summary(self) -> str:
        """The name, the wall time and every scalar field, numbers to 4 significant digits
        (``to_dict()`` keeps every digit)."""
        lines = [f"{self.name}: {self.wall_seconds:.1f} s"]
        for key, value in self.to_dict().items():
            if key in ("scenario", "parameters", "versions", "figures", "wall_seconds", "runs",
                       "grid"):
                continue
            if isinstance(value, float):
                lines.append(f"  {key}: {fmt(value, digits=4)}")
            elif isinstance(value, (int, str, bool)) or value is None:
                lines.append(f"  {key}: {value}")
        return "\n".join(lines)

    def write_summary(self, out) -> None:
        """Write ``summary.json`` into ``out`` (atomically)."""
        write_json(Path(out) / "summary.json", self.to_dict())


class Timer:
    """Wall time since construction (``elapsed``)."""

    def __init__(self):
        self.start = time.perf_counter()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start


def pyplot():
    """matplotlib.pyplot on the Agg backend (figures are files here, never windows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> str:
    """Write ``fig`` as a PNG to ``path`` atomically, close it, return the file name."""
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=120, bbox_inches="tight")
    pyplot().close(fig)
    return path.name


def run_model(params: dict, steps: int, seed, progress: bool = False):
    """Build and run one model; return ``(model, divergence)`` (None, or step and message)."""
    model = FarmerModel(**params, rng=seed)
    try:
        model.run(steps, progress=progress)
    except MarketDivergence as exc:
        return model, {"step": exc.step, "message": str(exc)}
    return model, None


def bar(total: int, quiet: bool, desc: str, unit: str = "run"):
    """Progress counting runs (or another ``unit``).

    None when quiet; a bar on a terminal; otherwise (stderr sent to a file or a pipe, where a
    bar's carriage returns would fill the log) a :class:`LineProgress`, one line a finished
    run.
    """
    import sys

    if quiet:
        return None
    if sys.stderr.isatty():
        return progress_bar(total, True, desc=desc, unit=unit, leave=False)
    return LineProgress(total, desc, unit)


def elapsed_text(seconds: float) -> str:
    """``12.3 s``, ``4 min 05 s``, ``2 h 07 min``: a wall time as a log reads it."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    whole = int(seconds)
    if whole < 3600:
        return f"{whole // 60} min {whole % 60:02d} s"
    return f"{whole // 3600} h {whole % 3600 // 60:02d} min"


#: Progress lines of scenarios driven side by side (``paper``) are written whole.
_LINE_LOCK = threading.Lock()


def progress_line(text: str) -> None:
    """Write one line of progress to stderr, through tqdm on a terminal (so that it does not
    break a bar), flushed (a log shows it at once)."""
    import sys

    with _LINE_LOCK:
        if sys.stderr.isatty():
            from tqdm.auto import tqdm

            tqdm.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)


class LineProgress:
    """Progress for a log: ``desc: run 2 of 3 done, 1 min 04 s elapsed`` as each run ends.

    Has the part of a tqdm bar's interface that :func:`map_tasks` and the scenarios use
    (``update``, ``close``).
    """

    def __init__(self, total: int, desc: str, unit: str = "run"):
        self.total, self.desc, self.unit = total, desc, unit
        self.n = 0
        self._timer = Timer()

    def update(self, n: int = 1) -> None:
        self.n += n
        progress_line(f"{self.desc}: {self.unit} {self.n} of {self.total} done, "
                      f"{elapsed_text(self._timer.elapsed)} elapsed")

    def close(self) -> None:
        """Nothing to clear: every line stays in the log."""


def read_spec(path, tables: set, head: str, fields: set) -> tuple[dict, dict]:
    """A TOML specification file as ``(its tables, its [head] table)``, refusing with a
    ValueError a missing or invalid file, a table not in ``tables`` and a field of ``[head]``
    not in ``fields`` (sweeps and calibrations read their specs this way)."""
    import tomllib

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"spec: no file {str(path)!r}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"spec: {path.name} is not valid TOML ({exc})") from None
    unknown = sorted(set(data) - tables)
    if unknown:
        raise ValueError(f"spec: unknown table [{unknown[0]}]; known: {sorted(tables)}")
    top = dict(data.get(head, {}))
    extra = sorted(set(top) - fields)
    if extra:
        raise ValueError(f"{head}.{extra[0]}: unknown field; known: {sorted(fields)}")
    return data, top


def fmt(x, se=None, digits=3) -> str:
    """``x`` (and ``± se``) to ``digits`` significant digits; "n/a" for a missing number."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    text = f"{x:.{digits}g}"
    if se is not None and isinstance(se, float) and math.isfinite(se):
        text += f" ± {se:.2g}"
    return text


def spawn(seed: int, n: int):
    """``n`` independent ``(model_rng, analysis_rng)`` pairs from one root seed.

    ``numpy.random.SeedSequence(seed).spawn(n)``, each child split once more into a stream for
    the model and one for its analysis (bootstraps), so that a run's numbers do not depend on
    the other runs, on their order, or on arithmetic on seeds.
    """
    import numpy as np

    pairs = []
    for child in np.random.SeedSequence(seed).spawn(n):
        model_ss, analysis_ss = child.spawn(2)
        pairs.append((np.random.default_rng(model_ss), np.random.default_rng(analysis_ss)))
    return pairs


def single_threaded(func, *args):
    """``func(*args)`` with BLAS and OpenMP on one thread.

    A threaded BLAS sums a long dot product in an order that depends on its thread count, so
    the last bits of a least-squares fit would depend on where a task ran (Dask's workers run
    BLAS on one thread). One thread everywhere makes a task's result the same to the bit
    wherever and however it runs.
    """
    with _thread_pools().limit(limits=1):
        return func(*args)


_POOLS: list = []  # [(modules loaded when scanned, ThreadpoolController)]


def _thread_pools():
    """The process's thread pools, scanned again only when a module was imported since.

    ``threadpool_limits`` scans every loaded library each call (milliseconds: as long as a
    small simulation); a library is loaded by an import, so the scan is kept until one.
    """
    import sys

    from threadpoolctl import ThreadpoolController

    if not _POOLS or _POOLS[0][0] != len(sys.modules):
        _POOLS[:] = [(len(sys.modules), ThreadpoolController())]
    return _POOLS[0][1]


def is_dask_client(executor) -> bool:
    """True for a ``distributed.Client`` (whose ``submit`` takes ``pure=``)."""
    return type(executor).__module__.startswith("distributed")


def map_tasks(executor, func, arguments: list, progress=None, priority=0) -> list:
    """``[func(*args) for args in arguments]``, on ``executor`` when one is given.

    ``executor`` is None (run here, in order), a ``distributed.Client`` or any
    ``concurrent.futures.Executor``. Every task gets its own arguments, generators included,
    so the results do not depend on where or in what order the tasks ran. Results come back
    in the order of ``arguments``; ``progress`` (a bar) is advanced as each one arrives.
    ``priority`` (Dask only; one int for every task, or one per task) puts long tasks at the
    head of a shared cluster's queue, so that the last one to finish is not a long one
    started late.
    """
    if isinstance(priority, numbers.Integral):
        priority = [int(priority)] * len(arguments)
    elif len(priority) != len(arguments):
        raise ValueError(f"priority: expected one int or one per task ({len(arguments)}), "
                         f"got {len(priority)}")
    if executor is None:
        out = []
        for args in arguments:
            out.append(single_threaded(func, *args))
            if progress is not None:
                progress.update(1)
        return out
    if is_dask_client(executor):
        futures = [executor.submit(single_threaded, func, *args, pure=False,
                                   priority=rank) for args, rank in zip(arguments, priority)]
    else:
        futures = [executor.submit(single_threaded, func, *args) for args in arguments]
    out = []
    for future in futures:
        out.append(future.result())
        if progress is not None:
            progress.update(1)
    return out


#: pyplot keeps global state: scenarios that run side by side in threads (``paper`` with an
#: executor) draw their figures one at a time.
FIGURE_LOCK = threading.RLock()
