"""``Population`` and ``build_population``: the traders' parameters as flat arrays."""

import numpy as np
import pytest

from market import Population, as_generator, build_population
from market.population import KIND_KEYS


def test_population_properties():
    pop = build_population(2, 3, capital=[0.1, 0.2, 0.3, 0.4, 0.5], activity=0.5,
                           lag=[4, 1, 9], liquidity=2.0)
    assert (pop.n_value, pop.n_trend, pop.n) == (2, 3, 5)
    assert pop.is_trend.tolist() == [False, False, True, True, True]
    assert np.array_equal(pop.alpha, np.array([0.1, 0.2, 0.3, 0.4, 0.5]) / 2.0)
    assert pop.lag.tolist() == [0, 0, 4, 1, 9] and pop.lag.dtype == np.int64
    assert pop.max_lag == 9
    assert build_population(3, 0).max_lag == 0
    for name in ("capital", "activity", "lag"):
        with pytest.raises(ValueError):
            getattr(pop, name)[0] = 1  # read-only: a population cannot drift from its model


def test_population_equality_and_repr():
    a = build_population(2, 3, capital=0.1, activity=0.5, lag=2)
    b = build_population(2, 3, capital=0.1, activity=0.5, lag=2)
    c = build_population(2, 3, capital=0.1, activity=0.5, lag=3)
    assert a == b and a != c and a != "population"
    text = repr(a)
    assert "value_investors=2" in text and "trend_followers=3" in text and "lag=2" in text


def test_kind_aliases():
    for key, kind in KIND_KEYS.items():
        other = "trend" if kind == "value" else "value"
        pop = build_population(2, 2, capital={key: 0.3, other: 0.1})
        expected = [0.3, 0.3, 0.1, 0.1] if kind == "value" else [0.1, 0.1, 0.3, 0.3]
        assert pop.capital.tolist() == expected


def test_inputs_are_copied():
    capital = np.array([0.1, 0.2])
    pop = build_population(2, 0, capital=capital)
    capital[0] = 5.0
    assert pop.capital[0] == 0.1


def test_lag_range_needs_a_generator():
    with pytest.raises(ValueError, match="^rng"):
        build_population(1, 3, lag=(1, 5))
    # No trend followers: nothing to draw, no generator needed.
    assert build_population(3, 0, lag=(1, 5)).lag.tolist() == [0, 0, 0]
    g1, g2 = np.random.default_rng(8), np.random.default_rng(8)
    pop = build_population(1, 50, lag=(2, 6), rng=g1)
    assert np.array_equal(pop.lag[1:], g2.integers(2, 7, size=50))


def test_as_generator():
    g = np.random.default_rng(1)
    assert as_generator(g) is g
    assert as_generator(5).random() == np.random.default_rng(5).random()
    assert as_generator(np.int64(5)).random() == np.random.default_rng(5).random()
    for bad in ("1", 1.0, None, True, -2, np.random.RandomState(1), np.random.PCG64(1)):
        with pytest.raises(ValueError, match="^rng"):
            as_generator(bad)


def test_population_is_what_the_model_reports():
    from market import FarmerModel

    model = FarmerModel(4, 6, capital={"value": 0.2, "trend": 0.05}, activity=0.3,
                        lag=(1, 10), liquidity=3.0, rng=2)
    pop = model.population
    assert isinstance(pop, Population)
    assert pop == Population(
        4, 6,
        np.array([t.capital for t in model.traders]),
        np.array([t.activity for t in model.traders]),
        np.array([getattr(t, "lag", 0) for t in model.traders], dtype=np.int64),
        3.0,
    )
