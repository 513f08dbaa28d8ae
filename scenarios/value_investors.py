"""Figure 1: the value-investor market, its simulated tail index against Kesten's ``mu``.

Paper section 2.4 and figure 1 (``docs/model.md``): 1000 value investors, ``p = 9.5e-3``,
``alpha = 0.1``. The alternative Hill plot of the simulated returns should show a plateau
near 2, Kesten's exponent. Each seed is an independent run; the verdict uses the mean over
seeds and the standard error between them. The plateau is judged on a stated range of ``k``
(:func:`analysis.tails.hill_plateau`: 400 to 1% of the sample), by the estimate's level and
its spread over that range in each run; the Hill estimate at the double bootstrap's ``k`` is
reported beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.kesten import kesten_exponent
from analysis.tails import (
    PLATEAU_K_FRACTION,
    PLATEAU_K_MIN,
    alternative_hill,
    ccdf,
    ccdf_plot,
    hill_plateau,
    tail_index,
)
from market.io import return_statistics, write_frame

from .common import (
    FIGURE_LOCK,
    ScenarioResult,
    Timer,
    bar,
    check_sizes,
    map_tasks,
    mean_and_stderr,
    pyplot,
    run_model,
    save_figure,
    spawn,
)

__all__ = ["VALUE_ONLY", "ValueInvestorsScenario", "value_investors"]

#: The paper's value-investor-only market (section 2.4, figure 1).
VALUE_ONLY = dict(value_investors=1000, trend_followers=0, capital=0.1, activity=9.5e-3,
                  liquidity=1.0, value_noise=0.1)

#: Fewer steps than this leave too few tail points for the Hill estimator's choice of k.
MIN_STEPS = 10_000


@dataclass(frozen=True, eq=False, kw_only=True)
class ValueInvestorsScenario(ScenarioResult):
    """Tail indices of independent value-investor runs and Kesten's prediction.

    Attributes
    ----------
    steps, seed : int
        Steps per run; the root seed the runs' generators are spawned from.
    kesten_mu : float
        Kesten's exponent for these parameters.
    runs : list of dict
        Per run: spawn index, steps, divergence, tail index, its stderr, k and its method,
        the plateau (``{"k_lo", "k_hi", "level", "spread"}``, None when the run is too short
        for the range), return statistics.
    tail_index_mean, tail_index_se : float
        Mean over runs and the standard error between runs.
    plateau_level_mean, plateau_level_se, plateau_spread_mean, plateau_spread_se : float
        The plateau's level (median of the estimate over the range) and spread (max - min),
        mean over runs and error between runs (NaN when no run is long enough).
    diverged_runs : int
    diverged : list of dict
        ``{"spawn_index", "step"}`` of each run that diverged.
    """

    name = "value-investors"

    steps: int
    seed: int
    kesten_mu: float
    runs: list
    tail_index_mean: float
    tail_index_se: float
    plateau_level_mean: float
    plateau_level_se: float
    plateau_spread_mean: float
    plateau_spread_se: float
    diverged_runs: int
    diverged: list

    @property
    def seeds(self) -> int:
        """How many independent runs were made."""
        return len(self.runs)


def one_run(params: dict, steps: int, j: int, model_rng, analysis_rng, keep: bool):
    """One independent run and its tail index (a task: it can run on any worker).

    A run that diverged has no tail index (its series ends in an explosion): its row says
    where it diverged, and the claims count it.
    """
    model, diverged = run_model(params, steps, model_rng)
    r = model.datacollector.series["ret"]  # a view: no copy of the other columns
    if diverged is not None:
        return {"spawn_index": j, "steps": int(r.size), "diverged": diverged,
                "tail_index": None, "stderr": None, "k": None, "k_method": None,
                "plateau": None}, None
    try:
        est = tail_index(r, rng=analysis_rng)
    except ValueError as exc:  # a series the estimator refuses: recorded, counted by the claims
        return {"spawn_index": j, "steps": int(r.size), "diverged": None,
                "unmeasurable": str(exc), "tail_index": None, "stderr": None, "k": None,
                "k_method": None, "plateau": None}, None
    try:
        p = hill_plateau(r)
        plateau = {"k_lo": p.k_lo, "k_hi": p.k_hi, "level": p.level, "spread": p.spread}
    except ValueError:  # too short for the stated range
        plateau = None
    row = {"spawn_index": j, "steps": int(r.size), "diverged": diverged,
           "tail_index": est.alpha, "stderr": est.stderr, "k": est.k,
           "k_method": est.method, "plateau": plateau, "returns": return_statistics(r)}
    return row, ((np.array(r), est) if keep else None)


def value_investors(out=None, steps: int = 4_000_000, seeds: int = 4, seed: int = 2001,
                    quiet: bool = False, executor=None, **overrides) -> ValueInvestorsScenario:
    """Run ``seeds`` independent markets of ``steps`` steps; estimate each run's tail index.

    ``executor`` (a ``distributed.Client`` or a ``concurrent.futures`` executor) runs the
    independent runs in parallel; the numbers are the same to the bit.
    """
    check_sizes(steps, seeds, min_steps=MIN_STEPS)
    timer = Timer()
    params = {**VALUE_ONLY, **overrides}
    mu = kesten_exponent(params["value_investors"], params["activity"],
                         params["capital"] / params["liquidity"]).mu
    progress = bar(seeds, quiet, "value-investors")
    done = map_tasks(executor, one_run,
                     [(params, steps, j, m, a, j == 0) for j, (m, a) in
                      enumerate(spawn(seed, seeds))], progress, priority=5)
    if progress is not None:
        progress.close()
    runs, first = [row for row, _ in done], done[0][1]
    tails = mean_and_stderr([x["tail_index"] for x in runs])
    flat = [x["plateau"] for x in runs if x["plateau"] is not None]
    level = mean_and_stderr([p["level"] for p in flat])
    spread = mean_and_stderr([p["spread"] for p in flat])
    figures = ()
    if out is not None and first is not None:
        with FIGURE_LOCK:
            figures = _figures(Path(out), params, mu, *first)
    result = ValueInvestorsScenario(
        parameters=params, steps=steps, seed=seed, kesten_mu=float(mu), runs=runs,
        tail_index_mean=tails.mean, tail_index_se=tails.stderr,
        plateau_level_mean=level.mean, plateau_level_se=level.stderr,
        plateau_spread_mean=spread.mean, plateau_spread_se=spread.stderr,
        diverged_runs=sum(x["diverged"] is not None for x in runs),
        diverged=[{"spawn_index": x["spawn_index"], "step": x["diverged"]["step"]}
                  for x in runs if x["diverged"] is not None], figures=figures,
        wall_seconds=timer.elapsed)
    if out is not None:
        result.write_summary(out)
    return result


def _figures(out: Path, params: dict, mu: float, r: np.ndarray, est) -> tuple:
    plt = pyplot()
    alt = alternative_hill(r)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    alt.plot(ax=ax, reference=mu, reference_label=f"Kesten mu = {mu:.3f}")
    k_hi = int(PLATEAU_K_FRACTION * r.size)
    if k_hi > PLATEAU_K_MIN:
        ax.axvspan(math.log(PLATEAU_K_MIN) / math.log(r.size), math.log(k_hi) / math.log(r.size),
                   color="0.85", zorder=0, label=f"plateau range k = {PLATEAU_K_MIN}..{k_hi}")
        ax.legend()
    ax.set_title(f"Alternative Hill plot, value investors only\n"
                 f"N={params['value_investors']}, p={params['activity']:g}, "
                 f"alpha={params['capital']:g}, {r.size:,} steps, first run")
    figs = [save_figure(fig, out / "fig1_alternative_hill.png")]
    write_frame(out / "fig1_alternative_hill.csv",
                pd.DataFrame({"theta": alt.theta, "k": alt.k, "alpha": alt.alpha})
                .set_index("theta"))
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    est.plot(ax=ax, logx=True)  # the axis of the points hill_plot.csv keeps
    ax.axhline(mu, color="C3", ls="--", lw=1, label=f"Kesten mu = {mu:.3f}")
    ax.legend()
    ax.set_title(f"Hill plot, value investors only (k chosen: {est.k})")
    figs.append(save_figure(fig, out / "hill_plot.png"))
    # The points the figure draws (log-spaced k, every k up to about 300), not every k: on
    # 4 x 10^6 steps that would be 1.3 million rows (34 MB, 2-4 s to write); the whole curve
    # is analysis.tails.hill_estimates of the returns.
    k, alpha = est.hill.drawn(logx=True)
    write_frame(out / "hill_plot.csv", pd.DataFrame({"k": k, "alpha": alpha}).set_index("k"))
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ccdf_plot(r, tail_fit=est, ax=ax)
    ax.set_title("Tail of |r|: empirical CCDF, fitted power law and a Gaussian")
    figs.append(save_figure(fig, out / "tail_ccdf.png"))
    values, prob = ccdf(r)
    # Points evenly spaced on the log axis from the largest value down, as the figure draws.
    pick = np.unique(np.round(np.geomspace(1, values.size, 2000)).astype(np.int64) - 1)
    write_frame(out / "tail_ccdf.csv", pd.DataFrame(
        {"abs_return": values[::-1][pick], "ccdf": prob[::-1][pick]}).set_index("abs_return"))
    return tuple(figs)
