r"""Uncertainty for dependent data: between-run errors, HAC errors, short-memory predictions.

The paper's verdicts are read from long, strongly dependent series (volatility clustering near
the critical point). A band of :math:`\pm 1.96/\sqrt{n}` assumes independent data and is far
too narrow there. This module gives the three honest alternatives the report uses:

- :func:`mean_and_stderr`: the mean over independent runs with its standard error (the spread
  between runs, ``ddof = 1``), the direct measure of reproducibility;
- :func:`hac_stderr`: the Newey--West (Bartlett kernel) standard error of the mean of one
  dependent series, and :func:`lag1_autocorrelation` with that error, for a single run;
- :func:`short_memory_beta`: what the exponent :math:`\beta_1` of
  :math:`\delta_1(\tau) \sim \tau^{-\beta_1}` would be, on a given window of :math:`\tau`, for a
  series whose autocorrelation decays exponentially (short memory). Far beyond the
  correlation time it tends to 1, but on a finite window it is below 1; a measured
  :math:`\beta_1` is compared with this, not only with 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .common import check_integer, ols_line, real_series
from .results import Result

__all__ = [
    "MeanResult",
    "mean_and_stderr",
    "hac_stderr",
    "lag1_autocorrelation",
    "short_memory_beta",
]


@dataclass(frozen=True, eq=False)
class MeanResult(Result):
    """A mean over independent runs.

    Attributes
    ----------
    mean : float
        NaN when no finite value was given.
    stderr : float
        ``std(ddof=1) / sqrt(n)``; NaN with fewer than two values.
    n : int
        Finite values used (non-finite and None are left out and counted in ``n_missing``).
    n_missing : int
    values : ndarray
        The values used.
    """

    mean: float
    stderr: float
    n: int
    n_missing: int
    values: np.ndarray

    def summary(self) -> str:
        se = f" +- {self.stderr:.3g}" if math.isfinite(self.stderr) else ""
        return f"{self.mean:.6g}{se} (mean over {self.n} runs, standard error between runs)"


def mean_and_stderr(values) -> MeanResult:
    """Mean of the finite entries of ``values`` and its between-run standard error."""
    raw = list(values)
    kept = [float(v) for v in raw if v is not None and math.isfinite(float(v))]
    v = np.asarray(kept, dtype=float)
    if v.size == 0:
        mean, se = math.nan, math.nan
    else:
        mean = float(v.mean())
        se = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size >= 2 else math.nan
    return MeanResult(mean=mean, stderr=se, n=int(v.size), n_missing=len(raw) - int(v.size),
                      values=v)


def _bandwidth(n: int) -> int:
    # Newey and West (1994)'s rule of thumb for the Bartlett kernel.
    return max(1, int(math.floor(4.0 * (n / 100.0) ** (2.0 / 9.0))))


def hac_stderr(x, bandwidth: int | None = None) -> float:
    """Newey--West standard error of the mean of the dependent series ``x``.

    ``sqrt(S / n)`` with the long-run variance
    ``S = gamma_0 + 2 sum_{j=1}^{L} (1 - j / (L + 1)) gamma_j`` (Bartlett weights keep it
    non-negative). Default ``L = floor(4 (n / 100)^(2/9))``.
    """
    x = real_series(x, "x", min_size=3)
    n = x.size
    lags = _bandwidth(n) if bandwidth is None else check_integer("bandwidth", bandwidth, 0, n - 1)
    d = x - x.mean()
    gamma = [float(d @ d) / n]
    for j in range(1, lags + 1):
        gamma.append(float(d[j:] @ d[:-j]) / n)
    weights = 1.0 - np.arange(1, lags + 1) / (lags + 1.0)
    s = gamma[0] + 2.0 * float(np.dot(weights, gamma[1:]))
    return math.sqrt(max(s, 0.0) / n)


def lag1_autocorrelation(r, bandwidth: int | None = None) -> tuple[float, float]:
    """Lag-1 autocorrelation of ``r`` and its HAC standard error.

    ``rho_1 = sum d_t d_{t-1} / sum d_t^2``; its error is that of the mean of
    ``z_t = d_t d_{t-1}`` (by :func:`hac_stderr`) over the variance, which stays valid when
    ``|r|`` is clustered (the i.i.d. error ``1/sqrt(n)`` does not).
    """
    r = real_series(r, "r", min_size=4)
    d = r - r.mean()
    scale = float(np.max(np.abs(d)))
    if scale == 0:
        raise ValueError("r: the series is constant")
    d = d / scale  # products of huge values must not overflow
    var = float(d @ d) / d.size
    z = d[1:] * d[:-1]
    return float(z.sum() / (d @ d)), hac_stderr(z, bandwidth) / var


def short_memory_beta(tau, rate: float, prefactor: float, tau_range) -> float:
    r"""The slope :math:`\beta` of :math:`\log\delta_1` on :math:`\log\tau` under short memory.

    For a stationary series with autocorrelation :math:`\rho(k) = A e^{-\kappa k}` (``A`` the
    ``prefactor``, :math:`\kappa` the ``rate``), the variance of the mean of :math:`\tau`
    consecutive values is
    :math:`\delta(\tau) \propto \frac{1}{\tau}\bigl[1 + 2\sum_{k=1}^{\tau-1}(1 - k/\tau)\rho(k)\bigr]`.
    This fits :math:`\log\delta` on :math:`\log\tau` by least squares over the ``tau`` inside
    ``tau_range`` (the same points a measured fit uses) and returns minus the slope.
    """
    tau = np.asarray(tau, dtype=np.int64)
    lo, hi = tau_range
    used = tau[(tau >= lo) & (tau <= hi)]
    if used.size < 2:
        raise ValueError(f"tau_range: fewer than two tau inside {tau_range!r}")
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(prefactor)):
        raise ValueError(f"rate, prefactor: expected a finite rate > 0, got {rate!r}, "
                         f"{prefactor!r}")
    k = np.arange(1, int(used.max()), dtype=np.float64)
    rho = prefactor * np.exp(-rate * k)
    s0 = np.concatenate([[0.0], np.cumsum(rho)])
    s1 = np.concatenate([[0.0], np.cumsum(k * rho)])
    t = used.astype(np.float64)
    m = used - 1
    delta = (1.0 + 2.0 * (s0[m] - s1[m] / t)) / t
    slope = ols_line(np.log(t), np.log(delta))[0]
    return float(-slope)
