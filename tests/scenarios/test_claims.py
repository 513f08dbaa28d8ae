"""scenarios.claims: each rule on inputs that must hold and inputs that must not."""

import math

import pytest

from scenarios.claims import (
    APPROX,
    CLAIMS,
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    NOT_MEASURED,
    PAPER,
    Measured,
    Verdict,
    close_to,
    consistent,
    equals,
    few_rejections,
    inside,
    positive,
    printed_digits,
)


def test_printed_digits():
    assert printed_digits([0.9500001, 0.99659751, 1.134781], PAPER["moments"],
                          PAPER["moments_digits"]).word == HOLDS
    assert printed_digits([0.956, 0.99659751, 1.134781], PAPER["moments"],
                          PAPER["moments_digits"]).word == FAILS


def test_equals_and_close_to():
    assert equals(2, 2).word == HOLDS and equals(3, 2).word == FAILS
    assert close_to(2.04, 2.0, 0.1).word == HOLDS
    assert close_to(2.2, 2.0, 0.1).word == FAILS


def test_consistent_uses_two_standard_errors_then_the_practical_tolerance():
    assert consistent(0.081, 0.001, 0.08).word == HOLDS            # 1 se
    assert consistent(0.0837, 0.0001, 0.08).word == FAILS          # 37 se, no tolerance
    assert consistent(0.0837, 0.0001, 0.08, 0.005).word == APPROX  # within half a digit
    assert consistent(0.09, 0.0001, 0.08, 0.005).word == FAILS
    assert consistent(0.08, math.nan, 0.08).word == NOT_MEASURED   # no error, no verdict


def test_inside_decides_on_the_mean_and_its_error():
    assert inside(3.0, 0.2, 2, 4).word == HOLDS
    assert inside(5.0, 0.2, 2, 4).word == FAILS
    assert inside(1.0, 0.2, 2, 4).word == FAILS
    assert inside(3.9, 0.2, 2, 4).word == INCONCLUSIVE
    # More runs never turn a mean well inside the range into a failure: only the error shrinks.
    assert inside(2.7, 0.01, 2, 4).word == HOLDS


def test_positive():
    assert positive(0.5, 0.01).word == HOLDS
    assert positive(0.01, 0.01).word == FAILS


def test_few_rejections_allows_what_chance_allows():
    assert few_rejections(0, 3).word == HOLDS
    assert few_rejections(1, 3).word == HOLDS     # P(>= 1 of 3 at 5%) = 14%: chance
    assert few_rejections(3, 3).word == FAILS
    assert few_rejections(8, 100).word == HOLDS   # 95% quantile of Binomial(100, 0.05) is 9
    assert few_rejections(20, 100).word == FAILS
    assert few_rejections(0, 0).word == NOT_MEASURED


def test_verdict_words_are_the_fixed_vocabulary():
    with pytest.raises(ValueError, match="word: expected one of"):
        Verdict("holds only roughly", "")


def test_a_claim_whose_quantity_is_missing_is_not_measured():
    claim = next(c for c in CLAIMS if c.key == "mu")
    m, v = claim.decide({})
    assert v.word == NOT_MEASURED and m.value is None
    tails = next(c for c in CLAIMS if c.key == "tails")
    assert tails.rule(Measured(3.0, 0.1, extra={"lower": (3.1, 0.1)})).word == HOLDS
    assert tails.rule(Measured(3.0, 0.1, extra={"lower": (5.0, 0.1)})).word == FAILS
    beta = next(c for c in CLAIMS if c.key == "beta")
    assert beta.rule(Measured(0.885, 0.02, extra={"predicted": 0.88,
                                                  "predicted_se": 0.005})).word == HOLDS
    assert beta.rule(Measured(0.6, 0.02, extra={"predicted": 0.88,
                                                "predicted_se": 0.005})).word == FAILS


def test_every_claim_names_the_papers_value():
    keys = [c.key for c in CLAIMS]
    assert len(keys) == len(set(keys))
    assert all(c.says and c.paper for c in CLAIMS)
