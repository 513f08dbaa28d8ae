r"""The stylized facts of a return series, in one table (paper, introduction and section 2.5).

The paper reads its critical-point run (``docs/model.md``, "Critical point"; figures 2-4)
against the stylized facts of financial returns: returns are uncorrelated, their distribution
is fat-tailed (tail index between 2 and 4), volatility is clustered, and sums of returns over
longer horizons look more Gaussian. :func:`stylized_facts` measures each of these:

- moments: mean, standard deviation, skewness, excess kurtosis
  :math:`\kappa = \langle (r-\bar r)^4 \rangle / \langle (r-\bar r)^2 \rangle^2 - 3`;
- tail index of the upper and of the lower tail, by the Hill estimator
  (:func:`analysis.tails.tail_index`; paper, appendix C);
- autocorrelation of :math:`r` at a few lags against the band :math:`\pm 1.96/\sqrt n`;
- autocorrelation of :math:`|r|` (volatility, figure 3) and the shape of its decay: an
  exponential :math:`\rho_{|r|}(\tau) \approx A e^{-\lambda\tau}` and a power law
  :math:`\rho_{|r|}(\tau) \approx B \tau^{-\beta}` are both fitted by least squares on
  :math:`\log\rho` and the one with the smaller residual sum of squares is named;
- :math:`\beta_1` from the variance of the cumulative absolute returns,
  :math:`\delta_1(\tau) \sim \tau^{-\beta_1}` (figure 4;
  :func:`analysis.correlations.cumulative_variance`);
- aggregational Gaussianity: the excess kurtosis of sums of :math:`h` consecutive returns over
  non-overlapping blocks, :math:`R_j^{(h)} = \sum_{i=0}^{h-1} r_{jh+i}`, at a few horizons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from .common import (
    as_generator,
    integer_array,
    ols_line,
    power_of_two_scale,
    real_series,
)
from .correlations import autocorrelation, cumulative_variance, power_law_fit
from .results import Result, new_axes

__all__ = ["StylizedFacts", "stylized_facts"]

#: Shortest series accepted: below it the tail, decay and beta_1 fits have too few points.
_MIN_LENGTH = 100
#: Fewest non-overlapping blocks an aggregated-kurtosis horizon may leave.
_MIN_BLOCKS = 10
#: Number of consecutive volatility-ACF lags, from lag 1, that must lie above the band for
#: "volatility clustering" (for an independent series each does so with probability 0.025).
_CLUSTER_LAGS = 3


def _lag_tuple(values, n: int, name: str) -> np.ndarray:
    arr = np.unique(integer_array(name, values, 1))
    if arr[-1] >= n:
        raise ValueError(
            f"{name}: lag {int(arr[-1])} is past the sample (need lag < n = {n}); give shorter "
            f"{name} or a longer series r"
        )
    return arr


class _Renamed:
    """Context manager: an error of a helper, which names its own argument ("x", "k"), is
    re-raised naming the argument of :func:`stylized_facts` it came from."""

    def __init__(self, **names):
        self.names = names

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is ValueError:
            text = str(exc)
            for old, new in self.names.items():
                if text.startswith(old + ": "):
                    raise ValueError(new + text[len(old):]) from None
        return False


def _unscaled(value: float, e: int, what: str) -> float:
    try:
        return math.ldexp(value, e)
    except OverflowError:
        raise ValueError(f"r: its {what} exceeds the float64 range; rescale r") from None


def _horizons(values, n: int) -> np.ndarray:
    arr = np.unique(integer_array("horizons", values, 1))
    if n // int(arr[-1]) < _MIN_BLOCKS:
        raise ValueError(
            f"horizons: horizon {int(arr[-1])} leaves {n // int(arr[-1])} blocks of n = {n} "
            f"returns; need at least {_MIN_BLOCKS} (r needs {_MIN_BLOCKS * int(arr[-1])} "
            f"returns for it), so give horizons up to {n // _MIN_BLOCKS} or a longer series r"
        )
    return arr


@dataclass(frozen=True, eq=False)
class StylizedFacts(Result):
    """The stylized facts of one return series (see the module docstring).

    Attributes
    ----------
    n : int
        Number of returns.
    mean, std : float
        Sample mean and standard deviation (``ddof=1``).
    skewness, excess_kurtosis : float
        Sample skewness and excess kurtosis (moment estimators, no small-sample correction).
    skewness_se, kurtosis_se : float
        Their standard errors for Gaussian i.i.d. data, ``sqrt(6/n)`` and ``sqrt(24/n)``: a
        yardstick, not the uncertainty of a heavy-tailed sample's estimate.
    tail_upper, tail_lower : float
        Hill tail index of the upper (``r > 0``) and lower (``-r > 0``) tail.
    tail_upper_stderr, tail_lower_stderr : float
        Their asymptotic standard errors ``alpha / sqrt(k)``.
    tail_upper_bootstrap_stderr, tail_lower_bootstrap_stderr : float
        Bootstrap standard errors (NaN without ``rng``).
    tail_upper_k, tail_lower_k : int
        Order statistics used.
    tail_method : str
        How ``k`` was chosen (``"double_bootstrap"`` or ``"fixed"``).
    lags : ndarray of int64
        Lags of the return autocorrelation.
    acf : ndarray
        Autocorrelation of ``r`` at ``lags``.
    band : float
        ``1.96 / sqrt(n)``.
    acf_inside_band : ndarray of bool
        ``|acf| <= band`` at each lag (returns uncorrelated there).
    vol_lags : ndarray of int64
        Lags of the volatility autocorrelation reported.
    vol_acf : ndarray
        Autocorrelation of ``|r|`` at ``vol_lags``.
    vol_above_band : ndarray of bool
        ``vol_acf > band``.
    vol_acf_curve : ndarray
        Autocorrelation of ``|r|`` at every lag ``0 .. max(vol_lags, 3)`` (what the fits use).
    volatility_clustering : bool
        The volatility ACF is above the band at each of the lags ``1, 2, 3``.
    vol_fit_max_lag : int
        The decay fits use lags ``1 .. vol_fit_max_lag``: the lags before the volatility ACF
        first falls to or below the band, up to ``max(vol_lags)`` (a contiguous range, so that
        noise above the band at large lags does not select points).
    vol_exp_rate, vol_exp_rate_stderr, vol_exp_prefactor, vol_exp_rss : float
        Exponential fit ``A exp(-rate tau)``: rate, its OLS standard error, ``A``, residual
        sum of squares of ``log acf``. NaN with fewer than 3 lags.
    vol_power_beta, vol_power_beta_stderr, vol_power_prefactor, vol_power_rss : float
        Power-law fit ``B tau^(-beta)``, the same way.
    vol_decay : str
        ``"exponential"``, ``"power law"`` (smaller residual sum of squares on the same lags)
        or ``"undetermined"`` (fewer than 3 lags to fit).
    beta_1, beta_1_stderr : float
        Exponent of ``delta_1(tau) ~ tau^(-beta_1)`` and its OLS standard error (which ignores
        the dependence between the ``delta_1`` at different ``tau``).
    beta_1_bootstrap_stderr : float
        Block-bootstrap standard error (NaN unless ``beta_bootstrap`` was asked for).
    beta_1_tau_range : tuple of int
        The ``tau`` range fitted.
    horizons : ndarray of int64
        Aggregation horizons ``h``.
    aggregated_kurtosis : ndarray
        Excess kurtosis of the sums of ``h`` returns over non-overlapping blocks.
    aggregated_blocks : ndarray of int64
        Number of blocks, ``n // h``.
    """

    n: int
    mean: float
    std: float
    skewness: float
    excess_kurtosis: float
    skewness_se: float
    kurtosis_se: float
    tail_upper: float
    tail_upper_stderr: float
    tail_upper_bootstrap_stderr: float
    tail_upper_k: int
    tail_lower: float
    tail_lower_stderr: float
    tail_lower_bootstrap_stderr: float
    tail_lower_k: int
    tail_method: str
    lags: np.ndarray
    acf: np.ndarray
    band: float
    acf_inside_band: np.ndarray
    vol_lags: np.ndarray
    vol_acf: np.ndarray
    vol_above_band: np.ndarray
    vol_acf_curve: np.ndarray
    volatility_clustering: bool
    vol_fit_max_lag: int
    vol_exp_rate: float
    vol_exp_rate_stderr: float
    vol_exp_prefactor: float
    vol_exp_rss: float
    vol_power_beta: float
    vol_power_beta_stderr: float
    vol_power_prefactor: float
    vol_power_rss: float
    vol_decay: str
    beta_1: float
    beta_1_stderr: float
    beta_1_bootstrap_stderr: float
    beta_1_tau_range: tuple
    horizons: np.ndarray
    aggregated_kurtosis: np.ndarray
    aggregated_blocks: np.ndarray

    @property
    def aggregated_kurtosis_se(self) -> np.ndarray:
        """Gaussian-reference standard errors ``sqrt(24 / blocks)`` of the aggregated kurtosis."""
        return np.sqrt(24.0 / self.aggregated_blocks)

    def summary(self) -> str:
        def pm(v, se):
            return f"{v:.4g} +- {se:.2g}" if math.isfinite(se) else f"{v:.4g}"

        def boot(se):
            return f" (bootstrap +- {se:.2g})" if math.isfinite(se) else ""

        lines = [
            f"Stylized facts of n = {self.n} returns",
            f"  mean             {self.mean:+.4g}",
            f"  std              {self.std:.4g}",
            f"  skewness         {self.skewness:+.4f}   (Gaussian i.i.d.: 0 +- "
            f"{self.skewness_se:.2g})",
            f"  excess kurtosis  {self.excess_kurtosis:+.4f}   (Gaussian i.i.d.: 0 +- "
            f"{self.kurtosis_se:.2g})",
            f"  tail index upper {pm(self.tail_upper, self.tail_upper_stderr)}"
            f"{boot(self.tail_upper_bootstrap_stderr)}, k = {self.tail_upper_k}",
            f"  tail index lower {pm(self.tail_lower, self.tail_lower_stderr)}"
            f"{boot(self.tail_lower_bootstrap_stderr)}, k = {self.tail_lower_k} "
            f"(k by {self.tail_method})",
            f"  autocorrelation, 95% band +-{self.band:.3g}:",
            "      lag     acf(r)  in band",
        ]
        for k, a, inside in zip(self.lags, self.acf, self.acf_inside_band):
            lines.append(f"    {int(k):>5d} {a:>+10.5f}  {'yes' if inside else 'NO'}")
        lines.append("      lag   acf(|r|)  above band")
        for k, a, above in zip(self.vol_lags, self.vol_acf, self.vol_above_band):
            lines.append(f"    {int(k):>5d} {a:>+10.5f}  {'yes' if above else 'no'}")
        lines.append(f"  volatility clustering: {'yes' if self.volatility_clustering else 'no'}")
        if self.vol_decay == "undetermined":
            lines.append(f"  volatility ACF decay: undetermined (above the band for "
                         f"{self.vol_fit_max_lag} lags, need 3)")
        else:
            lines += [
                f"  volatility ACF decay on lags 1..{self.vol_fit_max_lag}: {self.vol_decay} "
                "fits better",
                f"    exponential  rate = {pm(self.vol_exp_rate, self.vol_exp_rate_stderr)}"
                f"   RSS = {self.vol_exp_rss:.3g}",
                f"    power law    beta = {pm(self.vol_power_beta, self.vol_power_beta_stderr)}"
                f"   RSS = {self.vol_power_rss:.3g}",
            ]
        lo, hi = self.beta_1_tau_range
        lines += [
            f"  beta_1 (delta_1 ~ tau^-beta_1, tau in [{lo}, {hi}]): "
            f"{pm(self.beta_1, self.beta_1_stderr)} (OLS){boot(self.beta_1_bootstrap_stderr)}",
            "  aggregational Gaussianity:",
            "        h   blocks  excess kurtosis",
        ]
        for h, m, kappa, se in zip(self.horizons, self.aggregated_blocks,
                                   self.aggregated_kurtosis, self.aggregated_kurtosis_se):
            lines.append(f"    {int(h):>5d} {int(m):>8d}  {kappa:>+9.4f} (Gaussian +- {se:.2g})")
        return "\n".join(lines)

    def plot(self, ax=None):
        """The volatility autocorrelation on a log y axis, with the band and both decay fits."""
        ax = new_axes(ax)
        lags = np.arange(self.vol_acf_curve.size)
        keep = (lags > 0) & (self.vol_acf_curve > 0)
        ax.plot(lags[keep], self.vol_acf_curve[keep], "o", ms=3, color="C0",
                label="acf of |r|")
        ax.axhline(self.band, color="C7", ls="--", lw=1, label="95% band")
        if self.vol_decay != "undetermined":
            grid = np.linspace(1.0, float(self.vol_fit_max_lag), 200)
            ax.plot(grid, self.vol_exp_prefactor * np.exp(-self.vol_exp_rate * grid), "-",
                    color="C3", label=rf"exponential, rate {self.vol_exp_rate:.3g}")
            ax.plot(grid, self.vol_power_prefactor * grid ** (-self.vol_power_beta), "--",
                    color="C2", label=rf"power law, $\beta$ = {self.vol_power_beta:.3g}")
            ax.axvspan(1.0, float(self.vol_fit_max_lag), color="C3", alpha=0.06)
        ax.set_yscale("log")
        ax.set_xlabel("lag")
        ax.set_ylabel("autocorrelation of |r|")
        ax.set_title(f"Volatility autocorrelation (decay: {self.vol_decay})")
        ax.legend()
        return ax


def stylized_facts(r, lags=(1, 2, 5, 10), vol_lags=(1, 2, 5, 10, 20, 50, 100),
                   horizons=(1, 10, 100), rng=None, tail_k=None, *, beta_bootstrap: int = 0
                   ) -> StylizedFacts:
    """Measure the stylized facts of a return series (see the module docstring).

    Parameters
    ----------
    r : array_like, 1-D
        Returns, real and finite, not constant, at least 100 of them (and at least 10 times
        the largest horizon: 1000 for the default horizons).
    lags : sequence of int
        Lags of the return autocorrelation, each ``1 <= lag < n``.
    vol_lags : sequence of int
        Lags of the volatility autocorrelation reported; its decay is fitted on lags
        ``1 .. max(vol_lags)`` (see :attr:`StylizedFacts.vol_fit_max_lag`).
    horizons : sequence of int
        Aggregation horizons ``h >= 1``, each leaving at least 10 blocks.
    rng : int or numpy.random.Generator, optional
        For the tail indices' double bootstrap (required unless ``tail_k`` is given) and their
        bootstrap standard errors, and for the block bootstrap of ``beta_1``.
    tail_k : int, optional
        Number of order statistics for both tail indices; default chosen by the double
        bootstrap of :func:`analysis.tails.tail_index`.
    beta_bootstrap : int, default 0
        Block-bootstrap replicates for the standard error of ``beta_1`` (see
        :meth:`analysis.correlations.DeltaQResult.fit`); each costs about one
        :func:`~analysis.correlations.cumulative_variance`.

    Returns
    -------
    StylizedFacts

    Raises
    ------
    ValueError
        Empty, short, non-finite or constant series; a lag or horizon out of range; a tail
        index that cannot be estimated (see :func:`analysis.tails.tail_index`).
    """
    from .tails import tail_index

    r = real_series(r, "r", min_size=1)
    n = r.size
    if n < _MIN_LENGTH:
        raise ValueError(
            f"r: need at least {_MIN_LENGTH} returns, got {n} (the tail, decay and beta_1 fits "
            "have too few points below that)"
        )
    if r.min() == r.max():
        raise ValueError(f"r: the series is constant (every value is {r[0]!r})")
    given = {"lags": lags, "vol_lags": vol_lags, "horizons": horizons}
    need = {
        "lags": int(np.max(integer_array("lags", lags, 1))) + 1,
        "vol_lags": int(np.max(integer_array("vol_lags", vol_lags, 1))) + 1,
        "horizons": _MIN_BLOCKS * int(np.max(integer_array("horizons", horizons, 1))),
    }
    name = max(need, key=need.get)
    if n < need[name]:
        raise ValueError(
            f"r: need at least {need[name]} returns for {name}={given[name]!r} "
            + ("(10 blocks of the longest horizon)" if name == "horizons" else
               "(each lag < n)")
            + f", got {n}; give a longer series or smaller {name}"
        )
    lags = _lag_tuple(lags, n, "lags")
    vol_lags = _lag_tuple(vol_lags, n, "vol_lags")
    horizons = _horizons(horizons, n)
    gen = None if rng is None else as_generator(rng)
    # Every statistic but the mean and the standard deviation is scale-free: a series near
    # the float64 limits is measured divided by a power of two (exactly), and those two are
    # multiplied back.
    e = power_of_two_scale(r, 2.0**200)
    if e:
        r = np.ldexp(r, -e)

    with _Renamed(x="r", k="tail_k"):
        upper = tail_index(r, tail="upper", k=tail_k, rng=gen)
        lower = tail_index(r, tail="lower", k=tail_k, rng=gen)
    with _Renamed(x="r"):
        acf_r = autocorrelation(r, int(lags[-1]))
        acf_abs = autocorrelation(r, max(int(vol_lags[-1]), _CLUSTER_LAGS), absolute=True)
    band = acf_r.band
    curve = acf_abs.acf

    below = np.flatnonzero(curve[1:] <= band)
    fit_max = min(int(below[0]) if below.size else curve.size - 1, int(vol_lags[-1]))
    clustering = bool(np.all(curve[1 : _CLUSTER_LAGS + 1] > band))

    nan = math.nan
    exp_rate = exp_se = exp_pref = exp_rss = nan
    pow_beta = pow_se = pow_pref = pow_rss = nan
    decay = "undetermined"
    if fit_max >= 3:
        tau = np.arange(1, fit_max + 1, dtype=np.float64)
        logacf = np.log(curve[1 : fit_max + 1])
        slope, intercept, se, _, _, exp_rss = ols_line(tau, logacf)
        exp_rate, exp_se, exp_pref = -slope, se, math.exp(intercept)
        power = power_law_fit(tau, curve[1 : fit_max + 1])
        pow_beta, pow_se, pow_pref = power.beta, power.stderr, power.prefactor
        resid = logacf - (power.intercept - power.beta * np.log(tau))
        pow_rss = float(resid @ resid)
        decay = "exponential" if exp_rss < pow_rss else "power law"

    with _Renamed(x="r"):
        dq = cumulative_variance(r, q=1.0)
    if beta_bootstrap:
        if gen is None:
            raise ValueError("rng: beta_bootstrap needs an int seed or a numpy.random.Generator")
        beta_fit = dq.fit(bootstrap=beta_bootstrap, rng=gen)
    else:
        beta_fit = dq.fit()

    kurt = np.empty(horizons.size)
    blocks = n // horizons
    for i, h in enumerate(horizons):
        sums = r[: blocks[i] * h].reshape(blocks[i], h).sum(axis=1)
        kurt[i] = stats.kurtosis(sums, fisher=True, bias=True)

    return StylizedFacts(
        n=n,
        mean=_unscaled(float(r.mean()), e, "mean"),
        std=_unscaled(float(r.std(ddof=1)), e, "standard deviation"),
        skewness=float(stats.skew(r, bias=True)),
        excess_kurtosis=float(stats.kurtosis(r, fisher=True, bias=True)),
        skewness_se=math.sqrt(6.0 / n),
        kurtosis_se=math.sqrt(24.0 / n),
        tail_upper=float(upper.alpha),
        tail_upper_stderr=float(upper.stderr),
        tail_upper_bootstrap_stderr=float(upper.bootstrap_stderr),
        tail_upper_k=int(upper.k),
        tail_lower=float(lower.alpha),
        tail_lower_stderr=float(lower.stderr),
        tail_lower_bootstrap_stderr=float(lower.bootstrap_stderr),
        tail_lower_k=int(lower.k),
        tail_method=str(upper.method),
        lags=lags,
        acf=acf_r.acf[lags],
        band=float(band),
        acf_inside_band=np.abs(acf_r.acf[lags]) <= band,
        vol_lags=vol_lags,
        vol_acf=curve[vol_lags],
        vol_above_band=curve[vol_lags] > band,
        vol_acf_curve=curve,
        volatility_clustering=clustering,
        vol_fit_max_lag=fit_max,
        vol_exp_rate=float(exp_rate),
        vol_exp_rate_stderr=float(exp_se),
        vol_exp_prefactor=float(exp_pref),
        vol_exp_rss=float(exp_rss),
        vol_power_beta=float(pow_beta),
        vol_power_beta_stderr=float(pow_se),
        vol_power_prefactor=float(pow_pref),
        vol_power_rss=float(pow_rss),
        vol_decay=decay,
        beta_1=float(beta_fit.beta),
        beta_1_stderr=float(beta_fit.stderr),
        beta_1_bootstrap_stderr=float(beta_fit.bootstrap_stderr),
        beta_1_tau_range=tuple(int(v) for v in beta_fit.tau_range),
        horizons=horizons,
        aggregated_kurtosis=kurt,
        aggregated_blocks=blocks.astype(np.int64),
    )
