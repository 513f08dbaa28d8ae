"""The market: the Farmer model of explicit agents, its populations and its sampler."""

from .model import DEFAULT_DIVERGENCE_THRESHOLD, FarmerModel, MarketDivergence
from .population import Population, as_generator, build_population
from .sampler import ActivationSampler

__all__ = [
    "ActivationSampler",
    "DEFAULT_DIVERGENCE_THRESHOLD",
    "FarmerModel",
    "MarketDivergence",
    "Population",
    "as_generator",
    "build_population",
]
