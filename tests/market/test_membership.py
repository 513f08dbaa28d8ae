"""Mesa's agent set is the market: traders join and leave between steps, on both engines.

``market.model`` documents the rules: every trader owns a row of the trader book, rows in
creation order; a trader created at any time trades from the next step; a removed one never
trades again and keeps its booked state; both engines sum the orders in the sampler's order
over rows, so they agree to the bit across joins and leaves.
"""

import functools
import gc
import itertools
import signal
import subprocess
import sys
import weakref
from pathlib import Path

import mesa
import numpy as np
import pandas as pd
import pytest

from agents import Contrarian, LinearTrader, MarketMaker, Trader, TrendFollower, ValueInvestor
from agents.traders import _ModelIdCounters, _release_models_held_by_mesa
from market import FarmerModel, MarketDivergence
from market import model as model_module

from ._util import assert_same_run

ROOT = Path(__file__).resolve().parents[2]
ENGINES = ["python", "agents", "compiled"]


def base(seed=4, **extra):
    kwargs = dict(capital=0.05, activity=0.2, lag=(1, 8), price_noise=0.01, rng=seed,
                  record_active=True)
    kwargs.update(extra)
    return FarmerModel(20, 20, **kwargs)


# ---------------------------------------------------------------------------- joining
@pytest.mark.parametrize("engine", ENGINES)
def test_a_trader_created_after_100_steps_trades_from_step_101(engine):
    model = base()
    model.run(100, engine=engine)
    late = ValueInvestor(model, capital=0.05, activity=1.0)
    assert late in model.agents
    assert late.index == 40  # rows in creation order
    assert late.activations == 0
    model.run(50, engine=engine)
    assert late.activations == 50
    assert late.last_active_step == 150
    sets = model.active_sets()
    assert all(late.index not in sets[n] for n in range(1, 101))
    assert all(late.index in sets[n] for n in range(101, 151))
    assert late.active and late.order == late.last_order


@pytest.mark.parametrize("engine", ENGINES)
def test_a_removed_trader_stops_trading_and_keeps_its_book(engine):
    model = base(activity=1.0)
    model.run(30, engine=engine)
    leaver = model.agents_by_type[TrendFollower].select(lambda a: a.index == 25)[0]
    booked = (leaver.holdings, leaver.cash, leaver.activations, leaver.last_active_step)
    assert booked[2] == 30
    leaver.remove()
    leaver.remove()  # idempotent
    assert leaver.removed and leaver not in model.agents
    assert leaver not in model.agents_by_type[TrendFollower]
    model.run(40, engine=engine)
    assert (leaver.holdings, leaver.cash, leaver.activations, leaver.last_active_step) == booked
    assert all(25 not in model.active_sets()[n] for n in range(31, 71))
    assert 25 not in model.trader_frame().index
    assert model.trader_frame(removed=True).loc[25, "removed"]
    assert model.population.n == 39
    assert len(model.traders) == 39


def churn(model, engine):
    """Runs with joins and leaves of several kinds between them."""
    model.run(60, engine=engine)
    TrendFollower(model, 0.04, 0.5, 3)
    Contrarian(model, 0.02, 0.3, 5)
    for t in list(model.agents_by_type[ValueInvestor])[:5]:
        t.remove()
    model.run(1200, engine=engine)
    ValueInvestor.create_many(model, 10, capital=0.03, activity=np.linspace(0.05, 0.9, 10))
    model.agents_by_type[Contrarian][0].remove()
    for _ in range(3):
        model.step()
    model.agents_by_type[TrendFollower].select(lambda a: a.lag > 4).do("remove")
    model.run(1300, engine=engine)


def test_both_engines_equal_to_the_bit_across_joins_and_leaves():
    a, b = base(seed=21), base(seed=21)
    churn(a, "agents")
    churn(b, "compiled")
    assert a.steps == b.steps == 2563
    assert_same_run(a, b)
    frame = a.trader_frame(removed=True)
    slow_trend = int(((frame["kind"] == "trend") & (frame["lag"] > 4)).sum())
    assert frame["removed"].sum() == 5 + 1 + slow_trend
    assert np.abs(a.results()["ret"].to_numpy()).max() > 0


def test_joins_and_leaves_change_the_run():
    """The equality above has power: a market without the churn differs."""
    a, b = base(seed=21), base(seed=21)
    churn(a, "agents")
    b.run(2563, engine="agents")
    assert not np.array_equal(a.results()["ret"], b.results()["ret"])


@pytest.mark.parametrize("engine", ENGINES)
def test_a_market_whose_last_trader_left_still_steps(engine):
    model = base(price_noise=0.0)
    model.run(20, engine=engine)
    for trader in list(model.traders):
        trader.remove()
    assert len(model.agents) == 0 and isinstance(model.market_maker, MarketMaker)
    price = model.price
    model.run(1500, engine=engine)
    frame = model.results().iloc[20:]
    assert (frame["price"] == price).all() and (frame["ret"] == 0.0).all()
    assert frame["value"].std() > 0.1  # the fundamental keeps moving
    assert (frame["active_value"] + frame["active_trend"] == 0).all()


def test_bulk_creation_equals_one_by_one():
    a, b = FarmerModel(3, 0, rng=1), FarmerModel(3, 0, rng=1)
    made = TrendFollower.create_many(a, 4, capital=[0.1, 0.2, 0.3, 0.4], activity=0.5,
                                     lag=[1, 2, 3, 4])
    one = [TrendFollower(b, c, 0.5, lag) for c, lag in zip([0.1, 0.2, 0.3, 0.4], [1, 2, 3, 4])]
    assert [t.unique_id for t in made] == [t.unique_id for t in one]
    assert np.array_equal(a.trader_book.records, b.trader_book.records)
    assert len(a.agents_by_type[TrendFollower]) == 4
    assert set(a.agents) >= set(made)
    made[1].remove()
    assert len(a.agents_by_type[TrendFollower]) == 3 and made[1] not in a.agents


@pytest.mark.parametrize("bad, name", [
    (dict(capital=[0.1, -1.0]), "capital"),
    (dict(activity=[0.1, 2.0]), "activity"),
    (dict(lag=[1, 0]), "lag"),
    (dict(lag=[1, 1.5]), "lag"),
    (dict(capital=[0.1]), "capital"),
])
def test_bulk_creation_validates_and_creates_nothing_on_error(bad, name):
    model = FarmerModel(2, 0, rng=1)
    kwargs = dict(capital=0.1, activity=0.5, lag=2)
    kwargs.update(bad)
    rows = model.trader_book.n
    with pytest.raises(ValueError, match="^" + name):
        TrendFollower.create_many(model, 2, **kwargs)
    assert model.trader_book.n == rows and len(model.agents) == 2


def test_mesa_agentset_operations_work_on_traders():
    model = FarmerModel(10, 12, capital=0.1, activity=0.3, lag=(1, 20), rng=3)
    groups = model.agents.groupby("kind")
    assert {k: len(v) for k, v in groups} == {"value": 10, "trend": 12}
    model.agents_by_type[ValueInvestor].do(lambda a: setattr(a, "capital", 0.2))
    assert (model.trader_frame()["capital"].to_numpy()[:10] == 0.2).all()
    slow = model.agents.select(lambda a: getattr(a, "lag", 0) > 10, agent_type=TrendFollower)
    assert len(slow) == int((model.population.lag > 10).sum())
    assert sorted(model.agents_by_type[TrendFollower].get("index")) == list(range(10, 22))


# ---------------------------------------------------------------------------- strategies
class HalfChartist(LinearTrader):
    """A strategy declared here: omega = c (0.5 r_n + 0.25 eta_n - 0.75 r_{n-theta})."""

    kind = "half-chartist"
    coefficients = (0.5, 0.25, -0.75)


class Fundamentalist(LinearTrader):
    """A lag-free one: omega = c (-0.3 r_n + 0.6 eta_n)."""

    kind = "fundamentalist"
    coefficients = (-0.3, 0.6, 0.0)


def strategy_market(cls, seed=5):
    model = FarmerModel(1, 0, capital=0.0, activity=0.0, price_noise=0.01, rng=seed,
                        record_active=True)
    g = np.random.default_rng(seed)
    n = 60
    lag = g.integers(1, 15, n) if cls.has_lag() else None
    cls.create_many(model, n, capital=g.uniform(0, 0.03, n), activity=g.uniform(0.05, 0.6, n),
                    lag=lag)
    return model


@pytest.mark.parametrize("cls", [ValueInvestor, TrendFollower, Contrarian, HalfChartist,
                                 Fundamentalist])
def test_each_linear_strategy_equal_to_the_bit_between_engines(cls):
    a, b = strategy_market(cls), strategy_market(cls)
    a.run(3000, engine="agents")
    b.run(3000, engine="compiled")
    assert_same_run(a, b)
    frame = a.results()
    assert np.abs(frame["net_order"].to_numpy()).max() > 0
    value = frame["active_value"].sum()
    assert value == (frame["active_value"] + frame["active_trend"]).sum() * (cls is ValueInvestor)


@pytest.mark.parametrize("cls", [ValueInvestor, TrendFollower, Contrarian, HalfChartist])
def test_linear_rule_is_the_documented_combination(cls):
    model = strategy_market(cls)
    model.run(400, engine="compiled")
    frame = model.results()
    r0 = np.concatenate([[0.0], frame["ret"].to_numpy()])
    e0 = np.concatenate([[0.0], frame["eta"].to_numpy()])
    a_r, a_eta, a_lag = cls.coefficients
    for trader in model.agents_by_type[cls]:
        if trader.last_active_step < 2:
            continue
        n = trader.last_active_step - 1  # it ordered for the step n -> n+1
        past = 0.0
        if a_lag:
            back = n - trader.lag
            past = r0[back] if back >= 1 else 0.0
        expected = trader.capital * (a_r * r0[n] + a_eta * e0[n] + a_lag * past)
        assert trader.last_order == pytest.approx(expected, rel=1e-12, abs=1e-300)


def test_named_strategies_have_their_coefficients():
    assert ValueInvestor.coefficients == (-1.0, 1.0, 0.0)
    assert TrendFollower.coefficients == (1.0, 0.0, -1.0)
    assert Contrarian.coefficients == (-1.0, 0.0, 1.0)


@pytest.mark.parametrize("coefficients", [(1.0, 2.0), (1.0, float("nan"), 0.0), "abc",
                                          (1.0, True, 0.0)])
def test_bad_coefficients_are_refused_when_the_class_is_declared(coefficients):
    with pytest.raises(ValueError, match="^coefficients"):
        type("Bad", (LinearTrader,), {"coefficients": coefficients})


def test_lag_is_required_exactly_when_the_strategy_uses_it():
    model = FarmerModel(1, 0, rng=1)
    with pytest.raises(ValueError, match="^lag"):
        Contrarian(model, 0.1, 0.5)
    with pytest.raises(ValueError, match="^lag"):
        Fundamentalist(model, 0.1, 0.5, 3)
    assert not hasattr(Fundamentalist(model, 0.1, 0.5), "lag")


class Doubler(TrendFollower):
    """A linear class with its own Python rule: the compiled engine must not run it."""

    kind = "doubler"

    def order_rule(self, state):
        return 2.0 * super().order_rule(state)


class Sign(Trader):
    """Python-only: omega = -c sign(r_n)."""

    kind = "sign"

    def order_rule(self, state):
        return -self.capital * float(np.sign(state.ret))


@pytest.mark.parametrize("cls, args", [(Doubler, (0.02, 0.5, 2)), (Sign, (0.001, 0.5))])
def test_python_only_traders_run_on_agents_and_are_refused_by_compiled(cls, args):
    model = base()
    model.run(10, engine="compiled")
    joined = cls(model, *args)
    with pytest.raises(ValueError, match=f"^engine.*{cls.__name__}"):
        model.run(10, engine="compiled")
    assert model.steps == 10
    model.run(1000, engine="auto")  # falls back to the agents
    assert model.last_engine == "agents" and joined.activations > 0
    joined.remove()
    model.run(10, engine="compiled")  # gone: the compiled engine may run the market again
    assert model.steps == 1020
    model.run(4, engine="auto")  # 4 * (25 + 8 expected active) >= 100: worth compiling
    assert model.last_engine == "compiled"


def test_python_rule_is_what_moved_the_price():
    model = FarmerModel(1, 0, capital=0.0, activity=0.0, price_noise=0.01, rng=2,
                        record_active=True)
    Sign.create_many(model, 30, capital=0.001, activity=0.4)
    model.run(300, engine="agents")
    frame = model.results()
    r0 = np.concatenate([[0.0], frame["ret"].to_numpy()])
    sets = model.active_sets()
    for n in range(300):
        expected = len(sets[n + 1]) * (-0.001 * np.sign(r0[n]))
        assert frame["net_order"].iat[n] == pytest.approx(expected, rel=1e-12, abs=1e-15)


# ---------------------------------------------------------------------------- the book
@pytest.mark.parametrize("name, bad", [
    ("capital", -1.0), ("capital", float("nan")), ("activity", 1.5), ("activity", "0.5"),
    ("lag", 0), ("lag", 2.5), ("holdings", float("inf")), ("holdings", "1"),
    ("cash", None), ("last_order", float("nan")), ("activations", -1), ("activations", 1.5),
    ("last_active_step", -2), ("last_active_step", True),
])
def test_bad_values_through_properties_raise_and_leave_the_book_unchanged(name, bad):
    model = base()
    model.run(20, engine="agents")
    trader = model.agents_by_type[TrendFollower][3]
    book = model.trader_book
    rec, activity, version = book.records.copy(), book.activity.copy(), book.version
    with pytest.raises(ValueError, match=f"^{name}"):
        setattr(trader, name, bad)
    assert np.array_equal(book.records, rec, equal_nan=True)
    assert np.array_equal(book.activity, activity)
    assert book.version == version


def test_good_values_through_properties_write_their_own_row():
    model = base()
    trader = model.agents_by_type[TrendFollower][3]
    book = model.trader_book
    before = book.records.copy()
    trader.capital, trader.lag, trader.holdings = 0.25, 7, -3.0
    trader.activity = 0.75
    after = book.records
    changed = np.argwhere(after != before)
    assert {tuple(x) for x in changed} == {(trader.index, 0), (trader.index, 1),
                                           (trader.index, 3)}
    assert book.activity[trader.index] == 0.75
    assert (trader.capital, trader.lag, trader.holdings) == (0.25, 7, -3.0)


# ---------------------------------------------------------------------------- reporters
@pytest.mark.parametrize("engine", ENGINES)
def test_agent_reporters_collect_each_step_on_both_engines(engine):
    model = FarmerModel(3, 2, capital=0.1, activity=1.0, lag=1, rng=3)
    model.collect_agents({"holdings": "holdings", "twice": lambda a: 2 * a.cash})
    model.run(5, engine="auto")
    assert model.last_engine == "compiled"  # agent reporters do not force the agents
    late = ValueInvestor(model, 0.1, 1.0)
    model.run(2, engine=engine)
    frame = model.datacollector.get_agent_vars_dataframe()
    assert list(frame.columns) == ["holdings", "twice"]
    assert frame.index.names == ["Step", "AgentID"]
    assert len(frame) == 5 * 5 + 2 * 6  # traders only, not the market maker
    last = frame.xs(7, level="Step")
    assert last.loc[late.unique_id, "holdings"] == late.holdings
    assert last.loc[late.unique_id, "twice"] == 2 * late.cash
    model.run(10, engine="compiled")
    assert frame.index.get_level_values("Step").max() < model.steps
    assert model.datacollector.get_agent_vars_dataframe().index[-1][0] == model.steps


@pytest.mark.parametrize("bad", [["holdings"], {"x": 3}, "holdings"])
def test_bad_agent_reporters_are_refused(bad):
    with pytest.raises(ValueError, match="^agent_reporters"):
        FarmerModel(2, 0, rng=1).collect_agents(bad)


# ---------------------------------------------------------------------------- run limits
def test_a_run_too_long_for_memory_is_refused_naming_steps():
    model = base()
    with pytest.raises(ValueError, match=r"^steps.*GiB") as info:
        model.run(10**13)
    assert "10000000000000" in str(info.value)
    assert model.steps == 0 and len(model.results()) == 0


def test_progress_bar_names_the_engine(capsys):
    model = base()
    model.run(5, progress=True)
    assert "[compiled]" in capsys.readouterr().err
    model.run(5, progress=True, engine="agents")
    assert "[agents]" in capsys.readouterr().err


def one_step_chunks(monkeypatch):
    """Make every compiled chunk one step long (chunks are sized by wall time)."""
    monkeypatch.setattr(model_module, "CHUNK_SECONDS", 1e-12)


@pytest.mark.parametrize("how", ["exception", "signal"])
def test_interrupting_a_compiled_run_leaves_a_consistent_model(monkeypatch, how):
    from market import kernels

    one_step_chunks(monkeypatch)
    original = kernels.run_market
    calls = []

    def interrupted(*args):
        status = original(*args)
        calls.append(status)
        if len(calls) == 7:
            # As if SIGINT arrived during the kernel: Python acts on it once the kernel returns.
            if how == "signal":
                signal.raise_signal(signal.SIGINT)
            else:
                raise KeyboardInterrupt
        return status

    monkeypatch.setattr(kernels, "run_market", interrupted)
    model, reference = base(seed=8), base(seed=8)
    with pytest.raises(KeyboardInterrupt):
        model.run(50, engine="compiled")
    assert model.steps == 7 == len(model.results()) == len(model.active_sets())
    frame = model.trader_frame()
    counts = model.results()[["active_value", "active_trend"]].to_numpy().sum()
    assert frame["activations"].sum() == counts
    assert model.price == model.results()["price"].iat[-1]
    monkeypatch.setattr(kernels, "run_market", original)
    model.run(43, engine="compiled")  # carries on as if nothing had happened
    reference.run(50, engine="agents")
    assert_same_run(model, reference)


def test_divergence_still_stops_compiled_runs_in_chunks(monkeypatch):
    one_step_chunks(monkeypatch)
    model = FarmerModel(2, 0, capital=1.5, activity=1.0, value_noise=0.1, rng=7)
    with pytest.raises(MarketDivergence) as info:
        model.run(2000, engine="compiled")
    assert model.steps == info.value.step == len(model.results())


def test_a_model_survives_pickling_and_deep_copies():
    import copy
    import pickle

    model = base(seed=2)
    model.run(20, engine="agents")
    twins = [copy.deepcopy(model), pickle.loads(pickle.dumps(model))]
    for m in [model, *twins]:
        Contrarian(m, 0.02, 0.5, 2)
        m.run(1500, engine="compiled")
    for twin in twins:
        assert twin.traders[0].model is twin
        assert twin.trader_book.rec is not model.trader_book.rec
        assert_same_run(model, twin, check_unique_id=False)


# ---------------------------------------------------------------------------- reporters: period, subset
#: Every attribute agent reporters read vectorised, each beside the same attribute read one
#: trader at a time (a function is never vectorised), plus one that is never vectorised.
VECTOR_AND_PER_AGENT = {
    **{name: name for name in ("unique_id", "kind", "capital", "activity", "holdings", "cash",
                               "pnl", "activations", "active", "order")},
    **{f"{name}_each": (lambda a, n=name: getattr(a, n))
       for name in ("unique_id", "kind", "capital", "activity", "holdings", "cash", "pnl",
                    "activations", "active", "order")},
    "lag": "lag",
}


def reported(model):
    frame = model.datacollector.get_agent_vars_dataframe()
    return frame


@pytest.mark.parametrize("select", [None, "function", "rows"])
def test_agent_reporters_with_a_period_and_a_subset_are_the_same_on_both_engines(select):
    picks = {None: None, "function": lambda a: a.index % 3 == 0,
             "rows": [0, 3, 6, 21, 30, 39, 5000]}[select]
    runs = {}
    for engine in ENGINES:
        model = base(seed=6)
        model.collect_agents(VECTOR_AND_PER_AGENT, every=7, select=picks)
        model.run(30, engine=engine)
        model.traders[1].remove()  # row 1 leaves; row 3 (if picked) stays
        model.traders[2].remove()
        model.run(25, engine=engine)
        assert model.last_engine == engine
        runs[engine] = model
    a, *others = (reported(runs[e]) for e in ENGINES)
    for b in others:
        pd.testing.assert_frame_equal(a, b)
    first, *rest = runs.values()
    for other in rest:
        assert_same_run(first, other)
    steps = sorted(set(a.index.get_level_values("Step")))
    assert steps == list(range(7, 56, 7))
    rows = {None: set(range(40)), "function": set(range(0, 40, 3)),
            "rows": {0, 3, 6, 21, 30, 39}}[select]
    model = runs["agents"]
    uid_of = model.trader_frame(removed=True)["unique_id"].to_dict()
    for step in steps:
        at = a.xs(step, level="Step")
        gone = {1, 3} if step > 30 else set()  # rows 1 and 3 were the traders[1], [2] above
        assert set(at.index) == {uid_of[r] for r in rows - gone}
    # Vectorised attributes equal the attributes read from each trader, value and type.
    for name in ("unique_id", "kind", "capital", "activity", "holdings", "cash", "pnl",
                 "activations", "active", "order"):
        assert a[name].tolist() == a[f"{name}_each"].tolist()
        assert [type(v) for v in a[name]] == [type(v) for v in a[f"{name}_each"]]
    # Value investors have no lag: an attribute reporter gives None for a missing one, on
    # every Mesa (market.collector; Mesa's own raise from 3.4.1).
    kinds_lag = a[["kind", "lag"]]
    assert kinds_lag[kinds_lag["kind"] == "value"]["lag"].isna().all()
    assert (kinds_lag[kinds_lag["kind"] == "trend"]["lag"] >= 1).all()


def test_agent_reporters_leave_the_run_untouched_and_compiled():
    plain, reporting = base(seed=8), base(seed=8)
    reporting.collect_agents({"holdings": "holdings"}, every=100)
    plain.run(1000)
    reporting.run(1000)
    assert reporting.last_engine == "compiled"
    assert_same_run(plain, reporting)
    frame = reporting.datacollector.get_agent_vars_dataframe()
    assert sorted(set(frame.index.get_level_values("Step"))) == list(range(100, 1001, 100))
    last = frame.xs(1000, level="Step")["holdings"].to_numpy()
    np.testing.assert_array_equal(last, reporting.trader_frame()["holdings"].to_numpy())


def test_agent_reporters_given_to_the_constructor_equal_collect_agents():
    a = FarmerModel(5, 5, rng=2, agent_reporters={"h": "holdings"}, agent_every=3,
                    agent_select=[0, 9])
    b = FarmerModel(5, 5, rng=2)
    b.collect_agents({"h": "holdings"}, every=3, select=[0, 9])
    a.run(10)
    b.run(10)
    pd.testing.assert_frame_equal(a.datacollector.get_agent_vars_dataframe(),
                                  b.datacollector.get_agent_vars_dataframe())
    assert len(a.datacollector.get_agent_vars_dataframe()) == 3 * 2


@pytest.mark.parametrize("kwargs, message", [
    (dict(every=0), "^every: expected an integer >= 1"),
    (dict(every=2.5), "^every: expected an integer >= 1"),
    (dict(every=True), "^every: expected an integer >= 1"),
    (dict(select=[0.5]), "^select: expected a function of a trader or a sequence of trader"),
    (dict(select=[-1]), "^select: expected"),
    (dict(select="abc"), "^select: expected"),
])
def test_bad_period_or_subset_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FarmerModel(2, 0, rng=1).collect_agents({"h": "holdings"}, **kwargs)


# ---------------------------------------------------------------------------- Mesa's AgentSet
def test_model_agents_are_the_traders_and_the_market_maker_keeps_its_own_id():
    model = FarmerModel(10, 12, capital=0.1, activity=0.3, lag=(1, 20), rng=3)
    mm = model.market_maker
    assert mm not in model.agents and len(model.agents) == 22
    assert all(isinstance(a, Trader) for a in model.agents)
    ids = [a.unique_id for a in model.agents]
    assert mm.unique_id not in ids and len(set(ids)) == 22
    late = Contrarian(model, 0.1, 0.5, lag=3)
    assert late.unique_id not in ids + [mm.unique_id]
    # Another market maker replaces it by assignment, and stays out of the agents too.
    maker = MarketMaker(model, 2.0)
    model.market_maker = maker
    assert maker not in model.agents and MarketMaker not in model.agents_by_type
    assert maker.unique_id not in ids + [mm.unique_id, late.unique_id]


class _Walker(mesa.Agent):
    """A user's own Mesa agent, not a trader."""


def test_ids_are_creation_order_from_1_and_a_restored_market_keeps_them():
    # Mesa draws ids from Agent._ids up to 3.4.1 and counts them on the model (register_agent
    # assigns them) from 3.4.2 (agents.traders._id_table): a market gets the same ids on both.
    plain = mesa.Model(rng=1)
    ValueInvestor.create_many(plain, 3, 0.1, 0.5)  # in bulk
    TrendFollower.create_many(plain, 2, 0.1, 0.5, lag=2)
    Contrarian(plain, 0.1, 0.5, lag=3)  # one at a time
    _Walker(plain)
    assert [a.unique_id for a in plain.agents] == [1, 2, 3, 4, 5, 6, 7]
    model = FarmerModel(3, 2, capital=0.1, activity=0.3, lag=(1, 4), rng=2)
    model.run(5)
    model.traders[1].remove()  # a gap: a restored market must not close it
    Contrarian(model, 0.1, 0.5, lag=3)
    assert model.market_maker.unique_id == 1
    assert [a.unique_id for a in model.agents] == [2, 4, 5, 6, 7]
    restored = FarmerModel.from_state(*model.state())
    assert restored.market_maker.unique_id == 1
    assert [a.unique_id for a in restored.agents] == [2, 4, 5, 6, 7]
    assert restored.trader_frame()["unique_id"].tolist() == [2, 4, 5, 6, 7]
    # Both go on counting from the next id, a trader or a user's agent alike.
    assert [Contrarian(m, 0.1, 0.5, lag=3).unique_id for m in (model, restored)] == [8, 8]
    assert [_Walker(m).unique_id for m in (model, restored)] == [9, 9]
    late = ValueInvestor.create_many(restored, 2, 0.1, 0.5)
    assert [t.unique_id for t in late] == [10, 11] and _Walker(restored).unique_id == 12


def _freed(make) -> bool:
    """Whether the model ``make()`` returns is gone once its caller drops it."""
    ref = weakref.ref(make())
    gc.collect()
    return ref() is None


@pytest.mark.parametrize("engine", ENGINES)
def test_a_model_nothing_holds_is_freed(engine):
    # Mesa 3.3 keeps every model it gave an agent id in Agent._ids, a class-level
    # table, for the life of the process (mesa/mesa#3179); agents.traders swaps it for one
    # that holds models weakly. A late trader, a user's agent, a second market maker and a
    # model restored from its state are freed too.
    def make():
        model = base()
        model.run(50, engine=engine)
        Contrarian(model, 0.1, 0.5, lag=3)
        _Walker(model)
        model.market_maker = MarketMaker(model, 2.0)
        model.run(50, engine=engine)
        return model

    assert _freed(make)
    assert _freed(lambda: FarmerModel.from_state(*make().state()))


def test_a_plain_mesa_model_is_freed_and_keeps_its_ids():
    def make():
        model = mesa.Model(rng=1)
        walkers = [_Walker(model) for _ in range(3)]
        assert [w.unique_id for w in walkers] == [1, 2, 3]
        return model

    assert _freed(make)


def test_models_that_compare_equal_keep_ids_of_their_own():
    class Same(mesa.Model):  # every Same equals every other
        __eq__ = lambda self, other: isinstance(other, Same)  # noqa: E731
        __hash__ = lambda self: 0  # noqa: E731

    first, second = Same(rng=1), Same(rng=2)
    _Walker(first)
    ids = [_Walker(second).unique_id]
    del first
    gc.collect()
    ids += [_Walker(second).unique_id for _ in range(2)]
    assert len(set(ids)) == 3


def test_objects_without_weak_references_are_held_and_counted():
    counters = _ModelIdCounters(functools.partial(itertools.count, 1))
    key = object()  # no weak references to a bare object
    assert [next(counters[key]), next(counters[key])] == [1, 2] and key in counters


def test_a_counter_stored_while_another_is_made_is_the_one_both_get():
    # Two threads giving a model its first agents: the second's lookup runs between the
    # first's miss and its store (here from inside the first's factory call). Both must get
    # the counter stored first, or the model would hand out an id twice.
    inner = []

    def factory():
        if not inner:
            inner.append(None)
            inner.append(counters[model])  # the other thread's lookup, in between
        return itertools.count(1)

    counters = _ModelIdCounters(factory)
    model = mesa.Model(rng=1)
    assert counters[model] is inner[1] and counters[model] is inner[1]


@pytest.mark.parametrize("table", [{}, None])
def test_another_kind_of_id_table_or_none_is_left_alone(monkeypatch, table):
    # raising=False: from Mesa 3.4.2 there is no table to replace or delete.
    if table is None:
        monkeypatch.delattr(mesa.Agent, "_ids", raising=False)
    else:
        monkeypatch.setattr(mesa.Agent, "_ids", table, raising=False)
    _release_models_held_by_mesa()
    assert mesa.Agent.__dict__.get("_ids") is table


def test_models_made_before_the_package_is_imported_keep_their_counters():
    # A new process: Mesa's own table until `agents` is imported, then the weak one.
    code = """
import gc, weakref
import mesa
if not isinstance(mesa.Agent.__dict__.get("_ids"), dict):
    print("no table"); raise SystemExit
kept, dropped = mesa.Model(rng=1), mesa.Model(rng=2)
[mesa.Agent(kept) for _ in range(3)]
mesa.Agent(dropped)
ref = weakref.ref(dropped)
del dropped
import agents
gc.collect()
print(ref() is None, mesa.Agent(kept).unique_id)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=str(ROOT)).stdout.split()
    assert out in (["no", "table"], ["True", "4"])


def test_traders_and_a_users_agents_share_one_id_counter():
    model = FarmerModel(3, 4, capital=0.1, activity=0.3, lag=(1, 5), rng=3)
    ids = [a.unique_id for a in model.agents] + [model.market_maker.unique_id]
    walker = _Walker(model)
    late = Contrarian(model, 0.1, 0.5, lag=3)
    assert walker.unique_id == max(ids) + 1 and late.unique_id == walker.unique_id + 1


def test_agentset_operations_that_need_trader_fields_work():
    model = FarmerModel(10, 12, capital=0.1, activity=0.3, lag=(1, 20), rng=3)
    model.run(200)
    frame = model.trader_frame()
    assert model.agents.get("capital") == [0.1] * 22
    pnl = {kind: sum(v) for kind, v in
           model.agents.groupby("kind").agg("pnl", lambda x: list(x)).items()}
    by_kind = frame.groupby("kind")["pnl"].apply(list).to_dict()
    assert {k: sum(v) for k, v in by_kind.items()} == pytest.approx(pnl, rel=0, abs=0)
    # Value investors have no lag (an AttributeError, as Mesa's "error" asks); Mesa's
    # handle_missing="default" gives None for them, and the trend followers' own agent set
    # needs nothing.
    with pytest.raises(AttributeError, match="ValueInvestor has no lag"):
        model.agents.get("lag")
    lags = model.agents.get("lag", handle_missing="default")
    assert lags[:10] == [None] * 10 and lags[10:] == frame["lag"].tolist()[10:]
    assert model.agents_by_type[TrendFollower].get("lag") == frame["lag"].tolist()[10:]


def test_agents_do_step_is_refused_with_what_to_call():
    model = FarmerModel(2, 2, rng=1)
    with pytest.raises(TypeError, match=r"call model.step\(\) or model.run\(steps\)"):
        model.agents.do("step")
    with pytest.raises(TypeError, match=r"^MarketMaker.step: .*call model.step\(\)"):
        model.market_maker.step()
    assert model.steps == 0
    model.step()
    assert model.steps == 1
