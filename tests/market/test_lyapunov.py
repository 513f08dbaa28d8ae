"""Tests of market.lyapunov (with the estimators of analysis.lyapunov): analytic exponents, a dense numpy reference, critical points."""

import dataclasses
import math
import types

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy import stats  # noqa: E402

from analysis.lyapunov import (  # noqa: E402
    CriticalPointResult,
    LyapunovResult,
    LyapunovSpectrumResult,
)
from market.lyapunov import (  # noqa: E402
    MAX_FULL_SPECTRUM_DIM,
    critical_activity,
    critical_capital,
    largest_lyapunov,
    lyapunov_spectrum,
)
from agents import (  # noqa: E402
    Contrarian,
    LinearTrader,
    Trader,
    TrendFollower,
    ValueInvestor,
)
from market import FarmerModel  # noqa: E402
from market.population import Population, build_population  # noqa: E402
from market.sampler import ActivationSampler  # noqa: E402

# --------------------------------------------------------------------------- helpers


def companion(a_vi, lag_capital):
    """Dense J of docs/model.md: ones on the superdiagonal, last row -A(theta), -(a_vi - a_tf)."""
    dim = max(lag_capital, default=0) + 1
    j = np.zeros((dim, dim))
    j[np.arange(dim - 1), np.arange(1, dim)] = 1.0
    a_tf = sum(lag_capital.values())
    j[-1, -1] = -(a_vi - a_tf)
    for theta, a in lag_capital.items():
        j[-1, dim - 1 - theta] -= a
    return j


def always_active(value_capital, trend):
    """Population of always-active traders; ``trend`` is a list of (lag, capital)."""
    return build_population(
        len(value_capital),
        len(trend),
        capital=list(value_capital) + [c for _, c in trend],
        activity=1.0,
        lag=[theta for theta, _ in trend] if trend else 1,
    )


def reference_cumulative_log(pop, steps, seed, transient, checkpoints):
    """Plain numpy path: dense J(n) from the pure-Python sampler, renormalised every step."""
    rng = np.random.default_rng(seed)
    dim = pop.max_lag + 1
    x = rng.standard_normal(dim)
    x /= np.linalg.norm(x)
    sampler = ActivationSampler(pop.activity)
    out = np.empty(sampler.members.size, dtype=np.int64)
    alpha, lag = pop.alpha, pop.lag
    wanted = set(int(c) for c in checkpoints)
    log_total, cum = 0.0, []
    for step in range(1, transient + steps + 1):
        active = out[: sampler.draw(rng, out)]
        vi, tf = active[lag[active] == 0], active[lag[active] > 0]
        lag_capital = {}
        for i in tf:
            lag_capital[int(lag[i])] = lag_capital.get(int(lag[i]), 0.0) + alpha[i]
        j = companion(alpha[vi].sum(), lag_capital)
        # companion() sizes J by the largest lag present; embed it in the full window.
        full = np.zeros((dim, dim))
        full[np.arange(dim - 1), np.arange(1, dim)] = 1.0
        full[-1, dim - j.shape[0] :] = j[-1]
        x = full @ x
        norm = np.linalg.norm(x)
        x /= norm
        if step > transient:
            log_total += math.log(norm)
            if step - transient in wanted:
                cum.append(log_total)
    return np.array(cum)


# --------------------------------------------------------------------------- analytic cases


@pytest.mark.parametrize("capital, a", [([0.2, 0.3, 0.3], 0.8), ([0.5, 1.5], 2.0)])
def test_constant_ar1_exponent_is_log_a(capital, a):
    # r_{n+1} = -a r_n at every step: the log growth is exactly log a per step (a = 2 over
    # 20000 steps also exercises the overflow guard: 2**20000 is not a float).
    res = largest_lyapunov(build_population(len(capital), 0, capital=capital), 20_000, rng=3)
    assert res.dimension == 1
    assert not res.collapsed
    assert res.exponent == pytest.approx(math.log(a), rel=1e-12, abs=1e-12)
    assert np.allclose(res.batch_exponents, math.log(a), rtol=1e-10, atol=1e-12)
    assert res.stderr < 1e-10


def test_zero_multiplier_with_positive_probability_gives_minus_inf():
    # Three value investors with p = 1/2: K_n = 0 with probability 1/8, then r = 0 forever.
    res = largest_lyapunov(build_population(3, 0, capital=0.5, activity=0.5), 10_000, rng=0)
    assert res.collapsed
    assert res.exponent == -math.inf
    assert not math.isnan(res.exponent)
    assert res.collapse_step is not None and res.collapse_step >= 1
    assert res.empty_step_probability == pytest.approx(0.125)
    assert "-inf" in res.summary()
    assert np.all(res.running_exponent[-1:] == -math.inf)


@pytest.mark.parametrize("n_trend, lag", [(0, 1), (2, 3)])
def test_nobody_ever_active_gives_minus_inf(n_trend, lag):
    pop = build_population(2, n_trend, capital=0.3, activity=0.0, lag=lag)
    res = largest_lyapunov(pop, 1000, rng=1)
    assert res.collapsed and res.exponent == -math.inf
    assert res.dimension == (lag + 1 if n_trend else 1)
    # J(n) is the pure shift: the window is zero after `dimension` steps.
    assert res.collapse_step <= res.dimension


def test_iid_multiplier_matches_binomial_expectation():
    # Two always-active value investors keep alpha_n >= 0.4 > 0, so
    # lambda = E[log(0.4 + 0.05 K)], K ~ Binomial(20, 0.3), exactly.
    n_rand, p, steps = 20, 0.3, 200_000
    pop = build_population(
        2 + n_rand, 0, capital=[0.2, 0.2] + [0.05] * n_rand, activity=[1.0, 1.0] + [p] * n_rand
    )
    k = np.arange(n_rand + 1)
    pmf = stats.binom.pmf(k, n_rand, p)
    logs = np.log(0.4 + 0.05 * k)
    exact = float(pmf @ logs)
    sd = math.sqrt(float(pmf @ (logs - exact) ** 2))
    se = sd / math.sqrt(steps)
    res = largest_lyapunov(pop, steps, rng=11)
    assert abs(res.exponent - exact) < 4 * se
    # Independent steps: the batch-means error estimates the exact one (100 batches: ~7 %).
    assert res.batches == 100
    assert 0.7 * se < res.stderr < 1.3 * se
    assert abs(res.batch_lag1) < 4 / math.sqrt(res.batches)


CONSTANT_CASES = [
    (0.5, {1: 0.2, 2: 0.3, 3: 0.1}),  # stable, dominant complex pair
    (0.2, {1: 0.9, 3: 0.4, 4: 0.3}),  # explosive
    (1.5, {2: 0.4, 3: 0.3}),  # dominant real eigenvalue, no trader of lag 1
]


def _population_for(a_vi, lag_capital):
    # Split each aggregate over two traders, so the sums are really accumulated.
    trend = [(theta, a / 2) for theta, a in lag_capital.items() for _ in range(2)]
    return always_active([a_vi / 2, a_vi / 2], trend)


@pytest.mark.parametrize("a_vi, lag_capital", CONSTANT_CASES)
def test_constant_companion_exponent_is_log_spectral_radius(a_vi, lag_capital):
    steps = 20_000
    j = companion(a_vi, lag_capital)
    expected = math.log(max(abs(np.linalg.eigvals(j))))
    # The transient effects in log ||J^T x|| are O(1), hence an O(1/steps) error.
    tol = 10 / steps
    # The test can tell the documented sign of the last entry from the paper's misprint.
    misprint = j.copy()
    misprint[-1, -1] = a_vi - sum(lag_capital.values())
    assert abs(math.log(max(abs(np.linalg.eigvals(misprint)))) - expected) > 5 * tol

    res = largest_lyapunov(_population_for(a_vi, lag_capital), steps, rng=5)
    assert res.dimension == j.shape[0]
    assert abs(res.exponent - expected) < tol


@pytest.mark.parametrize("a_vi, lag_capital", CONSTANT_CASES)
def test_qr_spectrum_of_constant_companion_is_sorted_log_moduli(a_vi, lag_capital):
    steps = 20_000
    j = companion(a_vi, lag_capital)
    expected = np.sort(np.log(np.abs(np.linalg.eigvals(j))))[::-1]
    res = lyapunov_spectrum(_population_for(a_vi, lag_capital), steps, rng=2)
    assert isinstance(res, LyapunovSpectrumResult)
    assert res.k == res.dimension == j.shape[0]
    np.testing.assert_allclose(res.exponents, expected, atol=10 / steps)
    # Oseledets: the exponents sum to E log |det J| (here log A(theta_max), constant).
    assert res.exponents.sum() == pytest.approx(math.log(abs(np.linalg.det(j))), abs=1e-6)


def test_spectrum_leading_exponent_agrees_with_largest_lyapunov():
    pop = build_population(
        4, 4, capital=[0.3, 0.2, 0.25, 0.1, 0.2, 0.15, 0.3, 0.1],
        activity=[0.9, 0.6, 0.8, 1.0, 0.7, 0.5, 0.9, 0.8], lag=[1, 2, 2, 3],
    )
    lam = largest_lyapunov(pop, 50_000, rng=7)
    spec = lyapunov_spectrum(pop, 50_000, rng=8, k=2)
    assert spec.exponents[0] >= spec.exponents[1]
    assert abs(spec.exponents[0] - lam.exponent) < 4 * math.hypot(lam.stderr, spec.stderr[0])


def test_singular_steps_give_minus_inf_exponents():
    # The only trend follower has lag 2 and p = 1/2. While it is inactive J(n) is the shift with
    # last row (0, 0, -0.6): rank 2, and two such steps in a row (probability 1/4) give a product
    # of rank 1, which no later step can raise. So lambda_2 = lambda_3 = -inf while lambda_1 is
    # finite.
    pop = build_population(1, 1, capital=[0.6, 0.3], activity=[1.0, 0.5], lag=2)
    res = lyapunov_spectrum(pop, 5000, rng=4)
    assert math.isfinite(res.exponents[0])
    assert np.all(res.exponents[1:] == -math.inf)
    assert np.all(np.isnan(res.stderr[1:]))
    assert not np.any(np.isnan(res.exponents))
    lam = largest_lyapunov(pop, 5000, rng=5)
    assert abs(res.exponents[0] - lam.exponent) < 4 * math.hypot(lam.stderr, res.stderr[0])


# --------------------------------------------------------------------------- compiled vs reference


REFERENCE_POPULATIONS = {
    "mixed": dict(
        value_investors=3,
        trend_followers=4,
        capital=[0.3, 0.25, 0.2, 0.15, 0.35, 0.1, 0.2],
        activity=[0.4, 0.7, 1.0, 0.5, 0.8, 0.9, 0.3],
        lag=[1, 2, 4, 4],
    ),
    "trend_only": dict(
        value_investors=0,
        trend_followers=3,
        capital=[0.6, 0.4, 0.5],
        activity=[0.9, 0.6, 0.75],
        lag=[1, 3, 2],
    ),
    "value_only": dict(
        value_investors=4,
        trend_followers=0,
        capital=[0.3, 0.2, 0.6, 0.1],
        activity=[1.0, 0.3, 0.5, 0.8],
    ),
}


@pytest.mark.parametrize("name", sorted(REFERENCE_POPULATIONS))
def test_compiled_matches_dense_numpy_reference(name):
    pop = build_population(**REFERENCE_POPULATIONS[name])
    steps, transient, seed = 3000, 40, 123
    res = largest_lyapunov(
        pop, steps, rng=seed, transient=transient, renormalize_every=7, batches=10
    )
    ref = reference_cumulative_log(pop, steps, seed, transient, res.running_steps)
    assert not res.collapsed
    np.testing.assert_allclose(res.running_exponent * res.running_steps, ref, rtol=1e-10)
    assert res.exponent == pytest.approx(ref[-1] / steps, rel=1e-10)


def test_same_seed_same_result_and_generator_advances():
    pop = build_population(**REFERENCE_POPULATIONS["mixed"])
    a = largest_lyapunov(pop, 2000, rng=9)
    b = largest_lyapunov(pop, 2000, rng=np.random.default_rng(9))
    assert a.exponent == b.exponent
    np.testing.assert_array_equal(a.batch_exponents, b.batch_exponents)
    gen = np.random.default_rng(9)
    first = largest_lyapunov(pop, 2000, rng=gen)
    second = largest_lyapunov(pop, 2000, rng=gen)
    assert first.exponent == a.exponent
    assert second.exponent != first.exponent


def test_no_rng_draws_a_fresh_seed_that_reproduces_the_result():
    pop = build_population(**REFERENCE_POPULATIONS["mixed"])
    a = largest_lyapunov(pop, 1000)
    assert isinstance(a.seed, int)
    assert largest_lyapunov(pop, 1000, rng=a.seed).exponent == a.exponent
    assert largest_lyapunov(pop, 1000, rng=np.random.default_rng(3)).seed is None
    spec = lyapunov_spectrum(pop, 500, k=2)
    assert lyapunov_spectrum(pop, 500, rng=spec.seed, k=2).exponents.tolist() == (
        spec.exponents.tolist()
    )


def test_accepts_an_object_with_a_population():
    pop = build_population(**REFERENCE_POPULATIONS["mixed"])
    model = types.SimpleNamespace(population=pop)
    via_model = largest_lyapunov(model, 500, rng=1)
    assert via_model.exponent == largest_lyapunov(pop, 500, rng=1).exponent
    farmer = FarmerModel(
        3, 4, capital=[0.3, 0.25, 0.2, 0.15, 0.35, 0.1, 0.2], activity=0.6, lag=[1, 2, 4, 4], rng=0
    )
    assert largest_lyapunov(farmer, 500, rng=1).exponent == (
        largest_lyapunov(farmer.population, 500, rng=1).exponent
    )


def test_result_fields_summary_and_plot():
    pop = build_population(**REFERENCE_POPULATIONS["mixed"])
    res = largest_lyapunov(pop, 5000, rng=2, batches=20)
    assert isinstance(res, LyapunovResult)
    assert res.steps == 5000 and res.batches == 20 and res.batch_exponents.shape == (20,)
    assert res.exponent == pytest.approx(np.mean(res.batch_exponents), rel=1e-12)
    assert res.running_steps[-1] == 5000
    assert res.running_exponent[-1] == pytest.approx(res.exponent, rel=1e-14)
    assert "20 batches" in str(res) and f"{res.exponent:.6g}" in res.summary()
    ax = res.plot()
    assert len(ax.lines) >= 2 and ax.get_xscale() == "log"
    plt.close(ax.figure)
    spec = lyapunov_spectrum(pop, 2000, rng=2)
    ax = spec.plot()
    assert "lambda_1" in spec.summary()
    plt.close(ax.figure)


# --------------------------------------------------------------------------- critical points


def test_critical_capital_of_value_investors_is_exact():
    # Value investors only, two always active: lambda_1(c) = log c + E log(2 + K),
    # K ~ Binomial(20, 0.3), so c* = exp(-E log(2 + K)) and d lambda / dc = 1 / c.
    n_rand, p, steps = 20, 0.3, 50_000
    k = np.arange(n_rand + 1)
    pmf = stats.binom.pmf(k, n_rand, p)
    logs = np.log(2 + k)
    mean = float(pmf @ logs)
    se = math.sqrt(float(pmf @ (logs - mean) ** 2) / steps)
    exact = math.exp(-mean)

    res = critical_capital(2 + n_rand, 0, [1.0, 1.0] + [p] * n_rand, 1, steps=steps, rng=21)
    assert isinstance(res, CriticalPointResult)
    assert abs(math.log(res.value / exact)) < 4 * se
    # Central difference of log c over c (1 -+ 0.05): 1/c up to 1e-3.
    assert res.slope == pytest.approx(1 / res.value, rel=2e-3)
    assert res.stderr == pytest.approx(res.value * res.exponent_stderr, rel=2e-3)
    assert abs(res.exponent) < 0.5 * res.exponent_stderr


def test_critical_capital_of_a_mixed_population():
    res = critical_capital(
        10, 10, 0.3, (1, 4), steps=20_000, rng=np.random.default_rng(5), bracket=(0.05, 0.5)
    )
    assert res.bracket == (0.05, 0.5)
    lo, hi = res.final_bracket
    assert 0.05 <= lo <= res.value <= hi <= 0.5
    assert abs(res.exponent) < 3 * res.exponent_stderr
    assert res.stderr > 0 and res.slope > 0
    ev = res.evaluations.sort_values("capital")
    assert ev["exponent"].iloc[0] < 0 < ev["exponent"].iloc[-1]
    # Every evaluation saw the same traders (lags drawn once) and the same random numbers.
    assert np.array_equal(res.population.capital, np.full(20, res.value))
    again = largest_lyapunov(res.population, 20_000, rng=np.random.default_rng(res.seed))
    assert again.exponent == res.exponent
    # lambda_1 increases with c across the bracket (on a grid coarse against the resolution
    # of the common-random-number curve; Brent's last steps are closer than that).
    grid = [
        largest_lyapunov(
            dataclasses.replace(res.population, capital=np.full(20, c)),
            20_000,
            rng=np.random.default_rng(res.seed),
        ).exponent
        for c in np.linspace(0.05, 0.5, 7)
    ]
    assert np.all(np.diff(grid) > 0)
    ax = res.plot()
    assert len(ax.lines) >= 3
    plt.close(ax.figure)
    assert "capital*" in res.summary()


def test_critical_capital_default_bracket_search():
    res = critical_capital(6, 6, 0.5, [1, 2, 2, 3, 1, 2], steps=5000, rng=3)
    assert res.bracket[0] < res.value < res.bracket[1]
    assert abs(res.exponent) < 3 * res.exponent_stderr


def test_critical_activity_of_a_mixed_population():
    res = critical_activity(8, 8, 0.3, [1, 2, 3, 1, 2, 3, 1, 2], steps=20_000, rng=4)
    assert res.parameter == "activity"
    assert 0 < res.bracket[0] <= res.value <= res.bracket[1] <= 1
    assert abs(res.exponent) < 3 * res.exponent_stderr
    assert res.slope > 0
    assert np.array_equal(res.population.activity, np.full(16, res.value))


# --------------------------------------------------------------------------- bad input


def test_bad_input_raises_value_error():
    pop = build_population(**REFERENCE_POPULATIONS["mixed"])
    with pytest.raises(ValueError, match="steps"):
        largest_lyapunov(pop, 0, rng=0)
    with pytest.raises(ValueError, match="steps"):
        largest_lyapunov(pop, 10.0, rng=0)
    with pytest.raises(ValueError, match="population"):
        largest_lyapunov([0.1, 0.2], 10, rng=0)
    empty = Population(0, 0, np.empty(0), np.empty(0), np.empty(0, dtype=np.int64), 1.0)
    with pytest.raises(ValueError, match="no traders"):
        largest_lyapunov(empty, 10, rng=0)
    with pytest.raises(ValueError, match="transient"):
        largest_lyapunov(pop, 10, rng=0, transient=-1)
    with pytest.raises(ValueError, match="batches"):
        largest_lyapunov(pop, 10, rng=0, batches=0)
    with pytest.raises(ValueError, match="batches"):
        largest_lyapunov(pop, 10, rng=0, batches=11)
    with pytest.raises(ValueError, match="renormalize_every"):
        largest_lyapunov(pop, 10, rng=0, renormalize_every=0)
    with pytest.raises(ValueError, match="rng"):
        largest_lyapunov(pop, 10, rng=1.5)
    huge = build_population(2, 0, capital=1e300)
    with pytest.raises(ValueError, match="total normalised capital"):
        largest_lyapunov(huge, 10, rng=0)


def test_spectrum_bad_input_raises_value_error():
    pop = build_population(**REFERENCE_POPULATIONS["mixed"])  # dimension 5
    with pytest.raises(ValueError, match=r"^k: expected an integer in \[1, 5\], got 0"):
        lyapunov_spectrum(pop, 10, rng=0, k=0)
    with pytest.raises(ValueError, match=r"^k: expected an integer in \[1, 5\], got 6"):
        lyapunov_spectrum(pop, 10, rng=0, k=6)
    with pytest.raises(ValueError, match="reorthonormalize_every"):
        lyapunov_spectrum(pop, 10, rng=0, reorthonormalize_every=0)
    with pytest.raises(ValueError, match="steps"):
        lyapunov_spectrum(pop, -5, rng=0)
    wide = build_population(1, 1, capital=0.1, lag=MAX_FULL_SPECTRUM_DIM + 5)
    with pytest.raises(ValueError, match="full spectrum"):
        lyapunov_spectrum(wide, 10, rng=0)
    with pytest.warns(RuntimeWarning, match="cost"):
        res = lyapunov_spectrum(wide, 10, rng=0, k=MAX_FULL_SPECTRUM_DIM + 1)
    assert res.exponents.shape == (MAX_FULL_SPECTRUM_DIM + 1,)


def test_critical_point_bad_input_raises_value_error():
    vi = dict(n_value=22, n_trend=0, activity=[1.0, 1.0] + [0.3] * 20, lag=1)
    with pytest.raises(ValueError, match=r"negative\).*negative\)"):
        critical_capital(**vi, steps=2000, rng=0, bracket=(0.001, 0.01))
    with pytest.raises(ValueError, match=r"positive\).*positive\)"):
        critical_capital(**vi, steps=2000, rng=0, bracket=(1.0, 2.0))
    with pytest.raises(ValueError, match="bracket"):
        critical_capital(**vi, steps=2000, rng=0, bracket=(0.5, 0.1))
    with pytest.raises(ValueError, match="bracket"):
        critical_capital(**vi, steps=2000, rng=0, bracket="ab")
    with pytest.raises(ValueError, match="xtol"):
        critical_capital(**vi, steps=2000, rng=0, xtol=0.0)
    with pytest.raises(ValueError, match="slope_step"):
        critical_capital(**vi, steps=2000, rng=0, slope_step=1.5)
    with pytest.raises(ValueError, match="steps"):
        critical_capital(**vi, steps=0, rng=0)
    with pytest.raises(ValueError, match="activity 0"):
        critical_capital(3, 0, 0.0, 1, steps=100, rng=0)
    # K_n = 0 with positive probability: lambda_1 = -inf for every capital, no root.
    with pytest.raises(ValueError, match="no sign change"):
        critical_capital(3, 0, 0.5, 1, steps=1000, rng=0)
    with pytest.raises(ValueError, match="bracket"):
        critical_activity(4, 4, 0.2, 1, steps=1000, rng=0, bracket=(0.5, 1.5))
    # Stable even with everyone active: no critical activity in (0, 1].
    with pytest.raises(ValueError, match="p = 1"):
        critical_activity(2, 2, 0.05, 1, steps=1000, rng=0)


def test_costs_are_bounded_and_stated_before_anything_runs():
    from market.lyapunov import MAX_CHECKPOINTS, MAX_STEPS, MAX_TANGENT_ENTRIES

    pop = build_population(2, 2, activity=0.5, lag=3)
    # 10**13 steps used to fail with a MemoryError after allocating the checkpoints.
    with pytest.raises(ValueError, match=r"^steps: 10000000000000 steps would take about "
                                         r"[0-9.]+ days .*\(MAX_STEPS\)"):
        largest_lyapunov(pop, steps=10**13, rng=0)
    with pytest.raises(ValueError, match=r"^transient: .*\(MAX_STEPS\)"):
        largest_lyapunov(pop, steps=10, transient=MAX_STEPS + 1, rng=0)
    with pytest.raises(ValueError, match=r"^renormalize_every: 10 with steps = 1000000000 keeps "
                                         r"100000000 points .*use renormalize_every >= 100"):
        largest_lyapunov(pop, steps=10**9, renormalize_every=10, rng=0)
    with pytest.raises(ValueError, match=rf"^batches: expected an integer in \[1, "
                                         rf"{MAX_CHECKPOINTS}\]"):
        largest_lyapunov(pop, steps=10**9, batches=MAX_CHECKPOINTS + 1, rng=0)
    with pytest.raises(ValueError, match=r"^steps: .*\(MAX_STEPS\)"):
        lyapunov_spectrum(pop, steps=10**13, rng=0)
    with pytest.raises(ValueError, match=r"^steps: .*\(MAX_STEPS\)"):
        critical_capital(2, 2, 0.5, 3, steps=10**13, rng=0)
    with pytest.raises(ValueError, match=r"^steps: .*\(MAX_STEPS\)"):
        critical_activity(2, 2, 0.1, 3, steps=10**13, rng=0)
    wide = build_population(0, 1, lag=MAX_TANGENT_ENTRIES // 40)
    with pytest.raises(ValueError, match=r"^k: 50 tangent vectors .*\(MAX_TANGENT_ENTRIES\)"):
        lyapunov_spectrum(wide, steps=10, k=50, rng=0)


def test_default_renormalisation_keeps_memory_bounded(monkeypatch):
    # The default period grows with steps so that at most MAX_CHECKPOINTS points are kept
    # (bound lowered here so that the test runs in milliseconds).
    import market.lyapunov as ml

    monkeypatch.setattr(ml, "MAX_CHECKPOINTS", 1000)
    pop = build_population(1, 0, capital=0.5, activity=1.0)
    res = largest_lyapunov(pop, steps=10**6, rng=0, transient=0)
    assert res.renormalize_every == 1000
    assert res.running_steps.size == 1000
    assert res.exponent == pytest.approx(math.log(0.5), abs=1e-12)


# --------------------------------------------------------------------------- any linear market


class HalfChartist(LinearTrader):
    """A declared strategy with coefficients of its own (a_eta enters no tangent map)."""

    kind = "half-chartist"
    coefficients = (0.5, 0.7, -0.3)


class Momentum(LinearTrader):
    """A declared strategy that does not look back (no lag)."""

    kind = "momentum"
    coefficients = (0.4, 0.0, 0.0)


class DeclaredTrend(LinearTrader):
    """A declared strategy with exactly a trend follower's coefficients."""

    kind = "declared-trend"
    coefficients = TrendFollower.coefficients


def general_companion(active, w_r, w_lag, lag, dim):
    """Dense J(n) of the general linear map, built row by row from its definition."""
    j = np.zeros((dim, dim))
    j[np.arange(dim - 1), np.arange(1, dim)] = 1.0
    for i in active:
        j[-1, -1] += w_r[i]
        if lag[i]:
            j[-1, dim - 1 - lag[i]] += w_lag[i]
    return j


def general_reference(pop, steps, seed, transient, checkpoints):
    """Plain numpy path of any linear population: dense J(n) from the pure-Python sampler."""
    rng = np.random.default_rng(seed)
    dim = pop.max_lag + 1
    x = rng.standard_normal(dim)
    x /= np.linalg.norm(x)
    sampler = ActivationSampler(pop.activity)
    out = np.empty(sampler.members.size, dtype=np.int64)
    alpha = pop.alpha
    w_r = alpha * pop.coefficients[:, 0]
    w_lag = alpha * pop.coefficients[:, 2]
    lag = np.where(pop.coefficients[:, 2] != 0, pop.lag, 0)
    wanted = set(int(c) for c in checkpoints)
    log_total, cum = 0.0, []
    for step in range(1, transient + steps + 1):
        active = out[: sampler.draw(rng, out)]
        x = general_companion(active, w_r, w_lag, lag, dim) @ x
        norm = np.linalg.norm(x)
        x /= norm
        if step > transient:
            log_total += math.log(norm)
            if step - transient in wanted:
                cum.append(log_total)
    return np.array(cum)


def mixed_linear_model(rng=0):
    """Value investors, trend followers, contrarians and two declared strategies."""
    model = FarmerModel(2, 2, capital=[0.2, 0.15, 0.25, 0.1], activity=[0.6, 0.9, 0.5, 0.8],
                        lag=[2, 3], rng=rng)
    Contrarian(model, capital=0.3, activity=0.7, lag=4)
    Contrarian(model, capital=0.1, activity=0.4, lag=1)
    HalfChartist(model, capital=0.35, activity=0.5, lag=2)
    Momentum(model, capital=0.2, activity=0.9)
    return model


def test_population_of_any_linear_market_carries_each_traders_coefficients():
    model = mixed_linear_model()
    pop = model.population
    assert (pop.n_value, pop.n_trend, pop.n) == (2, 6, 8)
    assert pop.kinds.tolist() == ["value", "value", "trend", "trend", "contrarian",
                                  "contrarian", "half-chartist", "momentum"]
    expected = [ValueInvestor.coefficients] * 2 + [TrendFollower.coefficients] * 2 + [
        Contrarian.coefficients] * 2 + [HalfChartist.coefficients, Momentum.coefficients]
    np.testing.assert_array_equal(pop.coefficients, np.array(expected))
    assert pop.lag.tolist() == [0, 0, 2, 3, 4, 1, 2, 0]
    assert pop.capital.tolist() == [0.2, 0.15, 0.25, 0.1, 0.3, 0.1, 0.35, 0.2]
    assert pop.max_lag == 4 and not pop.is_paper
    assert "contrarian=2" in repr(pop) and "momentum=1" in repr(pop)
    assert model.trader_book.agents[0].unique_id is not None  # the market is untouched
    # The paper's market stays as it was: default coefficients, value then trend.
    paper = FarmerModel(2, 3, capital=0.1, activity=0.5, lag=2, rng=0).population
    assert paper.is_paper and paper == build_population(2, 3, capital=0.1, activity=0.5, lag=2)


def test_the_kernels_weight_on_the_lagged_return_is_zero_for_traders_that_do_not_look_back():
    # largest_exponent_kernel adds every trader's lagged term without a branch: a trader of
    # lag 0 must bring exactly +0.0 (a -0.0 or any other value would change a sum).
    from market.lyapunov import _tangent_arrays

    pop = mixed_linear_model().population
    w_r, w_lag, lag = _tangent_arrays(pop)
    flat = lag == 0
    assert flat.sum() == 3 and (pop.coefficients[flat, 2] == 0).all()
    assert w_lag[flat].tolist() == [0.0] * 3 and not np.signbit(w_lag[flat]).any()
    assert (w_lag[~flat] != 0).all()


@pytest.mark.parametrize("spectrum", [False, True])
def test_any_linear_market_matches_the_dense_numpy_reference(spectrum):
    pop = mixed_linear_model().population
    steps, transient, seed = 3000, 40, 321
    res = largest_lyapunov(pop, steps, rng=seed, transient=transient, renormalize_every=7,
                           batches=10)
    ref = general_reference(pop, steps, seed, transient, res.running_steps)
    assert not res.collapsed and res.dimension == 5
    np.testing.assert_allclose(res.running_exponent * res.running_steps, ref, rtol=1e-10)
    # The same reference accepts the paper's populations: it is the general map, not a copy
    # of the kernel's special cases.
    paper = build_population(**REFERENCE_POPULATIONS["mixed"])
    res = largest_lyapunov(paper, steps, rng=seed, transient=transient, renormalize_every=7,
                           batches=10)
    np.testing.assert_allclose(res.running_exponent * res.running_steps,
                               general_reference(paper, steps, seed, transient,
                                                 res.running_steps), rtol=1e-10)
    if spectrum:
        # The QR spectrum's leading exponent iterates the same map: within its errors of
        # the single-vector exponent.
        lam = largest_lyapunov(pop, 40_000, rng=1)
        spec = lyapunov_spectrum(pop, 40_000, rng=2, k=2)
        assert abs(spec.exponents[0] - lam.exponent) < 4 * math.hypot(lam.stderr,
                                                                      spec.stderr[0])


def test_contrarians_always_active_give_the_log_spectral_radius():
    # Always active: J is constant, lambda_1 = log of its spectral radius; the spectrum is
    # the sorted log moduli of its eigenvalues.
    model = FarmerModel(1, 0, capital=0.3, activity=1.0, rng=0)
    Contrarian(model, capital=0.6, activity=1.0, lag=2)
    HalfChartist(model, capital=0.8, activity=1.0, lag=1)
    pop = model.population
    w_r, w_lag = pop.tangent_weights
    j = general_companion(range(pop.n), w_r, w_lag, pop.lag, pop.max_lag + 1)
    # Last row by hand: r_n gets -0.3 - 0.6 + 0.4, r_{n-1} gets -0.24, r_{n-2} gets 0.6.
    np.testing.assert_allclose(j[-1], [0.6, -0.24, -0.5])
    steps = 20_000
    eig = np.sort(np.log(np.abs(np.linalg.eigvals(j))))[::-1]
    assert abs(largest_lyapunov(pop, steps, rng=3).exponent - eig[0]) < 10 / steps
    np.testing.assert_allclose(lyapunov_spectrum(pop, steps, rng=4).exponents, eig,
                               atol=10 / steps)


def test_value_investors_only_always_active_exponent_is_log_of_the_summed_alpha():
    model = FarmerModel(3, 0, capital=[0.2, 0.5, 0.6], activity=1.0, liquidity=2.0, rng=0)
    # r_{n+1} = -(sum alpha) r_n exactly: lambda_1 = log |(0.2 + 0.5 + 0.6) / 2| to rounding.
    res = largest_lyapunov(model, 5000, rng=1)
    assert res.exponent == pytest.approx(math.log(1.3 / 2), rel=1e-12)
    assert res.dimension == 1


def test_declared_trend_strategy_gives_the_trend_followers_exponent_to_the_bit():
    def market(cls):
        model = FarmerModel(30, 0, capital=0.05, activity=0.1, rng=11)
        cls.create_many(model, 30, capital=0.06, activity=0.1, lag=[1 + i % 7 for i in range(30)])
        return model

    trend, declared = market(TrendFollower), market(DeclaredTrend)
    assert declared.population.kinds[-1] == "declared-trend"
    a = largest_lyapunov(trend, 20_000, rng=5)
    b = largest_lyapunov(declared, 20_000, rng=5)
    np.testing.assert_array_equal(a.running_exponent, b.running_exponent)
    sa = lyapunov_spectrum(trend, 2000, rng=6, k=3)
    sb = lyapunov_spectrum(declared, 2000, rng=6, k=3)
    np.testing.assert_array_equal(sa.exponents, sb.exponents)
    # And the paper's population read from the trend market is the built one, bit for bit.
    assert largest_lyapunov(trend.population, 20_000, rng=5).exponent == a.exponent


def test_critical_points_of_a_market_with_contrarians():
    model = mixed_linear_model()
    res = critical_capital(model, steps=20_000, rng=7)
    assert res.parameter == "capital" and res.capital == res.value
    assert abs(res.exponent) < 3 * res.exponent_stderr
    assert np.array_equal(res.population.capital, np.full(8, res.value))
    np.testing.assert_array_equal(res.population.coefficients, model.population.coefficients)
    with pytest.raises(AttributeError, match="critical capital, not a critical activity"):
        res.activity
    # At these capitals lambda_1 < 0 even at p = 1; three times them it is > 0 at p = 1.
    for trader in model.traders:
        trader.capital *= 3
    act = critical_activity(model, steps=20_000, rng=8)
    assert act.activity == act.value and 0 < act.activity < 1
    assert abs(act.exponent) < 3 * act.exponent_stderr
    np.testing.assert_array_equal(act.population.capital, model.population.capital)
    with pytest.raises(AttributeError, match="critical activity, not a critical capital"):
        act.capital
    # The paper's market given as a population is the counts form, to the bit.
    pop = build_population(6, 6, capital=1.0, activity=0.5, lag=[1, 2, 2, 3, 1, 2])
    by_counts = critical_capital(6, 6, 0.5, [1, 2, 2, 3, 1, 2], steps=5000, rng=3)
    assert critical_capital(pop, steps=5000, rng=3).value == by_counts.value
    with pytest.raises(ValueError, match="^activity: critical_capital of a population"):
        critical_capital(pop, activity=0.5, steps=5000, rng=3)
    with pytest.raises(ValueError, match="^n_trend: critical_capital"):
        critical_capital(6)


def test_population_refuses_inconsistent_coefficients():
    lag = np.array([0, 2], dtype=np.int64)
    with pytest.raises(ValueError, match=r"^coefficients: expected 2 rows"):
        Population(1, 1, np.ones(2), np.ones(2), lag, 1.0, coefficients=np.ones((2, 2)))
    with pytest.raises(ValueError, match=r"^coefficients: the first n_value = 1 rows"):
        Population(1, 1, np.ones(2), np.ones(2), lag, 1.0, coefficients=np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"^lag: trader 1 has a_lag = 1 and needs a lag"):
        Population(1, 1, np.ones(2), np.ones(2), np.zeros(2, dtype=np.int64), 1.0,
                   coefficients=[[-1, 1, 0], [-1, 0, 1]])
    with pytest.raises(ValueError, match=r"^kinds: expected one label per trader \(2\)"):
        Population(1, 1, np.ones(2), np.ones(2), lag, 1.0, kinds=["value"])


def test_python_strategies_have_no_population():
    class Noise(Trader):
        kind = "noise"

        def order_rule(self, state):
            return 0.0

    model = FarmerModel(2, 0, rng=0)
    Noise(model, capital=0.1, activity=0.5)
    with pytest.raises(ValueError, match="^population: the market holds Noise traders"):
        model.population


# --------------------------------------------------------------- replayed active sets
# A search over capitals draws the active sets of its common seed once and replays them
# (market.lyapunov._Replay): the same result to the bit as drawing them at every evaluation.

def _mixed(capital, activity=0.3, n=10):
    return build_population(n, n, capital=capital, activity=activity,
                            lag=[1 + j % 4 for j in range(n)])


def _same(a, b):
    assert np.array_equal([a.exponent, a.stderr], [b.exponent, b.stderr], equal_nan=True)
    assert np.array_equal(a.batch_exponents, b.batch_exponents, equal_nan=True)


def test_replayed_active_sets_give_the_sampled_result_to_the_bit():
    import market.lyapunov as lyap

    replay = lyap._Replay()
    for c in (0.1, 0.25, 0.4):
        fresh = largest_lyapunov(_mixed(c), 5000, rng=np.random.default_rng(9))
        rng = np.random.default_rng(9)
        via = lyap._largest(_mixed(c), 5000, rng, None, None, None, replay)
        _same(fresh, via)
        assert replay.key is not None
        after_x0 = np.random.default_rng(9)
        after_x0.standard_normal(5)  # dim = max lag + 1
        # The first evaluation drew (and kept) the sets; the next ones drew nothing.
        drew = rng.bit_generator.state != after_x0.bit_generator.state
        assert drew == (c == 0.1)
    # Another seed or other activities: drawn and kept afresh, with the sampled result.
    for seed, activity in ((10, 0.3), (10, 0.2)):
        key = replay.key
        fresh = largest_lyapunov(_mixed(0.25, activity), 5000, rng=np.random.default_rng(seed))
        via = lyap._largest(_mixed(0.25, activity), 5000, np.random.default_rng(seed), None,
                            None, None, replay)
        _same(fresh, via)
        assert replay.key != key


def test_a_recording_without_room_samples_on_and_is_not_kept():
    import market.kernels as kernels
    import market.lyapunov as lyap

    pop = _mixed(0.25)
    sampler = ActivationSampler(pop.activity)
    checkpoints = np.arange(100, 2001, 100, dtype=np.int64)
    x0 = np.full(5, 1 / math.sqrt(5))

    def run(mode, ptr, rows):
        return kernels.largest_exponent_kernel(
            np.random.default_rng(4), sampler.members, sampler.bin_ptr, sampler.bin_rate,
            sampler.accept, *lyap._tangent_arrays(pop), x0, 50, checkpoints, mode, ptr, rows,
            lyap._NO_STREAM)

    cum, collapse, recorded = run(kernels.SAMPLE, lyap._NO_PTR, lyap._NO_ROWS)
    assert collapse == -1 and recorded == 0
    ptr = np.zeros(2051, dtype=np.int64)
    short = run(kernels.RECORD, ptr, np.empty(100, dtype=np.int32))
    assert np.array_equal(short[0], cum) and 0 < short[2] < 2050
    rows = np.empty(20 * 2050, dtype=np.int32)
    full = run(kernels.RECORD, ptr, rows)
    assert np.array_equal(full[0], cum) and full[2] == 2050
    assert np.array_equal(run(kernels.REPLAY, ptr, rows)[0], cum)
    # Too big for the budget: not even recorded.
    replay = lyap._Replay(max_bytes=1000)
    assert replay.plan(pop, np.random.default_rng(4), 2050, sampler)[0] == kernels.SAMPLE


def test_a_collapsed_recording_is_not_kept():
    import market.lyapunov as lyap

    # Value investors only, p < 1: a step with nobody active zeroes the vector.
    pop = build_population(2, 0, capital=0.5, activity=0.3)
    replay = lyap._Replay()
    res = lyap._largest(pop, 1000, np.random.default_rng(1), None, None, None, replay)
    assert res.exponent == -math.inf and replay.key is None


@pytest.fixture
def kernel_modes(monkeypatch):
    """The ``replay_mode`` of every call of the Lyapunov kernel, in order (the kernel runs)."""
    import market.lyapunov as lyap

    modes = []
    kernel = lyap.largest_exponent_kernel

    def spy(*a):
        modes.append(a[-4])
        return kernel(*a)

    monkeypatch.setattr(lyap, "largest_exponent_kernel", spy)
    return modes


def test_critical_capital_is_the_same_with_and_without_replay(monkeypatch, kernel_modes):
    import market.kernels as kernels
    import market.lyapunov as lyap

    modes = kernel_modes
    args = dict(steps=20_000, rng=5, bracket=(0.05, 0.5))
    kept = critical_capital(10, 10, 0.3, (1, 4), **args)
    assert modes[0] == kernels.RECORD and set(modes[1:]) == {kernels.REPLAY}
    modes.clear()
    drawn = critical_capital(10, 10, 0.3, (1, 4), replay_bytes=0, **args)
    assert set(modes) == {kernels.SAMPLE}
    assert kept.to_dict() == drawn.to_dict()
    monkeypatch.setattr(lyap, "REPLAY_MAX_BYTES", 0)  # the default budget, read at each call
    assert critical_capital(10, 10, 0.3, (1, 4), **args).to_dict() == kept.to_dict()
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="replay_bytes"):
            critical_capital(10, 10, 0.3, (1, 4), replay_bytes=bad, **args)


def test_capital_curve_is_largest_lyapunov_at_each_capital_on_one_seed():
    from market.lyapunov import capital_curve

    base = _mixed(0.2)
    caps = [0.1, 0.25, 0.0, 0.4]
    curve = capital_curve(base, caps, 4000, rng=11)
    for c, res in zip(caps, curve):
        _same(res, largest_lyapunov(_mixed(c), 4000, rng=11))
        assert res.seed == 11
    assert curve[2].exponent == -math.inf  # capital 0: nothing moves
    assert [r.exponent for r in capital_curve(base, caps, 4000, rng=11, replay_bytes=0)] \
        == [r.exponent for r in curve]
    # A Generator gives one seed, drawn from it; None a fresh one, reported.
    g = np.random.default_rng(3)
    seed = int(np.random.default_rng(3).integers(np.iinfo(np.int64).max))
    _same(capital_curve(base, [0.25], 4000, rng=g)[0],
          largest_lyapunov(_mixed(0.25), 4000, rng=seed))
    fresh = capital_curve(base, [0.25, 0.3], 2000)
    assert fresh[0].seed == fresh[1].seed is not None
    for bad in ([], [0.1, -0.1], [np.nan], "0.1", [[0.1]]):
        with pytest.raises(ValueError, match="capitals"):
            capital_curve(base, bad, 1000, rng=1)


def test_activity_curve_is_largest_lyapunov_at_each_activity_on_one_seed(monkeypatch):
    import market.lyapunov as lyap
    from market.lyapunov import activity_curve

    base = _mixed(0.2)
    acts = [0.3, 0.1, 0.0, 0.45, 1.0]
    streamed = []
    real = lyap._Stream.plan

    def spy(self, *args):
        plan = real(self, *args)
        streamed.append(plan[0] == lyap.STREAM)
        return plan

    monkeypatch.setattr(lyap._Stream, "plan", spy)
    curve = activity_curve(base, acts, 4000, rng=11)
    # The sampled activities read the kept exponentials; p = 0 and p = 1 draw nothing.
    assert streamed == [True, True, False, True, False]
    for p, res in zip(acts, curve):
        _same(res, largest_lyapunov(_mixed(0.2, activity=p), 4000, rng=11))
        assert res.seed == 11
    assert curve[2].exponent == -math.inf  # nobody ever active: nothing moves
    assert [r.exponent for r in activity_curve(base, acts, 4000, rng=11, replay_bytes=0)] \
        == [r.exponent for r in curve]
    g = np.random.default_rng(3)
    seed = int(np.random.default_rng(3).integers(np.iinfo(np.int64).max))
    _same(activity_curve(base, [0.25], 4000, rng=g)[0],
          largest_lyapunov(_mixed(0.2, activity=0.25), 4000, rng=seed))
    for bad in ([], [0.1, -0.1], [1.5], [np.nan], "0.1", [[0.1]]):
        with pytest.raises(ValueError, match="activities"):
            activity_curve(base, bad, 1000, rng=1)



def test_streamed_exponentials_give_the_sampled_result_to_the_bit(monkeypatch, kernel_modes):
    import market.kernels as kernels
    import market.lyapunov as lyap

    modes = kernel_modes
    stream = lyap._Stream()
    buffers = []
    for p in (0.3, 0.1, 0.5, 1.0):  # growing, shrinking, growing again; p = 1 draws nothing
        modes.clear()
        rng = np.random.default_rng(9)
        via = lyap._largest(_mixed(0.25, p), 5000, rng, None, None, None, stream)
        _same(via, largest_lyapunov(_mixed(0.25, p), 5000, rng=np.random.default_rng(9)))
        assert modes[0] == (kernels.SAMPLE if p == 1.0 else kernels.STREAM)
        buffers.append(stream.buffer)
    # One buffer, reserved at the first evaluation: a growing need neither copies nor moves it.
    assert all(b is buffers[0] for b in buffers)
    # More distinct activities than exact bins: thinning draws, so sampled, not streamed.
    many = build_population(40, 0, capital=0.05, activity=list(np.linspace(0.1, 0.5, 40)))
    reference = largest_lyapunov(many, 3000, rng=np.random.default_rng(2))
    modes.clear()
    _same(lyap._largest(many, 3000, np.random.default_rng(2), None, None, None, stream),
          reference)
    assert modes == [kernels.SAMPLE]
    # A stream too short for the run: the kernel says so, and the run is sampled instead.
    short = lyap._Stream()
    reference = largest_lyapunov(_mixed(0.25), 5000, rng=np.random.default_rng(9))
    monkeypatch.setattr(lyap, "_margin", lambda mean: int(mean) // 2)
    modes.clear()
    _same(lyap._largest(_mixed(0.25), 5000, np.random.default_rng(9), None, None, None, short),
          reference)
    assert modes == [kernels.STREAM, kernels.SAMPLE]


def test_critical_activity_is_the_same_with_and_without_the_stream(kernel_modes):
    import market.kernels as kernels

    args = dict(steps=20_000, rng=5, bracket=(0.1, 0.9))
    kept = critical_activity(10, 10, 0.2, (1, 4), **args)
    assert set(kernel_modes) == {kernels.STREAM}
    kernel_modes.clear()
    drawn = critical_activity(10, 10, 0.2, (1, 4), replay_bytes=0, **args)
    assert set(kernel_modes) == {kernels.SAMPLE}
    assert kept.to_dict() == drawn.to_dict()
    with pytest.raises(ValueError, match="replay_bytes"):
        critical_activity(10, 10, 0.2, (1, 4), replay_bytes=-1, **args)


def test_fill_exponentials_draws_numpys_numbers_and_advances_the_generator_alike():
    from market.kernels import fill_exponentials

    out = np.empty(50_001)
    g, h = np.random.default_rng(4), np.random.default_rng(4)
    fill_exponentials(g, out)
    assert np.array_equal(out, h.standard_exponential(out.size))
    assert g.bit_generator.state == h.bit_generator.state
