"""Which traders are active at a step: a sampler whose cost grows with the active count.

Each trader ``i`` is active at each step with probability ``p_i``, independently of everyone
and of every other step (``docs/model.md``, step 1). Flipping N coins per step would cost O(N);
this sampler costs O(number of active traders + number of bins) and draws exactly the same law.

How (the plan is fixed when the sampler is built, from the activities alone)
----------------------------------------------------------------------------
Traders with ``p_i = 0`` are never active and never looked at. The rest are split into *bins*:

* one bin of the traders with ``p_i = 1``: all active, no random number drawn;
* if at most :data:`MAX_EXACT_BINS` distinct activities lie in ``(0, 1)``, one bin per distinct
  value; otherwise one bin per octave ``[2**-(k+1), 2**-k)``.

Bins are visited in order of decreasing activity, their members in increasing trader index;
this is also the order in which orders are summed. In a bin whose largest activity is ``q``,
candidates are found by geometric skipping: the gap to the next candidate is
``floor(E * s)`` with ``E = rng.standard_exponential()`` and ``s = -1 / log1p(-q)``, since
``P(floor(E * s) >= k) = exp(-k / s) = (1 - q)**k`` (a product, not a quotient, because it
is on the hot path; the two differ only by the rounding of ``s``). The first gap that runs past the end of the
bin ends it (so a bin with K candidates costs K + 1 exponential draws). A candidate whose own
``p_i < q`` is then kept if ``rng.random() < p_i / q`` (thinning), drawn right after its gap;
in a one-value bin no uniform is drawn.

The compiled twin :func:`market.kernels.sample_rows` (and :func:`~market.kernels.sample_active`,
the same with the plan's shortcuts worked out per call) draws the same numbers in the same
order from the same generator, so both give identical active sets and leave the generator in
the same state; ``tests/market/test_sampler.py`` checks both that and the activation
frequencies.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ActivationSampler", "MAX_EXACT_BINS", "ALWAYS"]

#: Up to this many distinct activities in (0, 1), each gets its own bin (no thinning draws).
MAX_EXACT_BINS = 16

#: Rate stored for the bin of always-active traders (no draws).
ALWAYS = -1.0

#: :meth:`ActivationSampler.draw` draws the exponentials of a bin without thinning in blocks
#: when it expects at least this many per step (a numpy call per draw costs ~0.3 us).
BULK_DRAWS = 24


def _exact_bin_in_blocks(rng, pos, last, c, block, members, picked):
    """The draws of one bin without thinning, as the one-at-a-time loop makes them.

    ``rng.standard_exponential(m)`` gives the same numbers as ``m`` single calls, in order,
    and the loop's positions are a cumulative sum of the gaps, so a block of draws is walked
    with numpy. The block is drawn after saving the generator's state; if the bin ends after
    ``used < m`` of its numbers, the state is restored and exactly ``used`` are drawn again,
    so that the generator ends where the one-at-a-time loop leaves it. The comparisons are
    those of the loop (a float64 against an integer below 2**53: exact).
    """
    bit_generator = rng.bit_generator
    limit = float(last - pos + 1)  # any gap this large ends the bin: clip before int()
    while True:
        saved = bit_generator.state
        skip = rng.standard_exponential(block) * c
        gap = 1 + np.minimum(skip, limit).astype(np.int64)
        after = pos + np.cumsum(gap)
        before = after - gap
        stop = np.flatnonzero(skip >= last - before)
        if stop.size:
            used = int(stop[0]) + 1
            picked.extend(members[after[: used - 1]].tolist())
            if used < block:
                bit_generator.state = saved
                rng.standard_exponential(used)
            return
        picked.extend(members[after].tolist())
        pos = int(after[-1])


class ActivationSampler:
    """Draws the set of active traders of one step.

    Parameters
    ----------
    activity : array_like of float
        ``p_i`` in ``[0, 1]`` for every trader (checked by the caller).

    Attributes
    ----------
    members : ndarray of int64
        Trader indices, bin after bin, increasing within a bin.
    bin_ptr : ndarray of int64, shape (n_bins + 1,)
        Bin ``b`` holds ``members[bin_ptr[b]:bin_ptr[b+1]]``.
    bin_rate : ndarray of float64
        ``s = -1 / log1p(-q)`` of each bin (``q`` its largest activity, so ``s`` is the mean gap
        scale); :data:`ALWAYS` for ``q = 1``.
    accept : ndarray of float64
        ``p_i / q`` for each member (1.0 where no thinning draw is made).
    """

    def __init__(self, activity):
        p = np.asarray(activity, dtype=np.float64)
        idx = np.flatnonzero(p > 0)
        always = idx[p[idx] == 1.0]
        rest = idx[p[idx] < 1.0]
        groups = [always] if always.size else []
        rates = [ALWAYS] if always.size else []
        if rest.size:
            values = np.unique(p[rest])
            if values.size <= MAX_EXACT_BINS:
                keys = p[rest]  # one bin per distinct value
            else:
                keys = np.frexp(p[rest])[1]  # p in [2**(e-1), 2**e): the octave's exponent e
            for key in np.unique(keys)[::-1]:
                members = rest[keys == key]
                groups.append(members)
                rates.append(-1.0 / math.log1p(-float(p[members].max())))
        self.members = (
            np.concatenate(groups).astype(np.int64) if groups else np.empty(0, dtype=np.int64)
        )
        self.bin_ptr = np.zeros(len(groups) + 1, dtype=np.int64)
        self.bin_ptr[1:] = np.cumsum([g.size for g in groups])
        self.bin_rate = np.asarray(rates, dtype=np.float64)
        accept = np.ones(self.members.size)
        for b, g in enumerate(groups):
            q = p[g].max()
            lo = self.bin_ptr[b]
            accept[lo : lo + g.size] = np.where(p[g] == q, 1.0, p[g] / q)
        self.accept = accept
        self.n_traders = p.size
        self._lists = None  # the plan as Python lists, for draw()

    @property
    def n_bins(self) -> int:
        """How many bins of equal activity bound the plan (see the module docstring)."""
        return self.bin_rate.size

    def draw(self, rng: np.random.Generator, out: np.ndarray) -> int:
        """Write the active trader indices of one step into ``out``; return how many.

        ``out`` must hold at least ``len(members)`` entries. This is the reference (pure
        Python) implementation; see the module docstring for the exact draws. It works on
        Python lists of the plan (made on first use): indexing numpy arrays one element at a
        time would cost several times more.
        """
        if self._lists is None:
            ptr = self.bin_ptr.tolist()
            rates = self.bin_rate.tolist()
            bins = []
            for lo, hi, c in zip(ptr, ptr[1:], rates):
                exact = bool((self.accept[lo:hi] >= 1.0).all())
                # Exponentials the bin draws per step: about one per candidate, plus one.
                expected = (hi - lo) / (c + 1.0) + 1.0 if c != ALWAYS else 0.0
                block = int(1.25 * expected) + 8 if exact and expected >= BULK_DRAWS else 0
                bins.append((lo, hi, c, exact, block))
            self._lists = (
                bins,
                self.members.tolist(),
                self.accept.tolist(),
            )
        bins, members, accept = self._lists
        exponential = rng.standard_exponential
        uniform = rng.random
        picked = []
        for lo, hi, c, exact, block in bins:
            if c == ALWAYS:
                picked.extend(members[lo:hi])
                continue
            pos = lo - 1
            last = hi - 1
            if block:
                _exact_bin_in_blocks(rng, pos, last, c, block, self.members, picked)
                continue
            while True:
                skip = exponential() * c
                if skip >= last - pos:
                    break
                pos += 1 + int(skip)
                if not exact:  # in an exact bin every accept is 1: no thinning draw
                    a = accept[pos]
                    if a < 1.0 and not uniform() < a:
                        continue
                picked.append(members[pos])
        k = len(picked)
        out[:k] = picked
        return k
