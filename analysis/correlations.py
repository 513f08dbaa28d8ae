r"""Autocorrelations, generalised correlations and cumulative absolute returns.

This module implements the correlation analysis of Carvalho (2001), section 2.5 and figures 3
and 4 (``docs/model.md``, "Statistics"), for any real series :math:`r_t`, :math:`t = 0..n-1`.

Sample autocorrelation (figure 3), of :math:`r` or of :math:`|r|^q` (volatility), normalised as
in statsmodels' ``acf(x, nlags, fft=True, adjusted=False)``:

.. math::

    \hat\rho(k) = \frac{\sum_{t=0}^{n-1-k} (y_t - \bar y)(y_{t+k} - \bar y)}
                       {\sum_{t=0}^{n-1} (y_t - \bar y)^2}, \qquad k = 0..\mathrm{nlags},

shown against the white-noise band :math:`\pm 1.96/\sqrt{n}`.

Generalised correlation (section 2.5), with the two means over the overlapping windows
:math:`t = 0..n-1-\tau`:

.. math::

    C_q(\tau) = \langle |r_t|^q |r_{t+\tau}|^q \rangle
              - \langle |r_t|^q \rangle \langle |r_{t+\tau}|^q \rangle .

Generalised cumulative absolute returns and their variance (section 2.5, figure 4). The paper
prints :math:`|r_{t+\tau}|` inside the sum, a typo: the sum runs over :math:`i`.

.. math::

    \chi_{t,q}(\tau) = \frac{1}{\tau} \sum_{i=0}^{\tau-1} |r_{t+i}|^q, \qquad
    \delta_q(\tau) = \langle \chi_{t,q}(\tau)^2 \rangle - \langle \chi_{t,q}(\tau) \rangle^2,

the average over all overlapping windows :math:`t = 0..n-\tau`. If :math:`C_q(\tau) \sim
\tau^{-\beta_q}` then :math:`\delta_q(\tau) \sim \tau^{-\beta_q}` (Baviera et al. 2001): an
exponent near 1 means short memory, below 1 long memory. For an i.i.d. series
:math:`\delta_q(\tau) = \mathrm{Var}(|r|^q)/\tau` exactly, so :math:`\beta_q = 1`; the paper reports
:math:`\beta_1 \simeq 1` at its critical point. :func:`power_law_fit` fits the exponent.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field, replace

import numba
import numpy as np
import scipy.fft
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from .common import as_generator, jsonable, ols_line, real_series
from .results import Result, new_axes

__all__ = [
    "AcfResult",
    "autocorrelation",
    "GeneralizedCorrelationResult",
    "generalized_correlation",
    "DeltaQResult",
    "cumulative_variance",
    "PowerLawFit",
    "power_law_fit",
    "log_spaced_taus",
]

#: Two-sided 95% normal quantile used for the white-noise band.
_Z95 = 1.959963984540054

#: With at most this many lags :func:`generalized_correlation` uses one dot product per lag.
_DIRECT_MAX_TAUS = 16


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _exponent(q, name: str = "q") -> float:
    if isinstance(q, bool) or not isinstance(q, numbers.Real):
        raise ValueError(f"{name}: expected a real number > 0, got {q!r}")
    q = float(q)
    if not (math.isfinite(q) and q > 0):
        raise ValueError(f"{name}: expected a finite real number > 0, got {q!r}")
    return q


def _integer(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    return int(value)


def _abs_power(x: np.ndarray, q: float, name: str = "x") -> np.ndarray:
    """|x|^q, with the two common exponents done without ``pow``."""
    if q == 1.0:
        y = np.abs(x)
    elif q == 2.0:
        y = np.square(x)
    else:
        y = np.abs(x) ** q
    if not np.isfinite(y).all():
        raise ValueError(f"{name}: |{name}|^q overflows float64 for q = {q:g}")
    return y


def _scaled_power(x: np.ndarray, q: float | None):
    """``(y, e)``: ``y = |x / 2**e|^q`` (``x / 2**e`` when ``q`` is None) and the exponent ``e``.

    ``e`` is 0, so that ordinary inputs are computed exactly as they always were, unless the
    sums of squares of ``y`` could overflow or underflow float64 (``|x|`` near 1e150 or 1e-150
    for ``q = 1``); then ``x`` is divided by the power of two nearest its largest magnitude.
    That division is exact, so scale-free statistics (autocorrelations, fitted exponents) come
    out as for a series of moderate size, and scaled ones are multiplied back by
    ``2**(q e)`` (squared for second moments) by the caller.
    """
    top = float(np.max(np.abs(x)))
    power = 1.0 if q is None else q
    e = 0
    if top > 0:
        log2 = math.log2(top)
        if 2 * power * log2 + math.log2(x.size) > 1000 or 2 * power * log2 < -900:
            e = math.frexp(top)[1]
    xs = np.ldexp(x, -e) if e else x
    if q is None:
        return xs, e
    return _abs_power(xs, q), e


def _rescale(values, e: int, q: float, order: int, what: str):
    """``values * 2**(order q e)`` (``order`` 1 for means, 2 for second moments), or a
    ValueError naming ``x`` when that over- or underflows float64."""
    if e == 0:
        return values
    power = order * q * e  # the factor is 2**power; ldexp keeps 0 at 0 however large it is
    whole = int(max(-4000.0, min(4000.0, math.floor(power))))
    with np.errstate(over="ignore", under="ignore"):
        out = np.ldexp(np.asarray(values, dtype=np.float64) * 2.0 ** (power - math.floor(power)),
                       whole)
    if not np.all(np.isfinite(out)) or np.any((out == 0) & (np.asarray(values) != 0)):
        raise ValueError(
            f"x: {what} is outside the float64 range for q = {q:g} (|x| of order 2**{e}); "
            "rescale x"
        )
    return out


def _require_variation(y: np.ndarray, what: str) -> None:
    if y[0] == y.min() == y.max():
        raise ValueError(
            f"x: {what} is constant (every value is {y[0]!r}); its variance is zero"
        )


def _taus(taus, n: int, name: str = "taus") -> np.ndarray:
    """Validate lags ``1 <= tau < n``; return them sorted, unique, as int64."""
    arr = np.atleast_1d(np.asarray(taus))
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of integers, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name}: no lags given")
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"{name}: expected integers, got {arr!r}")
    if np.issubdtype(arr.dtype, np.floating):
        if not np.isfinite(arr).all() or np.any(arr != np.round(arr)):
            raise ValueError(f"{name}: expected integers, got {arr!r}")
    arr = np.unique(arr.astype(np.int64))
    if arr[0] < 1:
        raise ValueError(f"{name}: every lag must be >= 1, got {int(arr[0])}")
    if arr[-1] >= n:
        raise ValueError(
            f"{name}: lag {int(arr[-1])} is past the sample (need tau < n = {n})"
        )
    return arr


def log_spaced_taus(n: int, count: int = 30, max_tau: int = 10**4) -> np.ndarray:
    """About ``count`` distinct integers, log-spaced from 1 to ``min(max_tau, n // 10)``.

    This is the default lag set of :func:`cumulative_variance` and
    :func:`generalized_correlation`: the upper end keeps at least ten non-overlapping windows of
    the longest lag in the sample. Where rounding merges small lags, more grid points are taken
    so that about ``count`` distinct values remain (fewer when the range has fewer integers).

    Parameters
    ----------
    n : int
        Length of the series (>= 2).
    count : int, default 30
        Number of lags wanted (>= 1).
    max_tau : int, default 10**4
        Largest lag allowed.

    Returns
    -------
    ndarray of int64
        Sorted distinct lags, each in ``1 .. max(1, min(max_tau, n // 10))``.
    """
    n = _integer(n, "n")
    count = _integer(count, "count")
    max_tau = _integer(max_tau, "max_tau")
    if n < 2:
        raise ValueError(f"n: need a series of at least 2 points, got {n}")
    if count < 1:
        raise ValueError(f"count: expected at least one lag, got {count}")
    if max_tau < 1:
        raise ValueError(f"max_tau: expected an integer >= 1, got {max_tau}")
    hi = max(1, min(max_tau, n // 10))
    if hi <= count:
        return np.arange(1, hi + 1, dtype=np.int64)
    grid = count
    while True:
        taus = np.unique(np.round(np.geomspace(1.0, hi, grid)).astype(np.int64))
        if taus.size >= count:
            return taus
        grid += 1


# --------------------------------------------------------------------------------------------
# Lag products by FFT
# --------------------------------------------------------------------------------------------


def _lag_products(z: np.ndarray, maxlag: int) -> np.ndarray:
    """``s[k] = sum_{t=0}^{n-1-k} z_t z_{t+k}`` for ``k = 0..maxlag``, by FFT.

    One transform of the whole series zero-padded to a fast length ``>= n + maxlag`` (so the
    circular correlation does not wrap onto the lags wanted) when the series is short. When
    ``maxlag`` is much smaller than ``n`` the same sums are accumulated over blocks (overlap-add):
    block ``b`` correlates ``z[bB : bB + B]`` with ``z[bB : bB + B + maxlag]``, which covers each
    product ``z_t z_{t+k}`` exactly once. Small transforms stay in cache, which on 10^7 points
    is several times faster than one long transform.
    """
    n = z.size
    length = scipy.fft.next_fast_len(max(8 * (maxlag + 1), 4096), real=True)
    if n <= 4 * length:
        size = scipy.fft.next_fast_len(n + maxlag, real=True)
        spec = scipy.fft.rfft(z, size)
        power = spec.real**2 + spec.imag**2
        return scipy.fft.irfft(power, size)[: maxlag + 1]
    step = length - maxlag
    n_blocks = -(-n // step)
    padded = np.zeros(n_blocks * step + maxlag)
    padded[:n] = z
    windows = np.lib.stride_tricks.sliding_window_view(padded, length)[::step]
    rows = max(1, 2**21 // length)
    acc = np.zeros(length // 2 + 1, dtype=np.complex128)
    for start in range(0, n_blocks, rows):
        chunk = windows[start : start + rows]
        extended = scipy.fft.rfft(chunk, axis=-1)
        head = chunk.copy()
        head[:, step:] = 0.0
        acc += (np.conj(scipy.fft.rfft(head, axis=-1)) * extended).sum(axis=0)
    return scipy.fft.irfft(acc, length)[: maxlag + 1]


# --------------------------------------------------------------------------------------------
# Autocorrelation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class AcfResult(Result):
    """Sample autocorrelation of a series or of its absolute powers.

    Attributes
    ----------
    lags : ndarray of int64
        ``0 .. nlags``.
    acf : ndarray of float64
        Autocorrelation at each lag (``acf[0] == 1``).
    band : float
        Half-width ``1.96 / sqrt(n)`` of the 95% band of an i.i.d. series (not Bartlett's
        band, which widens with the correlations at smaller lags).
    n : int
        Length of the series.
    absolute : bool
        Whether the autocorrelation is that of ``|x|^q`` (volatility) rather than of ``x``.
    q : float or None
        The exponent when ``absolute``, else None.
    """

    lags: np.ndarray
    acf: np.ndarray
    band: float
    n: int
    absolute: bool
    q: float | None

    @property
    def inside_band(self) -> np.ndarray:
        """Boolean per lag: ``|acf| <= band`` (lag 0 is always outside)."""
        return np.abs(self.acf) <= self.band

    def _label(self) -> str:
        if not self.absolute:
            return "x"
        return "|x|" if self.q == 1.0 else f"|x|^{self.q:g}"

    def summary(self) -> str:
        lines = [
            f"Autocorrelation of {self._label()}: n = {self.n}, lags 0..{self.lags[-1]}, "
            f"95% band +-{self.band:.3g}",
            f"  lags outside the band: {int((~self.inside_band[1:]).sum())} of "
            f"{self.lags.size - 1}",
            "  lag        acf",
        ]
        show = self.lags[1:11]
        for k in show:
            flag = "" if self.inside_band[k] else "  *"
            lines.append(f"  {int(k):>3d} {self.acf[k]:>+10.4f}{flag}")
        if self.lags.size > 11:
            lines.append(f"  ... ({self.lags.size - 11} more lags)")
        return "\n".join(lines)

    def plot(self, ax=None, log=False):
        """Draw the ACF against the band.

        Parameters
        ----------
        ax : matplotlib Axes, optional
        log : {False, True, "y", "xy"}
            False: stems on linear axes. True or ``"y"``: positive values on a log y axis (an
            exponential decay is a straight line). ``"xy"``: log-log (a power law is a line).
            Lag 0 and non-positive values are left out of the log plots.

        Returns
        -------
        matplotlib Axes
        """
        ax = new_axes(ax)
        if log not in (False, True, "y", "xy"):
            raise ValueError(f"log: expected False, True, 'y' or 'xy', got {log!r}")
        label = self._label()
        if log is False:
            ax.vlines(self.lags, 0.0, self.acf, color="C0", lw=1)
            ax.plot(self.lags, self.acf, "o", color="C0", ms=3, label=f"acf of {label}")
            ax.axhline(0.0, color="k", lw=0.5)
            ax.axhspan(-self.band, self.band, color="C1", alpha=0.2, label="95% band")
        else:
            keep = (self.lags > 0) & (self.acf > 0)
            ax.plot(self.lags[keep], self.acf[keep], "o", color="C0", ms=3,
                    label=f"acf of {label}")
            ax.axhline(self.band, color="C1", ls="--", label="95% band")
            ax.set_yscale("log")
            if log == "xy":
                ax.set_xscale("log")
        ax.set_xlabel("lag")
        ax.set_ylabel("autocorrelation")
        ax.legend()
        return ax


def autocorrelation(x, nlags=None, *, absolute: bool = False, q=None) -> AcfResult:
    """Sample autocorrelation of ``x`` (or of ``|x|^q``) up to ``nlags``, by FFT.

    Normalised as statsmodels' ``acf(x, nlags, fft=True, adjusted=False)``: the series is
    demeaned and the lag-``k`` sum of products is divided by ``n`` times the variance, so the
    estimate is biased towards 0 at large lags but its sequence is positive semi-definite.

    Parameters
    ----------
    x : array_like, 1-D
        The series (returns, say), finite, at least 2 points.
    nlags : int, optional
        Largest lag, ``0 <= nlags < n``. Default ``min(10 * log10(n), n - 1)``, as statsmodels.
    absolute : bool, default False
        Autocorrelation of ``|x|`` (volatility autocorrelation, figure 3 of the paper).
    q : float, optional
        If given, the autocorrelation of ``|x|^q`` (implies ``absolute``), ``q > 0``.

    Returns
    -------
    AcfResult

    Raises
    ------
    ValueError
        Empty, non-finite or constant series; ``nlags`` out of range; ``q <= 0``.
    """
    x = real_series(x)
    n = x.size
    if q is not None:
        q = _exponent(q)
        absolute = True
    elif absolute:
        q = 1.0
    if nlags is None:
        nlags = min(int(10 * np.log10(n)), n - 1)
    nlags = _integer(nlags, "nlags")
    if not 0 <= nlags < n:
        raise ValueError(f"nlags: expected 0 <= nlags < n = {n}, got {nlags}")
    # The autocorrelation is scale-free: a huge or tiny series is computed scaled (exactly).
    y, _ = _scaled_power(x, q if absolute else None)
    _require_variation(y, "|x|^q" if absolute else "x")
    products = _lag_products(y - y.mean(), nlags)
    return AcfResult(
        lags=np.arange(nlags + 1, dtype=np.int64),
        acf=products / products[0],
        band=_Z95 / math.sqrt(n),
        n=n,
        absolute=bool(absolute),
        q=q,
    )


# --------------------------------------------------------------------------------------------
# Power-law fit
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PowerLawFit(Result):
    """Least-squares fit of ``y = prefactor * tau^(-beta)`` on log-log axes.

    The slope's ``stderr`` is the ordinary least-squares one: it treats the residuals at
    different ``tau`` as independent. For ``delta_q(tau)`` or ``C_q(tau)`` they are not (every
    value is computed from the same series, and neighbouring lags share almost all their
    windows), so ``stderr`` understates the uncertainty, often by a large factor. The block
    bootstrap of :meth:`DeltaQResult.fit` (``bootstrap_stderr``) accounts for that dependence.

    Attributes
    ----------
    beta : float
        Exponent: ``y ~ tau^(-beta)``.
    prefactor : float
        ``exp(intercept)``.
    stderr : float
        OLS standard error of the slope (= of ``beta``).
    intercept : float
        Intercept of ``log y`` against ``log tau``.
    intercept_stderr : float
        Its OLS standard error.
    r_squared : float
        Coefficient of determination of the log-log regression.
    tau_range : tuple
        ``(smallest, largest)`` tau actually fitted.
    requested_range : tuple or None
        The ``tau_range`` asked for.
    n_points : int
        Number of points fitted.
    n_dropped : int
        Points in the requested range dropped because ``y <= 0``.
    tau, y : ndarray
        All the data given.
    used : ndarray of bool
        Which of them were fitted.
    bootstrap_stderr : float
        Block-bootstrap standard error of ``beta`` (NaN when not computed).
    bootstrap_replicates : int
        Number of bootstrap replicates (0 when not computed).
    block_length : int
        Length of the bootstrap blocks (0 when not computed).
    bootstrap_betas : ndarray
        The replicates' exponents (empty when not computed).
    """

    beta: float
    prefactor: float
    stderr: float
    intercept: float
    intercept_stderr: float
    r_squared: float
    tau_range: tuple
    requested_range: tuple | None
    n_points: int
    n_dropped: int
    tau: np.ndarray
    y: np.ndarray
    used: np.ndarray
    bootstrap_stderr: float = math.nan
    bootstrap_replicates: int = 0
    block_length: int = 0
    bootstrap_betas: np.ndarray = field(default_factory=lambda: np.empty(0))

    def predict(self, tau) -> np.ndarray:
        """Fitted ``prefactor * tau^(-beta)``."""
        return self.prefactor * np.asarray(tau, dtype=np.float64) ** (-self.beta)

    def to_dict(self) -> dict:
        """The fitted values as plain Python numbers (JSON-ready)."""
        return {
            "beta": float(self.beta),
            "stderr": float(self.stderr),
            "bootstrap_stderr": jsonable(self.bootstrap_stderr),
            "bootstrap_replicates": int(self.bootstrap_replicates),
            "block_length": int(self.block_length),
            "prefactor": float(self.prefactor),
            "r_squared": jsonable(self.r_squared),
            "tau_range": jsonable(self.tau_range),
            "n_points": int(self.n_points),
            "n_dropped": int(self.n_dropped),
        }

    def summary(self) -> str:
        lo, hi = self.tau_range
        lines = [
            f"Power-law fit y ~ tau^(-beta) on tau in [{lo:g}, {hi:g}] "
            f"({self.n_points} points, {self.n_dropped} non-positive dropped)",
            f"  beta      = {self.beta:.4f} +- {self.stderr:.4f} (OLS, ignores the dependence "
            "between lags)",
        ]
        if self.bootstrap_replicates:
            lines.append(
                f"  beta      +- {self.bootstrap_stderr:.4f} (circular block bootstrap, "
                f"{self.bootstrap_replicates} replicates, blocks of {self.block_length})"
            )
        lines += [
            f"  prefactor = {self.prefactor:.4g}",
            f"  r^2       = {self.r_squared:.4f}",
        ]
        return "\n".join(lines)

    def plot(self, ax=None):
        """Data and fitted line on log-log axes, the fitted range shaded."""
        ax = new_axes(ax)
        positive = self.y > 0
        ax.loglog(self.tau[self.used], self.y[self.used], "o", color="C0", ms=4, label="fitted")
        other = positive & ~self.used
        if other.any():
            ax.loglog(self.tau[other], self.y[other], "o", mfc="none", color="C0", ms=4,
                      label="not fitted")
        lo, hi = self.tau_range
        grid = np.geomspace(lo, hi, 50)
        ax.loglog(grid, self.predict(grid), "-", color="C3",
                  label=rf"$\beta$ = {self.beta:.3f} $\pm$ {self._shown_stderr():.3f}")
        ax.axvspan(lo, hi, color="C3", alpha=0.08)
        ax.set_xlabel(r"$\tau$")
        ax.legend()
        return ax

    def _shown_stderr(self) -> float:
        return self.bootstrap_stderr if self.bootstrap_replicates else self.stderr


def power_law_fit(tau, y, tau_range=None) -> PowerLawFit:
    """Fit ``y ~ prefactor * tau^(-beta)`` by least squares of ``log y`` on ``log tau``.

    Only the points with ``y > 0`` inside ``tau_range`` are fitted (a correlation ``C_q`` may
    be negative at lags where it is lost in noise); ``n_dropped`` says how many were left out
    for not being positive.

    The reported ``stderr`` is that of OLS, which ignores the (strong) correlation between the
    values at different lags; see :class:`PowerLawFit`.

    Parameters
    ----------
    tau : array_like, 1-D
        Positive abscissae (lags).
    y : array_like, 1-D
        Values, same length; NaN and inf are errors, ``y <= 0`` is dropped.
    tau_range : (float, float), optional
        Inclusive ``(lo, hi)``; default all ``tau``.

    Returns
    -------
    PowerLawFit

    Raises
    ------
    ValueError
        Mismatched or non-finite input, ``tau <= 0``, a bad range, fewer than 3 positive points
        in the range, or a single distinct tau.
    """
    tau_in = np.atleast_1d(np.asarray(tau))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    if tau_in.ndim != 1 or y.ndim != 1 or tau_in.size != y.size:
        raise ValueError(
            f"tau and y: expected 1-D arrays of the same length, got shapes "
            f"{tau_in.shape} and {y.shape}"
        )
    if tau_in.size == 0:
        raise ValueError("tau and y: no points given")
    tau_f = tau_in.astype(np.float64)
    if not (np.isfinite(tau_f).all() and np.isfinite(y).all()):
        raise ValueError("tau and y: contain NaN or inf")
    if np.any(tau_f <= 0):
        raise ValueError(f"tau: every value must be > 0, got min {tau_f.min()!r}")
    if tau_range is None:
        in_range = np.ones(tau_f.size, dtype=bool)
        requested = None
    else:
        try:
            lo, hi = (float(v) for v in tau_range)
        except (TypeError, ValueError):
            raise ValueError(f"tau_range: expected (lo, hi), got {tau_range!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"tau_range: expected 0 < lo <= hi, got {tau_range!r}")
        in_range = (tau_f >= lo) & (tau_f <= hi)
        requested = (lo, hi)
    used = in_range & (y > 0)
    n_dropped = int(in_range.sum() - used.sum())
    m = int(used.sum())
    if m < 3:
        raise ValueError(
            f"power_law_fit: need at least 3 positive points in the range, got {m} "
            f"({int(in_range.sum())} in range, {n_dropped} of them not positive)"
        )
    t_used = tau_f[used]
    if t_used.min() == t_used.max():
        raise ValueError("power_law_fit: all the fitted points have the same tau")
    slope, intercept, se, se_int, r2, _ = ols_line(np.log(t_used), np.log(y[used]))
    tau_used = tau_in[used]
    rng_lo, rng_hi = tau_used.min(), tau_used.max()
    if np.issubdtype(tau_in.dtype, np.integer):
        fitted_range = (int(rng_lo), int(rng_hi))
    else:
        fitted_range = (float(rng_lo), float(rng_hi))
    return PowerLawFit(
        beta=-slope,
        prefactor=math.exp(intercept),
        stderr=se,
        intercept=intercept,
        intercept_stderr=se_int,
        r_squared=r2,
        tau_range=fitted_range,
        requested_range=requested,
        n_points=m,
        n_dropped=n_dropped,
        tau=tau_in.copy(),
        y=y.copy(),
        used=used,
    )


# --------------------------------------------------------------------------------------------
# Generalised correlation C_q
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GeneralizedCorrelationResult(Result):
    """The generalised correlation ``C_q(tau)`` of a series (paper, section 2.5).

    ``C_q(tau) = <|r_t|^q |r_{t+tau}|^q> - <|r_t|^q><|r_{t+tau}|^q>``, both means over the
    overlapping windows ``t = 0..n-1-tau``.

    Attributes
    ----------
    tau : ndarray of int64
        Lags, sorted.
    c : ndarray of float64
        ``C_q(tau)``.
    q : float
        Exponent.
    n : int
        Length of the series.
    mean : float
        Sample mean of ``|r|^q``.
    variance : float
        Sample variance of ``|r|^q`` (the value ``C_q`` takes at lag 0).
    method : str
        ``"fft"`` or ``"direct"``.
    """

    tau: np.ndarray
    c: np.ndarray
    q: float
    n: int
    mean: float
    variance: float
    method: str

    @property
    def normalized(self) -> np.ndarray:
        """``C_q(tau) / Var(|r|^q)``."""
        return self.c / self.variance

    def fit(self, tau_range=None) -> PowerLawFit:
        """Fit ``C_q(tau) ~ tau^(-beta_q)`` on the positive values (see :func:`power_law_fit`)."""
        return power_law_fit(self.tau, self.c, tau_range)

    def summary(self) -> str:
        lines = [
            f"Generalised correlation C_q, q = {self.q:g}: n = {self.n}, {self.tau.size} lags "
            f"in [{int(self.tau[0])}, {int(self.tau[-1])}] ({self.method})",
            f"  mean |r|^q = {self.mean:.4g}, Var |r|^q = {self.variance:.4g}, "
            f"negative values: {int((self.c <= 0).sum())}",
            "      tau          C_q     C_q/Var",
        ]
        idx = np.unique(np.linspace(0, self.tau.size - 1, min(self.tau.size, 10)).astype(int))
        for i in idx:
            lines.append(
                f"  {int(self.tau[i]):>7d} {self.c[i]:>12.4e} {self.normalized[i]:>+11.4f}"
            )
        return "\n".join(lines)

    def plot(self, ax=None, fit: PowerLawFit | None = None):
        """``C_q(tau)`` on log-log axes (``|C_q|`` hollow where negative), with ``fit`` if given."""
        ax = new_axes(ax)
        pos = self.c > 0
        ax.loglog(self.tau[pos], self.c[pos], "o", color="C0", ms=4, label=f"$C_{{{self.q:g}}}$")
        if (~pos).any():
            ax.loglog(self.tau[~pos], np.abs(self.c[~pos]), "o", mfc="none", color="C7", ms=4,
                      label=f"$|C_{{{self.q:g}}}|$, negative")
        if fit is not None:
            _draw_fit(ax, fit)
        ax.set_xlabel(r"$\tau$")
        ax.set_ylabel(r"$C_q(\tau)$")
        ax.legend()
        return ax


def _draw_fit(ax, fit: PowerLawFit) -> None:
    lo, hi = fit.tau_range
    grid = np.geomspace(lo, hi, 50)
    ax.loglog(grid, fit.predict(grid), "-", color="C3",
              label=rf"$\beta$ = {fit.beta:.3f} $\pm$ {fit._shown_stderr():.3f}")
    ax.axvspan(lo, hi, color="C3", alpha=0.08)


def generalized_correlation(x, q=1.0, taus=None, *, method: str = "auto"
                            ) -> GeneralizedCorrelationResult:
    """Generalised correlation ``C_q(tau)`` of the paper, section 2.5.

    ``C_q(tau) = <|r_t|^q |r_{t+tau}|^q> - <|r_t|^q><|r_{t+tau}|^q>`` where all three means
    are over the ``n - tau`` overlapping pairs ``t = 0..n-1-tau`` (so the two single means are
    those of the first and of the last ``n - tau`` values, not the whole-sample mean). This is
    the sample covariance of ``|r_t|^q`` and ``|r_{t+tau}|^q``.

    The series is demeaned before the products are summed (the covariance does not change and
    no precision is lost to the large mean of ``|r|^q``). The sums come from one FFT of the whole
    series (blocked when the largest lag is much smaller than ``n``: any lags up to 10^4 on
    10^7 points take about a second or less) or, for a few lags, from one dot product per lag.

    Parameters
    ----------
    x : array_like, 1-D
        The returns, finite, at least 2 points, ``|x|^q`` not constant.
    q : float, default 1
        Exponent, ``q > 0``.
    taus : array_like of int, optional
        Lags, each ``1 <= tau < n``; sorted and de-duplicated. Default
        :func:`log_spaced_taus` ``(n)``.
    method : {"auto", "fft", "direct"}
        ``"auto"`` uses dot products for at most 16 lags, the FFT otherwise.

    Returns
    -------
    GeneralizedCorrelationResult

    Raises
    ------
    ValueError
        Empty, non-finite or constant input, ``q <= 0``, a lag out of range, unknown method.
    """
    x = real_series(x)
    n = x.size
    q = _exponent(q)
    taus = log_spaced_taus(n) if taus is None else _taus(taus, n)
    if method not in ("auto", "fft", "direct"):
        raise ValueError(f"method: expected 'auto', 'fft' or 'direct', got {method!r}")
    if method == "auto":
        method = "direct" if taus.size <= _DIRECT_MAX_TAUS else "fft"
    y, e = _scaled_power(x, q)
    _require_variation(y, "|x|^q")
    mean = float(y.mean())
    z = y - mean
    if method == "fft":
        sums = _lag_products(z, int(taus[-1]))[taus]
    else:
        sums = np.array([np.dot(z[: n - t], z[t:]) for t in taus])
    prefix = np.concatenate(([0.0], np.cumsum(z)))
    pairs = (n - taus).astype(np.float64)
    head = prefix[n - taus] / pairs
    tail = (prefix[n] - prefix[taus]) / pairs
    c = sums / pairs - head * tail
    # |x|^q = 2**(q e) y: undo the scaling of _scaled_power.
    c = _rescale(c, e, q, 2, "C_q(tau)")
    variance = float(_rescale(float(z @ z) / n, e, q, 2, "the variance of |x|^q"))
    mean = float(_rescale(mean, e, q, 1, "the mean of |x|^q"))
    return GeneralizedCorrelationResult(
        tau=taus, c=c, q=q, n=n, mean=mean, variance=variance, method=method
    )


# --------------------------------------------------------------------------------------------
# Cumulative absolute returns delta_q
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _compensated_cumsum(y, out, shift=0.0):
    # Neumaier summation of y - shift: on 10^7 points the running sum's own rounding would
    # otherwise leak into the short-window differences S[t + tau] - S[t]. The shift is
    # subtracted term by term, as y - shift would (y[i] - 0.0 is y[i]).
    total = 0.0
    comp = 0.0
    out[0] = 0.0
    for i in range(y.size):
        v = y[i] - shift
        t = total + v
        if abs(total) >= abs(v):
            comp += (total - t) + v
        else:
            comp += (v - t) + total
        total = t
        out[i + 1] = total + comp


#: Terms of each partial sum of :func:`_window_variances`: the windows t of one block are summed
#: on their own, then the blocks' sums are added in order.
_BLOCK = 2048

#: Independent stretches of the series summed side by side, one SIMD lane each (8 doubles of
#: a row are one cache line; :func:`_lane_pair_sums` holds them in two 4-wide vectors).
_LANES = 8


@numba.njit(cache=True)
def _lane_layout(prefix, span, rows, out):
    # out[u, i] = prefix[i * span + u]: lane i is the stretch starting at i * span, so that a
    # row holds the same window position of every lane, next to each other in memory.
    for u in range(rows):
        for i in range(_LANES):
            out[u, i] = prefix[i * span + u]


@intrinsic
def _lane_pair_sums(typingctx, flat, r0, h0, count):
    """``(a_0 .. a_7, q_0 .. q_7)``: for each lane ``i``, from 0.0 and over the rows
    ``u = 0, 1, ..., count - 1`` in order (``count`` a multiple of 4), ``a_i += w`` and
    ``q_i += w * w`` with ``w = flat[(h0 + u) * 8 + i] - flat[(r0 + u) * 8 + i]``.

    The loop of :func:`_lane_block_sums` written in LLVM IR on 4-wide vectors of doubles:
    each lane gets the same subtractions, multiplications and additions, in the same order,
    as the scalar loop (no fused multiply-add, no reassociation), so the sums are the same to
    the bit. numba leaves LLVM's SLP vectoriser off, and its loop vectoriser does not take
    the lane loop, which therefore ran scalar: 24 instead of 9 ms for a block-bootstrap
    replicate's 14 window lengths on 3 x 10^6 points (medians of 3, 2026-12-18).
    """
    sig = types.UniTuple(types.float64, 2 * _LANES)(flat, r0, h0, count)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        i64 = ir.IntType(64)
        v4 = ir.VectorType(ir.DoubleType(), 4)
        r0v, h0v, cnt = (context.cast(builder, v, t, types.int64)
                         for v, t in zip(args[1:], signature.args[1:]))
        # a of lanes 0-3 and 4-7, then q of lanes 0-3 and 4-7 (promoted to registers by LLVM).
        acc = [cgutils.alloca_once_value(builder, ir.Constant(v4, [0.0] * 4))
               for _ in range(4)]

        def load(row, half):
            ptr = builder.gep(ary.data, [builder.add(builder.mul(row, i64(_LANES)),
                                                     i64(4 * half))])
            ptr = builder.bitcast(ptr, v4.as_pointer())
            if getattr(ptr.type, "is_opaque", False):
                return builder.load(ptr, align=8, typ=v4)
            return builder.load(ptr, align=8)

        with cgutils.for_range_slice(builder, i64(0), cnt, i64(4), intp=i64) as (u, _):
            for m in range(4):
                row_r = builder.add(builder.add(r0v, u), i64(m))
                row_h = builder.add(builder.add(h0v, u), i64(m))
                for half in range(2):
                    w = builder.fsub(load(row_h, half), load(row_r, half))
                    builder.store(builder.fadd(builder.load(acc[half]), w), acc[half])
                    builder.store(builder.fadd(builder.load(acc[2 + half]), builder.fmul(w, w)),
                                  acc[2 + half])
        values = []
        for vec in acc:
            x = builder.load(vec)
            values += [builder.extract_element(x, i64(lane)) for lane in range(4)]
        return context.make_tuple(builder, signature.return_type, values)

    return sig, codegen


@numba.njit(cache=True)
def _lane_block_sums(lanes, taus, per, b1, b2):
    # Blocks 0 .. _LANES * per - 1 of _window_variances, summed as it sums them (one scalar
    # accumulator from 0.0, t in increasing order), with lane i holding blocks i * per ..
    # i * per + per - 1: the _LANES accumulators are independent, so they run side by side
    # on SIMD registers (_lane_pair_sums) with no change in the order of any sum.
    k = taus.size
    flat = lanes.reshape(lanes.size)
    for blk in range(per):
        u0 = blk * _BLOCK
        for j in range(k):
            sums = _lane_pair_sums(flat, u0, u0 + taus[j], _BLOCK)
            for i in range(_LANES):
                b1[i * per + blk, j] = sums[i]
                b2[i * per + blk, j] = sums[_LANES + i]


def _lane_blocks(n1: int, tau_max: int) -> int:
    """Blocks per lane of :func:`_window_variances` (0: the scalar loop does all).

    The lanes need ``_LANES * tau_max`` more memory than the series (each stretch reads
    ``tau_max`` past its end); they are used when a stretch is at least that long.
    """
    per = (n1 - tau_max) // _BLOCK // _LANES
    return per if per * _BLOCK >= tau_max else 0


@numba.njit(cache=True)
def _window_variances(prefix, taus, out, per, lanes):
    # Variance over all windows t = 0..n-tau of the window sums prefix[t+tau] - prefix[t],
    # divided by tau^2, for sorted taus. The sums over t go in blocks of _BLOCK windows: each
    # block's sum starts from 0.0 and the blocks' sums are added in order (partial sums keep
    # the accumulation error small on 10^7 terms). The first _LANES * per blocks are summed by
    # _lane_block_sums from ``lanes`` (its _lane_layout; any 2-D array when per = 0), the rest
    # here, one pass over t for every tau (the look-ahead prefix[t + tau] stays in cache).
    n1 = prefix.size
    k = taus.size
    common = n1 - taus[k - 1]
    s1 = np.zeros(k)
    s2 = np.zeros(k)
    b1 = np.zeros(k)
    b2 = np.zeros(k)
    if per > 0:
        c1 = np.empty((_LANES * per, k))
        c2 = np.empty((_LANES * per, k))
        _lane_block_sums(lanes, taus, per, c1, c2)
        for blk in range(_LANES * per):
            for j in range(k):
                s1[j] += c1[blk, j]
                s2[j] += c2[blk, j]
    start = _LANES * per * _BLOCK
    while start < common:
        stop = min(start + _BLOCK, common)
        b1[:] = 0.0
        b2[:] = 0.0
        for t in range(start, stop):
            p = prefix[t]
            for j in range(k):
                w = prefix[t + taus[j]] - p
                b1[j] += w
                b2[j] += w * w
        s1 += b1
        s2 += b2
        start = stop
    for j in range(k):
        tau = taus[j]
        for t in range(common, n1 - tau):
            w = prefix[t + tau] - prefix[t]
            s1[j] += w
            s2[j] += w * w
        m = n1 - tau
        mw = s1[j] / m
        out[j] = (s2[j] / m - mw * mw) / (tau * tau)


@numba.njit(cache=True)
def _join_blocks(circular, starts, block, out):
    # out = the blocks circular[s : s + block], s in starts, one after another, cut at out.size.
    n = out.size
    pos = 0
    for s in starts:
        stop = min(block, n - pos)
        for i in range(stop):  # an explicit loop: a slice assignment costs seconds to compile
            out[pos + i] = circular[s + i]
        pos += stop
        if pos == n:
            break


class _DeltaWork:
    """Scratch arrays of :func:`_delta_values`, kept between the calls of one bootstrap."""

    def __init__(self):
        self.prefix = np.empty(0)
        self.lanes = np.empty((0, _LANES))

    def get(self, name: str, shape) -> np.ndarray:
        arr = getattr(self, name)
        if arr.shape != shape:
            arr = np.empty(shape)
            setattr(self, name, arr)
        return arr


def _delta_values(y: np.ndarray, taus: np.ndarray, overwrite: bool = False, *,
                  lanes: bool = True, work: _DeltaWork | None = None) -> np.ndarray:
    """delta(tau) of the series ``y`` (already ``|r|^q``) at the validated ``taus``.

    With ``overwrite`` the demeaning is done in place (the caller reads ``y`` minus its mean
    afterwards); without, ``y`` is left alone. ``lanes=False`` sums every window in the
    scalar loop (the same numbers to the bit, slower); ``work`` keeps the scratch arrays for
    the next call.
    """
    work = _DeltaWork() if work is None else work
    n1 = y.size + 1
    prefix = work.get("prefix", (n1,))
    if overwrite:
        y -= y.mean()
        _compensated_cumsum(y, prefix, 0.0)
    else:  # demeaned term by term inside the sum: no copy of y
        _compensated_cumsum(y, prefix, float(y.mean()))
    tau_max = int(taus[-1])
    per = _lane_blocks(n1, tau_max) if lanes else 0
    layout = work.lanes
    if per > 0:
        span = per * _BLOCK
        layout = work.get("lanes", (span + tau_max, _LANES))
        _lane_layout(prefix, span, span + tau_max, layout)
    out = np.empty(taus.size)
    _window_variances(prefix, taus, out, per, layout)
    return out


@dataclass(frozen=True, eq=False)
class DeltaQResult(Result):
    """Variance ``delta_q(tau)`` of the generalised cumulative absolute returns (figure 4).

    Attributes
    ----------
    tau : ndarray of int64
        Window lengths, sorted.
    delta : ndarray of float64
        ``delta_q(tau) = <chi^2> - <chi>^2`` over all windows ``t = 0..n-tau``.
    q : float
        Exponent.
    n : int
        Length of the series.
    mean : float
        Sample mean of ``|r|^q``.
    variance : float
        Sample variance of ``|r|^q`` (``= delta_q(1)``).
    data : ndarray
        The series the result came from (a reference, not a copy), kept for the block
        bootstrap of :meth:`fit`.
    """

    tau: np.ndarray
    delta: np.ndarray
    q: float
    n: int
    mean: float
    variance: float
    data: np.ndarray = field(repr=False, compare=False)

    @property
    def iid_reference(self) -> np.ndarray:
        """``Var(|r|^q) / tau``: what ``delta_q`` is for an i.i.d. series."""
        return self.variance / self.tau

    def fit(self, tau_range=None, *, bootstrap: int = 0, block_length=None, rng=None
            ) -> PowerLawFit:
        """Fit ``delta_q(tau) ~ tau^(-beta_q)``.

        The OLS ``stderr`` ignores that ``delta_q`` at different ``tau`` are strongly dependent
        (they are computed from the same windows); it understates the uncertainty. With
        ``bootstrap > 0`` the exponent is also refitted on that many circular block-bootstrap
        replicates of ``|r|^q`` (Politis and Romano 1992: blocks of ``block_length``
        consecutive values starting at uniform positions, wrapping around the end, joined
        until ``n`` values), and ``bootstrap_stderr`` is the standard deviation of the
        replicates' exponents. The blocks keep the dependence within them but cut it between
        them, so they should be much longer than the largest fitted ``tau``: the default is
        ``max(10 * tau_max, ceil(n^(1/3)))``, capped at ``n // 20`` (a warning says when the
        cap binds). Each replicate costs about as much as the original computation.

        Parameters
        ----------
        tau_range : (float, float), optional
            Inclusive range of ``tau`` fitted; default all.
        bootstrap : int, default 0
            Number of block-bootstrap replicates (0: OLS only; otherwise at least 2).
        block_length : int, optional
            Bootstrap block length, ``1 <= block_length <= n``.
        rng : int or numpy.random.Generator
            Required when ``bootstrap > 0``.

        Returns
        -------
        PowerLawFit
        """
        base = power_law_fit(self.tau, self.delta, tau_range)
        bootstrap = _integer(bootstrap, "bootstrap")
        if bootstrap == 0:
            return base
        if bootstrap < 2:
            raise ValueError(f"bootstrap: expected 0 or at least 2 replicates, got {bootstrap}")
        if rng is None:
            raise ValueError("rng: the bootstrap needs an int seed or a numpy.random.Generator")
        gen = as_generator(rng)
        n = self.n
        taus = self.tau[base.used]
        tau_max = int(taus[-1])
        if block_length is None:
            wanted = max(10 * tau_max, math.ceil(n ** (1.0 / 3.0)))
            block = max(1, min(wanted, n // 20))
            if block < wanted:
                warnings.warn(
                    f"bootstrap block length capped at n // 20 = {block} < 10 * tau_max = "
                    f"{10 * tau_max}: the bootstrap understates the dependence at the largest "
                    "lags",
                    RuntimeWarning,
                    stacklevel=2,
                )
        else:
            block = _integer(block_length, "block_length")
            if not 1 <= block <= n:
                raise ValueError(f"block_length: expected 1 <= block_length <= n = {n}, "
                                 f"got {block}")
        y, _ = _scaled_power(self.data, self.q)  # beta is scale-free
        circular = np.concatenate((y, y[: block - 1]))
        n_blocks = -(-n // block)
        logt = np.log(taus.astype(np.float64))
        betas = np.empty(bootstrap)
        sample = np.empty(n)
        work = _DeltaWork()
        for b in range(bootstrap):
            starts = gen.integers(0, n, size=n_blocks)
            _join_blocks(circular, starts, block, sample)
            values = _delta_values(sample, taus, work=work)
            if np.any(values <= 0):
                betas[b] = math.nan
                continue
            betas[b] = -ols_line(logt, np.log(values))[0]
        good = betas[np.isfinite(betas)]
        se = float(np.std(good, ddof=1)) if good.size >= 2 else math.nan
        return replace(base, bootstrap_stderr=se, bootstrap_replicates=int(good.size),
                       block_length=int(block), bootstrap_betas=good)

    def summary(self) -> str:
        lines = [
            f"Cumulative absolute returns delta_q, q = {self.q:g}: n = {self.n}, "
            f"{self.tau.size} window lengths in [{int(self.tau[0])}, {int(self.tau[-1])}]",
            f"  mean |r|^q = {self.mean:.4g}, Var |r|^q = {self.variance:.4g}",
            "      tau      delta_q   tau*delta_q/Var",
        ]
        idx = np.unique(np.linspace(0, self.tau.size - 1, min(self.tau.size, 10)).astype(int))
        ratio = self.delta / self.iid_reference
        for i in idx:
            lines.append(f"  {int(self.tau[i]):>7d} {self.delta[i]:>12.4e} {ratio[i]:>14.4f}")
        lines.append("  (tau*delta_q/Var stays at 1 for an i.i.d. series)")
        return "\n".join(lines)

    def plot(self, ax=None, fit: PowerLawFit | None = None):
        """``delta_q(tau)`` on log-log axes with the i.i.d. line ``Var/tau`` and ``fit``."""
        ax = new_axes(ax)
        ax.loglog(self.tau, self.delta, "o", color="C0", ms=4,
                  label=rf"$\delta_{{{self.q:g}}}(\tau)$")
        ax.loglog(self.tau, self.iid_reference, ":", color="k", label=r"i.i.d.: Var$/\tau$")
        if fit is not None:
            _draw_fit(ax, fit)
        ax.set_xlabel(r"$\tau$")
        ax.set_ylabel(r"$\delta_q(\tau)$")
        ax.legend()
        return ax


def cumulative_variance(x, q=1.0, taus=None) -> DeltaQResult:
    """``delta_q(tau)``, the variance of the generalised cumulative absolute returns.

    ``chi_{t,q}(tau) = (1/tau) sum_{i=0}^{tau-1} |r_{t+i}|^q`` over all overlapping windows
    ``t = 0..n-tau`` and ``delta_q(tau) = <chi^2> - <chi>^2`` (population variance over the
    ``n - tau + 1`` windows). All window sums come from one cumulative sum of ``|r|^q`` minus its
    mean (which leaves the variance unchanged and avoids cancellation), accumulated with
    compensated summation; one pass over the sums serves every lag, and 30 lags on 10^7 points
    take under a second.

    Parameters
    ----------
    x : array_like, 1-D
        The returns (not their absolute values: the absolute value is taken here), finite,
        at least 2 points, ``|x|^q`` not constant.
    q : float, default 1
        Exponent, ``q > 0``.
    taus : array_like of int, optional
        Window lengths, each ``1 <= tau < n``; sorted and de-duplicated. Default
        :func:`log_spaced_taus` ``(n)``: about 30 log-spaced integers from 1 to
        ``min(10^4, n // 10)``.

    Returns
    -------
    DeltaQResult

    Raises
    ------
    ValueError
        Empty, non-finite or constant input, ``q <= 0``, a window length out of range.
    """
    x = real_series(x)
    n = x.size
    q = _exponent(q)
    taus = log_spaced_taus(n) if taus is None else _taus(taus, n)
    y, e = _scaled_power(x, q)  # a new array: demeaned in place below
    _require_variation(y, "|x|^q")
    mean = float(y.mean())
    delta = _delta_values(y, taus, overwrite=True)
    variance = float(y @ y) / n  # y now holds |x|^q minus its mean
    # |x|^q = 2**(q e) y: undo the scaling of _scaled_power.
    delta = _rescale(delta, e, q, 2, "delta_q(tau)")
    variance = float(_rescale(variance, e, q, 2, "the variance of |x|^q"))
    mean = float(_rescale(mean, e, q, 1, "the mean of |x|^q"))
    return DeltaQResult(tau=taus, delta=delta, q=q, n=n, mean=mean, variance=variance, data=x)
