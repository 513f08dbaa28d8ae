"""The lyapunov scenario's capital grid in one task equals its points one by one, to the bit."""

import numpy as np

from scenarios.critical import CRITICAL
from scenarios.lyapunov import grid_capitals, grid_point


def test_the_capital_grid_in_one_task_equals_its_points():
    params = {**CRITICAL, "value_investors": 300, "trend_followers": 300,
              "capital": CRITICAL["capital"] * 1e4 / 600}
    lags = list(np.random.default_rng(1).integers(1, 20, 300))
    caps = [0.5 * params["capital"], params["capital"], 1.5 * params["capital"]]
    rows = grid_capitals(300, 300, lags, params, caps, 3000, 77)
    assert rows == [grid_point(300, 300, lags, params, "capital", c, 3000, 77) for c in caps]
