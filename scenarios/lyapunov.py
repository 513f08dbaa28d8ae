"""The largest Lyapunov exponent against capital and activity, and the critical point.

Paper section 2.5 (``docs/model.md``, "Both kinds"): the critical point is where the largest
Lyapunov exponent of the random companion map crosses zero. The grid varies the common
capital and the common activity around the paper's values for one draw of the lags; the
zero crossings ``c*`` (at the paper's ``p``) and ``p*`` (at the paper's ``c``) are searched
for ``lag_draws`` independent draws, and reported as the mean and the standard error between
draws, which holds both the spread between lag draws and the noise within each search.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from market.io import write_frame
from market.lyapunov import (
    activity_curve,
    capital_curve,
    critical_activity,
    critical_capital,
    largest_lyapunov,
)
from market.population import build_population

from .common import (
    FIGURE_LOCK,
    ScenarioResult,
    Timer,
    bar,
    check_sizes,
    fmt,
    map_tasks,
    mean_and_stderr,
    pyplot,
    save_figure,
)
from .critical import CRITICAL

__all__ = ["LyapunovScenario", "lyapunov"]


@dataclass(frozen=True, eq=False, kw_only=True)
class LyapunovScenario(ScenarioResult):
    """lambda_1 on a grid of capital and activity, and the zero crossings over lag draws.

    Attributes
    ----------
    steps, seed : int
    grid : list of dict
        ``{"vary", "value", "exponent", "stderr"}`` per grid point.
    critical_capital, critical_capital_stderr : float
        Mean of ``c*`` over lag draws and its standard error between draws (with one draw:
        that search's delta-method error).
    critical_capital_draws : list of dict
    critical_activity, critical_activity_stderr : float
    critical_activity_draws : list of dict
    search_errors : list of dict
        Searches that found no sign change inside the grid's range: ``{"draw", "message"}``.
        They are evidence (the zero crossing of that draw lies outside the range), counted
        by the claims, never dropped silently.
    """

    name = "lyapunov"

    steps: int
    seed: int
    grid: list
    critical_capital: float
    critical_capital_stderr: float
    critical_capital_draws: list
    critical_activity: float
    critical_activity_stderr: float
    critical_activity_draws: list
    search_errors: list


def _across(found):
    values = [f.value for f in found]
    if len(values) >= 2:
        m = mean_and_stderr(values)
        return m.mean, m.stderr
    return (values[0], found[0].stderr) if values else (float("nan"), float("nan"))


def grid_point(nv: int, nt: int, lags: list, params: dict, kind: str, x: float, steps: int,
               seed: int) -> dict:
    """lambda_1 with the common ``kind`` (capital or activity) set to ``x`` (a task)."""
    kw = dict(capital=params["capital"], activity=params["activity"])
    kw[kind] = float(x)
    pop = build_population(nv, nt, lag=lags, liquidity=params["liquidity"], **kw)
    res = largest_lyapunov(pop, steps=steps, rng=seed)
    return {"vary": kind, "value": float(x), "exponent": res.exponent, "stderr": res.stderr}


#: The curve that evaluates one half of the grid on common random numbers, by what it varies.
_CURVES = {"capital": capital_curve, "activity": activity_curve}


def grid_half(nv: int, nt: int, lags: list, params: dict, kind: str, values: list, steps: int,
              seed: int) -> list:
    """One half of the grid in one task: :func:`grid_point` at every value of ``kind``
    (capital or activity), to the bit, with what the common seed's points share drawn once:
    the active sets along capital (:func:`market.lyapunov.capital_curve`), the exponentials
    they are drawn from along activity (:func:`market.lyapunov.activity_curve`)."""
    pop = build_population(nv, nt, lag=lags, liquidity=params["liquidity"],
                           capital=params["capital"], activity=params["activity"])
    return [{"vary": kind, "value": float(x), "exponent": res.exponent, "stderr": res.stderr}
            for x, res in zip(values, _CURVES[kind](pop, values, steps=steps, rng=seed))]


def search(nv: int, nt: int, lags: list, params: dict, steps: int, rng, caps: tuple,
           acts: tuple):
    """``(c*, p*, error)`` for one lag draw: the zero crossings inside the brackets (a task)."""
    try:
        found_c = critical_capital(nv, nt, params["activity"], lags,
                                   liquidity=params["liquidity"], steps=steps, rng=rng,
                                   bracket=caps)
        found_p = critical_activity(nv, nt, params["capital"], lags,
                                    liquidity=params["liquidity"], steps=steps, rng=rng,
                                    bracket=acts)
    except ValueError as exc:  # no sign change inside the grid's range
        return None, None, str(exc)
    return found_c, found_p, None


def lyapunov(out=None, steps: int = 500_000, seed: int = 2004, points: int = 9,
             lag_draws: int = 3, quiet: bool = False, executor=None,
             **overrides) -> LyapunovScenario:
    """lambda_1 against capital and activity; ``c*`` and ``p*`` over ``lag_draws`` lag draws.

    ``executor`` (a ``distributed.Client`` or a ``concurrent.futures`` executor) evaluates the
    grid points and the searches in parallel; the numbers are the same to the bit.
    """
    check_sizes(steps)
    check_sizes(seeds=points)
    check_sizes(seeds=lag_draws)
    timer = Timer()
    params = {**CRITICAL, **overrides}
    nv, nt = params["value_investors"], params["trend_followers"]
    draw_seeds = np.random.SeedSequence(seed).spawn(lag_draws)

    def lags_of(d):
        return build_population(nv, nt, capital=params["capital"], activity=params["activity"],
                                lag=params["lag"], liquidity=params["liquidity"],
                                rng=np.random.default_rng(draw_seeds[d])).lag[nv:].tolist()

    draws = [lags_of(d) for d in range(lag_draws)]
    caps = np.linspace(0.5 * params["capital"], 1.5 * params["capital"], points)
    acts = np.linspace(0.5 * params["activity"], min(1.0, 1.5 * params["activity"]), points)
    progress = bar(2 + lag_draws, quiet, "lyapunov", unit="task")
    # Common random numbers along the grid: the same seed at every point. Along capital the
    # active sets are then the same, and along activity the exponentials they are drawn
    # from: one task for each half draws them once for all its points.
    grid_seed = int(np.random.default_rng(draw_seeds[0]).integers(2**63 - 1))
    tasks = [(grid_half, (nv, nt, draws[0], params, kind, [float(x) for x in values], steps,
                          grid_seed)) for kind, values in (("capital", caps), ("activity", acts))]
    tasks += [(search, (nv, nt, draws[d], params, steps,
                        np.random.default_rng(draw_seeds[d].spawn(1)[0]),
                        (float(caps[0]), float(caps[-1])), (float(acts[0]), float(acts[-1]))))
              for d in range(lag_draws)]
    # The searches (several seconds each) ahead of the grid's shorter tasks: on a shared
    # cluster the scenario then ends with shorter tasks, not with a search started late.
    done = map_tasks(executor, _call, tasks, progress, priority=[1, 1] + [3] * lag_draws)
    if progress is not None:
        progress.close()
    rows = done[0] + done[1]
    found = done[2:]
    draws_ok = [d for d, (_, _, err) in enumerate(found) if err is None]
    found_c = [found[d][0] for d in draws_ok]
    found_p = [found[d][1] for d in draws_ok]
    errors = [{"draw": d, "message": err} for d, (_, _, err) in enumerate(found)
              if err is not None]
    c_mean, c_se = _across(found_c)
    p_mean, p_se = _across(found_p)
    result = LyapunovScenario(
        parameters=params, steps=steps, seed=seed, grid=rows,
        critical_capital=c_mean, critical_capital_stderr=c_se,
        critical_capital_draws=[{"draw": d, "value": f.value, "stderr": f.stderr}
                                for d, f in zip(draws_ok, found_c)],
        critical_activity=p_mean, critical_activity_stderr=p_se,
        critical_activity_draws=[{"draw": d, "value": f.value, "stderr": f.stderr}
                                 for d, f in zip(draws_ok, found_p)],
        search_errors=errors)
    if out is not None:
        with FIGURE_LOCK:
            result = replace(result, figures=_figures(Path(out), result, len(found_c)))
    result = replace(result, wall_seconds=timer.elapsed)
    if out is not None:
        result.write_summary(out)
    return result


def _call(func, args):
    return func(*args)


def _figures(out: Path, result: LyapunovScenario, draws: int) -> tuple:
    params = result.parameters
    table = pd.DataFrame(result.grid)
    write_frame(out / "lyapunov_grid.csv", table.set_index(["vary", "value"]))
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, kind, crit, paper_val in (
            (axes[0], "capital", (result.critical_capital, result.critical_capital_stderr),
             params["capital"]),
            (axes[1], "activity", (result.critical_activity, result.critical_activity_stderr),
             params["activity"])):
        t = table[table["vary"] == kind]
        ax.errorbar(t["value"], t["exponent"], yerr=2 * t["stderr"], fmt="o-", ms=3,
                    label="lambda_1 +- 2 se")
        ax.axhline(0, color="0.5", lw=0.8)
        if np.isfinite(crit[0]):
            ax.axvline(crit[0], color="C3", ls="--",
                       label=f"zero crossing {fmt(crit[0], crit[1], 4)} ({draws} lag draws)")
        ax.axvline(paper_val, color="C2", ls=":", label=f"paper {paper_val:g}")
        ax.set_xlabel(kind)
        ax.set_ylabel("largest Lyapunov exponent")
        ax.legend(fontsize=8)
    fig.suptitle(f"Critical population N_v = N_tf = {params['value_investors']}, lags "
                 f"{params['lag']}; {result.steps:,} steps per point, common random numbers",
                 fontsize=9)
    return (save_figure(fig, out / "lyapunov_vs_parameters.png"),)
