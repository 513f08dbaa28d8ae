"""Traders as explicit Mesa agents: value investors and trend followers (paper section 2.3).

Each trader has its own capital ``c_i >= 0`` and activity probability ``p_i`` in ``[0, 1]``;
a trend follower also has its own integer lag ``theta_i >= 1``. The order rule is a pure method,
:meth:`Trader.order_rule`, that reads a :class:`~agents.state.MarketState` and returns the order
(``docs/model.md``, step 2)::

    value investor:  omega_i = -c_i (r_n - eta_n)           (position-based value strategy)
    trend follower:  omega_i =  c_i (r_n - r_{n - theta_i})  (position-based trend strategy)

The model, not the trader, decides who is active; :meth:`Trader.fill` then books the filled
order at the new price. A trader that is not active at a step is not touched at all: its
:attr:`active` and :attr:`order` read "inactive, 0" by comparing the step it last traded with
the model's step counter.

To write a new strategy, subclass :class:`Trader` and override :meth:`order_rule` (it must not
change any state); the agent engine calls it for every active trader. The compiled engine knows
only the two built-in rules and refuses models with other trader classes.
"""

from __future__ import annotations

import math
import numbers

import mesa

from .state import MarketState

__all__ = ["Trader", "ValueInvestor", "TrendFollower"]


def _check_capital(value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
        math.isfinite(value) and value >= 0
    ):
        raise ValueError(f"capital: expected a finite capital >= 0, got {value!r}")
    return float(value)


def _check_activity(value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (0 <= value <= 1):
        raise ValueError(f"activity: expected an activity probability in [0, 1], got {value!r}")
    return float(value)


def _check_lag(value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"lag: expected an integer >= 1, got {value!r}")
    return int(value)


class Trader(mesa.Agent):
    """A trader with its own capital and activity probability.

    Parameters
    ----------
    model : market.FarmerModel
        The market this trader belongs to.
    capital : float
        ``c_i >= 0``.
    activity : float
        ``p_i``, the probability of being active at a step.

    Attributes
    ----------
    index : int
        Position in the model's trader list (value investors first); set by the model.
    holdings : float
        Position: the sum of all filled orders.
    cash : float
        Cash, in units of the initial price ``P_0 = 1``: each filled order ``omega`` costs
        ``omega * exp(p_{n+1})``. Infinite once the log price passes about 709 (overflow of
        ``exp``); it is bookkeeping and does not feed back into the dynamics.
    activations : int
        Number of steps at which the trader was active.
    """

    kind = "trader"

    def __init__(self, model, capital: float, activity: float):
        super().__init__(model)
        self.index = -1
        self._capital = _check_capital(capital)
        self._activity = _check_activity(activity)
        self.holdings = 0.0
        self.cash = 0.0
        self.activations = 0
        self.last_order = 0.0
        self.last_active_step = 0  # the step at which this trader last traded (0: never)

    # Parameters are validated on assignment and tell the model its cached arrays are stale.
    @property
    def capital(self) -> float:
        """``c_i``; may be changed between steps (validated)."""
        return self._capital

    @capital.setter
    def capital(self, value):
        self._capital = _check_capital(value)
        self._changed()

    @property
    def activity(self) -> float:
        """``p_i``; may be changed between steps (validated)."""
        return self._activity

    @activity.setter
    def activity(self, value):
        self._activity = _check_activity(value)
        self._changed()

    def _changed(self):
        notify = getattr(self.model, "_parameters_changed", None)
        if notify is not None:
            notify()

    @property
    def active(self) -> bool:
        """Whether the trader was active at the model's last step."""
        return self.last_active_step == self.model.steps and self.model.steps > 0

    @property
    def order(self) -> float:
        """The order placed at the model's last step (0.0 when inactive)."""
        return self.last_order if self.active else 0.0

    def order_rule(self, state: MarketState) -> float:
        """Return the order for the step ``n -> n+1`` given the state at time ``n`` (pure)."""
        raise NotImplementedError

    def fill(self, order: float, price: float, step: int) -> None:
        """Book ``order`` filled at the (level) price ``price`` at step ``step``."""
        self.holdings += order
        self.cash -= order * price
        self.activations += 1
        self.last_order = order
        self.last_active_step = step

    def _describe(self) -> str:
        return f"capital={self._capital:g}, activity={self._activity:g}"

    def __repr__(self):
        return (
            f"{type(self).__name__}(id={self.unique_id}, {self._describe()}, "
            f"holdings={self.holdings:.6g}, activations={self.activations})"
        )


class ValueInvestor(Trader):
    """Position-based value investor: ``omega_i = -c_i (r_n - eta_n) = -c_i Delta m_n``."""

    kind = "value"

    def order_rule(self, state: MarketState) -> float:
        return -self._capital * (state.ret - state.value_increment)


class TrendFollower(Trader):
    """Position-based trend follower of lag ``theta_i``: ``omega_i = c_i (r_n - r_{n-theta_i})``.

    Parameters
    ----------
    lag : int
        ``theta_i >= 1``.
    """

    kind = "trend"

    def __init__(self, model, capital: float, activity: float, lag: int):
        super().__init__(model, capital, activity)
        self._lag = _check_lag(lag)

    @property
    def lag(self) -> int:
        """``theta_i``; may be changed between steps (validated)."""
        return self._lag

    @lag.setter
    def lag(self, value):
        self._lag = _check_lag(value)
        self._changed()

    def order_rule(self, state: MarketState) -> float:
        return self._capital * (state.ret - state.past_return(self._lag))

    def _describe(self) -> str:
        return f"{super()._describe()}, lag={self._lag}"
