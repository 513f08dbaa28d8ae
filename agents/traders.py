"""Traders as thin Mesa agents over the trader book (paper section 2.3, ``docs/model.md``).

Each trader has its own capital ``c_i >= 0`` and activity probability ``p_i`` in ``[0, 1]``,
and, when its strategy looks back, an integer lag ``theta_i >= 1``. A trader object holds no
numbers itself: its properties read and write its own row of the model's
:class:`~agents.book.TraderBook` (validated on write: a bad value raises ``ValueError`` naming
the parameter and leaves the book unchanged).

Membership is Mesa's: ``SomeTrader(model, ...)`` registers the trader in ``model.agents`` and
appends its row to the book, so it trades from the model's next step; ``trader.remove()``
takes it out of ``model.agents`` and retires its row (never drawn again, state kept).

Strategies
----------
The order rule is a pure method, :meth:`Trader.order_rule`, that reads a
:class:`~agents.state.MarketState` and returns the order for the step ``n -> n+1``.

*Linear position strategies* (:class:`LinearTrader`) order a fixed linear combination of the
last return, the last value increment and the return at the trader's lag, times its capital::

    omega_i = c_i (a_r r_n + a_eta eta_n + a_lag r_{n - theta_i})     (r_k = 0 for k < 1)

with the class's ``coefficients = (a_r, a_eta, a_lag)``. Named members:

=====================  ===================  ==========================================
class                  (a_r, a_eta, a_lag)  rule
=====================  ===================  ==========================================
:class:`ValueInvestor`  (-1, +1, 0)         ``-c_i (r_n - eta_n)``
:class:`TrendFollower`  (+1, 0, -1)         ``c_i (r_n - r_{n-theta_i})``
:class:`Contrarian`     (-1, 0, +1)         ``-c_i (r_n - r_{n-theta_i})``
=====================  ===================  ==========================================

Both engines run every linear strategy. To declare a new one, subclass :class:`LinearTrader`
and set the class attributes ``coefficients`` (and ``kind``, a label)::

    class HalfChartist(LinearTrader):
        kind = "half-chartist"
        coefficients = (0.5, 0.0, -0.5)

A class whose ``a_lag`` is not 0 takes a ``lag`` argument; the others take none. The
arithmetic is done in the order written above (``a_r r + a_eta eta``, then ``+ a_lag r_lag``
when ``a_lag != 0``, then times ``c_i``), identically by both engines, so that they agree to
the bit.

*Any other strategy*: subclass :class:`Trader` (or a linear class) and define
``order_rule`` in the class body. Such a class runs on the agent engine only (the compiled
engine refuses a market that holds one, naming the class).
"""

from __future__ import annotations

import gc
import itertools
import math
import numbers
import weakref
from collections import defaultdict

import mesa
import numpy as np
from mesa.agent import AgentSet

from .book import (
    ACTIVATIONS, CAPITAL, CASH, HOLDINGS, LAG, LAST_ACTIVE_STEP, LAST_ORDER, TraderBook,
)
from .state import MarketState

__all__ = [
    "Trader", "LinearTrader", "ValueInvestor", "TrendFollower", "Contrarian",
    "check_capital", "check_activity", "check_lag",
]


def check_capital(value) -> float:
    """``c_i``: a finite number >= 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
        math.isfinite(value) and value >= 0
    ):
        raise ValueError(f"capital: expected a finite capital >= 0, got {value!r}")
    return float(value)


def check_activity(value) -> float:
    """``p_i``: a probability in [0, 1]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (0 <= value <= 1):
        raise ValueError(f"activity: expected an activity probability in [0, 1], got {value!r}")
    return float(value)


def check_lag(value) -> int:
    """``theta_i``: an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"lag: expected an integer >= 1, got {value!r}")
    return int(value)


def check_real(name: str, value, finite: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or (
        finite and not math.isfinite(value)
    ):
        what = "a finite number" if finite else "a number"
        raise ValueError(f"{name}: expected {what}, got {value!r}")
    return float(value)


def check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name}: expected an integer >= 0, got {value!r}")
    return int(value)


def per_trader_values(name: str, value, n: int, check, lo: float, hi: float, what: str) -> np.ndarray:
    """A scalar (checked once) or a length-``n`` sequence (checked vectorised) as floats."""
    if np.ndim(value) == 0:
        return np.full(n, check(value.item() if isinstance(value, np.ndarray) else value))
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {what} or one per trader, got {value!r}") from None
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected one value per trader ({n}), got shape {arr.shape}")
    bad = ~np.isfinite(arr) | (arr < lo) | (arr > hi)
    if name == "lag":
        bad |= arr != np.round(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: expected {what}, got {float(arr[i])!r} (trader {i})")
    return arr.copy()


class _ModelIdCounters:
    """Mesa's table of per-model id counters, each model held weakly and keyed by identity.

    Mesa 3.3 (up to 3.4.1) keeps ``Agent._ids``, a ``defaultdict`` keyed by the model, as a
    class attribute: it holds every model ever given an agent, with its agents, its book and
    its series, for as long as the process lives (mesa/mesa#3179; from Mesa 3.4.2 the model
    counts its own ids). A process running 10^6-step markets of the paper's population one after another
    kept 81 MB more after each (``/proc/self/statm``, 2026-12-18).

    This table gives the same counters, created on first use with Mesa's own factory, and
    drops a model's counter when the model is freed (``weakref.finalize``). It is keyed by
    ``id(model)``, so that models that compare equal keep counters of their own, and a missing
    counter is stored with ``dict.setdefault``, so that two threads giving a model its first
    agents at once get one counter. An object that cannot be weakly referenced is held, as
    Mesa's table held every model.
    """

    def __init__(self, factory, items=()):
        self.factory = factory
        self._counters = {}  # id(model) -> its counter
        self._held = {}  # id(model) -> the model, for those without weak references
        for model, counter in items:
            self[model] = counter

    def _watch(self, model, key) -> None:
        try:
            weakref.finalize(model, self._counters.pop, key, None).atexit = False
        except TypeError:  # no weak references to it: keep it, and its id, alive
            self._held[key] = model

    def __getitem__(self, model):
        key = id(model)
        counter = self._counters.get(key)
        if counter is None:
            fresh = self.factory()
            counter = self._counters.setdefault(key, fresh)
            if counter is fresh:
                self._watch(model, key)
        return counter

    def __setitem__(self, model, counter) -> None:
        key = id(model)
        if key not in self._counters:
            self._watch(model, key)
        self._counters[key] = counter

    def __contains__(self, model) -> bool:
        return id(model) in self._counters

    def __len__(self) -> int:
        return len(self._counters)


def _release_models_held_by_mesa() -> None:
    """Put :class:`_ModelIdCounters` in place of Mesa's ``Agent._ids`` (Mesa 3.3 to 3.4.1).

    Done once, at import: every Mesa model in the process, ours or not, gets the same ids
    as before (models that compare equal now count apart: see :class:`_ModelIdCounters`) and
    is freed when its last other reference goes; the counters of models made before the
    import are carried over. A Mesa without the table (from 3.4.2) or with another kind
    of table is left as it is.
    """
    table = mesa.Agent.__dict__.get("_ids")
    if type(table) is defaultdict and table.default_factory is not None:
        mesa.Agent._ids = _ModelIdCounters(table.default_factory, list(table.items()))


_release_models_held_by_mesa()


def _id_table():
    """Mesa's per-model id counters, or None where the model counts its own ids.

    The one place the package tells Mesa's two ways of numbering agents apart, by the
    feature: up to Mesa 3.4.1, ``Agent._ids`` (a class-level table of counters, see
    :class:`_ModelIdCounters`) and ``Agent.__init__`` draws an agent's id from it; from
    Mesa 3.4.2, ``model.agent_id_counter`` and ``Model.register_agent`` assigns the id to
    the agent it registers (and advances the counter). Both start at 1 and give ids in
    creation order, so a market gets the same ids on either.
    """
    return getattr(mesa.Agent, "_ids", None)


def new_unique_ids(model, n: int) -> np.ndarray:
    """The unique ids Mesa gives the next ``n`` agents of ``model``, in order.

    With Mesa's table (:func:`_id_table`) they are drawn from it here; where the model
    counts, they are read here and the registration that follows (``register_agent``, or
    :func:`register_many`) takes them.
    """
    counters = _id_table()
    if counters is not None:
        return np.fromiter(itertools.islice(counters[model], n), np.int64, count=n)
    start = int(model.agent_id_counter)
    return np.arange(start, start + n, dtype=np.int64)


def register_many(model, cls: type, agents: list) -> None:
    """Add many agents of one class to Mesa's registry at once.

    Does what ``mesa.Model.register_agent`` does for each agent, in bulk: the strong registry
    and the two weak agent sets (all agents, agents of this type). The weak sets get plain
    weak references (one shared per agent) rather than one with a callback per set: an agent
    in the registry is alive, and :meth:`Trader.remove` takes it out of both sets explicitly.
    Falls back to one ``register_agent`` call per agent if Mesa's layout is not the expected.
    """
    try:
        registry = model._agents
        by_type = model._agents_by_type
        everyone = model._all_agents._agents.data
    except AttributeError:  # not the layout of Mesa 3.x: one registration at a time
        for agent in agents:
            model.register_agent(agent)
        return
    registry.update(dict.fromkeys(agents))
    refs = dict.fromkeys(map(weakref.ref, agents))
    everyone.update(refs)
    own = by_type.get(cls)
    if own is None:
        by_type[cls] = own = AgentSet([], random=model.random)
    own._agents.data.update(refs)
    if agents and _id_table() is None:
        # register_agent would have advanced the model's counter past each agent's id.
        model.agent_id_counter = int(agents[-1].unique_id) + 1


def next_unique_id(model) -> int:
    """The unique id Mesa would give the model's next agent (not consumed)."""
    counters = _id_table()
    if counters is not None:
        # itertools.count has no peek: take one and put a counter starting there back.
        value = next(counters[model])
        counters[model] = itertools.count(value)
        return int(value)
    return int(model.agent_id_counter)


def set_next_unique_id(model, value: int) -> None:
    """Make Mesa give ``value`` to the model's next agent (for a restored model)."""
    counters = _id_table()
    if counters is not None:
        counters[model] = itertools.count(int(value))
    else:
        model.agent_id_counter = int(value)


def register_rows(model, agents: list) -> None:
    """Register restored agents with Mesa in the order given (row order), as they first were.

    Mesa's registry and agent sets keep insertion order; a restored market must list its
    traders in the order an uninterrupted run does, i.e. by row, whatever their class. Each
    agent keeps the id it carries (its book row's): where ``register_agent`` assigns ids
    (:func:`_id_table`), the model's counter is set to that id before the call. The model's
    counter is the caller's to set afterwards (:func:`set_next_unique_id`).
    """
    try:
        registry = model._agents
        by_type = model._agents_by_type
        everyone = model._all_agents._agents.data
    except AttributeError:
        assigns = _id_table() is None
        for agent in agents:
            if assigns:
                model.agent_id_counter = int(agent.unique_id)
            model.register_agent(agent)
        return
    for agent in agents:
        registry[agent] = None
        ref = weakref.ref(agent)
        everyone[ref] = None
        cls = type(agent)
        own = by_type.get(cls)
        if own is None:
            by_type[cls] = own = AgentSet([], random=model.random)
        own._agents.data[ref] = None


def resolve_strategy(declaration: dict) -> type:
    """The trader class a checkpoint's strategy ``declaration`` names (see ``declaration()``).

    The class is imported by ``module:qualname``; it must declare the same thing it declared
    when the checkpoint was written. A :class:`LinearTrader` class that cannot be imported (one
    defined in a notebook, say) is rebuilt from its coefficients and kind, which are all that
    its traders' orders depend on. Any other class that cannot be imported is refused.

    Raises
    ------
    ValueError
        Naming the class: not importable (and not linear), or declaring something else now.
    """
    name = declaration["class"]
    module_name, _, qualname = name.partition(":")
    cls = None
    try:
        import importlib

        obj = importlib.import_module(module_name)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        cls = obj
    except (ImportError, AttributeError):
        cls = None
    if isinstance(cls, type) and issubclass(cls, Trader):
        now = cls.declaration()
        if now != declaration:
            raise ValueError(
                f"strategy {name}: the class now declares {now}, the checkpoint was written "
                f"with {declaration}")
        return cls
    if declaration.get("coefficients") is not None and declaration.get("linear"):
        rebuilt = type(qualname.rsplit(".", 1)[-1], (LinearTrader,), {
            "__slots__": (), "kind": declaration["kind"],
            "coefficients": tuple(declaration["coefficients"]),
            "__module__": module_name, "__qualname__": qualname,
            "__doc__": f"Rebuilt from a checkpoint: the linear strategy {name}.",
        })
        if rebuilt.declaration() != declaration:
            raise ValueError(f"strategy {name}: cannot be rebuilt from {declaration}")
        return rebuilt
    raise ValueError(
        f"strategy {name}: cannot be imported, and only linear strategies can be rebuilt from "
        f"their declaration; make the class importable to resume this run")


def attach_agents(model, cls: type, book, first: int, n: int) -> list:
    """Thin agents of ``cls`` for the book's rows ``first .. first + n - 1``, registered.

    The bulk half of creating traders (after ``book.add_rows``): one object per row, no
    ``__init__`` (the row holds everything), registered with Mesa in bulk. Returns them in
    row order.
    """
    new = object.__new__
    paused = gc.isenabled()
    gc.disable()  # a million new objects would otherwise trigger many full collections
    try:
        agents = [new(cls) for _ in range(n)]
        for agent, row in zip(agents, range(first, first + n)):
            agent._book = book
            agent._row = row
        book.agents.extend(agents)
        register_many(model, cls, agents)
    finally:
        if paused:
            gc.enable()
    return agents


class Trader(mesa.Agent):
    """A trader with its own capital and activity probability, stored in the model's book.

    Parameters
    ----------
    model : mesa.Model
        The market this trader joins (any Mesa model; :class:`market.FarmerModel` trades it).
    capital : float
        ``c_i >= 0``.
    activity : float
        ``p_i``, the probability of being active at a step.

    Attributes
    ----------
    index : int
        The trader's row in the book (creation order within the model).
    holdings : float
        Position: the sum of all filled orders.
    cash : float
        Cash in log-price units: each filled order ``omega`` costs ``omega * p_{n+1}``, so
        ``cash = -sum omega p_fill`` (``agents.book``, "Money, in log units"). Finite for any
        run that does not diverge; it is bookkeeping and does not feed back into the dynamics.
    pnl : float
        Cumulative profit and loss, which is also the trader's wealth, in log-return units:
        ``holdings * p_n + cash``, the sum over the steps so far of the holdings before each
        step's fill times that step's return. Read-only.
    activations : int
        Number of steps at which the trader was active.
    last_order : float
        The last order it placed (whenever that was).
    last_active_step : int
        The step at which it last traded (0: never).
    """

    __slots__ = ("_book", "_row")
    kind = "trader"
    pos = None  # Mesa's spaces set it per agent; traders live in no space

    def __init__(self, model, capital: float, activity: float):
        self._join(model, check_capital(capital), check_activity(activity), 0)

    def _join(self, model, capital: float, activity: float, lag: int) -> None:
        book = TraderBook.of(model)
        self._book = book
        self._row = book.add_rows(type(self), capital, activity, lag, new_unique_ids(model, 1))
        book.agents.append(self)
        model.register_agent(self)

    # ------------------------------------------------------------------ creation in bulk
    @classmethod
    def compiled_coefficients(cls):
        """``(a_r, a_eta, a_lag)`` if the compiled engine can run this class, else None."""
        return None

    @classmethod
    def has_lag(cls) -> bool:
        """Whether traders of this class take a ``lag``."""
        return False

    #: A Python strategy (one with its own ``order_rule``) whose traders keep state of their
    #: own, outside the book, opts in to checkpoints and streamed runs by naming that state
    #: here: a tuple of attribute names holding numbers (saved and restored per trader), ``()``
    #: if it keeps none. ``None`` (the default) means undeclared: such a market can be run,
    #: but not checkpointed or streamed.
    state_fields: tuple | None = None
    #: How many past returns a Python strategy's ``order_rule`` may read (with
    #: ``MarketState.past_return``); a streamed run keeps at least this many. Only used for a
    #: class that declares ``state_fields``.
    lookback: int = 0

    @classmethod
    def declaration(cls) -> dict:
        """What a checkpoint records of this class, JSON: its name, kind and rule's form.

        ``class`` is ``module:qualname``; ``linear`` says whether the compiled engine runs
        it as a linear strategy with ``coefficients``; ``state_fields`` are the per-trader
        attributes of a Python strategy (``None`` if undeclared).
        """
        coefficients = cls.compiled_coefficients()
        fields = cls.state_fields
        return {
            "class": f"{cls.__module__}:{cls.__qualname__}",
            "kind": cls.kind,
            "linear": coefficients is not None,
            "coefficients": None if coefficients is None else [float(a) for a in coefficients],
            "state_fields": None if fields is None else [str(f) for f in fields],
            "lookback": int(cls.lookback),
        }

    @classmethod
    def checkpoint_refusal(cls) -> str | None:
        """Why a checkpoint cannot rebuild traders of this class, or None if it can."""
        if cls.compiled_coefficients() is not None:
            return None
        if cls.state_fields is None:
            return (f"{cls.__name__} traders have a Python order_rule and declare no "
                    f"state_fields: a checkpoint cannot rebuild them (declare the per-trader "
                    f"state they keep, e.g. state_fields = () if none, and their lookback)")
        if "<locals>" in cls.__qualname__:
            return (f"{cls.__name__} is defined inside a function: a resumed run could not "
                    f"import it (define it at module level)")
        return None

    @classmethod
    def is_declared(cls) -> bool:
        """Whether the class is a declared strategy (``agents.strategies``): fields and a rule."""
        return False

    @classmethod
    def fields(cls) -> tuple:
        """The per-trader fields the class keeps in the book's ``ext`` array (none here)."""
        return ()


    @classmethod
    def create_many(cls, model, n: int, capital, activity, lag=None) -> list:
        """Create ``n`` traders of this class at once; return them in row order.

        ``capital``, ``activity`` and ``lag`` are each a scalar or one value per trader. The
        values are validated vectorised (a bad one raises ``ValueError`` naming the parameter
        and the trader, and creates nothing), the rows are filled in one go and the agents are
        registered with Mesa in bulk. The result is what ``n`` calls of the constructor give.
        A class that defines its own ``__init__`` is built by calling it ``n`` times.
        """
        n = check_count("n", n)
        cap = per_trader_values("capital", capital, n, check_capital, 0.0, math.inf, "a finite capital >= 0")
        act = per_trader_values("activity", activity, n, check_activity, 0.0, 1.0,
                      "an activity probability in [0, 1]")
        if cls.has_lag():
            if lag is None:
                raise ValueError(f"lag: {cls.__name__} needs a lag (an integer >= 1)")
            lags = per_trader_values("lag", lag, n, check_lag, 1.0, math.inf, "an integer >= 1")
        elif lag is not None:
            raise ValueError(f"lag: {cls.__name__} takes no lag, got {lag!r}")
        else:
            lags = np.zeros(n)
        if cls.__init__ not in (Trader.__init__, LinearTrader.__init__):
            extra = (lags.astype(np.int64).tolist(),) if cls.has_lag() else ()
            return [cls(model, *args) for args in zip(cap.tolist(), act.tolist(), *extra)]
        book = TraderBook.of(model)
        uids = new_unique_ids(model, n)
        first = book.add_rows(cls, cap, act, lags, uids)
        return attach_agents(model, cls, book, first, n)

    @classmethod
    def create_agents(cls, model, n: int, *args, **kwargs) -> AgentSet:
        """Mesa's ``Agent.create_agents``, done by :meth:`create_many`; returns an AgentSet."""
        return AgentSet(cls.create_many(model, n, *args, **kwargs), random=model.random)

    # ------------------------------------------------------------------ Mesa's view
    @property
    def model(self):
        """The model this trader belongs to."""
        return self._book.model

    @property
    def unique_id(self) -> int:
        """Mesa's unique id (given in creation order, shared with the model's other agents)."""
        return int(self._book.uid[self._row])

    @unique_id.setter
    def unique_id(self, value):
        # From Mesa 3.4.2 register_agent assigns the id: the one new_unique_ids already booked.
        self._book.uid[self._row] = value

    @property
    def index(self) -> int:
        """The trader's row in the book: rows are in creation order and never reused."""
        return self._row

    @property
    def removed(self) -> bool:
        """Whether the trader has left the market (:meth:`remove`)."""
        return not self._book.alive[self._row]

    def remove(self) -> None:
        """Leave the market from the next step on; the booked state stays readable."""
        super().remove()
        self._book.retire(self._row)

    # ------------------------------------------------------------------ parameters
    @property
    def capital(self) -> float:
        """``c_i``; may be changed between steps (validated)."""
        return self._book.cells[self._row, CAPITAL]

    @capital.setter
    def capital(self, value):
        self._book.set_parameter(self._row, CAPITAL, check_capital(value))

    @property
    def activity(self) -> float:
        """``p_i``; may be changed between steps (validated)."""
        return self._book.activity.item(self._row)

    @activity.setter
    def activity(self, value):
        self._book.set_activity(self._row, check_activity(value))

    # ------------------------------------------------------------------ ledger
    @property
    def holdings(self) -> float:
        """The position, in units of the asset: the sum of the trader's filled orders."""
        return self._book.rec.item(self._row, HOLDINGS)

    @holdings.setter
    def holdings(self, value):
        self._book.rec[self._row, HOLDINGS] = check_real("holdings", value, finite=True)

    @property
    def cash(self) -> float:
        """Cash in log-price units: minus the sum of each filled order times its fill's log price."""
        return self._book.rec.item(self._row, CASH)

    @cash.setter
    def cash(self, value):
        self._book.rec[self._row, CASH] = check_real("cash", value, finite=True)

    @property
    def pnl(self) -> float:
        """Cumulative P&L ``holdings * p_n + cash`` at the model's current log price."""
        price = getattr(self.model, "price", 0.0)
        rec = self._book.rec
        return rec.item(self._row, HOLDINGS) * price + rec.item(self._row, CASH)

    @property
    def last_order(self) -> float:
        """The trader's order at its last active step (0 before its first)."""
        return self._book.rec.item(self._row, LAST_ORDER)

    @last_order.setter
    def last_order(self, value):
        self._book.rec[self._row, LAST_ORDER] = check_real("last_order", value, finite=True)

    @property
    def activations(self) -> int:
        """How many steps the trader has been active."""
        return int(self._book.rec.item(self._row, ACTIVATIONS))

    @activations.setter
    def activations(self, value):
        self._book.rec[self._row, ACTIVATIONS] = check_count("activations", value)

    @property
    def last_active_step(self) -> int:
        """The last step at which the trader was active (0 if never)."""
        return int(self._book.rec.item(self._row, LAST_ACTIVE_STEP))

    @last_active_step.setter
    def last_active_step(self, value):
        self._book.rec[self._row, LAST_ACTIVE_STEP] = check_count("last_active_step", value)

    @property
    def active(self) -> bool:
        """Whether the trader was active at the model's last step."""
        steps = self.model.steps
        return self.last_active_step == steps and steps > 0

    @property
    def order(self) -> float:
        """The order placed at the model's last step (0.0 when inactive)."""
        return self.last_order if self.active else 0.0

    def step(self) -> None:
        """Refused: traders do not step one by one; the market steps them all together.

        ``model.agents.do("step")`` would otherwise do nothing (Mesa's ``Agent.step`` is
        empty). Call ``model.step()`` or ``model.run(steps)``.

        Raises
        ------
        TypeError
            Always.
        """
        raise TypeError(
            f"{type(self).__name__}.step: a trader does not step on its own; the market steps "
            f"all its traders together: call model.step() or model.run(steps)"
        )

    # ------------------------------------------------------------------ trading
    def order_rule(self, state: MarketState) -> float:
        """Return the order for the step ``n -> n+1`` given the state at time ``n`` (pure)."""
        raise NotImplementedError

    def _describe(self) -> str:
        return f"capital={self.capital:g}, activity={self.activity:g}"

    def __repr__(self):
        return (
            f"{type(self).__name__}(id={self.unique_id}, {self._describe()}, "
            f"holdings={self.holdings:.6g}, activations={self.activations})"
        )


def _check_coefficients(cls: type) -> tuple:
    value = cls.__dict__.get("coefficients", cls.coefficients)
    try:
        coefficients = tuple(value)
    except TypeError:
        coefficients = ()
    if len(coefficients) != 3 or not all(
        isinstance(a, numbers.Real) and not isinstance(a, bool) and math.isfinite(a)
        for a in coefficients
    ):
        raise ValueError(
            f"coefficients: {cls.__name__} needs three finite numbers (on r_n, eta_n and "
            f"r_(n-lag)), got {value!r}"
        )
    return tuple(float(a) for a in coefficients)


class LagInRow:
    """The ``lag`` property of a strategy class whose lag lives in the book's LAG column.

    For the classes whose ``has_lag()`` says whether their traders take a lag (linear and
    declared strategies); reading or setting it on a class without one raises
    ``AttributeError``.
    """

    __slots__ = ()

    @property
    def lag(self) -> int:
        """``theta_i``; may be changed between steps (validated)."""
        if not self.has_lag():
            raise AttributeError(f"{type(self).__name__} has no lag")
        return int(self._book.rec.item(self._row, LAG))

    @lag.setter
    def lag(self, value):
        if not self.has_lag():
            raise AttributeError(f"{type(self).__name__} has no lag")
        self._book.set_parameter(self._row, LAG, check_lag(value))


class LinearTrader(LagInRow, Trader):
    """A linear position strategy: ``omega_i = c_i (a_r r_n + a_eta eta_n + a_lag r_{n-theta_i})``.

    Subclasses set ``coefficients = (a_r, a_eta, a_lag)`` (checked when the class is
    defined) and ``kind``. See the module docstring.

    Parameters
    ----------
    model, capital, activity
        As for :class:`Trader`.
    lag : int, optional
        ``theta_i >= 1``; required when ``a_lag != 0``, refused otherwise.
    """

    __slots__ = ()
    kind = "linear"
    coefficients = (0.0, 0.0, 0.0)
    #: Whether the compiled engine runs this class (False once a class defines order_rule).
    compiled_rule = True

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.coefficients = _check_coefficients(cls)
        if "order_rule" in cls.__dict__:
            cls.compiled_rule = False

    def __init__(self, model, capital: float, activity: float, lag: int | None = None):
        capital = check_capital(capital)
        activity = check_activity(activity)
        if self.has_lag():
            if lag is None:
                raise ValueError(f"lag: {type(self).__name__} needs a lag (an integer >= 1)")
            lag = check_lag(lag)
        elif lag is not None:
            raise ValueError(f"lag: {type(self).__name__} takes no lag, got {lag!r}")
        else:
            lag = 0
        self._join(model, capital, activity, lag)

    @classmethod
    def compiled_coefficients(cls):
        """``coefficients``, unless the class defines its own ``order_rule`` (then None)."""
        return cls.coefficients if cls.compiled_rule else None

    @classmethod
    def has_lag(cls) -> bool:
        """Whether ``a_lag != 0``: then every trader of the class needs a ``lag``."""
        return cls.coefficients[2] != 0.0

    def order_rule(self, state: MarketState) -> float:
        """``c_i (a_r r_n + a_eta eta_n + a_lag r_{n-theta_i})`` from ``state`` and the book."""
        cells = self._book.cells
        row = self._row
        a_r, a_eta, a_lag = self.coefficients
        x = a_r * state.ret + a_eta * state.value_increment
        if a_lag != 0.0:
            x += a_lag * state.past_return(int(cells[row, LAG]))
        return cells[row, CAPITAL] * x

    def _describe(self) -> str:
        text = super()._describe()
        return f"{text}, lag={self.lag}" if self.has_lag() else text


LinearTrader.coefficients = _check_coefficients(LinearTrader)


class ValueInvestor(LinearTrader):
    """Position-based value investor: ``omega_i = -c_i (r_n - eta_n) = -c_i Delta m_n``."""

    __slots__ = ()
    kind = "value"
    coefficients = (-1.0, 1.0, 0.0)


class TrendFollower(LinearTrader):
    """Position-based trend follower of lag ``theta_i``: ``omega_i = c_i (r_n - r_{n-theta_i})``.

    Parameters
    ----------
    lag : int
        ``theta_i >= 1``.
    """

    __slots__ = ()
    kind = "trend"
    coefficients = (1.0, 0.0, -1.0)


class Contrarian(LinearTrader):
    """Negative trend following of lag ``theta_i``: ``omega_i = -c_i (r_n - r_{n-theta_i})``."""

    __slots__ = ()
    kind = "contrarian"
    coefficients = (-1.0, 0.0, 1.0)
