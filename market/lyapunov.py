r"""Lyapunov exponents of the linear random Farmer model and its critical point.

The market's side of the computation: this module iterates the model's random companion map
with the engines' own sampler (:mod:`market.kernels`) and hands the raw growth to the
estimators of :mod:`analysis.lyapunov`, which know nothing of markets.

Paper section 2.5 and ``docs/model.md`` ("Both kinds"): the homogeneous part of the aggregate law

.. math::

    r_{n+1} = -(\alpha^{vi}_n - \alpha^{tf}_n)\, r_n - \sum_{\theta=1}^{\theta_{max}}
              A_n(\theta)\, r_{n-\theta},

with :math:`\alpha^{vi}_n` (:math:`\alpha^{tf}_n`) the normalised capital
:math:`\alpha_i = c_i/\lambda` of the value investors (trend followers) active at step ``n`` and
:math:`A_n(\theta)` that of the active trend followers of lag :math:`\theta`, is the random
linear map :math:`X_{n+1} = J(n) X_n` on the window
:math:`X_n = (r_{n-\theta_{max}}, \dots, r_n)` of dimension :math:`\theta_{max} + 1`. ``J(n)``
is a companion matrix: ones on the superdiagonal and the last row

.. math::

    \bigl(-A_n(\theta_{max}), \dots, -A_n(1),\; -(\alpha^{vi}_n - \alpha^{tf}_n)\bigr).

(The paper's eq. "matrix" prints :math:`+\Delta\alpha_n` in the last entry; the sign derived from
the per-trader orders, used here, is :math:`-\Delta\alpha_n`.)

Any mix of linear strategies (``agents.LinearTrader``: trader ``i`` orders
:math:`c_i (a_{r,i} r_n + a_{\eta,i} \eta_n + a_{lag,i} r_{n-\theta_i})`, contrarians and
declared strategies included) has the same structure: the homogeneous map is

.. math::

    r_{n+1} = \sum_{i \text{ active at } n} \alpha_i \bigl(a_{r,i}\, r_n
              + a_{lag,i}\, r_{n-\theta_i}\bigr)

(the :math:`\eta` and noise terms do not enter the tangent map), a companion matrix with last
row entries :math:`\sum \alpha_i a_{lag,i}` at each lag and :math:`\sum \alpha_i a_{r,i}` on
:math:`r_n`. The paper's two strategies are :math:`(a_r, a_{lag}) = (-1, 0)` and :math:`(1, -1)`.
Everything below takes that general form from the population's coefficients
(:attr:`market.population.Population.coefficients`). The active sets are i.i.d. over
steps, so by the Furstenberg--Kesten and Oseledets theorems the exponents

.. math::

    \lambda_1 = \lim_{n\to\infty} \frac{1}{n} \log \| J(n) \cdots J(1)\, x \|
    \ge \lambda_2 \ge \dots

exist and are almost surely constant. Negative :math:`\lambda_1`: stationary returns; zero: the
critical point with on-off intermittency; positive: explosion.

Functions
---------
:func:`largest_lyapunov`
    :math:`\lambda_1` by iterating one tangent vector with the engine's own activation sampler,
    at a cost per step proportional to the number of active traders (not to ``N`` nor to
    :math:`\theta_{max}`), with a batch-means standard error.
:func:`capital_curve`
    :math:`\lambda_1` at several common capitals on common random numbers, the active sets
    drawn once.
:func:`activity_curve`
    The same at several common activities, the sampler's exponentials drawn once.
:func:`lyapunov_spectrum`
    The leading ``k`` exponents by QR re-orthonormalisation (small dimensions).
:func:`critical_capital`, :func:`critical_activity`
    The common capital ``c`` (activity ``p``) at which :math:`\lambda_1 = 0`, by bracketing and
    Brent's method on common random numbers.

Exactly zero products
---------------------
If the tangent vector becomes exactly zero the exponent is :math:`-\infty`, and it is reported
so (with ``collapsed=True``), never as NaN. This happens, for instance, with value investors
only when no one may be active at a step (``K_n = 0`` has positive probability). More
generally, whenever a step with no active trader has positive probability
``q = prod_i (1 - p_i)``, ``dim`` consecutive empty steps (probability ``q**dim``) map every
vector to zero, so the exact :math:`\lambda_1` is :math:`-\infty`; the finite-time estimate
reported here is the physically relevant quantity as long as ``q**dim`` is negligible against
``1 / steps`` (each result states ``q``).
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import replace

import numpy as np

from analysis.common import as_generator, check_integer
from analysis.lyapunov import (
    CriticalPointResult,
    LyapunovResult,
    LyapunovSpectrumResult,
    batch_plan,
    check_slope_step,
    expand_bracket,
    growth_result,
    sign_word,
    spectrum_result,
    zero_crossing,
)

from .kernels import (
    MAX_TOTAL_ALPHA,
    RECORD,
    REPLAY,
    SAMPLE,
    STREAM,
    fill_exponentials,
    largest_exponent_kernel,
    spectrum_kernel,
)
from .population import Population, build_population
from .sampler import ALWAYS, ActivationSampler

__all__ = [
    "largest_lyapunov",
    "capital_curve",
    "activity_curve",
    "lyapunov_spectrum",
    "critical_capital",
    "critical_activity",
    "MAX_FULL_SPECTRUM_DIM",
    "MAX_STEPS",
    "MAX_CHECKPOINTS",
    "MAX_TANGENT_ENTRIES",
]

#: :func:`lyapunov_spectrum` computes the full spectrum (``k=None``) up to this dimension;
#: beyond it ``k`` must be given (the cost per step grows as ``dim * k**2``).
MAX_FULL_SPECTRUM_DIM = 32
#: Most steps (measured, and separately transient) of one call. The cost is about one update
#: per step and per active trader, at roughly 1e8 updates per second on one core, so even a
#: single always-active trader needs hours at this bound; beyond it a call is a typo (or a job
#: to split into independent seeds), not a computation to start.
MAX_STEPS = 10**12
#: Most points of the running estimate of :func:`largest_lyapunov` (``steps /
#: renormalize_every`` of them, 16 bytes each, so 160 MB at the bound). The default
#: ``renormalize_every`` grows with ``steps`` to stay below it.
MAX_CHECKPOINTS = 10**7
#: Most entries ``dim * k`` of the tangent vectors of :func:`lyapunov_spectrum` (8 bytes each,
#: 160 MB at the bound; each QR step costs ``dim * k**2``).
MAX_TANGENT_ENTRIES = 2 * 10**7
#: Rough speed of the kernels, used only to state the cost in error messages.
_UPDATES_PER_SECOND = 1e8
#: Halvings by 4 of the lower end of the default activity bracket before giving up.
_MAX_EXPANSIONS = 30


def _fmt(x, digits=4):
    return f"{x:.{digits}g}" if math.isfinite(x) else str(x)


def _population(obj) -> Population:
    """Return the :class:`Population` of ``obj`` (a Population or anything with one)."""
    pop = getattr(obj, "population", obj)
    if not isinstance(pop, Population):
        raise ValueError(
            f"population: expected a market.population.Population (or a model with a "
            f".population), got {type(obj).__name__}"
        )
    if pop.n == 0:
        raise ValueError("population: the market has no traders (N = 0)")
    # The new component of the window is at most this times its largest entry.
    with np.errstate(over="ignore"):
        w_r, w_lag = pop.tangent_weights
        total = float(np.sum(np.abs(w_r)) + np.sum(np.abs(w_lag)))
    if not (math.isfinite(total) and total <= MAX_TOTAL_ALPHA):
        raise ValueError(
            f"population: the total normalised capital weighted by the coefficients, "
            f"sum_i (c_i / lambda)(|a_r,i| + |a_lag,i|) = {total!r}, must be finite and at "
            f"most {MAX_TOTAL_ALPHA:g}"
        )
    return pop


def _tangent_arrays(pop: Population):
    """What the kernels read of each trader: its weights on ``r_n`` and on its lagged return,
    and its lag (0, with a weight of exactly 0.0 on the lagged return, for a trader that does
    not look back: the kernel adds that term without a branch)."""
    w_r, w_lag = pop.tangent_weights
    looks_back = pop.coefficients[:, 2] != 0.0
    lag = np.where(looks_back, pop.lag, 0)
    w_lag = np.where(looks_back, w_lag, 0.0)
    return (np.ascontiguousarray(w_r, dtype=np.float64),
            np.ascontiguousarray(w_lag, dtype=np.float64),
            np.ascontiguousarray(lag, dtype=np.int64))


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} seconds"


def _check_cost(pop: Population, steps: int, transient: int | None, flops_per_step: float = 0.0):
    """Refuse ``steps`` or ``transient`` above :data:`MAX_STEPS`, stating the time they need."""
    per_step = 1.0 + float(np.sum(pop.activity)) + flops_per_step
    for name, value in (("steps", steps), ("transient", transient)):
        if value is not None and isinstance(value, numbers.Integral) and value > MAX_STEPS:
            seconds = float(value) * per_step / _UPDATES_PER_SECOND
            raise ValueError(
                f"{name}: {value} steps would take about {_duration(seconds)} (~{per_step:.3g} "
                f"updates per step at ~{_UPDATES_PER_SECOND:.0e} per second); at most "
                f"{MAX_STEPS:.0e} steps per call (MAX_STEPS): run independent seeds instead"
            )


def _generator(rng):
    """``(Generator, seed)``: ``None`` draws a fresh seed from OS entropy (as
    :class:`market.FarmerModel` does) so that the result can say how to reproduce it; an int is
    its own seed; a Generator has none to report."""
    if rng is None:
        rng = int(np.random.SeedSequence().entropy)
    seed = int(rng) if isinstance(rng, numbers.Integral) and not isinstance(rng, bool) else None
    return as_generator(rng), seed


def _empty_step_probability(pop: Population) -> float:
    with np.errstate(divide="ignore"):  # p_i = 1 gives log 0 = -inf, i.e. probability 0
        return float(np.exp(np.sum(np.log1p(-pop.activity))))


def largest_lyapunov(
    population,
    steps: int = 10**6,
    rng=None,
    *,
    transient: int | None = None,
    renormalize_every: int | None = None,
    batches: int | None = None,
) -> LyapunovResult:
    """Largest Lyapunov exponent of the random companion map ``X_{n+1} = J(n) X_n``.

    A unit tangent vector, drawn from ``rng``, is iterated with the active sets drawn by the
    engine's sampler (:func:`market.kernels.sample_rows`) from the same generator. The
    window is kept as a ring buffer of length ``theta_max + 1``: applying ``J(n)`` computes the
    one new component from the active traders and shifts the rest, so a step costs
    O(active traders). The log of the norm is accumulated at every renormalisation.

    Parameters
    ----------
    population : Population or object with a ``.population``
        The traders (e.g. a :class:`market.FarmerModel`).
    steps : int
        Measured steps, ``1 <= steps <= MAX_STEPS``, after the transient. The cost is
        O(steps * active traders) time and O(steps / renormalize_every + theta_max) memory.
    rng : int, numpy.random.Generator or None
        Seed or generator for the initial vector and the activations; a Generator's state
        advances in place. None draws a fresh seed, reported as :attr:`LyapunovResult.seed`.
    transient : int, optional
        Steps iterated first and discarded; default ``max(10 * dim, steps // 100)``.
    renormalize_every : int, optional
        Period of the bookkeeping renormalisations, which are the points of the running
        estimate; default ``max(100, dim, ceil(steps / MAX_CHECKPOINTS))``, so that memory stays
        O(:data:`MAX_CHECKPOINTS` + dim) whatever ``steps``. Overflow and underflow are
        prevented independently of it: the vector is renormalised whenever its new component
        exceeds 1e100, or when the whole window has fallen below 1e-100.
    batches : int, optional
        Consecutive batches for the batch-means standard error (``1 <= batches <= steps``);
        default ``min(100, steps)``.

    Returns
    -------
    LyapunovResult

    Raises
    ------
    ValueError
        For a non-population argument, an empty population, ``steps`` outside
        ``[1, MAX_STEPS]`` (the message estimates the time), a bad ``transient``,
        ``renormalize_every`` (or one keeping more than :data:`MAX_CHECKPOINTS` points) or
        ``batches``, or an ``rng`` that is neither an int seed nor a Generator.

    Notes
    -----
    The dimension is ``theta_max + 1`` (1 for value investors only, where the map is
    multiplication by ``-alpha^vi_n`` and ``lambda_1 = E[log alpha^vi_n]``). Exactly zero
    vectors are detected and reported as ``-inf`` (see the module docstring).
    """
    return _largest(population, steps, rng, transient, renormalize_every, batches)


def _largest(population, steps, rng, transient, renormalize_every, batches, replay=None):
    """:func:`largest_lyapunov`, reading the active sets from ``replay`` (a :class:`_Replay`)
    when it holds those that ``rng`` would draw, and keeping them there when it does not."""
    pop = _population(population)
    dim = pop.max_lag + 1
    _check_cost(pop, steps, transient)
    steps, batches, transient, ends = batch_plan(steps, batches, transient, dim,
                                                 max_batches=MAX_CHECKPOINTS)
    if renormalize_every is None:
        every = max(100, dim, -(-steps // MAX_CHECKPOINTS))
    else:
        every = check_integer("renormalize_every", renormalize_every, 1)
        if steps // every > MAX_CHECKPOINTS:
            raise ValueError(
                f"renormalize_every: {every} with steps = {steps} keeps {steps // every} points "
                f"of the running estimate ({16 * (steps // every) / 1e9:.3g} GB); at most "
                f"{MAX_CHECKPOINTS} (MAX_CHECKPOINTS): use renormalize_every >= "
                f"{-(-steps // MAX_CHECKPOINTS)} or leave it to the default"
            )
    rng, seed = _generator(rng)

    checkpoints = np.union1d(np.arange(every, steps + 1, every, dtype=np.int64), ends)
    sampler = ActivationSampler(pop.activity)
    x0 = rng.standard_normal(dim)
    x0 /= np.linalg.norm(x0)
    total = transient + int(checkpoints[-1])
    mode, ptr, rows, stream = SAMPLE, _NO_PTR, _NO_ROWS, _NO_STREAM
    if replay is not None:
        mode, ptr, rows, stream = replay.plan(pop, rng, total, sampler)
    weights = _tangent_arrays(pop)
    plan = (sampler.members, sampler.bin_ptr, sampler.bin_rate, sampler.accept)
    cum, collapse, count = largest_exponent_kernel(
        rng, *plan, *weights, x0, transient, checkpoints, mode, ptr, rows, stream)
    if mode == RECORD:
        replay.recorded(count == total)
    elif mode == STREAM and count < 0:  # more exponentials than the margin allowed for
        cum, collapse, _ = largest_exponent_kernel(
            rng, *plan, *weights, x0, transient, checkpoints, SAMPLE, ptr, rows, stream)
    return growth_result(cum, checkpoints, ends, collapse, transient=transient, dimension=dim,
                         renormalize_every=every,
                         empty_step_probability=_empty_step_probability(pop), seed=seed)


def capital_curve(
    population,
    capitals,
    steps: int = 10**6,
    rng=None,
    *,
    transient: int | None = None,
    renormalize_every: int | None = None,
    batches: int | None = None,
    replay_bytes: int | None = None,
) -> list:
    """:math:`\\lambda_1` at each common capital of ``capitals``, on common random numbers.

    Point ``j`` is ``largest_lyapunov(population with every capital = capitals[j], steps,
    numpy.random.default_rng(seed))`` to the bit, for one ``seed``: every point sees the same
    initial vector and the same active sets (activities do not depend on capital), so the curve
    is smooth in ``c`` and its differences are not sampling noise. The active sets are drawn
    once and replayed for the other points, as in :func:`critical_capital` (and with its
    ``replay_bytes``).

    Parameters
    ----------
    population : Population or object with a ``.population``
        The traders; their activities, lags and coefficients are kept, their capitals replaced.
    capitals : sequence of float
        At least one finite capital >= 0.
    steps, transient, renormalize_every, batches
        As in :func:`largest_lyapunov`.
    rng : int, numpy.random.Generator or None
        The common seed (an int); a Generator gives one seed drawn from it; None draws one
        from OS entropy (reported as each result's ``seed``).
    replay_bytes : int, optional
        As in :func:`critical_capital`.

    Returns
    -------
    list of LyapunovResult
        In the order of ``capitals``.
    """
    return _curve(population, "capital", capitals, "finite numbers >= 0",
                  lambda v: np.all(np.isfinite(v)) and np.all(v >= 0), steps, rng, transient,
                  renormalize_every, batches, _Replay, replay_bytes)


def activity_curve(
    population,
    activities,
    steps: int = 10**6,
    rng=None,
    *,
    transient: int | None = None,
    renormalize_every: int | None = None,
    batches: int | None = None,
    replay_bytes: int | None = None,
) -> list:
    """:math:`\\lambda_1` at each common activity of ``activities``, on common random numbers.

    Point ``j`` is ``largest_lyapunov(population with every activity = activities[j], steps,
    numpy.random.default_rng(seed))`` to the bit, for one ``seed``: every point sees the same
    initial vector and the same exponentials, from which the sampler draws the active sets (the
    gaps scale with ``1 / -log(1 - p)``). The exponentials are drawn once and read by every
    point, as in :func:`critical_activity` (and with its ``replay_bytes``); a point that would
    need more than fit draws its own. The sibling of :func:`capital_curve`.

    Parameters
    ----------
    population : Population or object with a ``.population``
        The traders; their capitals, lags and coefficients are kept, their activities replaced.
    activities : sequence of float
        At least one activity in ``[0, 1]``.
    steps, rng, transient, renormalize_every, batches, replay_bytes
        As in :func:`capital_curve`.

    Returns
    -------
    list of LyapunovResult
        In the order of ``activities``.
    """
    return _curve(population, "activity", activities, "numbers in [0, 1]",
                  lambda v: np.all(v >= 0) and np.all(v <= 1), steps, rng, transient,
                  renormalize_every, batches, _Stream, replay_bytes)


def _curve(population, field_name, given, expected, valid, steps, rng, transient,
           renormalize_every, batches, keeper, replay_bytes) -> list:
    """:func:`capital_curve` or :func:`activity_curve`: ``field_name`` of every trader set to
    each value of ``given`` in turn, one common seed, ``keeper`` (:class:`_Replay` or
    :class:`_Stream`) keeping what the points share."""
    pop = _population(population)
    name = "capitals" if field_name == "capital" else "activities"
    values = np.asarray(given, dtype=np.float64) if not isinstance(given, str) else None
    if values is None or values.ndim != 1 or values.size == 0 or not valid(values):
        raise ValueError(f"{name}: expected a non-empty sequence of {expected}, got {given!r}")
    if isinstance(rng, np.random.Generator):
        rng = int(rng.integers(np.iinfo(np.int64).max))
    _, seed = _generator(rng)
    kept = keeper(None if replay_bytes is None
                  else check_integer("replay_bytes", replay_bytes, 0))
    return [_largest(replace(pop, **{field_name: np.full(pop.n, x)}), steps, seed, transient,
                     renormalize_every, batches, kept) for x in values]


def lyapunov_spectrum(
    population,
    steps: int = 10**5,
    rng=None,
    k: int | None = None,
    *,
    transient: int | None = None,
    reorthonormalize_every: int = 1,
    batches: int | None = None,
) -> LyapunovSpectrumResult:
    """Leading ``k`` Lyapunov exponents by QR re-orthonormalisation.

    ``k`` orthonormal tangent vectors are iterated with the same active sets for all (drawn
    by the engine's sampler); every ``reorthonormalize_every`` steps they are replaced by the
    ``Q`` of their QR factorisation and ``log |R_jj|`` is accumulated for exponent ``j``.

    Parameters
    ----------
    population : Population or object with a ``.population``
    steps : int
        Measured steps (>= 1), after the transient.
    rng : int, numpy.random.Generator or None
        Seed or generator for the initial vectors and the activations (None: a fresh seed,
        reported in the result).
    k : int, optional
        Number of exponents, ``1 <= k <= dim`` and ``dim * k <= MAX_TANGENT_ENTRIES``.
        Default: all ``dim`` of them, allowed only up to :data:`MAX_FULL_SPECTRUM_DIM`; a
        ``k`` above it is computed with a warning (the cost per step grows as ``dim * k**2``).
    transient : int, optional
        Default ``max(10 * dim, steps // 100)``.
    reorthonormalize_every : int
        Steps between QR factorisations (>= 1). Vectors separate by ``exp(lambda_1 -
        lambda_k)`` per step, so 1 (the default) is the safe choice when the spectrum is wide.
    batches : int, optional
        Default ``min(100, steps)``.

    Returns
    -------
    LyapunovSpectrumResult

    Raises
    ------
    ValueError
        For bad arguments, ``k`` outside ``[1, dim]``, or ``k=None`` with
        ``dim > MAX_FULL_SPECTRUM_DIM``.
    """
    pop = _population(population)
    dim = pop.max_lag + 1
    if k is None:
        if dim > MAX_FULL_SPECTRUM_DIM:
            raise ValueError(
                f"k: the full spectrum is computed up to dimension {MAX_FULL_SPECTRUM_DIM}, this "
                f"population has dimension {dim} (theta_max + 1); pass k <= {dim} for the "
                f"leading k exponents (cost ~ dim * k**2 per step)"
            )
        k = dim
    k = check_integer("k", k, 1, dim)
    if dim * k > MAX_TANGENT_ENTRIES:
        raise ValueError(
            f"k: {k} tangent vectors of dimension {dim} hold {dim * k} numbers "
            f"({8 * dim * k / 1e9:.3g} GB) and cost ~{float(dim) * k * k:.3g} flops per QR "
            f"step; at most dim * k = {MAX_TANGENT_ENTRIES} (MAX_TANGENT_ENTRIES): lower k"
        )
    _check_cost(pop, steps, transient, float(dim) * k * k / max(1, reorthonormalize_every)
                if isinstance(reorthonormalize_every, numbers.Integral) else 0.0)
    if k > MAX_FULL_SPECTRUM_DIM:
        warnings.warn(
            f"lyapunov_spectrum: k = {k} exponents of dimension {dim} cost ~{dim * k * k} flops "
            f"per QR step; this may take long",
            RuntimeWarning,
            stacklevel=2,
        )
    steps, batches, transient, ends = batch_plan(steps, batches, transient, dim,
                                                 max_batches=MAX_CHECKPOINTS)
    every = check_integer("reorthonormalize_every", reorthonormalize_every, 1)
    rng, seed = _generator(rng)

    sampler = ActivationSampler(pop.activity)
    q0 = np.ascontiguousarray(np.linalg.qr(rng.standard_normal((dim, k)))[0])
    sums = spectrum_kernel(
        rng,
        sampler.members,
        sampler.bin_ptr,
        sampler.bin_rate,
        sampler.accept,
        *_tangent_arrays(pop),
        q0,
        transient,
        ends,
        every,
    )
    return spectrum_result(sums, ends, transient=transient, dimension=dim,
                           reorthonormalize_every=every,
                           empty_step_probability=_empty_step_probability(pop), seed=seed)


def _base_population(function, market, n_trend, name, fixed, lag, liquidity, rng, **varied):
    """The population a critical point is searched on, from counts or from a market.

    ``market`` is either the number of value investors (then ``n_trend``, the fixed parameter
    ``name`` and ``lag`` describe the paper's market, as ``build_population`` takes them) or a
    Population or model (any linear strategies: its traders keep their own parameters except
    the one varied, and the other arguments must be left out).
    """
    if isinstance(market, Population) or (
        not isinstance(market, numbers.Integral) and hasattr(market, "population")
    ):
        given = [k for k, v in (("n_trend", n_trend), (name, fixed), ("lag", lag),
                                ("liquidity", liquidity)) if v is not None]
        if given:
            raise ValueError(
                f"{given[0]}: {function} of a population or model takes its traders' own "
                f"parameters; leave out {', '.join(given)}"
            )
        pop = _population(market)
        ((field, value),) = varied.items()
        return replace(pop, **{field: np.full(pop.n, value)})
    missing = [k for k, v in (("n_trend", n_trend), (name, fixed), ("lag", lag)) if v is None]
    if missing:
        raise ValueError(
            f"{missing[0]}: {function}(n_value, n_trend, {name}, lag, ...) needs "
            f"{', '.join(missing)} (or pass a Population or model as the first argument)"
        )
    return build_population(market, n_trend, **{name: fixed}, **varied, lag=lag,
                            liquidity=1.0 if liquidity is None else liquidity, rng=rng)


#: Most bytes that :func:`critical_capital` and :func:`capital_curve` keep of the active sets
#: of their common seed (:class:`_Replay`: 4 bytes per activation plus 8 per step), and
#: :func:`critical_activity` of its exponentials (:class:`_Stream`: 8 bytes per activation and
#: per step). The paper's critical market (10^4 traders at p = 0.01) over 5 x 10^5 steps needs
#: about 0.2 GB and 0.4 GB. An evaluation that would need more draws its own, with the same
#: result.
REPLAY_MAX_BYTES = 2**29

_NO_PTR = np.zeros(1, dtype=np.int64)
_NO_ROWS = np.zeros(1, dtype=np.int32)
_NO_STREAM = np.zeros(1, dtype=np.float64)


def _margin(mean: float) -> int:
    """Room for a count of independent Bernoulli events (variance below the mean) of this
    mean: eight standard deviations and a little more."""
    return int(mean + 8.0 * math.sqrt(mean) + 1024)


class _Replay:
    """The active sets that one generator state draws for one activity plan, kept by the first
    evaluation of a search over capitals and read by the next ones.

    Under common random numbers every evaluation of lambda_1(c) restarts the same
    seed, and the activities do not depend on ``c``: every evaluation draws the same active
    sets, and drawing them is most of its cost. :func:`largest_exponent_kernel` computes the
    same thing from kept sets as from drawn ones (same rows, same order, same code), so the
    search returns the same result to the bit with or without this.
    """

    def __init__(self, max_bytes: int | None = None):
        self.max_bytes = REPLAY_MAX_BYTES if max_bytes is None else max_bytes
        self.key = None
        self.ptr = self.rows = None
        self.pending = None

    def plan(self, pop: Population, rng, total: int, sampler):
        """``(mode, ptr, rows, stream)`` for the kernel: replay if the sets are kept for this
        key, else record them if they fit in ``max_bytes``, else sample (``sampler`` is
        unused: the activities, in the key, fix it)."""
        key = (pop.activity.tobytes(), total, repr(rng.bit_generator.state))
        if self.key == key:
            return REPLAY, self.ptr, self.rows, _NO_STREAM
        room = _margin(total * float(np.sum(pop.activity)))
        if pop.n >= 2**31 or 4 * room + 8 * (total + 1) > self.max_bytes:
            return SAMPLE, _NO_PTR, _NO_ROWS, _NO_STREAM
        ptr = np.zeros(total + 1, dtype=np.int64)
        rows = np.empty(room, dtype=np.int32)
        self.pending = (key, ptr, rows)
        return RECORD, ptr, rows, _NO_STREAM

    def recorded(self, complete: bool) -> None:
        """Keep the sets just recorded if every step's set was (no collapse, enough room)."""
        key, ptr, rows = self.pending
        self.pending = None
        if complete:
            self.key, self.ptr, self.rows = key, ptr, rows


class _Stream:
    """The exponentials that one generator state draws next, kept for the evaluations of a
    search over activities.

    Every evaluation of lambda_1(p) restarts the same seed, so the sampler's exponentials are
    the same numbers whatever ``p``; only how many a run uses changes with ``p`` (about one
    per activation and one per step). For a plan without thinning draws (a common activity
    has none) the kernel can read them instead of drawing them
    (:func:`market.kernels.sample_stream`) and sample the same active sets, so the search
    returns the same result to the bit. The numbers are drawn from a copy of the generator
    (:func:`market.kernels.fill_exponentials`), as many as the evaluation at hand may need, and
    kept while they fit in ``max_bytes`` (8 bytes each); an evaluation needing more draws its
    own. The buffer is reserved at ``max_bytes`` once per seed and filled as far as the
    evaluations need: the operating system maps its pages as they are first written, so a
    search whose evaluations need more numbers each time neither copies what it holds nor
    maps fresh pages for it. Each mapped page costs a fault and zeroing: in a paper-sized
    search (``critical_activity`` of the critical market, 5 x 10^5 steps) the buffer work took
    1.4 s when the buffer was reallocated as it grew, 0.89 s reserved once (2026-12-18).
    """

    def __init__(self, max_bytes: int | None = None):
        self.max_bytes = REPLAY_MAX_BYTES if max_bytes is None else max_bytes
        self.key = None
        self.buffer = _NO_STREAM[:0]
        self.filled = 0
        self.source = None

    def plan(self, pop: Population, rng, total: int, sampler):
        """``(mode, ptr, rows, stream)`` for the kernel: stream if the plan makes exponential
        draws only and the draws it may need fit in ``max_bytes``, else sample."""
        sampled = sampler.bin_rate != ALWAYS
        if not np.all(sampler.accept >= 1.0) or not np.any(sampled):
            return SAMPLE, _NO_PTR, _NO_ROWS, _NO_STREAM
        # One exponential per activation and one ending each sampled bin, at every step.
        p = pop.activity
        need = _margin(total * (float(np.sum(p[p < 1.0])) + int(np.sum(sampled))))
        if 8 * need > self.max_bytes:
            return SAMPLE, _NO_PTR, _NO_ROWS, _NO_STREAM
        key = (total, repr(rng.bit_generator.state))
        if key != self.key:
            self.key = key
            self.buffer = _NO_STREAM[:0]
            self.filled = 0
            self.source = np.random.Generator(type(rng.bit_generator)())
            self.source.bit_generator.state = rng.bit_generator.state
        if need > self.buffer.size:
            try:
                grown = np.empty(max(need, self.max_bytes // 8))
            except MemoryError:  # more address space than the system will promise
                grown = np.empty(need)
            grown[: self.filled] = self.buffer[: self.filled]
            self.buffer = grown
        if need > self.filled:
            fill_exponentials(self.source, self.buffer[self.filled: need])
            self.filled = need
        return STREAM, _NO_PTR, _NO_ROWS, self.buffer[: self.filled]


def _critical(name, make, default_bracket, bracket, steps, rng, xtol, slope_step, lo_limit,
              hi_limit, kwargs, replay=None):
    """Draw the common seed once, then find where lambda_1 of ``make(x)`` crosses zero.

    ``replay`` keeps what every evaluation would draw again: the active sets of the common
    seed over capitals (:class:`_Replay`), its exponentials over activities
    (:class:`_Stream`)."""
    seed = int(rng.integers(np.iinfo(np.int64).max))

    def exponent_at(x):
        return _largest(make(x), steps, np.random.default_rng(seed), kwargs["transient"],
                        kwargs["renormalize_every"], kwargs["batches"], replay)

    found = zero_crossing(name, exponent_at, bracket, default_bracket=default_bracket,
                          xtol=xtol, slope_step=slope_step, lo_limit=lo_limit,
                          hi_limit=hi_limit, seed=seed)
    return replace(found, population=make(found.value))


def critical_capital(
    n_value,
    n_trend: int | None = None,
    activity=None,
    lag=None,
    liquidity: float | None = None,
    steps: int = 10**6,
    rng=None,
    bracket=None,
    xtol: float | None = None,
    *,
    transient: int | None = None,
    batches: int | None = None,
    renormalize_every: int | None = None,
    slope_step: float = 0.05,
    replay_bytes: int | None = None,
) -> CriticalPointResult:
    """The common capital ``c`` at which the largest Lyapunov exponent is zero.

    Every trader gets capital ``c``; counts, activity, lags and liquidity are fixed. The lags
    are drawn once (when ``lag`` is a range), then a seed is drawn once from ``rng`` and every
    evaluation of :math:`\\lambda_1(c)` restarts ``numpy.random.default_rng(seed)``: the initial
    vector and the active sets are then the same for every ``c`` (common random numbers), so
    :math:`\\lambda_1(c)` is a deterministic, smooth-ish function whose root Brent's method
    (``scipy.optimize.brentq``) finds.

    Parameters
    ----------
    n_value : int, Population or model
        The number of value investors; or a :class:`~market.population.Population` or a
        model (any mix of linear strategies, e.g. with contrarians or declared ones), whose
        traders keep their activities, lags and coefficients (``n_trend``, ``activity``,
        ``lag`` and ``liquidity`` are then left out).
    n_trend : int
        Number of trend followers.
    activity : float, sequence or mapping
        ``p_i`` as accepted by :func:`market.population.build_population`.
    lag : int, sequence or (min, max) tuple
        Trend-follower lags as accepted by ``build_population`` (a range is drawn from ``rng``).
    liquidity : float, optional
        ``lambda`` (default 1).
    steps : int
        Measured steps of each evaluation.
    rng : int, numpy.random.Generator or None
        Draws the lags (when ``lag`` is a range), then the common seed; None: fresh entropy.
    bracket : (lo, hi), optional
        Capitals with exponents of opposite signs. Default: search outwards by factors of 4
        from ``c = lambda / sum_i p_i`` (where the expected active capital is ``lambda``).
    xtol : float, optional
        Absolute tolerance on ``c``; default ``1e-4 * hi``.
    transient, batches, renormalize_every
        Passed to :func:`largest_lyapunov`.
    slope_step : float
        Relative half-width of the central difference giving the slope at the root.
    replay_bytes : int, optional
        Memory the search may keep the common seed's active sets in (default
        :data:`REPLAY_MAX_BYTES`; 0 draws them afresh at every evaluation). They take 4 bytes
        per activation and 8 per step, about 0.2 GB for the paper's critical market (10^4
        traders at p = 0.01) over 5 x 10^5 steps. The first evaluation draws and keeps them,
        the others read them instead of drawing: the result is the same to the bit either way.

    Returns
    -------
    CriticalPointResult
        ``.capital`` (also ``.value``) is ``c*``.

    Raises
    ------
    ValueError
        If the bracket does not straddle zero (the two signs are named), no sign change is
        found, or an argument is invalid.

    Notes
    -----
    The uncertainty of ``c*`` is the delta method, ``stderr(lambda_1(c*)) / slope``: with common
    random numbers the whole curve moves with the seed, by about the standard error of
    :math:`\\lambda_1`. Repeating the call with independent seeds is the direct check.
    """
    rng, _ = _generator(rng)
    base = _base_population("critical_capital", n_value, n_trend, "activity", activity, lag,
                            liquidity, rng, capital=1.0)
    _population(base)
    slope_step = check_slope_step(slope_step)
    check_integer("steps", steps, 1)
    _check_cost(base, steps, transient)
    n = base.n

    def make(c):
        return replace(base, capital=np.full(n, c))

    def default_bracket(evaluate):
        total_p = float(np.sum(base.activity))
        if total_p == 0:
            raise ValueError(
                "activity: every trader has activity 0, so lambda_1 = -inf for every capital"
            )
        return expand_bracket(evaluate, base.liquidity / total_p, "capital", math.inf)

    replay = _Replay(None if replay_bytes is None
                     else check_integer("replay_bytes", replay_bytes, 0))
    return _critical("capital", make, default_bracket, bracket, steps, rng, xtol, slope_step,
                     0.0, math.inf, dict(transient=transient, batches=batches,
                                   renormalize_every=renormalize_every), replay)


def critical_activity(
    n_value,
    n_trend: int | None = None,
    capital=None,
    lag=None,
    liquidity: float | None = None,
    steps: int = 10**6,
    rng=None,
    bracket=None,
    xtol: float | None = None,
    *,
    transient: int | None = None,
    batches: int | None = None,
    renormalize_every: int | None = None,
    slope_step: float = 0.05,
    replay_bytes: int | None = None,
) -> CriticalPointResult:
    """The common activity ``p`` at which the largest Lyapunov exponent is zero.

    As :func:`critical_capital` with the roles of capital and activity exchanged: ``capital``
    is fixed (anything ``build_population`` accepts) and every trader gets activity ``p``.
    With common random numbers the sampler's exponential draws are shared across ``p`` (the
    gaps scale with ``1 / -log(1 - p)``), so the active sets change little with ``p``.

    The default bracket starts from ``[1/4, 1]`` and divides the lower end by 4 until the
    exponent is negative; a ValueError says so if :math:`\\lambda_1(1) \\le 0` (no critical
    activity in ``(0, 1]``). The first argument may be a Population or model, as for
    :func:`critical_capital` (its traders keep their capital). Other parameters are as in
    :func:`critical_capital`; ``.activity`` (also ``.value``) of the result is ``p*``.

    Every evaluation restarts the common seed, so the sampler's exponentials are the same
    numbers at every ``p`` (only how many a run uses changes): the search draws them once, as
    many as the evaluation at hand needs (8 bytes each, within ``replay_bytes``: about 0.4 GB
    for the paper's critical market at p = 0.01 over 5 x 10^5 steps), and the evaluations
    read them instead of drawing them, with the same result to the bit. An evaluation that
    would need more (large ``p``; at ``p = 1`` there is nothing to draw) draws its own.
    """
    rng, _ = _generator(rng)
    base = _base_population("critical_activity", n_value, n_trend, "capital", capital, lag,
                            liquidity, rng, activity=1.0)
    _population(base)
    slope_step = check_slope_step(slope_step)
    check_integer("steps", steps, 1)
    _check_cost(replace(base, activity=np.ones(base.n)), steps, transient)
    n = base.n

    def make(p):
        return replace(base, activity=np.full(n, p))

    def default_bracket(evaluate):
        top = evaluate(1.0)
        if not top > 0:
            raise ValueError(
                f"activity: lambda_1 = {_fmt(top)} ({sign_word(top)}) even with every trader "
                f"active at every step (p = 1); there is no critical activity in (0, 1]"
            )
        lo, hi = 0.25, 1.0
        for _ in range(_MAX_EXPANSIONS):
            if evaluate(lo) <= 0:
                return lo, hi
            lo, hi = lo / 4, lo
        raise ValueError(
            f"activity: lambda_1 is still non-negative at p = {lo * 4:.3g}; no sign change found"
        )

    stream = _Stream(None if replay_bytes is None
                     else check_integer("replay_bytes", replay_bytes, 0))
    return _critical("activity", make, default_bracket, bracket, steps, rng, xtol, slope_step,
                     0.0, 1.0, dict(transient=transient, batches=batches,
                                   renormalize_every=renormalize_every), stream)


