"""Tests of analysis.kesten: binomial moments, the intervals I_{k,k+1}, Kesten's exponent.

Known truth: the paper's printed moments (section 2.4), closed forms of binomial moments,
direct sums with scipy's binomial pmf, laws small enough to enumerate, closed-form roots, and
long simulations of r_{n+1} = -alpha_n r_n + alpha_n eta_n written here independently of the
package (tolerances from the run length, or from the spread of independent replicates where
dependence makes the i.i.d. formula wrong).
"""

import itertools
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numba as nb  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy import stats  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from analysis.kesten import (  # noqa: E402
    activity_moment,
    binomial_moment,
    interval_of,
    kesten_exponent,
    kesten_exponent_heterogeneous,
    moment_intervals,
    predicted_autocorrelation,
    predicted_variance,
)
from analysis.tails import hill_estimator  # noqa: E402

PAPER = dict(n=1000, p=9.5e-3, alpha=0.1)


@nb.njit(cache=True)
def _recursion(a, eta):
    r = np.empty(a.size)
    x = 0.0
    for t in range(a.size):
        x = -a[t] * x + a[t] * eta[t]
        r[t] = x
    return r


def simulate(n_investors, p, alpha, steps, rng, sigma_eta=0.1, burn=10_000):
    """r_{n+1} = -alpha_n r_n + alpha_n eta_n with alpha_n = alpha Binomial(N, p), from r = 0."""
    a = alpha * rng.binomial(n_investors, p, size=steps + burn)
    eta = sigma_eta * rng.standard_normal(steps + burn)
    return _recursion(a, eta)[burn:]


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# ------------------------------------------------------------------------- published values


def test_paper_moments():
    # Carvalho (2001), section 2.4: "<alpha_n> = .95, <alpha_n^2> = 0.996598 and
    # <alpha_n^3> = 1.13478" for N = 10^3, p = 9.5e-3, alpha = 0.1.
    m1, m2, m3 = activity_moment([1, 2, 3], **PAPER)
    assert m1 == pytest.approx(0.95, abs=1e-12)
    assert round(m2, 6) == 0.996598
    assert round(m3, 5) == 1.13478


def test_paper_alpha_lies_in_I_23_and_mu_is_just_above_2():
    assert interval_of(PAPER["alpha"], PAPER["n"], PAPER["p"]) == 2
    iv = moment_intervals(PAPER["n"], PAPER["p"], k_max=4)
    assert iv.lower[1] < 0.1 < iv.upper[1] and iv.which(0.1) == 2
    res = kesten_exponent(**PAPER)
    assert res.method == "exact" and res.stderr == 0.0 and res.interval == 2
    assert 2.0 < res.mu < 3.0 and res.mu - 2.0 < 0.1  # "a mu very close to 2"
    assert activity_moment(res.mu, **PAPER) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(res.moments[:3], activity_moment([1, 2, 3], **PAPER), rtol=1e-12)
    assert res.prob_zero == pytest.approx((1 - 9.5e-3) ** 1000)
    assert res.mean_log == -math.inf and res.max_value == pytest.approx(100.0)


# ---------------------------------------------------------------- binomial moments, checked


@pytest.mark.parametrize("n", [1, 7, 50, 300])
@pytest.mark.parametrize("p", [0.01, 0.3, 0.9])
def test_binomial_moment_against_a_direct_sum(n, p):
    k = np.array([0.3, 1.0, 2.0, 2.7, 5.0, 11.5])
    i = np.arange(n + 1)
    pmf = stats.binom.pmf(i, n, p)
    direct = np.array([np.sum(i.astype(float) ** kk * pmf) for kk in k])
    np.testing.assert_allclose(binomial_moment(k, n, p), direct, rtol=1e-10)
    assert binomial_moment(2.7, n, p) == pytest.approx(direct[3], rel=1e-10)


@pytest.mark.parametrize("n, p", [(10, 0.5), (1000, 9.5e-3), (10**6, 0.3), (10**6, 1e-6)])
def test_binomial_moment_closed_forms(n, p):
    mean, var = n * p, n * p * (1 - p)
    third = n * p * (1 - p) * (1 - 2 * p)  # third cumulant
    m1, m2, m3 = binomial_moment([1, 2, 3], n, p)
    assert m1 == pytest.approx(mean, rel=1e-10)
    assert m2 == pytest.approx(var + mean**2, rel=1e-10)
    assert m3 == pytest.approx(third + 3 * mean * var + mean**3, rel=1e-10)


def test_binomial_moment_large_n_and_large_order_do_not_overflow():
    m = binomial_moment(np.array([0.5, 10.0, 40.0]), 10**6, 0.3)
    assert np.all(np.isfinite(m)) and np.all(m > 0)
    log_m = binomial_moment(300.0, 10**6, 0.3, log=True)  # the moment itself is ~ 1e1645
    assert math.isfinite(log_m)
    assert log_m == pytest.approx(300 * math.log(3e5), rel=1e-3)


def test_binomial_moment_edges():
    assert binomial_moment(2.5, 40, 0.0) == 0.0
    assert binomial_moment(2.5, 40, 1.0) == pytest.approx(40**2.5, rel=1e-14)
    assert binomial_moment(2.5, 40, 0.0, log=True) == -math.inf
    assert activity_moment(3, 40, 0.2, 0.0) == 0.0
    assert activity_moment(2, 40, 0.2, 0.5) == pytest.approx(0.25 * (40 * 0.2 * 0.8 + 64))


# ----------------------------------------------------------------------- the intervals


@pytest.mark.parametrize("p", [1e-3, 0.05, 0.7])
def test_intervals_are_ordered_and_adjacent_for_every_p(p):
    iv = moment_intervals(200, p, k_max=8)
    # Lyapunov's inequality: (M^(k))^(1/k) increases with k, so the intervals tile.
    assert np.all(iv.lower < iv.upper)
    np.testing.assert_array_equal(iv.lower[:-1], iv.upper[1:])
    np.testing.assert_allclose(iv.moments, binomial_moment(np.arange(1, 10), 200, p), rtol=1e-12)


@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_alpha_inside_an_interval_puts_mu_between_its_integers(k):
    n, p = 1000, 9.5e-3
    iv = moment_intervals(n, p, k_max=6)
    alpha = math.sqrt(iv.lower[k - 1] * iv.upper[k - 1])
    assert interval_of(alpha, n, p) == k
    res = kesten_exponent(n, p, alpha)
    assert k < res.mu < k + 1 and res.interval == k


def test_interval_of_edge_cases():
    assert interval_of(0.2, 1000, 9.5e-3) == 0  # E[alpha_n] = 1.9 > 1: mu in (0, 1)
    assert kesten_exponent(1000, 9.5e-3, 0.2).mu < 1
    assert interval_of(0.05, 1000, 9.5e-3, k_max=3) is None  # beyond I_{3,4}
    assert interval_of(0.1, 1000, 1.0) is None and interval_of(0.0, 1000, 0.5) is None


# --------------------------------------------------------------------------- Kesten's mu


@pytest.mark.parametrize("p, alpha", [(0.5, 2.0), (0.25, 3.0), (0.9, 1.5)])
def test_single_investor_root_in_closed_form(p, alpha):
    # N = 1: E[alpha_n^s] = p alpha^s, so mu = -log p / log alpha.
    mu = kesten_exponent(1, p, alpha).mu
    assert mu == pytest.approx(-math.log(p) / math.log(alpha), rel=1e-12)


def test_always_active_investor_gives_a_closed_form_root():
    # alpha_n is 0.5 or 1.5 with probability 1/2 each: E[log alpha_n] < 0, never 0.
    res = kesten_exponent_heterogeneous([0.5, 1.0], [1.0, 0.5])
    root = brentq(lambda s: 0.5 * 0.5**s + 0.5 * 1.5**s - 1.0, 1e-6, 50)
    assert res.mu == pytest.approx(root, rel=1e-12)
    assert res.prob_zero == 0.0
    assert res.mean_log == pytest.approx(0.5 * math.log(0.5) + 0.5 * math.log(1.5))


def test_homogeneous_root_for_large_n_uses_all_terms():
    # alpha N barely above 1: the root sits far out where the largest values dominate.
    res = kesten_exponent(20, 0.3, 1.02 / 20)
    direct = brentq(lambda s: activity_moment(s, 20, 0.3, 1.02 / 20, log=True), 1, 5000)
    assert res.mu == pytest.approx(direct, rel=1e-10) and res.mu > 100
    big = kesten_exponent(10**6, 2e-6, 0.45)
    # log-gamma values of size N log N carry rounding of about 1e-10 at N = 10^6.
    assert activity_moment(big.mu, 10**6, 2e-6, 0.45) == pytest.approx(1.0, abs=1e-9)


def test_kesten_mu_matches_the_tail_of_a_simulated_process():
    """Hill at k / n = 1e-3 on 8 independent runs of 10^6 steps, against the exact mu.

    Extremes of a Kesten process come in clusters (a large |r| decays geometrically with
    alternating sign), which inflates the variance of the Hill estimator beyond mu^2 / k by a
    factor of about 2 to 3 here; the tolerance therefore comes from the spread of the
    independent replicates. At this k/n the second-order bias measured on long runs is
    below a tenth of the tolerance.
    """
    n, p, alpha = 10, 0.3, 0.288
    mu = kesten_exponent(n, p, alpha).mu
    assert 2.4 < mu < 2.6
    rng = np.random.default_rng(2024)
    steps, k, reps = 10**6, 1000, 8
    est = np.array([hill_estimator(simulate(n, p, alpha, steps, rng), k) for _ in range(reps)])
    se = est.std(ddof=1) / math.sqrt(reps)
    assert se > mu / math.sqrt(k * reps)  # the clustering is real: more spread than i.i.d.
    assert abs(est.mean() - mu) <= 5 * se  # 5: the t quantile for 7 d.o.f. at 1e-3 is 5.4


@pytest.mark.slow
def test_paper_case_tail_of_a_long_simulation():
    """The paper's figure 1 parameters, 16 runs of 4 * 10^6 steps, Hill at k / n = 1e-3."""
    mu = kesten_exponent(**PAPER).mu
    rng = np.random.default_rng(1)
    steps, k, reps = 4 * 10**6, 4000, 16
    est = np.array([
        hill_estimator(simulate(PAPER["n"], PAPER["p"], PAPER["alpha"], steps, rng), k)
        for _ in range(reps)
    ])
    se = est.std(ddof=1) / math.sqrt(reps)
    assert abs(est.mean() - mu) <= 4.5 * se


# ------------------------------------------------------------------- heterogeneous investors


def test_heterogeneous_exact_equals_homogeneous_when_all_equal():
    hom = kesten_exponent(**PAPER)
    het = kesten_exponent_heterogeneous(np.full(1000, 0.1), np.full(1000, 9.5e-3))
    assert het.method == "exact" and het.stderr == 0.0
    assert het.mu == pytest.approx(hom.mu, rel=1e-12)
    np.testing.assert_allclose(het.moments, hom.moments, rtol=1e-11)
    assert het.prob_zero == pytest.approx(hom.prob_zero, rel=1e-12)
    assert het.interval == hom.interval == 2


def test_heterogeneous_exact_against_enumeration_of_every_active_set():
    rng = np.random.default_rng(3)
    a = rng.uniform(0.05, 0.6, 9)
    q = rng.uniform(0.1, 0.6, 9)
    res = kesten_exponent_heterogeneous(a, q)
    total, probs = [], []
    for active in itertools.product([0, 1], repeat=9):
        d = np.array(active, dtype=bool)
        total.append(a[d].sum())
        probs.append(np.prod(np.where(d, q, 1 - q)))
    total, probs = np.array(total), np.array(probs)

    def moment(s):
        return np.sum(probs[total > 0] * total[total > 0] ** s)

    assert moment(res.mu) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(res.moments, [moment(k) for k in range(1, 11)], rtol=1e-11)
    assert res.prob_zero == pytest.approx(np.prod(1 - q), rel=1e-12)


@pytest.mark.parametrize("groups", ["two large groups", "many groups"])
def test_heterogeneous_monte_carlo_agrees_with_exact_within_its_error(groups):
    if groups == "two large groups":
        a = np.r_[np.full(500, 0.1), np.full(500, 0.12)]
        q = np.r_[np.full(500, 0.01), np.full(500, 0.008)]
    else:
        # 100 distinct (alpha, p): the exact law stays small because the alphas are
        # commensurate (multiples of 0.02) and their sums coincide.
        a = 0.02 * np.arange(1, 101)
        q = np.random.default_rng(9).uniform(0.002, 0.01, 100)
    exact = kesten_exponent_heterogeneous(a, q, method="exact")
    mc = kesten_exponent_heterogeneous(a, q, method="monte_carlo", rng=5, n_samples=400_000)
    assert exact.method == "exact" and mc.method == "monte_carlo" and mc.n_samples == 400_000
    assert 0 < mc.stderr < 0.05 * exact.mu
    assert abs(mc.mu - exact.mu) <= 4 * mc.stderr
    z = (mc.moments[:3] - exact.moments[:3]) / mc.moments_stderr[:3]
    assert np.all(np.abs(z) <= 4)
    again = kesten_exponent_heterogeneous(a, q, method="monte_carlo", rng=5, n_samples=400_000)
    assert again.mu == mc.mu


def test_auto_falls_back_to_monte_carlo_when_the_exact_law_is_too_large():
    a = np.random.default_rng(4).uniform(0.05, 0.3, 30)  # 2^30 distinct sums
    q = np.full(30, 0.1)
    res = kesten_exponent_heterogeneous(a, q, rng=1, n_samples=100_000)
    assert res.method == "monte_carlo" and res.stderr > 0
    with pytest.raises(ValueError, match="monte_carlo"):
        kesten_exponent_heterogeneous(a, q, method="exact")
    with pytest.raises(ValueError, match="rng"):
        kesten_exponent_heterogeneous(a, q)


# ---------------------------------------------------------- second-order predictions


def batch_means(values, batches=100):
    """Mean of a long dependent series and its standard error from ``batches`` batch means."""
    b = values[: values.size // batches * batches].reshape(batches, -1).mean(axis=1)
    return b.mean(), b.std(ddof=1) / math.sqrt(batches)


def test_predicted_variance_and_autocorrelation_against_a_simulation():
    n, p, alpha, sigma = 10, 0.3, 0.15, 0.1  # E[alpha_n^2] = 0.25, far below 1
    r = simulate(n, p, alpha, 2 * 10**6, np.random.default_rng(77), sigma_eta=sigma)
    var_pred = predicted_variance(n, p, alpha, sigma)
    assert var_pred == pytest.approx(sigma**2 * 0.24975 / (1 - 0.24975))
    var, se = batch_means(r * r)
    assert abs(var - var_pred) <= 4 * se
    rho = predicted_autocorrelation(np.arange(1, 4), n, p, alpha)
    np.testing.assert_allclose(rho, (-0.45) ** np.arange(1, 4))
    for lag, pred in zip(range(1, 4), rho):
        cov, se_cov = batch_means(r[lag:] * r[:-lag])
        # Dividing by the predicted variance: the sign and size of cov / var is what is tested.
        assert abs(cov - pred * var_pred) <= 4 * se_cov + 4 * abs(pred) * se
    assert predicted_autocorrelation(0, n, p, alpha) == 1.0


def test_heterogeneous_predictions_match_the_exact_law():
    a = np.r_[np.full(5, 0.2), np.full(5, 0.1)]
    q = np.r_[np.full(5, 0.3), np.full(5, 0.6)]
    res = kesten_exponent_heterogeneous(a, q)
    m1, m2 = res.moments[:2]
    assert predicted_autocorrelation(2, None, q, a) == pytest.approx(m1**2, rel=1e-12)
    assert predicted_variance(None, q, a, 0.1) == pytest.approx(0.01 * m2 / (1 - m2), rel=1e-12)
    assert predicted_variance(10, 0.3, 0.1, 0.2) == pytest.approx(
        predicted_variance(None, np.full(10, 0.3), np.full(10, 0.1), 0.2), rel=1e-14
    )


# --------------------------------------------------------------------- results and plots


def test_results_summarise_and_plot():
    res = kesten_exponent(**PAPER)
    text = res.summary()
    assert f"{res.mu:.6g}" in text and "0.996598" in text and "mu in (2, 3)" in text
    ax = res.plot()
    assert any(np.allclose(ln.get_xdata(), res.mu) for ln in ax.get_lines())
    assert np.all(np.diff(res.log_moment[res.s > 1]) > 0)  # convex, past its minimum
    iv = moment_intervals(1000, 9.5e-3)
    assert "I_(k,k+1)" in str(iv) and iv.plot(alpha=0.1).get_xscale() == "log"
    mc = kesten_exponent_heterogeneous([0.5, 1.0], [0.5, 0.5], method="monte_carlo", rng=1,
                                       n_samples=10_000)
    assert "monte_carlo" in mc.summary() and mc.plot() is not None


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n=1000, p=-0.1, alpha=0.1), "p"),
        (dict(n=1000, p=1.5, alpha=0.1), "p"),
        (dict(n=1000, p=float("nan"), alpha=0.1), "p"),
        (dict(n=0, p=0.1, alpha=0.1), "n"),
        (dict(n=10.5, p=0.1, alpha=0.1), "n"),
        (dict(n=True, p=0.1, alpha=0.1), "n"),
        (dict(n=1000, p=0.1, alpha=-0.1), "alpha"),
        (dict(n=1000, p=0.1, alpha=float("inf")), "alpha"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        kesten_exponent(**kwargs)
    with pytest.raises(ValueError, match=match):
        activity_moment(2, **kwargs)
    with pytest.raises(ValueError, match=match):
        predicted_variance(kwargs["n"], kwargs["p"], kwargs["alpha"], 0.1)


@pytest.mark.parametrize("k", [0, -1.0, float("nan"), [1.0, 0.0]])
def test_bad_moment_orders(k):
    with pytest.raises(ValueError, match="^k: moment orders must be finite and > 0, got "):
        binomial_moment(k, 10, 0.5)


def test_k_max_is_bounded_and_named():
    # k_max = 10**9 used to run for many minutes (one pass over the law per order).
    with pytest.raises(ValueError, match=r"^k_max: expected an integer in \[1, 100\] "
                                         r"\(MAX_K_MAX.*got 1000000000"):
        kesten_exponent(1000, 9.5e-3, 0.1, k_max=10**9)
    with pytest.raises(ValueError, match=r"^k_max: .*got True"):
        moment_intervals(1000, 9.5e-3, k_max=True)


def test_tiny_p_gives_the_exponent_of_the_rare_active_steps():
    # p = 1e-300: P(K = 0) rounds to 1 but P(K > 0) = N p. The root is where the best
    # single atom, P(K = i) (alpha i)^s = 1, balances; for alpha = 10, N = 1000 the i = 1
    # atom alone gives s = -log(N p) / log(alpha) = 297 (the others are far lower).
    res = kesten_exponent(1000, 1e-300, 10.0)
    assert res.mu == pytest.approx(-math.log(1000 * 1e-300) / math.log(10.0), rel=1e-6)
    assert res.prob_zero == 1.0
    assert binomial_moment(1, 1000, 1e-300) == pytest.approx(1e-297, rel=1e-12)


def test_huge_alpha_gives_inf_moments_without_warnings():
    # alpha = 1e300: E[alpha_n^k] overflows for k >= 2 (reported inf); mu is tiny but exact:
    # E[alpha_n^s] = 1 near s = -log P(K > 0) / E[log alpha_n | K > 0].
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = kesten_exponent(1000, 9.5e-3, 1e300)
    assert res.moments[0] == pytest.approx(1e300 * 1000 * 9.5e-3)
    assert np.all(np.isinf(res.moments[1:]))
    q0 = (1 - 9.5e-3) ** 1000
    assert 0 < res.mu < 2 * -math.log1p(-q0) / math.log(1e300)
    with pytest.raises(ValueError, match=r"^alpha: the largest alpha_n = alpha \* N"):
        kesten_exponent(10**6, 0.5, 1e305)


@pytest.mark.parametrize(
    "n, p, alpha, match",
    [
        (1000, 9.5e-3, 0.001, "every moment stays below 1"),  # alpha N = 1: alpha_n <= 1
        (1000, 0.0, 0.1, "every moment stays below 1"),
        (1000, 0.5, 0.0, "every moment stays below 1"),
        (10, 1.0, 0.05, "every moment stays below 1"),  # constant 0.5: Gaussian AR(1)
        (10, 1.0, 0.1, "not stationary"),  # constant 1
        (10, 1.0, 0.3, "not stationary"),  # constant 3
        (10**5, 0.01, 0.002, "not stationary in practice"),  # P(0) = e^-1005, E log ~ log 2
    ],
)
def test_no_root_says_why(n, p, alpha, match):
    with pytest.raises(ValueError, match=match):
        kesten_exponent(n, p, alpha)


def test_heterogeneous_bad_input_and_no_root():
    with pytest.raises(ValueError, match="activity"):
        kesten_exponent_heterogeneous([0.1, 0.2], [0.5])
    with pytest.raises(ValueError, match="activity"):
        kesten_exponent_heterogeneous([0.1, 0.2])
    with pytest.raises(ValueError, match="alpha"):
        kesten_exponent_heterogeneous([0.1, -0.2], [0.5, 0.5])
    with pytest.raises(ValueError, match="activity"):
        kesten_exponent_heterogeneous([0.1, 0.2], [0.5, 1.2])
    with pytest.raises(ValueError, match="method"):
        kesten_exponent_heterogeneous([0.1, 0.2], [0.5, 0.5], method="fast")
    with pytest.raises(ValueError, match="n_samples"):
        kesten_exponent_heterogeneous([0.1, 2.0], [0.5, 0.5], method="monte_carlo", rng=1,
                                      n_samples=1)
    with pytest.raises(ValueError, match="draws: expected a callable"):
        kesten_exponent_heterogeneous([0.1, 2.0], [0.5, 0.5], method="monte_carlo", rng=1,
                                      draws=3)
    with pytest.raises(ValueError, match="draws: expected 1000 draws"):
        kesten_exponent_heterogeneous([0.1, 2.0], [0.5, 0.5], method="monte_carlo", rng=1,
                                      n_samples=1000, draws=lambda rng, a, q, n: np.ones(3))
    with pytest.raises(ValueError, match="not stationary"):
        kesten_exponent_heterogeneous([0.7, 0.8], [1.0, 1.0])  # alpha_n = 1.5 always
    with pytest.raises(ValueError, match="not stationary"):
        kesten_exponent_heterogeneous([0.7, 0.8], [1.0, 1.0], method="monte_carlo", rng=1)
    with pytest.raises(ValueError, match="every moment stays below 1"):
        kesten_exponent_heterogeneous([0.3, 0.4], [0.5, 1.0])
    with pytest.raises(ValueError, match="every moment stays below 1"):
        kesten_exponent_heterogeneous([0.3, 0.4], [0.5, 0.5], method="monte_carlo", rng=1)


def test_prediction_bad_input():
    with pytest.raises(ValueError, match="infinite"):
        predicted_variance(1000, 9.5e-3, 0.101, 0.1)  # E[alpha_n^2] = 1.0166
    with pytest.raises(ValueError, match="infinite"):
        predicted_autocorrelation(1, 1000, 9.5e-3, 0.11)
    with pytest.raises(ValueError, match="lag"):
        predicted_autocorrelation(-1, 10, 0.3, 0.1)
    with pytest.raises(ValueError, match="lag"):
        predicted_autocorrelation(1.5, 10, 0.3, 0.1)
    with pytest.raises(ValueError, match="sigma_eta"):
        predicted_variance(10, 0.3, 0.1, -1.0)
    with pytest.raises(ValueError, match="^n: got 3 but 4 per-investor values"):
        predicted_variance(3, np.full(4, 0.3), np.full(4, 0.1), 0.1)
