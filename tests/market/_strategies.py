"""Strategies and markets declared outside the package, as a user would, for resume tests.

Module level, so that a resumed run (in this process or another) can import them by name.
"""

from agents import Contrarian, DeclaredTrader, LinearTrader, Trader, TrendFollower, ValueInvestor
from market import FarmerModel
from market.capital import Reinvest


class HalfChartist(LinearTrader):
    """A declared linear strategy: half a trend follower."""

    __slots__ = ()
    kind = "half-chartist"
    coefficients = (0.5, 0.0, -0.5)


class Smoother(Trader):
    """A Python strategy with state of its own (an average of returns), declared for resume."""

    kind = "smoother"
    state_fields = ("average",)
    lookback = 0

    def __init__(self, model, capital, activity):
        super().__init__(model, capital, activity)
        self.average = 0.0

    def order_rule(self, state):
        self.average = 0.9 * self.average + 0.1 * state.ret
        return self.capital * self.average


class Undeclared(Trader):
    """A Python strategy that declares nothing: a checkpoint cannot rebuild it."""

    kind = "undeclared"

    def order_rule(self, state):
        return -self.capital * state.ret


def mixed_market(seed: int = 11, rule: bool = True, record_active: bool = False):
    """Value investors, trend followers, contrarians and a declared strategy, under Reinvest."""
    model = FarmerModel(150, 150, capital=0.08, activity=0.02, lag=(1, 40), price_noise=0.01,
                        capital_rule=Reinvest(0.02, every=7, cap=0.2) if rule else None,
                        record_active=record_active, rng=seed)
    Contrarian.create_many(model, 30, 0.05, 0.03, lag=list(range(1, 31)))
    HalfChartist(model, 0.06, 0.04, lag=3)
    return model


def joins(model, step: int) -> None:
    """What joins and leaves the mixed market at ``step`` (a fixed schedule, in steps)."""
    if step == 1000:
        for j in range(20):  # more than the book's spare rows: the book grows
            Contrarian(model, 0.04, 0.02, lag=j + 2)
        model.traders[3].remove()
    if step == 2000:
        HalfChartist(model, 0.05, 0.05, lag=7)
        TrendFollower(model, 0.07, 0.01, lag=50)
        ValueInvestor(model, 0.0, 0.5)   # created ruined: never trades
        model.traders[200].remove()


SCHEDULE = (1000, 2000)


def advance(run_or_model, model, start: int, end: int) -> None:
    """Run from ``start`` to ``end`` steps, applying the join schedule on the way."""
    step = start
    for stop in [s for s in SCHEDULE if start <= s < end] + [end]:
        if stop > step:
            run_or_model.advance(stop - step) if hasattr(run_or_model, "advance") \
                else run_or_model.run(stop - step, progress=False)
            step = stop
        if stop in SCHEDULE and stop < end:
            joins(model, stop)


class Fragile(DeclaredTrader):
    """A declared order strategy that divides by zero at one step (compiled: ZeroDivisionError),
    for the engine's refusal to go on from a state it lost."""

    kind = "fragile"
    parameters = ("at",)
    output = "order"

    @staticmethod
    def rule(market, position, capital, at):
        return capital / (market.step - at)
