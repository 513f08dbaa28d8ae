"""Series storage: a Mesa ``DataCollector`` whose model variables live in numpy arrays.

Mesa's stock collector appends Python objects to lists at every step; a run of 10^7 steps would
hold 10^8 Python floats. :class:`SeriesCollector` keeps one preallocated, geometrically grown
numpy array per column, so memory is O(steps) machine words and the compiled engine can write
whole runs into it directly. It is still a ``mesa.DataCollector``: ``collect(model)`` records
one row and ``get_model_vars_dataframe()`` returns the frame, indexed by step, that
:meth:`market.FarmerModel.results` returns.

Mesa's view
-----------
``model_vars`` is what Mesa's tools (``mesa.batch_run``) read: one sequence per model variable
in which entry ``s`` is the state after step ``s`` and entry 0 the initial state (p_0 = v_0 =
r_0 = 0, which :meth:`get_model_vars_dataframe` does not list), as a Mesa model that collects at
its construction and after every step has it; plus the run's own reporters :data:`RUN_REPORTERS`
(its seed and whether and when it diverged), the same in every entry. The entries are read
from the numpy columns on demand (no copy). The columns themselves, step 1 first, are
:attr:`SeriesCollector.series`.

Mesa's ``agent_reporters`` work as Mesa documents them, with two differences: they are
collected for the model's traders (row order), not for the market maker, and only every
``agent_every`` steps and for the traders ``agent_select`` picks (all by default). A reporter
that names one of :data:`VECTOR_FIELDS` is read for all the traders at once from the book;
any other (a function, or another attribute) is called per trader. Records are keyed by the
step after which they were taken, as Mesa keys them. An attribute reporter gives None for a
trader without the attribute (a value investor has no ``lag``), so that one reporter serves a
mixed market; Mesa 3.3 does the same, Mesa 3.4.1 and later raise ``AttributeError``, and this
collector gives None on every Mesa.

From Mesa 3.4.1, ``mesa.batch_run`` finds the steps a collector holds in its
``_collection_steps`` (a list Mesa's own ``collect`` appends to; left empty, every row would
get the initial state): here it is every step from 0 to the last recorded, the steps
``model_vars`` holds.
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Sequence

import mesa
import numpy as np
import pandas as pd

__all__ = ["SeriesCollector", "ActiveSets", "COLUMNS", "RUN_REPORTERS", "VECTOR_FIELDS",
           "StepColumn", "AgentReport"]

#: Column name -> (dtype, meaning). Row ``n`` (1-based step) holds the state after step ``n``.
COLUMNS = {
    "price": (np.float64, "log price p_n"),
    "value": (np.float64, "log fundamental value v_n"),
    "ret": (np.float64, "return r_n = p_n - p_{n-1}"),
    "mispricing": (np.float64, "m_n = p_n - v_n"),
    "net_order": (np.float64, "net order flow of the step, sum of the active traders' orders"),
    "eta": (np.float64, "value increment eta_n = v_n - v_{n-1}"),
    "xi": (np.float64, "price noise xi_n of the impact function"),
    "active_value": (np.int64, "number of active traders of kind \"value\""),
    "active_trend": (np.int64, "number of active traders of kind \"trend\""),
    "active_other": (np.int64, "number of active traders of any other kind"),
}


#: Model reporters of a whole run (``model_vars`` entries equal at every step): the seed the
#: generator was made from (None for a Generator passed in), whether the market diverged and
#: at which step (None if it did not).
RUN_REPORTERS = ("seed", "diverged", "divergence_step")

#: Trader attributes that agent reporters read vectorised (columns of the model's
#: ``trader_frame()``, equal to the traders' own attributes).
VECTOR_FIELDS = ("unique_id", "kind", "capital", "activity", "holdings", "cash", "pnl",
                 "activations", "active", "order")


class StepColumn(Sequence):
    """One model variable indexed by step as Mesa reads it: ``[0]`` the initial state.

    ``column[s]`` is the value after step ``s`` (``0 <= s <= n``, negative indices count from
    the end); ``numpy.asarray(column)`` the ``n + 1`` values. ``values`` is either a numpy
    column of the steps ``1..n`` (read, not copied) or, for a run reporter, one value for all.
    """

    def __init__(self, values, initial, n: int):
        self._values = values
        self._initial = initial
        self._n = int(n)
        self._constant = not isinstance(values, np.ndarray)

    def __len__(self):
        return self._n + 1

    def __getitem__(self, step):
        if isinstance(step, slice):
            return np.asarray(self)[step]
        if not isinstance(step, numbers.Integral):
            raise TypeError(f"step: expected an integer, got {step!r}")
        s = int(step) + (self._n + 1 if step < 0 else 0)
        if not 0 <= s <= self._n:
            raise IndexError(f"step {step} not recorded (0..{self._n})")
        if self._constant:
            return self._values
        return self._initial if s == 0 else self._values[s - 1].item()

    def __array__(self, dtype=None, copy=None):
        if self._constant:
            return np.array([self._values] * (self._n + 1), dtype=dtype)
        out = np.empty(self._n + 1, dtype=dtype or self._values.dtype)
        out[0] = self._initial
        out[1:] = self._values[: self._n]
        return out

    def __repr__(self):
        return f"StepColumn(steps 0..{self._n})"


class AgentReport(Sequence):
    """The agent records of one report: Mesa's tuples ``(step, unique_id, *values)``, made on
    demand from the columns read at that step (numpy arrays or lists), so that a report of
    many traders costs a few arrays rather than a Python tuple per trader until it is read."""

    def __init__(self, step: int, uids: np.ndarray, columns: list):
        self.step, self._uids, self._columns = int(step), uids, columns

    def __len__(self):
        return len(self._uids)

    def __iter__(self):
        columns = [c.tolist() if isinstance(c, np.ndarray) else c for c in self._columns]
        return zip(itertools.repeat(self.step), self._uids.tolist(), *columns)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return list(self)[i]
        return (self.step, self._uids[i].item(),
                *(c[i].item() if isinstance(c, np.ndarray) else c[i] for c in self._columns))


class ActiveSets:
    """The active traders of every recorded step, stored flat (CSR: ``ptr`` and ``indices``).

    ``sets[n]`` is the array of trader indices active at step ``n`` (1-based), in the order
    their orders were summed.
    """

    def __init__(self):
        self.ptr = np.zeros(1, dtype=np.int64)
        self.indices = np.empty(0, dtype=np.int64)
        self._n = 0
        self._used = 0

    def __len__(self):
        return self._n

    def reserve(self, steps: int, per_step: float, slack: int = 0):
        """Make room for ``steps`` more steps of about ``per_step`` actives, plus ``slack``."""
        need_ptr = self._n + steps + 1
        if self.ptr.size < need_ptr:
            self.ptr = _grow(self.ptr, need_ptr)
        need = self._used + int(steps * per_step * 1.5) + slack + 16
        if self.indices.size < need:
            self.indices = _grow(self.indices, need)

    def append(self, active: np.ndarray):
        k = active.size
        if self._used + k > self.indices.size:
            self.indices = _grow(self.indices, self._used + k)
        if self._n + 2 > self.ptr.size:
            self.ptr = _grow(self.ptr, self._n + 2)
        self.indices[self._used : self._used + k] = active
        self._used += k
        self._n += 1
        self.ptr[self._n] = self._used

    @property
    def used(self) -> int:
        """Entries of ``indices`` in use."""
        return self._used

    def advance(self, steps: int, used: int) -> None:
        """Declare ``steps`` more steps, ``ptr`` and ``indices`` written in place by an engine."""
        self._n += steps
        self._used = used

    def set_length(self, steps: int, used: int) -> None:
        """Declare ``steps`` steps recorded, ``used`` entries in use (absolute: idempotent)."""
        self._n = steps
        self._used = used

    def state(self) -> dict:
        """Every recorded step's active set, as arrays (for a checkpoint)."""
        return {"ptr": self.ptr[: self._n + 1].copy(), "indices": self.indices[: self._used].copy()}

    @classmethod
    def from_state(cls, arrays: dict) -> ActiveSets:
        """The active sets of :meth:`state`."""
        sets = cls()
        sets.ptr = arrays["ptr"].astype(np.int64).copy()
        sets.indices = arrays["indices"].astype(np.int64).copy()
        sets._n = sets.ptr.size - 1
        sets._used = sets.indices.size
        return sets

    def __eq__(self, other):
        if not isinstance(other, ActiveSets):
            return NotImplemented
        return (self._n == other._n and np.array_equal(self.ptr[: self._n + 1],
                                                       other.ptr[: other._n + 1])
                and np.array_equal(self.indices[: self._used], other.indices[: other._used]))

    __hash__ = None

    def __getitem__(self, step: int) -> np.ndarray:
        if not 1 <= step <= self._n:
            raise IndexError(f"step {step} not recorded (1..{self._n})")
        return self.indices[self.ptr[step - 1] : self.ptr[step]].copy()


def _grow(arr: np.ndarray, need: int) -> np.ndarray:
    new = np.empty(max(need, 2 * arr.size, 16), dtype=arr.dtype)
    new[: arr.size] = arr
    return new


class SeriesCollector(mesa.DataCollector):
    """Model-level series of a :class:`market.FarmerModel`, one numpy array per column."""

    def __init__(self, capacity: int = 1024, agent_reporters: dict | None = None):
        super().__init__(agent_reporters=agent_reporters)
        self.model_reporters = {name: name for name in (*COLUMNS, *RUN_REPORTERS)}
        self._arrays = {name: np.empty(capacity, dtype=dt) for name, (dt, _) in COLUMNS.items()}
        self._n = 0
        #: The model whose run reporters ``model_vars`` reads (set by the model).
        self.model = None
        self.agent_every = 1
        self.agent_select = None
        self._agent_sources: dict = {}

    def __len__(self):
        return self._n

    @property
    def series(self) -> dict:
        """Column name -> numpy array of the recorded steps 1..n (views, not copies)."""
        return {name: arr[: self._n] for name, arr in self._arrays.items()}

    @property
    def model_vars(self) -> dict:
        """Mesa's view: name -> :class:`StepColumn`, ``[s]`` the state after step ``s``.

        The series columns (:data:`COLUMNS`, 0 at step 0) and the run reporters
        :data:`RUN_REPORTERS`. See the module docstring; the numpy columns are :attr:`series`.
        """
        series = self.series
        n = len(series["price"])
        out = {name: StepColumn(np.asarray(series[name]), dt(0).item(), n)
               for name, (dt, _) in COLUMNS.items()}
        model = self.model
        if model is not None:
            step = model.divergence_step
            out["seed"] = StepColumn(model.seed, None, n)
            out["diverged"] = StepColumn(step is not None, None, n)
            out["divergence_step"] = StepColumn(step, None, n)
        return out

    @model_vars.setter
    def model_vars(self, value):
        # mesa.DataCollector.__init__ assigns an empty dict; the arrays are the storage.
        if value:
            raise AttributeError("SeriesCollector.model_vars is read-only")

    @property
    def _collection_steps(self) -> range:
        """The steps :attr:`model_vars` holds, 0 to the last recorded (Mesa's name for it)."""
        return range(self._n + 1)

    @_collection_steps.setter
    def _collection_steps(self, value):
        # mesa.DataCollector.__init__ (3.4.1 and later) assigns an empty list.
        if value:
            raise AttributeError("SeriesCollector._collection_steps is read-only")

    def _new_agent_reporter(self, name, reporter):
        """Mesa's, except that an attribute reporter gives None for a trader without it."""
        if isinstance(reporter, str):
            attribute = reporter

            def attribute_reporter(agent):
                return getattr(agent, attribute, None)

            self.agent_reporters[name] = attribute_reporter
        else:
            super()._new_agent_reporter(name, reporter)

    def reserve(self, steps: int) -> None:
        """Make room for ``steps`` more rows without reallocating during a run."""
        need = self._n + steps
        for name, arr in self._arrays.items():
            if arr.size < need:
                self._arrays[name] = _grow(arr, need)

    def array(self, name: str) -> np.ndarray:
        """The whole (capacity-sized) storage array of a column, for engines writing in place."""
        return self._arrays[name]

    def advance(self, rows: int) -> None:
        """Declare ``rows`` more rows written in place by an engine."""
        self._n += rows

    def set_length(self, rows: int) -> None:
        """Declare ``rows`` rows recorded in all (absolute, so calling it twice is harmless)."""
        self._n = rows

    def load(self, columns: dict) -> None:
        """Replace the recorded series by ``columns`` (column -> array, all of one length)."""
        n = len(columns["price"])
        self._arrays = {name: np.empty(max(n, 1), dtype=dt) for name, (dt, _) in COLUMNS.items()}
        for name, arr in self._arrays.items():
            arr[:n] = (columns["price"] - columns["value"] if name == "mispricing"
                       and name not in columns else columns[name])
        self._n = n

    def add_agent_reporters(self, reporters: dict, every: int = 1, select=None) -> None:
        """Add Mesa agent reporters (name -> attribute name, function, or [function, args]).

        ``every`` (an integer >= 1) and ``select`` (None, a function of a trader returning
        whether to record it, or a sequence of book rows) apply to all the reporters.
        """
        if not isinstance(reporters, dict):
            raise ValueError(f"agent_reporters: expected a dict of name -> reporter, got "
                             f"{reporters!r}")
        if isinstance(every, bool) or not isinstance(every, numbers.Integral) or every < 1:
            raise ValueError(f"every: expected an integer >= 1 (steps between records), got "
                             f"{every!r}")
        if select is not None and not callable(select):
            try:
                rows = np.asarray(select)
            except (TypeError, ValueError):
                rows = np.asarray([None])
            if rows.ndim != 1 or (rows.size and rows.dtype.kind not in "iu") or (
                rows.size and rows.min() < 0
            ):
                raise ValueError(
                    f"select: expected a function of a trader or a sequence of trader rows "
                    f"(integers >= 0, trader.index), got {select!r}"
                )
            select = np.unique(rows.astype(np.int64))
        for name, reporter in reporters.items():
            if not (isinstance(reporter, (str, list)) or callable(reporter)):
                raise ValueError(f"agent_reporters: reporter {name!r} must be an attribute "
                                 f"name or a function of a trader, got {reporter!r}")
        for name, reporter in reporters.items():
            self._new_agent_reporter(name, reporter)
            self._agent_sources[name] = reporter
        self.agent_every = int(every)
        self.agent_select = select

    def _selected(self, model):
        """The book rows of the current traders the agent reporters record, increasing."""
        book = model.trader_book
        select = self.agent_select
        if select is None or callable(select):
            rows = book.live_rows()
            if select is None:
                return rows
            agents = book.agents
            return np.array([r for r in rows.tolist() if select(agents[r])], dtype=np.int64)
        rows = select[select < book.n]
        return rows[book.alive[rows]]

    def _record_agents(self, model):
        """Mesa's agent records of the selected current traders (row order)."""
        rows = self._selected(model)
        sources = self._agent_sources
        vector = {src for src in sources.values() if isinstance(src, str) and src in VECTOR_FIELDS}
        read = model.trader_columns(rows, vector | {"unique_id"}, as_arrays=True)
        traders = None
        columns = []
        for name, reporter in self.agent_reporters.items():
            src = sources.get(name)
            if isinstance(src, str) and src in vector:
                columns.append(read[src])
                continue
            if traders is None:
                agents = model.trader_book.agents
                traders = [agents[r] for r in rows.tolist()]
            columns.append([reporter(t) for t in traders])
        return AgentReport(model.steps, read["unique_id"], columns)

    def collect_agents(self, model) -> None:
        """Record the agent reporters now, if any and if the model's step is a multiple of
        ``agent_every``."""
        if self.agent_reporters and model.steps % self.agent_every == 0:
            self._agent_records[model.steps] = self._record_agents(model)

    def collect(self, model) -> None:
        """Record the model's current state as the next row (the Mesa collector protocol)."""
        if self._n >= self._arrays["price"].size:
            self.reserve(max(1, self._n))
        n = self._n
        for name, arr in self._arrays.items():
            arr[n] = getattr(model, name)
        self._n = n + 1
        self.collect_agents(model)

    def get_model_vars_dataframe(self) -> pd.DataFrame:
        """The recorded series, indexed by step (1..n), one column per model variable.

        No copy is made: the columns are views of the collector's arrays, so that a run of
        10^7 steps does not hold its series twice. Editing the frame still leaves the model
        alone: pandas copies a column on its first write (copy-on-write), because the frame
        keeps a second reference to each view; and the views are read-only, so that nothing
        can write through them into the arrays the engines read past returns from. Later
        steps do not change the frame (they write past its rows, or into new arrays).
        """
        n = self._n
        columns = {}
        for name, arr in self._arrays.items():
            view = arr[:n]
            view.flags.writeable = False  # the view only: the engines still write the array
            columns[name] = pd.Series(view, copy=False)
        frame = pd.DataFrame(columns, copy=False)
        frame.index = pd.RangeIndex(1, n + 1, name="step")
        # The Series stay alive with the frame: to pandas the frame's columns then have
        # another reference, so a write copies the column instead of touching the array.
        object.__setattr__(frame, "_series_views", columns)
        return frame
