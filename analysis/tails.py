r"""Tail index of a sample: Hill estimator, Hill plots and the choice of ``k`` (paper, appendix C).

Let :math:`X_{(1)} \ge X_{(2)} \ge \dots` be the decreasing order statistics of the positive
values of the chosen tail (``|x|``, ``x`` or ``-x``). The Hill estimator on the ``k`` largest is

.. math::

    H_{k,n} = \frac{1}{k} \sum_{i=1}^{k} \log \frac{X_{(i)}}{X_{(k+1)}},

and :math:`1/H_{k,n}` estimates the tail index :math:`\alpha` of
:math:`P(X > x) = x^{-\alpha} L(x)`. The *Hill plot* is :math:`(k, 1/H_{k,n})`; the
*alternative Hill plot* (Resnick and Starica; the paper's figure 1) is
:math:`(\theta, 1/H_{\lceil n^\theta \rceil, n})`, :math:`0 \le \theta \le 1`, where ``n`` is
the sample size.

Every curve comes from one partial sort (``np.partition`` to the top ``k_max + 1`` values, then a
sort of those) and a cumulative sum of logarithms, so all ``k`` together cost
``O(n + k_max log k_max)``: the Hill plot of :math:`10^7` points takes about a second.

Which values enter
------------------
``tail="abs"`` uses ``|x|``, ``"upper"`` the positive values of ``x`` and ``"lower"`` the
positive values of ``-x``. Values of the chosen tail that are zero or negative are dropped
before the order statistics are formed (they carry no information on the tail and their
logarithm is undefined); ``n`` stays the full sample size, so ``k / n`` is the fraction of the
whole sample in the tail and ``ceil(n ** theta)`` is the paper's definition. ``k`` may run up to
``n_tail - 1``, ``n_tail`` being the number of positive tail values. Ties at the top give
``H = 0`` and an infinite estimate at that ``k``; that is reported, not hidden.

Choosing ``k``
--------------
:func:`tail_index` picks ``k`` by the double bootstrap of Danielsson, de Haan, Peng and de Vries
(2001), "Using a bootstrap method to choose the sample fraction in tail index estimation",
*J. Multivariate Anal.* 76, 226-248. With :math:`M_{k,n} = \frac1k \sum_{i\le k}
\log^2(X_{(i)}/X_{(k+1)})`, the statistic :math:`M_{k,n} - 2 H_{k,n}^2` has mean zero for an exact
Pareto tail and an asymptotic mean squared error minimised at the same rate in ``k`` as the
Hill estimator's. The procedure

1. draws ``n_boot`` bootstrap resamples of size :math:`n_1 = \lfloor n^{1-\epsilon} \rfloor`
   (``0 < epsilon < 1/2``) and minimises :math:`Q_1(k) = E^*[(M^*_{k,n_1} - 2 H^{*2}_{k,n_1})^2]`
   over ``k``, giving :math:`k_1`;
2. repeats with resamples of size :math:`n_2 = \lfloor n_1^2 / n \rfloor`, giving :math:`k_2`;
3. returns :math:`\hat k_0 = \frac{k_1^2}{k_2}
   \left(\frac{\log k_1}{2 \log n_1 - \log k_1}\right)^{2 (\log n_1 - \log k_1)/\log n_1}`,
   which corrects for the unknown second-order parameter, estimated on the way as
   :math:`\hat\rho = \log k_1 / (2 \log k_1 - 2 \log n_1)`.

Only the top order statistics of a resample enter these statistics. A resample of size ``m``
from the ``n`` tail values is generated from the top down and exactly: the number of its draws
that land among the ``b`` largest data values is Binomial(m, b/n), those draws are uniform on
the ``b`` largest, and further blocks are drawn conditionally until the resample's top
``K + 1`` values are known. The cost is ``O(K log K)`` per resample, not ``O(m)``. The search
over ``k`` in a resample of size :math:`n_j` is limited to
:math:`k \le K_j = \max(\min(n_j - 1, 1000), \lceil n_j^{0.8} \rceil)` (at most ``n_j - 1``):
the minimiser grows like :math:`n_j^{2|\rho|/(1+2|\rho|)}`, below :math:`n_j^{0.8}` whenever
:math:`|\rho| \le 2` (Student-t with :math:`\nu \ge 1`, stable laws, GARCH and Kesten-type
tails). A minimiser on that edge is flagged in the diagnostics.

``method="sqrt"`` is a cheap deterministic alternative, the rule of thumb
:math:`k = \lfloor \sqrt{n_\mathrm{tail}} \rfloor`; it is not adaptive (its bias is not
controlled) and serves as a quick look or a seed-free fallback.

Standard errors: the asymptotic one, :math:`\hat\alpha/\sqrt{k}` (independent data with a
regularly varying tail; dependent data such as GARCH or Kesten processes have a larger
variance), and, when a generator is given, the standard deviation of :math:`1/H_{k,n}` over
``n_boot`` full-size i.i.d. bootstrap resamples (which, likewise, ignores dependence).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numba
import numpy as np

from .common import as_generator, real_array
from .results import Result, new_axes

__all__ = [
    "TAILS",
    "MAX_N_BOOT",
    "HillResult",
    "AltHillResult",
    "DoubleBootstrapDiagnostics",
    "TailIndexResult",
    "hill_estimates",
    "alternative_hill",
    "hill_estimator",
    "tail_index",
    "hill_k",
    "PLATEAU_K_MIN",
    "PLATEAU_K_FRACTION",
    "PlateauResult",
    "hill_plateau",
    "ccdf",
    "ccdf_plot",
]

#: The tails that can be studied: ``|x|``, the ``x > 0`` side and the ``x < 0`` side.
TAILS = ("abs", "upper", "lower")

_TAIL_LABEL = {"abs": "|x|", "upper": "x", "lower": "-x"}

#: Search range of the double bootstrap: k <= max(min(n_j - 1, _DB_MIN_SEARCH), n_j ** this).
_DB_SEARCH_EXPONENT = 0.8
_DB_MIN_SEARCH = 1000
#: Most bootstrap resamples per stage: each costs O(K log K) with K up to about 1000 here, so
#: the bound is about a minute; the choice of ``k`` settles with a few hundred.
MAX_N_BOOT = 100_000
#: Plotting at most this many points of a curve (log- or linearly spaced).
_MAX_PLOT_POINTS = 4000
#: 97.5% standard normal quantile, for the pointwise 95% bands.
_Z95 = 1.959963984540054


# --------------------------------------------------------------------------------------------
# Input handling and the order statistics
# --------------------------------------------------------------------------------------------


def _as_sample(x) -> np.ndarray:
    arr = real_array(x, "x")
    if arr.ndim != 1:
        raise ValueError(f"x: expected a one-dimensional array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError("x: the sample is empty")
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"x: the sample must be finite, got {arr[i]!r} at index {i} "
            f"({int(bad.sum())} non-finite values)"
        )
    if arr.min() == arr.max():
        raise ValueError(f"x: the sample is constant (every value is {arr[0]!r})")
    return arr


def _check_tail(tail) -> str:
    if not isinstance(tail, str) or tail not in TAILS:
        raise ValueError(f"tail: expected one of {TAILS}, got {tail!r}")
    return tail


def _tail_values(x, tail):
    """Return (positive values of the chosen tail, unsorted; full sample size)."""
    tail = _check_tail(tail)
    arr = _as_sample(x)
    y = _positive_part(arr, ("abs", "upper", "lower").index(tail))
    if y.size < 2:
        raise ValueError(
            f"x: the {tail!r} tail needs at least 2 positive values for a Hill estimate, "
            f"got {y.size}"
        )
    return y, arr.size


@numba.njit(cache=True)
def _positive_part(arr, mode):
    # The positive values, in order, of |arr| (mode 0), arr (1) or -arr (2): what
    # y[y > 0] gives for y = np.abs(arr), arr, -arr, in two passes and one allocation. Each
    # value is stored and the position advanced only past a positive one (no branch on the
    # sign, which is random for returns).
    count = 0
    for v in arr:
        w = abs(v) if mode == 0 else (v if mode == 1 else -v)
        count += w > 0
    out = np.empty(count + 1)
    j = 0
    for v in arr:
        w = abs(v) if mode == 0 else (v if mode == 1 else -v)
        out[j] = w
        j += w > 0
    return out[:count]


def _top_descending(y: np.ndarray, m: int) -> np.ndarray:
    """The ``m`` largest values of ``y`` in decreasing order (one partition, one small sort)."""
    m = min(m, y.size)
    if 2 * m < y.size:
        return np.sort(np.partition(y, y.size - m)[y.size - m :])[::-1]
    # Past half the sample a partition costs more than it saves.
    return np.sort(y)[::-1][:m]


class _TopOrder:
    """Lazily extended decreasing order statistics (as logs) of the positive tail values."""

    def __init__(self, y: np.ndarray):
        self.y = y
        self.size = y.size
        self.logs = np.empty(0)

    def ensure(self, m: int) -> np.ndarray:
        m = min(int(m), self.size)
        if m > self.logs.size:
            grow = min(self.size, max(m, 2 * self.logs.size))
            self.logs = np.log(_top_descending(self.y, grow))
        return self.logs


def _hill_from_logs(logs: np.ndarray, k_max: int) -> np.ndarray:
    """H_{k,n} for k = 1..k_max from the decreasing log order statistics ``logs[: k_max + 1]``.

    Logs are taken relative to ``log X_(k_max+1)`` so that the cumulative sum holds
    non-negative numbers of moderate size; the shift cancels in H.
    """
    u = logs[: k_max + 1] - logs[k_max]
    k = np.arange(1, k_max + 1)
    return np.cumsum(u[:k_max]) / k - u[1 : k_max + 1]


def _check_k(k, n_tail: int, name: str = "k") -> int:
    if isinstance(k, bool) or not isinstance(k, (numbers.Integral, float, np.floating)):
        raise ValueError(f"{name}: expected an integer, got {k!r}")
    if not (math.isfinite(k) and float(k).is_integer()):
        raise ValueError(f"{name}: expected an integer, got {k!r}")
    k = int(k)
    if not 1 <= k <= n_tail - 1:
        raise ValueError(
            f"{name}: must satisfy 1 <= {name} < number of positive tail values ({n_tail}), "
            f"got {k}"
        )
    return k


def _inverse(gamma):
    with np.errstate(divide="ignore"):
        return 1.0 / gamma


def _plot_index(size: int, logx: bool, max_points: int = _MAX_PLOT_POINTS) -> np.ndarray:
    """Indices 0..size-1 to draw: all of them, or about ``max_points`` spread evenly on the axis."""
    if size <= max_points:
        return np.arange(size)
    if logx:
        idx = np.unique(np.round(np.geomspace(1, size, max_points)).astype(np.int64) - 1)
    else:
        idx = np.unique(np.round(np.linspace(0, size - 1, max_points)).astype(np.int64))
    return idx


def _draw_hill_curve(ax, k, alpha, *, logx, band, label="Hill estimate 1/H(k, n)"):
    idx = _plot_index(k.size, logx)
    kk, aa = k[idx], alpha[idx]
    (line,) = ax.plot(kk, aa, lw=1, label=label)
    if band:
        half = _Z95 * aa / np.sqrt(kk)
        ax.fill_between(
            kk, aa - half, aa + half, color=line.get_color(), alpha=0.2, lw=0,
            label=r"pointwise 95% band, $\hat\alpha \pm 1.96\,\hat\alpha/\sqrt{k}$",
        )
    if logx:
        ax.set_xscale("log")
    finite = aa[np.isfinite(aa)]
    if finite.size:
        # The first few k are very noisy; frame the curve on its bulk so the plateau is visible.
        lo, hi = np.quantile(finite, [0.01, 0.99])
        pad = 0.15 * (hi - lo) if hi > lo else 0.5
        ax.set_ylim(max(0.0, lo - pad), hi + pad)
    ax.set_xlabel("k (number of upper order statistics)")
    ax.set_ylabel(r"tail index $1/H_{k,n}$")
    return line


# --------------------------------------------------------------------------------------------
# Hill plot and alternative Hill plot
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HillResult(Result):
    """Hill estimates for every ``k = 1..k_max`` (the Hill plot's data).

    Attributes
    ----------
    k : ndarray of int64
        ``1, 2, ..., k_max``.
    gamma : ndarray of float64
        ``H_{k,n}``, the estimate of ``1/alpha`` (the extreme value index).
    alpha : ndarray of float64
        ``1 / H_{k,n}``, the tail index estimate (``inf`` where the top ``k + 1`` values tie).
    n : int
        Sample size (including values not in the tail).
    n_tail : int
        Number of positive values of the tail (the order statistics available).
    tail : str
        ``"abs"``, ``"upper"`` or ``"lower"``.
    """

    k: np.ndarray
    gamma: np.ndarray
    alpha: np.ndarray
    n: int
    n_tail: int
    tail: str

    def stderr(self) -> np.ndarray:
        """Asymptotic standard error ``alpha / sqrt(k)`` of each estimate (i.i.d. data)."""
        return self.alpha / np.sqrt(self.k)

    def summary(self) -> str:
        lines = [
            f"Hill estimates of the {self.tail!r} tail: n = {self.n}, "
            f"positive tail values = {self.n_tail}, k = 1..{self.k[-1]}",
            f"{'k':>10} {'k/n':>10} {'1/H':>10} {'std.err':>10}",
        ]
        for kk in _decades(int(self.k[-1])):
            a = self.alpha[kk - 1]
            lines.append(f"{kk:>10d} {kk / self.n:>10.3g} {a:>10.4g} {a / math.sqrt(kk):>10.3g}")
        return "\n".join(lines)

    def drawn(self, logx: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(k, alpha)`` at the points a Hill plot draws on that axis scale: every ``k`` up
        to a few thousand, otherwise about that many, evenly spaced on the axis (on a log
        axis, every ``k`` where they are closer than one apart). The data to keep beside a
        figure; :meth:`plot` and :meth:`TailIndexResult.plot` draw exactly these."""
        idx = _plot_index(self.k.size, logx)
        return self.k[idx], self.alpha[idx]

    def plot(self, ax=None, *, logx: bool = False, band: bool = True):
        """Hill plot ``(k, 1/H_{k,n})``, with a pointwise asymptotic 95% band if ``band``.

        At most a few thousand points are drawn (evenly spaced on the chosen axis scale:
        :meth:`drawn`).
        """
        ax = new_axes(ax)
        _draw_hill_curve(ax, self.k, self.alpha, logx=logx, band=band)
        ax.set_title(f"Hill plot ({self.tail} tail, n = {self.n})")
        ax.legend()
        return ax


def _decades(k_max: int):
    ks = [1, 2, 5]
    out = []
    scale = 1
    while True:
        for base in ks:
            v = base * scale
            if v > k_max:
                if out[-1] != k_max:
                    out.append(k_max)
                return out
            out.append(v)
        scale *= 10


def hill_estimates(x, tail: str = "abs", k_max: int | None = None) -> HillResult:
    """Hill estimates ``H_{k,n}`` and ``1/H_{k,n}`` for ``k = 1..k_max`` (the Hill plot).

    Parameters
    ----------
    x : array_like, 1-D
        The sample (e.g. returns), finite and not constant.
    tail : {"abs", "upper", "lower"}
        Which tail: ``|x|``, the largest ``x``, or the largest ``-x``. Zero and negative values
        of the chosen tail are dropped (see the module docstring).
    k_max : int, optional
        Largest ``k``; default ``n_tail - 1``, every possible ``k``. Only the top
        ``k_max + 1`` values are sorted.

    Returns
    -------
    HillResult

    Raises
    ------
    ValueError
        Empty, non-finite or constant sample; fewer than 2 positive tail values; unknown tail;
        ``k_max`` not in ``1 .. n_tail - 1``.
    """
    y, n = _tail_values(x, tail)
    k_max = y.size - 1 if k_max is None else _check_k(k_max, y.size, "k_max")
    logs = np.log(_top_descending(y, k_max + 1))
    gamma = _hill_from_logs(logs, k_max)
    return HillResult(
        k=np.arange(1, k_max + 1, dtype=np.int64),
        gamma=gamma,
        alpha=_inverse(gamma),
        n=n,
        n_tail=y.size,
        tail=tail,
    )


def hill_estimator(x, k: int, tail: str = "abs") -> float:
    """The tail index estimate ``1 / H_{k,n}`` from the ``k`` largest values of the tail.

    Parameters
    ----------
    x : array_like, 1-D
        The sample.
    k : int
        Number of upper order statistics, ``1 <= k < n_tail``.
    tail : {"abs", "upper", "lower"}

    Returns
    -------
    float
        ``1 / H_{k,n}`` (``inf`` if the ``k + 1`` largest values are equal).
    """
    y, _ = _tail_values(x, tail)
    k = _check_k(k, y.size)
    logs = np.log(_top_descending(y, k + 1))
    return float(_inverse(_hill_from_logs(logs, k)[-1]))


def _ceil_power(n: int, theta: np.ndarray) -> np.ndarray:
    """``ceil(n ** theta)`` without the rounding slip that turns ``1000.0000000001`` into 1001."""
    y = np.power(float(n), theta)
    k = np.ceil(y)
    k = np.where(k - 1 >= y * (1 - 1e-12), k - 1, k)
    return np.maximum(k, 1).astype(np.int64)


@dataclass(frozen=True)
class AltHillResult(Result):
    """The alternative Hill plot ``(theta, 1/H_{ceil(n^theta), n})`` (paper, appendix C).

    Attributes
    ----------
    theta : ndarray of float64
        Exponents in ``[0, 1]``.
    k : ndarray of int64
        ``ceil(n ** theta)``, ``n`` the sample size.
    gamma : ndarray of float64
        ``H_{k,n}`` at those ``k``.
    alpha : ndarray of float64
        ``1 / H_{k,n}``.
    n, n_tail : int
        Sample size and number of positive tail values.
    tail : str
    """

    theta: np.ndarray
    k: np.ndarray
    gamma: np.ndarray
    alpha: np.ndarray
    n: int
    n_tail: int
    tail: str

    def summary(self) -> str:
        lines = [
            f"Alternative Hill plot of the {self.tail!r} tail: n = {self.n}, "
            f"positive tail values = {self.n_tail}, theta = {self.theta[0]:.3g}.."
            f"{self.theta[-1]:.3g} ({self.theta.size} points)",
            f"{'theta':>8} {'k':>10} {'1/H':>10} {'std.err':>10}",
        ]
        for i in np.unique(np.linspace(0, self.theta.size - 1, 11).round().astype(int)):
            a, k = self.alpha[i], self.k[i]
            lines.append(f"{self.theta[i]:>8.3f} {k:>10d} {a:>10.4g} {a / math.sqrt(k):>10.3g}")
        return "\n".join(lines)

    def plot(self, ax=None, *, reference: float | None = None, reference_label: str | None = None,
             band: bool = True):
        """Draw ``(theta, 1/H)``; ``reference`` adds a horizontal line (e.g. Kesten's mu).

        ``band`` shades the pointwise asymptotic 95% band ``alpha +- 1.96 alpha / sqrt(k)``.
        """
        ax = new_axes(ax)
        (line,) = ax.plot(self.theta, self.alpha, lw=1, label=r"$1/H_{\lceil n^\theta\rceil,n}$")
        if band:
            half = _Z95 * self.alpha / np.sqrt(self.k)
            ax.fill_between(self.theta, self.alpha - half, self.alpha + half,
                            color=line.get_color(), alpha=0.2, lw=0, label="pointwise 95% band")
        if reference is not None:
            ax.axhline(reference, color="k", ls="--", lw=1,
                       label=reference_label or f"reference {reference:.4g}")
        finite = self.alpha[np.isfinite(self.alpha)]
        if finite.size:
            lo, hi = np.quantile(finite, [0.02, 0.98])
            if reference is not None:
                lo, hi = min(lo, reference), max(hi, reference)
            pad = 0.15 * (hi - lo) if hi > lo else 0.5
            ax.set_ylim(max(0.0, lo - pad), hi + pad)
        ax.set_xlabel(r"$\theta$")
        ax.set_ylabel(r"tail index $1/H_{\lceil n^\theta\rceil,n}$")
        ax.set_title(f"Alternative Hill plot ({self.tail} tail, n = {self.n})")
        ax.legend()
        return ax


def alternative_hill(x, thetas=None, tail: str = "abs") -> AltHillResult:
    """The alternative Hill plot ``(theta, 1/H_{ceil(n^theta), n})`` from a single sort.

    Parameters
    ----------
    x : array_like, 1-D
        The sample.
    thetas : array_like, optional
        Exponents in ``[0, 1]`` with ``ceil(n ** theta) < n_tail``. Default: the grid
        ``0, 0.005, ..., 1`` restricted to those that fit.
    tail : {"abs", "upper", "lower"}

    Returns
    -------
    AltHillResult

    Raises
    ------
    ValueError
        Bad sample or tail; a theta outside ``[0, 1]`` or whose ``k`` is not below ``n_tail``.
    """
    y, n = _tail_values(x, tail)
    if thetas is None:
        grid = np.linspace(0.0, 1.0, 201)
        keep = _ceil_power(n, grid) <= y.size - 1
        theta = grid[keep]
    else:
        theta = np.atleast_1d(real_array(thetas, "thetas"))
        if theta.ndim != 1 or theta.size == 0:
            raise ValueError(f"thetas: expected a non-empty 1-D array, got shape {theta.shape}")
        bad = ~np.isfinite(theta) | (theta < 0) | (theta > 1)
        if bad.any():
            raise ValueError(f"thetas: expected values in [0, 1], got {theta[bad][0]!r}")
    k = _ceil_power(n, theta)
    if k.max() > y.size - 1:
        top = math.log(y.size - 1) / math.log(n)
        raise ValueError(
            f"thetas: ceil(n ** theta) must be below the number of positive tail values "
            f"({y.size}); theta = {theta[np.argmax(k)]!r} gives k = {k.max()} "
            f"(the largest usable theta is about {top:.4f})"
        )
    k_max = int(k.max())
    logs = np.log(_top_descending(y, k_max + 1))
    gamma = _hill_from_logs(logs, k_max)[k - 1]
    return AltHillResult(theta=theta, k=k, gamma=gamma, alpha=_inverse(gamma),
                         n=n, n_tail=y.size, tail=tail)


# --------------------------------------------------------------------------------------------
# The double bootstrap
# --------------------------------------------------------------------------------------------


def _resample_top(rng: np.random.Generator, top: _TopOrder, m: int, K: int) -> np.ndarray:
    """Ranks (0 = largest) of the ``K + 1`` largest values of an i.i.d. resample of size ``m``.

    Exact in law: a resample is ``m`` uniform draws from the ``n`` data points. Going down the
    order statistics in blocks, the number of the remaining draws that land in the next block
    of ``b`` ranks (out of the ``n - start`` ranks left) is Binomial(remaining, b / (n - start))
    and, given that number, they are uniform on the block. Blocks are taken until ``K + 1``
    draws are placed; the first block is sized so that this almost always takes one block.
    """
    n = top.size
    need = K + 1
    block = _first_block(n, m, K)
    start, remaining = 0, m
    pieces, placed = [], 0
    while placed < need:
        end = min(n, start + block)
        c = remaining if end == n else int(rng.binomial(remaining, (end - start) / (n - start)))
        if c:
            pieces.append(rng.integers(start, end, size=c))
        placed += c
        remaining -= c
        start = end
        block *= 2
    ranks = pieces[0] if len(pieces) == 1 else np.concatenate(pieces)
    return _radix_sorted(ranks)[:need]


@numba.njit(cache=True)
def _radix_sorted(x):
    # Non-negative integers in increasing order, by 11-bit digits from the lowest (a sorted
    # integer array is unique: the same as np.sort's, about twice as fast on 10^4-10^5 ranks).
    n = x.size
    a = x.copy()
    b = np.empty(n, x.dtype)
    top = 0
    for v in a:
        top = max(top, v)
    count = np.empty(2049, np.int64)
    shift = 0
    while (top >> shift) > 0:
        count[:] = 0
        for v in a:
            count[((v >> shift) & 2047) + 1] += 1
        for i in range(2048):
            count[i + 1] += count[i]
        for v in a:
            d = (v >> shift) & 2047
            b[count[d]] = v
            count[d] += 1
        a, b = b, a
        shift += 11
    return a


def _first_block(n: int, m: int, K: int) -> int:
    """Ranks to cover so that they hold ``K + 1`` of ``m`` draws with overwhelming probability."""
    need = K + 1
    lam = need + 6.0 * math.sqrt(need) + 36.0  # mean count wanted: 6 standard deviations spare
    return min(n, int(math.ceil(lam * n / m)))


def _search_limit(size: int) -> int:
    return min(size - 1, max(_DB_MIN_SEARCH, int(math.ceil(size**_DB_SEARCH_EXPONENT))))


def _db_criterion(rng, top: _TopOrder, m: int, n_boot: int) -> np.ndarray:
    """``Q(k) = E*[(M*_{k,m} - 2 H*_{k,m}^2)^2]`` for ``k = 1..K`` over ``n_boot`` resamples."""
    K = _search_limit(m)
    acc = np.zeros(K)
    top.ensure(_first_block(top.size, m, K) * 5 // 4)
    for _ in range(n_boot):
        ranks = _resample_top(rng, top, m, K)
        logs = top.ensure(int(ranks[-1]) + 1)
        _db_add(logs, ranks, K, acc)
    return acc / n_boot


@numba.njit(cache=True)
def _db_add(logs, ranks, K, acc):
    # acc[k-1] += (M*_k - 2 H*_k^2)^2 of one resample, k = 1..K, with the resample's log
    # order statistics logs[ranks] taken relative to the (K+1)-th. Each term is the numpy
    # form's, operation for operation: running sums from the first term (as np.cumsum), then
    # H = s1 - u[k], M = s2 - (2 u[k]) s1 + u[k]^2 and (M - (2 H) H)^2, no fused multiply-add.
    base = logs[ranks[K]]
    c1 = 0.0
    c2 = 0.0
    for i in range(K):
        v = logs[ranks[i]] - base
        if i == 0:
            c1 = v
            c2 = v * v
        else:
            c1 += v
            c2 += v * v
        kf = float(i + 1)
        s1 = c1 / kf
        s2 = c2 / kf
        nxt = logs[ranks[i + 1]] - base
        gamma = s1 - nxt
        second = s2 - 2.0 * nxt * s1 + nxt * nxt
        q = second - 2.0 * gamma * gamma
        acc[i] += q * q


@dataclass(frozen=True)
class DoubleBootstrapDiagnostics(Result):
    """What the double bootstrap of Danielsson et al. (2001) saw.

    Attributes
    ----------
    n1, n2 : int
        Resample sizes ``floor(n ** (1 - epsilon))`` and ``floor(n1 ** 2 / n)``.
    k1, k2 : int
        Minimisers of the two bootstrap criteria.
    criterion1, criterion2 : ndarray
        ``Q_1(k)``, ``k = 1..len``, and ``Q_2(k)``: the bootstrap mean squared error of
        ``M - 2 H^2`` in the resamples.
    rho : float
        The implied second-order parameter ``log k1 / (2 log k1 - 2 log n1)``.
    k0_raw : float
        The unrounded ``k1**2 / k2 * (...)`` before clipping to ``1 .. n_tail - 1``.
    at_search_edge : bool
        Whether ``k1`` or ``k2`` is the largest ``k`` searched (the minimum may lie beyond).
    n_boot : int
        Resamples per stage.
    epsilon : float
    """

    n1: int
    n2: int
    k1: int
    k2: int
    criterion1: np.ndarray
    criterion2: np.ndarray
    rho: float
    k0_raw: float
    at_search_edge: bool
    n_boot: int
    epsilon: float

    def summary(self) -> str:
        edge = " (a minimiser is at the edge of the searched range)" if self.at_search_edge else ""
        return (
            f"double bootstrap: n1 = {self.n1}, n2 = {self.n2}, {self.n_boot} resamples each; "
            f"k1 = {self.k1}, k2 = {self.k2}, rho = {self.rho:.3g}, k0 = {self.k0_raw:.4g}{edge}"
        )

    def plot(self, ax=None):
        """The two bootstrap criteria against ``k / n_j``, with their minimisers."""
        ax = new_axes(ax)
        for crit, size, kmin, name in ((self.criterion1, self.n1, self.k1, "n1"),
                                       (self.criterion2, self.n2, self.k2, "n2")):
            k = np.arange(1, crit.size + 1)
            idx = _plot_index(k.size, True)
            (line,) = ax.plot(k[idx] / size, crit[idx], lw=1,
                              label=f"Q(k), resamples of {name} = {size}")
            ax.plot([kmin / size], [crit[kmin - 1]], "o", color=line.get_color())
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("k / resample size")
        ax.set_ylabel(r"bootstrap MSE of $M_k - 2H_k^2$")
        ax.legend()
        return ax


def _double_bootstrap(rng, top: _TopOrder, n_boot: int, epsilon: float):
    n = top.size
    n1 = int(math.floor(n ** (1.0 - epsilon)))
    n2 = int(math.floor(n1 * n1 / n))
    if n2 < 30:
        raise ValueError(
            f"x: the double bootstrap needs a second resample size n2 = n1**2 / n >= 30, got "
            f"n2 = {n2} from {n} positive tail values; give k or use method='sqrt'"
        )
    q1 = _db_criterion(rng, top, n1, n_boot)
    q2 = _db_criterion(rng, top, n2, n_boot)
    k1 = int(np.argmin(q1)) + 1
    k2 = int(np.argmin(q2)) + 1
    l1, ln1 = math.log(k1), math.log(n1)
    k0_raw = (k1 * k1 / k2) * (l1 / (2.0 * ln1 - l1)) ** (2.0 * (ln1 - l1) / ln1)
    rho = l1 / (2.0 * l1 - 2.0 * ln1)
    diag = DoubleBootstrapDiagnostics(
        n1=n1, n2=n2, k1=k1, k2=k2, criterion1=q1, criterion2=q2, rho=rho, k0_raw=k0_raw,
        at_search_edge=bool(k1 == q1.size or k2 == q2.size), n_boot=n_boot, epsilon=epsilon,
    )
    k0 = int(min(max(round(k0_raw), 1), n - 1))
    return k0, diag


def _bootstrap_stderr(rng, top: _TopOrder, k: int, n_boot: int) -> float:
    """Standard deviation of ``1/H_{k,n}`` over ``n_boot`` full-size i.i.d. resamples."""
    est = np.empty(n_boot)
    top.ensure(_first_block(top.size, top.size, k) * 5 // 4)
    for b in range(n_boot):
        ranks = _resample_top(rng, top, top.size, k)
        logs = top.ensure(int(ranks[-1]) + 1)
        gamma = np.mean(logs[ranks[:k]]) - logs[ranks[k]]
        est[b] = 1.0 / gamma if gamma > 0 else np.inf
    if not np.all(np.isfinite(est)):
        # Some resample repeats one value through its top k + 1 (common for very small k).
        return math.inf
    return float(np.std(est, ddof=1))


# --------------------------------------------------------------------------------------------
# tail_index
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TailIndexResult(Result):
    """A tail index estimate ``1/H_{k,n}`` at a chosen ``k``, with the Hill curve around it.

    Attributes
    ----------
    alpha : float
        Tail index estimate ``1 / H_{k,n}``.
    stderr : float
        Asymptotic standard error ``alpha / sqrt(k)`` (i.i.d. data).
    bootstrap_stderr : float
        Standard deviation of the estimate over full-size i.i.d. bootstrap resamples; ``nan``
        when no generator was given, ``inf`` when a resample's top ``k + 1`` values tie (a
        repeated draw; it happens for very small ``k``).
    k : int
        Number of upper order statistics used.
    n : int
        Sample size.
    n_tail : int
        Number of positive tail values.
    threshold : float
        ``X_(k+1)``, the ``(k+1)``-th largest tail value: the fit is
        ``P(X > x) ~ (k / n) (x / threshold) ** -alpha`` for ``x >= threshold``.
    tail : str
    method : str
        ``"double_bootstrap"``, ``"sqrt"`` or ``"fixed"`` (``k`` given by the caller).
    hill : HillResult
        The Hill curve for ``k = 1 .. min(n_tail - 1, max(10 k, 1000))``.
    bootstrap : DoubleBootstrapDiagnostics or None
        The double bootstrap's criteria and intermediate choices (``None`` for other methods).
    """

    alpha: float
    stderr: float
    bootstrap_stderr: float
    k: int
    n: int
    n_tail: int
    threshold: float
    tail: str
    method: str
    hill: HillResult
    bootstrap: DoubleBootstrapDiagnostics | None

    def summary(self) -> str:
        lines = [
            f"Tail index ({self.tail!r} tail, Hill estimator): alpha = {self.alpha:.4g} "
            f"+- {self.stderr:.2g} (asymptotic)"
            + ("" if math.isnan(self.bootstrap_stderr)
               else f", +- {self.bootstrap_stderr:.2g} (bootstrap)"),
            f"k = {self.k} of n = {self.n} (k/n = {self.k / self.n:.3g}, "
            f"{self.n_tail} positive tail values), threshold X_(k+1) = {self.threshold:.4g}, "
            f"k chosen by: {self.method}",
        ]
        if self.bootstrap is not None:
            lines.append(self.bootstrap.summary())
        return "\n".join(lines)

    def plot(self, ax=None, *, logx: bool = True):
        """Hill plot with its pointwise 95% band, the chosen ``k`` and the estimate."""
        ax = new_axes(ax)
        _draw_hill_curve(ax, self.hill.k, self.hill.alpha, logx=logx, band=True)
        ax.axvline(self.k, color="k", ls=":", lw=1, label=f"chosen k = {self.k} ({self.method})")
        ax.axhline(self.alpha, color="k", ls="--", lw=1,
                   label=rf"$\hat\alpha$ = {self.alpha:.3g} $\pm$ {self.stderr:.2g}")
        ax.set_title(f"Hill plot ({self.tail} tail, n = {self.n})")
        ax.legend()
        return ax


_METHODS = ("double_bootstrap", "sqrt")


#: Below this many order statistics a double-bootstrap choice of k is treated as a failure.
MIN_BOOTSTRAP_K = 10


def tail_index(x, tail: str = "abs", k: int | None = None, method: str = "double_bootstrap",
               rng=None, n_boot: int = 200, epsilon: float = 0.1) -> TailIndexResult:
    """Estimate the tail index with the Hill estimator at an automatically chosen ``k``.

    Parameters
    ----------
    x : array_like, 1-D
        The sample.
    tail : {"abs", "upper", "lower"}
    k : int, optional
        Number of upper order statistics; given, it overrides ``method`` (recorded as
        ``"fixed"``).
    method : {"double_bootstrap", "sqrt"}
        How to choose ``k`` when it is not given: the double bootstrap of Danielsson, de Haan,
        Peng and de Vries (2001) (module docstring), or ``floor(sqrt(n_tail))``. When the
        double bootstrap's premise visibly fails (its second-stage ``k2`` is not below ``k1``,
        or it picks fewer than :data:`MIN_BOOTSTRAP_K` points), the ``sqrt`` rule is used
        instead and :attr:`TailIndexResult.method` says why, with the diagnostics kept.
    rng : int or numpy.random.Generator, optional
        Source of the bootstrap resamples: required by the double bootstrap; with any method it
        also gives :attr:`TailIndexResult.bootstrap_stderr`.
    n_boot : int
        Resamples per bootstrap stage (and for the bootstrap standard error), at most
        :data:`MAX_N_BOOT`.
    epsilon : float
        The first resample size is ``floor(n_tail ** (1 - epsilon))``, ``0 < epsilon < 1/2``.

    Returns
    -------
    TailIndexResult

    Raises
    ------
    ValueError
        Bad sample, tail, ``k``, ``method``, ``n_boot`` or ``epsilon``; the double bootstrap
        without ``rng``, or with too few tail values.
    """
    y, n = _tail_values(x, tail)
    if isinstance(n_boot, (bool, np.bool_)) or not isinstance(n_boot, numbers.Integral) \
            or not 2 <= n_boot <= MAX_N_BOOT:
        raise ValueError(
            f"n_boot: expected an integer in [2, {MAX_N_BOOT}] (MAX_N_BOOT), got {n_boot!r}"
        )
    gen = None if rng is None else as_generator(rng)
    top = _TopOrder(y)
    diag = None
    if k is not None:
        k = _check_k(k, y.size)
        chosen = "fixed"
    elif method == "double_bootstrap":
        if not (isinstance(epsilon, numbers.Real) and 0 < epsilon < 0.5):
            raise ValueError(f"epsilon: expected a number in (0, 1/2), got {epsilon!r}")
        if gen is None:
            raise ValueError(
                "rng: the double bootstrap draws resamples; pass an int seed or a "
                "numpy.random.Generator (or give k, or use method='sqrt')"
            )
        k, diag = _double_bootstrap(gen, top, int(n_boot), float(epsilon))
        chosen = method
        if k < MIN_BOOTSTRAP_K or diag.k2 >= diag.k1:
            # The method rests on k2 < k1 (the second resample is smaller); when that fails,
            # or the rule lands on a handful of points, its premise (a Hall-type second-order
            # tail) does not describe the sample and k0 is noise. Say so, and fall back.
            k = max(1, min(y.size - 1, math.isqrt(y.size)))
            chosen = (f"sqrt (double bootstrap rejected: k1 = {diag.k1}, k2 = {diag.k2}, "
                      f"k0 = {diag.k0_raw:.3g})")
    elif method == "sqrt":
        k = max(1, min(y.size - 1, math.isqrt(y.size)))
        chosen = method
    else:
        raise ValueError(f"method: expected one of {_METHODS}, got {method!r}")

    k_curve = min(y.size - 1, max(10 * k, 1000))
    logs = top.ensure(k_curve + 1)
    gamma = _hill_from_logs(logs, k_curve)
    hill = HillResult(k=np.arange(1, k_curve + 1, dtype=np.int64), gamma=gamma,
                      alpha=_inverse(gamma), n=n, n_tail=y.size, tail=tail)
    alpha = float(hill.alpha[k - 1])
    boot_se = math.nan if gen is None else _bootstrap_stderr(gen, top, k, int(n_boot))
    return TailIndexResult(
        alpha=alpha, stderr=alpha / math.sqrt(k), bootstrap_stderr=boot_se, k=k, n=n,
        n_tail=y.size, threshold=float(math.exp(logs[k])), tail=tail, method=chosen, hill=hill,
        bootstrap=diag,
    )


# --------------------------------------------------------------------------------------------
# One fixed k for many runs, and the plateau of a Hill plot
# --------------------------------------------------------------------------------------------


def hill_k(n: int) -> int:
    """The one fixed ``k`` for Hill estimates that are compared or averaged across runs.

    ``max(10, floor(sqrt(n / 2)))`` for a sample of ``n`` returns: each tail (``r > 0``,
    ``r < 0``) holds about ``n / 2`` values, and ``sqrt`` of a tail's size is the rule of thumb
    of ``method="sqrt"``; 10 is the fewest order statistics worth an estimate. The double
    bootstrap's premise fails on some clustered tails (its ``k`` is then noise) and averaging
    estimates made at different ``k`` would mix estimators, so runs that are averaged share
    this rule (``scenarios.critical``, ``scenarios.self_organisation``, ``scenarios.sweep``).
    """
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    return max(10, math.isqrt(int(n) // 2))


#: Smallest ``k`` of the plateau range: there the i.i.d. error alpha / sqrt(k) is 5% of alpha.
PLATEAU_K_MIN = 400
#: Largest ``k`` of the plateau range, as a fraction of the sample: the top 1% of ``|x|``;
#: beyond it the centre of the distribution enters the estimate.
PLATEAU_K_FRACTION = 0.01
#: Points of the range (log-spaced) at which the estimate is read.
PLATEAU_POINTS = 50


@dataclass(frozen=True)
class PlateauResult(Result):
    """The Hill estimate over a stated range of ``k``: its level and its spread.

    Attributes
    ----------
    k_lo, k_hi : int
        The range: :data:`PLATEAU_K_MIN` to ``floor(0.01 n)``.
    k : ndarray of int64
        The log-spaced ``k`` read.
    alpha : ndarray
        ``1/H_{k,n}`` at those ``k``.
    level : float
        Median of ``alpha`` over the range (the plateau's height, if it is one).
    spread : float
        ``max - min`` of ``alpha`` over the range: a plateau has a small spread.
    n : int
    tail : str
    """

    k_lo: int
    k_hi: int
    k: np.ndarray
    alpha: np.ndarray
    level: float
    spread: float
    n: int
    tail: str

    def summary(self) -> str:
        return (f"Hill estimate of the {self.tail!r} tail over k = {self.k_lo}..{self.k_hi} "
                f"(n = {self.n}): level (median) {self.level:.4g}, spread (max - min) "
                f"{self.spread:.3g}, from {np.min(self.alpha):.4g} to {np.max(self.alpha):.4g}")


def hill_plateau(x, tail: str = "abs") -> PlateauResult:
    """The Hill estimate over the stated plateau range ``k = 400 .. floor(0.01 n)``.

    A Hill plot "has a plateau" when the estimate stays level over a range of ``k`` where it
    is neither noise (small ``k``) nor the body of the distribution (large ``k``). The range
    is fixed here, not picked from the curve: from :data:`PLATEAU_K_MIN` (the i.i.d. error
    ``alpha / sqrt(k)`` is 5% of ``alpha``) to 1% of the sample. The estimate is read at
    :data:`PLATEAU_POINTS` log-spaced ``k``.

    Raises
    ------
    ValueError
        A sample whose range is shorter than a factor 4 (``0.01 n < 1600``, fewer than
        160,000 values), or not enough positive tail values.
    """
    y, n = _tail_values(x, tail)
    k_lo, k_hi = PLATEAU_K_MIN, int(PLATEAU_K_FRACTION * n)
    if k_hi < 4 * k_lo or k_hi > y.size - 1:
        raise ValueError(
            f"x: the plateau range k = {k_lo}..{k_hi} needs 1% of the sample to be at least "
            f"{4 * k_lo} order statistics (n >= {int(400 * k_lo)}) within the {y.size} positive "
            f"tail values; got n = {n}")
    logs = np.log(_top_descending(y, k_hi + 1))
    alpha = _inverse(_hill_from_logs(logs, k_hi))
    k = np.unique(np.round(np.geomspace(k_lo, k_hi, PLATEAU_POINTS)).astype(np.int64))
    a = alpha[k - 1]
    return PlateauResult(k_lo=k_lo, k_hi=k_hi, k=k, alpha=a, level=float(np.median(a)),
                         spread=float(np.max(a) - np.min(a)), n=n, tail=tail)


# --------------------------------------------------------------------------------------------
# Complementary CDF
# --------------------------------------------------------------------------------------------


def ccdf(x, tail: str = "abs"):
    """Empirical complementary CDF of the chosen tail.

    Parameters
    ----------
    x : array_like, 1-D
        The sample.
    tail : {"abs", "upper", "lower"}

    Returns
    -------
    values : ndarray
        The positive values of the tail, sorted increasingly.
    prob : ndarray
        ``P(X >= values[i])`` estimated as (number of sample points ``>= values[i]``) / ``n``
        with ``n`` the full sample size: the largest value gets ``1/n`` so that every point fits
        on log axes. For distinct values this is the empirical ``P(X > x)`` just below each
        point. Tied values each get their own position.
    """
    y, n = _tail_values(x, tail)
    values = np.sort(y)
    prob = np.arange(values.size, 0, -1, dtype=float) / n
    return values, prob


def _gaussian_sf(x, mean, sd, tail):
    from scipy.special import ndtr

    if tail == "abs":
        return ndtr((mean - x) / sd) + ndtr((-x - mean) / sd)
    if tail == "upper":
        return ndtr((mean - x) / sd)
    return ndtr((-x - mean) / sd)


def ccdf_plot(x, tail_fit: TailIndexResult | None = None, ax=None, *, tail: str | None = None,
              gaussian: bool = True, max_points: int = 2000):
    """Log-log complementary CDF of the chosen tail, with a power-law fit and a Gaussian.

    Parameters
    ----------
    x : array_like, 1-D
        The sample.
    tail_fit : TailIndexResult, optional
        Draws the fitted power law ``(k / n) (x / X_(k+1)) ** -alpha`` for ``x >= X_(k+1)``,
        anchored at the ``(k+1)``-th order statistic. Its tail is used unless ``tail`` is given.
    ax : matplotlib Axes, optional
    tail : {"abs", "upper", "lower"}, optional
        Default ``tail_fit.tail``, or ``"abs"``.
    gaussian : bool
        Also draw the same tail of a normal law with the sample's mean and variance.
    max_points : int
        At most this many empirical points, log-spaced in rank (every point of the far tail is
        kept), so that millions of values plot quickly.

    Returns
    -------
    matplotlib.axes.Axes
    """
    if tail is None:
        tail = tail_fit.tail if tail_fit is not None else "abs"
    tail = _check_tail(tail)
    if tail_fit is not None and tail_fit.tail != tail:
        raise ValueError(f"tail: the fit is of the {tail_fit.tail!r} tail, got tail={tail!r}")
    if (isinstance(max_points, bool) or not isinstance(max_points, numbers.Integral)
            or max_points < 2):
        raise ValueError(f"max_points: expected an integer >= 2, got {max_points!r}")
    values, prob = ccdf(x, tail)
    arr = np.asarray(x, dtype=float)
    n = arr.size
    rank = _plot_index(values.size, True, int(max_points))  # 0 = largest
    v = values[::-1][rank]
    ax = new_axes(ax)
    ax.loglog(v, prob[::-1][rank], ".", ms=3, label=f"empirical (n = {n})")
    if tail_fit is not None:
        xs = np.geomspace(tail_fit.threshold, max(values[-1], tail_fit.threshold * 1.01), 100)
        ax.loglog(xs, tail_fit.k / tail_fit.n * (xs / tail_fit.threshold) ** (-tail_fit.alpha),
                  "-", lw=1.5,
                  label=rf"power law, $\alpha$ = {tail_fit.alpha:.3g} (k = {tail_fit.k})")
    if gaussian:
        mean, sd = float(arr.mean()), float(arr.std())
        xs = np.geomspace(v.min(), v.max(), 400)
        sf = _gaussian_sf(xs, mean, sd, tail)
        keep = sf >= 0.1 / n
        ax.loglog(xs[keep], sf[keep], "--", lw=1, label="Gaussian, same mean and variance")
    lab = _TAIL_LABEL[tail]
    ax.set_xlabel(lab)
    ax.set_ylabel(f"P({lab.replace('x', 'X')} > x)" if tail != "abs" else "P(|X| > x)")
    ax.set_title(f"Complementary CDF ({tail} tail)")
    ax.legend()
    return ax
