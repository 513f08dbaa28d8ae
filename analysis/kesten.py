r"""Value investors only: the returns as a Kesten process and their tail exponent (paper 2.4, B).

With value investors only (``docs/model.md``; paper section 2.4, eq. "eq vi") the returns obey

.. math::

    r_{n+1} = -\alpha_n r_n + \alpha_n \eta_n, \qquad
    \alpha_n = \sum_i \alpha_i \delta_{i,n}, \quad \delta_{i,n} \sim \mathrm{Bernoulli}(p_i),

a random affine recursion (a Kesten process) with multiplier :math:`m_n = -\alpha_n` and additive
term :math:`q_n = \alpha_n \eta_n`. With equal :math:`\alpha_i = \alpha` and :math:`p_i = p`,
:math:`\alpha_n = \alpha K_n`, :math:`K_n \sim \mathrm{Binomial}(N, p)`, and

.. math::

    E[\alpha_n^k] = \alpha^k M^{(k)}, \qquad
    M^{(k)} = \sum_{i=0}^{N} i^k \binom{N}{i} p^i (1-p)^{N-i}

(appendix B, eq. "moments"); the paper's case :math:`N = 1000`, :math:`p = 9.5 \cdot 10^{-3}`,
:math:`\alpha = 0.1` gives 0.95, 0.996598 and 1.13478 for ``k = 1, 2, 3``.

The tail exponent
-----------------
By Kesten's theorem (Kesten 1973; Goldie 1991 for the signed case used here) the stationary law
has :math:`P(|r| > x) \sim C x^{-\mu}` where :math:`\mu > 0` solves
:math:`\Lambda(\mu) := E[\alpha_n^\mu] = 1`; the event :math:`\alpha_n = 0` contributes 0 to
:math:`\Lambda(s)` for every :math:`s > 0`. When does that root exist?

* :math:`\log \Lambda(s)` is convex in :math:`s` (Hölder), and as :math:`s \to 0^+` it tends to
  :math:`\log P(\alpha_n > 0) \le 0`; when :math:`P(\alpha_n = 0) = 0` its slope there is
  :math:`E[\log \alpha_n]`.
* **Stationarity** needs a negative Lyapunov exponent, :math:`E[\log \alpha_n] < 0`. If
  :math:`\alpha_n = 0` with positive probability (every :math:`p_i < 1`), then
  :math:`E[\log \alpha_n] = -\infty`: the process forgets its past at every such step
  (:math:`r_{n+1} = 0` exactly) and is stationary whatever the other values. If some
  :math:`p_i = 1`, :math:`\alpha_n > 0` always and :math:`E[\log \alpha_n]` must be negative;
  if it is :math:`\ge 0` there is no stationary law and no root (``ValueError``, "not
  stationary"). When :math:`P(\alpha_n = 0)` is positive but below ``1e-10`` while
  :math:`E[\log \alpha_n \mid \alpha_n > 0] \ge 0`, a root exists but lies within about
  :math:`P(\alpha_n = 0)` of 0 and the process resets too rarely to be stationary on any
  simulated horizon: that is reported as "not stationary in practice".
* **A power tail** needs :math:`P(\alpha_n > 1) > 0`, i.e. the largest possible value
  :math:`\sum_{i: p_i > 0} \alpha_i` (:math:`\alpha N` when homogeneous) exceeds 1: then
  :math:`\Lambda(s) \to \infty` and, by convexity, :math:`\log \Lambda` crosses 0 exactly once.
  Otherwise :math:`\alpha_n \le 1` always, :math:`\Lambda(s) < 1` for every :math:`s > 0`, every
  moment of the stationary law is finite and the tails are lighter than any power
  (``ValueError``, "every moment stays below 1").

Kesten's theorem also needs :math:`\sigma_\eta > 0` (so that :math:`q_n/(1-m_n)` is not
degenerate) and :math:`\log \alpha_n` on :math:`\{\alpha_n > 0\}` non-arithmetic. In the
homogeneous case the latter holds for :math:`N \ge 3` and ``0 < p < 1`` (the values
:math:`\log 2` and :math:`\log 3` apart are incommensurable); for :math:`N \le 2` it fails and :math:`x^\mu P(|r| > x)` oscillates log-periodically between two
positive bounds instead of converging, with the same :math:`\mu`.

The intervals
-------------
:math:`I_{k,k+1} = \,]\,(M^{(k+1)})^{-1/(k+1)}, (M^{(k)})^{-1/k}[` (section 2.4): if
:math:`\alpha \in I_{k,k+1}` then :math:`\Lambda(k) < 1 < \Lambda(k+1)` and
:math:`\mu \in (k, k+1)`.
By Lyapunov's inequality :math:`(M^{(k)})^{1/k}` increases with ``k`` for every ``p`` in
``(0, 1)``, so the intervals are always ordered and adjacent (the paper's Lemma 0 asks for
``p`` small, which is sufficient but not needed).

Computation
-----------
:math:`M^{(k)}` is summed in log space, :math:`\log\binom{N}{i} = -\log(N+1) -
\log B(N-i+1, i+1)` with ``scipy.special.betaln`` and ``logsumexp``, so ``N`` up to
:math:`10^6` and any real ``k > 0`` neither overflow nor lose the small terms. :math:`\mu` is the
root of :math:`\log\Lambda(s)` by ``scipy.optimize.brentq`` on a bracket found by doubling
(or halving) from ``s = 1``. For the root, atoms of the law of :math:`\alpha_n` with probability
below :math:`e^{-1500}` are set aside; if their total mass, placed at the largest value, could
move :math:`\Lambda(\mu)` by more than ``1e-15``, the root is recomputed on the full law.

For heterogeneous investors (:func:`kesten_exponent_heterogeneous`) the law of
:math:`\alpha_n` is the convolution over the distinct :math:`(\alpha_i, p_i)` pairs of scaled
binomial counts. It is computed exactly when the support stays small (few distinct pairs, or
commensurate alphas whose sums coincide); otherwise :math:`\Lambda(s)` is estimated by Monte
Carlo with its standard error, and :math:`\mu` with a delta-method error.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.special import betaln, logsumexp

from .common import as_generator
from .results import Result, new_axes

__all__ = [
    "IntervalsResult",
    "KestenResult",
    "binomial_moment",
    "activity_moment",
    "moment_intervals",
    "interval_of",
    "kesten_exponent",
    "kesten_exponent_heterogeneous",
    "binomial_draws",
    "BINOMIAL_GROUPS",
    "MAX_K_MAX",
    "MAX_N",
    "predicted_autocorrelation",
    "predicted_variance",
]

#: Atoms of the law of alpha_n with log-probability below this are dropped (their total mass is
#: tracked and the root is checked against it; see :class:`_Law`).
_LOG_FLOOR = -1500.0
#: Largest homogeneous ``N``: the binomial law is held as ``N + 1`` atoms (8 bytes each and a
#: pass per moment order), so 10**7 is 80 MB and about a second per order.
MAX_N = 10**7
#: Largest ``k_max`` (integer moments and intervals reported). Each order costs one pass over
#: the law's atoms (up to ``N + 1`` of them), so the cost is O(k_max * N): at the bound and
#: ``N = 10**6`` about 1.5 s. Tail exponents of interest are a few units (the paper's is near
#: 2), and an interval ``I_{k,k+1}`` beyond 100 says only that the tails are very light.
MAX_K_MAX = 100
#: Most (order, atom) pairs one call of :func:`binomial_moment` or :func:`activity_moment`
#: evaluates (``len(k) * N``): about ten seconds at the bound.
_MAX_MOMENT_TERMS = 10**9
#: Largest exact support (after merging equal values) before falling back to Monte Carlo.
_MAX_ATOMS = 1_000_000
#: Largest intermediate outer product formed while convolving one group in.
_MAX_PRODUCT = 8_000_000
#: Atom values closer than this (relative) are merged: sums of commensurate alphas.
_MERGE_RTOL = 1e-12
#: Up to this many distinct (alpha, p) groups, one binomial per group and draw
#: (:func:`binomial_draws`) is the cheaper Monte Carlo; beyond, drawing the active set, as
#: ``market.kesten`` does with the engine's sampler, costs less.
BINOMIAL_GROUPS = 64


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _check_n(n) -> int:
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, numbers.Integral) \
            or not 1 <= n <= MAX_N:
        raise ValueError(
            f"n: the number of value investors must be an integer in [1, {MAX_N}] (MAX_N: the "
            f"law of K has N + 1 atoms), got {n!r}"
        )
    return int(n)


def _check_real(name, value, lo, hi, what) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: expected {what}, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name}: expected {what}, got {value!r}")
    return value


def _check_p(p) -> float:
    return _check_real("p", p, 0.0, 1.0, "a probability in [0, 1]")


def _check_alpha(alpha) -> float:
    return _check_real("alpha", alpha, 0.0, math.inf, "a finite normalised capital >= 0")


def _check_orders(k) -> tuple[np.ndarray, bool]:
    scalar = np.ndim(k) == 0
    try:
        arr = np.atleast_1d(np.asarray(k, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(f"k: expected real moment orders > 0, got {k!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"k: expected a number or a non-empty 1-D array, got shape {arr.shape}")
    bad = ~np.isfinite(arr) | (arr <= 0)
    if bad.any():
        raise ValueError(f"k: moment orders must be finite and > 0, got {arr[bad][0]!r}")
    return arr, scalar


def _check_k_max(k_max) -> int:
    if isinstance(k_max, (bool, np.bool_)) or not isinstance(k_max, numbers.Integral) \
            or not 1 <= k_max <= MAX_K_MAX:
        raise ValueError(
            f"k_max: expected an integer in [1, {MAX_K_MAX}] (MAX_K_MAX: the cost grows as "
            f"k_max * N), got {k_max!r}"
        )
    return int(k_max)


def _check_terms(orders: np.ndarray, n: int):
    if orders.size * (n + 1) > _MAX_MOMENT_TERMS:
        raise ValueError(
            f"k: {orders.size} orders of a law with {n + 1} atoms is "
            f"{orders.size * (n + 1):.3g} terms; at most {_MAX_MOMENT_TERMS:.0e} per call "
            f"(split k into smaller arrays)"
        )


def _log1m_exp(log_q: float) -> float:
    """``log(1 - exp(log_q))`` for ``log_q <= 0``, accurate when ``exp(log_q)`` rounds to 1.

    ``P(alpha_n = 0) = (1 - p)**N`` is 1 in floating point for ``p = 1e-300``; its complement
    ``-expm1(N log1p(-p))`` is still ``N p`` to full precision.
    """
    if log_q == -math.inf:
        return 0.0
    if log_q > -math.log(2.0):
        return math.log(-math.expm1(log_q))
    return math.log1p(-math.exp(log_q))


def _exp(log_values):
    """``exp`` of log moments: ``inf`` (not a warning) where the moment exceeds float64."""
    with np.errstate(over="ignore"):
        return np.exp(log_values)


# --------------------------------------------------------------------------------------------
# Binomial moments
# --------------------------------------------------------------------------------------------


def _log_binomial_pmf(n: int, p: float) -> np.ndarray:
    """``log P(K = i)``, ``i = 0..n``, for ``K ~ Binomial(n, p)`` with ``0 < p < 1``."""
    i = np.arange(n + 1, dtype=float)
    log_choose = -math.log1p(n) - betaln(n - i + 1.0, i + 1.0)
    return log_choose + i * math.log(p) + (n - i) * math.log1p(-p)


def _log_moments_of_atoms(orders: np.ndarray, log_v: np.ndarray, log_p: np.ndarray) -> np.ndarray:
    """``log sum_j exp(log_p_j + s log_v_j)`` for each ``s`` in ``orders`` (chunked)."""
    out = np.empty(orders.size)
    chunk = max(1, 4_000_000 // max(1, log_v.size))
    for lo in range(0, orders.size, chunk):
        terms = log_p[None, :] + orders[lo : lo + chunk, None] * log_v[None, :]
        top = terms.max(axis=1, keepdims=True)
        top[~np.isfinite(top)] = 0.0
        np.exp(terms - top, out=terms)  # the largest term becomes 1: no overflow, no underflow
        out[lo : lo + chunk] = np.log(terms.sum(axis=1)) + top[:, 0]
    return out


def _log_binomial_moment(orders: np.ndarray, n: int, p: float) -> np.ndarray:
    if p == 0.0:
        return np.full(orders.size, -np.inf)
    if p == 1.0:
        return orders * math.log(n)
    log_pmf = _log_binomial_pmf(n, p)[1:]  # the i = 0 term is 0 for every order k > 0
    return _log_moments_of_atoms(orders, np.log(np.arange(1, n + 1, dtype=float)), log_pmf)


def _shape(values: np.ndarray, scalar: bool):
    return float(values[0]) if scalar else values


def binomial_moment(k, n: int, p: float, *, log: bool = False):
    r"""The binomial moment :math:`M^{(k)} = E[K^k]`, :math:`K \sim \mathrm{Binomial}(N, p)`.

    Parameters
    ----------
    k : float or array_like
        Moment orders, real and ``> 0``.
    n : int
        ``N >= 1``.
    p : float
        ``p`` in ``[0, 1]``; ``p = 0`` gives 0 and ``p = 1`` gives ``N**k`` exactly.
    log : bool
        Return :math:`\log M^{(k)}` (``-inf`` for ``p = 0``), which never overflows.

    Returns
    -------
    float or ndarray
        Same shape as ``k``; ``inf`` where the moment exceeds the float64 range (``log=True``
        gives its logarithm).

    Raises
    ------
    ValueError
        Bad ``k``, ``n`` or ``p`` (named), or more than 1e9 terms ``len(k) * (N + 1)``.

    Notes
    -----
    The sum over ``i = 1..N`` is taken in log space (``betaln``, ``logsumexp``; module
    docstring), so ``N = 10**6`` costs a few tens of milliseconds per order. The relative
    accuracy is set by the rounding of log-binomial coefficients of size up to ``N log N``:
    about 1e-13 for ``N = 10**3`` and 1e-10 for ``N = 10**6``.
    """
    orders, scalar = _check_orders(k)
    n, p = _check_n(n), _check_p(p)
    _check_terms(orders, n)
    out = _log_binomial_moment(orders, n, p)
    return _shape(out if log else _exp(out), scalar)


def activity_moment(k, n: int, p: float, alpha: float, *, log: bool = False):
    r""":math:`E[\alpha_n^k] = \alpha^k M^{(k)}` for :math:`\alpha_n = \alpha K_n` (homogeneous).

    Parameters
    ----------
    k : float or array_like
        Orders ``> 0``.
    n, p : int, float
        ``N >= 1`` value investors, each active with probability ``p``.
    alpha : float
        Normalised capital ``alpha = c / lambda >= 0`` of each.
    log : bool
        Return the logarithm.

    Returns
    -------
    float or ndarray
    """
    orders, scalar = _check_orders(k)
    n, p, alpha = _check_n(n), _check_p(p), _check_alpha(alpha)
    _check_terms(orders, n)
    if alpha == 0.0:
        out = np.full(orders.size, -np.inf)
    else:
        out = orders * math.log(alpha) + _log_binomial_moment(orders, n, p)
    return _shape(out if log else _exp(out), scalar)


# --------------------------------------------------------------------------------------------
# The intervals I_{k,k+1}
# --------------------------------------------------------------------------------------------


def _interval_from_log_moments(log_m: np.ndarray, can_be_zero: bool):
    """``k`` with ``log E[a^k] < 0 < log E[a^(k+1)]`` (``log_m[j]`` is order ``j + 1``).

    0 when already ``E[a] > 1`` while ``P(a = 0) > 0`` (then ``mu`` is in ``(0, 1)``); ``None``
    when no such ``k <= len(log_m) - 1`` or on an endpoint.
    """
    if log_m[0] > 0:
        return 0 if can_be_zero else None
    for j in range(log_m.size - 1):
        if log_m[j] < 0 < log_m[j + 1]:
            return j + 1
    return None


@dataclass(frozen=True)
class IntervalsResult(Result):
    r"""The paper's intervals :math:`I_{k,k+1} = ]M^{(k+1)\,-1/(k+1)}, M^{(k)\,-1/k}[`.

    Attributes
    ----------
    k : ndarray of int64
        ``1..k_max``.
    lower, upper : ndarray of float64
        Endpoints of :math:`I_{k,k+1}`: ``alpha`` in it gives ``mu`` in ``(k, k+1)``.
    moments : ndarray of float64
        :math:`M^{(j)}`, ``j = 1..k_max + 1``.
    n : int
    p : float
    """

    k: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    moments: np.ndarray
    n: int
    p: float

    def which(self, alpha: float):
        """The ``k`` with ``alpha`` in :math:`I_{k,k+1}`, as :func:`interval_of`."""
        return interval_of(alpha, self.n, self.p, k_max=int(self.k[-1]))

    def summary(self) -> str:
        lines = [
            f"Intervals I_(k,k+1) for N = {self.n}, p = {self.p:g}: alpha in I_(k,k+1) "
            "gives mu in (k, k+1)",
            f"{'k':>4} {'lower':>14} {'upper':>14}",
        ]
        for k, lo, hi in zip(self.k, self.lower, self.upper):
            lines.append(f"{k:>4d} {lo:>14.8g} {hi:>14.8g}")
        return "\n".join(lines)

    def plot(self, ax=None, *, alpha: float | None = None):
        """Each interval as a horizontal bar at height ``k``; ``alpha`` adds a vertical line."""
        ax = new_axes(ax)
        ax.hlines(self.k, self.lower, self.upper, lw=4, label=r"$I_{k,k+1}$")
        if alpha is not None:
            ax.axvline(alpha, color="k", ls="--", lw=1, label=rf"$\alpha$ = {alpha:g}")
        ax.set_xscale("log")
        ax.set_xlabel(r"normalised capital $\alpha$")
        ax.set_ylabel(r"$k$ ($\mu \in (k, k+1)$)")
        ax.set_title(f"Moment intervals, N = {self.n}, p = {self.p:g}")
        ax.legend()
        return ax


def moment_intervals(n: int, p: float, k_max: int = 10) -> IntervalsResult:
    """The intervals :math:`I_{k,k+1}`, ``k = 1..k_max``, of the paper's section 2.4.

    Parameters
    ----------
    n : int
        ``N >= 1``.
    p : float
        In ``[0, 1]``. For ``p = 0`` every endpoint is ``inf``; for ``p = 1`` every endpoint
        is ``1/N`` and the intervals are empty (alpha_n is not random).
    k_max : int

    Returns
    -------
    IntervalsResult
    """
    n, p, k_max = _check_n(n), _check_p(p), _check_k_max(k_max)
    orders = np.arange(1, k_max + 2, dtype=float)
    log_m = _log_binomial_moment(orders, n, p)
    with np.errstate(over="ignore"):
        ends = np.exp(-log_m / orders)  # (M^(j))^(-1/j)
        moments = np.exp(log_m)
    return IntervalsResult(k=np.arange(1, k_max + 1, dtype=np.int64), lower=ends[1:],
                           upper=ends[:-1], moments=moments, n=n, p=p)


def interval_of(alpha: float, n: int, p: float, k_max: int = 10):
    r"""The ``k`` such that ``alpha`` lies in :math:`I_{k,k+1}` (so :math:`\mu \in (k, k+1)`).

    Parameters
    ----------
    alpha : float
        Normalised capital, ``>= 0``.
    n, p : int, float
    k_max : int
        Largest ``k`` looked at.

    Returns
    -------
    int or None
        ``k`` in ``1..k_max``; ``0`` when :math:`E[\alpha_n] > 1` with ``0 < p < 1`` (then
        :math:`\mu \in (0, 1)`, the interval :math:`]1/M^{(1)}, \infty[`); ``None`` when
        ``alpha`` is beyond ``I_{k_max,k_max+1}``, on an endpoint (``mu`` is then that
        integer), or when there is no power tail (``p`` in ``{0, 1}`` or ``alpha = 0``).
    """
    alpha, n, p, k_max = _check_alpha(alpha), _check_n(n), _check_p(p), _check_k_max(k_max)
    if alpha == 0.0 or p in (0.0, 1.0):
        return None
    orders = np.arange(1, k_max + 2, dtype=float)
    log_m = orders * math.log(alpha) + _log_binomial_moment(orders, n, p)
    return _interval_from_log_moments(log_m, True)


# --------------------------------------------------------------------------------------------
# The law of alpha_n and the root of E[alpha_n^s] = 1
# --------------------------------------------------------------------------------------------


class _Law:
    """A discrete law of ``alpha_n >= 0``: its positive atoms and the probability of 0.

    ``log_v`` and ``log_p`` are the positive atoms' log values and log probabilities,
    normalised so that they sum to ``1 - prob_zero``. ``can_be_zero`` says whether
    ``alpha_n = 0`` is possible at all (every active investor has ``p_i < 1``), which decides
    ``E[log alpha_n] = -inf`` even when ``prob_zero`` underflows. ``log_dropped`` bounds the mass
    discarded below :data:`_LOG_FLOOR`; it sits at values at most ``v_max``, so it changes
    ``E[alpha_n^s]`` by at most ``exp(log_dropped + s log v_max)``.
    """

    def __init__(self, log_v, log_p, prob_zero, can_be_zero, v_max, log_dropped=-np.inf):
        self.log_v = np.asarray(log_v, dtype=float)
        self.log_p = np.asarray(log_p, dtype=float)
        self.prob_zero = float(prob_zero)
        self.can_be_zero = bool(can_be_zero)
        self.v_max = float(v_max)
        self.log_dropped = float(log_dropped)

    @classmethod
    def normalised(cls, log_v, log_p, log_prob_zero, can_be_zero, v_max, log_dropped=-np.inf):
        """Rescale the positive atoms to total mass exactly ``1 - P(0)`` (rounding in log pmfs)."""
        log_p = np.asarray(log_p, dtype=float)
        prob_zero = math.exp(log_prob_zero) if log_prob_zero > -np.inf else 0.0
        if log_p.size:
            log_p = log_p + (_log1m_exp(log_prob_zero) - logsumexp(log_p))
        return cls(log_v, log_p, prob_zero, can_be_zero, v_max, log_dropped)

    def log_moment(self, s) -> np.ndarray:
        orders = np.atleast_1d(np.asarray(s, dtype=float))
        if self.log_v.size == 0:
            return np.full(orders.size, -np.inf)
        return _log_moments_of_atoms(orders, self.log_v, self.log_p)

    def f(self, s: float) -> float:
        return float(self.log_moment(s)[0])

    def mean_log_positive(self) -> float:
        """``E[log alpha_n | alpha_n > 0]``."""
        if self.log_v.size == 0:
            return -math.inf
        w = np.exp(self.log_p - logsumexp(self.log_p))
        return float(np.sum(w * self.log_v))

    def mean_log(self) -> float:
        """``E[log alpha_n]``: ``-inf`` whenever ``alpha_n = 0`` is possible."""
        return -math.inf if self.can_be_zero else self.mean_log_positive()

    def dropped_bound(self, s: float) -> float:
        if self.log_dropped == -np.inf or self.v_max <= 0:
            return 0.0
        return math.exp(min(700.0, self.log_dropped + s * math.log(self.v_max)))


#: Below this P(alpha_n = 0), a law with E[log alpha_n | alpha_n > 0] >= 0 is treated as not
#: stationary: the root would lie below about this value / E[log alpha_n | alpha_n > 0] and the
#: process would reset (alpha_n = 0) about once in 1 / P(alpha_n = 0) steps.
_NEGLIGIBLE_ZERO = 1e-10


def _no_root_reason(can_be_zero: bool, prob_zero: float, v_max: float, mean_log_pos: float,
                    err: float = 0.0):
    """The ValueError message when ``E[alpha_n^s] = 1`` has no root ``s > 0``, else ``None``."""
    pm = f" +- {err:.2g}" if err else ""
    if v_max <= 0:
        return (
            "every moment stays below 1: alpha_n = 0 always (r is 0 after the first step); "
            "no power tail (the tails are lighter than any power)"
        )
    if not can_be_zero and mean_log_pos >= 0:
        return (
            f"not stationary: alpha_n is never 0 (an investor with alpha_i > 0 is always "
            f"active) and E[log alpha_n] = {mean_log_pos:.6g}{pm} >= 0, a non-negative Lyapunov "
            "exponent: r_n has no stationary law and no tail exponent"
        )
    if can_be_zero and prob_zero < _NEGLIGIBLE_ZERO and mean_log_pos >= 0:
        return (
            f"not stationary in practice: E[log alpha_n | alpha_n > 0] = {mean_log_pos:.6g}{pm} "
            f">= 0 and P(alpha_n = 0) = {prob_zero:.3g} < {_NEGLIGIBLE_ZERO:g}; the process only "
            "forgets its past at the rare steps where alpha_n = 0 and the root of "
            "E[alpha_n^s] = 1 is negligibly small"
        )
    if v_max <= 1.0:
        return (
            f"every moment stays below 1: alpha_n never exceeds its largest value "
            f"{v_max:.6g} <= 1, so E[alpha_n^s] < 1 for every s > 0; no power tail (the tails "
            "are lighter than any power)"
        )
    return None


def _find_root(f, what: str = "log E[alpha_n^s]") -> float:
    """Root ``s > 0`` of the convex ``f`` (``f < 0`` just right of 0, ``f -> inf``), by brentq.

    The bracket is found by doubling from ``s = 1`` while ``f <= 0``, or halving while ``f >= 0``.
    """
    f1 = f(1.0)
    if f1 == 0.0:
        return 1.0
    if f1 < 0:
        lo, hi = 1.0, 2.0
        while f(hi) <= 0:
            lo, hi = hi, 2.0 * hi
            if hi > 1e6:
                raise ValueError(
                    f"{what} stays <= 0 up to s = 1e6: the root is too large to resolve"
                )
    else:
        lo, hi = 0.5, 1.0
        while f(lo) >= 0:
            lo, hi = 0.5 * lo, lo
            if lo < 1e-30:
                raise ValueError(
                    f"{what} stays >= 0 down to s = 1e-30: the root is too small to resolve"
                )
    return float(brentq(f, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=500))


@dataclass(frozen=True)
class KestenResult(Result):
    r"""Kesten's tail exponent :math:`\mu`, the root of :math:`E[\alpha_n^\mu] = 1`.

    Attributes
    ----------
    mu : float
        The exponent: :math:`P(|r| > x) \sim C x^{-\mu}`.
    stderr : float
        Its standard error: 0 for the exact law, the delta-method error for Monte Carlo.
    method : str
        ``"exact"`` or ``"monte_carlo"``.
    orders : ndarray of int64
        ``1..k_max``.
    moments : ndarray of float64
        :math:`E[\alpha_n^k]` at those orders.
    moments_stderr : ndarray of float64
        Their standard errors (zeros when exact).
    interval : int or None
        ``k`` with :math:`E[\alpha_n^k] < 1 < E[\alpha_n^{k+1}]` (:math:`\mu \in (k, k+1)`;
        for the homogeneous case, :math:`\alpha \in I_{k,k+1}`), see :func:`interval_of`.
    s, log_moment : ndarray of float64
        :math:`\log E[\alpha_n^s]` on a grid of ``s`` (the diagnostic curve).
    log_moment_stderr : ndarray of float64
        Its standard error on the grid (zeros when exact).
    prob_zero : float
        :math:`P(\alpha_n = 0)`.
    max_value : float
        The largest possible :math:`\alpha_n`.
    mean_log : float
        :math:`E[\log \alpha_n]` (``-inf`` when ``prob_zero > 0``).
    n_traders : int
        Number of value investors.
    n_samples : int
        Monte Carlo draws of :math:`\alpha_n` (0 when exact).
    description : str
        The model the law came from.
    """

    mu: float
    stderr: float
    method: str
    orders: np.ndarray
    moments: np.ndarray
    moments_stderr: np.ndarray
    interval: int | None
    s: np.ndarray
    log_moment: np.ndarray
    log_moment_stderr: np.ndarray
    prob_zero: float
    max_value: float
    mean_log: float
    n_traders: int
    n_samples: int
    description: str

    def summary(self) -> str:
        err = "" if self.method == "exact" else f" +- {self.stderr:.2g}"
        lines = [
            f"Kesten exponent mu = {self.mu:.6g}{err} ({self.method}"
            + (f", {self.n_samples} draws" if self.n_samples else "")
            + ") of r_(n+1) = -alpha_n r_n + alpha_n eta_n: E[alpha_n^mu] = 1",
            f"  {self.description}",
            f"  P(alpha_n = 0) = {self.prob_zero:.6g}, largest alpha_n = {self.max_value:.6g}, "
            f"E[log alpha_n] = {self.mean_log:.6g}",
        ]
        mom = ", ".join(
            f"E[alpha_n^{k}] = {m:.6g}" + ("" if self.method == "exact" else f" +- {e:.2g}")
            for k, m, e in zip(self.orders[:4], self.moments[:4], self.moments_stderr[:4])
        )
        lines.append(f"  {mom}")
        if self.interval == 0:
            lines.append("  E[alpha_n] > 1 and P(alpha_n = 0) > 0: mu in (0, 1)")
        elif self.interval is not None:
            lines.append(
                f"  E[alpha_n^{self.interval}] < 1 < E[alpha_n^{self.interval + 1}]: "
                f"mu in ({self.interval}, {self.interval + 1})"
            )
        return "\n".join(lines)

    def plot(self, ax=None):
        r"""Draw :math:`\log E[\alpha_n^s]` against ``s`` with the root :math:`\mu`."""
        ax = new_axes(ax)
        (line,) = ax.plot(self.s, self.log_moment, lw=1.5, label=r"$\log E[\alpha_n^s]$")
        if np.any(self.log_moment_stderr > 0):
            ax.fill_between(self.s, self.log_moment - 2 * self.log_moment_stderr,
                            self.log_moment + 2 * self.log_moment_stderr,
                            color=line.get_color(), alpha=0.2, lw=0, label="+- 2 std. err.")
        inside = self.orders <= self.s[-1]
        with np.errstate(divide="ignore"):
            ax.plot(self.orders[inside], np.log(self.moments[inside]), "o", ms=4,
                    color=line.get_color(), label="integer orders")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.axvline(self.mu, color="k", ls="--", lw=1, label=rf"$\mu$ = {self.mu:.4g}")
        ax.set_xlabel("s")
        ax.set_ylabel(r"$\log E[\alpha_n^s]$")
        ax.set_title("Kesten exponent: the root of $E[\\alpha_n^s] = 1$")
        ax.legend()
        return ax


def _grid(mu: float) -> np.ndarray:
    return np.linspace(0.0, max(2.0 * mu, mu + 2.0), 201)[1:]


def _exact_result(law: _Law, k_max: int, n_traders: int, description: str,
                  interval=None, interval_given=False) -> KestenResult:
    reason = _no_root_reason(law.can_be_zero, law.prob_zero, law.v_max, law.mean_log_positive())
    if reason:
        raise ValueError(reason)
    mu = _find_root(law.f)
    orders = np.arange(1, k_max + 1)
    log_m = law.log_moment(orders.astype(float))
    if not interval_given:
        log_m_next = law.log_moment(np.arange(1, k_max + 2, dtype=float))
        interval = _interval_from_log_moments(log_m_next, law.can_be_zero)
    s = _grid(mu)
    return KestenResult(
        mu=mu, stderr=0.0, method="exact", orders=orders, moments=_exp(log_m),
        moments_stderr=np.zeros(k_max), interval=interval, s=s, log_moment=law.log_moment(s),
        log_moment_stderr=np.zeros(s.size), prob_zero=law.prob_zero, max_value=law.v_max,
        mean_log=law.mean_log(), n_traders=n_traders, n_samples=0, description=description,
    )


#: A message that already starts with a parameter name, "name: ..." or "a, b: ...".
_NAMED = re.compile(r"^[A-Za-z_][A-Za-z_0-9]*(, [A-Za-z_][A-Za-z_0-9]*)*: ")


class _Named:
    """Context manager: a ValueError about the model as a whole (no root, "not stationary")
    is prefixed with the parameters that together decide it, so every message names one."""

    def __init__(self, names: str):
        self.names = names

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is ValueError and not _NAMED.match(str(exc)):
            raise ValueError(f"{self.names}: {exc}") from None
        return False


def _solve_exact(make_law, k_max, n_traders, description, interval=None, interval_given=False):
    """Solve on the law without its negligible atoms; redo on the full law if they could matter.

    They could when the root lies so far out (``s log v_max`` of order 1500) that atoms of
    probability ``exp(-1500)`` at the largest values count, e.g. ``alpha N`` barely above 1.
    """
    law = make_law(_LOG_FLOOR)
    try:
        res = _exact_result(law, k_max, n_traders, description, interval, interval_given)
        if law.dropped_bound(res.mu) <= 1e-15:
            return res
    except ValueError:
        if law.log_dropped == -np.inf:
            raise
    return _exact_result(make_law(-np.inf), k_max, n_traders, description, interval,
                         interval_given)


def _binomial_law(n: int, p: float, alpha: float, floor: float) -> _Law:
    if alpha == 0.0 or p == 0.0:
        return _Law([], [], 1.0, True, 0.0)
    if p == 1.0:
        return _Law([math.log(alpha * n)], [0.0], 0.0, False, alpha * n)
    lp = _log_binomial_pmf(n, p)[1:]
    i = np.arange(1, n + 1, dtype=float)
    keep = lp >= floor
    dropped = logsumexp(lp[~keep]) if not keep.all() else -np.inf
    return _Law.normalised(math.log(alpha) + np.log(i[keep]), lp[keep], n * math.log1p(-p),
                           True, alpha * n, dropped)


def kesten_exponent(n: int, p: float, alpha: float, *, k_max: int = 10) -> KestenResult:
    r"""Kesten's exponent :math:`\mu` for ``N`` equal value investors (paper, section 2.4).

    Solves :math:`E[\alpha_n^\mu] = \alpha^\mu M^{(\mu)} = 1` for :math:`\alpha_n = \alpha K_n`,
    :math:`K_n \sim \mathrm{Binomial}(N, p)`, exactly (no sampling).

    Parameters
    ----------
    n : int
        ``N >= 1`` value investors.
    p : float
        Activity probability in ``[0, 1]``.
    alpha : float
        Normalised capital ``c / lambda >= 0`` of each.
    k_max : int
        Integer moments reported (``1..k_max``).

    Returns
    -------
    KestenResult

    Raises
    ------
    ValueError
        Bad parameters; or no root (module docstring): "not stationary" when ``p = 1`` and
        ``alpha N >= 1`` (then :math:`\alpha_n = \alpha N` always and
        :math:`E[\log\alpha_n] \ge 0`), or when :math:`P(K_n = 0) = (1-p)^N` is negligible
        (below 1e-10) while :math:`\alpha K_n \ge 1` on average in log; "every moment stays
        below 1" when :math:`\alpha N \le 1` (including ``alpha = 0`` and ``p = 0``). Those
        messages start with "n, p, alpha:", the parameters that together decide them.
    """
    n, p, alpha, k_max = _check_n(n), _check_p(p), _check_alpha(alpha), _check_k_max(k_max)
    if not math.isfinite(alpha * n):
        raise ValueError(
            f"alpha: the largest alpha_n = alpha * N = {alpha:g} * {n} exceeds the float64 range"
        )
    description = f"alpha_n = alpha K, K ~ Binomial(N = {n}, p = {p:g}), alpha = {alpha:g}"
    interval = interval_of(alpha, n, p, k_max=k_max)
    with _Named("n, p, alpha"):
        return _solve_exact(lambda floor: _binomial_law(n, p, alpha, floor), k_max, n,
                            description, interval, True)


# --------------------------------------------------------------------------------------------
# Heterogeneous value investors
# --------------------------------------------------------------------------------------------


class _TooLarge(Exception):
    pass


def _heterogeneous_inputs(alpha, activity):
    if activity is None:
        raise ValueError("activity: give each value investor's p_i")
    try:
        a = np.atleast_1d(np.asarray(alpha, dtype=float))
        q = np.atleast_1d(np.asarray(activity, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(
            f"alpha, activity: expected arrays of numbers, got {alpha!r} and {activity!r}"
        ) from None
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"alpha: expected a non-empty 1-D array, got shape {a.shape}")
    if q.shape != a.shape:
        raise ValueError(
            f"activity: expected one p_i per value investor ({a.size}), got shape {q.shape}"
        )
    bad = ~np.isfinite(a) | (a < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"alpha: expected finite values >= 0, got {a[i]!r} (investor {i})")
    bad = ~np.isfinite(q) | (q < 0) | (q > 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"activity: expected probabilities in [0, 1], got {q[i]!r} (investor {i})"
        )
    try:
        math.fsum(a)
    except OverflowError:
        raise ValueError(
            "alpha: the largest alpha_n = sum_i alpha_i exceeds the float64 range; "
            "rescale alpha"
        ) from None
    return a, q


def _groups(a, q):
    """Distinct (alpha, p) pairs with alpha > 0 and p > 0, and how many investors share each."""
    live = (a > 0) & (q > 0)
    pairs = np.stack([a[live], q[live]], axis=1)
    if pairs.size == 0:
        return np.empty(0), np.empty(0), np.empty(0, dtype=np.int64)
    uniq, counts = np.unique(pairs, axis=0, return_counts=True)
    return uniq[:, 0], uniq[:, 1], counts.astype(np.int64)


def _merge(values, log_p):
    order = np.argsort(values, kind="stable")
    v, lp = values[order], log_p[order]
    if v.size > 1:
        gap = np.diff(v) > _MERGE_RTOL * v[1:]
        starts = np.concatenate([[0], np.flatnonzero(gap) + 1])
        return v[starts], np.logaddexp.reduceat(lp, starts)
    return v, lp


def _exact_law(ga, gp, gn, floor: float) -> _Law:
    """Convolution over the groups of the laws of ``alpha_g K_g`` (atoms include 0)."""
    values = np.zeros(1)
    log_p = np.zeros(1)
    dropped = -np.inf
    for a, p, m in zip(ga, gp, gn):
        m = int(m)
        if p == 1.0:
            values = values + a * m
            continue
        lpmf = _log_binomial_pmf(m, p)
        keep = lpmf >= floor
        if not keep.all():
            dropped = np.logaddexp(dropped, logsumexp(lpmf[~keep]))
        counts = np.flatnonzero(keep).astype(float)
        lpmf = lpmf[keep]
        if values.size * counts.size > _MAX_PRODUCT:
            raise _TooLarge
        v = (values[:, None] + a * counts[None, :]).ravel()
        lp = (log_p[:, None] + lpmf[None, :]).ravel()
        small = lp < floor
        if small.any():
            dropped = np.logaddexp(dropped, logsumexp(lp[small]))
            v, lp = v[~small], lp[~small]
        values, log_p = _merge(v, lp)
        if values.size > _MAX_ATOMS:
            raise _TooLarge
    pos = values > 0
    can_be_zero = not np.any(gp == 1.0)
    log_zero = float(np.sum(gn * np.log1p(-gp))) if can_be_zero else -np.inf
    v_max = float(np.sum(ga * gn)) if ga.size else 0.0
    return _Law.normalised(np.log(values[pos]), log_p[pos], log_zero, can_be_zero, v_max,
                           dropped)


def binomial_draws(rng, alpha, activity, n_samples: int) -> np.ndarray:
    """``n_samples`` independent draws of ``alpha_n = sum_i alpha_i delta_i`` (exact in law).

    Investors sharing an ``(alpha_i, p_i)`` pair are drawn together, one binomial count per
    distinct pair and draw, so the cost is O(distinct pairs) per draw. The market offers a
    draw whose cost is O(active investors) (``market.kesten``); either can be handed to
    :func:`kesten_exponent_heterogeneous` as ``draws``.
    """
    ga, gp, gn = _groups(np.asarray(alpha, dtype=float), np.asarray(activity, dtype=float))
    out = np.empty(n_samples)
    chunk = max(1, 2_000_000 // max(1, ga.size))
    for lo in range(0, n_samples, chunk):
        m = min(chunk, n_samples - lo)
        counts = rng.binomial(gn[None, :], gp[None, :], size=(m, ga.size))
        out[lo : lo + m] = counts @ ga
    return out


def _mc_result(rng, a, q, ga, gp, gn, n_samples: int, k_max: int, description: str, draws):
    can_be_zero = not np.any(gp == 1.0)
    log_zero = float(np.sum(gn * np.log1p(-gp))) if can_be_zero else -np.inf
    prob_zero = math.exp(log_zero) if can_be_zero else 0.0
    v_max = float(np.sum(ga * gn)) if ga.size else 0.0
    if v_max <= 0:
        raise ValueError(_no_root_reason(can_be_zero, prob_zero, v_max, -math.inf))

    sample = draws(rng, a, q, n_samples)
    sample = np.asarray(sample, dtype=np.float64)
    if sample.shape != (n_samples,):
        raise ValueError(
            f"draws: expected {n_samples} draws of alpha_n, got an array of shape {sample.shape}"
        )
    values, counts = np.unique(sample, return_counts=True)
    pos = values > 0
    if not pos.any():
        raise ValueError(
            f"n_samples: every one of the {n_samples} Monte Carlo draws of alpha_n is 0; "
            "increase n_samples"
        )
    log_v = np.log(values[pos])
    w = counts[pos] / n_samples
    emp = _Law(log_v, np.log(w), 1.0 - w.sum(), can_be_zero, float(values[-1]))
    n_pos = int(counts[pos].sum())
    wc = counts[pos] / n_pos
    mean_log_pos = float(np.sum(wc * log_v))
    mean_log_err = float(np.sqrt(max(np.sum(wc * log_v**2) - mean_log_pos**2, 0.0) / n_pos))
    reason = _no_root_reason(can_be_zero, prob_zero, v_max, mean_log_pos, mean_log_err)
    if reason:
        raise ValueError(reason)
    if emp.v_max <= 1.0:
        raise ValueError(
            f"n_samples: none of the {n_samples} Monte Carlo draws of alpha_n exceeds 1 "
            f"(the largest possible value is {v_max:.6g}), so the root cannot be estimated; "
            "increase n_samples or use method='exact'"
        )

    def moment_and_se(s):
        """log of the sample mean of a^s, its standard error, and that error relative."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        lm = emp.log_moment(s)
        # Var(a^s) = E[a^s]^2 (E[a^2s] / E[a^s]^2 - 1), in logs: no inf - inf when the
        # moments exceed float64 (huge alpha), where the error is then inf as well.
        rel = np.sqrt(np.maximum(np.expm1(np.minimum(emp.log_moment(2 * s) - 2 * lm, 700.0)),
                                 0.0) / n_samples)
        with np.errstate(invalid="ignore"):
            se = np.where(rel == 0, 0.0, _exp(lm) * rel)
        return lm, se, rel

    mu = _find_root(emp.f, "the Monte Carlo estimate of log E[alpha_n^s] (increase n_samples)")
    _, se, _ = moment_and_se(mu)
    # Delta method: d/ds E[a^s] = E[a^s log a], and E[a^mu] = 1 at the root.
    deriv = float(np.sum(np.exp(emp.log_p + mu * emp.log_v) * emp.log_v))
    stderr = float(se[0] / deriv) if deriv > 0 else math.inf
    orders = np.arange(1, k_max + 1)
    lmk, sek, _ = moment_and_se(orders)
    lmk1, _, _ = moment_and_se(np.arange(1, k_max + 2))
    s = _grid(mu)
    lms, _, rel_s = moment_and_se(s)
    return KestenResult(
        mu=mu, stderr=stderr, method="monte_carlo", orders=orders, moments=_exp(lmk),
        moments_stderr=sek, interval=_interval_from_log_moments(lmk1, can_be_zero),
        s=s, log_moment=lms, log_moment_stderr=rel_s, prob_zero=prob_zero,
        max_value=v_max, mean_log=-math.inf if can_be_zero else mean_log_pos,
        n_traders=a.size, n_samples=n_samples, description=description,
    )


def kesten_exponent_heterogeneous(alpha, activity=None, method: str = "auto", rng=None,
                                  n_samples: int = 1_000_000, *, k_max: int = 10,
                                  draws=None) -> KestenResult:
    r"""Kesten's exponent when each value investor has its own :math:`\alpha_i` and :math:`p_i`.

    :math:`\alpha_n = \sum_i \alpha_i \delta_{i,n}`; :math:`\mu` solves :math:`E[\alpha_n^\mu] = 1`.

    Parameters
    ----------
    alpha : array_like
        Each investor's :math:`\alpha_i \ge 0` (``market.kesten.kesten_exponent_of`` takes a
        market's population instead).
    activity : array_like
        Each investor's :math:`p_i` in ``[0, 1]``.
    method : {"auto", "exact", "monte_carlo"}
        ``"exact"`` convolves, over the distinct :math:`(\alpha_i, p_i)` pairs, the laws of
        :math:`\alpha_g K_g`, :math:`K_g \sim \mathrm{Binomial}(n_g, p_g)`, merging coinciding
        sums; it is feasible when the support stays below a million atoms (a handful of
        distinct pairs, any group sizes; or many pairs with commensurate alphas, whose sums
        coincide). Atoms of probability below ``exp(-1500)`` are dropped, their mass
        tracked, and the root checked to be unaffected. ``"monte_carlo"`` draws
        ``n_samples`` values of :math:`\alpha_n` from ``rng`` with ``draws`` and solves the
        empirical equation; ``stderr`` is the delta-method error
        :math:`\mathrm{se}(\hat\Lambda(\hat\mu)) / \hat\Lambda'(\hat\mu)`. ``"auto"`` is exact
        when feasible, else Monte Carlo.
    rng : int or numpy.random.Generator, optional
        Needed for Monte Carlo.
    n_samples : int
        Monte Carlo draws.
    k_max : int
        Integer moments reported.
    draws : callable, optional
        ``draws(rng, alpha, activity, n_samples)`` returns ``n_samples`` independent draws of
        :math:`\alpha_n`; default :func:`binomial_draws`.

    Returns
    -------
    KestenResult
        ``method`` says which was used; ``stderr`` is 0 when exact.

    Raises
    ------
    ValueError
        Bad input (shapes, alpha < 0, p outside [0, 1], non-finite); no root ("not stationary" / "every moment stays below 1", module
        docstring); exact requested but infeasible; Monte Carlo without ``rng``.
    """
    with _Named("alpha, activity"):
        return _heterogeneous(alpha, activity, method, rng, n_samples, k_max, draws)


def _heterogeneous(alpha, activity, method, rng, n_samples, k_max, draws):
    a, q = _heterogeneous_inputs(alpha, activity)
    k_max = _check_k_max(k_max)
    if method not in ("auto", "exact", "monte_carlo"):
        raise ValueError(f"method: expected 'auto', 'exact' or 'monte_carlo', got {method!r}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, numbers.Integral) or n_samples < 2:
        raise ValueError(f"n_samples: expected an integer >= 2, got {n_samples!r}")
    ga, gp, gn = _groups(a, q)
    description = (
        f"{a.size} value investors in {ga.size} distinct (alpha_i, p_i) groups with "
        f"alpha_i > 0 and p_i > 0; E[alpha_n] = {float(np.sum(a * q)):.6g}"
    )
    if method in ("auto", "exact"):
        try:
            return _solve_exact(lambda floor: _exact_law(ga, gp, gn, floor), k_max, a.size,
                                description)
        except _TooLarge:
            if method == "exact":
                raise ValueError(
                    f"method: the exact law of alpha_n needs more than {_MAX_ATOMS} atoms for "
                    f"these {ga.size} distinct (alpha_i, p_i) groups; use method='monte_carlo'"
                ) from None
    if rng is None:
        raise ValueError(
            "rng: the Monte Carlo estimate draws alpha_n; pass an int seed or a "
            "numpy.random.Generator"
        )
    if draws is None:
        draws = binomial_draws
    elif not callable(draws):
        raise ValueError(f"draws: expected a callable (rng, alpha, activity, n), got {draws!r}")
    return _mc_result(as_generator(rng), a, q, ga, gp, gn, int(n_samples), k_max, description,
                      draws)


# --------------------------------------------------------------------------------------------
# Second-order predictions
# --------------------------------------------------------------------------------------------


def _first_two_moments(n, p, alpha):
    """``(E[alpha_n], E[alpha_n^2])`` for a homogeneous (scalars) or heterogeneous (arrays) case."""
    if np.ndim(p) == 0 and np.ndim(alpha) == 0:
        n, p, alpha = _check_n(n), _check_p(p), _check_alpha(alpha)
        m1 = alpha * n * p
        return m1, alpha * alpha * n * p * (1.0 - p) + m1 * m1
    try:
        shape = np.broadcast_shapes(np.shape(alpha), np.shape(p))
    except ValueError:
        raise ValueError(
            f"p, alpha: per-investor arrays must have one shape, got {np.shape(p)} and "
            f"{np.shape(alpha)}"
        ) from None
    a, q = _heterogeneous_inputs(np.broadcast_to(np.asarray(alpha, dtype=float), shape),
                                 np.broadcast_to(np.asarray(p, dtype=float), shape))
    if n is not None and _check_n(n) != a.size:
        raise ValueError(f"n: got {n} but {a.size} per-investor values; pass n=None with arrays")
    m1 = float(np.sum(a * q))
    return m1, float(np.sum(a * a * q * (1.0 - q))) + m1 * m1


def _second_moment_below_one(m2: float, what: str):
    if m2 >= 1.0:
        raise ValueError(
            f"E[alpha_n^2] = {m2:.6g} >= 1: the stationary variance of r is infinite, so {what} "
            "is not defined (tail exponent mu <= 2)"
        )


def predicted_autocorrelation(lag, n, p, alpha):
    r"""Lag-``k`` autocorrelation of the returns, :math:`(-E[\alpha_n])^k`.

    From :math:`r_{n+1} = -\alpha_n r_n + \alpha_n \eta_n` with :math:`\alpha_n` and
    :math:`\eta_n` independent of :math:`r_n`: :math:`\mathrm{Cov}(r_{n+k}, r_n) =
    (-E[\alpha_n])^k \mathrm{Var}(r)`, valid when the variance is finite,
    :math:`E[\alpha_n^2] < 1`.

    Parameters
    ----------
    lag : int or array_like of int
        Lags ``>= 0``.
    n : int or None
        ``N`` for the homogeneous case; ``None`` (or the array length) when ``p`` and ``alpha``
        are per-investor arrays.
    p, alpha : float or array_like
        Activity and normalised capital: scalars (homogeneous, :math:`E[\alpha_n] = \alpha N p`)
        or per-investor arrays (:math:`E[\alpha_n] = \sum_i \alpha_i p_i`).

    Returns
    -------
    float or ndarray

    Raises
    ------
    ValueError
        Bad parameters, negative or non-integer lag, or :math:`E[\alpha_n^2] \ge 1`.
    """
    m1, m2 = _first_two_moments(n, p, alpha)
    _second_moment_below_one(m2, "the autocorrelation")
    lags = np.asarray(lag)
    if lags.dtype == bool or not np.issubdtype(lags.dtype, np.integer):
        if not (np.issubdtype(lags.dtype, np.floating) and np.all(np.isfinite(lags))
                and np.all(lags == np.round(lags))):
            raise ValueError(f"lag: expected integers >= 0, got {lag!r}")
    if np.any(lags < 0):
        raise ValueError(f"lag: expected integers >= 0, got {lag!r}")
    out = np.power(-m1, lags.astype(float))
    return float(out) if out.ndim == 0 else out


def predicted_variance(n, p, alpha, sigma_eta: float) -> float:
    r"""Stationary variance :math:`\sigma_\eta^2 E[\alpha_n^2] / (1 - E[\alpha_n^2])` of r.

    From squaring the recursion: :math:`E[r^2] = E[\alpha_n^2] (E[r^2] + \sigma_\eta^2)`
    (the cross term vanishes because :math:`\eta_n` is independent of :math:`r_n`).

    Parameters
    ----------
    n : int or None
        As in :func:`predicted_autocorrelation`.
    p, alpha : float or array_like
    sigma_eta : float
        Standard deviation of the value increments, ``>= 0``.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Bad parameters, or :math:`E[\alpha_n^2] \ge 1` (infinite variance).
    """
    sigma_eta = _check_real("sigma_eta", sigma_eta, 0.0, math.inf, "a finite number >= 0")
    _, m2 = _first_two_moments(n, p, alpha)
    _second_moment_below_one(m2, "the variance")
    return sigma_eta * sigma_eta * m2 / (1.0 - m2)
