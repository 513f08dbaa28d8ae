"""Analysis of the model's output, as in Carvalho (2001): tails, Kesten's exponent,
correlations, cumulative absolute returns, Lyapunov exponents and stylized facts.

Functions take plain numpy arrays (and, where the population matters, a
:class:`market.population.Population`), so they serve any series, not only this model's.
"""
