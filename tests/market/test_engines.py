"""The compiled engine against the agent engine, its reference, to the bit.

``market.kernels.run_market`` restates ``FarmerModel._step`` (the order rules of
``agents.traders``, the market maker's sum and impact, the fills) in numba and draws the same
random numbers in the same order. For the same seed both engines must give identical series,
identical trader books and leave the generator in the same state, for any population.
"""

import numpy as np
import pytest

from agents import (
    Contrarian,
    MarketMaker,
    NoiseTrader,
    Trader,
    TrendFollower,
    ValueInvestor,
)
from market import FarmerModel, MarketDivergence

from ._util import assert_same_run, stingy_active_sets


def _hetero(seed):
    g = np.random.default_rng(seed)
    n = 120
    activity = g.uniform(0.0, 0.5, n)  # many distinct values: octave bins with thinning
    activity[::7] = 1.0
    activity[3::11] = 0.0
    return dict(
        value_investors=50, trend_followers=70,
        capital=g.uniform(0.0, 0.06, n), activity=activity,
        lag=g.integers(1, 40, 70), liquidity=1.3, value_noise=0.1, price_noise=0.01,
    )


CASES = {
    # E[alpha_n] = 0.8, E[alpha_n^2] = 0.7168 < 1: stationary.
    "value_only": dict(value_investors=200, capital=0.1, activity=0.04),
    # Trend followers alone need price noise to move at all.
    "trend_only": dict(trend_followers=200, capital=0.05, activity=0.05, lag=(1, 20),
                       price_noise=0.01),
    # The paper's mixed market (c = 0.08, lags 1..100) at small N.
    "paper_small": dict(value_investors=300, trend_followers=300, capital=0.08,
                        activity=0.01, lag=(1, 100)),
    "heterogeneous": _hetero(1),
    "zero_and_one": dict(value_investors=6, trend_followers=6, capital=0.05,
                         activity=[1, 0, 1, 0.5, 0, 1, 0, 1, 1, 0.5, 0, 1], lag=[1, 2, 3, 4, 5, 6],
                         price_noise=0.02),
    # Every trader always active, on consecutive rows: the kernel computes their rows and
    # counts their kinds once per call instead of reading and counting them at each step.
    "all_always": dict(value_investors=20, trend_followers=20, capital=0.03, activity=1.0,
                       lag=(1, 8), price_noise=0.01),
    # The same block of always-active rows followed by sampled ones, in one active set.
    "always_then_sampled": dict(value_investors=30, trend_followers=30, capital=0.03,
                                activity=[1.0] * 25 + [0.3] * 35, lag=(1, 8),
                                price_noise=0.01),
    "nobody_active": dict(value_investors=5, trend_followers=5, activity=0.0,
                          price_noise=0.01),
    "two_values": dict(value_investors=40, trend_followers=40,
                       capital={"value": 0.05, "trend": 0.03},
                       activity={"value": 0.2, "trend": 0.05}, lag=(2, 9)),
}


def pair(kwargs, seed=42):
    make = lambda: FarmerModel(**kwargs, rng=seed, record_active=True)  # noqa: E731
    return make(), make()


def run_catching(model, steps, engine):
    try:
        model.run(steps, engine=engine)
    except MarketDivergence as err:
        return err.step
    return None


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_equals_agents_to_the_bit(case):
    a, b = pair(CASES[case])
    da = run_catching(a, 2500, "agents")
    db = run_catching(b, 2500, "compiled")
    assert da == db
    assert da is None  # these markets are stationary; see test_model for divergence
    assert a.steps == b.steps == 2500
    assert_same_run(a, b)
    assert np.abs(a.results()["ret"].to_numpy()).max() > 0  # something happened
    assert a.results()["active_value"].sum() + a.results()["active_trend"].sum() == sum(
        t.activations for t in a.traders)


def _scattered_always_market(seed, other):
    """A first bin of always-active traders of all three kinds on rows that are not
    consecutive (each group of them followed by sampled trend followers); ``other`` is the
    class of the third kind."""
    model = FarmerModel.empty(value_noise=0.01, price_noise=0.01, rng=seed, record_active=True)
    for _ in range(6):
        ValueInvestor.create_many(model, 3, capital=0.01, activity=1.0)
        TrendFollower.create_many(model, 2, capital=0.01, activity=1.0, lag=3)
        other.create_many(model, 2, capital=0.01, activity=1.0,
                          **({"lag": 2} if other is Contrarian else {}))
        TrendFollower.create_many(model, 4, capital=0.01, activity=0.3, lag=[1, 2, 3, 4])
    return model


@pytest.mark.parametrize("other, pipelined", [(Contrarian, False), (Contrarian, True),
                                              (NoiseTrader, False)],
                         ids=["linear", "linear-pipelined", "declared"])
def test_kind_counts_of_always_active_traders_on_scattered_rows(other, pipelined,
                                                                monkeypatch):
    """The compiled engine tallies the kinds of an always-active bin that is not its direct
    block in the order loop, with the sampled traders: in ``kernels.run_market`` (a
    contrarian, a linear strategy of a third kind), in its pipelined kernel, and in a kernel
    generated for a declared strategy (a noise trader). The counts, as every other column,
    equal the agent engine's."""
    from market import kernels

    if pipelined:
        monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", 1)
        monkeypatch.setattr(kernels, "PIPELINE_DEPTH", 2)
    a, b = _scattered_always_market(9, other), _scattered_always_market(9, other)
    sampler, _, first, *_ = b._sampling_plan()
    assert sampler.bin_rate[0] == -1.0 and first[0] == -1  # always active, not consecutive
    a.run(400, engine="agents")
    b.run(400, engine="compiled")
    assert_same_run(a, b)
    counts = b.results()[["active_value", "active_trend", "active_other"]].to_numpy()
    assert (counts[:, 0] == 18).all() and (counts[:, 2] == 12).all()
    assert (counts[:, 1] > 12).all() and (counts[:, 1] < 36).all()


def test_compiled_equals_agents_when_both_explode():
    kwargs = dict(value_investors=30, trend_followers=30, capital=0.2, activity=0.5,
                  lag=(1, 5))
    a, b = pair(kwargs, seed=5)
    da = run_catching(a, 3000, "agents")
    db = run_catching(b, 3000, "compiled")
    assert da is not None and da == db
    assert_same_run(a, b)


def test_mixed_engines_equal_one_agent_run():
    kwargs = CASES["heterogeneous"]
    ref, mixed = pair(kwargs, seed=77)
    ref.run(2000, engine="agents")
    mixed.run(700, engine="agents")
    mixed.run(700, engine="compiled")
    mixed.run(600, engine="agents")
    assert_same_run(ref, mixed)


def test_single_steps_after_compiled_run():
    ref, mixed = pair(CASES["paper_small"], seed=3)
    ref.run(1500, engine="agents")
    mixed.run(1400, engine="compiled")
    for _ in range(100):
        mixed.step()
    assert_same_run(ref, mixed)


def test_chunked_compiled_run_with_progress_bar_is_identical(capsys):
    a, b = pair(CASES["trend_only"], seed=8)
    a.run(3000, engine="compiled", progress=False)
    b.run(3000, engine="compiled", progress=True)  # runs in chunks to update the bar
    assert_same_run(a, b)


def test_parameter_changes_between_runs_reach_both_engines():
    a, b = pair(CASES["two_values"], seed=13)
    for model, engine in ((a, "agents"), (b, "compiled")):
        model.run(300, engine=engine)
        model.traders[0].capital = 0.5
        model.traders[45].lag = 30
        for t in model.traders[10:20]:
            t.activity = 0.9
        model.run(1200, engine=engine)
    assert_same_run(a, b)
    assert a.traders[12].activations > 1200 * 0.8


def test_active_set_recording_grows_in_compiled_runs(monkeypatch):
    """When the recorder runs out of room the kernel stops, it grows, and the run goes on."""
    calls = stingy_active_sets(monkeypatch)
    a, b = pair(dict(value_investors=50, capital=0.01, activity=0.9), seed=1)
    a.run(3000, engine="agents")
    b.run(3000, engine="compiled")
    assert len(calls) > 5  # the kernel came back for room several times
    assert_same_run(a, b)
    assert sum(len(b.active_sets()[n]) for n in range(1, 3001)) == sum(
        t.activations for t in b.traders)


def test_liquidity_change_reaches_both_engines():
    a, b = pair(dict(value_investors=20, capital=0.1, activity=0.5), seed=3)
    for model, engine in ((a, "agents"), (b, "compiled")):
        model.run(10, engine="agents")
        model.market_maker.liquidity = 4.0
        model.run(1000, engine=engine)
    assert a.population.liquidity == 4.0
    assert_same_run(a, b)


# ---------------------------------------------------------------------------- engine choice
class TanhContrarian(Trader):
    """A strategy the compiled engine does not know: omega = -c tanh(r_n / 0.01)."""

    kind = "contrarian"

    def order_rule(self, state):
        return -self.capital * float(np.tanh(state.ret / 0.01))


def ContrarianModel(n, **kwargs):
    """A market of contrarians: built as value investors, each replaced through model.agents."""
    model = FarmerModel(n, 0, **kwargs)
    for old in list(model.agents_by_type[ValueInvestor]):
        TanhContrarian(model, old.capital, old.activity)
        old.remove()
    return model


@pytest.fixture
def count_rule_calls(monkeypatch):
    """Count ValueInvestor.order_rule calls (only the "python" engine makes them: the
    compiled engine, and the agent engine in a market whose every rule is compiled, compute
    the orders in compiled code)."""
    calls = []
    original = ValueInvestor.order_rule

    def counting(self, state):
        calls.append(state.step)
        return original(self, state)

    monkeypatch.setattr(ValueInvestor, "order_rule", counting)
    return calls


@pytest.mark.parametrize("steps", [3, 10, 1000])
def test_auto_runs_the_compiled_engine_unless_the_run_is_tiny(count_rule_calls, steps):
    # 20 value investors at p = 0.5: 10 expected active traders, so one step is below the
    # compiled engine's fixed cost (1 * (25 + 10) < 100), and so are two; three are above.
    kwargs = dict(value_investors=20, capital=0.1, activity=0.5)
    tiny = FarmerModel(**kwargs, rng=2)
    tiny.run(1, engine="auto")
    assert tiny.last_engine == "agents" and count_rule_calls == []
    model = FarmerModel(**kwargs, rng=2)
    model.run(steps, engine="auto")
    assert count_rule_calls == []  # no agent was asked: the compiled engine ran
    assert model.last_engine == "compiled"
    for engine in ("agents", "python"):
        reference = FarmerModel(**kwargs, rng=2)
        reference.run(steps, engine=engine)
        assert len(count_rule_calls) == (0 if engine == "agents" else reference.results()[
            ["active_value"]].to_numpy().sum())
        assert_same_run(model, reference)


def test_custom_trader_runs_on_the_agent_engine_only():
    model = ContrarianModel(30, capital=0.02, activity=0.3, price_noise=0.01, rng=9,
                            record_active=True)
    assert len(model.agents_by_type[TanhContrarian]) == 30
    assert len(model.agents_by_type.get(ValueInvestor, [])) == 0
    with pytest.raises(ValueError, match="^engine.*TanhContrarian"):
        model.run(10, engine="compiled")
    assert model.steps == 0
    model.run(1500, engine="auto")  # must use the agents
    frame = model.results()
    r = np.concatenate([[0.0], frame["ret"].to_numpy()])
    sets = model.active_sets()
    # The custom rule, not a value investor's, moved the price.
    for n in range(len(frame)):
        k = len(sets[n + 1])
        expected = k * (-0.02 * np.tanh(r[n] / 0.01)) + frame["xi"].iloc[n]
        assert r[n + 1] == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert sum(t.activations for t in model.traders) == sum(
        len(sets[n]) for n in range(1, len(frame) + 1))


def test_market_maker_subclass_is_refused_by_the_compiled_engine():
    class Maker(MarketMaker):
        pass

    model = FarmerModel(5, 5, rng=1)
    model.market_maker.remove()
    model.market_maker = Maker(model, 1.0)
    with pytest.raises(ValueError, match="^engine"):
        model.run(5, engine="compiled")
    model.run(5, engine="auto")
    assert model.steps == 5


def test_the_agent_engine_asks_a_market_maker_subclass_for_its_net_order():
    """The agent engine's compiled batch of orders is for the stock market maker only: a
    subclass's own ``net`` is asked, on the agent engine as on the python engine."""
    class Doubling(MarketMaker):
        @staticmethod
        def net(orders) -> float:
            return 2.0 * MarketMaker.net(orders)

    def market(maker):
        model = FarmerModel(20, 20, capital=0.02, activity=0.3, lag=(1, 5), price_noise=0.01,
                            rng=3)
        if maker is not None:
            model.market_maker.remove()
            model.market_maker = maker(model, 1.0, price_noise=0.01)
        return model

    agents, python, stock = market(Doubling), market(Doubling), market(None)
    agents.run(300, engine="agents")
    python.run(300, engine="python")
    stock.run(300, engine="agents")
    assert agents.results().equals(python.results())
    net = agents.results()["net_order"]
    assert (net != 0).any() and not net.equals(stock.results()["net_order"])


# ------------------------------------------------------------------ the pipelined kernel
# run_market given a depth (market.kernels.PIPELINE_DEPTH) computes each sampled trader's
# order inside the sampling loop; FarmerModel gives it one for books of at least
# PIPELINE_MIN_MEMBERS sampler members without declared strategies. Lowering that bound to 1
# runs every market below through it; a depth of 1 or 3 (the model reads PIPELINE_DEPTH at
# each run) has these small active sets computed mostly inside the sampling loop.


@pytest.mark.parametrize("depth", [1, 3])
@pytest.mark.parametrize("case", list(CASES))
def test_pipelined_kernel_equals_agents_to_the_bit(case, depth, monkeypatch):
    from market import kernels

    monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", 1)
    monkeypatch.setattr(kernels, "PIPELINE_DEPTH", depth)
    a, b = pair(CASES[case])
    assert run_catching(a, 2500, "agents") is None
    assert run_catching(b, 2500, "compiled") is None
    assert_same_run(a, b)


def test_pipelined_kernel_equals_agents_when_both_explode(monkeypatch):
    from market import kernels

    monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", 1)
    monkeypatch.setattr(kernels, "PIPELINE_DEPTH", 2)
    kwargs = dict(value_investors=30, trend_followers=30, capital=0.2, activity=0.5,
                  lag=(1, 5))
    a, b = pair(kwargs, seed=5)
    da = run_catching(a, 3000, "agents")
    assert da is not None and da == run_catching(b, 3000, "compiled")
    assert_same_run(a, b)


@pytest.mark.parametrize("activity", [0.41, 0.6])
def test_pipelined_kernel_with_prefetched_fills_equals_agents_to_the_bit(activity, monkeypatch):
    """Steps with at least FILL_PREFETCH_ROWS sampled traders take the fill loop that
    prefetches (a compiled constant, so the market is that large): at activity 0.41 the
    steps fall on both sides of it, at 0.6 all above."""
    from market import kernels

    monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", 1)
    n = 20_000
    kwargs = dict(value_investors=n // 2, trend_followers=n // 2, capital=1e-6,
                  activity=activity, lag=(1, 30), price_noise=0.01, value_noise=0.01)
    a, b = pair(kwargs, seed=11)
    assert run_catching(a, 60, "agents") is None
    assert set(_depths_given(monkeypatch, b, 60)) == {kernels.PIPELINE_DEPTH}
    assert_same_run(a, b)
    counts = b.results()[["active_value", "active_trend"]].sum(axis=1)
    above = counts >= kernels.FILL_PREFETCH_ROWS
    assert above.all() if activity > 0.5 else above.any() and not above.all()


_BOUNDS_CHECKED_RUN = """
import numpy as np
from market import FarmerModel, kernels
kernels.PIPELINE_MIN_MEMBERS = 1
kw = dict(value_investors=10_000, trend_followers=10_000, capital=1e-6, activity=0.6,
          lag=(1, 30), price_noise=0.01, value_noise=0.01, rng=11)
a, b = FarmerModel(**kw), FarmerModel(**kw)
a.run(5, engine="agents", progress=False)
b.run(5, engine="compiled", progress=False)
assert a.results().equals(b.results())
assert np.array_equal(a.trader_book.rec[:a.trader_book.n], b.trader_book.rec[:b.trader_book.n])
print("ok")
"""


def test_the_prefetching_fills_index_the_active_set_within_its_bounds(tmp_path):
    """The kernel compiled with numba's bounds checks (a fresh cache) on steps that take the
    prefetching fill loop: an index before the start of the active set raises there."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", _BOUNDS_CHECKED_RUN], env=env,
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip() == "ok"


def _depths_given(monkeypatch, model, steps=20):
    """The depths FarmerModel passes to run_market over ``model.run(steps)``."""
    from market import kernels

    real, seen = kernels.run_market, []

    def spy(*args):
        seen.append(args[-1])
        return real(*args)

    spy.py_func = real.py_func  # market.rules generates declared kernels from its source
    monkeypatch.setattr(kernels, "run_market", spy)
    model.run(steps, engine="compiled", progress=False)
    return seen


def test_the_model_gives_a_depth_to_large_books_without_declared_strategies(monkeypatch):
    from market import kernels

    dispatcher = kernels.run_market  # before _depths_given puts its spy there
    small = FarmerModel(50, 50, capital=0.01, activity=0.05, rng=1)
    assert set(_depths_given(monkeypatch, small)) == {None}
    half = kernels.PIPELINE_MIN_MEMBERS // 2
    large = FarmerModel(half, half, capital=1e-5, activity=1e-3, rng=1)
    assert set(_depths_given(monkeypatch, large)) == {kernels.PIPELINE_DEPTH}
    # None and an integer are two types: numba has one kernel for each (run_market's
    # docstring), not one kernel that tests the depth at run time.
    from numba import types

    last = {type(sig[-1]) for sig in dispatcher.signatures}
    assert types.NoneType in last and types.Integer in last


def test_a_depth_below_1_is_refused_by_the_kernel(monkeypatch):
    from market import ModelStateLost, kernels

    monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", 1)
    monkeypatch.setattr(kernels, "PIPELINE_DEPTH", 0)
    with pytest.raises(ModelStateLost) as err:
        FarmerModel(20, 20, capital=0.01, activity=0.1, rng=1).run(
            5, engine="compiled", progress=False)
    assert isinstance(err.value.__cause__, ValueError)
    assert "an integer >= 1" in str(err.value.__cause__)


def test_declared_strategies_never_get_a_depth(monkeypatch):
    from market import kernels

    from .test_declared import mixed

    monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", 1)
    model = mixed(3)
    # Their kernel is generated (market.rules), so the spy on kernels.run_market sees nothing.
    assert _depths_given(monkeypatch, model) == []
    assert model.steps == 20


def test_a_depth_with_declared_strategies_is_refused_by_the_kernel(monkeypatch):
    import market.model as model_module
    from market import ModelStateLost, rules

    from .test_declared import mixed

    monkeypatch.setattr(model_module, "market_kernel",
                        lambda book: lambda *args: rules.market_kernel(book)(*args[:-1], 64))
    with pytest.raises(ModelStateLost) as err:
        mixed(3).run(5, engine="compiled", progress=False)
    assert isinstance(err.value.__cause__, ValueError)
    assert "depth needs a market without declared strategies" in str(err.value.__cause__)
