r"""Lyapunov exponents of the linear random Farmer model and its critical point.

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
the per-trader orders, used here, is :math:`-\Delta\alpha_n`.) The active sets are i.i.d. over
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
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from market.population import Population, as_generator, build_population
from market.sampler import ActivationSampler

from market._compiled import MAX_TOTAL_ALPHA, largest_exponent_kernel, spectrum_kernel
from ._results import Result, new_axes

__all__ = [
    "LyapunovResult",
    "LyapunovSpectrumResult",
    "CriticalPointResult",
    "largest_lyapunov",
    "lyapunov_spectrum",
    "critical_capital",
    "critical_activity",
    "MAX_FULL_SPECTRUM_DIM",
    "DEFAULT_BATCHES",
]

#: Number of batches of the batch-means standard error unless told otherwise.
DEFAULT_BATCHES = 100
#: :func:`lyapunov_spectrum` computes the full spectrum (``k=None``) up to this dimension;
#: beyond it ``k`` must be given (the cost per step grows as ``dim * k**2``).
MAX_FULL_SPECTRUM_DIM = 32
#: Stand-in for ``-inf`` handed to the root finder, which needs finite values (only the sign
#: of the exponent matters for bracketing).
_NEG_SURROGATE = -1e6
#: A lag-1 correlation of the batch means above this makes the summary warn that the
#: standard error is likely too small (batches too short).
_LAG1_WARN = 0.3


# --------------------------------------------------------------------------- validation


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
    total = float(np.sum(pop.alpha))
    if not (math.isfinite(total) and total <= MAX_TOTAL_ALPHA):
        raise ValueError(
            f"population: the total normalised capital sum(c_i / lambda) = {total!r} must be "
            f"finite and at most {MAX_TOTAL_ALPHA:g}"
        )
    return pop


def _int(name, value, lo, hi=None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name}: expected an integer {bound}, got {value!r}")
    return int(value)


def _generator(rng):
    """``(Generator, seed)``: ``None`` draws a fresh seed from OS entropy (as
    :class:`market.FarmerModel` does) so that the result can say how to reproduce it; an int is
    its own seed; a Generator has none to report."""
    if rng is None:
        rng = int(np.random.SeedSequence().entropy)
    seed = int(rng) if isinstance(rng, numbers.Integral) and not isinstance(rng, bool) else None
    return as_generator(rng), seed


def _batch_plan(steps, batches, transient, dim, name="batches"):
    steps = _int("steps", steps, 1)
    if batches is None:
        batches = min(DEFAULT_BATCHES, steps)
    batches = _int(name, batches, 1, steps)
    if transient is None:
        transient = max(10 * dim, steps // 100)
    transient = _int("transient", transient, 0)
    # Equal batches up to one step; the first ones get the remainder.
    ends = (np.arange(1, batches + 1, dtype=np.int64) * steps) // batches
    return steps, batches, transient, ends


def _batch_stats(values):
    """Batch-means standard error and lag-1 correlation of the batch means (NaN if undefined)."""
    values = np.asarray(values, dtype=float)
    b = values.size
    if b < 2 or not np.all(np.isfinite(values)):
        return math.nan, math.nan
    stderr = float(np.std(values, ddof=1) / math.sqrt(b))
    dev = values - values.mean()
    den = float(dev @ dev)
    lag1 = float(dev[1:] @ dev[:-1] / den) if b >= 3 and den > 0 else math.nan
    return stderr, lag1


def _empty_step_probability(pop: Population) -> float:
    with np.errstate(divide="ignore"):  # p_i = 1 gives log 0 = -inf, i.e. probability 0
        return float(np.exp(np.sum(np.log1p(-pop.activity))))


def _fmt(x, digits=4):
    return f"{x:.{digits}g}" if math.isfinite(x) else str(x)


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class LyapunovResult(Result):
    """Largest Lyapunov exponent of the market's random companion map.

    Attributes
    ----------
    exponent : float
        :math:`\\lambda_1` per step: the log growth over the measured steps divided by their
        number; ``-inf`` if the tangent vector became exactly zero.
    stderr : float
        Batch-means standard error: standard deviation of :attr:`batch_exponents` over
        ``sqrt(batches)``; NaN with a single batch or after a collapse.
    steps : int
        Measured steps.
    transient : int
        Steps iterated first and discarded (to align the tangent vector).
    dimension : int
        ``theta_max + 1``.
    batches : int
        Number of consecutive batches of :attr:`batch_exponents`.
    batch_exponents : ndarray
        Exponent of each batch (the raw diagnostic of :attr:`stderr`).
    batch_lag1 : float
        Lag-1 correlation of the batch means; near 0 when batches are long enough for
        :attr:`stderr` to be trusted.
    renormalize_every : int
        Period (in steps) of the bookkeeping renormalisations (which are also the points of
        the running estimate); in between, the vector is renormalised whenever its new
        component exceeds ``1e100`` in magnitude or the whole window falls below ``1e-100``.
    collapsed : bool
        The tangent vector became exactly zero; the exponent is then ``-inf``.
    collapse_step : int or None
        Steps done (transient included) when the zero vector was detected.
    empty_step_probability : float
        ``prod_i (1 - p_i)``, the probability that nobody trades at a step (see the module
        notes on exactly zero products).
    running_steps, running_exponent : ndarray
        The running estimate (log growth so far over steps so far) at each renormalisation
        checkpoint, for plotting the convergence.
    seed : int or None
        The seed that reproduces the result (None when a Generator was passed).
    """

    exponent: float
    stderr: float
    steps: int
    transient: int
    dimension: int
    batches: int
    batch_exponents: np.ndarray
    batch_lag1: float
    renormalize_every: int
    collapsed: bool
    collapse_step: int | None
    empty_step_probability: float
    running_steps: np.ndarray
    running_exponent: np.ndarray
    seed: int | None

    def summary(self) -> str:
        head = f"Largest Lyapunov exponent of the market's tangent map (dimension {self.dimension})"
        if self.collapsed:
            body = (
                f"  lambda_1 = -inf: the tangent vector became exactly zero after step "
                f"{self.collapse_step} (transient of {self.transient} included), so every "
                f"product J(n)...J(1) from then on is the zero map"
            )
        else:
            length = self.steps // self.batches
            body = (
                f"  lambda_1 = {self.exponent:.6g} +- {_fmt(self.stderr, 2)} per step "
                f"(batch means over {self.batches} batches of ~{length} steps; lag-1 correlation "
                f"of the batch means {_fmt(self.batch_lag1, 2)})"
            )
            if math.isfinite(self.batch_lag1) and self.batch_lag1 > _LAG1_WARN:
                body += "\n  warning: batch means are correlated; the stderr is likely too small"
        tail = (
            f"  {self.steps} measured steps after a transient of {self.transient}; "
            f"P(no trader active at a step) = {self.empty_step_probability:.3g}"
        )
        return "\n".join([head, body, tail])

    def plot(self, ax=None):
        """Running estimate of :math:`\\lambda_1` against steps, with the final +- stderr band."""
        ax = new_axes(ax)
        ok = np.isfinite(self.running_exponent)
        ax.plot(self.running_steps[ok], self.running_exponent[ok], color="C0", label="running")
        if math.isfinite(self.exponent):
            ax.axhline(self.exponent, color="C1", lw=1, label=r"$\lambda_1$")
            if math.isfinite(self.stderr):
                ax.axhspan(
                    self.exponent - self.stderr,
                    self.exponent + self.stderr,
                    color="C1",
                    alpha=0.3,
                    label=r"$\pm$ stderr",
                )
        else:
            ax.set_title(r"$\lambda_1 = -\infty$ (tangent vector collapsed)")
        ax.axhline(0.0, color="k", lw=0.5, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("measured steps")
        ax.set_ylabel(r"$\lambda_1$ estimate (per step)")
        ax.legend(loc="best")
        return ax


@dataclass(frozen=True, eq=False)
class LyapunovSpectrumResult(Result):
    """Leading Lyapunov exponents by QR re-orthonormalisation.

    Attributes
    ----------
    exponents : ndarray, shape (k,)
        :math:`\\lambda_1 \\ge \\dots \\ge \\lambda_k` per step (up to sampling error);
        ``-inf`` where a diagonal entry of ``R`` vanished to working precision (a step that
        maps the direction into the span of the previous ones, e.g. ``A_n(theta_max) = 0``
        makes ``J(n)`` singular; see ``market._compiled.SINGULAR_RTOL``).
    stderr : ndarray, shape (k,)
        Batch-means standard errors (NaN for infinite exponents or a single batch).
    steps, transient, dimension, k, batches : int
        As in :class:`LyapunovResult`; ``k`` exponents out of ``dimension``.
    batch_exponents : ndarray, shape (batches, k)
        The exponents of each batch (raw diagnostic).
    batch_lag1 : ndarray, shape (k,)
        Lag-1 correlation of the batch means of each exponent.
    reorthonormalize_every : int
        Steps between QR factorisations.
    empty_step_probability : float
        ``prod_i (1 - p_i)``.
    seed : int or None
        The seed that reproduces the result (None when a Generator was passed).
    """

    exponents: np.ndarray
    stderr: np.ndarray
    steps: int
    transient: int
    dimension: int
    k: int
    batches: int
    batch_exponents: np.ndarray
    batch_lag1: np.ndarray
    reorthonormalize_every: int
    empty_step_probability: float
    seed: int | None

    def summary(self) -> str:
        lines = [
            f"Lyapunov spectrum: {self.k} of {self.dimension} exponents (QR every "
            f"{self.reorthonormalize_every} step(s); {self.steps} steps after a transient of "
            f"{self.transient}; batch means over {self.batches} batches)"
        ]
        for i, (lam, se, r1) in enumerate(zip(self.exponents, self.stderr, self.batch_lag1), 1):
            lines.append(
                f"  lambda_{i} = {_fmt(lam, 6)} +- {_fmt(se, 2)}   (lag-1 corr {_fmt(r1, 2)})"
            )
        lines.append(f"  P(no trader active at a step) = {self.empty_step_probability:.3g}")
        return "\n".join(lines)

    def plot(self, ax=None):
        """The exponents against their index with +- stderr error bars."""
        ax = new_axes(ax)
        idx = np.arange(1, self.k + 1)
        ok = np.isfinite(self.exponents)
        err = np.where(np.isfinite(self.stderr), self.stderr, 0.0)
        ax.errorbar(idx[ok], self.exponents[ok], yerr=err[ok], fmt="o", capsize=3)
        if not ok.all():
            low = np.min(self.exponents[ok]) if ok.any() else 0.0
            ax.plot(idx[~ok], np.full((~ok).sum(), low), "v", color="C3", label=r"$-\infty$")
            ax.legend(loc="best")
        ax.axhline(0.0, color="k", lw=0.5, ls="--")
        from matplotlib.ticker import MaxNLocator

        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("index i")
        ax.set_ylabel(r"$\lambda_i$ (per step)")
        return ax


@dataclass(frozen=True, eq=False)
class CriticalPointResult(Result):
    """The parameter value at which the largest Lyapunov exponent crosses zero.

    Attributes
    ----------
    parameter : str
        ``"capital"`` or ``"activity"``: the common value that was varied.
    value : float
        The root found by Brent's method on common random numbers.
    stderr : float
        Delta-method uncertainty ``stderr(lambda_1(value)) / slope``; NaN if the slope is not
        positive.
    exponent, exponent_stderr : float
        :math:`\\lambda_1` and its batch-means standard error at :attr:`value`.
    slope : float
        :math:`d\\lambda_1/dx` at the root, by a central difference over
        ``value * (1 -+ slope_step)`` (narrowed symmetrically to stay in the parameter's
        domain, e.g. ``p <= 1``).
    bracket : tuple of float
        The interval whose ends gave opposite signs, where the search started.
    final_bracket : tuple of float
        The narrowest interval with opposite signs among all evaluations.
    evaluations : pandas.DataFrame
        Every evaluation in order (index ``evaluation``), columns ``[parameter, "exponent",
        "stderr", "collapsed"]``: the raw diagnostic.
    steps : int
        Measured steps of every evaluation.
    seed : int
        The seed of ``numpy.random.default_rng`` that every evaluation restarts from.
    population : Population
        The population at :attr:`value` (lags as drawn once for all evaluations).
    """

    parameter: str
    value: float
    stderr: float
    exponent: float
    exponent_stderr: float
    slope: float
    bracket: tuple
    final_bracket: tuple
    evaluations: pd.DataFrame
    steps: int
    seed: int
    population: Population

    def summary(self) -> str:
        lo, hi = self.final_bracket
        return "\n".join(
            [
                f"Critical {self.parameter} (largest Lyapunov exponent = 0)",
                f"  {self.parameter}* = {self.value:.6g} +- {_fmt(self.stderr, 2)} "
                f"(delta method: stderr of lambda_1 / slope)",
                f"  lambda_1({self.parameter}*) = {_fmt(self.exponent, 4)} "
                f"+- {_fmt(self.exponent_stderr, 2)}; slope d lambda_1 / d {self.parameter} = "
                f"{_fmt(self.slope, 4)}",
                f"  bracket {self.bracket[0]:.6g} .. {self.bracket[1]:.6g}; final bracket "
                f"{lo:.6g} .. {hi:.6g}; {len(self.evaluations)} evaluations of {self.steps} "
                f"steps each, common random numbers from seed {self.seed}",
            ]
        )

    def plot(self, ax=None):
        """:math:`\\lambda_1` against the parameter with error bars, the root marked."""
        ax = new_axes(ax)
        ev = self.evaluations.sort_values(self.parameter)
        ok = np.isfinite(ev["exponent"].to_numpy())
        x = ev[self.parameter].to_numpy()[ok]
        y = ev["exponent"].to_numpy()[ok]
        err = np.nan_to_num(ev["stderr"].to_numpy()[ok], nan=0.0)
        ax.errorbar(x, y, yerr=err, fmt="o-", ms=4, capsize=2, label=r"$\lambda_1$")
        ax.axhline(0.0, color="k", lw=0.5, ls="--")
        ax.axvline(self.value, color="C3", lw=1, label=f"{self.parameter}* = {self.value:.4g}")
        if math.isfinite(self.stderr):
            ax.axvspan(self.value - self.stderr, self.value + self.stderr, color="C3", alpha=0.2)
        ax.set_xlabel(self.parameter)
        ax.set_ylabel(r"$\lambda_1$ (per step)")
        ax.legend(loc="best")
        return ax


# --------------------------------------------------------------------------- estimators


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
    engine's sampler (:func:`market._compiled.sample_active`) from the same generator. The
    window is kept as a ring buffer of length ``theta_max + 1``: applying ``J(n)`` computes the
    one new component from the active traders and shifts the rest, so a step costs
    O(active traders). The log of the norm is accumulated at every renormalisation.

    Parameters
    ----------
    population : Population or object with a ``.population``
        The traders (e.g. a :class:`market.FarmerModel`).
    steps : int
        Measured steps (>= 1), after the transient.
    rng : int, numpy.random.Generator or None
        Seed or generator for the initial vector and the activations; a Generator's state
        advances in place. None draws a fresh seed, reported as :attr:`LyapunovResult.seed`.
    transient : int, optional
        Steps iterated first and discarded; default ``max(10 * dim, steps // 100)``.
    renormalize_every : int, optional
        Period of the bookkeeping renormalisations, which are the points of the running
        estimate; default ``max(100, dim)``. Overflow and underflow are prevented independently
        of it: the vector is renormalised whenever its new component exceeds 1e100, or when the
        whole window has fallen below 1e-100.
    batches : int, optional
        Consecutive batches for the batch-means standard error (``1 <= batches <= steps``);
        default ``min(100, steps)``.

    Returns
    -------
    LyapunovResult

    Raises
    ------
    ValueError
        For a non-population argument, an empty population, ``steps < 1``, a bad
        ``transient``, ``renormalize_every`` or ``batches``, or an ``rng`` that is neither an
        int seed nor a Generator.

    Notes
    -----
    The dimension is ``theta_max + 1`` (1 for value investors only, where the map is
    multiplication by ``-alpha^vi_n`` and ``lambda_1 = E[log alpha^vi_n]``). Exactly zero
    vectors are detected and reported as ``-inf`` (see the module docstring).
    """
    pop = _population(population)
    dim = pop.max_lag + 1
    steps, batches, transient, ends = _batch_plan(steps, batches, transient, dim)
    every = max(100, dim) if renormalize_every is None else renormalize_every
    every = _int("renormalize_every", every, 1)
    rng, seed = _generator(rng)

    checkpoints = np.union1d(np.arange(every, steps + 1, every, dtype=np.int64), ends)
    sampler = ActivationSampler(pop.activity)
    x0 = rng.standard_normal(dim)
    x0 /= np.linalg.norm(x0)
    cum, collapse = largest_exponent_kernel(
        rng,
        sampler.members,
        sampler.bin_ptr,
        sampler.bin_rate,
        sampler.accept,
        np.ascontiguousarray(pop.alpha, dtype=np.float64),
        np.ascontiguousarray(pop.lag, dtype=np.int64),
        x0,
        transient,
        checkpoints,
    )
    collapsed = collapse >= 0
    at_end = np.searchsorted(checkpoints, ends)
    closing = cum[at_end]
    opening = np.concatenate([[0.0], closing[:-1]])
    lengths = np.diff(np.concatenate([[0], ends]))
    if collapsed:
        batch_exp = np.full(batches, -math.inf)
        exponent, stderr, lag1 = -math.inf, math.nan, math.nan
    else:
        batch_exp = (closing - opening) / lengths
        exponent = float(cum[-1] / steps)
        stderr, lag1 = _batch_stats(batch_exp)
    return LyapunovResult(
        exponent=exponent,
        stderr=stderr,
        steps=steps,
        transient=transient,
        dimension=dim,
        batches=batches,
        batch_exponents=batch_exp,
        batch_lag1=lag1,
        renormalize_every=every,
        collapsed=collapsed,
        collapse_step=int(collapse) if collapsed else None,
        empty_step_probability=_empty_step_probability(pop),
        running_steps=checkpoints,
        running_exponent=cum / checkpoints,
        seed=seed,
    )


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
        Number of exponents, ``1 <= k <= dim``. Default: all ``dim`` of them, allowed only up
        to :data:`MAX_FULL_SPECTRUM_DIM`; a ``k`` above it is computed with a warning (the
        cost per step grows as ``dim * k**2``).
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
    k = _int("k", k, 1, dim)
    if k > MAX_FULL_SPECTRUM_DIM:
        warnings.warn(
            f"lyapunov_spectrum: k = {k} exponents of dimension {dim} cost ~{dim * k * k} flops "
            f"per QR step; this may take long",
            RuntimeWarning,
            stacklevel=2,
        )
    steps, batches, transient, ends = _batch_plan(steps, batches, transient, dim)
    every = _int("reorthonormalize_every", reorthonormalize_every, 1)
    rng, seed = _generator(rng)

    sampler = ActivationSampler(pop.activity)
    q0 = np.ascontiguousarray(np.linalg.qr(rng.standard_normal((dim, k)))[0])
    sums = spectrum_kernel(
        rng,
        sampler.members,
        sampler.bin_ptr,
        sampler.bin_rate,
        sampler.accept,
        np.ascontiguousarray(pop.alpha, dtype=np.float64),
        np.ascontiguousarray(pop.lag, dtype=np.int64),
        q0,
        transient,
        ends,
        every,
    )
    lengths = np.diff(np.concatenate([[0], ends])).astype(float)
    with np.errstate(invalid="ignore"):
        batch_exp = sums / lengths[:, None]
        exponents = sums.sum(axis=0) / steps
    exponents = np.where(np.isnan(exponents), -math.inf, exponents)
    stats = [_batch_stats(batch_exp[:, j]) for j in range(k)]
    return LyapunovSpectrumResult(
        exponents=exponents,
        stderr=np.array([s for s, _ in stats]),
        steps=steps,
        transient=transient,
        dimension=dim,
        k=k,
        batches=batches,
        batch_exponents=batch_exp,
        batch_lag1=np.array([r for _, r in stats]),
        reorthonormalize_every=every,
        empty_step_probability=_empty_step_probability(pop),
        seed=seed,
    )


# --------------------------------------------------------------------------- critical points


def _sign_word(x):
    return "positive" if x > 0 else ("negative" if x < 0 else "zero")


def _find_root(name, make, default_bracket, bracket, steps, rng, xtol, slope_step, lo_limit,
               hi_limit, kwargs):
    """Shared engine of :func:`critical_capital` and :func:`critical_activity`.

    ``make(x)`` returns the population at parameter ``x``; ``default_bracket(evaluate)`` searches
    a sign change when ``bracket`` is None.
    """
    from scipy.optimize import brentq

    _int("steps", steps, 1)
    if xtol is not None and not (
        isinstance(xtol, numbers.Real) and math.isfinite(xtol) and xtol > 0
    ):
        raise ValueError(f"xtol: expected a finite number > 0, got {xtol!r}")
    seed = int(rng.integers(np.iinfo(np.int64).max))
    records = []
    cache = {}

    def evaluate(x):
        x = float(x)
        if x not in cache:
            res = largest_lyapunov(make(x), steps, np.random.default_rng(seed), **kwargs)
            cache[x] = res
            records.append((x, res.exponent, res.stderr, res.collapsed))
        return cache[x].exponent

    if bracket is None:
        lo, hi = default_bracket(evaluate)
    else:
        try:
            lo, hi = (float(v) for v in bracket)
        except (TypeError, ValueError):
            raise ValueError(f"bracket: expected two numbers (lo, hi), got {bracket!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo_limit <= lo < hi <= hi_limit):
            raise ValueError(
                f"bracket: expected {lo_limit:g} <= lo < hi <= {hi_limit:g}, got {bracket!r}"
            )
        f_lo, f_hi = evaluate(lo), evaluate(hi)
        straddles = (f_lo <= 0 <= f_hi) or (f_lo >= 0 >= f_hi)
        if not straddles or f_lo == f_hi:
            raise ValueError(
                f"bracket: lambda_1 does not change sign on [{lo:g}, {hi:g}]: "
                f"lambda_1({name}={lo:g}) = {_fmt(f_lo)} ({_sign_word(f_lo)}) and "
                f"lambda_1({name}={hi:g}) = {_fmt(f_hi)} ({_sign_word(f_hi)})"
            )
    if xtol is None:
        xtol = 1e-4 * max(abs(lo), abs(hi))

    def f(x):
        lam = evaluate(x)
        return lam if math.isfinite(lam) else _NEG_SURROGATE

    if evaluate(lo) == 0:
        root = lo
    elif evaluate(hi) == 0:
        root = hi
    else:
        root = brentq(f, lo, hi, xtol=xtol, maxiter=200)
    evaluate(root)
    at_root = cache[float(root)]

    # Symmetric about the root (second-order accurate), shrunk to stay in the domain.
    h = min(slope_step * abs(root), hi_limit - root, root - lo_limit)
    a, b = root - h, root + h
    slope = math.nan
    if h > 0:
        fa, fb = evaluate(a), evaluate(b)
        if math.isfinite(fa) and math.isfinite(fb):
            slope = (fb - fa) / (b - a)
    se = at_root.stderr / slope if slope > 0 else math.nan

    ev = pd.DataFrame.from_records(records, columns=[name, "exponent", "stderr", "collapsed"])
    ev.index.name = "evaluation"
    x_all = ev[name].to_numpy()
    s_all = np.sign(ev["exponent"].to_numpy())
    s_lo, s_hi = np.sign(evaluate(lo)), np.sign(evaluate(hi))
    left = x_all[(x_all <= root) & (s_all == s_lo)]
    right = x_all[(x_all >= root) & (s_all == s_hi)]
    final = (float(left.max()) if left.size else lo, float(right.min()) if right.size else hi)
    return CriticalPointResult(
        parameter=name,
        value=float(root),
        stderr=float(se),
        exponent=at_root.exponent,
        exponent_stderr=at_root.stderr,
        slope=float(slope),
        bracket=(lo, hi),
        final_bracket=final,
        evaluations=ev,
        steps=at_root.steps,
        seed=seed,
        population=make(float(root)),
    )


def _check_slope_step(slope_step):
    if not (isinstance(slope_step, numbers.Real) and 0 < slope_step < 1):
        raise ValueError(f"slope_step: expected a number in (0, 1), got {slope_step!r}")
    return float(slope_step)


_MAX_EXPANSIONS = 30


def critical_capital(
    n_value: int,
    n_trend: int,
    activity,
    lag,
    liquidity: float = 1.0,
    steps: int = 10**6,
    rng=None,
    bracket=None,
    xtol: float | None = None,
    *,
    transient: int | None = None,
    batches: int | None = None,
    renormalize_every: int | None = None,
    slope_step: float = 0.05,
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
    n_value, n_trend : int
        Numbers of value investors and trend followers.
    activity : float, sequence or mapping
        ``p_i`` as accepted by :func:`market.population.build_population`.
    lag : int, sequence or (min, max) tuple
        Trend-follower lags as accepted by ``build_population`` (a range is drawn from ``rng``).
    liquidity : float
        ``lambda``.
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

    Returns
    -------
    CriticalPointResult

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
    base = build_population(
        n_value, n_trend, capital=1.0, activity=activity, lag=lag, liquidity=liquidity, rng=rng
    )
    _population(base)
    slope_step = _check_slope_step(slope_step)
    n = base.n

    def make(c):
        return replace(base, capital=np.full(n, c))

    def default_bracket(evaluate):
        total_p = float(np.sum(base.activity))
        if total_p == 0:
            raise ValueError(
                "activity: every trader has activity 0, so lambda_1 = -inf for every capital"
            )
        return _expand(evaluate, base.liquidity / total_p, "capital", math.inf)

    kwargs = dict(transient=transient, batches=batches, renormalize_every=renormalize_every)
    return _find_root(
        "capital", make, default_bracket, bracket, steps, rng, xtol, slope_step, 0.0, math.inf,
        kwargs,
    )


def critical_activity(
    n_value: int,
    n_trend: int,
    capital,
    lag,
    liquidity: float = 1.0,
    steps: int = 10**6,
    rng=None,
    bracket=None,
    xtol: float | None = None,
    *,
    transient: int | None = None,
    batches: int | None = None,
    renormalize_every: int | None = None,
    slope_step: float = 0.05,
) -> CriticalPointResult:
    """The common activity ``p`` at which the largest Lyapunov exponent is zero.

    As :func:`critical_capital` with the roles of capital and activity exchanged: ``capital``
    is fixed (anything ``build_population`` accepts) and every trader gets activity ``p``.
    With common random numbers the sampler's exponential draws are shared across ``p`` (the
    gaps scale with ``1 / -log(1 - p)``), so the active sets change little with ``p``.

    The default bracket starts from ``[1/4, 1]`` and divides the lower end by 4 until the
    exponent is negative; a ValueError says so if :math:`\\lambda_1(1) \\le 0` (no critical
    activity in ``(0, 1]``). Other parameters and the result are as in
    :func:`critical_capital`.
    """
    rng, _ = _generator(rng)
    base = build_population(
        n_value, n_trend, capital=capital, activity=1.0, lag=lag, liquidity=liquidity, rng=rng
    )
    _population(base)
    slope_step = _check_slope_step(slope_step)
    n = base.n

    def make(p):
        return replace(base, activity=np.full(n, p))

    def default_bracket(evaluate):
        top = evaluate(1.0)
        if not top > 0:
            raise ValueError(
                f"activity: lambda_1 = {_fmt(top)} ({_sign_word(top)}) even with every trader "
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

    kwargs = dict(transient=transient, batches=batches, renormalize_every=renormalize_every)
    return _find_root(
        "activity", make, default_bracket, bracket, steps, rng, xtol, slope_step, 0.0, 1.0,
        kwargs,
    )


def _expand(evaluate, guess, name, hi_limit):
    """Find ``lo < hi`` with ``lambda_1(lo) < 0 < lambda_1(hi)`` by factors of 4 from ``guess``."""
    f0 = evaluate(guess)
    if f0 == 0:
        return guess, 4 * guess  # the root finder sees lambda_1(lo) = 0 and stops there
    up = f0 < 0
    x, fx = guess, f0
    for _ in range(_MAX_EXPANSIONS):
        nx = x * 4 if up else x / 4
        if nx > hi_limit:
            break
        fn = evaluate(nx)
        if (fn >= 0) if up else (fn <= 0):
            return (x, nx) if up else (nx, x)
        x, fx = nx, fn
    raise ValueError(
        f"{name}: no sign change of lambda_1 found between {name} = {guess:.3g} and "
        f"{x:.3g}: lambda_1 is {_sign_word(f0)} ({_fmt(f0)}) at the first and "
        f"{_sign_word(fx)} ({_fmt(fx)}) at the last"
    )
