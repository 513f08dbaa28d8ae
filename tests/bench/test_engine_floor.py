"""The floor kernel of the engine benchmark (``scenarios.bench.engine_floor``).

Its docstring promises that it draws the active sets the engine's sampler would draw from the
same generator state, that its pass writes the last order of exactly the active rows, and that
it refuses a population its one-bin sampling does not describe. The benchmark's ratio of the
compiled engine over it is checked on real (tiny) children.
"""

import copy

import numpy as np
import pytest

from agents.book import ACTIVATIONS, CAPITAL, CASH, HOLDINGS, LAG, LAST_ORDER
from market.kernels import book_fill
from market import FarmerModel
from scenarios.bench import engine as bench_engine
from scenarios.bench.engine_floor import FILL_PRICE, FloorMarket, floor_steps
from scenarios.bench.summary import summary_rows


def _draw(sampler, rng):
    out = np.empty(sampler.members.size, dtype=np.int64)
    return out[: sampler.draw(rng, out)]


def _model(n=2_000, activity=0.01, seed=4):
    return FarmerModel(n // 2, n - n // 2, capital=0.02, activity=activity, lag=(1, 100),
                       rng=seed)


@pytest.mark.parametrize("activity", [0.01, 0.05])
def test_the_floor_draws_the_active_sets_of_the_engines_sampler(activity):
    """At 0.01 the reference sampler draws its gaps one at a time, at 0.05 (about 100 a
    step) in blocks (``market.sampler.BULK_DRAWS``): the same draws either way."""
    model = _model(activity=activity)
    floor = FloorMarket(model)
    sampler = model.sampler
    reference = copy.deepcopy(model.rng)
    drawn = 0
    for _ in range(50):
        expected = _draw(sampler, reference)
        k = floor_steps(model.rng, model.trader_book.rec, model.trader_book.n, floor.rate,
                        floor.active, 1)
        np.testing.assert_array_equal(floor.active[:k], expected)
        drawn += k
    assert drawn > 0
    assert model.rng.bit_generator.state == reference.bit_generator.state


def test_the_floor_writes_the_last_order_of_the_active_rows_only():
    model = _model()
    rec = model.trader_book.rec
    n = model.trader_book.n
    rec[:n, LAST_ORDER] = -7.0
    floor = FloorMarket(model)
    k = floor_steps(model.rng, rec, n, floor.rate, floor.active, 1)
    rows = floor.active[:k]
    assert k > 0
    np.testing.assert_array_equal(rec[rows, LAST_ORDER], rec[rows, CAPITAL] * rec[rows, LAG])
    others = np.setdiff1d(np.arange(n), rows)
    assert (rec[others, LAST_ORDER] == -7.0).all()


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_the_floor_with_the_fills_books_each_active_rows_fill_and_no_other_row(depth):
    """``fill=True`` books, at each step, what ``market.kernels.book_fill`` (the engine's
    fill, called here as the reference) books for an active row, its order ``capital * lag``
    at ``FILL_PRICE``, and draws the same sets, with its fills booked after the draws
    (depth 0) or inside them (a depth)."""
    model = _model(activity=0.05)
    book = model.trader_book
    n = book.n
    rec = book.rec
    rec[:n, HOLDINGS] = 0.5
    rec[:n, CASH] = -0.25
    rec[:n, ACTIVATIONS] = 3.0
    expected = rec[:n].copy()
    reference = copy.deepcopy(model.rng)
    sampler = model.sampler
    for step in (1, 2, 3):
        rows = _draw(sampler, reference)
        for i in rows:
            book_fill(expected, i, expected[i, CAPITAL] * expected[i, LAG], FILL_PRICE, step)
    floor = FloorMarket(model)
    drawn = floor_steps(model.rng, rec, n, floor.rate, floor.active, 3, True, depth)
    assert drawn > 0
    np.testing.assert_array_equal(rec[:n], expected)
    assert model.rng.bit_generator.state == reference.bit_generator.state


def test_the_floor_counts_what_it_drew():
    model = _model(activity=0.05)
    floor = FloorMarket(model)
    reference = copy.deepcopy(model.rng)
    expected = sum(_draw(model.sampler, reference).size for _ in range(20))
    assert floor.run(20) == expected


def test_the_floor_refuses_what_its_one_bin_of_gaps_does_not_describe():
    several = FarmerModel(10, 10, capital=0.02, activity=np.linspace(0.01, 0.5, 20), rng=1)
    with pytest.raises(ValueError, match="one activity"):
        FloorMarket(several)
    # One bin, but with thinning draws (activities 0.01 to 0.011).
    thinned = FarmerModel(10, 10, capital=0.02, activity=np.linspace(0.01, 0.011, 20), rng=1)
    assert thinned.sampler.bin_rate.size == 1
    with pytest.raises(ValueError, match="thinning"):
        FloorMarket(thinned)
    # One activity, but a row no longer traded: the members are not the rows 0, 1, ...
    gap = FarmerModel(10, 10, capital=0.02, activity=0.1, rng=1)
    next(t for t in gap.agents if hasattr(t, "activity") and t.unique_id == 4).remove()
    with pytest.raises(ValueError, match="row order"):
        FloorMarket(gap)
    # Everyone always active: no gaps to draw.
    with pytest.raises(ValueError, match="below 1"):
        FloorMarket(FarmerModel(10, 10, capital=0.02, activity=1.0, rng=1))


def test_the_benchmark_gives_the_compiled_engine_over_the_floor():
    rows = [bench_engine._child("compiled", 1_000, 200, 3),
            bench_engine._child("floor", 1_000, 200, 3),
            bench_engine._child("compiled", 2_000, 200, 3)]  # no floor at 2,000: no ratio
    ratios = bench_engine.floor_ratios(rows)
    assert [r["traders"] for r in ratios] == [1_000]
    (r,) = ratios
    compiled, floor = rows[0]["us_per_step_all"], rows[1]["us_per_step_all"]
    assert r["compiled_over_floor"] == pytest.approx(np.median(compiled) / np.median(floor))
    assert r["compiled_over_floor_min"] == pytest.approx(min(compiled) / max(floor))
    assert r["compiled_over_floor_max"] == pytest.approx(max(compiled) / min(floor))
    table = summary_rows({"engine": {"rows": rows, "speedups": [], "floor_ratios": ratios,
                                     "targets": {}}})
    what = [(t["what"], t["config"]) for t in table]
    assert ("engine step, floor (wall)", "N=1,000, 200 steps") in what
    assert ("engine step, compiled over the floor kernel", "N=1,000") in what


def test_the_benchmark_gives_the_compiled_engine_over_the_floor_with_the_fills():
    rows = [bench_engine._child("compiled", 1_000, 200, 3),
            bench_engine._child("floor_fill", 1_000, 200, 3),
            bench_engine._child("floor", 2_000, 200, 3)]
    ratios = bench_engine.floor_ratios(rows, floor="floor_fill")
    (r,) = ratios
    compiled, floor = rows[0]["us_per_step_all"], rows[1]["us_per_step_all"]
    assert r["traders"] == 1_000
    assert r["compiled_over_floor_fill"] == pytest.approx(np.median(compiled) / np.median(floor))
    assert bench_engine.floor_ratios(rows) == []  # no plain floor at 1,000
    table = summary_rows({"engine": {"rows": rows, "speedups": [], "floor_ratios": [],
                                     "floor_fill_ratios": ratios, "targets": {}}})
    what = [(t["what"], t["config"]) for t in table]
    assert ("engine step, floor_fill (wall)", "N=1,000, 200 steps") in what
    assert ("engine step, compiled over the floor kernel with the fills", "N=1,000") in what


def test_the_floor_with_the_fills_pipelines_where_the_engine_would(monkeypatch):
    """``FloorMarket.run(fill=True)`` books its fills inside the draws, at the engine's depth,
    on a book of at least ``market.kernels.PIPELINE_MIN_MEMBERS`` rows (lowered here, as the
    engine's tests lower it), and the book is the one that booking them after the draws
    gives."""
    from market import kernels
    from scenarios.bench import engine_floor

    calls = []
    real = engine_floor.floor_steps

    def spy(*args):
        calls.append(args[-1])
        return real(*args)

    monkeypatch.setattr(engine_floor, "floor_steps", spy)
    after, inside = _model(activity=0.05), _model(activity=0.05)
    FloorMarket(after).run(5, fill=True)
    monkeypatch.setattr(kernels, "PIPELINE_MIN_MEMBERS", inside.trader_book.n)
    FloorMarket(inside).run(5, fill=True)
    assert calls == [0, kernels.PIPELINE_DEPTH]
    n = after.trader_book.n
    np.testing.assert_array_equal(inside.trader_book.rec[:n], after.trader_book.rec[:n])
