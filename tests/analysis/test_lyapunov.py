"""analysis.lyapunov: the estimators, on numbers made here (no market involved)."""

import math

import numpy as np
import pytest

from analysis.lyapunov import (
    batch_plan,
    batch_statistics,
    expand_bracket,
    growth_result,
    spectrum_result,
    zero_crossing,
)


def test_batch_plan_splits_steps_into_equal_batches():
    steps, batches, transient, ends = batch_plan(1003, 10, None, 5)
    assert (steps, batches, transient) == (1003, 10, 50)
    assert ends[-1] == 1003 and ends.size == 10
    assert set(np.diff(np.r_[0, ends])) <= {100, 101}
    for bad, match in [((0, None, None, 1), "steps"), ((10, 11, None, 1), "batches"),
                       ((10, 2, -1, 1), "transient"), ((10.0, 2, 0, 1), "steps")]:
        with pytest.raises(ValueError, match=match):
            batch_plan(*bad)


def test_growth_at_a_known_rate_gives_that_exponent_and_a_zero_error():
    # log ||x_t|| = -0.25 t exactly: every batch has exponent -0.25, the spread is 0.
    _, _, _, ends = batch_plan(1000, 10, 0, 1)
    checkpoints = np.union1d(np.arange(100, 1001, 100), ends)
    res = growth_result(-0.25 * checkpoints, checkpoints, ends, -1, transient=0, dimension=1,
                        renormalize_every=100)
    assert res.exponent == pytest.approx(-0.25, rel=1e-15)
    assert res.stderr == pytest.approx(0.0, abs=1e-15)
    assert res.batches == 10 and not res.collapsed


def test_growth_with_noise_gives_the_batch_means_error_of_iid_increments():
    rng = np.random.default_rng(0)
    steps, batches = 100_000, 100
    _, _, _, ends = batch_plan(steps, batches, 0, 1)
    increments = rng.normal(-0.01, 1.0, steps)
    cum = np.cumsum(increments)[ends - 1]
    res = growth_result(cum, ends, ends, -1, transient=0, dimension=1, renormalize_every=1000)
    # i.i.d. increments of sd 1: the error of the mean is 1 / sqrt(steps); the batch-means
    # estimate of it has a relative error of about 1 / sqrt(2 (batches - 1)) = 7%.
    assert res.stderr == pytest.approx(1 / math.sqrt(steps), rel=4 / math.sqrt(2 * batches))
    assert abs(res.exponent + 0.01) <= 4 / math.sqrt(steps)


def test_a_collapsed_vector_is_minus_infinity_not_nan():
    ends = np.array([5, 10])
    res = growth_result(np.array([-1.0, -math.inf]), ends, ends, 7, transient=0, dimension=2,
                        renormalize_every=5)
    assert res.exponent == -math.inf and res.collapsed and res.collapse_step == 7
    assert "collapsed" in res.to_dict() and res.to_dict()["exponent"] is None


def test_spectrum_result_divides_each_batch_by_its_length():
    ends = np.array([10, 20, 30])
    sums = np.array([[-1.0, -3.0], [-1.0, -3.0], [-1.0, -3.0]])
    res = spectrum_result(sums, ends, transient=0, dimension=2, reorthonormalize_every=1)
    np.testing.assert_allclose(res.exponents, [-0.1, -0.3])
    np.testing.assert_allclose(res.stderr, [0.0, 0.0], atol=1e-15)


def test_batch_statistics_is_nan_where_undefined():
    assert all(math.isnan(v) for v in batch_statistics([1.0]))
    se, lag1 = batch_statistics([1.0, 2.0, 3.0, 4.0])
    assert se == pytest.approx(np.std([1, 2, 3, 4], ddof=1) / 2)
    assert lag1 == pytest.approx(0.25)  # sum of lagged products / sum of squares: 1.25 / 5


class _Line:
    """lambda(x) = slope (x - root) with a fixed 'standard error': a curve with a known root."""

    def __init__(self, root, slope, se):
        self.root, self.slope, self.se, self.calls = root, slope, se, 0

    def __call__(self, x):
        self.calls += 1
        ends = np.array([100])
        res = growth_result(np.array([100 * self.slope * (x - self.root)]), ends, ends, -1,
                            transient=0, dimension=1, renormalize_every=100)
        from dataclasses import replace

        return replace(res, stderr=self.se)


def test_zero_crossing_finds_the_root_slope_and_delta_method_error():
    line = _Line(root=0.0837, slope=2.0, se=1e-4)
    res = zero_crossing("capital", line, (0.04, 0.12), lo_limit=0.0, seed=11)
    assert res.value == pytest.approx(0.0837, abs=1e-6)
    assert res.slope == pytest.approx(2.0, rel=1e-9)
    assert res.stderr == pytest.approx(1e-4 / 2.0, rel=1e-6)
    assert res.seed == 11 and res.population is None
    assert len(res.evaluations) == line.calls
    assert res.to_dict()["evaluations"][0]["capital"] == 0.04


def test_zero_crossing_refuses_a_bracket_without_a_sign_change():
    with pytest.raises(ValueError, match="does not change sign"):
        zero_crossing("capital", _Line(0.5, 1.0, 0.0), (0.6, 0.9), lo_limit=0.0)
    with pytest.raises(ValueError, match="bracket: expected"):
        zero_crossing("activity", _Line(0.5, 1.0, 0.0), (0.2, 1.5), lo_limit=0.0, hi_limit=1.0)
    with pytest.raises(ValueError, match="default_bracket"):
        zero_crossing("capital", _Line(0.5, 1.0, 0.0))


def test_expand_bracket_searches_outwards_by_factors_of_four():
    lo, hi = expand_bracket(lambda x: x - 10.0, 0.1, "capital")
    assert lo < 10 <= hi and hi / lo == 4
    with pytest.raises(ValueError, match="no sign change"):
        expand_bracket(lambda x: -1.0, 1.0, "capital", hi_limit=100.0)
