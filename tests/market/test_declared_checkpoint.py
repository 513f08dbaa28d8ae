"""A market of declared strategies resumes from its checkpoint to the bit.

Linear, threshold, noise and user-declared traders (this test module's, as a user declares
them), with joins and leaves, streamed to a store and checkpointed; the run goes on past its
last checkpoint without saving (as if killed), is resumed and finished, and must equal the
same market run in one go in every series column, every trader's row and field, and the
generator's state.
"""

import numpy as np
import pytest

from agents import NoiseTrader, ThresholdTrendFollower, ThresholdValueInvestor
from market import FarmerModel
from market.checkpoint import Run

from ._util import assert_same_run, kill_once_checkpointed, restored
from .test_declared import EmaMomentum, Jittery

STEPS = 6_000


def market(seed=7):
    model = FarmerModel(20, 20, capital=0.04, activity=0.3, lag=(1, 12), value_noise=0.01,
                        price_noise=0.05, rng=seed, record_volume=True)
    ThresholdValueInvestor.create_many(model, 30, entry=(0.2, 4.0), exit=(-0.2, 0.0),
                                       offset=(-2.0, 2.0), scale=2.5e-3)
    ThresholdTrendFollower.create_many(model, 30, activity=0.6, lag=(1, 100),
                                       entry=(0.05, 1.0), exit=(-0.2, 0.0), scale=5e-3)
    NoiseTrader.create_many(model, 5, capital=0.01, activity=0.4)
    EmaMomentum.create_many(model, 6, capital=0.03, activity=0.7, speed=(0.05, 0.5))
    Jittery.create_many(model, 3, capital=0.01, activity=0.25, lag=3, width=0.5)
    for row in (3, 45, 70):
        model.trader_book.agents[row].remove()
    EmaMomentum(model, capital=0.02, speed=0.2)
    return model


def test_declared_market_resumes_to_the_bit(tmp_path):
    reference = market()
    reference.run(STEPS, engine="compiled")
    run = Run.create(market(), tmp_path, checkpoint_seconds=None, target_steps=STEPS,
                     chunk_steps=1_000)
    run.advance(2_500)
    run.checkpoint()
    run.advance(1_700)  # partly written to the store, never checkpointed
    run.close()
    resumed = Run.open(tmp_path)
    assert resumed.model.steps == 2_500
    resumed.advance(STEPS - resumed.model.steps)
    resumed.finish()
    assert_same_run(reference, resumed.model)
    assert reference.volume().equals(resumed.model.volume())
    n = reference.trader_book.n
    assert np.array_equal(reference.trader_book.ext[:n], resumed.model.trader_book.ext[:n])
    assert [c.declaration() for c in reference.trader_book.strategies] == \
        [c.declaration() for c in resumed.model.trader_book.strategies]


def test_declared_market_state_round_trip_mid_run():
    """In memory, without a store: state() and from_state() give the same market to the bit."""
    reference, model = market(), market()
    reference.run(3_000, engine="compiled")
    model.run(1_200, engine="agents")
    copy = restored(model)
    copy.run(1_800, engine="compiled")
    assert_same_run(reference, copy)


KILL_SCRIPT = """
import sys
from market.checkpoint import Run
from tests.market.test_declared_checkpoint import market, churn
run = Run.create(market(), sys.argv[1], checkpoint_every=400, checkpoint_seconds=None,
                 chunk_steps=300, engine=sys.argv[2])
run.advance(1_000)
churn(run.model)  # joins and leaves mid-run, drawing from the model's generator
print("ready", flush=True)
run.advance(10**9)  # killed long before
"""


def churn(model):
    """Leaves and joins at step 1,000 of the killed run (and of its reference)."""
    for row in (10, 50, 80):
        model.trader_book.agents[row].remove()
    ThresholdTrendFollower.create_many(model, 4, lag=(1, 20), entry=(0.1, 1.0),
                                       exit=(-0.1, 0.0), scale=1e-2)
    NoiseTrader(model, capital=0.02, activity=0.5)


@pytest.mark.parametrize("engine", ["agents", "compiled"])
def test_declared_market_killed_with_sigkill_resumes_to_the_bit(tmp_path, engine):
    """Linear, threshold, noise and user traders with joins and leaves: a real process is
    killed mid-run, resumed, finished, and equals the market run in one go on the python
    engine (each rule called in Python)."""
    kill_once_checkpointed(KILL_SCRIPT, tmp_path, [engine], at_least=2_000)
    model = FarmerModel.resume(tmp_path)
    saved = model.steps
    assert saved >= 2_000 and saved % 400 == 0
    reference = market()
    reference.run(1_000, engine="python")
    churn(reference)
    reference.run(saved - 1_000, engine="python")
    assert_same_run(reference, model)
    model.run(700)
    model.stream.finish()
    reference.run(700, engine="python")
    assert_same_run(reference, model)
    assert reference.volume().equals(model.volume())
    n = reference.trader_book.n
    assert np.array_equal(reference.trader_book.ext[:n], model.trader_book.ext[:n])
