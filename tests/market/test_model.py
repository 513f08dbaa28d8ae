"""``FarmerModel`` against known truth: a step by hand, the aggregate law, the Kesten process.

Every expectation comes from ``docs/model.md``: the trade protocol ("One step, n -> n+1"), the
aggregate law, the value-investor-only Kesten process (paper section 2.4) and the constant
coefficients of an always-active market (section 2.5). Statistical checks use fixed seeds and
tolerances of a few standard errors computed from the simulated sample itself.
"""

import inspect
import math

import mesa
import numpy as np
import pandas as pd
import pytest

from agents import MarketMaker, TrendFollower, ValueInvestor
from market import DEFAULT_DIVERGENCE_THRESHOLD, FarmerModel, MarketDivergence
from market.collector import COLUMNS

from ._util import (
    active_set_list,
    aggregate_prediction,
    assert_frames_identical,
    assert_same_run,
    replay_generator,
)

ENGINES = ["python", "agents", "compiled"]


# ---------------------------------------------------------------------------- one step by hand
def test_three_traders_by_hand():
    """2 value investors + 1 trend follower (lag 2), all always active, lambda = 2."""
    seed = 2024
    model = FarmerModel(
        2, 1, capital=[0.3, 0.2, 0.4], activity=1.0, lag=2, liquidity=2.0,
        value_noise=0.1, price_noise=0.0, rng=seed,
    )
    model.run(5, engine="agents")
    frame = model.results()

    # The increments, replayed independently: with every activity 1 the sampler draws nothing
    # and with price_noise = 0 the only draw of a step is eta's standard normal.
    g = replay_generator(seed)
    e1, e2, e3, e4, e5 = (0.1 * g.standard_normal() for _ in range(5))
    assert frame["eta"].tolist() == [e1, e2, e3, e4, e5]
    assert model.rng.bit_generator.state == g.bit_generator.state

    # r_0 = eta_0 = 0, so nobody orders at the first step.
    r1 = 0.0
    # Value investors order -c (r_n - eta_n); the trend follower c (r_n - r_{n-2}).
    r2 = (-0.3 * (r1 - e1) - 0.2 * (r1 - e1) + 0.4 * (r1 - 0.0)) / 2.0  # = eta_1 / 4
    r3 = (-0.3 * (r2 - e2) - 0.2 * (r2 - e2) + 0.4 * (r2 - 0.0)) / 2.0  # r_0 = 0
    r4 = (-0.3 * (r3 - e3) - 0.2 * (r3 - e3) + 0.4 * (r3 - r1)) / 2.0
    r5 = (-0.3 * (r4 - e4) - 0.2 * (r4 - e4) + 0.4 * (r4 - r2)) / 2.0
    assert r2 == pytest.approx(e1 / 4, rel=1e-14)
    returns = np.array([r1, r2, r3, r4, r5])
    price = np.cumsum(returns)
    value = np.cumsum([e1, e2, e3, e4, e5])

    np.testing.assert_allclose(frame["ret"], returns, rtol=1e-13, atol=1e-17)
    np.testing.assert_allclose(frame["price"], price, rtol=1e-13, atol=1e-17)
    np.testing.assert_allclose(frame["value"], value, rtol=1e-13, atol=1e-17)
    np.testing.assert_allclose(frame["mispricing"], price - value, rtol=1e-13, atol=1e-17)
    np.testing.assert_allclose(frame["net_order"], 2.0 * returns, rtol=1e-13, atol=1e-17)
    assert frame["xi"].tolist() == [0.0] * 5
    assert frame["active_value"].tolist() == [2] * 5
    assert frame["active_trend"].tolist() == [1] * 5
    assert frame.index.tolist() == [1, 2, 3, 4, 5]

    # Fills: what each trader holds is the sum of its orders, paid at p_{n+1} (log units).
    r_prev = np.array([0.0, r1, r2, r3, r4])  # r_n for the steps n -> n+1
    e_prev = np.array([0.0, e1, e2, e3, e4])
    r_lag2 = np.array([0.0, 0.0, 0.0, r1, r2])  # r_{n-2}
    orders = {
        0: -0.3 * (r_prev - e_prev),
        1: -0.2 * (r_prev - e_prev),
        2: 0.4 * (r_prev - r_lag2),
    }
    for i, omega in orders.items():
        t = model.traders[i]
        assert t.holdings == pytest.approx(omega.sum(), rel=1e-12, abs=1e-17)
        assert t.cash == pytest.approx(-(omega * price).sum(), rel=1e-12, abs=1e-17)
        assert t.activations == 5
        assert t.order == pytest.approx(omega[-1], rel=1e-13)
    total = sum(t.holdings for t in model.traders)
    assert model.market_maker.inventory == pytest.approx(-total, rel=1e-12, abs=1e-17)

    # The lag matters from step 4 on: a lag-1 trend follower moves the price differently.
    lag1 = FarmerModel(2, 1, capital=[0.3, 0.2, 0.4], activity=1.0, lag=1, liquidity=2.0,
                       value_noise=0.1, rng=seed)
    lag1.run(5, engine="agents")
    assert lag1.results()["ret"].iloc[:3].tolist() == frame["ret"].iloc[:3].tolist()
    assert lag1.results()["ret"].iloc[3] != pytest.approx(r4, rel=1e-6)


def test_step_and_run_agree():
    kwargs = dict(capital=0.1, activity=0.3, lag=(1, 5), price_noise=0.01, rng=8)
    a = FarmerModel(20, 20, **kwargs)
    b = FarmerModel(20, 20, **kwargs)
    for _ in range(60):
        a.step()
    b.run(60, engine="agents")
    assert a.steps == b.steps == 60
    assert_same_run(a, b)


# ---------------------------------------------------------------------------- aggregate law
def heterogeneous_kwargs(seed=123, n_value=40, n_trend=40):
    """Per-agent capital and activity (many distinct values: octave bins with thinning)."""
    g = np.random.default_rng(seed)
    n = n_value + n_trend
    return dict(
        value_investors=n_value,
        trend_followers=n_trend,
        capital=g.uniform(0.0, 0.1, n),
        activity=g.uniform(0.02, 0.4, n),
        lag=(1, 12),
        liquidity=1.7,
        value_noise=0.1,
        price_noise=0.02,
    )


@pytest.mark.parametrize("engine", ENGINES)
def test_returns_follow_the_aggregate_law(engine):
    model = FarmerModel(**heterogeneous_kwargs(), rng=99, record_active=True)
    model.run(3000, engine=engine)
    frame = model.results()
    sets = model.active_sets()
    assert len(sets) == 3000
    pred = aggregate_prediction(frame, sets, model.population)
    r = frame["ret"].to_numpy()
    scale = np.abs(r).max()
    assert scale > 0.01  # the market moved
    np.testing.assert_allclose(r, pred, rtol=1e-12, atol=1e-12 * scale)

    # The recorded counts are the sizes of the recorded sets.
    n_value = model.population.n_value
    counts = np.array([(np.asarray(sets[n]) < n_value).sum() for n in range(1, 3001)])
    sizes = np.array([len(sets[n]) for n in range(1, 3001)])
    assert np.array_equal(frame["active_value"].to_numpy(), counts)
    assert np.array_equal(frame["active_trend"].to_numpy(), sizes - counts)


def test_aggregate_law_check_detects_a_wrong_sign():
    """The law's check can fail: the paper's matrix sign (+Delta alpha) does not fit the run."""
    model = FarmerModel(**heterogeneous_kwargs(), rng=99, record_active=True)
    model.run(500, engine="agents")
    frame = model.results()
    pred = aggregate_prediction(frame, model.active_sets(), model.population)
    r = frame["ret"].to_numpy()
    wrong = pred.copy()
    # Flip the sign of the -(a_vi - a_tf) r_n term by adding twice that term back.
    pop = model.population
    r_prev = np.concatenate([[0.0], r[:-1]])
    d_alpha = np.array([
        pop.alpha[s[s < pop.n_value]].sum() - pop.alpha[s[s >= pop.n_value]].sum()
        for s in active_set_list(model)
    ])
    wrong += 2 * d_alpha * r_prev
    assert np.abs(r - wrong).max() > 1e3 * np.abs(r - pred).max()


# ---------------------------------------------------------------------------- Kesten process
def batch_means_se(stat, x, n_batches=100):
    """Standard error of ``stat(x)`` from the spread of ``stat`` over contiguous batches."""
    batches = np.array_split(x, n_batches)
    values = np.array([stat(b) for b in batches])
    return values.std(ddof=1) / math.sqrt(n_batches)


def autocorrelation(x, k):
    d = x - x.mean()
    return float(np.dot(d[:-k], d[k:]) / np.dot(d, d))


def test_value_investors_only_is_the_kesten_process():
    """N = 100, p = 0.05, alpha = 0.1: E[alpha_n] = 0.5, E[alpha_n^2] = 0.2975 (section 2.4)."""
    n_traders, p, alpha, sigma = 100, 0.05, 0.1, 0.1
    steps = 1_000_000
    model = FarmerModel(n_traders, 0, capital=alpha, activity=p, liquidity=1.0,
                        value_noise=sigma, rng=20240)
    model.run(steps, engine="compiled")
    frame = model.results()
    r = frame["ret"].to_numpy()[100:]  # starting from r = 0, 100 steps forget the start
    k = frame["active_value"].to_numpy()

    m1 = alpha * n_traders * p
    m2 = alpha**2 * (n_traders * p * (1 - p) + (n_traders * p) ** 2)
    assert (m1, m2) == pytest.approx((0.5, 0.2975), rel=1e-12)

    # K_n ~ Binomial(N, p), independent across steps.
    se_k = math.sqrt(n_traders * p * (1 - p) / steps)
    assert abs(k.mean() - n_traders * p) < 5 * se_k

    # The innovations alpha_n eta_n are uncorrelated but conditionally heteroskedastic, so
    # Bartlett's formula (iid innovations) is only a lower bound: take the standard error from
    # batch means of the simulated series.
    for lag, expected in ((1, -m1), (2, m1**2), (3, -(m1**3))):
        rho = autocorrelation(r, lag)
        se = batch_means_se(lambda b: autocorrelation(b, lag), r)
        bartlett = math.sqrt(
            sum((m1 ** abs(j + lag) * (-1) ** (j + lag) + m1 ** abs(j - lag) * (-1) ** (j - lag)
                 - 2 * (-m1) ** abs(j) * expected) ** 2 for j in range(1, 200)) / r.size
        )
        assert se > 0.5 * bartlett  # the batch estimate is not implausibly small
        assert abs(rho - expected) < 5 * se, (lag, rho, expected, se)

    var_expected = sigma**2 * m2 / (1 - m2)
    var = r.var()
    se = batch_means_se(np.var, r)
    assert abs(var - var_expected) < 5 * se, (var, var_expected, se)
    # The test has power: the tolerance is a small fraction of the value.
    assert 5 * se < 0.05 * var_expected


# ---------------------------------------------------------------------------- always active
@pytest.mark.parametrize("engine", ENGINES)
def test_always_active_market_has_constant_coefficients(engine):
    capital = [0.1, 0.2, 0.15, 0.05, 0.1, 0.02, 0.08]
    lags = [1, 3, 3, 5]
    lam = 1.3
    model = FarmerModel(3, 4, capital=capital, activity=1.0, lag=lags, liquidity=lam,
                        value_noise=0.1, rng=4, record_active=True)
    model.run(2000, engine=engine)
    frame = model.results()
    a_vi = sum(capital[:3]) / lam
    a_tf = sum(capital[3:]) / lam
    big_a = {}
    for c, theta in zip(capital[3:], lags):
        big_a[theta] = big_a.get(theta, 0.0) + c / lam

    eta = frame["eta"].to_numpy()
    steps = len(frame)
    r = np.zeros(steps + 1)  # r[n] = r_n, r_0 = 0
    e = np.concatenate([[0.0], eta])
    for n in range(steps):
        past = sum(a * (r[n - theta] if n - theta >= 1 else 0.0) for theta, a in big_a.items())
        r[n + 1] = -(a_vi - a_tf) * r[n] - past + a_vi * e[n]
    got = frame["ret"].to_numpy()
    np.testing.assert_allclose(got, r[1:], rtol=0, atol=1e-12 * np.abs(got).max())
    assert (frame["active_value"] == 3).all() and (frame["active_trend"] == 4).all()
    assert all(t.activations == 2000 for t in model.traders)
    assert frame["xi"].eq(0.0).all()


# ---------------------------------------------------------------------------- randomness
def small(rng, **extra):
    kwargs = dict(capital=0.1, activity=0.2, lag=(1, 10), price_noise=0.01, rng=rng)
    kwargs.update(extra)
    return FarmerModel(30, 30, **kwargs)


def test_same_seed_same_run():
    a, b = small(17), small(17)
    a.run(400, engine="agents")
    b.run(400, engine="agents")
    assert_same_run(a, b)
    assert a.seed == b.seed == 17


def test_int_seed_equals_generator_of_that_seed():
    gen = np.random.default_rng(17)
    a, b = small(17), small(gen)
    assert b.rng is gen  # the model draws from the caller's generator itself
    assert b.seed is None
    a.run(300, engine="agents")
    b.run(300, engine="agents")
    assert_same_run(a, b)


def test_different_seeds_differ():
    a, b = small(17), small(18)
    a.run(300, engine="agents")
    b.run(300, engine="agents")
    assert not np.array_equal(a.results()["ret"], b.results()["ret"])
    assert not np.array_equal(a.population.lag, b.population.lag)


def test_no_seed_records_one_that_reproduces_the_run():
    a = small(None)
    assert isinstance(a.seed, int) and a.seed >= 0
    b = small(a.seed)
    a.run(300, engine="agents")
    b.run(300, engine="agents")
    assert_same_run(a, b)
    assert small(None).seed != a.seed  # fresh entropy each time


# ---------------------------------------------------------------------------- validation
BAD_MODELS = [
    # (args, kwargs, the parameter the message must name)
    ((2, 3), dict(capital=-0.1), "capital"),
    ((2, 3), dict(capital=math.nan), "capital"),
    ((2, 3), dict(capital=math.inf), "capital"),
    ((2, 3), dict(capital=[0.1, 0.1, 0.1, 0.1, -0.1]), "capital"),
    ((2, 3), dict(capital="0.1"), "capital"),
    ((2, 3), dict(activity=1.5), "activity"),
    ((2, 3), dict(activity=-0.1), "activity"),
    ((2, 3), dict(activity=math.nan), "activity"),
    ((2, 3), dict(activity=[0.5, 0.5, math.nan, 0.5, 0.5]), "activity"),
    ((2, 3), dict(lag=0), "lag"),
    ((2, 3), dict(lag=1.5), "lag"),
    ((2, 3), dict(lag=math.nan), "lag"),
    ((2, 3), dict(lag=[1, 2, 2.5]), "lag"),
    ((2, 3), dict(lag=(5, 2)), "lag"),
    ((2, 3), dict(lag=(0, 3)), "lag"),
    ((2, 3), dict(lag=(1, 2.5)), "lag"),
    ((2, 3), dict(lag={"trend": 2}), "lag"),
    ((2, 3), dict(capital=[0.1] * 4), "capital"),
    ((2, 3), dict(activity=[0.5] * 6), "activity"),
    ((2, 3), dict(lag=[1, 2]), "lag"),
    ((2, 3), dict(lag=[1, 2, 3, 4, 5]), "lag"),
    ((2, 3), dict(capital={"value": 0.1, "bogus": 0.2}), "capital"),
    ((2, 3), dict(capital={"value": 0.1}), "capital"),
    ((2, 3), dict(activity={"trend": 0.5}), "activity"),
    ((2, 3), dict(capital={"value": [0.1], "trend": 0.2}), "capital"),
    ((2, 3), dict(capital={"value": 0.1, "vi": 0.2, "trend": 0.1}), "capital"),
    ((2, 3), dict(liquidity=0.0), "liquidity"),
    ((2, 3), dict(liquidity=-1.0), "liquidity"),
    ((2, 3), dict(liquidity=math.inf), "liquidity"),
    ((2, 3), dict(liquidity=math.nan), "liquidity"),
    ((2, 3), dict(value_noise=-0.1), "value_noise"),
    ((2, 3), dict(value_noise=math.inf), "value_noise"),
    ((2, 3), dict(price_noise=-0.1), "price_noise"),
    ((2, 3), dict(price_noise=math.nan), "price_noise"),
    ((-1, 3), {}, "value_investors"),
    ((2, -3), {}, "trend_followers"),
    ((2.5, 3), {}, "value_investors"),
    ((2, 3.0), {}, "trend_followers"),
    ((True, 3), {}, "value_investors"),
    ((2, 3), dict(rng="abc"), "rng"),
    ((2, 3), dict(rng=1.5), "rng"),
    ((2, 3), dict(rng=-1), "rng"),
    ((2, 3), dict(rng=np.random.RandomState(0)), "rng"),
    ((2, 3), dict(divergence_threshold=0.0), "divergence_threshold"),
    ((2, 3), dict(divergence_threshold=math.nan), "divergence_threshold"),
]


@pytest.mark.parametrize("args, kwargs, name", BAD_MODELS)
def test_bad_parameters_raise_naming_the_parameter(args, kwargs, name):
    with pytest.raises(ValueError, match="^" + name.replace("[", r"\[")) as info:
        FarmerModel(*args, **kwargs)
    # The message also shows what was given or expected, not just the name.
    assert len(str(info.value)) > len(name) + 10


@pytest.mark.parametrize("steps", [-1, 1.5, "10", None, True])
def test_bad_steps_raise(steps):
    model = small(1)
    with pytest.raises(ValueError, match="^steps"):
        model.run(steps)
    assert model.steps == 0


@pytest.mark.parametrize("engine", ["fast", None, "Agents", ""])
def test_unknown_engine_raises(engine):
    model = small(1)
    with pytest.raises(ValueError, match="^engine"):
        model.run(5, engine=engine)
    assert model.steps == 0


def test_run_zero_steps_does_nothing():
    model = small(1)
    state = model.rng.bit_generator.state
    model.run(0)
    assert model.steps == 0 and len(model.results()) == 0
    assert model.rng.bit_generator.state == state


# ---------------------------------------------------------------------------- heterogeneity
def test_per_kind_mapping_sets_each_kind():
    model = FarmerModel(3, 4, capital={"value": 0.1, "trend": 0.2},
                        activity={"vi": 0.5, "tf": [0.1, 0.2, 0.3, 0.4]}, rng=0)
    assert [t.capital for t in model.traders] == [0.1] * 3 + [0.2] * 4
    assert [t.activity for t in model.traders] == [0.5] * 3 + [0.1, 0.2, 0.3, 0.4]
    assert np.array_equal(model.population.capital, [0.1] * 3 + [0.2] * 4)
    assert np.array_equal(model.population.alpha, model.population.capital / 1.0)
    assert [type(t) for t in model.traders] == [ValueInvestor] * 3 + [TrendFollower] * 4


def test_per_agent_sequences():
    capital = [0.01, 0.02, 0.03, 0.04, 0.05]
    activity = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    model = FarmerModel(2, 3, capital=capital, activity=activity, lag=[7, 1, 3],
                        liquidity=2.0, rng=0)
    frame = model.trader_frame()
    assert frame["capital"].tolist() == capital
    assert frame["activity"].tolist() == activity.tolist()
    assert frame["lag"].tolist() == [0, 0, 7, 1, 3]
    assert frame["kind"].tolist() == ["value"] * 2 + ["trend"] * 3
    assert [t.index for t in model.traders] == list(range(5))
    assert np.array_equal(model.population.alpha, np.array(capital) / 2.0)
    assert model.population.max_lag == 7


def test_lag_range_is_drawn_from_the_generator():
    seed, n_trend = 31, 300
    model = FarmerModel(5, n_trend, lag=(3, 7), rng=seed)
    lags = np.array([t.lag for t in model.traders[5:]])
    assert lags.min() >= 3 and lags.max() <= 7
    assert set(lags.tolist()) == {3, 4, 5, 6, 7}  # both ends are included
    # The documented draw: Mesa's seed draw, then one integers(min, max + 1, size).
    g = replay_generator(seed)
    assert np.array_equal(lags, g.integers(3, 8, size=n_trend))
    assert model.rng.bit_generator.state == g.bit_generator.state
    again = FarmerModel(5, n_trend, lag=(3, 7), rng=seed)
    assert np.array_equal(again.population.lag, model.population.lag)
    other = FarmerModel(5, n_trend, lag=(3, 7), rng=seed + 1)
    assert not np.array_equal(other.population.lag, model.population.lag)
    assert set(FarmerModel(0, 20, lag=(4, 4), rng=1).population.lag.tolist()) == {4}


def test_mesa_agent_sets_select_traders():
    model = FarmerModel(10, 25, capital={"value": 0.1, "trend": [0.01 * i for i in range(25)]},
                        lag=(1, 20), rng=3)
    assert len(model.agents_by_type[TrendFollower]) == 25
    assert len(model.agents_by_type[ValueInvestor]) == 10
    assert MarketMaker not in model.agents_by_type  # model.market_maker, not in the agents
    assert len(model.agents) == 35
    slow = model.agents_by_type[TrendFollower].select(lambda a: a.lag > 10)
    assert len(slow) == int((model.population.lag[10:] > 10).sum())
    assert all(a.lag > 10 for a in slow)
    rich = model.agents_by_type[TrendFollower].select(lambda a: a.capital > 0.195)
    assert sorted(a.index for a in rich) == list(range(30, 35))


@pytest.mark.parametrize("engine", ENGINES)
def test_books_are_consistent_after_a_run(engine):
    model = FarmerModel(**heterogeneous_kwargs(seed=5, n_value=25, n_trend=35), rng=12,
                        record_active=True)
    model.run(1500, engine=engine)
    frame = model.results()
    activations = np.array([t.activations for t in model.traders])
    assert activations.sum() == (frame["active_value"] + frame["active_trend"]).sum()
    holdings = np.array([t.holdings for t in model.traders])
    inventory = model.market_maker.inventory
    assert inventory == pytest.approx(-holdings.sum(), abs=1e-12 * np.abs(holdings).sum())
    np.testing.assert_allclose(frame["net_order"].cumsum().to_numpy()[-1], -inventory,
                               rtol=1e-9)

    # Rebuild every trader's book from the recorded sets and series (docs/model.md, step 5).
    pop = model.population
    r0 = np.concatenate([[0.0], frame["ret"].to_numpy()])
    e0 = np.concatenate([[0.0], frame["eta"].to_numpy()])
    level = frame["price"].to_numpy()  # cash is booked in log units
    hold = np.zeros(pop.n)
    cash = np.zeros(pop.n)
    count = np.zeros(pop.n, dtype=np.int64)
    last = np.zeros(pop.n, dtype=np.int64)
    for n, active in enumerate(active_set_list(model)):  # the step n -> n+1
        vi = active < pop.n_value
        back = n - pop.lag[active]
        past = np.where(back >= 1, r0[np.maximum(back, 0)], 0.0)
        omega = np.where(vi, -pop.capital[active] * (r0[n] - e0[n]),
                         pop.capital[active] * (r0[n] - past))
        # Orders are summed one by one in the recorded order (the market maker's fixed
        # order), so the net order and the return are reproduced to the bit.
        net = 0.0
        for w in omega.tolist():
            net += w
        assert net == frame["net_order"].iat[n]
        assert net / pop.liquidity + frame["xi"].iat[n] == r0[n + 1]
        hold[active] += omega
        cash[active] -= omega * level[n]
        count[active] += 1
        last[active] = n + 1
    np.testing.assert_allclose(holdings, hold, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([t.cash for t in model.traders], cash, rtol=1e-12, atol=1e-15)
    assert np.array_equal(activations, count)
    assert [t.last_active_step for t in model.traders] == last.tolist()
    final = model.trader_frame()
    assert final["active"].tolist() == (last == model.steps).tolist()
    assert (final["order"][~final["active"]] == 0.0).all()


def test_parameter_changes_take_effect_between_steps():
    model = FarmerModel(5, 5, capital=0.1, activity=0.5, lag=2, rng=6)
    model.run(50, engine="agents")
    quiet = model.traders[0]
    quiet.activity = 0.0
    model.traders[7].capital = 0.3
    model.traders[8].lag = 9
    assert model.population.activity[0] == 0.0
    assert model.population.capital[7] == 0.3
    assert model.population.lag[8] == 9
    before = quiet.activations
    model.run(200, engine="agents")
    model.run(1000, engine="compiled")
    assert quiet.activations == before


# ---------------------------------------------------------------------------- divergence
def exploding(rng=7, **extra):
    # r_{n+1} = -3 r_n + 3 eta_n: the Kesten multiplier is 3, deterministic and explosive.
    return FarmerModel(2, 0, capital=1.5, activity=1.0, liquidity=1.0, value_noise=0.1,
                       rng=rng, **extra)


def first_divergence(seed, threshold, steps=1000):
    """The step at which ``exploding(seed)`` passes ``threshold``, by replaying the draws."""
    g = replay_generator(seed)
    r = eta = p = 0.0
    for n in range(1, steps + 1):
        net = -1.5 * (r - eta) + -1.5 * (r - eta)
        r = net / 1.0
        eta = 0.1 * g.standard_normal()
        p = p + r
        if not abs(r) <= threshold:
            return n, "ret", r
        if not abs(p) <= threshold:
            return n, "price", p
    raise AssertionError("no divergence")


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("threshold", [DEFAULT_DIVERGENCE_THRESHOLD, 1e6])
def test_divergence_stops_the_run_at_the_right_step(engine, threshold):
    step, quantity, value = first_divergence(7, threshold)
    model = exploding(divergence_threshold=threshold)
    with pytest.raises(MarketDivergence) as info:
        model.run(2000, engine=engine)
    err = info.value
    assert (err.step, err.quantity, err.threshold) == (step, quantity, threshold)
    assert err.value == pytest.approx(value, rel=1e-9)
    assert str(step) in str(err)
    assert model.steps == step
    frame = model.results()
    assert len(frame) == step and frame.index[-1] == step
    assert frame["ret"].iloc[-1] == err.value
    assert abs(frame["ret"].iloc[-2]) <= threshold
    assert model.diverged is err

    # The market stays dead: a further run or step raises the same divergence.
    for again in (lambda: model.run(10, engine=engine), model.step):
        with pytest.raises(MarketDivergence) as info2:
            again()
        assert info2.value.step == step
    assert len(model.results()) == step


def test_divergence_of_the_price_first():
    """A random-walk price passes a low threshold while each return stays below it."""
    seed, threshold = 3, 0.5
    model = FarmerModel(1, 0, capital=0.0, activity=1.0, value_noise=0.0, price_noise=0.1,
                        rng=seed, divergence_threshold=threshold)
    g = replay_generator(seed)
    p, expected = 0.0, None
    for n in range(1, 10_000):
        r = 0.0 / 1.0 + 0.1 * g.standard_normal()
        p += r
        assert abs(r) <= threshold  # true for this seed: the price passes first
        if abs(p) > threshold:
            expected = n
            break
    with pytest.raises(MarketDivergence) as info:
        model.run(10_000, engine="compiled")
    assert (info.value.step, info.value.quantity) == (expected, "price")
    assert info.value.value == model.results()["price"].iloc[-1]


def test_both_engines_diverge_identically():
    a, b = exploding(rng=11, record_active=True), exploding(rng=11, record_active=True)
    with pytest.raises(MarketDivergence) as ea:
        a.run(5000, engine="agents")
    with pytest.raises(MarketDivergence) as eb:
        b.run(5000, engine="compiled")
    assert (ea.value.step, ea.value.quantity, ea.value.value) == (
        eb.value.step, eb.value.quantity, eb.value.value)
    assert_same_run(a, b)


def test_overflow_is_caught_at_the_first_step_past_the_threshold():
    model = FarmerModel(2, 0, capital=1e308, activity=1.0, value_noise=0.1, rng=1)
    with pytest.raises(MarketDivergence) as info:
        model.run(100, engine="agents")
    # r_1 = 0; r_2 = 2e308 * eta_1 is finite but far past 1e100.
    assert (info.value.step, info.value.quantity) == (2, "ret")
    assert math.isfinite(info.value.value)


@pytest.mark.parametrize("engine", ENGINES)
def test_infinite_return_stops_the_run_even_without_a_threshold(engine):
    model = FarmerModel(2, 0, capital=1e308, activity=1.0, value_noise=0.1, rng=1,
                        divergence_threshold=math.inf)
    with pytest.raises(MarketDivergence) as info:
        model.run(100, engine=engine)
    # r_2 ~ 1.6e307 is finite; r_3 = -inf is the first value that is not.
    assert model.results()["ret"].iloc[2] == -math.inf
    assert (info.value.step, info.value.quantity) == (3, "ret")


# ---------------------------------------------------------------------------- collector
def test_datacollector_is_a_mesa_collector_holding_the_results():
    model = small(2)
    model.run(120, engine="agents")
    dc = model.datacollector
    assert isinstance(dc, mesa.DataCollector)
    assert_frames_identical(dc.get_model_vars_dataframe(), model.results())
    frame = model.results()
    assert list(frame.columns) == list(COLUMNS)
    assert frame.index.name == "step"
    assert frame.index.tolist() == list(range(1, 121))
    assert np.array_equal(frame["mispricing"], frame["price"] - frame["value"])
    np.testing.assert_allclose(frame["price"], frame["ret"].cumsum(), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(frame["value"], frame["eta"].cumsum(), rtol=1e-12, atol=1e-14)
    # results() is a copy: editing it does not touch the model.
    frame.loc[1, "price"] = 123.0
    assert model.results().loc[1, "price"] != 123.0


def test_long_compiled_run_stores_numpy_columns():
    model = FarmerModel(50, 50, capital=0.05, activity=0.05, lag=(1, 30), rng=4)
    model.run(300_000, engine="compiled")
    vars_ = model.datacollector.series
    for name, (dtype, _) in COLUMNS.items():
        assert isinstance(vars_[name], np.ndarray)
        assert vars_[name].dtype == dtype and vars_[name].shape == (300_000,)
    frame = model.results()
    assert not (frame.dtypes == object).any()
    assert frame.memory_usage(index=False).sum() == 10 * 8 * 300_000
    assert_frames_identical(model.datacollector.get_model_vars_dataframe(), frame)


def test_active_sets_need_record_active():
    with pytest.raises(ValueError, match="record_active"):
        small(1).active_sets()
    model = small(1, record_active=True)
    model.run(5, engine="agents")
    sets = model.active_sets()
    with pytest.raises(IndexError):
        sets[0]
    with pytest.raises(IndexError):
        sets[6]


def test_model_repr_names_the_population():
    model = small(1)
    model.run(3, engine="agents")
    text = repr(model)
    assert text.startswith("FarmerModel(steps=3") and "value_investors=30" in text
    assert isinstance(model.results(), pd.DataFrame)


@pytest.mark.parametrize("kw, name", [
    (dict(lag=0), "lag"),
    (dict(lag=(5, 2)), "lag"),
    (dict(lag=1.5), "lag"),
    (dict(capital={"value": 0.1, "trend": -1.0}), "capital"),
    (dict(activity={"value": 0.1, "trend": 2.0}), "activity"),
])
def test_bad_values_for_an_absent_kind_still_raise(kw, name):
    # No trend followers: their parameters are still checked, never silently ignored.
    with pytest.raises(ValueError, match=name):
        FarmerModel(3, 0, rng=1, **kw)


def test_noise_and_liquidity_are_validated_after_construction():
    model = FarmerModel(3, 2, rng=1)
    with pytest.raises(ValueError, match="value_noise"):
        model.value_noise = -0.1
    with pytest.raises(ValueError, match="liquidity"):
        model.market_maker.liquidity = 0.0
    with pytest.raises(ValueError, match="price_noise"):
        model.market_maker.price_noise = float("nan")
    model.market_maker.liquidity = 2.0
    assert model.population.liquidity == 2.0


# ---------------------------------------------------------------------------- Mesa's tools
#: A small market whose critical capital is about 0.49 (critical_capital(20, 20, 0.1, (1, 10),
#: steps=10**5, rng=1) = 0.494 +- 0.001); a low divergence threshold makes the markets past it
#: stop within 110 steps (measured for seeds 0..2 at capital 0.8, 1.5).
CROSSING = dict(value_investors=20, trend_followers=20, activity=0.1, lag=(1, 10),
                divergence_threshold=1e6)
CAPITALS = [0.1, 0.3, 0.8, 1.5]


def grid(**values):
    """batch_run parameters: Mesa iterates every value, so a lag range is a list of one."""
    return dict(CROSSING, lag=[CROSSING["lag"]], **values)


# Mesa's batch_run differs between releases in two ways this package cannot change
# (docs/getting-started.md, "With Mesa's batch_run"): from Mesa 3.4 it takes the seeds itself
# (batch_run(..., rng=seeds)) and sets every run's rng over the grid's; up to Mesa 3.4 it
# runs max_steps + 1 steps and reports the one before the last it ran, from 3.5 max_steps
# steps and the steps it finds recorded.
BATCH_RUN_TAKES_SEEDS = "rng" in inspect.signature(mesa.batch_run).parameters
MESA = tuple(int(part) for part in mesa.__version__.split(".")[:2])
RUNS_ONE_STEP_MORE = MESA < (3, 5)


def seeded(params, seeds):
    """batch_run's grid and keywords that run ``seeds``, the way this Mesa takes them."""
    if BATCH_RUN_TAKES_SEEDS:
        return params, {"rng": seeds}
    return dict(params, rng=seeds), {}


def steps_run(max_steps):
    """How many steps batch_run runs a market that does not diverge."""
    return max_steps + 1 if RUNS_ONE_STEP_MORE else max_steps


def rebuilt(row, keys):
    """The model of one batch_run row, built again from the row's own parameters and seed."""
    kwargs = {k: row[k] for k in keys}
    kwargs["rng"] = row["seed"]
    return FarmerModel(**kwargs)


def test_batch_run_over_the_critical_point_keeps_every_run_and_says_which_diverged():
    params, seeds = seeded(grid(capital=CAPITALS), [0, 1])
    rows = mesa.batch_run(FarmerModel, params, max_steps=300, data_collection_period=-1,
                          display_progress=False, **seeds)
    frame = pd.DataFrame(rows)
    assert len(frame) == len(CAPITALS) * 2  # one row per run: none lost
    assert set(frame["seed"]) == {0, 1}
    below, above = frame[frame["capital"] < 0.49], frame[frame["capital"] > 0.49]
    assert not below["diverged"].any() and below["divergence_step"].isna().all()
    assert above["diverged"].all() and (above["divergence_step"] < 300).all()
    # A kept run's row is the last step Mesa reports: up to Mesa 3.4 the step before the
    # divergence, or the last but one of its max_steps + 1 steps; from 3.5 the divergence
    # step, or the last of its max_steps. Its numbers are those of the same model run alone.
    for _, row in frame.iterrows():
        model = rebuilt(row, list(CROSSING) + ["capital"])
        if row["diverged"]:
            with pytest.raises(MarketDivergence) as info:
                model.run(steps_run(300))
            step = info.value.step
            assert step == row["divergence_step"]
            assert row["Step"] == (step - 1 if RUNS_ONE_STEP_MORE else step)
        else:
            model.run(steps_run(300))
            assert row["Step"] == 300
        assert row["price"] == model.results().loc[row["Step"], "price"]
        assert row["active_trend"] == model.results().loc[row["Step"], "active_trend"]


def test_batch_run_step_labels_agree_with_results_and_step_zero_is_the_initial_state():
    params, seeds = seeded(grid(capital=0.3), 5)
    rows = mesa.batch_run(FarmerModel, params, max_steps=40, data_collection_period=10,
                          display_progress=False, **seeds)
    model = FarmerModel(**CROSSING, capital=0.3, rng=5)
    model.run(41)
    results = model.results()
    assert [r["Step"] for r in rows] == [0, 10, 20, 30, 40]
    assert rows[0]["price"] == rows[0]["ret"] == 0.0 and rows[0]["active_value"] == 0
    for row in rows[1:]:
        for name in COLUMNS:
            assert row[name] == results.loc[row["Step"], name]
    # A period that does not divide the steps: up to Mesa 3.4 the step before the last run is
    # added (40 of 41), from 3.5 only the multiples of 7 of the 40 steps are reported.
    rows = mesa.batch_run(FarmerModel, params, max_steps=40, data_collection_period=7,
                          display_progress=False, **seeds)
    steps = [0, 7, 14, 21, 28, 35] + ([40] if RUNS_ONE_STEP_MORE else [])
    assert [r["Step"] for r in rows] == steps
    assert [r["price"] for r in rows[1:]] == results.loc[steps[1:], "price"].tolist()
    # model_vars, Mesa's view: entry s is the state after step s, entry 0 the initial state.
    vars_ = model.datacollector.model_vars
    assert len(vars_["price"]) == 42 and vars_["price"][0] == 0.0
    assert vars_["price"][41] == vars_["price"][-1] == results["price"].iloc[-1]
    np.testing.assert_array_equal(np.asarray(vars_["ret"])[1:], results["ret"].to_numpy())
    assert vars_["seed"][17] == 5 and vars_["diverged"][0] is False
    assert vars_["divergence_step"][41] is None
    with pytest.raises(IndexError):
        vars_["price"][42]
    # The steps batch_run (from Mesa 3.4.1) finds recorded are those of model_vars.
    assert model.datacollector._collection_steps == range(42)


def test_a_run_without_a_seed_reports_the_seed_that_repeats_it():
    params, seeds = seeded(grid(capital=0.3), [None, None])
    rows = mesa.batch_run(FarmerModel, params, max_steps=50, display_progress=False, **seeds)
    seeds = [r["seed"] for r in rows]
    assert all(isinstance(s, int) for s in seeds) and seeds[0] != seeds[1]
    for row in rows:
        model = FarmerModel(**CROSSING, capital=0.3, rng=row["seed"])
        model.run(steps_run(50))
        assert row["Step"] == 50
        assert model.results().loc[50, "price"] == row["price"]
    # A Generator has no seed to report.
    model = FarmerModel(2, 0, rng=np.random.default_rng(1))
    assert model.seed is None and model.datacollector.model_vars["seed"][0] is None


def test_seeds_go_in_the_grid_on_mesa_3_3_and_to_batch_run_itself_from_3_4():
    rows = mesa.batch_run(FarmerModel, grid(capital=0.3, rng=[7, 8]), max_steps=20,
                          display_progress=False)
    ran = sorted(r["seed"] for r in rows)
    if BATCH_RUN_TAKES_SEEDS:
        # Mesa sets every run's rng itself, None (a fresh seed) here: the grid's are not run,
        # and the rows say which were.
        assert len(set(ran)) == 2 and not set(ran) & {7, 8}
        given = mesa.batch_run(FarmerModel, grid(capital=0.3), rng=[7, 8], max_steps=20,
                               display_progress=False)
        assert sorted(r["seed"] for r in given) == [7, 8]
    else:
        assert ran == [7, 8]
        with pytest.raises(TypeError):
            mesa.batch_run(FarmerModel, grid(capital=0.3), rng=[7, 8], max_steps=20,
                           display_progress=False)
    for row in rows:
        model = FarmerModel(**CROSSING, capital=0.3, rng=row["seed"])
        model.run(steps_run(20))
        assert model.results().loc[row["Step"], "price"] == row["price"]


def test_batch_run_collects_agent_reporters_given_to_the_constructor():
    reporters = {"holdings": "holdings", "kind": "kind"}
    params, seeds = seeded(grid(capital=0.3, agent_reporters=[reporters], agent_every=25), 2)
    rows = mesa.batch_run(FarmerModel, params, max_steps=50, data_collection_period=25,
                          display_progress=False, **seeds)
    frame = pd.DataFrame(rows)
    # Step 0 has no agent records (one model row), steps 25 and 50 one row per trader.
    assert frame.groupby("Step").size().to_dict() == {0: 1, 25: 40, 50: 40}
    model = FarmerModel(**CROSSING, capital=0.3, rng=2, agent_reporters=reporters,
                        agent_every=25)
    model.run(51)
    assert model.last_engine == "compiled"
    agents = model.datacollector.get_agent_vars_dataframe()
    assert sorted(set(agents.index.get_level_values("Step"))) == [25, 50]
    last = frame[frame["Step"] == 50].set_index("AgentID")
    np.testing.assert_array_equal(last["holdings"].to_numpy(),
                                  agents.xs(50, level="Step")["holdings"].to_numpy())
    assert set(last["kind"]) == {"value", "trend"}


def test_step_stops_a_diverging_market_the_mesa_way_and_run_raises():
    model = FarmerModel(**CROSSING, capital=1.5, rng=0)
    while model.running:
        model.step()  # never raises: Mesa's loop
    step = model.divergence_step
    assert isinstance(model.diverged, MarketDivergence) and step == model.steps
    assert len(model.results()) == step
    with pytest.raises(MarketDivergence) as info:
        model.step()  # a dead market does not step again
    assert info.value.step == step
    again = FarmerModel(**CROSSING, capital=1.5, rng=0)
    with pytest.raises(MarketDivergence) as info:
        again.run(1000)  # run() raises, as the README says
    assert info.value.step == step and again.running is False


@pytest.mark.parametrize("n", [20, 2000])
def test_step_is_run_of_one_step_on_the_engine_auto_picks(n):
    # One step costs the agent engine (one compiled call for the orders) less than a call of
    # the compiled engine, whatever the size (AUTO_STEP_COST < AUTO_CALL_COST); three steps
    # are the compiled engine's.
    kwargs = dict(CROSSING, value_investors=n, trend_followers=n, capital=0.003, activity=1.0)
    a, b = FarmerModel(**kwargs, rng=3), FarmerModel(**kwargs, rng=3)
    for _ in range(30):
        a.step()
    b.run(30, engine="compiled")
    assert a.last_engine == "agents" == a.resolve_engine(1) == a.resolve_engine(2)
    assert a.resolve_engine(3) == "compiled"
    assert_same_run(a, b)


# ---------------------------------------------------------------------------- defaults, engines
def test_the_default_market_runs():
    # FarmerModel(100, 100) with the defaults is the paper's market at small N: lambda_1 is
    # negative (-0.041 measured with 10**6 steps; here the bound is 10 standard errors) and a
    # run of 10**5 steps stays finite.
    from market.lyapunov import largest_lyapunov

    model = FarmerModel(100, 100, rng=0)
    pop = model.population
    assert (pop.capital == 0.08).all() and (pop.activity == 0.01).all()
    assert pop.lag[100:].min() >= 1 and pop.lag.max() <= 100 and len(set(pop.lag[100:])) > 50
    lam = largest_lyapunov(model, 10**5, rng=1)
    assert lam.exponent + 10 * lam.stderr < 0
    model.run(10**5)
    assert model.running and np.isfinite(model.results()["price"]).all()


def test_an_empty_market_is_accepted_and_traders_join_later():
    model = FarmerModel()
    assert model.trader_book.n == 0 and len(model.agents) == 0
    model.run(5)
    assert (model.results()["price"] == 0.0).all()
    from agents import Contrarian

    Contrarian(model, capital=0.1, activity=1.0, lag=2)
    model.run(10)
    assert model.steps == 15 and model.results()["active_other"].iloc[-1] == 1
    assert model.population.kinds.tolist() == ["contrarian"]


def test_resolve_engine_is_the_one_rule():
    from agents import Trader

    model = FarmerModel(5, 5, rng=1)
    assert model.resolve_engine() == "compiled" == model.resolve_engine(1, "compiled")
    assert model.resolve_engine(engine="agents") == "agents"
    assert model.resolve_engine(10**6, engine="python") == "python"
    # below AUTO_CALL_COST / AUTO_STEP_COST = 75 / 30 = 2.5 steps the agents are faster.
    assert model.resolve_engine(2) == "agents"
    assert model.resolve_engine(3) == "compiled"
    model.run(3)
    assert model.last_engine == "compiled"
    model.run(2)
    assert model.last_engine == "agents"
    with pytest.raises(ValueError, match=r"^engine: expected one of \('auto', 'agents', "):
        model.resolve_engine(engine="fast")

    class Python(Trader):
        def order_rule(self, state):
            return 0.0

    Python(model, 0.1, 0.5)
    assert model.resolve_engine() == "agents"
    with pytest.raises(ValueError, match="^engine: 'compiled' cannot run this model: .*Python"):
        model.resolve_engine(engine="compiled")


def test_money_stays_finite_where_a_price_level_would_overflow():
    """Cash and P&L are in log units (docs/model.md, section 7): finite in an ordinary run.

    The paper's critical population with this seed reaches log prices past 709, where the
    price level exp(p) overflows a float64 (cash in price units was NaN for every trader).
    """
    model = FarmerModel(5000, 5000, capital=0.08, activity=0.01, lag=(1, 100), rng=1)
    model.run(10**6, engine="compiled", progress=False)
    assert np.abs(model.results()["price"].to_numpy()).max() > 709
    frame = model.trader_frame()
    numbers = frame.select_dtypes("number")
    assert np.isfinite(numbers.to_numpy(dtype=float)).all()
    assert np.isfinite(model.maker_pnl)
    total = frame["pnl"].sum() + model.maker_pnl
    assert abs(total) <= 1e-9 * (np.abs(frame["holdings"] * model.price).sum() + 1.0)
