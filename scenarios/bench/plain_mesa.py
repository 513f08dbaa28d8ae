"""The same market written the way the Mesa tutorial would: for comparison only.

Every trader is an agent whose ``step()`` draws its own activity and, if active, posts an
order; the model calls ``self.agents.shuffle_do("step")`` and then clears the market. This is
the baseline that ``python run.py bench`` compares the project's two engines against; it is
not used anywhere else and is not a reference for the model's numbers (its random draws are
in a different order).
"""

from __future__ import annotations

import mesa
import numpy as np


class PlainTrader(mesa.Agent):
    def __init__(self, model, capital, activity, lag):
        super().__init__(model)
        self.capital = capital
        self.activity = activity
        self.lag = lag  # 0 for a value investor
        self.holdings = 0.0

    def step(self):
        model = self.model
        if model.rng.random() >= self.activity:
            return
        if self.lag == 0:
            order = -self.capital * (model.ret - model.eta)
        else:
            past = model.returns[-self.lag - 1] if len(model.returns) > self.lag else 0.0
            order = self.capital * (model.ret - past)
        self.holdings += order
        model.net_order += order


class PlainFarmerModel(mesa.Model):
    def __init__(self, value_investors, trend_followers, capital, activity, lag_max,
                 liquidity=1.0, value_noise=0.1, rng=None):
        super().__init__(rng=rng)
        self.liquidity = liquidity
        self.value_noise = value_noise
        self.price = self.value = self.ret = self.eta = 0.0
        self.returns = [0.0]
        for _ in range(value_investors):
            PlainTrader(self, capital, activity, 0)
        lags = self.rng.integers(1, lag_max + 1, size=trend_followers)
        for lag in lags:
            PlainTrader(self, capital, activity, int(lag))
        self.datacollector = mesa.DataCollector(model_reporters={"price": "price", "ret": "ret"})

    def step(self):
        self.net_order = 0.0
        self.agents.shuffle_do("step")
        self.ret = self.net_order / self.liquidity
        self.price += self.ret
        self.eta = self.value_noise * self.rng.standard_normal()
        self.value += self.eta
        self.returns.append(self.ret)
        self.datacollector.collect(self)


def make(n_traders: int, capital: float, activity: float, seed: int = 0):
    return PlainFarmerModel(n_traders // 2, n_traders - n_traders // 2, capital, activity, 100,
                            rng=np.random.default_rng(seed))
