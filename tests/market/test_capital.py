"""Profit and loss and the capital rules (``market.capital``), on both engines.

P&L is ``h_{i,n} r_{n+1}`` per step with the holdings before the step's fill, cumulated as
``h p - cost``; the market maker books the other side. ``Reinvest`` moves capital by a rate
times the P&L since the last sweep, floored at 0 (absorbing); both engines run it to the bit.
"""

import math

import numpy as np
import pytest

from agents import TrendFollower, ValueInvestor
from market import FarmerModel, MarketDivergence
from market.capital import ConstantCapital, Reinvest

from ._util import assert_same_run

ENGINES = ["python", "agents", "compiled"]

HETERO = dict(value_investors=30, trend_followers=30, capital=0.02, activity=0.3,
              lag=(1, 10), price_noise=0.01)


def total_pnl(model):
    """Every agent's cumulative P&L (removed traders included) and a scale for rounding."""
    book = model.trader_book
    traders = book.pnl(model.price)
    scale = (np.abs(book.records[:, 3] * model.price).sum() + np.abs(book.records[:, 4]).sum()
             + abs(model.market_maker.inventory * model.price) + 1e-300)
    return traders.sum() + model.maker_pnl, scale


@pytest.mark.parametrize("rule", [None, Reinvest(rate=0.5, every=3)])
def test_pnl_sums_to_zero_over_all_agents_at_every_step(rule):
    model = FarmerModel(**HETERO, rng=3, capital_rule=rule)
    book = model.trader_book
    for n in range(300):
        before = book.records[:, 3].copy()
        pnl_before = book.pnl(model.price).copy()
        model.step()
        if n == 150:
            model.traders[4].remove()  # a trader that leaves keeps its P&L on the books
            ValueInvestor(model, 0.03, 0.5)
        total, scale = total_pnl(model)
        assert abs(total) <= 1e-13 * scale
        # Each step's P&L is the holdings before the step's fill times the step's return.
        step_pnl = book.pnl(model.price)[: before.size] - pnl_before
        assert np.allclose(step_pnl, before * model.ret, rtol=1e-9, atol=1e-13 * scale)
    model.run(2000, engine="compiled")
    total, scale = total_pnl(model)
    assert abs(total) <= 1e-12 * scale
    assert "pnl" in model.trader_frame().columns


def test_cumulative_pnl_of_a_hand_computed_three_trader_market():
    c_v, c_a, c_b = 0.3, 0.2, 0.4
    model = FarmerModel(1, 2, capital=[c_v, c_a, c_b], activity=1.0, lag=[1, 2],
                        value_noise=0.1, rng=11)
    model.run(5, engine="agents")
    eta = np.concatenate([[0.0], model.results()["eta"].to_numpy()])
    r = [0.0]  # r_0; r_k = 0 for k < 1
    h = np.zeros(3)
    pnl = np.zeros(3)
    for n in range(5):
        past = lambda lag: r[n - lag] if n - lag >= 1 else 0.0  # noqa: E731
        orders = np.array([-c_v * (r[n] - eta[n]), c_a * (r[n] - past(1)),
                           c_b * (r[n] - past(2))])
        r.append(orders.sum())  # lambda = 1, no price noise
        pnl += h * r[n + 1]  # the holdings before this step's fill earn this step's return
        h += orders
    assert np.allclose(model.results()["ret"].to_numpy(), r[1:], rtol=1e-12, atol=0)
    got = [t.pnl for t in model.traders]
    assert np.allclose(got, pnl, rtol=1e-9, atol=1e-15)
    assert np.allclose(model.trader_frame()["pnl"].to_numpy(), pnl, rtol=1e-9, atol=1e-15)
    assert model.maker_pnl == pytest.approx(-pnl.sum(), rel=1e-9, abs=1e-15)
    assert pnl[0] != 0.0


@pytest.mark.parametrize("engine", ENGINES)
def test_rate_zero_equals_constant_capital_to_the_bit(engine):
    kwargs = dict(value_investors=300, trend_followers=300, capital=0.08, activity=0.01,
                  lag=(1, 100), record_active=True)
    const = FarmerModel(**kwargs, rng=5)
    default = FarmerModel(**kwargs, rng=5, capital_rule=ConstantCapital())
    zero = FarmerModel(**kwargs, rng=5, capital_rule=Reinvest(rate=0.0, every=1))
    for model in (const, default, zero):
        model.run(3000, engine=engine)
    assert_same_run(const, default, capital=False)
    assert_same_run(const, zero, capital=False)
    assert len(zero.capital_frame()) == 3000
    assert const.capital_frame().empty
    assert np.allclose(zero.capital_frame()["capital_value"], 300 * 0.08, rtol=1e-12, atol=0)


def reinvesting(seed, rate=40.0, every=2, cap=0.2):
    return FarmerModel(**HETERO, rng=seed, record_active=True,
                       capital_rule=Reinvest(rate=rate, every=every, cap=cap))


def test_both_engines_equal_with_reinvestment_and_ruined_traders():
    a, b = reinvesting(21), reinvesting(21)
    a.run(4000, engine="agents")
    b.run(1500, engine="compiled")
    b.run(500, engine="agents")  # mixed engines sweep at the same steps
    b.run(2000, engine="compiled")
    assert_same_run(a, b)
    assert np.array_equal(a.trader_book.swept, b.trader_book.swept)
    ca, cb = a.capital_frame(), b.capital_frame()
    assert ca.equals(cb) and len(ca) == 2000
    assert a.capital_ledger.ruined == b.capital_ledger.ruined > 0  # some went to zero
    capital = a.trader_frame()["capital"]
    assert (capital == 0).sum() == a.capital_ledger.ruined
    assert capital.max() <= 0.2
    assert (ca["traders_value"] + ca["traders_trend"]).iloc[-1] == (capital > 0).sum()
    # A ruined trader orders nothing from then on.
    ruined = [t for t in a.traders if t.capital == 0]
    held = [t.holdings for t in ruined]
    a.run(300, engine="compiled")
    assert [t.holdings for t in ruined] == held
    # The population seen by the analysis has the current capitals.
    pop = a.population
    assert np.array_equal(np.sort(pop.capital), np.sort(a.trader_frame()["capital"]))


@pytest.mark.parametrize("engine", ENGINES)
def test_capital_is_never_negative(engine):
    model = reinvesting(8, rate=200.0, every=1, cap=None)
    for _ in range(20):
        model.run(100, engine=engine)
        assert (model.trader_book.records[:, 0] >= 0).all()
    frame = model.capital_frame()
    assert (frame.filter(like="capital_") >= 0).all().all()
    assert model.capital_ledger.ruined > 0


@pytest.mark.parametrize("kwargs, name", [
    (dict(rate=-0.1), "rate"), (dict(rate=math.nan), "rate"), (dict(rate="1"), "rate"),
    (dict(rate=math.inf), "rate"), (dict(rate=0.1, every=0), "every"),
    (dict(rate=0.1, every=1.5), "every"), (dict(rate=0.1, every=True), "every"),
    (dict(rate=0.1, cap=0.0), "cap"), (dict(rate=0.1, cap=math.nan), "cap"),
])
def test_bad_rate_period_or_cap_is_a_value_error_naming_it(kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        Reinvest(**kwargs)


def test_bad_capital_rule_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="^capital_rule:"):
        FarmerModel(5, 5, capital_rule=0.1)


@pytest.mark.parametrize("engine", ENGINES)
def test_divergence_with_reinvestment_is_detected_with_its_step(engine):
    kwargs = dict(value_investors=30, trend_followers=30, capital=0.2, activity=0.5,
                  lag=(1, 5), capital_rule=Reinvest(rate=0.1, every=10_000))
    model = FarmerModel(**kwargs, rng=5)
    with pytest.raises(MarketDivergence) as err:
        model.run(3000, engine=engine)
    assert err.value.step == model.steps == len(model.results())
    assert (model.trader_book.records[:, 0] >= 0).all()


def test_trend_followers_lose_capital_against_value_investors_or_not_but_records_agree():
    model = reinvesting(2)
    model.run(3000, engine="compiled")
    frame = model.capital_frame()
    book = model.trader_book
    live = book.live_rows()
    cap = book.records[live, 0]
    vi = book.kind_code[live] == 0
    assert frame["capital_value"].iloc[-1] == pytest.approx(cap[vi].sum(), rel=1e-12)
    assert frame["capital_trend"].iloc[-1] == pytest.approx(cap[~vi].sum(), rel=1e-12)
    assert list(frame.index[:3]) == [2, 4, 6]
    assert len(model.agents_by_type[TrendFollower]) == 30


@pytest.mark.parametrize("engine", ENGINES)
def test_reinvest_every_three_steps_against_a_market_computed_by_hand(engine):
    """An independent re-simulation: capital moves by the P&L since the *previous* sweep.

    Four always-active traders (two value investors, trend followers of lags 1 and 2), no
    price noise: given the recorded value increments, every return, order, fill and capital
    follows from docs/model.md section 7 by hand. A rule that reinvested the whole P&L since
    the start at each sweep, or swept at other steps, would move the capitals differently.
    """
    rate, every, cap = 0.5, 3, 0.35
    capital = np.array([0.3, 0.2, 0.25, 0.15])
    lag = np.array([0, 0, 1, 2])
    model = FarmerModel(2, 2, capital=capital.tolist(), activity=1.0, lag=[1, 2],
                        value_noise=0.1, rng=8, capital_rule=Reinvest(rate, every, cap))
    model.run(40, engine=engine)
    eta = model.results()["eta"].to_numpy()
    c = capital.copy()
    h = np.zeros(4)
    cash = np.zeros(4)
    swept = np.zeros(4)
    r = [0.0]  # r_0
    e = [0.0]
    p = 0.0
    sweeps = []
    for n in range(40):  # the step n -> n+1
        rn, en = r[n], e[n]
        past = np.array([r[n - t] if t and n - t >= 1 else 0.0 for t in lag])
        x = np.where(lag == 0, -(rn - en), rn - past)
        omega = np.where(c == 0.0, 0.0, c * x)
        net = 0.0
        for w in omega:
            net += w
        r.append(net)
        e.append(eta[n])
        p += net
        h += omega
        cash -= omega * p
        if (n + 1) % every == 0:
            pnl = h * p + cash
            c = np.where(c > 0, np.minimum(np.maximum(c + rate * (pnl - swept), 0.0), cap), 0.0)
            swept = pnl
            sweeps.append(c.copy())
    np.testing.assert_allclose(model.results()["ret"].to_numpy(), r[1:], rtol=1e-10,
                               atol=1e-15)
    np.testing.assert_allclose(model.trader_book.records[:, 0], c, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(model.trader_book.records[:, 4], cash, rtol=1e-10, atol=1e-15)
    frame = model.capital_frame()
    assert list(frame.index) == list(range(every, 41, every))
    np.testing.assert_allclose(frame["capital_value"], [s[:2].sum() for s in sweeps],
                               rtol=1e-10)
    np.testing.assert_allclose(frame["capital_trend"], [s[2:].sum() for s in sweeps],
                               rtol=1e-10)
    assert len({tuple(s) for s in sweeps}) > 5  # the capitals really moved


@pytest.mark.parametrize("engine", ["agents", "compiled"])
def test_each_sweep_records_the_row_order_sums_of_capital_by_kind_to_the_bit(engine):
    """The recorder's totals are ``sum c_i`` over live rows of a kind, added in row order
    (what ``sweep_capital`` promises), and its counts those with ``c_i > 0``: checked after
    every sweep against the book, in a market whose kinds alternate row by row (joins), with
    rows that left and traders that are ruined."""
    every = 5
    model = FarmerModel(6, 6, capital=0.2, activity=0.6, lag=(1, 4), value_noise=0.1, rng=21,
                        capital_rule=Reinvest(rate=4.0, every=every, cap=0.5))
    for j in range(10):
        if j % 2:
            ValueInvestor(model, 0.05 + 0.01 * j, 0.7)
        else:
            TrendFollower(model, 0.05 + 0.01 * j, 0.7, 2)
    model.traders[3].remove()
    model.traders[15].remove()
    ruined = 0
    for _ in range(30):
        model.run(every, engine=engine)
        book = model.trader_book
        live = book.live_rows()
        cap = book.records[live, 0]
        kind = book.kind_code[live]
        frame = model.capital_frame()
        for code, name in ((0, "value"), (1, "trend")):
            expected = 0.0
            for c in cap[kind == code]:
                expected += c
            assert frame[f"capital_{name}"].iloc[-1] == expected
            assert frame[f"traders_{name}"].iloc[-1] == int((cap[kind == code] > 0).sum())
        ruined = int((cap == 0).sum())
    assert ruined > 0  # else the counts were never tested below the number of traders
    # The kinds change from row to row many times (each change stores one running total and
    # resumes another).
    assert np.count_nonzero(np.diff(book.kind_code[live])) >= 6
