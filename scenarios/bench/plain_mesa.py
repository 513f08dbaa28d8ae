"""The same market written the way a Mesa 3 user would: the baseline of ``python run.py bench``.

One ``mesa.Agent`` subclass per strategy on a small base class (the layout of Mesa's
wolf-sheep example). Every step the model calls ``self.agents.do("step")``; each trader draws
its activity from the model's stdlib generator (``self.model.random.random()``: Mesa's
``random.Random``, seeded from the model's seed) and, if active, posts an order from the state
at time ``n`` (docs/model.md, section 3). The model then moves the price by the net order over
the liquidity, takes the value's Gaussian step, fills the active traders at the new price and
records the return in a plain list (pre-filled with ``lag_max + 1`` zeros, so
``returns[-1 - lag]`` is ``r_{n - lag}``) and the price, return and number of active traders
in a ``mesa.DataCollector``.

``do`` rather than ``shuffle_do``: every order is computed from the state at time ``n`` and
only their sum moves the price, so the activation order cannot change the outcome and a
per-step shuffle (which about doubles the cost of a step here) would buy nothing.

It is written for clarity, as a competent user would, neither tuned nor slowed down. It is
used only by the benchmark and its own test; it is not a reference for the model's numbers
(its random draws differ from those of ``market.FarmerModel``).
"""

from __future__ import annotations

import math

import mesa


class Trader(mesa.Agent):
    """A trader with capital ``c`` that trades with probability ``activity`` at each step."""

    def __init__(self, model, capital, activity):
        super().__init__(model)
        self.capital = capital
        self.activity = activity
        self.holdings = 0.0
        self.cash = 0.0

    def step(self):
        if self.model.random.random() < self.activity:
            order = self.order()
            self.model.place(self, order)

    def order(self):
        raise NotImplementedError

    def fill(self, order, price_level):
        self.holdings += order
        self.cash -= order * price_level


class ValueInvestor(Trader):
    """Orders ``-c (r_n - eta_n)``: buys when the price falls behind the value."""

    def order(self):
        model = self.model
        return -self.capital * (model.ret - model.eta)


class TrendFollower(Trader):
    """Orders ``c (r_n - r_{n - lag})``."""

    def __init__(self, model, capital, activity, lag):
        super().__init__(model, capital, activity)
        self.lag = lag

    def order(self):
        model = self.model
        return self.capital * (model.ret - model.returns[-1 - self.lag])


class PlainFarmerModel(mesa.Model):
    """Value investors and trend followers (lags uniform on ``1..lag_max``) and a market maker."""

    def __init__(self, value_investors, trend_followers, capital, activity, lag_max=100,
                 liquidity=1.0, value_noise=0.1, seed=None):
        super().__init__(seed=seed)
        self.liquidity = liquidity
        self.value_noise = value_noise
        self.price = self.value = self.ret = self.eta = 0.0
        self.returns = [0.0] * (lag_max + 1)  # r_n is returns[-1]; r_{n-k} = 0 before time 0
        self.net_order = 0.0
        self.filled = []
        ValueInvestor.create_agents(self, value_investors, capital, activity)
        lags = [self.random.randint(1, lag_max) for _ in range(trend_followers)]
        TrendFollower.create_agents(self, trend_followers, capital, activity, lags)
        self.datacollector = mesa.DataCollector(
            model_reporters={"price": "price", "ret": "ret", "active": "active"})

    @property
    def active(self):
        return len(self.filled)

    def place(self, trader, order):
        self.net_order += order
        self.filled.append((trader, order))

    def step(self):
        self.net_order = 0.0
        self.filled = []
        self.agents.do("step")
        self.ret = self.net_order / self.liquidity
        self.price += self.ret
        self.eta = self.random.gauss(0.0, self.value_noise)
        self.value += self.eta
        level = math.exp(self.price)
        for trader, order in self.filled:
            trader.fill(order, level)
        self.returns.append(self.ret)
        self.datacollector.collect(self)


def make(n_traders: int, capital: float, activity: float, seed: int = 0) -> PlainFarmerModel:
    """Half value investors, half trend followers with lags uniform on 1..100."""
    return PlainFarmerModel(n_traders // 2, n_traders - n_traders // 2, capital, activity,
                            lag_max=100, seed=seed)
