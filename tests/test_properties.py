"""Property-based tests: for any input, a valid result or a ValueError naming the parameter.

Issue 10 ("Fail fast, fail clear"): the public entry points of the population and of the
analysis must never answer bad input with another exception, a numpy warning, a hang or a
value the user did not give (a lag of -2**63, a capital of 1.0 from ``True``). Hypothesis
draws each keyword either from a valid set or from a zoo of awkward values (huge and
negative integers, NaN, inf, subnormals, booleans, complex numbers, strings, ragged lists,
arrays of every dtype); every call runs with warnings turned into errors.

Settings are fixed (``derandomize=True``) so that CI runs the same examples every time, and
the sizes are small so that the whole file takes well under a minute.
"""

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from analysis.correlations import (
    autocorrelation,
    cumulative_variance,
    generalized_correlation,
)
from analysis.kesten import binomial_moment, kesten_exponent
from analysis.stationarity import adf_test
from analysis.stylized import stylized_facts
from analysis.tails import alternative_hill, hill_estimator, tail_index
from market.population import MAX_LAG, Population, build_population

SETTINGS = settings(derandomize=True, max_examples=300, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ----------------------------------------------------------------------------- strategies

huge_ints = st.sampled_from([0, -1, 2**31, 2**53 + 1, 2**63 - 1, 2**63, 2**64, 10**20, 10**400])
odd_floats = st.sampled_from([0.0, -0.0, 1e-320, -1e-300, 0.5, 1.0, 2.0, 1e19, 1e300, -1e300,
                              math.inf, -math.inf, math.nan])
scalars = st.one_of(
    st.integers(-3, 12), huge_ints, odd_floats, st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(), st.just(np.bool_(True)), st.complex_numbers(max_magnitude=10),
    st.just(np.float64(0.3)), st.just(np.int64(3)), st.just(np.uint64(2**64 - 1)),
    st.just("1"), st.just(None), st.just(np.array(2.0)), st.just(np.array(True)),
)
arrays = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.int64, np.uint64, np.bool_, np.complex128,
                           np.float32, np.int8]),
    shape=hnp.array_shapes(min_dims=1, max_dims=2, min_side=0, max_side=6),
)
anything = st.one_of(
    scalars, arrays,
    st.lists(scalars, max_size=6), st.tuples(scalars, scalars),
    st.dictionaries(st.sampled_from(["value", "trend", "vi", "tf", "other", 1]),
                    st.one_of(scalars, st.lists(scalars, max_size=4)), max_size=3),
)


def mostly(valid, other, one_in=8):
    """``valid`` except one time in ``one_in`` (so that several keywords can all be valid)."""
    return st.integers(0, one_in - 1).flatmap(lambda i: other if i == 0 else valid)


def maybe(valid, name):
    """A valid value, or (one time in eight) anything, tagged with whether it was valid."""
    return mostly(valid.map(lambda v: (True, v)), anything.map(lambda v: (False, v)))


def _run(fn, *args, **kwargs):
    """Call with warnings as errors; return ``(result, None)`` or ``(None, ValueError)``."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's overflow/invalid warnings included
        try:
            return fn(*args, **kwargs), None
        except ValueError as exc:
            return None, exc


def _named(exc, names):
    """The parameter named at the start of the message (one of ``names``), or fail."""
    text = str(exc)
    for name in sorted(names, key=len, reverse=True):
        if re.match(rf"{re.escape(name)}\b", text):
            return name
    pytest.fail(f"the message does not start with a parameter name {sorted(names)}: {text!r}")


# ----------------------------------------------------------------------------- population

POP_KEYS = ("value_investors", "trend_followers", "capital", "activity", "lag", "liquidity",
            "rng")
VALID_POP = dict(
    value_investors=st.integers(1, 4), trend_followers=st.integers(0, 4),
    capital=st.floats(0, 10), activity=st.floats(0, 1), lag=st.integers(1, 50),
    liquidity=st.floats(1e-3, 1e3), rng=st.integers(0, 2**32),
)


def _blamed(name):
    """Parameters a message naming ``name`` may be about ("capital['value']" is capital)."""
    if name.startswith("value_investors, trend_followers"):
        return {"value_investors", "trend_followers"}
    return {name.split("[")[0]}


def _check_population(pop, given):
    """The population holds exactly what was given, nothing converted or invented."""
    assert isinstance(pop, Population)
    nv, nt = given["value_investors"], given["trend_followers"]
    assert (pop.n_value, pop.n_trend) == (nv, nt)
    assert pop.capital.dtype == np.float64 and pop.activity.dtype == np.float64
    assert np.all(np.isfinite(pop.capital)) and np.all(pop.capital >= 0)
    assert np.all((pop.activity >= 0) & (pop.activity <= 1))
    assert pop.lag.dtype == np.int64 and np.all(pop.lag[:nv] == 0)
    assert np.all((pop.lag[nv:] >= 1) & (pop.lag[nv:] <= MAX_LAG))
    assert math.isfinite(pop.liquidity) and pop.liquidity > 0
    lag = given["lag"]
    if isinstance(lag, (int, np.integer)) and not isinstance(lag, (bool, np.bool_)):
        assert pop.lag[nv:].tolist() == [int(lag)] * nt  # exactly the integer given
    elif isinstance(lag, list):
        assert pop.lag[nv:].tolist() == [int(v) for v in lag]
    elif isinstance(lag, tuple):
        assert np.all((pop.lag[nv:] >= lag[0]) & (pop.lag[nv:] <= lag[1]))
    for key in ("capital", "activity"):
        value = given[key]
        if isinstance(value, (float, int)) and not isinstance(value, bool):
            assert np.all(getattr(pop, key) == float(value))
        entries = value.values() if isinstance(value, dict) else [value]
        for entry in entries:
            items = list(np.ravel(entry)) if isinstance(entry, (list, np.ndarray)) else [entry]
            bad = [v for v in items if isinstance(v, (bool, np.bool_, complex, np.complexfloating,
                                                      str))]
            assert not bad, f"{key}={value!r} was accepted"


@SETTINGS
@given(st.fixed_dictionaries({k: maybe(v, k) for k, v in VALID_POP.items()}))
def test_build_population_valid_or_named_value_error(drawn):
    kwargs = {k: v for k, (_, v) in drawn.items()}
    pop, exc = _run(build_population, kwargs.pop("value_investors"),
                    kwargs.pop("trend_followers"), **kwargs)
    given_values = {k: v for k, (_, v) in drawn.items()}
    if exc is None:
        _check_population(pop, given_values)
        return
    name = _named(exc, POP_KEYS + ("value_investors, trend_followers",))
    invalid = {k for k, (ok, _) in drawn.items() if not ok}
    # Only a parameter drawn outside the valid set may be blamed (rng: a lag range without it).
    assert _blamed(name) & (invalid | {"rng"}), (name, invalid, str(exc))


@SETTINGS
@given(st.fixed_dictionaries({
    "value_investors": maybe(st.integers(1, 3), "value_investors"),
    "trend_followers": maybe(st.integers(0, 3), "trend_followers"),
    "capital": maybe(st.floats(0, 0.3), "capital"),
    "activity": maybe(st.floats(0, 1), "activity"),
    "lag": maybe(st.integers(1, 5), "lag"),
    "liquidity": maybe(st.floats(0.5, 10), "liquidity"),
    "value_noise": maybe(st.floats(0, 1), "value_noise"),
    "price_noise": maybe(st.floats(0, 1), "price_noise"),
    "rng": maybe(st.integers(0, 2**32), "rng"),
}))
def test_farmer_model_constructor_valid_or_named_value_error(drawn):
    from market import FarmerModel

    kwargs = {k: v for k, (_, v) in drawn.items()}
    model, exc = _run(lambda: FarmerModel(kwargs["value_investors"], kwargs["trend_followers"],
                                          **{k: v for k, v in kwargs.items()
                                             if k not in ("value_investors",
                                                          "trend_followers")}))
    if exc is None:
        _check_population(model.population, kwargs)
        return
    name = _named(exc, tuple(drawn) + ("value_investors, trend_followers",))
    invalid = {k for k, (ok, _) in drawn.items() if not ok}
    assert _blamed(name) & (invalid | {"rng"}), (name, invalid, str(exc))


# ----------------------------------------------------------------------------- analysis

def _series(seed, n, scale):
    return np.random.default_rng(seed).standard_t(3, n) * scale


series = mostly(
    st.builds(_series, st.integers(0, 10**6), st.integers(0, 400),
              st.sampled_from([1.0, 1e-300, 1e-200, 1e150, 1e200, 1e300, 3e-5])),
    st.one_of(hnp.arrays(np.float64, st.integers(0, 40)),  # NaN, inf, subnormals, ties
              arrays, st.lists(scalars, max_size=8), scalars),
    one_in=3,
)
small_ints = mostly(st.integers(1, 60),
                    st.one_of(st.integers(-2, 0), huge_ints, st.booleans(), odd_floats,
                              st.none()), one_in=3)
exponents = mostly(st.sampled_from([1.0, 2.0, 0.5, 3.0]),
                   st.one_of(odd_floats, st.booleans(), st.integers(-1, 5), st.none()), 3)


def _outcome(fn, names, *args, **kwargs):
    res, exc = _run(fn, *args, **kwargs)
    if exc is not None:
        _named(exc, names)
    return res


@SETTINGS
@given(series, small_ints, st.sampled_from(["abs", "upper", "lower", "both", None]),
       st.one_of(st.none(), st.integers(0, 3)), st.one_of(st.integers(2, 30), small_ints))
def test_tail_estimators(x, k, tail, rng, n_boot):
    names = ("x", "k", "tail", "rng", "n_boot", "method", "epsilon")
    res = _outcome(tail_index, names, x, tail=tail, k=k, rng=rng, n_boot=n_boot,
                   method="sqrt" if rng is None else "double_bootstrap")
    if res is not None:
        assert res.alpha > 0 and not math.isnan(res.stderr)
    est = _outcome(hill_estimator, ("x", "k", "tail"), x, k, tail=tail)
    if est is not None:
        assert est > 0
    alt = _outcome(alternative_hill, ("x", "thetas", "tail"), x, tail=tail)
    if alt is not None:
        assert not np.any(np.isnan(alt.alpha))


@SETTINGS
@given(series, small_ints, exponents, st.booleans())
def test_correlations(x, nlags, q, absolute):
    acf = _outcome(autocorrelation, ("x", "nlags", "q"), x,
                   None if isinstance(nlags, float) else nlags, absolute=absolute, q=q)
    if acf is not None:
        assert np.all(np.isfinite(acf.acf)) and acf.acf[0] == pytest.approx(1.0)
    for fn in (cumulative_variance, generalized_correlation):
        res = _outcome(fn, ("x", "q", "taus", "n"), x, q=1.0 if q is None else q)
        if res is not None:
            values = res.delta if fn is cumulative_variance else res.c
            assert np.all(np.isfinite(values))


@SETTINGS
@given(mostly(st.integers(1, 2000), small_ints, 4),
       mostly(st.one_of(st.floats(0, 1), st.sampled_from([1e-300, 5e-324, 1 - 1e-16])),
              st.one_of(odd_floats, st.booleans()), 4),
       mostly(st.one_of(st.floats(0, 20), st.sampled_from([1e300, 1e-300])),
              st.one_of(odd_floats, st.booleans()), 4),
       mostly(st.integers(1, 12), small_ints, 4))
def test_kesten(n, p, alpha, k_max):
    res = _outcome(kesten_exponent, ("n", "p", "alpha", "k_max", "n, p, alpha"),
                   n, p, alpha, k_max=k_max)
    if res is not None:
        assert res.mu > 0 and not np.any(np.isnan(res.moments))
    m = _outcome(binomial_moment, ("k", "n", "p"), alpha, n, p)
    if m is not None:
        assert m >= 0


@SETTINGS
@given(series, st.one_of(st.none(), small_ints))
def test_adf(x, lags):
    res = _outcome(adf_test, ("x", "lags"), x, lags)
    if res is not None:
        assert math.isfinite(res.statistic)


@settings(SETTINGS, max_examples=60)
@given(mostly(st.builds(_series, st.integers(0, 10**6), st.integers(100, 1200),
                        st.sampled_from([1.0, 1e-300, 1e300])), series, 4),
       mostly(st.sampled_from([(1, 2), (1, 5), (1, 2, 5), (1, 10, 100)]),
              st.sampled_from([(2.5,), (True,), (0,), (), (10**30,)]), 4),
       mostly(st.one_of(st.none(), st.integers(10, 40)), small_ints, 4))
def test_stylized_facts(r, horizons, tail_k):
    names = ("r", "lags", "vol_lags", "horizons", "rng", "k", "tail_k")
    res = _outcome(stylized_facts, names, r, horizons=horizons, rng=1, tail_k=tail_k,
                   vol_lags=(1, 2, 5), lags=(1, 2))
    if res is not None:
        assert math.isfinite(res.std) and res.std > 0
