"""The trader book: every trader's parameters and state as rows of one record array.

A market's traders are thin Mesa agents; what they own lives here, one row per trader, rows in
creation order (row ``i`` is the ``i``-th trader created in the model, whatever its class). A
removed trader keeps its row, so that its state stays readable, but is marked retired: it is
never drawn active again.

Layout, chosen for the compiled engine's access pattern
--------------------------------------------------------
The per-step work touches, for each active trader, its parameters (capital, lag, strategy) and
its ledger (holdings, cash, last order, activations, last active step). These eight numbers are
one row of a C-contiguous ``(capacity, 8)`` float64 array aligned to 64 bytes, so one active
trader costs one cache line. The sampler visits each bin's members in increasing row order, so
the rows of one step are read in increasing address order. Integers (lag, strategy,
activations, last active step) are stored as float64, exact below 2**53.

Columns that the step does not read (activity, whether the row is retired, unique id, whether
the trader counts as a value investor) are kept in separate arrays, and so are the P&L columns
(below): the cost, written at each fill, in a dense array of its own (eight traders a cache
line, an eighth of the rows' memory, so it mostly stays in cache; measured, this costs the
constant-capital step less than widening the rows to two cache lines), and the P&L at the last
capital sweep, touched by sweeps only.
Profit and loss
---------------
P&L is counted in log-return units, which stay finite over long runs (cash, in price-level
units, overflows once the log price passes about 709). Over the step ``n -> n+1`` trader ``i``
earns ``pnl_{i,n+1} = h_{i,n} r_{n+1}``, where ``h_{i,n}`` is its holdings *before* the step's
fill (after the fill of step ``n``): an order placed at time ``n`` is filled at ``p_{n+1}``
and so earns nothing from ``r_{n+1}``. Summed by parts, the cumulative P&L is

    PnL_{i,n} = sum_{k<n} h_{i,k} r_{k+1} = h_{i,n} p_n - cost_i,
    cost_i = sum over fills of omega p_{fill},

so the book keeps only ``cost`` (:attr:`TraderBook.cost`: ``cost += omega * p_{n+1}`` at
each fill, next to ``cash -= omega * exp(p_{n+1})``) and the P&L of every trader is read in
O(1) at any time, with no per-step work for inactive traders. The market maker holds the other
side. :attr:`TraderBook.swept` holds the P&L at the last sweep of a capital rule
(``market.capital``).

Strategies
----------
Each trader class that joins the book gets a strategy id, a row of :attr:`TraderBook.coef`
(the class's linear coefficients on ``r_n``, ``eta_n`` and ``r_{n-theta}``; zeros for a class
whose order rule is Python only) and a flag :attr:`TraderBook.compiled` saying whether the
compiled engine may run it. :attr:`TraderBook.live` counts each strategy's current traders, so
that asking whether a market can be compiled costs O(number of classes), not O(N).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "TraderBook", "FIELDS", "CAPITAL", "LAG", "STRATEGY", "HOLDINGS", "CASH", "LAST_ORDER",
    "ACTIVATIONS", "LAST_ACTIVE_STEP",
]

#: The columns of :attr:`TraderBook.records`, in order.
FIELDS = ("capital", "lag", "strategy", "holdings", "cash", "last_order", "activations",
          "last_active_step")
CAPITAL, LAG, STRATEGY, HOLDINGS, CASH, LAST_ORDER, ACTIVATIONS, LAST_ACTIVE_STEP = range(8)

_WIDTH = len(FIELDS)
_ALIGN = 64  # bytes: one cache line per row


def _aligned_rows(capacity: int) -> np.ndarray:
    """A zeroed ``(capacity, 8)`` float64 array whose rows start on 64-byte boundaries."""
    flat = np.zeros(capacity * _WIDTH + _ALIGN // 8, dtype=np.float64)
    shift = (-flat.ctypes.data % _ALIGN) // 8
    return flat[shift : shift + capacity * _WIDTH].reshape(capacity, _WIDTH)


class TraderBook:
    """The rows of every trader of one model (see the module docstring).

    Parameters
    ----------
    model : mesa.Model
        The model whose traders this book holds.
    capacity : int
        Rows allocated up front; the book grows geometrically.

    Attributes
    ----------
    n : int
        Rows in use (traders ever created in the model, removed ones included).
    rec : ndarray, shape (capacity, 8)
        The whole row array, written in place by the engines and the agents' properties.
        It is reallocated when the book grows: look it up again rather than keep it.
    cells : memoryview
        The same storage as ``rec`` as a 2-D memoryview: ``cells[row, field]`` reads and
        writes one Python float, several times faster than indexing the array.
    agents : list
        Row -> the trader agent, or None once it has been removed.
    uid : ndarray of int64
        Every row's Mesa ``unique_id`` (whole storage, as ``rec``).
    cost_store : ndarray, shape (capacity, 1)
        Every row's cost in log-price units (whole storage; 2-D so that the compiled engine
        can prefetch a row of it, as of ``rec``); :attr:`cost` is the view of the rows in use.
    swept_store : ndarray, shape (capacity,)
        Every row's P&L at the last capital sweep (whole storage; :attr:`swept`).
    version : int
        Incremented whenever the set of traders that can be drawn changes (a join, a removal,
        an activity change): a sampler built at another version is stale.
    param_version : int
        Incremented whenever any parameter (capital, lag, activity) or membership changes.
    """

    def __init__(self, model, capacity: int = 64):
        self.model = model
        capacity = max(int(capacity), 1)
        self.rec = _aligned_rows(capacity)
        self.cells = memoryview(self.rec)
        self._activity = np.zeros(capacity, dtype=np.float64)
        self._alive = np.zeros(capacity, dtype=bool)
        self._is_value = np.zeros(capacity, dtype=bool)
        self.uid = np.zeros(capacity, dtype=np.int64)
        self.cost_store = np.zeros((capacity, 1), dtype=np.float64)
        self.swept_store = np.zeros(capacity, dtype=np.float64)
        self.n = 0
        self.agents: list = []
        self.strategies: list[type] = []
        self._strategy_of: dict[type, int] = {}
        self.coef = np.zeros((0, 3), dtype=np.float64)
        self.strategy_is_value = np.zeros(0, dtype=np.int64)
        self.compiled: list[bool] = []
        self.live = np.zeros(0, dtype=np.int64)
        self.version = 0
        self.param_version = 0

    # ------------------------------------------------------------------ lookup
    @classmethod
    def of(cls, model) -> TraderBook:
        """The model's book, created (as ``model.trader_book``) on first use."""
        book = getattr(model, "trader_book", None)
        if book is None:
            book = cls(model)
            model.trader_book = book
        return book

    @property
    def records(self) -> np.ndarray:
        """The ``(n, 8)`` rows in use (a view; columns as in :data:`FIELDS`)."""
        return self.rec[: self.n]

    @property
    def activity(self) -> np.ndarray:
        """Every row's activity ``p_i`` (a view; retired rows keep theirs)."""
        return self._activity[: self.n]

    @property
    def alive(self) -> np.ndarray:
        """Whether each row's trader is still in the market (a view)."""
        return self._alive[: self.n]

    @property
    def alive_store(self) -> np.ndarray:
        """Whether each row's trader is in the market, over the whole storage (for kernels)."""
        return self._alive

    @property
    def is_value(self) -> np.ndarray:
        """Whether each row's trader counts as a value investor (``kind == "value"``)."""
        return self._is_value[: self.n]

    @property
    def cost(self) -> np.ndarray:
        """Every row's ``cost = sum omega p_fill`` in log-price units (a view; module docstring)."""
        return self.cost_store[: self.n, 0]

    @property
    def swept(self) -> np.ndarray:
        """Every row's P&L at the last capital sweep (a view; ``market.capital``)."""
        return self.swept_store[: self.n]

    def pnl(self, log_price: float, rows=None) -> np.ndarray:
        """Cumulative P&L ``h p - cost`` of ``rows`` (default: every row) at log price ``p``."""
        if rows is None:
            rows = slice(0, self.n)
        with np.errstate(all="ignore"):  # a diverged price makes them inf or nan, silently
            return self.rec[rows, HOLDINGS] * log_price - self.cost_store[rows, 0]

    def column(self, name: str) -> np.ndarray:
        """One column of :data:`FIELDS` over the rows in use (a view)."""
        return self.rec[: self.n, FIELDS.index(name)]

    def live_rows(self) -> np.ndarray:
        """Rows of the traders currently in the market, increasing."""
        return np.flatnonzero(self._alive[: self.n])

    def effective_activity(self) -> np.ndarray:
        """Activity with retired rows at 0: what the sampler is built from."""
        n = self.n
        return np.where(self._alive[:n], self._activity[:n], 0.0)

    # ------------------------------------------------------------------ strategies
    def strategy_id(self, cls: type) -> int:
        """The strategy id of a trader class, registering the class on first sight."""
        sid = self._strategy_of.get(cls)
        if sid is not None:
            return sid
        sid = len(self.strategies)
        coefficients = cls.compiled_coefficients()
        row = np.zeros((1, 3)) if coefficients is None else np.array([coefficients], float)
        self.strategies.append(cls)
        self._strategy_of[cls] = sid
        self.coef = np.ascontiguousarray(np.vstack([self.coef, row]))
        self.strategy_is_value = np.append(self.strategy_is_value, int(cls.kind == "value"))
        self.compiled.append(coefficients is not None)
        self.live = np.append(self.live, 0)
        return sid

    def python_only_classes(self) -> list[type]:
        """Classes with traders in the market that only the agent engine can run."""
        return [cls for cls, ok, n in zip(self.strategies, self.compiled, self.live)
                if n > 0 and not ok]

    def kinds(self) -> np.ndarray:
        """Each strategy's ``kind`` label, indexed by strategy id (object array)."""
        return np.array([cls.kind for cls in self.strategies] or [""], dtype=object)

    # ------------------------------------------------------------------ rows
    def _reserve(self, extra: int) -> None:
        need = self.n + extra
        cap = self.rec.shape[0]
        if need <= cap:
            return
        cap = max(need, 2 * cap)
        rec = _aligned_rows(cap)
        rec[: self.n] = self.rec[: self.n]
        self.rec = rec
        self.cells = memoryview(rec)
        for name in ("_activity", "_alive", "_is_value", "uid", "swept_store"):
            old = getattr(self, name)
            new = np.zeros(cap, dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)
        cost = np.zeros((cap, 1), dtype=np.float64)
        cost[: self.n] = self.cost_store[: self.n]
        self.cost_store = cost

    def add_rows(self, cls: type, capital, activity, lag, unique_ids) -> int:
        """Append rows for ``len(unique_ids)`` traders of class ``cls``; return the first row.

        The values must have been validated by the caller (see ``agents.traders``).
        """
        k = len(unique_ids)
        self._reserve(k)
        sid = self.strategy_id(cls)
        lo, hi = self.n, self.n + k
        rec = self.rec
        rec[lo:hi, CAPITAL] = capital
        rec[lo:hi, LAG] = lag
        rec[lo:hi, STRATEGY] = sid
        rec[lo:hi, HOLDINGS:] = 0.0
        self.cost_store[lo:hi] = 0.0
        self.swept_store[lo:hi] = 0.0
        self._activity[lo:hi] = activity
        self._alive[lo:hi] = True
        self._is_value[lo:hi] = bool(self.strategy_is_value[sid])
        self.uid[lo:hi] = unique_ids
        self.n = hi
        self.live[sid] += k
        self.version += 1
        self.param_version += 1
        return lo

    def retire(self, row: int) -> None:
        """Take a row out of the market (idempotent); its values stay readable."""
        if not self._alive[row]:
            return
        self._alive[row] = False
        self.live[int(self.rec[row, STRATEGY])] -= 1
        self.agents[row] = None
        self.version += 1
        self.param_version += 1

    def set_activity(self, row: int, value: float) -> None:
        """Set a row's activity (validated by the caller); the sampler becomes stale."""
        self._activity[row] = value
        self.version += 1
        self.param_version += 1

    def set_parameter(self, row: int, field: int, value: float) -> None:
        """Set a row's capital or lag (validated by the caller)."""
        self.rec[row, field] = value
        self.param_version += 1

    def count_value(self, rows: np.ndarray) -> int:
        """How many of ``rows`` count as value investors."""
        if len(rows) <= 48:
            flags = self._is_value
            return sum(1 for i in rows.tolist() if flags[i])
        return int(np.count_nonzero(self._is_value[rows]))

    def fill_rows(self, rows: np.ndarray, orders, level: float, step: int,
                  log_price: float | None = None) -> None:
        """Book the orders of ``rows`` (distinct) filled at the price level ``level``.

        The same operations, in the same rounding, as :meth:`agents.Trader.fill` and the
        compiled engine: ``holdings += omega``, ``cash -= omega * level``,
        ``cost += omega * log_price``. ``log_price`` defaults to ``log(level)``; the engines
        pass ``p_{n+1}`` itself (``log(exp(p))`` is not always ``p`` to the bit).
        """
        if log_price is None:
            log_price = float(np.log(level))
        cost = self.cost_store
        if len(rows) <= 48:  # one element at a time is cheaper than numpy's fancy indexing
            cells = self.cells
            for i, omega in zip(rows.tolist(), orders.tolist()):
                cells[i, HOLDINGS] = cells[i, HOLDINGS] + omega
                cells[i, CASH] = cells[i, CASH] - omega * level
                cost[i, 0] += omega * log_price
                cells[i, LAST_ORDER] = omega
                cells[i, ACTIVATIONS] = cells[i, ACTIVATIONS] + 1.0
                cells[i, LAST_ACTIVE_STEP] = step
            return
        rec = self.rec
        rec[rows, HOLDINGS] += orders
        with np.errstate(all="ignore"):  # an overflowed price makes cash inf or nan, silently
            rec[rows, CASH] -= orders * level
            cost[rows, 0] += orders * log_price
        rec[rows, LAST_ORDER] = orders
        rec[rows, ACTIVATIONS] += 1.0
        rec[rows, LAST_ACTIVE_STEP] = step

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["cells"]  # a memoryview cannot be pickled; it is rebuilt from rec
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.cells = memoryview(self.rec)

    def __len__(self):
        return int(self._alive[: self.n].sum())

    def __repr__(self):
        return f"TraderBook(rows={self.n}, traders={len(self)}, strategies={len(self.strategies)})"
