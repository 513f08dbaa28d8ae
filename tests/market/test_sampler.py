"""The activation sampler: the law it draws and its compiled twin.

``docs/model.md``, step 1: every trader i is active at a step with probability p_i,
independently of every other trader and of every other step. ``ActivationSampler.draw`` (pure
Python, the reference) and ``market.kernels.sample_active`` (``sample_rows``, the compiled
sampler, with the plan's shortcuts) must draw the same numbers in the same order, so they
give identical active sets and leave the generator in the same state.
"""

import math

import numpy as np
import pytest
from scipy import stats

from market import ActivationSampler
from market.kernels import plan_shortcuts, sample_active, sample_rows
from market.sampler import MAX_EXACT_BINS


def _many(n=300, seed=0):
    g = np.random.default_rng(seed)
    p = g.uniform(0.0, 1.0, n)
    p[:8] = [0.0, 1.0, 1e-4, 0.003, 0.26, 0.49, 0.999, 0.5]  # octave edges, tiny and near 1
    p[8::37] = 0.0
    p[9::41] = 1.0
    return p


ACTIVITIES = {
    "homogeneous": np.full(400, 0.05),
    "two_values": np.r_[np.full(150, 0.02), np.full(100, 0.3)],
    "many_values": _many(),
    "with_zero_and_one": np.r_[np.zeros(20), np.ones(15), np.full(30, 0.4), np.zeros(5)],
    "all_zero": np.zeros(50),
    "all_one": np.ones(50),
    "single_trader": np.array([0.7]),
}


def compiled_draw(sampler, rng, out):
    return sample_active(rng, sampler.members, sampler.bin_ptr, sampler.bin_rate,
                         sampler.accept, out)


#: Plans for the shortcuts of ``sample_rows``: every pairing of a bin with or without thinning
#: draws and with or without consecutive members (besides those of ACTIVITIES).
SHORTCUT_CASES = {
    **ACTIVITIES,
    # two exact bins whose members interleave: rows 0, 2, 4, ... and 1, 3, 5, ...
    "interleaved": np.tile([0.1, 0.2], 100),
    # more values than exact bins, all in one octave: one thinned bin of consecutive rows
    "one_octave": np.linspace(0.26, 0.49, MAX_EXACT_BINS + 10),
    # a thinned bin of consecutive rows behind an always-active one and inactive rows
    "mixed_blocks": np.r_[np.ones(7), np.zeros(3), np.linspace(0.3, 0.45, MAX_EXACT_BINS + 5)],
}


def _reference_shortcuts(sampler):
    ptr = sampler.bin_ptr
    exact, first = [], []
    for lo, hi in zip(ptr[:-1], ptr[1:]):
        rows = sampler.members[lo:hi]
        exact.append(bool(np.all(sampler.accept[lo:hi] >= 1.0)))
        first.append(int(rows[0]) if np.all(np.diff(rows) == 1) else -1)
    return exact, first


@pytest.mark.parametrize("name", list(SHORTCUT_CASES))
def test_the_sampler_with_shortcuts_draws_what_the_reference_draws(name):
    # Every kernel samples with sample_rows, its shortcuts worked out once: the same sets
    # from the same numbers as ActivationSampler.draw.
    p = SHORTCUT_CASES[name]
    sampler = ActivationSampler(p)
    exact, first = plan_shortcuts(sampler.members, sampler.bin_ptr, sampler.accept)
    assert (exact.tolist(), first.tolist()) == _reference_shortcuts(sampler)
    g_ref, g_new = np.random.default_rng(7), np.random.default_rng(7)
    out_ref = np.empty(p.size, dtype=np.int64)
    out_new = np.empty(p.size, dtype=np.int64)
    for _ in range(800):
        k = sampler.draw(g_ref, out_ref)
        assert sample_rows(g_new, sampler.members, sampler.bin_ptr, sampler.bin_rate,
                           sampler.accept, exact, first, out_new) == k
        assert np.array_equal(out_ref[:k], out_new[:k])
    assert g_ref.bit_generator.state == g_new.bit_generator.state


def test_the_shortcut_cases_cover_every_kind_of_bin():
    # Else the test above could pass without running a shortcut (or the path without it).
    kinds = set()
    for p in SHORTCUT_CASES.values():
        sampler = ActivationSampler(p)
        for (e, f), c in zip(zip(*_reference_shortcuts(sampler)), sampler.bin_rate):
            if c != -1.0:
                kinds.add((e, f >= 0))
    assert kinds == {(True, True), (True, False), (False, True), (False, False)}


@pytest.mark.parametrize("name", list(ACTIVITIES))
def test_compiled_twin_draws_the_same_sets(name):
    p = ACTIVITIES[name]
    sampler = ActivationSampler(p)
    g_py, g_nb = np.random.default_rng(123), np.random.default_rng(123)
    out_py = np.empty(p.size, dtype=np.int64)
    out_nb = np.empty(p.size, dtype=np.int64)
    total = 0
    for _ in range(1500):
        k_py = sampler.draw(g_py, out_py)
        k_nb = compiled_draw(sampler, g_nb, out_nb)
        assert k_py == k_nb
        assert np.array_equal(out_py[:k_py], out_nb[:k_nb])
        total += k_py
    assert g_py.bit_generator.state == g_nb.bit_generator.state
    expected = 1500 * p.sum()
    assert abs(total - expected) <= 5 * math.sqrt(1500 * (p * (1 - p)).sum()) + 1e-9


def test_plan_of_bins():
    p = ACTIVITIES["many_values"]
    sampler = ActivationSampler(p)
    assert np.unique(p[(p > 0) & (p < 1)]).size > MAX_EXACT_BINS
    # Every trader with p > 0 is a member exactly once; p = 0 never is.
    assert sorted(sampler.members.tolist()) == np.flatnonzero(p > 0).tolist()
    ptr = sampler.bin_ptr
    bins = [sampler.members[ptr[b]:ptr[b + 1]] for b in range(sampler.n_bins)]
    assert np.all(p[bins[0]] == 1.0) and sampler.bin_rate[0] < 0  # always-active bin first
    highest = [p[m].max() for m in bins[1:]]
    assert highest == sorted(highest, reverse=True)  # decreasing activity
    for m in bins:
        assert np.all(np.diff(m) > 0)  # increasing index within a bin
    for m in bins[1:]:
        # An octave bin [2**-(k+1), 2**-k): one frexp exponent per bin.
        assert np.unique(np.frexp(p[m])[1]).size == 1
    # Thinning: p_i / q below 1 for the members below their bin's top.
    assert sampler.accept.min() < 1.0
    np.testing.assert_allclose(
        sampler.accept,
        np.concatenate([p[m] / p[m].max() for m in bins]),
        rtol=0, atol=0,
    )
    for b, m in enumerate(bins[1:], start=1):
        assert sampler.bin_rate[b] == -1.0 / math.log1p(-p[m].max())

    few = ActivationSampler(ACTIVITIES["two_values"])
    assert few.n_bins == 2 and np.all(few.accept == 1.0)  # one bin per value, no thinning


def test_draw_lists_actives_in_member_order():
    p = ACTIVITIES["many_values"]
    sampler = ActivationSampler(p)
    position = np.empty(p.size, dtype=np.int64)
    position[sampler.members] = np.arange(sampler.members.size)
    rng = np.random.default_rng(4)
    out = np.empty(p.size, dtype=np.int64)
    for _ in range(200):
        k = sampler.draw(rng, out)
        assert np.all(np.diff(position[out[:k]]) > 0)


def test_no_random_numbers_when_every_activity_is_zero_or_one():
    sampler = ActivationSampler(np.r_[np.ones(5), np.zeros(5), np.ones(3)])
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    out = np.empty(13, dtype=np.int64)
    for _ in range(10):
        k = sampler.draw(rng, out)
        assert out[:k].tolist() == [0, 1, 2, 3, 4, 10, 11, 12]
    assert rng.bit_generator.state == state


# ---------------------------------------------------------------------------- the law
def simulate(p, steps, seed, pairs=()):
    """Counts per trader, active count per step, and (step-by-step) indicators of some traders."""
    sampler = ActivationSampler(p)
    rng = np.random.default_rng(seed)
    out = np.empty(p.size, dtype=np.int64)
    counts = np.zeros(p.size, dtype=np.int64)
    sizes = np.empty(steps, dtype=np.int64)
    watch = sorted({i for pair in pairs for i in pair})
    col = {i: j for j, i in enumerate(watch)}
    flags = np.zeros((steps, len(watch)), dtype=bool)
    is_on = np.zeros(p.size, dtype=bool)
    watch_idx = np.array(watch, dtype=np.int64)
    for n in range(steps):
        k = compiled_draw(sampler, rng, out)
        active = out[:k]
        counts[active] += 1
        sizes[n] = k
        if watch:
            is_on[active] = True
            flags[n] = is_on[watch_idx]
            is_on[active] = False
    return counts, sizes, flags, col


LAW_CASES = {
    "many_values": (_many(200, seed=3), 40_000),
    "two_values": (ACTIVITIES["two_values"], 40_000),
    "homogeneous": (np.full(300, 0.03), 40_000),
}


@pytest.mark.parametrize("name", list(LAW_CASES))
def test_activation_frequencies_match_the_activities(name):
    p, steps = LAW_CASES[name]
    counts, sizes, _, _ = simulate(p, steps, seed=2001)
    never, always = p == 0, p == 1
    assert np.all(counts[never] == 0)
    assert np.all(counts[always] == steps)
    mid = ~never & ~always
    mean = steps * p[mid]
    sd = np.sqrt(steps * p[mid] * (1 - p[mid]))
    z = (counts[mid] - mean) / sd
    assert np.abs(z).max() < 5.5  # a 5.5 sigma bound: about 4e-8 per trader
    # Across traders: a chi-square of the standardised counts, and their sum.
    chi2 = float((z**2).sum())
    assert stats.chi2.sf(chi2, z.size) > 1e-4, chi2
    assert stats.chi2.cdf(chi2, z.size) > 1e-4, chi2  # not suspiciously regular either
    assert abs(z.sum() / math.sqrt(z.size)) < 5

    # The number active per step is Poisson-binomial: mean sum p, variance sum p (1 - p).
    mu = p.sum()
    var = (p * (1 - p)).sum()
    kappa4 = (p * (1 - p) * (1 - 6 * p * (1 - p))).sum()  # fourth cumulant
    assert abs(sizes.mean() - mu) < 5 * math.sqrt(var / steps)
    se_var = math.sqrt((kappa4 + 2 * var**2) / steps)  # Var of the sample variance
    assert abs(sizes.var(ddof=1) - var) < 5 * se_var


def test_traders_and_steps_are_independent():
    p = _many(200, seed=3)
    # Same bin, neighbouring bins, far apart, thinned members, a trader with p = 1.
    order = np.argsort(p)
    pairs = [(4, 5), (int(order[120]), int(order[121])), (int(order[60]), int(order[190])),
             (7, 12), (1, 4), (3, 199)]
    steps = 60_000
    counts, _, flags, col = simulate(p, steps, seed=77, pairs=pairs)
    for i, j in pairs:
        both = float((flags[:, col[i]] & flags[:, col[j]]).mean())
        q = p[i] * p[j]
        assert abs(both - q) < 5 * math.sqrt(q * (1 - q) / steps) + 1e-12, (i, j, both, q)
    # Across steps: active at n and n+1 with probability p_i^2.
    for i in col:
        f = flags[:, col[i]]
        again = float((f[:-1] & f[1:]).mean())
        q = p[i] ** 2
        # Overlapping pairs: the variance is at most about 3x the independent one.
        assert abs(again - q) < 5 * math.sqrt(3 * q * (1 - q) / (steps - 1)) + 1e-12, i



@pytest.mark.parametrize("bulk_from", [1, None])
@pytest.mark.parametrize("activity", [
    np.full(40, 0.5),                                    # one bin, often past its first block
    np.concatenate([np.full(3000, 0.01), np.full(500, 0.3), np.full(20, 1.0)]),
    np.repeat([0.9, 0.6, 0.2, 0.05], 60),                # exact bins of distinct values
])
def test_block_draws_equal_one_at_a_time_draws(monkeypatch, activity, bulk_from):
    """Bins without thinning walked in numpy blocks draw exactly what the compiled loop does."""
    import market.sampler as module

    if bulk_from is not None:  # every exact bin in blocks, also small ones that overrun them
        monkeypatch.setattr(module, "BULK_DRAWS", bulk_from)
    sampler = ActivationSampler(activity)
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    out_a = np.empty(activity.size, dtype=np.int64)
    out_b = np.empty(activity.size, dtype=np.int64)
    overran = 0
    for _ in range(3000):
        k = sampler.draw(a, out_a)
        j = sample_active(b, sampler.members, sampler.bin_ptr, sampler.bin_rate, sampler.accept,
                          out_b)
        assert k == j and np.array_equal(out_a[:k], out_b[:j])
        blocks = [entry[4] for entry in sampler._lists[0] if entry[4]]
        overran += bool(blocks) and k >= min(blocks)
    assert a.bit_generator.state == b.bit_generator.state
    if bulk_from is not None and activity.size == 40:
        assert overran > 0  # the path that draws a second block was taken
