"""Declared strategies: traders with memory, run by both engines from one declaration.

A *declared strategy* is a :class:`DeclaredTrader` subclass that says, as class attributes,

``parameters``
    the names of its per-trader parameters, in order (``"lag"`` is the book's lag column, an
    integer ``theta_i >= 1``; every other name is a float column of the book's ``ext`` array);
``state``
    the names of its per-trader state fields (floats in ``ext``; ``initial_state`` gives their
    starting values, 0 by default);
``rule``
    a pure function ``rule(market, position, capital, *parameters, *state)``, written in the
    subset of Python that numba compiles, that returns the trader's new target position (or,
    with ``output = "order"``, its order), followed by the new values of its state fields when
    it has any: ``return target`` without state, ``return (target, s_1, ..., s_k)`` with.

The order of a position strategy is ``x_new - x_old``, its new target position minus its
holdings (``holdings`` *is* the position); an order strategy's order is what the rule returns.
``market`` is the state at time ``n`` (:class:`agents.state.MarketState` when the rule is
called in Python, the record ``market.kernels.RuleMarket`` with the same fields in compiled
code): ``step``
(``n``), ``price``, ``value``, ``ret``, ``eta``, the series ``prices``, ``values``,
``returns`` (entry ``k - 1`` holds time ``k``; read only ``1 <= k <= n``; ``p_k = v_k = 0`` for
``k <= 0``) and ``rng``, the model's generator. A rule reads the past at most ``lag + 1``
steps back (a streamed series keeps the last ``lag + 2`` rows). A trader whose capital is 0
orders exactly 0 and its rule is not called, on both engines.

The ``"python"`` engine calls ``rule`` in Python, from :meth:`DeclaredTrader.order_rule`;
the compiled engine compiles the same function with numba and calls it from its market kernel
(``market.rules``), and the agent engine calls it from its one compiled call a step
(``market.kernels.rule_orders``) when every rule in the market is compiled. The arithmetic is
the same IEEE double arithmetic in all of them, in the order written, so the engines agree to
the bit. The built-in strategies below are declared
exactly as a user declares one::

    class Momentum(DeclaredTrader):
        kind = "momentum"
        parameters = ("speed",)
        state = ("average",)

        @staticmethod
        def rule(market, position, capital, speed, average):
            average = average + speed * (market.ret - average)
            return capital * average, average

Such a class must be importable (defined at module level) for the compiled engine and for
checkpoints, which rebuild it by ``module:qualname`` (:meth:`DeclaredTrader.declaration`).

Creating traders, and the random draws it makes
-----------------------------------------------
``SomeStrategy.create_many(model, n, capital=..., activity=..., <parameter>=...)`` (and the
constructor, for one trader) takes each parameter as a scalar, one value per trader, or a
``(low, high)`` range drawn from the model's generator: for each ranged parameter, in the
order of ``parameters``, one vectorised draw of ``n`` values, ``rng.uniform(low, high, n)``
(``rng.integers(low, high + 1, n)`` for ``lag``). Nothing else is drawn. Parameters with a
default (``defaults``) may be omitted.

Members (Farmer & Joshi 2002, sections 3.1, 3.2.1 and 3.2.4; ``docs/model.md``, section 8)
-----------------------------------------------------------------------------------------
- :class:`ThresholdValueInvestor` (parameters ``entry`` ``T``, ``exit`` ``tau``, ``offset``
  ``nu``), on ``m = p_n - (v_n + nu)``: flat, it goes short ``-c`` if ``m > T`` and long
  ``+c`` if ``m < -T``; a short exits (to 0) when ``m < tau``, a long when ``m > -tau``.
- :class:`ThresholdTrendFollower` (``lag`` ``theta``, ``entry``, ``exit``), on
  ``s = p_n - p_{n-theta}``: flat, long ``+c`` if ``s > T``, short ``-c`` if ``s < -T``; a
  long exits when ``s < tau``, a short when ``s > -tau``.
- :class:`PositionValueInvestor` (no parameter): target ``c (v_n - p_n)``.
- :class:`PositionTrendFollower` (``lag``): target ``c (p_n - p_{n-theta})``.
- :class:`NoiseTrader` (no parameter, an order strategy): order ``c z``, ``z`` one
  ``rng.standard_normal()``.

For the threshold classes ``capital`` may be replaced by ``scale=a``: ``c_i = a (T_i - tau_i)``,
the position size of two of the three public ports we read (``docs/model.md``, section 8: the
printed paper's own rule could not be checked).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .book import CAPITAL, HOLDINGS, LAG, TraderBook
from .traders import (
    LagInRow,
    Trader,
    check_count,
    check_real,
    new_unique_ids,
    attach_agents,
    per_trader_values,
    check_activity,
    check_capital,
    check_lag,
)

__all__ = [
    "DeclaredTrader", "ThresholdValueInvestor", "ThresholdTrendFollower",
    "PositionValueInvestor", "PositionTrendFollower", "NoiseTrader", "OUTPUTS",
]

#: What a rule returns: a target position (the order is its change) or the order itself.
OUTPUTS = ("position", "order")

#: Names a field may not take: the trader's own attributes and the rule's first arguments.
_RESERVED = frozenset({
    "capital", "activity", "holdings", "cash", "pnl", "last_order", "activations",
    "last_active_step", "unique_id", "index", "kind", "removed", "model", "active", "order",
    "position", "market", "rule", "state", "parameters", "pos", "step",
})

_MISSING = object()


def _is_range(value) -> bool:
    return isinstance(value, tuple) and len(value) == 2


class DeclaredTrader(LagInRow, Trader):
    """Base of the declared strategies (see the module docstring).

    Parameters
    ----------
    model : mesa.Model
        The market the trader joins.
    capital : float, optional
        ``c_i >= 0`` (classes with a default capital, such as the threshold traders with
        ``scale``, may omit it).
    activity : float
        ``p_i`` in ``[0, 1]`` (default 1: active at every step, as in Farmer & Joshi).
    **values
        Each declared parameter: a number or a ``(low, high)`` range drawn from the model's
        generator.
    """

    __slots__ = ()
    kind = "declared"
    parameters: tuple = ()
    state: tuple = ()
    initial_state: dict = {}
    defaults: dict = {}
    output = "position"
    #: Keyword arguments of create_many that are not parameters (passed to default_capital).
    extra_arguments: tuple = ()
    rule = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        params = tuple(cls.parameters)
        state = tuple(cls.state)
        names = params + state
        for name in names:
            if not (isinstance(name, str) and name.isidentifier()) or name in _RESERVED:
                raise ValueError(
                    f"parameters: {cls.__name__} declares the field {name!r}; a field is an "
                    f"identifier other than {sorted(_RESERVED)}")
        if len(set(names)) != len(names):
            raise ValueError(f"parameters: {cls.__name__} declares a field twice: {names}")
        if "lag" in state:
            raise ValueError(f"state: {cls.__name__}: 'lag' is a parameter, not a state field")
        if cls.output not in OUTPUTS:
            raise ValueError(f"output: {cls.__name__}.output must be one of {OUTPUTS}, got "
                             f"{cls.output!r}")
        rule = cls.__dict__.get("rule", cls.rule)
        if isinstance(rule, staticmethod):
            rule = rule.__func__
        if rule is not None and not callable(rule):
            raise ValueError(f"rule: {cls.__name__}.rule must be a function, got {rule!r}")
        unknown = set(cls.initial_state) - set(state)
        if unknown:
            raise ValueError(f"initial_state: {cls.__name__} has no state field "
                             f"{sorted(unknown)[0]!r}")
        if "order_rule" in cls.__dict__:
            raise ValueError(f"order_rule: {cls.__name__} is a declared strategy: define its "
                             f"rule, not order_rule")
        cls.parameters = params
        cls.state = state
        ext = tuple(p for p in params if p != "lag") + state
        cls._ext_fields = ext
        # The rule's arguments after (market, position, capital): -1 is the lag column.
        cls._arg_index = tuple(-1 if p == "lag" else ext.index(p) for p in params) + tuple(
            ext.index(s) for s in state)
        cls._state_index = tuple(ext.index(s) for s in state)
        for j, name in enumerate(ext):
            if name not in cls.__dict__:
                setattr(cls, name, _field_property(name, j, name in state))
        if rule is not None:
            cls.order_rule = _order_rule(cls, rule)

    # ------------------------------------------------------------------ the declaration
    @classmethod
    def is_declared(cls) -> bool:
        return cls.rule is not None

    @classmethod
    def fields(cls) -> tuple:
        """The class's columns of the book's ``ext`` array: parameters (but ``lag``), state."""
        return cls._ext_fields

    @classmethod
    def has_lag(cls) -> bool:
        return "lag" in cls.parameters

    @classmethod
    def rule_function(cls):
        """The plain function ``rule`` (what both engines run)."""
        rule = cls.__dict__.get("rule", None)
        if rule is None:
            for base in cls.__mro__:
                if "rule" in base.__dict__ and base.__dict__["rule"] is not None:
                    rule = base.__dict__["rule"]
                    break
        return rule.__func__ if isinstance(rule, staticmethod) else rule

    @classmethod
    def declaration(cls) -> dict:
        """The class as JSON-able data (``Trader.declaration`` plus the declared fields).

        Adds ``declared`` (True), ``parameters``, ``state`` (names, in order),
        ``initial_state``, ``output`` and ``rule`` (``module:qualname`` of the rule
        function). A checkpoint compares it with the class it imports on resuming, so that a
        class whose fields changed since is refused rather than read wrongly.
        """
        rule = cls.rule_function()
        return {**super().declaration(), "declared": True, "parameters": list(cls.parameters),
                "state": list(cls.state),
                "initial_state": {k: float(v) for k, v in cls.initial_state.items()},
                "output": cls.output,
                "rule": f"{rule.__module__}:{rule.__qualname__}" if rule else None}

    @classmethod
    def checkpoint_refusal(cls) -> str | None:
        """None when a checkpoint can rebuild the class: its fields are in the book's arrays,
        so it needs only to be importable (module level), as the compiled engine does."""
        if "<locals>" in cls.__qualname__:
            return (f"{cls.__name__} is defined inside a function: a resumed run could not "
                    f"import it (define it at module level)")
        return None

    # ------------------------------------------------------------------ validation
    @classmethod
    def check_parameters(cls, values: dict) -> None:
        """Refuse values that do not make a trader of this class (``ValueError``).

        ``values`` maps each parameter but ``lag`` to an array with one value per trader.
        Every value must be finite (checked before); subclasses add their own conditions.
        """

    @classmethod
    def default_capital(cls, values: dict, **extra) -> np.ndarray:
        """The capitals when ``capital`` is not given; by default it must be given."""
        raise ValueError(f"capital: {cls.__name__} needs a capital (a number >= 0 or one per "
                         f"trader)")

    @classmethod
    def _prepare(cls, model, n, capital, activity, values: dict):
        """Validate and draw everything ``n`` new traders need (see the module docstring)."""
        if cls.rule is None:
            raise ValueError(f"rule: {cls.__name__} declares no rule; subclass it and give one")
        values = dict(values)
        extra = {k: values.pop(k) for k in cls.extra_arguments if k in values}
        unknown = sorted(set(values) - set(cls.parameters))
        if unknown:
            raise ValueError(f"{unknown[0]}: {cls.__name__} has no parameter {unknown[0]!r} "
                             f"(its parameters: {', '.join(cls.parameters) or 'none'})")
        act = per_trader_values("activity", activity, n, check_activity, 0.0, 1.0,
                      "an activity probability in [0, 1]")
        rng = model.rng
        arrays = {}
        lags = np.zeros(n)
        for name in cls.parameters:
            value = values.get(name, cls.defaults.get(name, _MISSING))
            if value is _MISSING:
                raise ValueError(f"{name}: {cls.__name__} needs {name!r} (a number, one per "
                                 f"trader, or a (low, high) range)")
            if name == "lag":
                lags = _lag_values(value, n, rng)
            else:
                arrays[name] = _real_values(name, value, n, rng)
        cls.check_parameters(arrays)
        if capital is None:
            cap = np.asarray(cls.default_capital(arrays, **extra), dtype=np.float64)
            cap = per_trader_values("capital", cap, n, check_capital, 0.0, math.inf,
                          "a finite capital >= 0")
        else:
            if extra:
                name = next(iter(extra))
                raise ValueError(f"{name}: give {cls.__name__} a capital or a {name}, not both")
            cap = per_trader_values("capital", capital, n, check_capital, 0.0, math.inf,
                          "a finite capital >= 0")
        block = np.zeros((n, len(cls._ext_fields)))
        for j, name in enumerate(cls._ext_fields):
            if name in arrays:
                block[:, j] = arrays[name]
            else:
                block[:, j] = check_real(name, cls.initial_state.get(name, 0.0), finite=True)
        return cap, act, lags, block

    # ------------------------------------------------------------------ creation
    def __init__(self, model, capital=None, activity=1.0, **values):
        cap, act, lags, block = type(self)._prepare(model, 1, capital, activity, values)
        self._join(model, float(cap[0]), float(act[0]), int(lags[0]))
        k = block.shape[1]
        if k:
            self._book.ext[self._row, :k] = block[0]

    @classmethod
    def create_many(cls, model, n: int, capital=None, activity=1.0, **values) -> list:
        """Create ``n`` traders at once (validated and drawn as the module docstring says).

        Returns them in row order; the result is what ``n`` calls of the constructor would
        give (with the ranges drawn once, vectorised, instead of once per trader).
        """
        n = check_count("n", n)
        cap, act, lags, block = cls._prepare(model, n, capital, activity, values)
        book = TraderBook.of(model)
        uids = new_unique_ids(model, n)
        first = book.add_rows(cls, cap, act, lags, uids)
        k = block.shape[1]
        if k:
            book.ext[first : first + n, :k] = block
        return attach_agents(model, cls, book, first, n)

    # ------------------------------------------------------------------ the trader's view
    @property
    def position(self) -> float:
        """``x_i``, the trader's position: its holdings (read-only here)."""
        return self._book.rec.item(self._row, HOLDINGS)

    def order_rule(self, state) -> float:
        """The order for the step ``n -> n+1``: the class's rule, called in Python.

        Each declared class gets its own copy of this method, written for its fields
        (:func:`_order_rule`): it reads the trader's position, capital and fields from the
        book, calls ``rule`` and stores the rule's new state fields (the rule itself is pure;
        this is the one place in Python where its state is written, as the compiled
        engine writes it in its kernel).
        """
        raise ValueError(f"rule: {type(self).__name__} declares no rule")

    def _describe(self) -> str:
        text = super()._describe()
        if self.has_lag():
            text += f", lag={self.lag}"
        for name in self._ext_fields:
            text += f", {name}={getattr(self, name):g}"
        return text


def _order_rule(cls, rule):
    """``order_rule`` for ``cls``, unrolled for its fields (the per-trader path's hot loop).

    The same reads, call and writes as the compiled engine's generated ``position_order``
    (``market.rules``): the position and capital from the row, ``lag`` as an int, the other
    fields as floats, ``target - position`` (or the order itself) as the order.
    """
    args = "".join(f", int(cells[row, {LAG}])" if j < 0 else f", ext[row, {j}]"
                   for j in cls._arg_index)
    lines = ["def order_rule(self, state):",
             "    book = self._book",
             "    row = self._row",
             "    cells = book.cells",
             "    ext = book.ext_cells" if cls._ext_fields else "",
             f"    x = cells[row, {HOLDINGS}]",
             f"    out = rule(state, x, cells[row, {CAPITAL}]{args})"]
    if cls._state_index:
        lines += [f"    ext[row, {j}] = float(out[{k + 1}])"
                  for k, j in enumerate(cls._state_index)]
        value = "out[0]"
    else:
        value = "out"
    lines.append(f"    return float({value} - x)" if cls.output == "position"
                 else f"    return float({value})")
    namespace = {"rule": rule}
    exec("\n".join(lines), namespace)  # noqa: S102 - source built above from field indices
    method = namespace["order_rule"]
    method.__doc__ = DeclaredTrader.order_rule.__doc__
    method.__qualname__ = f"{cls.__qualname__}.order_rule"
    return method


def _field_property(name: str, j: int, is_state: bool):
    def get(self):
        return self._book.ext.item(self._row, j)

    def set_(self, value):
        value = check_real(name, value, finite=True)
        cls = type(self)
        if not is_state:
            current = {p: np.array([getattr(self, p)]) for p in cls._ext_fields
                       if p not in cls.state}
            current[name] = np.array([value])
            cls.check_parameters(current)
        self._book.ext[self._row, j] = value
        if not is_state:
            self._book.param_version += 1

    kind = "state field" if is_state else "parameter"
    return property(get, set_, doc=f"The trader's {kind} ``{name}`` (validated on write).")


def _real_values(name: str, value, n: int, rng) -> np.ndarray:
    """A scalar, one finite value per trader, or a ``(low, high)`` range drawn from ``rng``."""
    if _is_range(value):
        lo, hi = value
        for end in (lo, hi):
            if isinstance(end, bool) or not isinstance(end, numbers.Real) or not math.isfinite(end):
                raise ValueError(f"{name}: expected a (low, high) range of finite numbers, got "
                                 f"{value!r}")
        if lo > hi:
            raise ValueError(f"{name}: expected low <= high in the range, got {value!r}")
        return rng.uniform(float(lo), float(hi), n)

    def finite(v):
        return check_real(name, v, finite=True)

    return per_trader_values(name, value, n, finite, -math.inf, math.inf, "a finite number")


def _lag_values(value, n: int, rng) -> np.ndarray:
    if _is_range(value):
        lo, hi = value
        lo, hi = check_lag(lo), check_lag(hi)
        if lo > hi:
            raise ValueError(f"lag: expected low <= high in the range, got {value!r}")
        return rng.integers(lo, hi + 1, size=n).astype(np.float64)
    return per_trader_values("lag", value, n, check_lag, 1.0, math.inf, "an integer >= 1")


# ----------------------------------------------------------------------------- rules
def threshold_value_rule(market, position, capital, entry, exit, offset):
    """Farmer & Joshi's threshold value investor (section 3.2.4): the new target position.

    Each case's target is computed and then one is picked. Written so, as choices between
    computed values, it lets the compiler pick without branching on the trader's state, a
    branch that goes one way or the other from trader to trader and that the processor
    mispredicts (the compiled engine took 5.9 instead of 7.6 ns per trader-step on the
    Table 1 market, measured 2026-12-18). The targets are those of the rule as stated in the
    module docstring, for any input (nan included).
    """
    m = market.price - (market.value + offset)
    flat = capital if m < -entry else 0.0
    flat = -capital if m > entry else flat
    short = 0.0 if m < exit else position
    long = 0.0 if m > -exit else position
    held = short if position < 0.0 else long
    return flat if position == 0.0 else held


def threshold_trend_rule(market, position, capital, lag, entry, exit):
    """Farmer & Joshi's threshold trend follower (section 3.2.4): the new target position.

    Written as :func:`threshold_value_rule` is, as choices between computed targets.
    """
    back = market.step - lag
    past = market.prices[back - 1] if back >= 1 else 0.0
    s = market.price - past
    flat = -capital if s < -entry else 0.0
    flat = capital if s > entry else flat
    long = 0.0 if s < exit else position
    short = 0.0 if s > -exit else position
    held = long if position > 0.0 else short
    return flat if position == 0.0 else held


def position_value_rule(market, position, capital):
    """Farmer & Joshi's simple value strategy (section 3.2.1): ``x = c (v_n - p_n)``."""
    return capital * (market.value - market.price)


def position_trend_rule(market, position, capital, lag):
    """Farmer & Joshi's trend strategy (section 3.1): ``x = c (p_n - p_{n-theta})``."""
    back = market.step - lag
    past = market.prices[back - 1] if back >= 1 else 0.0
    return capital * (market.price - past)


def noise_rule(market, position, capital):
    """A noise trader's order: ``c`` times one standard normal draw of the model's generator."""
    return capital * market.rng.standard_normal()


class _Threshold(DeclaredTrader):
    """Shared validation and the default position size ``c = a (T - tau)``."""

    __slots__ = ()
    extra_arguments = ("scale",)

    @classmethod
    def check_parameters(cls, values: dict) -> None:
        entry, exit_ = values["entry"], values["exit"]
        bad = ~(entry >= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"entry: expected an entry threshold T >= 0, got "
                             f"{float(entry[i])!r} (trader {i})")
        bad = ~(exit_ < entry)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"exit: expected an exit threshold tau < the entry threshold T, "
                             f"got tau = {float(exit_[i])!r}, T = {float(entry[i])!r} "
                             f"(trader {i})")

    @classmethod
    def default_capital(cls, values: dict, scale=None) -> np.ndarray:
        if scale is None:
            raise ValueError(f"capital: {cls.__name__} needs a capital, or a scale a for the "
                             f"position size c = a (T - tau)")
        if isinstance(scale, bool) or not isinstance(scale, numbers.Real) or not (
                math.isfinite(scale) and scale >= 0):
            raise ValueError(f"scale: expected a finite number >= 0, got {scale!r}")
        return float(scale) * (values["entry"] - values["exit"])


class ThresholdValueInvestor(_Threshold):
    """Threshold value investor: enters at ``|m| > T``, exits past ``tau`` (module docstring).

    ``m = p_n - (v_n + nu_i)`` with ``nu_i`` the trader's ``offset`` (its private view of value).
    """

    __slots__ = ()
    kind = "value"
    parameters = ("entry", "exit", "offset")
    defaults = {"offset": 0.0}
    rule = staticmethod(threshold_value_rule)


class ThresholdTrendFollower(_Threshold):
    """Threshold trend follower of lag ``theta_i`` on ``s = p_n - p_{n-theta_i}``."""

    __slots__ = ()
    kind = "trend"
    parameters = ("lag", "entry", "exit")
    rule = staticmethod(threshold_trend_rule)


class PositionValueInvestor(DeclaredTrader):
    """Position ``x = c (v_n - p_n)``: the order is its change since the last activation."""

    __slots__ = ()
    kind = "value"
    rule = staticmethod(position_value_rule)


class PositionTrendFollower(DeclaredTrader):
    """Position ``x = c (p_n - p_{n-theta})``: the order is its change."""

    __slots__ = ()
    kind = "trend"
    parameters = ("lag",)
    rule = staticmethod(position_trend_rule)


class NoiseTrader(DeclaredTrader):
    """Orders ``c_i z``, ``z`` a standard normal draw from the model's generator."""

    __slots__ = ()
    kind = "noise"
    output = "order"
    rule = staticmethod(noise_rule)
