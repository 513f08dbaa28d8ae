"""The Farmer-Joshi benchmark's baselines follow the market they are compared with.

The plain Mesa model and the benchmark's user-declared threshold traders are only there to be
timed, but a baseline of another market would make the comparison meaningless: without noise
both must trace the package's market to the bit. No timing here.
"""

import numpy as np

from agents import ThresholdTrendFollower, ThresholdValueInvestor
from market import FarmerModel
from scenarios.bench.farmer_joshi import USER_CLASSES
from scenarios.bench.plain_mesa_fj import PlainFarmerJoshiModel, TrendFollower, ValueInvestor


def _parameters(plain):
    vi = list(plain.agents_by_type[ValueInvestor])
    tf = list(plain.agents_by_type[TrendFollower])
    return ({"entry": [a.entry for a in vi], "exit": [a.exit_ for a in vi],
             "offset": [a.offset for a in vi], "capital": [a.size for a in vi]},
            {"entry": [a.entry for a in tf], "exit": [a.exit_ for a in tf],
             "lag": [a.lag for a in tf], "capital": [a.size for a in tf]})


def _package_market(value_cls, trend_cls, vi, tf):
    model = FarmerModel.empty(value_noise=0.0, price_noise=0.0, rng=1)
    value_cls.create_many(model, len(vi["entry"]), **vi)
    trend_cls.create_many(model, len(tf["entry"]), **tf)
    return model


def test_noiseless_plain_mesa_market_traces_the_package_market_to_the_bit():
    # Large positions, so that one entry moves the price past other traders' thresholds.
    plain = PlainFarmerJoshiModel(60, 60, scale=0.3, price_noise=0.0, value_noise=0.0, seed=5)
    vi, tf = _parameters(plain)
    for _ in range(400):
        plain.step()
    prices = plain.datacollector.get_model_vars_dataframe()["price"].to_numpy()
    volume = plain.datacollector.get_model_vars_dataframe()["volume"].to_numpy()
    # The built-in classes and each of the benchmark's user classes (if-chains, choices).
    for value_cls, trend_cls in ((ThresholdValueInvestor, ThresholdTrendFollower),
                                 *USER_CLASSES.values()):
        model = _package_market(value_cls, trend_cls, vi, tf)
        model.run(400, engine="compiled")
        assert np.array_equal(model.results()["price"].to_numpy(), prices)
        positions = model.trader_frame()["holdings"].to_numpy()
        assert np.array_equal(positions, [a.position for a in plain.agents])
    assert (volume > 0).sum() > 20  # trades happened at many steps, not only the first


def test_plain_mesa_market_draws_table_1_parameters():
    plain = PlainFarmerJoshiModel(seed=2)
    vi, tf = _parameters(plain)
    assert len(vi["entry"]) == len(tf["entry"]) == 1200
    assert min(vi["entry"]) >= 0.2 and max(vi["entry"]) <= 4.0
    assert min(tf["lag"]) >= 1 and max(tf["lag"]) <= 100
    assert np.allclose(vi["capital"], 2.5e-3 * (np.array(vi["entry"]) - vi["exit"]))
