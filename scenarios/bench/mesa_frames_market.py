"""The market as a mesa-frames user would write it: a Polars agent set, vectorised steps.

mesa-frames (``pip install mesa-frames``; 0.1.0a0 is its release on PyPI) is the Mesa-based
alternative a user would try for speed: agents are rows of a Polars DataFrame and a step is a
few vectorised expressions over all of them. It pins ``numpy~=1.26``, so it cannot be
installed beside this package's default numpy 2 environment; in a venv with numpy 1.26 both
install (this package supports numpy >= 1.26). This module imports nothing of ours and only
imports mesa-frames when run, so it can time the mesa-frames model in such a venv:

    python -m scenarios.bench.mesa_frames_market 10000 2000   # traders, steps

It prints microseconds a step (median of three runs, with their range), and beside it, timed
in the same process and interleaved with it, the same market (same ``n``, capital, activity
and lags law) on this package's compiled and agent engines (``market.FarmerModel``), with the
ratios. The market is the paper's critical
population (half value investors, half trend followers of lags uniform on 1..100, capital c
and activity p), with the same order rules and impact function as ``docs/model.md``; its
activity draws are one uniform number per trader and step (the natural vectorised Bernoulli),
not the engine's gap sampler, so its series differs from the engine's; the cost per step is
what is compared.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

__all__ = ["build", "time_steps"]


def build(n: int, capital: float | None = None, activity: float = 0.01, seed: int = 1):
    """A mesa-frames model of ``n`` traders (half of each kind), as its users write models.

    ``capital`` defaults to ``800 / n`` (0.08 at 10^4 traders): the expected active capital,
    and so the distance to the critical point, is then the same at every ``n``."""
    capital = 800.0 / n if capital is None else capital
    import polars as pl
    from mesa_frames import AgentSetPolars, ModelDF

    class Traders(AgentSetPolars):
        def __init__(self, model, n):
            super().__init__(model)
            rng = model.random
            half = n // 2
            self.add(pl.DataFrame({
                "unique_id": np.arange(n),
                "value": np.arange(n) < half,
                "capital": np.full(n, capital),
                "activity": np.full(n, activity),
                "lag": np.concatenate([np.zeros(half, dtype=np.int64),
                                       rng.integers(1, 101, n - half)]),
                "holdings": np.zeros(n),
                "cash": np.zeros(n),
            }))

        def step(self):
            m = self.model
            n = m.steps
            r, eta = m.returns[n], m.eta_history[n]
            df = self.agents
            active = m.random.random(len(df)) < df["activity"].to_numpy()
            back = n - df["lag"].to_numpy()
            past = np.where(back >= 1, m.returns[np.maximum(back, 0)], 0.0)
            orders = (pl.when(pl.col("value"))
                      .then(-pl.col("capital") * (r - eta))
                      .otherwise(pl.col("capital") * (r - pl.Series(past))))
            df = df.with_columns(order=pl.when(pl.Series(active)).then(orders).otherwise(0.0))
            net = float(df["order"].sum())
            ret = net / m.liquidity
            m.price += ret
            m.steps += 1
            m.returns[m.steps] = ret
            m.eta_history[m.steps] = m.value_noise * m.random.standard_normal()
            self.agents = df.with_columns(
                holdings=pl.col("holdings") + pl.col("order"),
                cash=pl.col("cash") - pl.col("order") * m.price).drop("order")

    class Market(ModelDF):
        def __init__(self, n, steps_max):
            super().__init__(seed=seed)
            self.random = np.random.default_rng(seed)
            self.liquidity, self.value_noise, self.price = 1.0, 0.1, 0.0
            self.steps = 0
            self.returns = np.zeros(steps_max + 1)
            self.eta_history = np.zeros(steps_max + 1)
            self.agents += Traders(self, n)

        def step(self):
            self.agents.do("step")

    return Market, n


def time_steps(n: int, steps: int, repeats: int = 3) -> float:
    """Median microseconds a step of the mesa-frames market over ``repeats`` runs."""
    make, _ = build(n)
    times = []
    for _ in range(repeats):
        model = make(n, steps)
        model.step()  # first step outside the timing (lazy set-up)
        t0 = time.perf_counter()
        for _ in range(steps - 1):
            model.step()
        times.append((time.perf_counter() - t0) / (steps - 1) * 1e6)
    return statistics.median(times)


def _engine_steps(n: int, steps: int, engine: str, activity: float = 0.01,
                  seed: int = 1) -> float:
    """Microseconds a step of the same market on one of this package's engines."""
    from market import FarmerModel

    capital = 800.0 / n
    model = FarmerModel(n // 2, n - n // 2, capital=capital, activity=activity, lag=(1, 100),
                        rng=seed)
    model.run(1, engine=engine, progress=False)  # compilation or cache load outside the timing
    t0 = time.perf_counter()
    model.run(steps - 1, engine=engine, progress=False)
    return (time.perf_counter() - t0) / (steps - 1) * 1e6


def compare(n: int, steps: int, repeats: int = 3, engine_steps: int | None = None) -> dict:
    """Median and range of microseconds a step for mesa-frames and both engines, interleaved
    (one repeat of each in turn), and the ratios of the medians."""
    engine_steps = max(steps, 100 * steps if engine_steps is None else engine_steps)
    times = {"mesa-frames": [], "agents": [], "compiled": []}
    for _ in range(repeats):
        times["mesa-frames"].append(time_steps(n, steps, repeats=1))
        times["agents"].append(_engine_steps(n, max(steps, 10 * steps), "agents"))
        times["compiled"].append(_engine_steps(n, engine_steps, "compiled"))
    out = {name: (statistics.median(v), min(v), max(v)) for name, v in times.items()}
    for name in ("agents", "compiled"):
        out[f"mesa-frames / {name}"] = out["mesa-frames"][0] / out[name][0]
    return out


if __name__ == "__main__":
    traders = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
    count = int(sys.argv[2]) if len(sys.argv) > 2 else 1_000
    result = compare(traders, count)
    for name in ("mesa-frames", "agents", "compiled"):
        med, lo, hi = result[name]
        print(f"{name:<12} {traders} traders: {med:10.2f} us/step [{lo:.2f}-{hi:.2f}]")
    for name in ("agents", "compiled"):
        print(f"mesa-frames / {name}: {result[f'mesa-frames / {name}']:.1f}x")
