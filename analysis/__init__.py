"""Analysis of a return series, as in Carvalho (2001): tails, Kesten's exponent, correlations,
cumulative absolute returns, Lyapunov estimators, stationarity tests and stylized facts.

This is the ground floor of the package: plain numpy, scipy and pandas on arrays and plain
parameter records. It imports nothing else of ours and not Mesa, so it serves any series, not
only this model's. What iterates the model itself (the companion map behind the Lyapunov
exponent, the activation draws behind a Monte Carlo Kesten exponent) lives in ``market``.
"""
