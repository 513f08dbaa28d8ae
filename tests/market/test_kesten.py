"""market.kesten: Kesten's exponent of a model's population, drawn with the engines' sampler."""

import numpy as np
import pytest

from analysis.kesten import binomial_draws, kesten_exponent_heterogeneous
from market import FarmerModel
from market.kesten import kesten_exponent_of, sampler_draws
from market.population import build_population


def test_population_is_read_as_alpha_and_activity():
    pop = build_population(300, 0, capital=0.3, activity=np.linspace(0.005, 0.02, 300),
                           liquidity=2.0)
    a = kesten_exponent_of(pop)
    b = kesten_exponent_heterogeneous(np.full(300, 0.15), np.linspace(0.005, 0.02, 300))
    assert a.mu == b.mu and a.n_traders == 300


def test_a_model_is_read_through_its_population():
    model = FarmerModel(1000, 0, capital=0.1, activity=9.5e-3, rng=1)
    assert kesten_exponent_of(model).mu == kesten_exponent_of(model.population).mu


def test_trend_followers_are_refused():
    pop = build_population(5, 5, capital=0.1, activity=0.5, lag=2, liquidity=1.0)
    with pytest.raises(ValueError, match="trend followers"):
        kesten_exponent_of(pop)
    with pytest.raises(ValueError, match="population: expected"):
        kesten_exponent_of([0.1, 0.2])


def test_sampler_draws_have_the_law_of_binomial_draws():
    # Two groups: the mean and variance of alpha_n are known exactly; both samplers must
    # match them within a tolerance from the sample size.
    a = np.r_[np.full(300, 0.1), np.full(200, 0.25)]
    q = np.r_[np.full(300, 0.02), np.full(200, 0.01)]
    mean = float(np.sum(a * q))
    var = float(np.sum(a * a * q * (1 - q)))
    n = 200_000
    for draws in (sampler_draws, binomial_draws):
        x = draws(np.random.default_rng(3), a, q, n)
        assert x.shape == (n,)
        assert abs(x.mean() - mean) <= 5 * np.sqrt(var / n)
        # var of the sample variance ~ (m4 - var^2) / n; bounded generously by 10 var^2 / n.
        assert abs(x.var() - var) <= 5 * np.sqrt(10 * var * var / n)


def test_many_groups_use_the_sampler_and_agree_with_the_exact_law():
    a = 0.02 * np.arange(1, 101)  # commensurate: the exact law stays small
    q = np.random.default_rng(9).uniform(0.002, 0.01, 100)
    pop = build_population(100, 0, capital=a.tolist(), activity=q.tolist())
    exact = kesten_exponent_of(pop, method="exact")
    mc = kesten_exponent_of(pop, method="monte_carlo", rng=5, n_samples=400_000)
    assert abs(mc.mu - exact.mu) <= 4 * mc.stderr
    again = kesten_exponent_heterogeneous(a, q, method="monte_carlo", rng=5, n_samples=400_000,
                                          draws=sampler_draws)
    assert again.mu == mc.mu
