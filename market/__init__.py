"""The market: the Farmer model of explicit agents, its populations, its sampler, and what
iterates the model for its analysis (Lyapunov exponents, Kesten's exponent, long runs).

Everything a user needs is here: ``from market import FarmerModel, Reinvest, Run,
read_series, largest_lyapunov``. The trader classes of :mod:`agents` are here too, so that
``import market`` alone builds any market. ``import market`` stays cheap: the names whose
modules are not needed to build and run a model (the Lyapunov iteration, checkpoints, the
series store, Kesten's exponent) are imported on first use.
"""

from importlib import import_module

from agents import (
    Contrarian,
    LinearTrader,
    MarketMaker,
    Trader,
    TrendFollower,
    ValueInvestor,
)

from .capital import ConstantCapital, Reinvest
from .model import (DEFAULT_DIVERGENCE_THRESHOLD, ENGINES, FarmerModel, MarketDivergence,
                    ModelStateLost)
from .population import MAX_LAG, Population, as_generator, build_population
from .sampler import ActivationSampler

#: Public names whose module is imported on first use: ``name -> submodule``.
_LAZY = {
    "largest_lyapunov": "lyapunov",
    "capital_curve": "lyapunov",
    "activity_curve": "lyapunov",
    "lyapunov_spectrum": "lyapunov",
    "critical_capital": "lyapunov",
    "critical_activity": "lyapunov",
    "kesten_exponent_of": "kesten",
    "Run": "checkpoint",
    "RunInterrupted": "checkpoint",
    "read_series": "store",
    "SeriesFrame": "store",
}

__all__ = sorted([
    "ActivationSampler", "ConstantCapital", "Contrarian", "DEFAULT_DIVERGENCE_THRESHOLD",
    "ENGINES", "FarmerModel", "LinearTrader", "MAX_LAG", "MarketDivergence", "MarketMaker",
    "ModelStateLost",
    "Population", "Reinvest", "Trader", "TrendFollower", "ValueInvestor", "as_generator",
    "build_population", *_LAZY,
])


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
