"""The lyapunov scenario's grid halves, each in one task, equal their points one by one, to the
bit."""

import numpy as np

from scenarios.critical import CRITICAL
from scenarios.lyapunov import grid_half, grid_point

PARAMS = {**CRITICAL, "value_investors": 300, "trend_followers": 300,
          "capital": CRITICAL["capital"] * 1e4 / 600}
LAGS = list(np.random.default_rng(1).integers(1, 20, 300))


def test_the_capital_grid_in_one_task_equals_its_points():
    caps = [0.5 * PARAMS["capital"], PARAMS["capital"], 1.5 * PARAMS["capital"]]
    rows = grid_half(300, 300, LAGS, PARAMS, "capital", caps, 3000, 77)
    assert rows == [grid_point(300, 300, LAGS, PARAMS, "capital", c, 3000, 77) for c in caps]


def test_the_activity_grid_in_one_task_equals_its_points():
    acts = [0.5 * PARAMS["activity"], PARAMS["activity"], 1.5 * PARAMS["activity"]]
    rows = grid_half(300, 300, LAGS, PARAMS, "activity", acts, 3000, 77)
    assert rows == [grid_point(300, 300, LAGS, PARAMS, "activity", p, 3000, 77) for p in acts]
