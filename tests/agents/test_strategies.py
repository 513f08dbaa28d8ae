"""Declared strategies: the declaration's checks, the rules' cases, the draws of create_many."""

import numpy as np
import pytest

from agents import (
    DeclaredTrader,
    MarketState,
    NoiseTrader,
    PositionTrendFollower,
    PositionValueInvestor,
    ThresholdTrendFollower,
    ThresholdValueInvestor,
)
from agents.strategies import threshold_trend_rule, threshold_value_rule
from market import FarmerModel


def state(price=0.0, value=0.0, step=0, prices=(), rng=None):
    prices = np.array(prices, dtype=float)
    return MarketState(step, price, value, 0.0, 0.0, np.zeros(max(step, 1)), prices,
                       np.zeros(max(step, 1)), rng)


# ------------------------------------------------------------------ the paper's rules
@pytest.mark.parametrize("position, m, expected", [
    (0.0, 0.6, -1.0),    # flat, overpriced beyond T: short c
    (0.0, -0.6, 1.0),    # flat, underpriced beyond -T: long c
    (0.0, 0.4, 0.0),     # flat, inside the band: stay flat
    (0.0, 0.5, 0.0),     # at the threshold exactly: strict comparison, stay flat
    (-1.0, 0.0, -1.0),   # short, m has not fallen below tau = -0.1: hold
    (-1.0, -0.2, 0.0),   # short, m < tau: exit
    (1.0, 0.0, 1.0),     # long, m has not risen above -tau = 0.1: hold
    (1.0, 0.2, 0.0),     # long, m > -tau: exit
])
def test_threshold_value_rule_follows_the_paper(position, m, expected):
    # m = p - (v + nu) with nu = 0.25: p chosen so that m is as given.
    got = threshold_value_rule(state(price=m + 0.25 + 1.0, value=1.0), position, 1.0,
                               0.5, -0.1, 0.25)
    assert got == expected


@pytest.mark.parametrize("position, s, expected", [
    (0.0, 0.6, 1.0), (0.0, -0.6, -1.0), (0.0, 0.3, 0.0),
    (1.0, 0.0, 1.0), (1.0, -0.2, 0.0), (-1.0, 0.0, -1.0), (-1.0, 0.2, 0.0),
])
def test_threshold_trend_rule_follows_the_paper(position, s, expected):
    # s = p_n - p_{n-theta}, theta = 2 at n = 5: p_3 = 1.
    market = state(price=1.0 + s, step=5, prices=[0.5, 0.7, 1.0, 0.9, 1.0 + s])
    assert threshold_trend_rule(market, position, 1.0, 2, 0.5, -0.1) == expected


def test_trend_signal_before_the_lag_reads_p0():
    market = state(price=0.7, step=2, prices=[0.3, 0.7])
    assert threshold_trend_rule(market, 0.0, 2.0, 5, 0.6, 0.0) == 2.0  # s = 0.7 - p_0 = 0.7


def test_position_rules_and_orders():
    model = FarmerModel(1, 0, rng=1)
    vi = PositionValueInvestor(model, capital=0.5)
    tf = PositionTrendFollower(model, capital=0.5, lag=1)
    market = state(price=0.3, value=0.1, step=2, prices=[0.1, 0.3])
    assert vi.order_rule(market) == 0.5 * (0.1 - 0.3)  # from flat: the whole target
    assert tf.order_rule(market) == 0.5 * (0.3 - 0.1)


def test_noise_trader_draws_one_standard_normal_from_the_generator():
    model = FarmerModel(1, 0, rng=1)
    trader = NoiseTrader(model, capital=0.3)
    g = np.random.default_rng(7)
    order = trader.order_rule(state(rng=g))
    assert order == 0.3 * np.random.default_rng(7).standard_normal()


# ------------------------------------------------------------------ creation and draws
def test_ranges_are_drawn_from_the_model_generator_in_the_documented_order():
    model = FarmerModel(2, 0, rng=3)
    g = np.random.default_rng(3)
    g.integers(2**31 - 1)
    traders = ThresholdTrendFollower.create_many(model, 50, lag=(1, 100), entry=(0.2, 4.0),
                                                 exit=(-0.2, 0.0), scale=2.5e-3)
    lag = g.integers(1, 101, size=50)
    entry = g.uniform(0.2, 4.0, 50)
    exit_ = g.uniform(-0.2, 0.0, 50)
    assert [t.lag for t in traders] == lag.tolist()
    assert np.array_equal([t.entry for t in traders], entry)
    assert np.array_equal([t.exit for t in traders], exit_)
    # The paper's position size, c = a (T - tau).
    assert np.array_equal([t.capital for t in traders], 2.5e-3 * (entry - exit_))
    assert model.rng.bit_generator.state == g.bit_generator.state


def test_one_trader_and_many_agree():
    a, b = FarmerModel(1, 0, rng=2), FarmerModel(1, 0, rng=2)
    one = ThresholdValueInvestor(a, capital=0.01, entry=0.7, exit=-0.1, offset=0.3)
    [many] = ThresholdValueInvestor.create_many(b, 1, capital=0.01, entry=0.7, exit=-0.1,
                                                offset=0.3)
    assert repr(one) == repr(many)
    assert (one.entry, one.exit, one.offset, one.capital) == (0.7, -0.1, 0.3, 0.01)


@pytest.mark.parametrize("kwargs, match", [
    (dict(entry=0.5, exit=0.5, scale=1.0), "^exit: .*tau < the entry"),
    (dict(entry=-0.1, exit=-0.2, scale=1.0), "^entry: .*T >= 0"),
    (dict(entry=0.5, exit=0.0), "^capital: .*scale"),
    (dict(entry=0.5, exit=0.0, scale=1.0, capital=0.1), "^scale: .*not both"),
    (dict(entry=0.5, exit=0.0, scale=-1.0), "^scale: "),
    (dict(entry=(1.0, 0.5), exit=0.0, scale=1.0), "^entry: .*low <= high"),
    (dict(entry=float("nan"), exit=0.0, scale=1.0), "^entry: "),
    (dict(exit=0.0, scale=1.0), "^entry: .*needs 'entry'"),
    (dict(entry=0.5, exit=0.0, scale=1.0, lag=3), "^lag: .*no parameter 'lag'"),
    (dict(entry=0.5, exit=0.0, scale=1.0, activity=2.0), "^activity: "),
])
def test_bad_values_are_refused_naming_the_parameter(kwargs, match):
    model = FarmerModel(1, 0, rng=1)
    rows = model.trader_book.n
    with pytest.raises(ValueError, match=match):
        ThresholdValueInvestor.create_many(model, 3, **kwargs)
    assert model.trader_book.n == rows  # nothing was created


def test_parameter_writes_are_validated():
    model = FarmerModel(1, 0, rng=1)
    t = ThresholdValueInvestor(model, capital=0.01, entry=0.7, exit=-0.1)
    t.entry = 1.5
    assert t.entry == 1.5
    with pytest.raises(ValueError, match="^exit: "):
        t.exit = 2.0
    with pytest.raises(ValueError, match="^offset: "):
        t.offset = float("inf")
    assert (t.entry, t.exit, t.offset) == (1.5, -0.1, 0.0)


@pytest.mark.parametrize("body, match", [
    (dict(parameters=("capital",)), "^parameters: .*'capital'"),
    (dict(parameters=("a", "a")), "^parameters: .*twice"),
    (dict(state=("lag",)), "^state: "),
    (dict(output="target"), "^output: "),
    (dict(initial_state={"nope": 1.0}), "^initial_state: "),
    (dict(order_rule=lambda self, s: 0.0), "^order_rule: "),
])
def test_bad_declarations_are_refused(body, match):
    with pytest.raises(ValueError, match=match):
        type("Bad", (DeclaredTrader,), {"rule": staticmethod(lambda m, x, c: 0.0), **body})


def test_declaration_is_json_data():
    import json

    d = ThresholdTrendFollower.declaration()
    assert json.loads(json.dumps(d)) == d
    assert d["class"] == "agents.strategies:ThresholdTrendFollower" and d["declared"]
    assert d["linear"] is False
    assert d["parameters"] == ["lag", "entry", "exit"] and d["state"] == []
    assert d["kind"] == "trend" and d["output"] == "position" and d["coefficients"] is None
    assert d["rule"] == "agents.strategies:threshold_trend_rule"


def _value_rule_as_stated(m, position, capital, entry, exit_):
    if position == 0.0:
        if m > entry:
            return -capital
        if m < -entry:
            return capital
        return 0.0
    if position < 0.0:
        return 0.0 if m < exit_ else position
    return 0.0 if m > -exit_ else position


def _trend_rule_as_stated(s, position, capital, entry, exit_):
    if position == 0.0:
        if s > entry:
            return capital
        if s < -entry:
            return -capital
        return 0.0
    if position > 0.0:
        return 0.0 if s < exit_ else position
    return 0.0 if s > -exit_ else position


EDGES = (0.0, -0.0, 0.5, -0.5, 0.1, -0.1, 0.3, -0.3, 0.7, -0.7, np.inf, -np.inf, np.nan)


def _same(a, b):
    return np.float64(a).tobytes() == np.float64(b).tobytes()


@pytest.mark.parametrize("position", [0.0, -0.0, 1.0, -1.0, 0.25, np.nan, np.inf])
def test_threshold_rules_give_the_stated_targets_to_the_bit_on_every_edge(position):
    # The rules pick between computed targets (no if-chain); every signal at and around the
    # thresholds T = 0.5, tau = -0.1 (and 0, +-inf, nan) gives what the if-chain gives.
    for m in EDGES:
        got = threshold_value_rule(state(price=m, value=0.0), position, 1.0, 0.5, -0.1, 0.0)
        assert _same(got, _value_rule_as_stated(m, position, 1.0, 0.5, -0.1)), (m, got)
        market = state(price=m, step=5, prices=[0.0, 0.0, 0.0, 0.0, m])
        got = threshold_trend_rule(market, position, 1.0, 2, 0.5, -0.1)
        assert _same(got, _trend_rule_as_stated(m, position, 1.0, 0.5, -0.1)), (m, got)
