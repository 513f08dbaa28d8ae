"""Compiled (numba) kernels: the activation sampler and everything that draws with it.

Each function here restates, for speed, a rule whose reference lives in plain Python:
:func:`sample_rows` is :meth:`market.sampler.ActivationSampler.draw`, :func:`run_market` is
``FarmerModel._step`` repeated, and the Lyapunov kernels apply the homogeneous part of the
aggregate law of ``docs/model.md``. The tests hold each pair equal (to the bit, or to a dense
numpy reference at rounding level). Compiled with ``cache=True`` (a second process reuses the
machine code) and without ``fastmath``, so floating-point operations happen in the order
written.

Why one file: numba checks a cached function against the time stamp of its own source file
only, not of the functions it calls. A kernel in another file that calls
:func:`sample_rows` would keep running a stale copy of the sampler from its cache after the
sampler changed, silently. Keeping every caller of the sampler here makes any change to the
sampler invalidate all of them.

Lyapunov kernels
----------------
Compiled (numba) kernels of :mod:`analysis.lyapunov`: the tangent dynamics of the market.

The homogeneous part of the aggregate law (``docs/model.md``, paper section 2.5),

    r_{n+1} = -(alpha^vi_n - alpha^tf_n) r_n - sum_theta A_n(theta) r_{n-theta},

is the random companion map ``X_{n+1} = J(n) X_n`` on the window
``X_n = (r_{n-theta_max}, ..., r_n)``. Applying ``J(n)`` shifts the window by one and computes
one new component, so both kernels keep the window as a ring buffer and spend, per step, the
cost of drawing the active set (:func:`sample_rows`, the engine's own sampler with the
shortcuts of :func:`plan_shortcuts`, fed the same numpy Generator) plus one multiply-add per
active trader. By linearity
``sum_theta A_n(theta) r_{n-theta}`` is accumulated trader by trader, so ``A_n`` is never
materialised and nothing costs O(theta_max) per step.

Compiled with ``cache=True`` and without ``fastmath``: the arithmetic is done in the order
written, which is what lets ``tests/analysis/test_lyapunov.py`` hold these kernels to a dense
numpy reference at rounding level.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

ALWAYS = -1.0  # market.sampler.ALWAYS


@nb.njit(cache=True)
def plan_shortcuts(members, bin_ptr, accept):
    """``(exact, first)`` of a sampler plan, one entry per bin: whether the bin makes no
    thinning draws (every ``accept`` is 1), and the first row of a bin whose members are the
    consecutive rows ``first, first + 1, ...`` (-1 otherwise). What ``FarmerModel`` passes to
    :func:`run_market` as ``plan.exact`` and ``plan.first``; O(members) once per call."""
    n_bins = bin_ptr.size - 1
    exact = np.ones(n_bins, dtype=np.bool_)
    first = np.full(n_bins, -1, dtype=np.int64)
    for b in range(n_bins):
        lo = bin_ptr[b]
        hi = bin_ptr[b + 1]
        consecutive = hi > lo
        for j in range(lo, hi):
            if accept[j] < 1.0:
                exact[b] = False
            if j > lo and members[j] != members[j - 1] + 1:
                consecutive = False
        if consecutive:
            first[b] = members[lo]
    return exact, first


@nb.njit(cache=True, inline="always")
def sample_rows(rng, members, bin_ptr, bin_rate, accept, exact, first, out):
    """The compiled sampler: :meth:`ActivationSampler.draw`'s draws in the same order and the
    same active set (``tests/market/test_sampler.py``), with the shortcuts of
    :func:`plan_shortcuts`: no load of ``accept`` in an exact bin, no load of ``members`` in a
    bin of consecutive rows (5.6 instead of 7.5 ns per active trader without them, on the
    paper's critical population: 10^4 traders at p = 0.01, in-process, 2026-12-18)."""
    k = 0
    for b in range(bin_rate.size):
        lo = bin_ptr[b]
        hi = bin_ptr[b + 1]
        c = bin_rate[b]
        if c == ALWAYS:
            for j in range(lo, hi):
                out[k] = members[j]
                k += 1
            continue
        thinned = not exact[b]
        base = first[b]
        pos = lo - 1
        while True:
            skip = rng.standard_exponential() * c
            if skip >= hi - 1 - pos:
                break
            pos += 1 + int(skip)
            if thinned:
                a = accept[pos]
                if a < 1.0:
                    if not rng.random() < a:
                        continue
            out[k] = base + (pos - lo) if base >= 0 else members[pos]
            k += 1
    return k


@nb.njit(cache=True)
def sample_active(rng, members, bin_ptr, bin_rate, accept, out):
    """Compiled :meth:`ActivationSampler.draw`: same draws, same order, same result.

    :func:`sample_rows` with the plan's shortcuts worked out here (O(members) a call): for
    one draw, or for tests; a loop of draws works them out once and calls
    :func:`sample_rows`."""
    exact, first = plan_shortcuts(members, bin_ptr, accept)
    return sample_rows(rng, members, bin_ptr, bin_rate, accept, exact, first, out)


@nb.njit(cache=True)
def sample_stream(stream, cursor, members, bin_ptr, bin_rate, first, out):
    """:func:`sample_rows` for a plan without thinning draws, its exponentials read from
    ``stream[cursor:]`` instead of drawn: the same active set as from a generator whose next
    exponentials are those. Returns ``(k, cursor after)``, the cursor -1 if the stream ran
    out (``out`` is then incomplete). Its loop is :func:`sample_rows`'s with the draw
    replaced by a read (``first`` as there); ``tests/market/test_lyapunov.py`` holds the two
    to the same sets."""
    k = 0
    for b in range(bin_rate.size):
        lo = bin_ptr[b]
        hi = bin_ptr[b + 1]
        c = bin_rate[b]
        if c == ALWAYS:
            for j in range(lo, hi):
                out[k] = members[j]
                k += 1
            continue
        base = first[b]
        pos = lo - 1
        while True:
            if cursor == stream.size:
                return k, -1
            # Unsigned indices: numba adds, for every signed index, code that wraps a
            # negative one around, and these are never negative.
            skip = stream[nb.uint64(cursor)] * c
            cursor += 1
            if skip >= hi - 1 - pos:
                break
            pos += 1 + int(skip)
            out[nb.uint64(k)] = base + (pos - lo) if base >= 0 else members[nb.uint64(pos)]
            k += 1
    return k, cursor


@nb.njit(cache=True)
def fill_exponentials(rng, out):
    """``out[j] = rng.standard_exponential()`` in order: the numbers of numpy's
    ``rng.standard_exponential(out.size)``, at the compiled sampler's cost per draw."""
    for j in range(out.size):
        out[j] = rng.standard_exponential()


@nb.njit(cache=True)
def active_capital_draws(rng, members, bin_ptr, bin_rate, accept, alpha, n_samples, out, buf):
    """``out[j]`` = sum of ``alpha`` over the active set of draw ``j`` (for ``analysis.kesten``)."""
    exact, first = plan_shortcuts(members, bin_ptr, accept)
    for j in range(n_samples):
        k = sample_rows(rng, members, bin_ptr, bin_rate, accept, exact, first, buf)
        total = 0.0
        for t in range(k):
            total += alpha[buf[t]]
        out[j] = total


# The per-kind tally of run_market: a value trader adds 1, a trend trader TALLY_ONE_TREND.
TALLY_SHIFT = np.uint64(32)
TALLY_ONE_TREND = np.uint64(1) << TALLY_SHIFT
TALLY_VALUE_MASK = TALLY_ONE_TREND - np.uint64(1)

#: How many draws after its row's prefetch :func:`run_market` computes a sampled trader's
#: order when it is given a depth (see there): enough draws to cover a trip to memory.
PIPELINE_DEPTH = 64
#: The smallest number of sampler members for which ``FarmerModel`` gives :func:`run_market`
#: a depth: below it the book is in the cache, and the order loop of its own is as fast.
PIPELINE_MIN_MEMBERS = 1 << 16


def pipeline_depth(n_members: int):
    """The depth :func:`run_market` is given for a plan of ``n_members`` sampler members and
    no declared strategies: :data:`PIPELINE_DEPTH` from :data:`PIPELINE_MIN_MEMBERS` on, None
    below (both read at the call, so that a test can lower them)."""
    return PIPELINE_DEPTH if n_members >= PIPELINE_MIN_MEMBERS else None


#: With a depth, the fills of a step with at least this many sampled traders prefetch the row
#: :data:`FILL_PREFETCH_AHEAD` fills ahead: 8192 rows are 512 KB, this development machine's
#: L2 cache per core, beyond which the rows read in the order loop are no longer all there
#: when the fills come back to them.
FILL_PREFETCH_ROWS = 8192
#: How many fills ahead the fills of a large step prefetch (see :data:`FILL_PREFETCH_ROWS`).
FILL_PREFETCH_AHEAD = 32

# Status codes returned by run_market.
DONE = 0
DIVERGED_RET = 1
DIVERGED_PRICE = 2
NEED_SPACE = 3

@intrinsic
def prefetch_row(typingctx, arr, row):
    """Ask the CPU to fetch row ``row`` of the 2-D array ``arr`` into cache, for writing.

    A hint only (LLVM's ``llvm.prefetch``): it changes no value. The engine issues it while it
    draws the active set, so that the traders' rows arrive while the generator is working.
    """
    sig = types.void(arr, row)
    return sig, _prefetch_codegen(None)


def _prefetch_codegen(col_arg):
    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        if col_arg is None:
            col = context.get_constant(types.intp, 0)
        else:
            col = context.cast(builder, args[col_arg], signature.args[col_arg], types.intp)
        row = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = cgutils.get_item_pointer2(
            context, builder, data=ary.data, shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides), layout=aryty.layout,
            inds=[row, col], wraparound=False,
        )
        bytes_ptr = builder.bitcast(ptr, ir.IntType(8).as_pointer())
        opaque = getattr(bytes_ptr.type, "is_opaque", False)
        name = "llvm.prefetch.p0" if opaque else "llvm.prefetch.p0i8"
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [bytes_ptr.type, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, name)
        builder.call(fn, [bytes_ptr, i32(1), i32(3), i32(1)])  # write, keep, data cache
        return context.get_dummy_value()

    return codegen


# Columns of the trader book's rows (agents.book.FIELDS), restated for the kernel.
_CAPITAL, _LAG, _STRATEGY, _HOLDINGS, _CASH, _LAST_ORDER, _ACTIVATIONS, _LAST_STEP = range(8)

#: Strategy kind codes of ``BookArrays.kind`` (which count of active traders a strategy adds
#: to): ``KIND_VALUE`` to ``active_value``, ``KIND_TREND`` to ``active_trend``, any other to
#: ``active_other``.
KIND_VALUE, KIND_TREND, KIND_OTHER = 0, 1, 2


# The records the market kernel receives (numba passes namedtuples of arrays and scalars as
# one argument each, so that a new strategy or capital rule adds a field, not arguments).
#: The activation sampler's plan (``market.sampler.ActivationSampler``): ``members``,
#: ``bin_ptr``, ``bin_rate``, ``accept``, and per bin ``exact`` (no thinning draws) and
#: ``first`` (>= 0: the bin's members are the consecutive rows first, first + 1, ...).
SamplerPlan = namedtuple("SamplerPlan", "members bin_ptr bin_rate accept exact first")
#: The trader book (``agents.book.TraderBook``): ``rec`` its rows, ``coef`` each strategy's
#: ``(a_r, a_eta, a_lag)``, ``kind`` each strategy's kind code, ``alive`` and ``swept`` the
#: whole storage of those columns, ``n_rows`` the rows in use.
BookArrays = namedtuple("BookArrays", "rec coef kind alive swept n_rows ext declared")
#: What a declared strategy's rule sees (``agents.strategies``; the same fields as
#: ``agents.state.MarketState`` on the agent engine): ``step`` ``n``, ``price``, ``value``,
#: ``ret``, ``eta`` at time ``n``, the series storages ``prices``, ``values``, ``returns``
#: (entry ``k - 1`` is time ``k``) and the model's generator ``rng``.
RuleMarket = namedtuple("RuleMarket", "step price value ret eta prices values returns rng")
#: The market maker and the fundamental: ``liquidity``, ``price_noise``, ``value_noise``,
#: and the divergence ``threshold``.
MarketParams = namedtuple("MarketParams", "liquidity price_noise value_noise threshold")
#: The series columns, whole storage (row ``n`` is step ``n + 1``), as ``market.collector``;
#: then ``volume``, the traded volume ``sum_i |omega_i|`` of each step (whole storage, as
#: ``FarmerModel(record_volume=True)`` keeps it), or an empty array when it is not recorded.
SeriesArrays = namedtuple(
    "SeriesArrays",
    "price value ret mispricing net_order eta xi active_value active_trend active_other "
    "volume")
#: Recorded active sets (``market.collector.ActiveSets``): ``on``, ``ptr``, ``indices``.
ActiveRecord = namedtuple("ActiveRecord", "on ptr indices")
#: The capital rule (``market.capital``): ``code`` (0 constant, 1 reinvest), ``rate``,
#: ``every``, ``cap``; the ledger's ``maker`` (the market maker's cash, shape (1,)) and
#: ``counters`` ([recorder rows used, traders ruined]); the recorder's ``steps``, ``total``
#: and ``solvent``.
CapitalArrays = namedtuple("CapitalArrays",
                           "code rate every cap maker counters steps total solvent")


def book_arrays(book) -> BookArrays:
    """The record of a ``TraderBook`` the kernels take (whole storages: no copies)."""
    return BookArrays(book.rec, book.coef, book.strategy_kind, book.alive_store,
                      book.swept_store, book.n, book.ext, book.declared)


@nb.njit(cache=True)
def position_order(sid, i, rec, ext, market, capital):
    """The order of row ``i`` of declared strategy ``sid``: none in this module.

    :func:`run_market` as written here runs markets without declared strategies (their
    ``book.declared`` is all False, so this is never called). ``market.rules`` generates, for
    a market's set of declared strategies, a module that defines this function (calling each
    strategy's compiled rule) and then the same ``run_market`` source, which calls it.
    """
    return 0.0


@nb.njit(cache=True, inline="always")
def declared_strategy(sid):
    """Whether strategy ``sid`` is a declared one: none in this module.

    ``market.rules`` generates this function with the market's declared strategy ids, as
    comparisons with constants: the order loop asks it for every active trader, and a
    comparison costs no load (the flag array ``book.declared`` took 0.5 ns per trader-step
    more on the Farmer-Joshi Table 1 market, measured 2026-12-18).
    """
    return False


@nb.njit(cache=True, inline="always")
def book_fill(rec, i, omega, price, step):
    """Book a fill of ``omega`` at the log price ``price`` on row ``i`` at ``step``.

    The one fill booking of the package (``agents.book``, "Money, in log units"), used by both
    engines: ``holdings += omega``, ``cash -= omega * price``, the last order, one more
    activation and the step. :func:`run_market` books the fills of its always-active block in
    two parts, :func:`book_ledger` at every step and :func:`settle_block` once a call, which
    leave the rows as this function at every step would.
    """
    book_ledger(rec, i, omega, price)
    rec[i, _LAST_ORDER] = omega
    rec[i, _ACTIVATIONS] += 1.0
    rec[i, _LAST_STEP] = step


@nb.njit(cache=True, inline="always")
def book_ledger(rec, i, omega, price):
    """The part of :func:`book_fill` that changes from step to step: holdings and cash."""
    rec[i, _HOLDINGS] += omega
    rec[i, _CASH] -= omega * price


@nb.njit(cache=True, inline="always")
def book_block(rec, base0, n_block, orders, price):
    """:func:`book_ledger` of ``orders[j]`` at ``price`` on each row ``base0 + j``,
    ``j < n_block``."""
    for j in range(n_block):
        book_ledger(rec, nb.uint64(base0 + j), orders[j], price)


@nb.njit(cache=True, inline="always")
def settle_block(rec, base0, n_block, orders, done, last_step):
    """The rest of :func:`book_fill` for rows ``base0 .. base0 + n_block - 1``, filled (with
    :func:`book_ledger`) at each of the ``done >= 1`` steps up to ``last_step``: the last
    order ``orders[j]`` (that of step ``last_step``), ``done`` more activations (one addition
    of the integer ``done``, exact in float64 as ``done`` additions of 1 are, below 2**53) and
    the step."""
    extra = float(done)
    for j in range(n_block):
        i = nb.uint64(base0 + j)
        rec[i, _LAST_ORDER] = orders[j]
        rec[i, _ACTIVATIONS] += extra
        rec[i, _LAST_STEP] = last_step


@nb.njit(cache=True)
def run_market(rng, plan, book, params, state, counters, steps, series, record, scratch,
               capital, depth):
    """Compiled twin of ``FarmerModel._step`` repeated up to ``steps`` times.

    Restates, operation for operation, ``LinearTrader.order_rule``, ``MarketMaker.net`` and
    ``impact`` and the fill (:func:`book_fill`); the random draws are those of the module
    docstring of ``market.model``, in that order. The activation sampler is
    :func:`sample_rows` inlined (same draws, same order), with its two shortcuts that save a
    memory access per candidate: ``plan.exact[b]`` says that bin ``b`` makes no thinning
    draws, and ``plan.first[b] >= 0`` that its members are consecutive rows. ``book.rec`` is
    the trader book's row array: one 64-byte row per trader holds everything a step reads and
    writes for it, so an active trader costs one cache line.

    ``depth`` None or an integer >= 1 (see :data:`PIPELINE_DEPTH`): with an integer, the
    kernel computes each sampled trader's order inside the sampling loop, ``depth`` draws
    after it prefetched the trader's row, instead of in a loop of its own once the active set
    is drawn. The row has then arrived from memory, and its order is computed while the
    generator draws the next ones. The orders and their sum are the same, in the same order:
    this changes no value. It is for books much larger than the cache, and only for markets
    without declared strategies (a rule may draw from ``rng``, which would then interleave
    with the sampler's draws); the always-active block is then sampled as any bin. ``None``
    and an integer are two types, so numba compiles (and caches) one kernel for each, each
    without the other's code.

    ``state`` holds ``[price, value, ret, eta, xi, net_order, inventory]`` and ``counters``
    ``[steps done so far, entries of record.indices used]``; both are updated in place when
    the kernel returns, so that the caller can commit from them whatever interrupts it. Series
    row ``n`` (0-based; row n is step n + 1) is written for each step done. ``scratch`` is
    ``(active, orders)``, buffers of at least one entry per sampler member. Returns the status;
    on a divergence the offending step is done and recorded, then the run stops.

    The rows of a first bin of always-active traders on consecutive rows (the "block") are
    booked as :func:`book_fill` at every step would book them, but not at the same moment:
    a block row's holdings and cash take the fill of step ``n`` just before its order of
    step ``n + 1`` is computed, or before a capital sweep, and its last order, activations
    and last step are written once, when the kernel returns. Within a call they are
    therefore not current (nothing in the kernel reads them); when it returns, by any exit,
    the book is that of the steps done. ``tests/market/test_always_active.py`` holds this to
    the agent engine to the bit.

    A trader of a declared strategy (``declared_strategy(sid)``, generated from
    ``book.declared``) orders what ``position_order(sid, i, rec, ext, market, c_i)``
    returns, ``market`` being the :data:`RuleMarket` of time ``n``; its rule may draw from
    ``rng`` (noise traders), in the order of the active set, after the sampler and before
    ``xi``.

    A trader whose capital is 0 orders exactly 0.0 (whatever its rule): under a capital rule
    that is a ruined trader. Each step also books the market maker's side,
    ``capital.maker[0] += net * p_{n+1}`` (its cash, in log units). With ``capital.code == 1``
    (reinvestment), after every step whose number is a multiple of ``capital.every`` the
    capitals are updated and recorded by :func:`sweep_capital`; the caller has reserved a
    recorder row for each such step.
    """
    rec = book.rec
    coef = book.coef
    kind = book.kind
    members = plan.members
    bin_ptr = plan.bin_ptr
    bin_rate = plan.bin_rate
    accept = plan.accept
    liquidity = params.liquidity
    price_noise = params.price_noise
    value_noise = params.value_noise
    threshold = params.threshold
    ret_s = series.ret
    active, orders = scratch
    price = state[0]
    value = state[1]
    r = state[2]
    eta = state[3]
    xi = state[4]
    net = state[5]
    inventory = state[6]
    start = counters[0]
    rec_used = counters[1]
    n_members = members.size
    n_bins = bin_rate.size
    n_strategies = coef.shape[0]
    base_x = np.empty(max(n_strategies, 1))
    lag_coef = np.empty(max(n_strategies, 1))
    for t in range(n_strategies):
        lag_coef[t] = coef[t, 2]
    record_volume = series.volume.size > 0
    ext = book.ext
    declared = book.declared
    has_declared = False
    for t in range(declared.size):
        if declared[t]:
            has_declared = True
    # Before the first step, so that the record has one type for the whole function.
    view = RuleMarket(start, price, value, r, eta, series.price, series.value, ret_s, rng)
    # A first bin of always-active traders is the same prefix of the active set at every
    # step: its counts by kind are counted once here, and if its members are the consecutive
    # rows base0, base0 + 1, ... (n_direct of them) the loops below compute their rows
    # instead of reading them from `active` (which the sampler then leaves unwritten there).
    n_always = 0
    base0 = -1
    if n_bins > 0 and bin_rate[0] == ALWAYS:
        n_always = bin_ptr[1] - bin_ptr[0]
        base0 = plan.first[0]
    n_direct = n_always if base0 >= 0 and depth is None else 0
    if depth is not None and (has_declared or depth < 1):
        raise ValueError("run_market: depth needs a market without declared strategies and "
                         "an integer >= 1")
    # The active traders of each kind are counted in one integer a step: each active trader
    # adds its strategy's `tally`, 1 for a value strategy and 2**32 for a trend strategy, so
    # that the low 32 bits count the first and the high bits the second. One addition and no
    # branch per trader: 1.32 instead of 1.37 us a step on the paper's critical population
    # (10^4 traders at p = 0.01, in-process, medians of 5, 2026-12-18). Exact while fewer
    # than 2**32 traders are active in a step, which a book below 2**32 rows guarantees.
    if n_members >= TALLY_ONE_TREND:
        raise ValueError("the compiled engine counts active traders in 32 bits: "
                         "a book must have fewer than 2**32 sampler members")
    tally = np.zeros(max(n_strategies, 1), dtype=np.uint64)
    for t in range(n_strategies):
        if kind[t] == KIND_VALUE:
            tally[t] = 1
        elif kind[t] == KIND_TREND:
            tally[t] = TALLY_ONE_TREND
    # The direct rows' tally is the same at every step (the loop over them does not count).
    always_tally = nb.uint64(0)
    for t in range(n_direct):
        always_tally += tally[int(rec[base0 + t, _STRATEGY])]
    status = DONE
    done = 0
    # The always-active block's fills are not booked after the price update as the others
    # are but in the next step's order loop, row by row just before the row's order (the only
    # read of its holdings: a rule reads its own row), so that each of its rows is visited
    # once a step instead of twice; and of the five fields of a fill only holdings and cash
    # are booked at each step, the other three (the last order, the activations and the step,
    # which nothing in the kernel reads) once, at the return (settle_block). 3.8 instead of
    # 4.7 ns per trader-step on the Farmer-Joshi Table 1 market (in-process, medians of 9,
    # 2026-12-18, machine not idle). `pending`: the block's holdings and cash do not hold the
    # last step's fill yet; it is booked in the next order loop, or before a capital sweep
    # (which reads them), or at the return, whichever comes first.
    pending = False
    for s in range(steps):
        if record.on and rec_used + n_members > record.indices.size:
            status = NEED_SPACE
            break
        n = start + s  # steps done before this one
        step = n + 1
        # a_r r_n + a_eta eta_n is the same for every trader of a strategy: computed once.
        for t in range(n_strategies):
            base_x[t] = coef[t, 0] * r + coef[t, 1] * eta
        net = 0.0
        vol = 0.0
        counted = always_tally
        # Sampling first, into `active`: this loop is RNG-bound, and the order loop after it
        # has independent loads per trader, so the memory system can serve many at once.
        k = 0
        j_next = n_direct  # with a depth: the next entry of `active` whose order is due
        for b in range(n_bins):
            lo = bin_ptr[b]
            hi = bin_ptr[b + 1]
            c = bin_rate[b]
            base = plan.first[b]  # >= 0: the bin's members are the rows base, base + 1, ...
            if c == ALWAYS:
                # Indices cast to unsigned here and below: numba adds, for every signed
                # index, code that wraps a negative one around, and these are never negative.
                if b > 0 or n_direct == 0:
                    for t in range(hi - lo):
                        active[nb.uint64(k + t)] = members[nb.uint64(lo + t)]
                k += hi - lo
                continue
            exact = plan.exact[b]
            pos = lo - 1
            while True:
                skip = rng.standard_exponential() * c
                if skip >= hi - 1 - pos:
                    break
                pos += 1 + int(skip)
                if not exact:
                    a = accept[pos]
                    if a < 1.0:
                        if not rng.random() < a:
                            continue
                if base >= 0:
                    i = base + (pos - lo)
                else:
                    i = members[pos]
                prefetch_row(rec, i)
                active[k] = i
                k += 1
                if depth is not None and k - j_next > depth:
                    # The order statement of the order loop below, for a linear strategy,
                    # written out again: as one inline="always" function called from both
                    # places it made the kernel 1.75x slower at 10^4 traders (in-process,
                    # medians of 7, 2026-12-18).
                    j = nb.uint64(j_next)
                    i = nb.uint64(active[j])
                    sid = nb.uint64(int(rec[i, _STRATEGY]))
                    c_i = rec[i, _CAPITAL]
                    x = base_x[sid]
                    a_lag = lag_coef[sid]
                    if a_lag != 0.0:
                        back = n - int(rec[i, _LAG])
                        past = ret_s[back - 1] if back >= 1 else 0.0
                        x += a_lag * past
                    omega = 0.0 if c_i == 0.0 else c_i * x
                    net += omega
                    vol += abs(omega)
                    counted += tally[sid]
                    orders[j] = omega
                    j_next += 1
        if has_declared:
            view = RuleMarket(n, price, value, r, eta, series.price, series.value, ret_s, rng)
        # The order statement twice, once for the consecutive always-active rows and once for
        # the rest: each loop then holds fewer values in registers than one loop over both
        # (4.6 instead of 5.05 ns per trader-step on the Farmer-Joshi Table 1 market,
        # measured 2026-12-18); the engine-equality tests hold the copies to the bit.
        for t in range(n_direct):
            u = nb.uint64(t)  # unsigned, as the row indices: no wrap-around code
            i = nb.uint64(base0 + t)
            if pending:
                book_ledger(rec, i, orders[u], price)
            sid = nb.uint64(int(rec[i, _STRATEGY]))
            c_i = rec[i, _CAPITAL]
            if declared_strategy(sid):
                # Written so (not as the conditional expression of the loop below, which
                # means the same), the compiler lays the rule out as the path that does not
                # jump: 3.7 instead of 3.8 ns per trader-step (Table 1 market, in-process,
                # medians of 9, 2026-12-18).
                if c_i != 0.0:
                    omega = position_order(sid, i, rec, ext, view, c_i)
                else:
                    omega = 0.0
            else:
                x = base_x[sid]
                a_lag = lag_coef[sid]
                if a_lag != 0.0:
                    back = n - int(rec[i, _LAG])
                    past = ret_s[back - 1] if back >= 1 else 0.0
                    x += a_lag * past
                omega = 0.0 if c_i == 0.0 else c_i * x
            net += omega
            vol += abs(omega)
            orders[u] = omega
        for j in range(j_next, k):
            i = nb.uint64(active[j])
            sid = nb.uint64(int(rec[i, _STRATEGY]))
            c_i = rec[i, _CAPITAL]
            if declared_strategy(sid):
                omega = 0.0 if c_i == 0.0 else position_order(sid, i, rec, ext, view, c_i)
            else:
                x = base_x[sid]
                a_lag = lag_coef[sid]
                if a_lag != 0.0:
                    back = n - int(rec[i, _LAG])
                    past = ret_s[back - 1] if back >= 1 else 0.0
                    x += a_lag * past
                omega = 0.0 if c_i == 0.0 else c_i * x
            net += omega
            vol += abs(omega)
            counted += tally[sid]
            orders[j] = omega
        if price_noise > 0:
            xi = price_noise * rng.standard_normal()
        else:
            xi = 0.0
        inventory -= net
        r = net / liquidity + xi
        if value_noise > 0:
            eta = value_noise * rng.standard_normal()
        else:
            eta = 0.0
        price = price + r
        value = value + eta
        # Fills in reverse order (each writes its own row only, so the order changes no
        # value): the rows the order loop read last are still in the cache, and the next
        # order loop starts with the rows filled last. The always-active block's are pending.
        n_fill = k - n_direct
        if depth is not None and n_fill >= FILL_PREFETCH_ROWS:
            # Sparse rows of a large book, more of them than the L2 cache holds: prefetched
            # FILL_PREFETCH_AHEAD fills ahead, 0.934x the time of a step at 10^6 traders
            # (10^4 fills a step; in-process, medians of 15, 2026-12-18), but 1.016x with
            # 2,000 fills and 1.007x with 5,000 (medians of 11). Not without a depth: on a
            # dense active set (10^4 of 2 x 10^4 rows), which the hardware prefetches
            # itself, 1.05x.
            for t in range(n_fill):
                j = k - 1 - t
                if t + FILL_PREFETCH_AHEAD < n_fill:
                    prefetch_row(rec, active[nb.uint64(j - FILL_PREFETCH_AHEAD)])
                book_fill(rec, nb.uint64(active[j]), orders[j], price, step)
        else:
            for t in range(n_fill):
                j = k - 1 - t
                book_fill(rec, nb.uint64(active[j]), orders[j], price, step)
        pending = True
        capital.maker[0] += net * price
        series.price[n] = price
        series.value[n] = value
        ret_s[n] = r
        series.mispricing[n] = price - value
        series.net_order[n] = net
        series.eta[n] = eta
        series.xi[n] = xi
        n_vi = nb.int64(counted & TALLY_VALUE_MASK)
        n_tf = nb.int64(counted >> TALLY_SHIFT)
        series.active_value[n] = n_vi
        series.active_trend[n] = n_tf
        series.active_other[n] = k - n_vi - n_tf
        if record_volume:
            series.volume[n] = vol
        if record.on:
            for j in range(k):
                record.indices[rec_used + j] = base0 + j if j < n_direct else active[j]
            rec_used += k
            record.ptr[n + 1] = rec_used
        if capital.code == 1 and step % capital.every == 0:
            if pending:
                book_block(rec, base0, n_direct, orders, price)
                pending = False
            sweep_capital(book, price, capital, step)
        done += 1
        if not (math.isfinite(r) and abs(r) <= threshold):
            status = DIVERGED_RET
            break
        if not (math.isfinite(price) and abs(price) <= threshold):
            status = DIVERGED_PRICE
            break
    # Every exit (all steps done, NEED_SPACE, a divergence) passes here: the always-active
    # block's last fill, and what its rows' fills at every step done would have written.
    if pending:
        book_block(rec, base0, n_direct, orders, price)
    if done > 0:
        settle_block(rec, base0, n_direct, orders, done, start + done)
    state[0] = price
    state[1] = value
    state[2] = r
    state[3] = eta
    state[4] = xi
    state[5] = net
    state[6] = inventory
    counters[0] = start + done
    counters[1] = rec_used
    return status


@nb.njit(cache=True)
def rule_orders(rng, members, bin_ptr, bin_rate, accept, exact, first, rows, rec, coef, ext,
                n, price, value, r, eta, prices, values, returns, orders):
    """One step's active set and orders at time ``n``: the agent engine's one compiled call a
    step when every rule in the market is compiled (``FarmerModel._step``).

    Draws the active set into ``rows`` (:func:`sample_rows` with the plan's shortcuts
    ``exact`` and ``first``, :func:`plan_shortcuts`: the draws of
    :meth:`ActivationSampler.draw`), then, for each active row in order, its order into
    ``orders``: the order loop of :func:`run_market` operation for operation (a linear
    strategy's ``c_i (a_r r_n + a_eta eta_n + a_lag r_{n - theta_i})``, a declared strategy's
    ``position_order``, whose rule may draw from ``rng`` in the order of ``rows``, 0 for a
    trader with capital 0). Returns ``(k, net)``: the number of active traders and their net
    order, summed one by one in the order of ``rows`` (as ``MarketMaker.net`` sums).
    ``market.rules`` generates the same function with the market's ``position_order``.

    The order statement is written here and in :func:`run_market` (twice there) rather than in
    a shared function: with one (numba ``inline="always"`` or LLVM inlining) the compiled
    engine took 2.5 instead of 1.4 us a step at 10^4 traders and 413 instead of 220 at 10^6
    (measured 2026-12-17); the engine-equality tests hold the copies to the bit.
    """
    k = sample_rows(rng, members, bin_ptr, bin_rate, accept, exact, first, rows)
    view = RuleMarket(n, price, value, r, eta, prices, values, returns, rng)
    net = 0.0
    for j in range(k):
        i = rows[j]
        sid = int(rec[i, _STRATEGY])
        c_i = rec[i, _CAPITAL]
        if declared_strategy(sid):
            omega = 0.0 if c_i == 0.0 else position_order(sid, i, rec, ext, view, c_i)
        else:
            x = coef[sid, 0] * r + coef[sid, 1] * eta
            a_lag = coef[sid, 2]
            if a_lag != 0.0:
                back = n - int(rec[i, _LAG])
                past = returns[back - 1] if back >= 1 else 0.0
                x += a_lag * past
            omega = 0.0 if c_i == 0.0 else c_i * x
        orders[j] = omega
        net += omega
    return k, net


@nb.njit(cache=True)
def sweep_capital(book, price, capital, step):
    """Reinvest every live trader's P&L since the last sweep into its capital, and record.

    The rule of :class:`market.capital.Reinvest`, shared by both engines (the agent engine
    calls this function itself). For each live row ``i`` in increasing order, with ``P`` its
    cumulative P&L ``h_i p + cash_i`` now and ``S = swept[i]`` its P&L at the previous sweep:
    ``d = P - S``, ``swept[i] = P``, and if ``c_i > 0``:
    ``c_i <- min(c_i + rate * d, cap)``, floored at 0. Zero capital is absorbing (a ruined
    trader orders 0 from then on; a non-finite capital counts as ruined too), and each trader
    that reaches it adds 1 to ``capital.counters[1]``.

    Row ``capital.counters[0]`` of the recorder gets the step, and per strategy id the total
    capital of the live traders (``capital.total``) and how many have capital > 0
    (``capital.solvent``); then ``capital.counters[0]`` is incremented.
    """
    rec = book.rec
    alive = book.alive
    swept = book.swept
    counters = capital.counters
    total = capital.total
    solvent = capital.solvent
    rate = capital.rate
    cap = capital.cap
    row = counters[0]
    n_strategies = total.shape[1]
    for t in range(n_strategies):
        total[row, t] = 0.0
        solvent[row, t] = 0
    ruined = 0
    # The totals of the strategy of the current run of rows are kept in registers and stored
    # when the strategy changes: the same additions in the same order as `total[row, sid] +=
    # c` row by row, without chaining every row through a store and a load of one address
    # (the sweep of the paper's 10^4 traders took about 40 us that way, 2026-12-18).
    sid_run = -1
    total_run = 0.0
    solvent_run = 0
    for i in range(book.n_rows):
        if not alive[i]:
            continue
        pnl = rec[i, _HOLDINGS] * price + rec[i, _CASH]
        d = pnl - swept[i]
        swept[i] = pnl
        c = rec[i, _CAPITAL]
        if c > 0.0:
            c = c + rate * d
            if not c > 0.0:  # also catches nan
                c = 0.0
                ruined += 1
            elif c > cap:
                c = cap
            rec[i, _CAPITAL] = c
        sid = int(rec[i, _STRATEGY])
        if sid != sid_run:
            if sid_run >= 0:
                total[row, sid_run] = total_run
                solvent[row, sid_run] = solvent_run
            sid_run = sid
            total_run = total[row, sid]
            solvent_run = solvent[row, sid]
        total_run += c
        solvent_run += c > 0.0
    if sid_run >= 0:
        total[row, sid_run] = total_run
        solvent[row, sid_run] = solvent_run
    capital.steps[row] = step
    counters[0] = row + 1
    counters[1] += ruined


@nb.njit(cache=True)
def fill_book(rec, rows, orders, kind, price, step, counts):
    """Book one step's fills on the trader book's rows (the agent engine's bookkeeping).

    Its orders come from each trader's Python ``order_rule``; the fill is :func:`book_fill`,
    as in the compiled engine. ``counts`` receives the active traders by kind code
    (``[value, trend, other]``), ``kind`` being each row's kind code. Returns the step's
    volume ``sum |omega|``, summed in the order of ``rows`` as :func:`run_market` sums it.
    """
    counts[0] = 0
    counts[1] = 0
    counts[2] = 0
    vol = 0.0
    for j in range(rows.size):
        i = rows[j]
        vol += abs(orders[j])
        book_fill(rec, i, orders[j], price, step)
        code = kind[i]
        if code == KIND_VALUE:
            counts[0] += 1
        elif code == KIND_TREND:
            counts[1] += 1
        else:
            counts[2] += 1
    return vol


# ----------------------------------------------------------------------------- Lyapunov
#: A new component whose magnitude exceeds this triggers an immediate renormalisation. With
#: every stored component at most ``BIG`` and the total normalised capital at most
#: :data:`MAX_TOTAL_ALPHA`, one step cannot overflow a float64.
BIG = 1e100
#: Once the whole window (the last ``dim`` components) is below this, it is renormalised, so
#: the vector never drifts into subnormal numbers where relative precision is lost.
SMALL = 1e-100
#: Upper bound on ``sum_i alpha_i`` accepted by the callers (see :data:`BIG`).
MAX_TOTAL_ALPHA = 1e200
#: In a QR step, a column whose part orthogonal to the previous ones is below this fraction
#: of its norm lies in their span to working precision (an exactly singular ``J(n)``, e.g.
#: ``A_n(theta_max) = 0``, leaves such a rounding-level residue): its ``log |R_jj|`` is -inf.
SINGULAR_RTOL = 64 * np.finfo(np.float64).eps
#: ``replay_mode`` of :func:`largest_exponent_kernel`: draw the active sets, draw and keep
#: them, read kept ones, or sample them from given exponentials.
SAMPLE, RECORD, REPLAY, STREAM = 0, 1, 2, 3


@nb.njit(cache=True)
def _renormalise(buf, head, log_total):
    """Scale the ring buffer to unit Euclidean norm.

    Returns ``(log_total + log(norm), run)``, where ``run`` is the number of consecutive newest
    components below :data:`SMALL` after the scaling, or ``(-inf, -1)`` when the vector is
    exactly zero. The norm is computed as ``m * sqrt(sum (x / m)**2)`` with ``m = max |x|`` so
    that squaring cannot overflow or underflow.
    """
    d = buf.size
    m = 0.0
    for j in range(d):
        a = abs(buf[j])
        if a > m:
            m = a
    if m == 0.0:
        return -math.inf, -1
    s = 0.0
    for j in range(d):
        y = buf[j] / m
        s += y * y
    norm = m * math.sqrt(s)
    for j in range(d):
        buf[j] /= norm
    run = 0
    idx = head
    for _ in range(d):
        if abs(buf[idx]) >= SMALL:
            break
        run += 1
        idx -= 1
        if idx < 0:
            idx += d
    return log_total + math.log(norm), run


@nb.njit(cache=True)
def largest_exponent_kernel(
    rng, members, bin_ptr, bin_rate, accept, w_r, w_lag, lag, x0, transient, checkpoints,
    replay_mode, replay_ptr, replay_rows, stream
):
    """Iterate one tangent vector and record its accumulated log growth.

    Parameters
    ----------
    rng : numpy.random.Generator
        Passed on to :func:`sample_rows`; its state advances in place.
    members, bin_ptr, bin_rate, accept : ndarray
        The plan of a :class:`market.sampler.ActivationSampler` (its shortcuts,
        :func:`plan_shortcuts`, are worked out here once per call).
    w_r, w_lag : ndarray of float64
        Every trader's entries in the map, ``alpha_i a_r,i`` on ``r_n`` and ``alpha_i a_lag,i``
        on ``r_{n - theta_i}`` (:attr:`market.population.Population.tangent_weights`).
    lag : ndarray of int64
        Lag of every trader, 0 for a trader that does not look back, whose ``w_lag`` must then
        be 0.0 (its term ``w_lag,i r_n`` is added as +-0.0, which changes no sum).

    Notes
    -----
    The weights on ``r_n`` are summed in two parts, positive and negative, and the new component
    is ``(pos - neg) r_n + sum_i w_lag,i r_{n - theta_i}``. For the paper's two strategies
    (``a_r = -1`` and ``+1``, ``a_lag = -1``) this is, operation for operation, the sum
    ``-(alpha^vi_n - alpha^tf_n) r_n - sum alpha_i r_{n - theta_i}`` of ``docs/model.md``,
    rounded identically (negation is exact): any strategy with a trend follower's
    coefficients gives a trend follower's exponent to the bit.
    x0 : ndarray of float64, shape (dim,)
        Initial tangent vector, oldest component first, unit norm.
    transient : int
        Steps iterated (and renormalised) before the log growth starts to count.
    checkpoints : ndarray of int64
        Strictly increasing counts of measured steps, the last being their total; the vector is
        renormalised after each.
    replay_mode : int
        :data:`SAMPLE` (draw the active sets), :data:`RECORD` (draw them and keep them in
        ``replay_ptr`` and ``replay_rows``), :data:`REPLAY` (read them from there, drawing
        nothing: ``rng`` is left untouched) or :data:`STREAM` (sample them with the
        exponentials of ``stream`` instead of drawing them, :func:`sample_stream`; for a plan
        without thinning draws; ``rng`` is left untouched).
    replay_ptr : ndarray of int64, shape (transient + total + 1,)
        The active set of step ``s`` (1-based) is ``replay_rows[replay_ptr[s - 1]:
        replay_ptr[s]]``, in the sampler's order. Unused (any size) with :data:`SAMPLE`.
    replay_rows : ndarray of int32
        The rows (int32, as the kernel's own buffer of the active set: populations below
        2**31 traders, a book of 137 GB). A recording that does not fit stops recording
        (the iteration goes on, sampled as with :data:`SAMPLE`) and is reported by
        ``recorded``.
    stream : ndarray of float64
        With :data:`STREAM`, the exponentials that ``rng`` would draw next, in order. Unused
        (any size) otherwise.

    Returns
    -------
    cum : ndarray of float64
        ``log ||J(transient + t) ... J(transient + 1) x||`` at each checkpoint ``t``, where ``x``
        is the unit vector reached after the transient; ``-inf`` from the collapse on.
    collapse : int
        The number of steps (counting the transient) after which the vector was found exactly
        zero, or -1.
    recorded : int
        With :data:`RECORD`, the number of steps whose active sets were all kept (the whole
        run unless the rows ran out, or the vector collapsed first); with :data:`STREAM`, the
        number of exponentials read, or -1 if ``stream`` ran out (the other results are then
        meaningless: run again with :data:`SAMPLE`); 0 otherwise.

    Notes
    -----
    Replaying and streaming only change where the active sets come from: the arithmetic is the
    same code on the same rows in the same order, so both return to the bit what sampling from
    the generator returns (``tests/market/test_lyapunov.py``).
    """
    d = x0.size
    buf = x0.copy()
    head = d - 1  # buf[(head - j) % d] holds r_{n-j}
    active = np.empty(members.size, dtype=np.int32)
    exact, first_row = plan_shortcuts(members, bin_ptr, accept)
    recording = replay_mode == RECORD
    replaying = replay_mode == REPLAY
    streaming = replay_mode == STREAM
    recorded = 0
    used = 0
    cursor = 0
    cum = np.full(checkpoints.size, -math.inf)
    log_total = 0.0
    run = 0
    for j in range(d):
        if abs(buf[d - 1 - j]) >= SMALL:
            break
        run += 1
    total = transient + checkpoints[checkpoints.size - 1]
    ck = 0
    next_ck = transient + checkpoints[0]
    for step in range(1, total + 1):
        if replaying:
            rows = replay_rows
            first = replay_ptr[step - 1]
            k = replay_ptr[step] - first
        elif streaming:
            rows = active
            first = 0
            k, cursor = sample_stream(stream, cursor, members, bin_ptr, bin_rate, first_row,
                                      active)
            if cursor < 0:
                return cum, -1, -1
        else:
            rows = active
            first = 0
            k = sample_rows(rng, members, bin_ptr, bin_rate, accept, exact, first_row, active)
            if recording:
                if used + k <= replay_rows.size:
                    for j in range(k):
                        replay_rows[used + j] = active[j]
                    used += k
                    replay_ptr[step] = used
                    recorded = step
                else:
                    recording = False
        pos = 0.0
        neg = 0.0
        lagged = 0.0
        for j in range(k):
            # Unsigned indices: numba adds, for every signed index, code that wraps a
            # negative one around, and these are never negative.
            i = nb.uint64(rows[nb.uint64(first + j)])
            # No branch on the trader: its terms are added whatever its sign and its lag,
            # a term that does not apply being +0.0 (w > 0 fails) or w_lag,i * r_n with
            # w_lag,i = 0.0 (lag 0, see above). Adding +-0.0 leaves a sum as it is unless
            # the sum is -0.0, which these never are (each starts at +0.0, and a sum of
            # floats is -0.0 only if both terms are), so the results are those of skipping
            # the term, to the bit. The branch on the lag and the wrap-around code took 2.8
            # instead of 2.0 ns per active trader on replayed steps of the paper's critical
            # market (10^4 traders, p = 0.01, 5 x 10^5 steps, medians of 5, 2026-12-18).
            w = w_r[i]
            pos += w if w > 0.0 else 0.0
            neg -= w if w < 0.0 else 0.0
            idx = head - lag[i]
            if idx < 0:
                idx += d
            lagged += w_lag[i] * buf[nb.uint64(idx)]
        new = (pos - neg) * buf[head] + lagged
        head += 1
        if head == d:
            head = 0
        buf[head] = new  # overwrites r_{n-theta_max}, which has just been read
        if abs(new) < SMALL:
            run += 1
        else:
            run = 0
        if step == transient or step == next_ck or abs(new) > BIG or run >= d:
            log_total, run = _renormalise(buf, head, log_total)
            if run < 0:
                return cum, step, cursor if streaming else recorded
            if step == transient:
                log_total = 0.0
            if step == next_ck:
                cum[ck] = log_total
                ck += 1
                if ck < checkpoints.size:
                    next_ck = transient + checkpoints[ck]
    return cum, -1, cursor if streaming else recorded


@nb.njit(cache=True)
def spectrum_kernel(
    rng, members, bin_ptr, bin_rate, accept, w_r, w_lag, lag, q0, transient, batch_ends, every
):
    """Iterate ``k`` tangent vectors with QR re-orthonormalisation.

    The rows of ``Q`` are a ring buffer over the window (row ``(head - j) % dim`` holds the
    component of ``r_{n-j}``). A QR factorisation does not see the order of the rows (a row
    permutation of ``Q R`` is ``(P Q) R``), so the ring is factorised as it lies.

    Parameters
    ----------
    rng, members, bin_ptr, bin_rate, accept, w_r, w_lag, lag
        As in :func:`largest_exponent_kernel` (and summed the same way).
    q0 : ndarray of float64, shape (dim, k)
        Orthonormal initial vectors, oldest component first.
    transient : int
        Steps iterated before the logs start to count.
    batch_ends : ndarray of int64
        Strictly increasing counts of measured steps closing each batch.
    every : int
        Re-orthonormalise after this many steps (and at the end of the transient and of every
        batch, and whenever an entry exceeds :data:`BIG`).

    Returns
    -------
    sums : ndarray of float64, shape (n_batches, k)
        Sum over each batch of ``log |R_jj|`` (``-inf`` where a step was singular to working
        precision, see :data:`SINGULAR_RTOL`).
    """
    d = q0.shape[0]
    kk = q0.shape[1]
    q = np.ascontiguousarray(q0.copy())
    head = d - 1
    active = np.empty(members.size, dtype=np.int64)
    new = np.empty(kk)
    col = np.empty(kk)
    sums = np.zeros((batch_ends.size, kk))
    total = transient + batch_ends[batch_ends.size - 1]
    exact, first = plan_shortcuts(members, bin_ptr, accept)
    b = 0
    since = 0
    for step in range(1, total + 1):
        k = sample_rows(rng, members, bin_ptr, bin_rate, accept, exact, first, active)
        pos = 0.0
        neg = 0.0
        for c in range(kk):
            new[c] = 0.0
        for j in range(k):
            i = active[j]
            w = w_r[i]
            if w > 0.0:
                pos += w
            elif w < 0.0:
                neg -= w
            theta = lag[i]
            if theta != 0:
                a = w_lag[i]
                idx = head - theta
                if idx < 0:
                    idx += d
                for c in range(kk):
                    new[c] += a * q[idx, c]
        coef = pos - neg
        last = head
        head += 1
        if head == d:
            head = 0
        big = False
        for c in range(kk):
            v = coef * q[last, c] + new[c]
            q[head, c] = v
            if abs(v) > BIG:
                big = True
        since += 1
        measured = step - transient
        closes = measured > 0 and measured == batch_ends[b]
        if since >= every or big or step == transient or closes:
            for c in range(kk):
                s = 0.0
                for row in range(d):
                    s += q[row, c] * q[row, c]
                col[c] = math.sqrt(s)
            qn, r = np.linalg.qr(q)
            q[:, :] = qn
            since = 0
            if measured > 0:
                for c in range(kk):
                    rc = abs(r[c, c])
                    if rc <= SINGULAR_RTOL * col[c]:
                        sums[b, c] = -math.inf
                    else:
                        sums[b, c] += math.log(rc)
            if closes:
                b += 1
    return sums
