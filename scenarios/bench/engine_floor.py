"""The floor under the compiled engine's step: the draws of the active set and one visit of it.

:func:`floor_steps` does, per step, only what any engine of this market must do and what the
memory of a large book makes it pay: it draws the active set with the engine's law (the
gaps ``floor(E * s)`` of ``market.sampler``, ``E`` the generator's ``standard_exponential``,
for a population of one activity on consecutive rows, the sampler's one exact bin), and then,
in a second pass over the active rows, reads two fields of each (its capital and its lag) and
writes one (its last order). This is the floor the performance issue measured (11 ns per
active trader at 10^6 traders, 0.51 µs a step at 10^4 on the day it was written), so that a
run of ``python run.py bench`` puts the engine and this floor side by side, on the same
machine at the same moment.

It is a floor, not the same work: no orders' arithmetic, no sums, no price or value, no fills
of holdings and cash, no series, no counts by kind, no prefetching.

With ``fill=True`` (the benchmark's ``floor_fill`` rows) the pass also books what the engine's
fill of an active trader books (``market.kernels.book_fill``): the same stand-in order into
its holdings, its cash (at a fixed price), its last order, its activations and its step: the
draws, two fields read and the five of a fill written, each row visited once. On a book as
large as the engine pipelines (``market.kernels.PIPELINE_MIN_MEMBERS`` rows), it prefetches
each drawn row and books its fill inside the draws, at the engine's depth; the engine
cannot, since its fills wait for the price that all the step's orders make. Either way the
engine cannot step for less, whatever its orders, sums, series and noise cost.

It runs on the trader book of a :class:`market.FarmerModel` of the benchmark's population
(the engine's own rows, 64 bytes each, aligned to a cache line) and draws from that model's
generator, so that its active sets are those the engine's sampler would draw from the same
state (``tests/bench/test_engine_floor.py``).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from agents.book import ACTIVATIONS, CAPITAL, CASH, HOLDINGS, LAG, LAST_ACTIVE_STEP, LAST_ORDER
from market.kernels import pipeline_depth, prefetch_row

__all__ = ["FloorMarket", "floor_steps"]


#: The fixed log price at which ``floor_steps(fill=True)`` books its fills.
FILL_PRICE = 1.0


@nb.njit(cache=True, inline="always")
def _fill(rec, i, step):
    """Book the stand-in order ``capital * lag`` of row ``i`` as a fill at ``step``: the
    fields of ``market.kernels.book_fill``, restated rather than called, since numba's disk
    cache of this file would keep a stale copy of a function of another file (the
    ``market.kernels`` docstring, "Why one file"); ``tests/bench/test_engine_floor.py`` holds
    the two equal."""
    omega = rec[i, CAPITAL] * rec[i, LAG]
    rec[i, HOLDINGS] += omega
    rec[i, CASH] -= omega * FILL_PRICE
    rec[i, LAST_ORDER] = omega
    rec[i, ACTIVATIONS] += 1.0
    rec[i, LAST_ACTIVE_STEP] = step


@nb.njit(cache=True)
def floor_steps(rng, rec, n_rows, rate, active, steps, fill=False, depth=0):
    """``steps`` steps of the floor on the first ``n_rows`` rows of ``rec``.

    Each step draws the active set (rows in increasing order, into ``active``) with gaps
    ``int(rng.standard_exponential() * rate)``, as the compiled sampler draws one exact bin of
    consecutive rows, then writes ``capital * lag`` into the last order of each active row.
    With ``fill``, it books that order as a fill instead, as ``market.kernels.book_fill`` at
    the price :data:`FILL_PRICE`: holdings, cash, last order, one more activation and the
    step (counted from 1 in each call); with a ``depth`` >= 1 as well, it prefetches each
    drawn row and books its fill ``depth`` draws later, inside the draws, as the engine with
    a depth computes its orders (``market.kernels.PIPELINE_DEPTH``), which a real fill, at
    the price that those orders make, cannot do. Returns the number of active traders drawn
    in all.
    """
    total = 0
    for s in range(steps):
        step = s + 1
        k = 0
        done = 0  # with a depth: the fills booked in the draws
        pos = -1
        while True:
            skip = rng.standard_exponential() * rate
            if skip >= n_rows - 1 - pos:
                break
            pos += 1 + int(skip)
            active[k] = pos
            k += 1
            if fill and depth > 0:
                prefetch_row(rec, pos)
                if k - done > depth:
                    _fill(rec, active[done], step)
                    done += 1
        if fill:
            for j in range(done, k):
                _fill(rec, active[j], step)
        else:
            for j in range(k):
                i = active[j]
                rec[i, LAST_ORDER] = rec[i, CAPITAL] * rec[i, LAG]
        total += k
    return total


class FloorMarket:
    """The floor on the book of ``model`` (every trader of one activity), drawing from its
    generator."""

    def __init__(self, model):
        sampler = model.sampler
        if sampler.bin_rate.size != 1 or not np.array_equal(
                sampler.members, np.arange(model.trader_book.n)):
            raise ValueError("the floor needs every trader in the sampler's one bin, "
                             "in row order (a population of one activity)")
        if np.any(sampler.accept < 1.0):
            raise ValueError("the floor needs a bin without thinning draws")
        if not sampler.bin_rate[0] > 0.0:  # market.sampler.ALWAYS: nothing to draw
            raise ValueError("the floor needs an activity below 1 (a bin of gaps to draw)")
        self.model = model
        self.rate = float(sampler.bin_rate[0])
        self.active = np.empty(max(1, model.trader_book.n), dtype=np.int64)

    def run(self, steps: int, fill: bool = False) -> int:
        """``steps`` steps (with ``fill``, booking each active row's fill, pipelined at the
        engine's depth where the engine has one); the number of active traders drawn in
        all."""
        book = self.model.trader_book
        # The engine's depth for as many sampler members as the floor has rows.
        depth = (pipeline_depth(book.n) or 0) if fill else 0
        return floor_steps(self.model.rng, book.rec, book.n, self.rate, self.active, steps,
                           fill, depth)
