"""The floor of the Farmer-Joshi benchmark: the irreducible work of a step, and nothing else.

:func:`floor_steps` steps the Table 1 market of :mod:`scenarios.bench.farmer_joshi` (value
investors on the book's first rows, trend followers on the rest, every trader active) with
what no engine can skip: for each trader its parameters, position and signal read from the
trader book's own arrays (``rec`` rows and ``ext``, the layout the compiled engine reads), the
threshold rule (the arithmetic of ``agents.strategies``, operation for operation), the order
stored and summed into the net order and the volume one by one in row order; the price and
value updates with the model's generator; the fill of every trader, booked as the compiled
engine books its always-active block (``market.kernels.run_market``): holdings and cash of a
step's fill in the next step's order loop, just before the row's order (each row visited once
a step), the last order, the activations and the step once a call.

What it leaves out is what makes an engine general: the strategy dispatch by id, the
zero-capital test, the counts by kind, the activation sampler, the other series, the capital
rule, checkpoints. Its time per trader-step is therefore the floor under the compiled engine
on the same machine and the same data layout (``cpu ns/trader-step`` of the ``floor`` row).
It makes the same random draws in the same order and the same operations as the compiled
engine, so it reproduces the engine's market to the bit
(``tests/bench/test_fj_floor.py``): it is a floor of the same work, not of less work.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from agents import ThresholdTrendFollower, ThresholdValueInvestor
from agents.book import ACTIVATIONS, CAPITAL, CASH, HOLDINGS, LAG, LAST_ACTIVE_STEP, LAST_ORDER

__all__ = ["FloorMarket", "floor_steps"]


@nb.njit(cache=True)
def floor_steps(rec, ext, n_value, n_rows, series, state, start, steps, rng, liquidity,
                price_noise, value_noise):
    """Steps ``start + 1 .. start + steps`` of the market in ``rec`` and ``ext``.

    ``series`` is ``(prices, values, returns, volume)`` (entry ``k - 1`` is time ``k``),
    ``state`` ``[price, value]`` at time ``start``, updated in place.
    """
    prices, values, returns, volume = series
    orders = np.empty(n_rows)
    price = state[0]
    value = state[1]
    pending = False  # the last step's holdings and cash are not booked yet
    for s in range(steps):
        n = start + s
        net = 0.0
        vol = 0.0
        for i in range(n_value):
            if pending:
                rec[i, HOLDINGS] += orders[i]
                rec[i, CASH] -= orders[i] * price
            c = rec[i, CAPITAL]
            x = rec[i, HOLDINGS]
            entry = ext[i, 0]
            exit_ = ext[i, 1]
            m = price - (value + ext[i, 2])
            flat = c if m < -entry else 0.0
            flat = -c if m > entry else flat
            short = 0.0 if m < exit_ else x
            long = 0.0 if m > -exit_ else x
            held = short if x < 0.0 else long
            omega = (flat if x == 0.0 else held) - x
            net += omega
            vol += abs(omega)
            orders[i] = omega
        for t in range(n_rows - n_value):
            i = nb.uint64(n_value + t)  # unsigned: no code to wrap a negative index around
            if pending:
                rec[i, HOLDINGS] += orders[i]
                rec[i, CASH] -= orders[i] * price
            c = rec[i, CAPITAL]
            x = rec[i, HOLDINGS]
            entry = ext[i, 0]
            exit_ = ext[i, 1]
            back = n - int(rec[i, LAG])
            past = prices[back - 1] if back >= 1 else 0.0
            sig = price - past
            flat = -c if sig < -entry else 0.0
            flat = c if sig > entry else flat
            long = 0.0 if sig < exit_ else x
            short = 0.0 if sig > -exit_ else x
            held = long if x > 0.0 else short
            omega = (flat if x == 0.0 else held) - x
            net += omega
            vol += abs(omega)
            orders[i] = omega
        xi = price_noise * rng.standard_normal() if price_noise > 0 else 0.0
        r = net / liquidity + xi
        eta = value_noise * rng.standard_normal() if value_noise > 0 else 0.0
        price = price + r
        value = value + eta
        pending = True
        prices[n] = price
        values[n] = value
        returns[n] = r
        volume[n] = vol
    if pending:
        for i in range(n_rows):
            omega = orders[i]
            rec[i, HOLDINGS] += omega
            rec[i, CASH] -= omega * price
            rec[i, LAST_ORDER] = omega
            rec[i, ACTIVATIONS] += float(steps)
            rec[i, LAST_ACTIVE_STEP] = start + steps
    state[0] = price
    state[1] = value


class FloorMarket:
    """Runs a freshly built Table 1 ``FarmerModel`` with :func:`floor_steps` (in its book).

    Parameters
    ----------
    model : market.FarmerModel
        Threshold value investors on the first rows and threshold trend followers on the
        others, every one always active with a capital > 0, no step done yet (refused
        otherwise: the floor kernel knows no other market).
    capacity : int
        Steps the series storage holds.
    """

    def __init__(self, model, capacity: int):
        book = model.trader_book
        classes = [type(a) for a in book.agents]
        n_value = sum(1 for c in classes if c is ThresholdValueInvestor)
        expected = ([ThresholdValueInvestor] * n_value
                    + [ThresholdTrendFollower] * (len(classes) - n_value))
        if (model.steps != 0 or classes != expected or not (book.activity == 1.0).all()
                or not (book.records[:, CAPITAL] > 0).all()):
            raise ValueError("model: expected a new market of always-active threshold value "
                             "investors then threshold trend followers, all with capital > 0")
        self.model = model
        self.n_value = n_value
        self.n_rows = book.n
        self.series = tuple(np.zeros(capacity) for _ in range(4))
        self.state = np.array([model.price, model.value])
        self.steps = 0
        mm = model.market_maker
        self._params = (mm.liquidity, mm.price_noise, model.value_noise)

    def run(self, steps: int) -> None:
        """Do ``steps`` more steps."""
        if self.steps + steps > self.series[0].size:
            raise ValueError(f"steps: the series holds {self.series[0].size} steps, "
                             f"{self.steps} done, {steps} more asked")
        book = self.model.trader_book
        floor_steps(book.rec, book.ext, self.n_value, self.n_rows, self.series, self.state,
                    self.steps, steps, self.model.rng, *self._params)
        self.steps += steps
