"""A compiled rule that raises inside the compiled engine: the model says its state is lost
and refuses to go on or to be saved (``market.ModelStateLost``), rather than stepping on from
a book and a generator that are ahead of its step count."""

import pytest

from market import FarmerModel, ModelStateLost

from ._strategies import Fragile


def fragile_market(at: float) -> FarmerModel:
    model = FarmerModel(20, 20, capital=0.02, activity=0.2, lag=(1, 5), rng=3)
    Fragile(model, 0.01, 1.0, at=at)  # active at every step: the rule runs at step `at` + 1
    return model


def test_a_rule_raising_in_the_compiled_engine_loses_the_state_and_says_so():
    model = fragile_market(40.0)
    model.run(10, engine="compiled")  # a first call that returns: nothing lost
    with pytest.raises(ModelStateLost, match="ZeroDivisionError") as err:
        model.run(100, engine="compiled")
    assert isinstance(err.value.__cause__, ZeroDivisionError)
    assert "steps 11 to" in str(err.value)
    for go_on in (lambda: model.run(1, engine="compiled"), lambda: model.run(1, engine="agents"),
                  model.step, model.state):
        with pytest.raises(ModelStateLost, match="state is lost"):
            go_on()


def test_the_same_market_without_the_fault_runs_on_and_saves():
    model = fragile_market(10_000.0)
    model.run(100, engine="compiled")
    model.run(1, engine="agents")
    model.step()
    meta, _ = model.state()
    assert meta["steps"] == model.steps == 102


def test_the_python_engine_raises_the_rule_s_own_error_where_it_happens():
    # There the rule runs in Python, before any fill of its step: the error is the rule's.
    model = fragile_market(40.0)
    with pytest.raises(ZeroDivisionError):
        model.run(100, engine="python")
    assert model.steps == 40
