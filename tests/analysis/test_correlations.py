"""Tests of analysis.correlations: ACF, C_q, delta_q and the power-law fit.

Reference values: statsmodels' acf (the normalisation the module promises), direct np.mean
computations of the definitions, and analytic cases (an i.i.d. series has
delta_q(tau) = Var(|r|^q) / tau; the |x| of a Gaussian AR(1) has a known correlation).
"""

import json
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.signal import fftconvolve, lfilter  # noqa: E402
from scipy.special import gammaln  # noqa: E402

# statsmodels is in the test extra: a missing install must fail, not skip the whole file.
from statsmodels.tsa import stattools  # noqa: E402

import analysis.correlations as corr  # noqa: E402
from analysis.correlations import (  # noqa: E402
    AcfResult,
    DeltaQResult,
    GeneralizedCorrelationResult,
    PowerLawFit,
    autocorrelation,
    cumulative_variance,
    generalized_correlation,
    log_spaced_taus,
    power_law_fit,
)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# --------------------------------------------------------------------------------------------
# Series used throughout
# --------------------------------------------------------------------------------------------


def white_noise(n, seed):
    return np.random.default_rng(seed).standard_normal(n)


def ar1(n, phi, seed, burn=1000):
    e = np.random.default_rng(seed).standard_normal(n + burn)
    return lfilter([1.0], [1.0, -phi], e)[burn:]


def student_t(n, seed, df=3):
    return np.random.default_rng(seed).standard_t(df, n)


def long_memory_volatility(n, d, seed, var_h=0.5, burn=20000):
    """Long-memory stochastic volatility: r = exp(h/2) eps, h fractionally integrated I(d).

    The ACF of |r| decays as tau^(2d-1), so delta_1(tau) ~ tau^-(1-2d): beta_1 = 1 - 2d < 1.
    """
    g = np.random.default_rng(seed)
    m = n + burn
    k = np.arange(m)
    psi = np.exp(gammaln(k + d) - gammaln(k + 1) - gammaln(d))  # MA weights of (1-B)^-d
    h = fftconvolve(g.standard_normal(m), psi)[:m][burn:]
    h *= math.sqrt(var_h) / h.std()
    return np.exp(h / 2) * g.standard_normal(n)


SERIES = {
    "white noise": lambda n: white_noise(n, 1),
    "AR(1)": lambda n: ar1(n, 0.7, 2),
    "Student t(3)": lambda n: student_t(n, 3),
}


def direct_c_q(x, q, tau):
    y = np.abs(x) ** q
    head, tail = y[: y.size - tau], y[tau:]
    return np.mean(head * tail) - np.mean(head) * np.mean(tail)


def direct_delta_q(x, q, tau):
    y = np.abs(x) ** q
    chi = np.array([y[t : t + tau].mean() for t in range(y.size - tau + 1)])
    return np.var(chi)  # two-pass, so the reference itself loses nothing to cancellation


# --------------------------------------------------------------------------------------------
# autocorrelation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SERIES)
@pytest.mark.parametrize("n, nlags", [(300, 299), (300, 20), (40_000, 40), (40_000, 1500)])
def test_acf_matches_statsmodels(name, n, nlags):
    # n = 40000 with few lags goes through the blocked transform, the others through one FFT.
    x = SERIES[name](n)
    ours = autocorrelation(x, nlags)
    ref = stattools.acf(x, nlags=nlags, fft=True, adjusted=False)
    np.testing.assert_allclose(ours.acf, ref, rtol=0, atol=1e-10)
    vol = autocorrelation(x, nlags, absolute=True)
    ref_vol = stattools.acf(np.abs(x), nlags=nlags, fft=True, adjusted=False)
    np.testing.assert_allclose(vol.acf, ref_vol, rtol=0, atol=1e-10)


def test_acf_of_power_matches_statsmodels():
    x = student_t(5000, 4)
    for q in (0.5, 2.0, 3.0):
        ours = autocorrelation(x, 50, q=q)
        ref = stattools.acf(np.abs(x) ** q, nlags=50, fft=True, adjusted=False)
        np.testing.assert_allclose(ours.acf, ref, rtol=0, atol=1e-10)
        assert ours.absolute and ours.q == q


def test_acf_fields_and_default_lags():
    x = white_noise(1000, 5)
    res = autocorrelation(x)
    assert isinstance(res, AcfResult)
    ref = stattools.acf(x, fft=True)  # statsmodels' default lag count
    assert res.lags.size == ref.size
    np.testing.assert_array_equal(res.lags, np.arange(ref.size))
    assert res.acf[0] == pytest.approx(1.0, abs=1e-15)
    assert res.band == pytest.approx(1.959963984540054 / math.sqrt(1000))
    assert res.n == 1000 and not res.absolute and res.q is None
    assert autocorrelation(x, 5, absolute=True).q == 1.0
    np.testing.assert_array_equal(res.inside_band, np.abs(res.acf) <= res.band)


def test_acf_of_ar1_is_phi_to_the_lag():
    # Known truth: rho(k) = phi^k, within a few of Bartlett's standard errors.
    phi, n = 0.6, 100_000
    res = autocorrelation(ar1(n, phi, 6), 5)
    k = np.arange(6)
    # Bartlett's variance of the lag-k sample autocorrelation of an AR(1).
    var = (1 + phi**2) * (1 - phi ** (2 * k)) / (1 - phi**2) - 2 * k * phi ** (2 * k)
    bartlett = np.sqrt(var / n)
    assert np.all(np.abs(res.acf - phi**k) <= 5 * bartlett + 1e-12)


def test_acf_plot_and_summary():
    res = autocorrelation(ar1(2000, 0.5, 7), 30, absolute=True)
    ax = res.plot()
    assert ax.get_yscale() == "linear" and len(ax.collections) >= 1
    ax = res.plot(log="xy")
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    text = res.summary()
    assert "|x|" in text and "lags outside the band" in text and str(res) == text
    with pytest.raises(ValueError, match="log"):
        res.plot(log="x")


# --------------------------------------------------------------------------------------------
# generalized_correlation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["fft", "direct"])
@pytest.mark.parametrize("q", [0.5, 1.0, 2.0])
def test_c_q_matches_definition(method, q):
    x = student_t(400, 8)
    taus = [1, 2, 3, 7, 50, 200, 398, 399]
    res = generalized_correlation(x, q, taus, method=method)
    ref = np.array([direct_c_q(x, q, t) for t in taus])
    var = np.var(np.abs(x) ** q)
    np.testing.assert_allclose(res.c, ref, rtol=1e-10, atol=1e-12 * var)
    np.testing.assert_array_equal(res.tau, taus)
    assert res.method == method
    assert res.variance == pytest.approx(var, rel=1e-12)


def test_c_q_blocked_fft_matches_direct():
    # 30000 points with lags up to 40 take the blocked (overlap-add) transform.
    x = student_t(30_000, 9)
    taus = np.arange(1, 41)
    fft = generalized_correlation(x, 1.5, taus, method="fft")
    direct = generalized_correlation(x, 1.5, taus, method="direct")
    np.testing.assert_allclose(fft.c, direct.c, rtol=1e-9, atol=1e-12 * fft.variance)
    assert generalized_correlation(x, 1.5, taus).method == "fft"  # auto, > 16 lags
    assert generalized_correlation(x, 1.5, taus[:5]).method == "direct"


def _abs_gaussian_corr(rho):
    """Corr(|X|, |Y|) for a standard bivariate normal pair with correlation rho."""
    rho = np.asarray(rho, dtype=float)
    cov = (2 / np.pi) * (rho * np.arcsin(rho) + np.sqrt(1 - rho**2) - 1)
    return cov / (1 - 2 / np.pi)


def test_c_q_of_abs_ar1_is_positive_decaying_and_matches_theory():
    phi, n = 0.9, 100_000
    x = ar1(n, phi, 10)
    taus = np.arange(1, 11)
    res = generalized_correlation(x, 1.0, taus)
    assert np.all(res.c > 0)
    assert np.all(np.diff(res.c) < 0)
    theory = _abs_gaussian_corr(phi**taus)
    # Conservative Bartlett-type standard error of a sample autocorrelation.
    rho_all = _abs_gaussian_corr(phi ** np.arange(1, 200))
    se = math.sqrt((1 + 2 * np.sum(rho_all**2)) / n)
    assert np.all(np.abs(res.normalized - theory) < 5 * se)


def test_c_q_fit_drops_non_positive_points():
    x = white_noise(5000, 11)
    res = generalized_correlation(x, 1.0, np.arange(1, 60))
    negative = int((res.c <= 0).sum())
    assert 0 < negative < res.tau.size - 3  # white noise: about half are negative
    fit = res.fit()
    assert fit.n_dropped == negative
    assert fit.n_points == res.tau.size - negative
    assert np.all(fit.y[fit.used] > 0)


def test_c_q_default_taus_plot_summary():
    x = ar1(20_000, 0.8, 12)
    res = generalized_correlation(np.abs(x))
    assert isinstance(res, GeneralizedCorrelationResult)
    np.testing.assert_array_equal(res.tau, log_spaced_taus(x.size))
    fit = res.fit(tau_range=(1, 30))
    ax = res.plot(fit=fit)
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert "Generalised correlation" in res.summary()


# --------------------------------------------------------------------------------------------
# cumulative_variance
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("q", [0.5, 1.0, 2.0])
def test_delta_q_matches_definition(q):
    x = student_t(300, 13)
    taus = [1, 2, 5, 17, 100, 298, 299]
    res = cumulative_variance(x, q, taus)
    ref = np.array([direct_delta_q(x, q, t) for t in taus])
    np.testing.assert_allclose(res.delta, ref, rtol=1e-9)
    assert res.variance == pytest.approx(np.var(np.abs(x) ** q), rel=1e-12)
    assert res.delta[0] == pytest.approx(res.variance, rel=1e-12)


def test_delta_q_precision_on_a_large_offset():
    # A large mean of |r|^q must not cost precision: demeaning before the cumulative sum.
    x = 1e4 + white_noise(200_000, 14)
    taus = np.array([1, 3, 10])
    res = cumulative_variance(x, 1.0, taus)
    y = np.abs(x)
    ref = [np.var(np.convolve(y - y.mean(), np.ones(t) / t, mode="valid")) for t in taus]
    np.testing.assert_allclose(res.delta, ref, rtol=1e-8)


def test_delta_q_iid_equals_variance_over_tau():
    # For i.i.d. data E[delta_q(tau)] = Var(|r|^q)/tau (1 - O(tau/n)); the relative standard
    # error of the overlapping-window variance is about sqrt(4 tau / (3 n)) (Gaussian sums),
    # inflated at tau = 1 by the kurtosis of |r|.
    n = 100_000
    x = white_noise(n, 15)
    taus = np.array([1, 2, 10, 100, 1000])
    res = cumulative_variance(x, 1.0, taus)
    ratio = res.delta / res.iid_reference
    tolerance = 5 * np.sqrt(3.0 * taus / n) + taus / n
    assert np.all(np.abs(ratio - 1) < tolerance)


def test_delta_q_iid_beta_is_one_within_bootstrap_errors():
    n = 100_000
    x = student_t(n, 16, df=5)
    res = cumulative_variance(x, 1.0)
    # i.i.d. data has no dependence for the blocks to keep, so any block length is valid.
    fit = res.fit(tau_range=(1, n // 100), bootstrap=60, rng=17, block_length=n // 20)
    assert fit.bootstrap_replicates == 60 and fit.block_length == n // 20
    assert fit.bootstrap_stderr > 0
    assert abs(fit.beta - 1) < 4 * fit.bootstrap_stderr
    assert fit.beta == res.fit(tau_range=(1, n // 100)).beta  # the bootstrap leaves beta alone


def test_delta_q_long_memory_beta_clearly_below_one():
    n = 2**17
    x = long_memory_volatility(n, 0.4, 18)
    res = cumulative_variance(x, 1.0)
    with pytest.warns(RuntimeWarning, match="block length capped"):
        fit = res.fit(tau_range=(1, n // 100), bootstrap=60, rng=19)
    # The capped blocks understate the uncertainty of a long-memory series; take the larger
    # of the two standard errors. The population value is 1 - 2d = 0.2 (plus finite-n bias).
    assert fit.beta + 4 * max(fit.bootstrap_stderr, fit.stderr) < 1


def test_delta_q_bootstrap_is_reproducible_and_records_its_blocks():
    x = ar1(20_000, 0.5, 20)
    res = cumulative_variance(x, 1.0, [1, 2, 4, 8, 16, 32])
    a = res.fit(bootstrap=20, rng=21, block_length=500)
    b = res.fit(bootstrap=20, rng=np.random.default_rng(21), block_length=500)
    np.testing.assert_array_equal(a.bootstrap_betas, b.bootstrap_betas)
    assert a.block_length == 500 and a.bootstrap_betas.size == 20
    c = res.fit(bootstrap=20, rng=22, block_length=500)
    assert not np.array_equal(a.bootstrap_betas, c.bootstrap_betas)
    assert "block bootstrap" in a.summary()


def test_delta_q_bootstrap_warns_when_blocks_are_capped():
    x = white_noise(2000, 23)
    res = cumulative_variance(x, 1.0, [1, 2, 5, 10, 20, 50])
    with pytest.warns(RuntimeWarning, match="block length capped"):
        fit = res.fit(bootstrap=5, rng=24)
    assert fit.block_length == 2000 // 20


def _delta_reference(y, taus):
    """delta of |r|^q = ``y`` as the scalar loop sums it, restated in Python: windows in
    blocks of 2048 t, each block summed from 0.0 in increasing t, the blocks added in order,
    the windows past the last common t added one by one."""
    z = y - y.mean()
    prefix = np.empty(z.size + 1)
    corr._compensated_cumsum(z, prefix)
    n1 = prefix.size
    common = n1 - int(taus[-1])
    out = []
    for tau in (int(t) for t in taus):
        w = prefix[tau:] - prefix[: n1 - tau]
        s1 = s2 = 0.0
        for start in range(0, common, 2048):
            b1 = b2 = 0.0
            for v in w[start: min(start + 2048, common)].tolist():
                b1 += v
                b2 += v * v
            s1 += b1
            s2 += b2
        for v in w[common:].tolist():
            s1 += v
            s2 += v * v
        m = n1 - tau
        out.append((s2 / m - (s1 / m) ** 2) / (tau * tau))
    return np.array(out)


@pytest.mark.parametrize("n, taus", [
    (40_000, [1, 3, 50]),             # two blocks a lane, the rest in the scalar loop
    (corr._LANES * 2048 + 2048, [2048]),  # a stretch exactly tau_max long: the lanes' edge
    (90_001, [1, 2, 5, 7, 11, 13, 17, 19, 23, 400]),
])
def test_delta_q_lanes_sum_as_the_scalar_loop_to_the_bit(n, taus):
    # The SIMD lanes change where each block is summed, not the order of any sum.
    taus = np.array(taus, dtype=np.int64)
    y = np.abs(np.random.default_rng(n).standard_t(3, n))
    assert corr._lane_blocks(n + 1, int(taus[-1])) > 0  # the lanes do run here
    lanes = corr._delta_values(y, taus)
    scalar = corr._delta_values(y, taus, lanes=False)
    np.testing.assert_array_equal(lanes.view(np.int64), scalar.view(np.int64))
    if n <= 40_000:
        reference = _delta_reference(y, taus)
        np.testing.assert_array_equal(lanes.view(np.int64), reference.view(np.int64))
    # Without the demeaning the windows' mean is large and the last bits of the plain sums
    # show in the variance too (after demeaning only the sums of squares do).
    prefix = np.concatenate(([0.0], np.cumsum(y)))
    per = corr._lane_blocks(prefix.size, int(taus[-1]))
    span = per * corr._BLOCK
    layout = np.empty((span + int(taus[-1]), corr._LANES))
    corr._lane_layout(prefix, span, layout.shape[0], layout)
    a, b = np.empty(taus.size), np.empty(taus.size)
    corr._window_variances(prefix, taus, a, per, layout)
    corr._window_variances(prefix, taus, b, 0, layout)
    np.testing.assert_array_equal(a.view(np.int64), b.view(np.int64))


def test_delta_q_lanes_left_out_for_short_series_and_long_windows():
    lanes = corr._LANES
    assert corr._lane_blocks(lanes * 2048, 1) == 0            # no whole block for every lane
    assert corr._lane_blocks(lanes * 2048 + 2049, 2049) == 0  # a stretch shorter than tau_max
    y = np.abs(np.random.default_rng(3).standard_normal(5_000))
    taus = np.array([1, 4, 999], dtype=np.int64)
    np.testing.assert_array_equal(corr._delta_values(y, taus).view(np.int64),
                                  _delta_reference(y, taus).view(np.int64))


@pytest.mark.parametrize("n", [7, 5_000, 70_001])
def test_delta_q_demeaned_inside_the_sum_equals_demeaned_in_place(n):
    # Without overwrite the mean is subtracted term by term in the compensated sum: the same
    # differences y[i] - mean as y -= mean makes, and y is left alone.
    y = np.abs(np.random.default_rng(n).standard_t(3, n)) + 1e3  # a large mean to subtract
    taus = np.array([1, 2, max(3, n // 20)], dtype=np.int64)
    keep = y.copy()
    inside = corr._delta_values(y, taus)
    np.testing.assert_array_equal(y, keep)
    in_place = corr._delta_values(y.copy(), taus, overwrite=True)
    np.testing.assert_array_equal(inside.view(np.int64), in_place.view(np.int64))


def test_delta_q_bootstrap_equals_resampling_by_fancy_indexing():
    # The replicates are joined in place into one reused buffer; the old form built each one
    # as blocks[starts].ravel()[:n] of the sliding windows of the circular series.
    n, block, reps = 70_001, 3_001, 4
    r = np.random.default_rng(8).standard_t(4, n)
    res = cumulative_variance(r, taus=[1, 10, 100, 1000])
    fit = res.fit(bootstrap=reps, rng=9, block_length=block)
    gen = np.random.default_rng(9)
    y, _ = corr._scaled_power(r, 1.0)
    blocks = np.lib.stride_tricks.sliding_window_view(np.concatenate((y, y[: block - 1])), block)
    logt = np.log(res.tau.astype(np.float64))
    betas = []
    for _ in range(reps):
        sample = blocks[gen.integers(0, n, size=-(-n // block))].ravel()[:n].copy()
        values = corr._delta_values(sample, res.tau, overwrite=True, lanes=False)
        betas.append(-corr.ols_line(logt, np.log(values))[0])
    np.testing.assert_array_equal(fit.bootstrap_betas, betas)
    again = res.fit(bootstrap=reps, rng=9, block_length=block)
    np.testing.assert_array_equal(fit.bootstrap_betas, again.bootstrap_betas)


def test_delta_q_default_taus_plot_summary():
    x = student_t(50_000, 25)
    res = cumulative_variance(x)
    assert isinstance(res, DeltaQResult)
    taus = log_spaced_taus(x.size)
    np.testing.assert_array_equal(res.tau, taus)
    assert taus[0] == 1 and taus[-1] == 5000 and 30 <= taus.size <= 31
    ax = res.plot(fit=res.fit())
    assert ax.get_xscale() == "log" and len(ax.lines) == 3
    assert "tau*delta_q/Var" in res.summary()


def test_log_spaced_taus():
    t = log_spaced_taus(10**7)
    assert t.size == 30 and t[0] == 1 and t[-1] == 10**4
    assert np.all(np.diff(t) > 0)
    np.testing.assert_array_equal(log_spaced_taus(200), np.arange(1, 21))
    ratios = t[1:] / t[:-1]
    assert ratios[-10:].std() < 0.05  # evenly spaced on a log scale where rounding is negligible


# --------------------------------------------------------------------------------------------
# power_law_fit
# --------------------------------------------------------------------------------------------


def test_power_law_fit_recovers_exact_power_law():
    tau = np.arange(1, 101)
    y = 3.5 * tau ** -0.7
    fit = power_law_fit(tau, y)
    assert isinstance(fit, PowerLawFit)
    assert fit.beta == pytest.approx(0.7, abs=1e-12)
    assert fit.prefactor == pytest.approx(3.5, rel=1e-12)
    assert fit.r_squared == pytest.approx(1.0, abs=1e-12)
    assert fit.stderr < 1e-12
    assert fit.tau_range == (1, 100) and fit.n_points == 100 and fit.n_dropped == 0
    np.testing.assert_allclose(fit.predict(tau), y, rtol=1e-12)


def test_power_law_fit_returns_the_range_fitted():
    tau = np.arange(1, 101)
    y = 2.0 * tau ** -1.3
    y[60:] *= 1 + 0.5 * np.sin(tau[60:])  # spoil the data outside the range
    fit = power_law_fit(tau, y, tau_range=(3, 50))
    assert fit.tau_range == (3, 50) and fit.requested_range == (3.0, 50.0)
    assert fit.n_points == 48
    np.testing.assert_array_equal(fit.used, (tau >= 3) & (tau <= 50))
    assert fit.beta == pytest.approx(1.3, abs=1e-12)
    # A requested range wider than the data reports the taus actually used.
    fit = power_law_fit(tau[:40], y[:40], tau_range=(0.5, 1e6))
    assert fit.tau_range == (1, 40)
    # Float taus give float ranges.
    fit = power_law_fit(tau.astype(float), y, tau_range=(2.5, 10))
    assert fit.tau_range == (3.0, 10.0)


def test_power_law_fit_stderr_is_the_ols_one():
    g = np.random.default_rng(26)
    tau = np.geomspace(1, 1000, 40)
    logy = 0.3 - 0.8 * np.log(tau) + 0.1 * g.standard_normal(tau.size)
    fit = power_law_fit(tau, np.exp(logy))
    ols = np.polyfit(np.log(tau), logy, 1, cov="unscaled")
    X = np.column_stack([np.log(tau), np.ones_like(tau)])
    coef, ssr, *_ = np.linalg.lstsq(X, logy, rcond=None)
    se = math.sqrt(ssr[0] / (tau.size - 2) * np.linalg.inv(X.T @ X)[0, 0])
    assert fit.beta == pytest.approx(-ols[0][0], rel=1e-12)
    assert fit.stderr == pytest.approx(se, rel=1e-10)
    json.dumps(fit.to_dict(), allow_nan=False)


def test_power_law_fit_drops_non_positive_and_plots():
    tau = np.arange(1, 21)
    y = tau ** -0.5
    y[[4, 9, 15]] = [-1.0, 0.0, -0.2]
    fit = power_law_fit(tau, y)
    assert fit.n_dropped == 3 and fit.n_points == 17
    assert fit.beta == pytest.approx(0.5, abs=1e-12)
    ax = fit.plot()
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert "3 non-positive dropped" in fit.summary()


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------

BAD_SERIES = [
    ([], "empty"),
    ([1.0, np.nan, 2.0], "NaN or inf"),
    ([1.0, np.inf, 2.0], "NaN or inf"),
    (np.ones((3, 3)), "1-D"),
    (["a", "b"], "real numbers"),
    (np.array([1 + 1j, 2.0]), "real numbers"),
    ([1.0], "at least 2"),
]


@pytest.mark.parametrize("x, message", BAD_SERIES)
def test_bad_series(x, message):
    with pytest.raises(ValueError, match=message):
        autocorrelation(x, 0)
    with pytest.raises(ValueError, match=message):
        generalized_correlation(x, 1.0, [1])
    with pytest.raises(ValueError, match=message):
        cumulative_variance(x, 1.0, [1])


def test_constant_series():
    with pytest.raises(ValueError, match="constant"):
        autocorrelation(np.full(50, 2.0), 5)
    alternating = np.tile([1.0, -1.0], 50)  # varies, but |x| is constant
    autocorrelation(alternating, 5)
    with pytest.raises(ValueError, match="constant"):
        autocorrelation(alternating, 5, absolute=True)
    with pytest.raises(ValueError, match="constant"):
        generalized_correlation(alternating, 1.0, [1, 2])
    with pytest.raises(ValueError, match="constant"):
        cumulative_variance(alternating, 2.0, [1, 2])


@pytest.mark.parametrize("q", [0, -1.0, np.nan, np.inf, "1", True])
def test_bad_q(q):
    x = white_noise(100, 27)
    with pytest.raises(ValueError, match="q"):
        generalized_correlation(x, q, [1])
    with pytest.raises(ValueError, match="q"):
        cumulative_variance(x, q, [1])
    with pytest.raises(ValueError, match="q"):
        autocorrelation(x, 5, q=q)


@pytest.mark.parametrize("taus, message", [
    ([0, 1], ">= 1"), ([-3], ">= 1"), ([1, 100], "past the sample"), ([150], "past the sample"),
    ([1.5], "integers"), ([], "no lags"), ([[1, 2]], "1-D"), ([True], "integers"),
])
def test_bad_taus(taus, message):
    x = white_noise(100, 28)
    with pytest.raises(ValueError, match=message):
        generalized_correlation(x, 1.0, taus)
    with pytest.raises(ValueError, match=message):
        cumulative_variance(x, 1.0, taus)


@pytest.mark.parametrize("nlags, message", [(100, "nlags"), (500, "nlags"), (-1, "nlags"),
                                            (2.0, "integer"), (True, "integer")])
def test_bad_nlags(nlags, message):
    with pytest.raises(ValueError, match=message):
        autocorrelation(white_noise(100, 29), nlags)


def test_bad_method():
    with pytest.raises(ValueError, match="method"):
        generalized_correlation(white_noise(100, 30), 1.0, [1], method="slow")


def test_bad_power_law_fit_input():
    tau = np.arange(1, 11)
    y = tau**-1.0
    with pytest.raises(ValueError, match="same length"):
        power_law_fit(tau, y[:-1])
    with pytest.raises(ValueError, match="NaN or inf"):
        power_law_fit(tau, np.where(tau == 3, np.nan, y))
    with pytest.raises(ValueError, match="> 0"):
        power_law_fit(tau - 1, y)
    with pytest.raises(ValueError, match="at least 3 positive"):
        power_law_fit(tau, np.where(tau > 2, -y, y))
    with pytest.raises(ValueError, match="at least 3 positive"):
        power_law_fit(tau, y, tau_range=(1, 2))
    with pytest.raises(ValueError, match="same tau"):
        power_law_fit(np.full(5, 2.0), np.arange(1.0, 6.0))
    with pytest.raises(ValueError, match="tau_range"):
        power_law_fit(tau, y, tau_range=(5, 1))
    with pytest.raises(ValueError, match="tau_range"):
        power_law_fit(tau, y, tau_range=5)
    with pytest.raises(ValueError, match="no points"):
        power_law_fit([], [])


def test_bad_fit_options():
    res = cumulative_variance(white_noise(1000, 31), 1.0, [1, 2, 5, 10])
    with pytest.raises(ValueError, match="fewer than 3|at least 3"):
        res.fit(tau_range=(1, 1))
    with pytest.raises(ValueError, match="rng"):
        res.fit(bootstrap=10)
    with pytest.raises(ValueError, match="bootstrap"):
        res.fit(bootstrap=1, rng=0)
    with pytest.raises(ValueError, match="block_length"):
        res.fit(bootstrap=5, rng=0, block_length=0)
    with pytest.raises(ValueError, match="block_length"):
        res.fit(bootstrap=5, rng=0, block_length=1001)
    with pytest.raises(ValueError, match="rng"):
        res.fit(bootstrap=5, rng="seed")
    gc = generalized_correlation(white_noise(1000, 32), 1.0, [1, 2])
    with pytest.raises(ValueError, match="at least 3"):
        gc.fit()


def test_autocorrelation_is_scale_free_near_the_float64_limits():
    # x * 1e200 used to square to inf and report NaN lags as "outside the band: 36 of 36".
    x = np.random.default_rng(120).standard_normal(4000)
    base = autocorrelation(x)
    for scale in (1e200, 1e300, 1e-200, 1e-300):
        res = autocorrelation(x * scale)
        np.testing.assert_allclose(res.acf, base.acf, rtol=0, atol=1e-12)
        assert int((~res.inside_band[1:]).sum()) == int((~base.inside_band[1:]).sum())
        np.testing.assert_allclose(autocorrelation(x * scale, q=3).acf,
                                   autocorrelation(x, q=3).acf, rtol=0, atol=1e-12)


def test_scaled_correlations_are_exact_or_refused():
    x = np.random.default_rng(121).standard_normal(2000)
    # 2**400 is exact: C_1 scales by 2**800 and delta_1 by 2**800 (still inside float64).
    big = 2.0**400
    np.testing.assert_allclose(generalized_correlation(x * big).c,
                               generalized_correlation(x).c * big**2, rtol=1e-12)
    np.testing.assert_allclose(cumulative_variance(x * big).delta,
                               cumulative_variance(x).delta * big**2, rtol=1e-12)
    assert cumulative_variance(x * big).fit().beta == pytest.approx(
        cumulative_variance(x).fit().beta, rel=1e-9)
    # Beyond the float64 range the answer is a ValueError naming x, not inf or NaN.
    for f in (generalized_correlation, cumulative_variance):
        with pytest.raises(ValueError, match=r"^x: .* is outside the float64 range for q = 1"):
            f(x * 1e200)
        with pytest.raises(ValueError, match=r"^x: .* is outside the float64 range for q = 1"):
            f(x * 1e-200)
