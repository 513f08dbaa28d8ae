"""The compiled engine's always-active block, booked in two parts, equals the agent engine.

``market.kernels.run_market`` books the fills of a first bin of always-active traders on
consecutive rows (the block) differently from the other fills: holdings and cash of step
``n``'s fill just before the row's order of step ``n + 1`` (or before a capital sweep, or at
the return), and the last order, the activations and the last step once a call, when it
returns. The book must come out as the agent engine's (``book_fill`` at every step) after
every call and by every exit: all steps done, the active-set recorder full (the kernel stops
for room and is called again), a divergence, a capital sweep mid-call, a checkpoint and a
resume after a kill. Each market here has such a block (declared and linear strategies, a
noise trader drawing from the generator, a ruined one) followed by sampled traders.
"""

import numpy as np
import pytest

from agents import (
    NoiseTrader,
    ThresholdTrendFollower,
    ThresholdValueInvestor,
    TrendFollower,
    ValueInvestor,
)
from agents.book import ACTIVATIONS, HOLDINGS, LAST_ACTIVE_STEP, LAST_ORDER
from market import FarmerModel, MarketDivergence

from ._util import assert_same_run, kill_once_checkpointed, restored, stingy_active_sets
from .test_declared import EmaMomentum

BLOCK = 72  # rows 0 .. BLOCK - 1 are always active


def block_market(seed=11, value_capital=0.02, **options):
    """An always-active block of every kind of strategy, then sampled traders."""
    model = FarmerModel.empty(value_noise=0.01, price_noise=0.05, rng=seed,
                              record_volume=True, **options)
    ThresholdValueInvestor.create_many(model, 25, entry=(0.02, 0.5), exit=(-0.1, 0.0),
                                       offset=(-0.3, 0.3), scale=2e-2)
    ThresholdTrendFollower.create_many(model, 25, lag=(1, 20), entry=(0.01, 0.3),
                                       exit=(-0.1, 0.0), scale=2e-2)
    ValueInvestor.create_many(model, 10, capital=value_capital, activity=1.0)
    NoiseTrader.create_many(model, 5, capital=0.01)
    NoiseTrader(model, capital=0.0)  # ruined from the start: orders 0, draws nothing
    EmaMomentum.create_many(model, 6, capital=0.03, speed=(0.05, 0.5))
    TrendFollower.create_many(model, 20, capital=0.02, activity=0.3,
                              lag=[1 + j % 10 for j in range(20)])
    ThresholdValueInvestor.create_many(model, 10, activity=0.5, entry=(0.02, 0.5),
                                       exit=(-0.1, 0.0), offset=(-0.3, 0.3), scale=2e-2)
    assert model.trader_book.n == BLOCK + 30
    return model


def _block_is_direct(model):
    """The compiled engine sees rows 0 .. BLOCK - 1 as its always-active block."""
    sampler, _, first, *_ = model._sampling_plan()
    assert sampler.bin_rate[0] == -1.0 and first[0] == 0
    assert sampler.bin_ptr[1] - sampler.bin_ptr[0] == BLOCK


def _block_settled(model):
    """Every block row counts every step as an activation and the last one as its step."""
    rows = model.trader_book.records[:BLOCK]
    assert (rows[:, ACTIVATIONS] == model.steps).all()
    assert (rows[:, LAST_ACTIVE_STEP] == model.steps).all()


def test_block_equals_the_agent_engine_after_every_call():
    """Calls of 1, 2, odd and chunked lengths (the progress bar's chunks), each compared."""
    ref, model = block_market(), block_market()
    _block_is_direct(model)
    for steps in (1, 2, 137, 1, 860):
        ref.run(steps, engine="agents")
        model.run(steps, engine="compiled")
        assert_same_run(ref, model)
        _block_settled(model)
    ref.run(2_000, engine="agents")
    model.run(2_000, engine="compiled", progress=True)
    assert_same_run(ref, model)
    _block_settled(model)
    block = model.trader_book.records[:BLOCK]
    assert (block[:, HOLDINGS] != 0).sum() > 30 and (block[:, LAST_ORDER] != 0).sum() > 5
    assert ref.volume().equals(model.volume())


def test_block_between_compiled_and_python_calls():
    """A python-engine step between compiled calls reads and books the block's rows."""
    ref, model = block_market(seed=4), block_market(seed=4)
    ref.run(1_000, engine="python")
    for steps, engine in ((300, "compiled"), (1, "python"), (299, "compiled"),
                          (100, "agents"), (300, "compiled")):
        model.run(steps, engine=engine)
    assert_same_run(ref, model)


def test_block_settled_when_the_market_diverges():
    """The step that diverges is booked, then the kernel returns: the block is settled."""
    def market():
        # 10 value investors at capital 0.3 each: alpha = 3 > 2, the price oscillates out.
        return block_market(seed=5, value_capital=0.3)

    ref, model = market(), market()
    with pytest.raises(MarketDivergence) as a:
        ref.run(5_000, engine="agents")
    with pytest.raises(MarketDivergence) as b:
        model.run(5_000, engine="compiled")
    assert a.value.step == b.value.step and 10 < model.steps < 5_000
    assert model.diverged is not None
    assert_same_run(ref, model)
    _block_settled(model)


def test_block_settled_when_the_recorder_runs_out_of_room(monkeypatch):
    """The kernel stops for room (NEED_SPACE) several times within one run."""
    calls = stingy_active_sets(monkeypatch)
    ref, model = block_market(record_active=True), block_market(record_active=True)
    ref.run(1_500, engine="agents")
    model.run(1_500, engine="compiled")
    assert len(calls) > 5
    assert_same_run(ref, model)
    _block_settled(model)


@pytest.mark.parametrize("every", [1, 7, 50])
def test_block_under_reinvested_capital(every):
    """Sweeps inside a call read the block's holdings and cash of the step just done."""
    from market.capital import Reinvest

    def market():
        return block_market(seed=9, capital_rule=Reinvest(rate=0.2, every=every))

    ref, model = market(), market()
    ref.run(1_203, engine="agents")
    model.run(1_203, engine="compiled")
    assert_same_run(ref, model)
    capital = model.trader_frame()["capital"].iloc[:BLOCK]
    assert capital.nunique() > 40  # the sweeps saw the block's profits


def test_block_state_round_trip_mid_run():
    reference, model = block_market(), block_market()
    reference.run(2_000, engine="agents")
    model.run(777, engine="compiled")
    copy = restored(model)
    copy.run(1_223, engine="compiled")
    assert_same_run(reference, copy)


KILL_SCRIPT = """
import sys
from market.checkpoint import Run
from tests.market.test_always_active import block_market
run = Run.create(block_market(), sys.argv[1], checkpoint_every=300, checkpoint_seconds=None,
                 chunk_steps=170, engine="compiled")
print("ready", flush=True)
run.advance(10**9)  # killed long before
"""


def test_block_killed_with_sigkill_resumes_to_the_bit(tmp_path):
    kill_once_checkpointed(KILL_SCRIPT, tmp_path, [], at_least=1_500)
    model = FarmerModel.resume(tmp_path)
    saved = model.steps
    assert saved >= 1_500 and saved % 300 == 0
    reference = block_market()
    reference.run(saved, engine="agents")
    assert_same_run(reference, model)
    model.run(701)
    model.stream.finish()
    reference.run(701, engine="agents")
    assert_same_run(reference, model)
    n = reference.trader_book.n
    assert np.array_equal(reference.trader_book.ext[:n], model.trader_book.ext[:n])
