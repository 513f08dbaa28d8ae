"""The agents one by one: order rules, fills, parameters and the market maker.

The order rules are those of ``docs/model.md``, step 2 (paper eqs. vi and tf)::

    value investor:  omega_i = -c_i (r_n - eta_n)
    trend follower:  omega_i =  c_i (r_n - r_{n - theta_i}),   r_k = 0 for k < 1

and the market maker's impact function is step 3 (paper eq. 1):
``r_{n+1} = (1 / lambda) sum_i omega_i + xi_{n+1}``.
"""

import copy
import math

import mesa
import numpy as np
import pytest

from agents import (
    Contrarian, LinearTrader, MarketMaker, MarketState, Trader, TraderBook, TrendFollower,
    ValueInvestor,
)
from market import FarmerModel, kernels


@pytest.fixture
def model():
    """A bare Mesa model: traders need one to exist, nothing more."""
    return mesa.Model(rng=0)


def hand_state():
    """The state at n = 4 after the returns r_1..r_4 = 0.3, -0.1, 0.2, 0.05."""
    returns = np.array([0.3, -0.1, 0.2, 0.05])
    return MarketState(
        step=4, price=0.45, value=0.1, ret=0.05, value_increment=-0.02, returns=returns
    )


# ---------------------------------------------------------------------------- MarketState
def test_market_state_past_return_reads_r_n_minus_lag_and_zero_before_start():
    state = hand_state()
    assert state.past_return(1) == 0.2
    assert state.past_return(2) == -0.1
    assert state.past_return(3) == 0.3
    # r_0 and earlier are 0 by convention (docs/model.md, "State and time").
    assert state.past_return(4) == 0.0
    assert state.past_return(50) == 0.0
    assert state.mispricing == pytest.approx(0.35, abs=1e-15)


def test_market_state_at_step_zero_sees_no_past():
    state = MarketState(0, 0.0, 0.0, 0.0, 0.0, np.empty(0))
    assert state.past_return(1) == 0.0


# ---------------------------------------------------------------------------- order rules
def test_value_investor_order_is_minus_capital_times_mispricing_change(model):
    vi = ValueInvestor(model, capital=0.5, activity=0.2)
    # -0.5 * (0.05 - (-0.02)) = -0.035
    assert vi.order_rule(hand_state()) == pytest.approx(-0.035, rel=1e-14)
    # Price moving with the value leaves the mispricing unchanged: no order.
    same = MarketState(1, 0.3, 0.3, 0.3, 0.3, np.array([0.3]))
    assert vi.order_rule(same) == 0.0


@pytest.mark.parametrize(
    "lag, expected",
    [
        (1, 0.4 * (0.05 - 0.2)),
        (2, 0.4 * (0.05 + 0.1)),
        (3, 0.4 * (0.05 - 0.3)),
        (4, 0.4 * 0.05),  # r_0 = 0
        (7, 0.4 * 0.05),  # r_{-3} = 0
    ],
)
def test_trend_follower_order_uses_its_own_lag(model, lag, expected):
    tf = TrendFollower(model, capital=0.4, activity=1.0, lag=lag)
    assert tf.order_rule(hand_state()) == pytest.approx(expected, rel=1e-14)


def test_trend_follower_ignores_the_value_increment(model):
    tf = TrendFollower(model, capital=1.0, activity=1.0, lag=2)
    a = hand_state()
    b = MarketState(4, 0.45, 9.0, 0.05, 3.0, np.array([0.3, -0.1, 0.2, 0.05]))
    assert tf.order_rule(a) == tf.order_rule(b)


def test_zero_capital_orders_nothing(model):
    assert ValueInvestor(model, 0.0, 1.0).order_rule(hand_state()) == 0.0
    assert TrendFollower(model, 0.0, 1.0, 3).order_rule(hand_state()) == 0.0


@pytest.mark.parametrize("make", [
    lambda m: ValueInvestor(m, 0.5, 0.3),
    lambda m: TrendFollower(m, 0.4, 0.7, 2),
])
def test_order_rule_is_pure(model, make):
    trader = make(model)
    before = copy.copy(vars(trader))
    state = hand_state()
    returns_before = state._returns.copy()
    first = trader.order_rule(state)
    second = trader.order_rule(state)
    assert first == second
    assert vars(trader) == before
    assert np.array_equal(state._returns, returns_before)
    assert (state.step, state.price, state.value, state.ret, state.value_increment) == (
        4, 0.45, 0.1, 0.05, -0.02
    )


def test_base_trader_has_no_rule(model):
    with pytest.raises(NotImplementedError):
        Trader(model, 0.1, 0.5).order_rule(hand_state())


# ---------------------------------------------------------------------------- fills
def fill(trader, order, log_price, step):
    """Book one fill on a trader's row with the engines' own fill booking."""
    book = trader._book
    counts = np.zeros(3, dtype=np.int64)
    kernels.fill_book(book.rec, np.array([trader.index]), np.array([order]), book.kind_store,
                      log_price, step, counts)


def test_fill_books_holdings_cash_and_activations(model):
    vi = ValueInvestor(model, 0.5, 0.2)
    assert (vi.holdings, vi.cash, vi.activations) == (0.0, 0.0, 0)
    fill(vi, 0.25, 2.0, step=3)
    assert vi.holdings == 0.25
    assert vi.cash == -0.5  # buying 0.25 at the log price 2 costs 0.5 in log units
    assert vi.activations == 1
    assert vi.last_active_step == 3
    fill(vi, -0.5, math.e, step=7)
    assert vi.holdings == pytest.approx(-0.25, abs=1e-15)
    assert vi.cash == pytest.approx(-0.5 + 0.5 * math.e, rel=1e-14)
    assert vi.activations == 2
    assert vi.last_order == -0.5
    assert vi.last_active_step == 7


def test_active_and_order_follow_the_model_step():
    m = FarmerModel(1, 1, capital=0.3, activity=1.0, lag=1, value_noise=0.1, rng=5)
    vi, tf = m.traders
    assert not vi.active and vi.order == 0.0  # before the first step
    m.step()
    m.step()
    assert vi.active and tf.active
    assert vi.order == vi.last_order != 0.0
    vi.activity = 0.0
    m.step()
    assert not vi.active
    assert vi.order == 0.0
    assert vi.activations == 2
    assert tf.activations == 3


# ---------------------------------------------------------------------------- repr
def test_repr_shows_kind_id_parameters_and_holdings(model):
    tf = TrendFollower(model, capital=0.25, activity=0.125, lag=7)
    fill(tf, 1.5, 1.0, 1)
    text = repr(tf)
    assert text.startswith("TrendFollower(")
    for part in (f"id={tf.unique_id}", "capital=0.25", "activity=0.125", "lag=7",
                 "holdings=1.5", "activations=1"):
        assert part in text
    vi = ValueInvestor(model, capital=0.5, activity=1.0)
    text = repr(vi)
    assert text.startswith("ValueInvestor(") and f"id={vi.unique_id}" in text
    assert "capital=0.5" in text and "holdings=0" in text and "lag" not in text
    assert (vi.kind, tf.kind) == ("value", "trend")


# ---------------------------------------------------------------------------- parameters
BAD_CAPITAL = [-0.1, math.nan, math.inf, -math.inf, "0.1", None, True]
BAD_ACTIVITY = [-0.01, 1.01, math.nan, math.inf, "0.5", None, False]
BAD_LAG = [0, -3, 1.5, 2.0, math.nan, "3", None, True]


@pytest.mark.parametrize("bad", BAD_CAPITAL)
def test_bad_capital_raises_naming_it(model, bad):
    with pytest.raises(ValueError, match=r"^capital"):
        ValueInvestor(model, bad, 0.5)
    vi = ValueInvestor(model, 0.2, 0.5)
    with pytest.raises(ValueError, match=r"^capital"):
        vi.capital = bad
    assert vi.capital == 0.2


@pytest.mark.parametrize("bad", BAD_ACTIVITY)
def test_bad_activity_raises_naming_it(model, bad):
    with pytest.raises(ValueError, match=r"^activity"):
        TrendFollower(model, 0.1, bad, 1)
    tf = TrendFollower(model, 0.1, 0.5, 1)
    with pytest.raises(ValueError, match=r"^activity"):
        tf.activity = bad
    assert tf.activity == 0.5


@pytest.mark.parametrize("bad", BAD_LAG)
def test_bad_lag_raises_naming_it(model, bad):
    with pytest.raises(ValueError, match=r"^lag"):
        TrendFollower(model, 0.1, 0.5, bad)
    tf = TrendFollower(model, 0.1, 0.5, 4)
    with pytest.raises(ValueError, match=r"^lag"):
        tf.lag = bad
    assert tf.lag == 4


def test_good_parameters_are_stored_as_python_numbers(model):
    tf = TrendFollower(model, np.float64(0.3), np.float32(0.5), np.int64(6))
    tf.capital, tf.activity, tf.lag = 0, 1, np.int32(2)
    assert (tf.capital, tf.activity, tf.lag) == (0.0, 1.0, 2)
    assert type(tf.capital) is float and type(tf.activity) is float and type(tf.lag) is int


# ---------------------------------------------------------------------------- market maker
def test_market_maker_impact_without_noise_draws_nothing(model):
    mm = MarketMaker(model, liquidity=2.5)
    rng = np.random.default_rng(3)
    state = copy.deepcopy(rng.bit_generator.state)
    assert mm.impact(0.75, rng) == 0.75 / 2.5
    assert rng.bit_generator.state == state
    assert (mm.net_order, mm.inventory, mm.last_noise) == (0.75, -0.75, 0.0)
    mm.impact(-0.25, rng)
    assert mm.inventory == pytest.approx(-0.5, abs=1e-15)
    assert mm.net_order == -0.25


def test_market_maker_impact_adds_one_price_noise_draw(model):
    mm = MarketMaker(model, liquidity=2.0, price_noise=0.3)
    rng = np.random.default_rng(11)
    twin = copy.deepcopy(rng)
    xi = 0.3 * twin.standard_normal()
    assert mm.impact(1.0, rng) == 0.5 + xi
    assert mm.last_noise == xi
    assert rng.bit_generator.state == twin.bit_generator.state  # exactly one draw


def test_market_maker_sums_orders_one_by_one_in_the_given_order():
    # Left to right, 1e16 + 1 rounds back to 1e16: the fixed order is observable.
    assert MarketMaker.net([1e16, 1.0, -1e16]) == 0.0
    assert MarketMaker.net([1e16, -1e16, 1.0]) == 1.0
    assert MarketMaker.net([]) == 0.0


@pytest.mark.parametrize("bad", [0, 0.0, -1.0, math.inf, math.nan, "1", None, True])
def test_bad_liquidity_raises(model, bad):
    with pytest.raises(ValueError, match=r"^liquidity"):
        MarketMaker(model, bad)


@pytest.mark.parametrize("bad", [-0.1, math.inf, math.nan, "0", None, True])
def test_bad_price_noise_raises(model, bad):
    with pytest.raises(ValueError, match=r"^price_noise"):
        MarketMaker(model, 1.0, bad)


def test_market_maker_repr(model):
    mm = MarketMaker(model, liquidity=2.0, price_noise=0.5)
    text = repr(mm)
    assert text.startswith("MarketMaker(") and "liquidity=2" in text
    assert "price_noise=0.5" in text and f"id={mm.unique_id}" in text


def test_past_return_rejects_lags_below_one():
    from agents import MarketState

    state = MarketState(3, 0.0, 0.0, 0.1, 0.0, np.array([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match="lag"):
        state.past_return(0)


# ---------------------------------------------------------------------------- linear family
def test_contrarian_is_negative_trend_following(model):
    con = Contrarian(model, capital=0.4, activity=1.0, lag=2)
    tf = TrendFollower(model, capital=0.4, activity=1.0, lag=2)
    assert con.order_rule(hand_state()) == -tf.order_rule(hand_state())
    assert con.order_rule(hand_state()) == pytest.approx(-0.4 * (0.05 + 0.1), rel=1e-14)
    assert con.kind == "contrarian"


def test_a_declared_linear_strategy_orders_its_combination(model):
    class Mixed(LinearTrader):
        kind = "mixed"
        coefficients = (2, -0.5, 0.25)  # ints are accepted and stored as floats

    assert Mixed.coefficients == (2.0, -0.5, 0.25)
    trader = Mixed(model, capital=0.5, activity=0.1, lag=3)
    # r_n = 0.05, eta_n = -0.02, r_{n-3} = r_1 = 0.3
    expected = 0.5 * (2 * 0.05 - 0.5 * -0.02 + 0.25 * 0.3)
    assert trader.order_rule(hand_state()) == pytest.approx(expected, rel=1e-14)
    assert Mixed.compiled_coefficients() == (2.0, -0.5, 0.25)
    assert "lag=3" in repr(trader)


def test_a_class_with_its_own_rule_is_python_only():
    class Own(ValueInvestor):
        def order_rule(self, state):
            return 0.0

    assert ValueInvestor.compiled_coefficients() == (-1.0, 1.0, 0.0)
    assert Own.compiled_coefficients() is None
    assert Trader.compiled_coefficients() is None


# ---------------------------------------------------------------------------- the book
def test_traders_are_rows_of_the_models_book(model):
    a = ValueInvestor(model, 0.5, 0.2)
    b = TrendFollower(model, 0.4, 0.7, 3)
    book = model.trader_book
    assert isinstance(book, TraderBook)
    assert (a.index, b.index) == (0, 1)
    assert book.records[1, 0] == 0.4 and book.records[1, 1] == 3
    fill(b, 2.0, 1.5, step=4)
    assert book.records[1, 3:].tolist() == [2.0, -3.0, 2.0, 1.0, 4.0]
    book.rec[0, 0] = 0.125  # the agent reads its row: there is no copy to go stale
    assert a.capital == 0.125
    assert vars(a) == {}  # nothing stored on the object itself
    assert a.model is model and a in model.agents


def test_create_agents_is_mesa_s_bulk_constructor(model):
    made = TrendFollower.create_agents(model, 5, capital=0.1, activity=[0.1, 0.2, 0.3, 0.4, 0.5],
                                       lag=2)
    assert isinstance(made, mesa.agent.AgentSet) and len(made) == 5
    assert sorted(made.get("activity")) == [0.1, 0.2, 0.3, 0.4, 0.5]
    assert len(model.agents_by_type[TrendFollower]) == 5


def test_remove_keeps_the_state_readable(model):
    vi = ValueInvestor(model, 0.5, 0.2)
    fill(vi, 1.0, 2.0, 1)
    vi.remove()
    assert vi.removed and vi not in model.agents
    assert (vi.holdings, vi.cash, vi.activations) == (1.0, -2.0, 1)


def _one_line_a_row(rec):
    return (rec.dtype == np.float64 and rec.ndim == 2 and rec.shape[1] == 8
            and rec.flags.c_contiguous and rec.ctypes.data % 64 == 0)


def test_the_book_keeps_each_row_on_one_cache_line():
    """``agents.book``: the rows are a C-contiguous ``(capacity, 8)`` float64 array aligned to
    64 bytes (one active trader, one cache line), when the book is made, when it grows and
    when it is rebuilt from a saved state."""
    model = FarmerModel(3, 3, capital=0.01, activity=0.2, rng=1)
    assert _one_line_a_row(model.trader_book.rec)
    capacity = model.trader_book.rec.shape[0]
    ValueInvestor.create_many(model, 2 * capacity, capital=0.01, activity=0.2)
    assert model.trader_book.rec.shape[0] > capacity
    assert _one_line_a_row(model.trader_book.rec)
    model.run(20, engine="compiled", progress=False)
    rebuilt = FarmerModel.from_state(*model.state())
    assert _one_line_a_row(rebuilt.trader_book.rec)
    n = model.trader_book.n
    assert np.array_equal(rebuilt.trader_book.rec[:n], model.trader_book.rec[:n])
