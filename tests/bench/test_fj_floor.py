"""The floor kernel of the Farmer-Joshi benchmark does the compiled engine's work, no less.

Its timing is only meaningful as a floor if it steps the same market with the same draws and
operations: it must reproduce the compiled engine's run to the bit. No timing here.
"""

import numpy as np
import pytest

from agents import ThresholdValueInvestor, ValueInvestor
from agents.book import CASH, HOLDINGS
from market import FarmerModel
from scenarios.bench.farmer_joshi import _market
from scenarios.bench.fj_floor import FloorMarket


def test_floor_kernel_reproduces_the_compiled_engine_to_the_bit():
    engine = _market("compiled", 3, record_volume=True)
    engine.run(300, engine="compiled", progress=False)
    floor = FloorMarket(_market("compiled", 3), 300)
    floor.run(120)
    floor.run(180)
    frame = engine.results()
    prices, values, returns, volume = floor.series
    assert np.array_equal(prices, frame["price"].to_numpy())
    assert np.array_equal(values, frame["value"].to_numpy())
    assert np.array_equal(returns, frame["ret"].to_numpy())
    assert np.array_equal(volume, engine.volume().to_numpy())
    n = engine.trader_book.n
    assert np.array_equal(floor.model.trader_book.rec[:n], engine.trader_book.rec[:n])
    book = engine.trader_book.records
    assert (book[:, HOLDINGS] != 0).sum() > 100 and (book[:, CASH] != 0).sum() > 100
    assert floor.model.rng.bit_generator.state == engine.rng.bit_generator.state


def test_floor_kernel_refuses_another_market():
    model = FarmerModel.empty(rng=1)
    ValueInvestor.create_many(model, 3, capital=0.1, activity=1.0)
    with pytest.raises(ValueError, match="model: expected a new market"):
        FloorMarket(model, 10)
    model = FarmerModel.empty(rng=1)
    ThresholdValueInvestor.create_many(model, 3, entry=0.5, exit=0.0, scale=0.1,
                                       activity=0.5)
    with pytest.raises(ValueError, match="model: expected a new market"):
        FloorMarket(model, 10)
    with pytest.raises(ValueError, match="steps: the series holds 10 steps"):
        ok = FarmerModel.empty(rng=1)
        ThresholdValueInvestor.create_many(ok, 3, entry=0.5, exit=0.0, scale=0.1)
        FloorMarket(ok, 10).run(11)
