"""Tests of analysis.tails: the Hill estimator, Hill plots, the double bootstrap and the CCDF.

Known truth: exact Pareto samples (1/H_{k,n} has standard deviation alpha / sqrt(k) and no bias
beyond alpha / (k - 1)), Student-t samples (tail index nu, with a second-order bias that is
computed from the t quantiles and kept small by the choice of k), and direct formulas.
"""

import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy import stats  # noqa: E402

from analysis import tails  # noqa: E402
from analysis.tails import (  # noqa: E402
    alternative_hill,
    ccdf,
    ccdf_plot,
    hill_estimates,
    hill_estimator,
    tail_index,
)


def naive_hill(x, tail):
    """H_{k,n} for every k, straight from the definition (sort everything, loop over k)."""
    y = {"abs": np.abs(x), "upper": x, "lower": -x}[tail]
    y = np.sort(y[y > 0])[::-1]
    return np.array([np.mean(np.log(y[:k] / y[k])) for k in range(1, y.size)])


def t_population_alpha(nu, n, k):
    """1 / H_{k,n} with the order statistics of |T| replaced by their quantiles.

    ``P(|T| > x) = x^-nu L(x)`` with a slowly varying L that makes the Hill estimator biased
    (second-order parameter rho = -2 / nu); this deterministic version measures that bias at k.
    """
    i = np.arange(1, k + 2)
    logs = np.log(stats.t.isf(i / (n + 1) / 2, nu))
    return 1.0 / (np.mean(logs[:k]) - logs[k])


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# ---------------------------------------------------------------------------- direct formulas


@pytest.mark.parametrize("tail", ["abs", "upper", "lower"])
def test_hill_curve_equals_the_definition(tail):
    x = np.random.default_rng(1).standard_t(2.5, 700)
    h = hill_estimates(x, tail=tail)
    ref = naive_hill(x, tail)
    n_tail = {"abs": np.sum(x != 0), "upper": np.sum(x > 0), "lower": np.sum(x < 0)}[tail]
    assert h.n == 700 and h.n_tail == n_tail and h.tail == tail
    np.testing.assert_array_equal(h.k, np.arange(1, n_tail))
    np.testing.assert_allclose(h.gamma, ref, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(h.alpha, 1 / ref, rtol=1e-11)


def test_partial_curve_and_single_k_agree_with_the_full_curve():
    x = np.random.default_rng(2).standard_cauchy(5000)
    full = hill_estimates(x)
    part = hill_estimates(x, k_max=37)
    np.testing.assert_allclose(part.gamma, full.gamma[:37], rtol=1e-12)
    for k in (1, 10, 37, 4999):
        assert hill_estimator(x, k) == pytest.approx(full.alpha[k - 1], rel=1e-12)


def test_zeros_are_dropped_but_counted_in_n():
    x = np.r_[np.zeros(50), np.random.default_rng(3).pareto(2.0, 200) + 1]
    h = hill_estimates(x)
    assert h.n == 250 and h.n_tail == 200
    np.testing.assert_allclose(h.gamma, naive_hill(x, "abs"), rtol=1e-12)


def test_ties_at_the_top_give_an_infinite_estimate_not_an_error():
    x = np.r_[np.full(3, 10.0), np.arange(1.0, 20.0) / 10]
    h = hill_estimates(x)
    assert np.isinf(h.alpha[:2]).all() and np.isfinite(h.alpha[2:]).all()


def test_alternative_hill_uses_ceil_n_to_the_theta():
    x = np.random.default_rng(4).standard_t(3, 10**6)
    thetas = np.array([0.0, 0.5, 0.25, 1 / 3, 0.7, 0.95])
    alt = alternative_hill(x, thetas)
    n = 10**6
    # n ** 0.5 = 1000 and n ** 0.25 = 31.62...: exact integers must not be rounded up.
    assert alt.k[0] == 1 and alt.k[1] == 1000 and alt.k[2] == 32 and alt.k[3] == 100
    for th, k in zip(thetas, alt.k):
        assert k - 1 < n**th * (1 + 1e-12) and k >= n**th * (1 - 1e-12)
    for k, a in zip(alt.k, alt.alpha):
        assert a == pytest.approx(hill_estimator(x, int(k)), rel=1e-12)
    np.testing.assert_array_equal(alt.theta, thetas)


def test_alternative_hill_default_grid_stays_inside_the_tail():
    x = np.random.default_rng(5).standard_normal(2000)
    alt = alternative_hill(x, tail="upper")
    assert alt.theta[0] == 0.0 and alt.k.max() <= alt.n_tail - 1
    assert np.all(np.diff(alt.theta) > 0) and alt.theta.size > 150


# ----------------------------------------------------------------- generate, fit, recover


@pytest.mark.parametrize("index", [1.5, 3.0])
@pytest.mark.parametrize("tail", ["abs", "upper", "lower"])
def test_hill_recovers_the_pareto_index(index, tail):
    rng = np.random.default_rng(int(index * 10))
    n = 200_000
    x = (rng.pareto(index, n) + 1.0) * rng.choice([-1.0, 1.0], n)
    h = hill_estimates(x, tail=tail, k_max=20_000)
    for k in (100, 1000, 20_000):
        # Exact Pareto: k * index * H ~ Gamma(k, 1), so 1/H has sd ~ index / sqrt(k).
        assert abs(h.alpha[k - 1] - index) <= 4 * index / math.sqrt(k)


@pytest.mark.parametrize("nu, k", [(3, 1000), (4, 300)])
def test_hill_recovers_the_student_t_index(nu, k):
    n = 10**6
    x = np.random.default_rng(nu).standard_t(nu, n)
    sd = nu / math.sqrt(k)
    bias = t_population_alpha(nu, n, k) - nu
    # k / n is small enough that the second-order bias is a small fraction of the noise.
    assert abs(bias) < 0.3 * sd
    assert abs(hill_estimator(x, k) - nu) <= 4 * sd + abs(bias)


def test_double_bootstrap_on_pareto_is_within_its_reported_error():
    x = np.random.default_rng(11).pareto(2.0, 100_000) + 1.0
    res = tail_index(x, rng=12)
    assert res.method == "double_bootstrap" and res.bootstrap is not None
    assert abs(res.alpha - 2.0) <= 4 * res.stderr
    assert res.stderr == pytest.approx(res.alpha / math.sqrt(res.k))
    # i.i.d. data: the bootstrap spread agrees with the asymptotic standard error.
    assert 0.6 < res.bootstrap_stderr / res.stderr < 1.6
    assert res.threshold == pytest.approx(np.sort(x)[::-1][res.k])


@pytest.mark.parametrize("nu", [3, 4])
def test_double_bootstrap_on_student_t_is_within_its_error_plus_the_known_bias(nu):
    n = 100_000
    x = np.random.default_rng(20 + nu).standard_t(nu, n)
    res = tail_index(x, rng=30 + nu)
    d = res.bootstrap
    assert d.n1 == int(n**0.9) and d.n2 == int(d.n1**2 / n)
    assert 1 <= res.k < n // 2
    # The double bootstrap aims at the MSE-optimal k, where bias and noise are of one size;
    # the bias of the t law at the chosen k is known, so what is left is noise.
    bias = t_population_alpha(nu, n, res.k) - nu
    assert abs(res.alpha - nu - bias) <= 4 * res.stderr
    assert res.alpha == pytest.approx(hill_estimator(x, res.k), rel=1e-12)


def test_double_bootstrap_k0_and_rho_on_a_hand_computed_case(monkeypatch):
    # Known truth instead of the formula restated: with n = 10**5 tail values and
    # epsilon = 0.2 the resample sizes are n1 = 10**4 and n2 = 10**3; make the two criteria
    # bottom out at k1 = 100 and k2 = 10. Then log k1 / (2 log n1 - log k1) = 2/6 = 1/3, the
    # exponent 2 (log n1 - log k1) / log n1 is 1, so k0 = 100**2 / 10 * 1/3 = 333.33 and
    # rho = log k1 / (2 log k1 - 2 log n1) = 2 / (4 - 8) = -1/2.
    minima = {10**4: 100, 10**3: 10}

    def criterion(rng, top, m, n_boot):
        q = np.ones(tails._search_limit(m))
        q[minima[m] - 1] = 0.0
        return q

    monkeypatch.setattr(tails, "_db_criterion", criterion)
    x = np.random.default_rng(40).pareto(2.0, 10**5) + 1.0
    res = tail_index(x, rng=41, epsilon=0.2)
    d = res.bootstrap
    assert (d.n1, d.n2, d.k1, d.k2) == (10**4, 10**3, 100, 10)
    assert d.k0_raw == pytest.approx(1000 / 3, rel=1e-12)
    assert d.rho == pytest.approx(-0.5, rel=1e-12)
    assert res.k == 333 and res.method == "double_bootstrap"


def test_double_bootstrap_is_reproducible_from_its_seed():
    x = np.random.default_rng(50).standard_t(3, 30_000)
    a = tail_index(x, rng=7)
    b = tail_index(x, rng=np.random.default_rng(7))
    assert (a.k, a.alpha, a.bootstrap_stderr) == (b.k, b.alpha, b.bootstrap_stderr)
    np.testing.assert_array_equal(a.bootstrap.criterion1, b.bootstrap.criterion1)


def test_fixed_k_and_sqrt_rule():
    x = np.random.default_rng(60).standard_t(3, 10_000)
    fixed = tail_index(x, k=250)
    assert fixed.method == "fixed" and fixed.k == 250 and fixed.bootstrap is None
    assert math.isnan(fixed.bootstrap_stderr)
    assert fixed.alpha == pytest.approx(hill_estimator(x, 250), rel=1e-12)
    root = tail_index(x, method="sqrt")
    assert root.k == 100 and root.method == "sqrt"
    with_boot = tail_index(x, k=250, rng=1, n_boot=50)
    assert 0 < with_boot.bootstrap_stderr < math.inf
    assert with_boot.hill.k[-1] == min(x.size - 1, max(10 * 250, 1000))


@pytest.mark.parametrize("force_small_block", [False, True])
def test_top_down_resampling_has_the_law_of_a_full_resample(force_small_block, monkeypatch):
    """Ranks of the top K + 1 of a size-m resample from n: P(rank_j >= r) = P(Bin(m, r/n) <= j).

    With ``force_small_block`` the first block is one rank wide, so every draw goes through the
    block-by-block conditional extension.
    """
    if force_small_block:
        monkeypatch.setattr(tails, "_first_block", lambda n, m, K: 1)
    n, m, K, reps = 400, 300, 5, 4000
    top = tails._TopOrder(np.arange(1.0, n + 1))
    rng = np.random.default_rng(70)
    ranks = np.array([tails._resample_top(rng, top, m, K) for _ in range(reps)])
    assert ranks.shape == (reps, K + 1) and np.all(np.diff(ranks, axis=1) >= 0)
    for j, r in ((0, 1), (0, 2), (2, 4), (5, 6), (5, 9)):
        prob = stats.binom.cdf(j, m, r / n)
        freq = np.mean(ranks[:, j] >= r)
        assert abs(freq - prob) <= 4 * math.sqrt(prob * (1 - prob) / reps) + 1e-12


# ------------------------------------------------------------------------------------ ccdf


def test_ccdf_values_and_probabilities():
    x = np.array([0.0, -3.0, 1.0, 2.0, -0.5, 0.0])
    v, p = ccdf(x)
    np.testing.assert_array_equal(v, [0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(p, [4 / 6, 3 / 6, 2 / 6, 1 / 6])
    v, p = ccdf(x, tail="lower")
    np.testing.assert_array_equal(v, [0.5, 3.0])
    np.testing.assert_allclose(p, [2 / 6, 1 / 6])


def test_ccdf_plot_thins_and_anchors_the_power_law():
    x = np.random.default_rng(80).standard_t(3, 200_000)
    fit = tail_index(x, k=2000)
    ax = ccdf_plot(x, tail_fit=fit, max_points=500)
    emp, law, gauss = ax.get_lines()
    assert len(emp.get_xdata()) <= 500
    # Every point of the far tail is drawn: the largest value at probability 1/n.
    assert emp.get_xdata()[0] == np.abs(x).max()
    assert emp.get_ydata()[0] == pytest.approx(1 / x.size)
    # The fitted law passes through (X_(k+1), k / n).
    assert law.get_xdata()[0] == pytest.approx(fit.threshold)
    assert law.get_ydata()[0] == pytest.approx(fit.k / fit.n)
    # The Gaussian of the same mean and variance, P(|X| > x); far below the t tail out there.
    xs, m, s = gauss.get_xdata(), x.mean(), x.std()
    np.testing.assert_allclose(
        gauss.get_ydata(), stats.norm.sf((xs - m) / s) + stats.norm.cdf((-xs - m) / s), rtol=1e-10
    )
    assert gauss.get_ydata().min() >= 0.1 / x.size
    assert 2 * stats.norm.sf(fit.threshold / s) < 0.1 * fit.k / fit.n
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert ax.get_xlabel() and ax.get_ylabel() and ax.get_legend() is not None


def test_ccdf_plot_rejects_a_fit_of_another_tail():
    x = np.random.default_rng(81).standard_t(3, 1000)
    with pytest.raises(ValueError, match="tail"):
        ccdf_plot(x, tail_fit=tail_index(x, k=50, tail="upper"), tail="abs")


# -------------------------------------------------------------------------- results, plots


def test_results_summarise_and_plot():
    x = np.random.default_rng(90).standard_t(3, 20_000)
    h = hill_estimates(x)
    assert "Hill estimates" in str(h) and "20000" in h.summary()
    ax = h.plot(logx=True)
    assert ax.get_xscale() == "log" and len(ax.get_lines()[0].get_xdata()) <= 4000
    alt = alternative_hill(x)
    ax = alt.plot(reference=3.0, reference_label="truth")
    ref = [ln for ln in ax.get_lines() if ln.get_label() == "truth"]
    assert len(ref) == 1 and ref[0].get_ydata()[0] == 3.0
    res = tail_index(x, rng=3, n_boot=50)
    text = res.summary()
    assert f"k = {res.k}" in text and "double bootstrap" in text
    ax = res.plot()
    assert any(ln.get_xdata()[0] == res.k for ln in ax.get_lines())
    assert res.bootstrap.plot().get_yscale() == "log"


def test_drawn_are_the_points_the_hill_plots_draw():
    x = np.random.default_rng(91).standard_t(3, 200_000)
    h = hill_estimates(x)
    res = tail_index(x, rng=3, n_boot=50)
    assert res.hill.k.size > 4000  # thinned too
    for hill, logx, draw in ((h, False, lambda ax: h.plot(ax, logx=False)),
                             (h, True, lambda ax: h.plot(ax, logx=True)),
                             (res.hill, True, res.plot)):
        ax = draw(plt.subplots()[1])
        k, alpha = hill.drawn(logx=logx)
        line = ax.get_lines()[0]
        assert np.array_equal(line.get_xdata(), k) and np.array_equal(line.get_ydata(), alpha)
        assert 1000 < k.size <= 4000 < hill.k.size and np.all(np.diff(k) > 0)
        assert np.array_equal(alpha, hill.alpha[k - 1])
        plt.close(ax.figure)
    k, _ = h.drawn(logx=True)
    assert np.array_equal(k[:100], np.arange(1, 101))  # every k where they are dense
    small = hill_estimates(x[:2000])
    assert np.array_equal(small.drawn()[0], small.k)  # few enough: all of them


# ------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "x, match",
    [
        ([], "empty"),
        ([1.0, np.nan, 2.0], "finite"),
        ([1.0, np.inf, 2.0], "finite"),
        ([2.0, 2.0, 2.0], "constant"),
        (np.ones((3, 3)), "one-dimensional"),
        ([-1.0, -2.0, 0.0], "positive values"),
        (np.array([True, False, True]), "^x: expected real numbers, got a boolean array"),
        ([True, False, True], "^x: expected real numbers, got a boolean array"),
        (np.array([1.0, 2.0, 3.0]) + 1j, "^x: expected real numbers, got a complex array"),
        (["1.0", "2.0", "3.0"], "^x: expected real numbers, got an array of dtype <U3"),
        ([1.0, None, 2.0], "^x: expected real numbers, got None"),
    ],
)
def test_bad_samples(x, match):
    with pytest.raises(ValueError, match=match):
        hill_estimates(x, tail="upper")


def test_bad_k_tail_and_options():
    x = np.random.default_rng(100).standard_t(3, 500)
    n_tail = 500
    for k in (1.5, True, "3", None):
        with pytest.raises(ValueError, match=f"^k: expected an integer, got {k!r}"):
            hill_estimator(x, k)
    for k in (0, -1, n_tail):
        with pytest.raises(ValueError, match=r"^k: must satisfy 1 <= k < number of positive "
                                             rf"tail values \(500\), got {k}"):
            hill_estimator(x, k)
    with pytest.raises(ValueError, match="k_max"):
        hill_estimates(x, k_max=n_tail)
    with pytest.raises(ValueError, match="tail"):
        hill_estimates(x, tail="both")
    with pytest.raises(ValueError, match="thetas"):
        alternative_hill(x, thetas=[0.5, 1.2])
    with pytest.raises(ValueError, match="below the number of positive tail values"):
        alternative_hill(x, thetas=[1.0])
    with pytest.raises(ValueError, match="method"):
        tail_index(x, method="hill")
    with pytest.raises(ValueError, match="rng"):
        tail_index(x)
    with pytest.raises(ValueError, match="rng"):
        tail_index(x, rng=1.5)
    with pytest.raises(ValueError, match=r"^n_boot: expected an integer in \[2, 100000\]"):
        tail_index(x, rng=1, n_boot=1)
    with pytest.raises(ValueError, match=r"^n_boot: .*\(MAX_N_BOOT\), got 1000000000"):
        tail_index(x, rng=1, n_boot=10**9)
    with pytest.raises(ValueError, match="^thetas: expected real numbers, got a boolean"):
        alternative_hill(x, thetas=np.array([True, False]))
    with pytest.raises(ValueError, match="^tail: expected one of"):
        hill_estimates(x, tail=["abs"])
    with pytest.raises(ValueError, match="epsilon"):
        tail_index(x, rng=1, epsilon=0.5)
    with pytest.raises(ValueError, match="n2"):
        tail_index(x[:40], rng=1)
    with pytest.raises(ValueError, match="max_points"):
        ccdf_plot(x, max_points=1)


def test_double_bootstrap_failure_falls_back_to_sqrt_and_says_so(monkeypatch):
    # Force the two stages to disagree with the method's premise (k2 >= k1): the choice must
    # not be the degenerate k0 but the documented fallback, named in `method`.
    import dataclasses

    real = tails._double_bootstrap

    def broken(rng, top, n_boot, epsilon):
        k, diag = real(rng, top, n_boot, epsilon)
        return 1, dataclasses.replace(diag, k2=diag.k1 + 5)

    monkeypatch.setattr(tails, "_double_bootstrap", broken)
    x = np.random.default_rng(5).pareto(2.0, 20_000) + 1.0
    res = tails.tail_index(x, rng=1)
    assert res.k == math.isqrt(x.size)
    assert res.method.startswith("sqrt (double bootstrap rejected")
    assert res.bootstrap is not None


def test_every_estimate_is_scale_free_even_near_the_float64_limits():
    # 1/H depends on ratios only: a sample of size 1e300 or 1e-300 gives the same index.
    x = np.random.default_rng(110).pareto(3.0, 5000) + 1.0
    base = tail_index(x, rng=1, n_boot=20)
    for scale in (1e300, 1e-300):
        res = tail_index(x * scale, rng=1, n_boot=20)
        assert res.k == base.k and res.alpha == pytest.approx(base.alpha, rel=1e-9)
        assert alternative_hill(x * scale).alpha == pytest.approx(alternative_hill(x).alpha,
                                                                  rel=1e-9)


def test_hill_k_is_the_one_rule_for_many_runs():
    from analysis.tails import hill_k

    assert hill_k(10_000) == 70 and hill_k(3_000_000) == 1224 and hill_k(50) == 10
    with pytest.raises(ValueError, match="^n: "):
        hill_k(0)


def test_hill_plateau_is_flat_on_a_pareto_tail_and_moves_on_a_lognormal():
    from analysis.tails import PLATEAU_K_MIN, hill_plateau

    rng = np.random.default_rng(3)
    n = 400_000
    pareto = rng.pareto(2.0, size=n) + 1.0          # exact tail index 2
    flat = hill_plateau(pareto)
    assert (flat.k_lo, flat.k_hi) == (PLATEAU_K_MIN, n // 100)
    assert flat.k[0] == PLATEAU_K_MIN and flat.k[-1] == n // 100
    # Noise alone: the estimate at k = 400 has an i.i.d. error of 2 / 20 = 0.1.
    assert abs(flat.level - 2.0) < 0.1 and flat.spread < 0.2   # the claim's flatness tolerance
    moving = hill_plateau(rng.lognormal(size=n))     # no power-law tail: the estimate drifts
    assert moving.spread > 0.4
    with pytest.raises(ValueError, match="plateau range"):
        hill_plateau(pareto[:100_000])


@pytest.mark.parametrize("x", [
    np.zeros(0, np.int64), np.array([5]), np.zeros(7, np.int64), np.arange(3000)[::-1].copy(),
    np.random.default_rng(1).integers(0, 2047, 500),           # one digit
    np.random.default_rng(2).integers(0, 265_935, 58_444),     # two digits, many ties
    np.random.default_rng(3).integers(0, 2**40, 10_000),       # four digits
])
def test_radix_sorted_is_np_sort(x):
    got = tails._radix_sorted(x)
    np.testing.assert_array_equal(got, np.sort(x))
    assert got.dtype == x.dtype


def _db_add_numpy(logs, ranks, K):
    """The double bootstrap's per-resample term in the numpy form _db_add restates."""
    k = np.arange(1, K + 1)
    u = logs[ranks] - logs[ranks[-1]]
    s1 = np.cumsum(u[:K]) / k
    s2 = np.cumsum(u[:K] * u[:K]) / k
    nxt = u[1:]
    gamma = s1 - nxt
    second = s2 - 2.0 * nxt * s1 + nxt * nxt
    q = second - 2.0 * gamma * gamma
    return q * q


@pytest.mark.parametrize("K", [1, 2, 30, 4000])
def test_db_add_equals_the_numpy_form_to_the_bit(K):
    rng = np.random.default_rng(K)
    logs = np.log(np.sort(rng.pareto(2.5, 20_000) + 1.0)[::-1])
    acc = np.zeros(K)
    want = np.zeros(K)
    for _ in range(5):  # accumulated over resamples, as _db_criterion does
        ranks = np.sort(rng.integers(0, 3 * K + 10, size=K + 1))
        tails._db_add(logs, ranks, K, acc)
        want += _db_add_numpy(logs, ranks, K)
    np.testing.assert_array_equal(acc.view(np.int64), want.view(np.int64))


@pytest.mark.parametrize("x", [
    np.random.default_rng(4).standard_t(3, 10_001),
    np.array([-0.0, 0.0, -1.0, 2.0, -3.0, 0.0]),
    np.array([-1.0, -2.0, 5e-324]),          # the only positive value last, subnormal
    np.array([1.0, -2.0, -7.0]),              # a non-positive value last
    np.array([-1.0, -2.0]), np.array([3.0, 4.0]),
])
def test_positive_part_is_the_masked_numpy_form(x):
    for mode, y in enumerate((np.abs(x), x, -x)):
        got = tails._positive_part(x, mode)
        np.testing.assert_array_equal(got.view(np.int64), y[y > 0].view(np.int64))
