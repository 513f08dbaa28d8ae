"""Capital that follows profits: does the market organise itself to the critical point?

The paper assumes that the critical point is "the asymptotic state of a self-organizing
dynamics" and keeps capital constant. Here every trader reinvests its P&L
(:class:`market.capital.Reinvest`: ``c_i += rate * P&L_i`` every ``every`` steps, floored at
0), starting the paper's population (5000 + 5000, ``p = 0.01``, lags 1..100) below
(``c = 0.06``) and above (``c = 0.10``) its critical capital ``c*`` (searched on the lag draw
of each seed with :func:`market.lyapunov.critical_capital`, or given: ``python run.py paper``
gives its lyapunov scenario's estimate), and we watch the
largest Lyapunov exponent of the *frozen* population (the current capitals held fixed,
:func:`market.lyapunov.largest_lyapunov`) at checkpoints, with the capital of each kind and
the tail index and volatility clustering of the returns in the window before each checkpoint.

Each (capital, rate, seed) is an independent run (generators from
:func:`scenarios.common.spawn`; the same spawned pair for the same seed index across
conditions, so conditions differ by their parameters, not by their lag draws). Uncertainties
are standard errors between runs. A run that explodes (:class:`market.MarketDivergence`)
says so with its step, and keeps the checkpoints before it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.correlations import autocorrelation
from analysis.tails import hill_estimator, hill_k
from market import FarmerModel, MarketDivergence
from market.capital import Reinvest
from market.io import write_frame, write_text
from market.lyapunov import critical_capital, largest_lyapunov

from .claims import t_quantile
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
    spawn,
)

__all__ = ["POPULATION", "SelfOrganisationScenario", "self_organisation", "report_section",
           "write_report", "search_critical"]

#: The paper's population without its capital (section 2.5).
POPULATION = dict(value_investors=5000, trend_followers=5000, activity=0.01, lag=(1, 100),
                  liquidity=1.0, value_noise=0.1)

#: Default cap on one trader's capital: without one, a few winners' capitals grow without bound
#: (capital that follows profit is multiplicative) and blow the market up on their own.
DEFAULT_CAP = 0.15

#: Points of the thinned return series kept per run for the figure.
THIN = 4000


@dataclass(frozen=True, eq=False, kw_only=True)
class SelfOrganisationScenario(ScenarioResult):
    """Runs with reinvested capital and what they measured.

    Attributes
    ----------
    steps, seeds, seed, every, checkpoints, lyapunov_steps : int
        Steps per run, runs per condition, root seed, sweep period, checkpoints per run,
        measured steps of each lambda_1.
    capitals, rates : list of float
        Starting capital ``c`` and reinvestment rate of the conditions (their product).
    cap : float or None
    checkpoint_steps : list of int
        Steps at which each run is measured (0 is the starting population).
    critical_capital, critical_capital_stderr : float
        ``c*`` of the constant-capital market of this population: mean over the seeds' lag
        draws and the error between them (NaN when not searched).
    critical_capital_draws : list of dict
        ``{"spawn_index", "value", "stderr"}`` per lag draw searched (empty when given).
    critical_capital_source : str
        Where ``c*`` comes from.
    runs : list of dict
        Per run: condition, ``diverged`` (None or ``{"step", "message"}``), and per
        checkpoint ``lyapunov``, ``lyapunov_stderr``, ``capital_value``, ``capital_trend``,
        ``traders_value``, ``traders_trend``, ``capital_max`` (largest single capital),
        ``ruined``, ``tail_index``, ``vol_acf1``.
    conditions : list of dict
        Per condition, means over runs and between-run errors: ``lyapunov_start``,
        ``lyapunov_end`` (at the last checkpoint every run reached), ``drift`` (end minus
        start, per run), ``half_time`` (first checkpoint at which a run's lambda_1 has covered
        half its change), capital of each kind at the end, tail index and ``vol_acf1`` in the
        last window, ``diverged`` (runs), ``divergence_steps``.
    """

    name = "self-organisation"

    steps: int
    seeds: int
    seed: int
    every: int
    cap: float | None
    checkpoints: int
    lyapunov_steps: int
    capitals: list
    rates: list
    checkpoint_steps: list
    runs: list
    conditions: list
    critical_capital: float
    critical_capital_stderr: float
    critical_capital_draws: list
    critical_capital_source: str

    def condition(self, capital: float, rate: float) -> dict:
        """The aggregate of one condition."""
        for row in self.conditions:
            if row["capital"] == capital and row["rate"] == rate:
                return row
        raise KeyError((capital, rate))


def _window_stats(r: np.ndarray) -> tuple[float, float]:
    """Hill tail index of |r| at ``analysis.tails.hill_k(n)`` and lag-1 autocorrelation of |r|."""
    r = r[np.isfinite(r)]
    if r.size < 100 or np.ptp(r) == 0:
        return math.nan, math.nan
    k = hill_k(r.size)
    try:
        tail = hill_estimator(r, k)
    except ValueError:  # too few nonzero values in the tail
        tail = math.nan
    vol = float(autocorrelation(r, nlags=1, absolute=True).acf[1])
    return tail, vol


def one_run(params: dict, capital: float, rate: float, every: int, cap, steps: int,
            checkpoints: int, lyapunov_steps: int, j: int, model_rng, analysis_rng):
    """One run of one condition, measured at its checkpoints (a task: runs on any worker)."""
    model = FarmerModel(**params, capital=capital, rng=model_rng,
                        capital_rule=Reinvest(rate=rate, every=every, cap=cap))
    row = {"capital": capital, "rate": rate, "spawn_index": j, "diverged": None,
           "points": []}
    marks = np.linspace(0, steps, checkpoints + 1).round().astype(int).tolist()

    def measure(step, window):
        pop = model.population
        if pop.capital.sum() > 0:
            lyap = largest_lyapunov(pop, steps=lyapunov_steps, rng=analysis_rng)
            lam, lam_se = lyap.exponent, lyap.stderr
        else:  # everyone ruined: nothing moves the price any more
            lam, lam_se = -math.inf, math.nan
        alive = pop.capital > 0
        tail, vol = _window_stats(window)
        row["points"].append({
            "step": step, "lyapunov": lam, "lyapunov_stderr": lam_se,
            "capital_value": float(pop.capital[: pop.n_value].sum()),
            "capital_trend": float(pop.capital[pop.n_value:].sum()),
            "traders_value": int(alive[: pop.n_value].sum()),
            "traders_trend": int(alive[pop.n_value:].sum()),
            "capital_max": float(pop.capital.max()) if pop.n else 0.0,
            "ruined": model.capital_ledger.ruined, "tail_index": tail, "vol_acf1": vol,
        })

    # One allocation for the whole run: run() by pieces would grow the series by doubling,
    # copying them each time.
    model.datacollector.reserve(steps)
    measure(0, np.zeros(0))
    for lo, hi in zip(marks[:-1], marks[1:]):
        try:
            model.run(hi - lo, progress=False, engine="compiled")
        except MarketDivergence as exc:
            row["diverged"] = {"step": exc.step, "message": str(exc)}
            break
        r = model.datacollector.series["ret"]
        measure(hi, np.asarray(r[lo:hi]))
    r = np.asarray(model.datacollector.series["ret"])
    thin = max(1, r.size // THIN)
    return row, r[::thin].copy(), thin


def search_critical(params: dict, j: int, model_rng, analysis_rng, steps: int) -> dict:
    """``c*`` of the constant-capital market on seed ``j``'s lag draw (a task).

    The lags are those the runs of seed ``j`` draw (the same model generator builds the
    population); the search runs :func:`market.lyapunov.critical_capital` with ``steps``
    measured steps per evaluation.
    """
    pop = FarmerModel(**params, capital=0.0, rng=model_rng).population
    found = critical_capital(pop.n_value, pop.n_trend, params["activity"],
                             pop.lag[pop.n_value:].tolist(), liquidity=params["liquidity"],
                             steps=steps, rng=analysis_rng)
    return {"spawn_index": j, "value": found.value, "stderr": found.stderr}


def self_organisation(out=None, steps: int = 1_000_000, seeds: int = 4, seed: int = 2013,
                      capitals=(0.06, 0.10), rates=(0.001, 0.01), every: int = 100,
                      cap: float | None = DEFAULT_CAP, checkpoints: int = 10,
                      lyapunov_steps: int = 100_000, critical="search", quiet: bool = False,
                      executor=None, **overrides) -> SelfOrganisationScenario:
    """Run every (capital, rate) condition ``seeds`` times with reinvestment (module docstring).

    Parameters
    ----------
    out : path, optional
        Folder for the figures, their CSV and ``summary.json``.
    steps : int
        Steps per run (>= 1000).
    seeds : int
        Independent runs per condition.
    seed : int
        Root seed (:func:`scenarios.common.spawn`).
    capitals, rates : sequence of float
        Starting capital of every trader, reinvestment rates.
    every : int
        Sweep period ``K`` of :class:`market.capital.Reinvest`.
    cap : float, optional
        Cap on one trader's capital (default :data:`DEFAULT_CAP`; None: no cap).
    checkpoints : int
        Measurements per run after the start (>= 1).
    lyapunov_steps : int
        Measured steps of each lambda_1 (and of each evaluation of the ``c*`` search).
    critical : "search", None or (value, stderr, source)
        ``c*`` of the constant-capital market: searched on each seed's lag draw (one search
        per seed, as costly as about eight lambda_1), not searched (None: NaN, as
        ``python run.py paper`` does, which gives its lyapunov scenario's ``c*`` to the
        report), or given.
    executor
        None, a ``distributed.Client`` or a ``concurrent.futures`` executor for the runs
        (same numbers to the bit).
    **overrides
        Changes to :data:`POPULATION`.
    """
    check_sizes(steps, seeds, min_steps=1000)
    check_sizes(lyapunov_steps)
    if isinstance(checkpoints, bool) or not isinstance(checkpoints, int) or checkpoints < 1:
        raise ValueError(f"checkpoints: expected an integer >= 1, got {checkpoints!r}")
    capitals = [float(c) for c in capitals]
    rates = [float(x) for x in rates]
    Reinvest(rate=rates[0] if rates else 0.0, every=every, cap=cap)  # validates every, cap
    for x in rates:
        Reinvest(rate=x)
    if not (critical is None or critical == "search" or (
            isinstance(critical, tuple) and len(critical) == 3)):
        raise ValueError(f"critical: expected 'search', None or (value, stderr, source), got "
                         f"{critical!r}")
    timer = Timer()
    params = {**POPULATION, **overrides}
    pairs = spawn(seed, seeds)
    tasks = [(one_run, (params, c, x, every, cap, steps, checkpoints, lyapunov_steps, j,
                        *_fresh(pairs[j])))
             for c in capitals for x in rates for j in range(seeds)]
    n_runs = len(tasks)
    if critical == "search":
        tasks += [(search_critical, (params, j, *_fresh(pairs[j]), lyapunov_steps))
                  for j in range(seeds)]
    progress = bar(len(tasks), quiet, "self-organisation")
    done = map_tasks(executor, _call, tasks, progress)
    if progress is not None:
        progress.close()
    done, searched = done[:n_runs], done[n_runs:]
    if critical == "search":
        c_star = mean_and_stderr([d["value"] for d in searched])
        c_star = (c_star.mean, c_star.stderr if len(searched) > 1 else searched[0]["stderr"],
                  f"searched on this scenario's {len(searched)} lag draw"
                  f"{'s' if len(searched) > 1 else ''} ({lyapunov_steps:,} steps an evaluation)")
    elif critical is None:
        c_star = (math.nan, math.nan, "not searched")
    else:
        c_star = (float(critical[0]), float(critical[1]), str(critical[2]))
    runs = [row for row, _, _ in done]
    marks = np.linspace(0, steps, checkpoints + 1).round().astype(int).tolist()
    result = SelfOrganisationScenario(
        parameters={**params, "capital_rule": "Reinvest"}, steps=steps, seeds=seeds,
        seed=seed, every=every, cap=cap, checkpoints=checkpoints,
        lyapunov_steps=lyapunov_steps, capitals=capitals, rates=rates,
        checkpoint_steps=marks, runs=runs, conditions=_aggregate(capitals, rates, runs),
        critical_capital=c_star[0], critical_capital_stderr=c_star[1],
        critical_capital_draws=searched, critical_capital_source=c_star[2])
    if out is not None:
        with FIGURE_LOCK:
            result = _with_figures(result, Path(out), done)
    result = replace(result, wall_seconds=timer.elapsed)
    if out is not None:
        result.write_summary(out)
        write_report(result, out)
    return result


def _call(func, args):
    return func(*args)


def _fresh(pair):
    """Copies of a spawned pair, so that every condition starts from the same streams."""
    return tuple(np.random.Generator(type(g.bit_generator)(g.bit_generator.seed_seq))
                 for g in pair)


def _aggregate(capitals, rates, runs) -> list:
    out = []
    for c in capitals:
        for x in rates:
            mine = [r for r in runs if r["capital"] == c and r["rate"] == x]
            reached = min(len(r["points"]) for r in mine)
            start = [r["points"][0]["lyapunov"] for r in mine]
            end = [r["points"][reached - 1]["lyapunov"] for r in mine]
            drift = [b - a for a, b in zip(start, end)]
            half = []
            for r in mine:
                lam = [p["lyapunov"] for p in r["points"][:reached]]
                goal = lam[0] + 0.5 * (lam[-1] - lam[0])
                up = lam[-1] >= lam[0]
                hit = next((r["points"][i]["step"] for i, v in enumerate(lam)
                            if (v >= goal if up else v <= goal)), None)
                half.append(hit if reached > 1 and math.isfinite(goal) else None)
            row = {"capital": c, "rate": x, "runs": len(mine),
                   "diverged": sum(r["diverged"] is not None for r in mine),
                   "divergence_steps": [r["diverged"]["step"] for r in mine
                                        if r["diverged"] is not None],
                   "end_step": mine[0]["points"][reached - 1]["step"],
                   "collapsed": sum(v == -math.inf for v in end)}
            for name, values in (("lyapunov_start", start), ("lyapunov_end", end),
                                 ("drift", drift), ("half_time", half)):
                m = mean_and_stderr([v for v in values if v is not None])
                row[name], row[name + "_se"] = m.mean, m.stderr
            last = [r["points"][reached - 1] for r in mine]
            for key in ("capital_value", "capital_trend", "traders_value", "traders_trend",
                        "capital_max", "ruined", "tail_index", "vol_acf1"):
                m = mean_and_stderr([p[key] for p in last])
                row[key], row[key + "_se"] = m.mean, m.stderr
            out.append(row)
    return out


def _trajectories(result) -> pd.DataFrame:
    rows = []
    for r in result.runs:
        for p in r["points"]:
            rows.append({"capital0": r["capital"], "rate": r["rate"], "run": r["spawn_index"],
                         **p})
    return pd.DataFrame(rows).set_index(["capital0", "rate", "run", "step"])


def _with_figures(result, out: Path, done) -> SelfOrganisationScenario:
    plt = pyplot()
    frame = _trajectories(result)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    conds = [(c, x) for c in result.capitals for x in result.rates]
    title = (f"N_v = N_tf = {result.parameters['value_investors']}, "
             f"p = {result.parameters['activity']:g}, reinvest every {result.every}")
    figs = []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, (c, x) in enumerate(conds):
        dead = result.condition(c, x)["collapsed"]
        note = f" ({dead} runs end at -inf, not drawn)" if dead else ""
        for j, r in enumerate(r for r in result.runs if r["capital"] == c and r["rate"] == x):
            steps = [p["step"] for p in r["points"]]
            lam = [p["lyapunov"] for p in r["points"]]
            ax.plot(steps, lam, "o-", ms=3, lw=1, color=colours[k % len(colours)],
                    label=f"c0 = {c:g}, rate = {x:g}{note}" if j == 0 else None)
            if r["diverged"] is not None:
                ax.axvline(r["diverged"]["step"], color=colours[k % len(colours)], ls=":",
                           lw=0.8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("step n")
    ax.set_ylabel("lambda_1 of the frozen population")
    ax.set_title("Largest Lyapunov exponent as capital follows profits\n" + title, fontsize=9)
    ax.legend(fontsize=8)
    figs.append(save_figure(fig, out / "lyapunov_vs_time.png"))
    write_frame(out / "trajectories.csv", frame)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    for k, (c, x) in enumerate(conds):
        for j, r in enumerate(r for r in result.runs if r["capital"] == c and r["rate"] == x):
            steps = [p["step"] for p in r["points"]]
            for ax, key in zip(axes, ("capital_value", "capital_trend")):
                ax.plot(steps, [p[key] for p in r["points"]], "o-", ms=3, lw=1,
                        color=colours[k % len(colours)],
                        label=f"c0 = {c:g}, rate = {x:g}" if j == 0 else None)
    axes[0].set_title("value investors", fontsize=9)
    axes[1].set_title("trend followers", fontsize=9)
    for ax in axes:
        ax.set_xlabel("step n")
        ax.set_ylabel("total capital")
    axes[0].legend(fontsize=8)
    fig.suptitle("Capital by kind\n" + title, fontsize=9)
    figs.append(save_figure(fig, out / "capital_vs_time.png"))
    fig, axes = plt.subplots(len(conds), 1, figsize=(8, 1.8 * len(conds) + 1), sharex=True,
                             squeeze=False)
    series = {}
    for ax, (c, x) in zip(axes[:, 0], conds):
        k = next(i for i, r in enumerate(result.runs) if r["capital"] == c and r["rate"] == x)
        _, r, thin = done[k]
        n = np.arange(1, r.size + 1) * thin
        ax.plot(n, r, lw=0.4, color="k")
        ax.set_ylabel("r_n", fontsize=8)
        ax.set_title(f"c0 = {c:g}, rate = {x:g}, first run (every {thin}th step)", fontsize=8)
        series[f"c0={c:g},rate={x:g}"] = pd.Series(r, index=n)
    axes[-1, 0].set_xlabel("step n")
    figs.append(save_figure(fig, out / "returns.png"))
    write_frame(out / "returns.csv", pd.DataFrame(series).rename_axis("step"))
    return replace(result, figures=tuple(figs))


def write_report(result: SelfOrganisationScenario, out) -> None:
    """Write the scenario's own ``REPORT.md`` into ``out`` (atomically)."""
    write_text(Path(out) / "REPORT.md", "# " + report_section(result).lstrip("# "))


def report_section(result: SelfOrganisationScenario) -> str:
    """The REPORT.md section of this scenario, rendered from the result's numbers."""
    lines = [
        "## Self-organisation: capital that follows profits",
        "",
        f"Every trader reinvests its P&L (log-return units): `c_i += rate * P&L_i` every "
        f"{result.every} steps, floored at 0 (absorbing)"
        + (f", capped at {result.cap:g}" if result.cap is not None else ", no cap")
        + f". Paper's population ({result.parameters['value_investors']} + "
        f"{result.parameters['trend_followers']}, p = {result.parameters['activity']:g}, lags "
        f"{result.parameters['lag']}), {result.steps} steps per run, {result.seeds} runs per "
        f"condition, lambda_1 of the frozen population ({result.lyapunov_steps} steps) at "
        f"{result.checkpoints} checkpoints (the half-way step is resolved to their spacing, "
        f"{result.steps // result.checkpoints} steps). Mean ± standard error between runs; "
        f"runs whose lambda_1 is -inf (every trader ruined but a few) are left out of its "
        f"means. {_critical_text(result)}",
        "",
        "| c0 | rate | lambda_1 start | lambda_1 end (step) | drift | half-way step | "
        "capital VI / TF at end | solvent VI / TF | tail index | vol. acf(1) | diverged |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in result.conditions:
        div = row["diverged"]
        div_text = f"{div}/{row['runs']}" + (
            f" (steps {', '.join(str(s) for s in row['divergence_steps'])})" if div else "")
        lines.append(
            f"| {row['capital']:g} | {row['rate']:g} | "
            f"{fmt(row['lyapunov_start'], row['lyapunov_start_se'])} | "
            f"{fmt(row['lyapunov_end'], row['lyapunov_end_se'])} ({row['end_step']}) | "
            f"{fmt(row['drift'], row['drift_se'])} | "
            f"{fmt(row['half_time'], row['half_time_se'])} | "
            f"{fmt(row['capital_value'])} / {fmt(row['capital_trend'])} | "
            f"{fmt(row['traders_value'])} / {fmt(row['traders_trend'])} | "
            f"{fmt(row['tail_index'], row['tail_index_se'])} | "
            f"{fmt(row['vol_acf1'], row['vol_acf1_se'])} | {div_text} |")
    lines += ["", _verdict(result), ""]
    return "\n".join(lines)


def _critical_text(result) -> str:
    c, se = result.critical_capital, result.critical_capital_stderr
    if not math.isfinite(c):
        return ("The critical capital c* of the constant-capital market was not searched in "
                "this run.")
    side = ", ".join(f"c0 = {x:g} {'below' if x < c else 'above'}" for x in result.capitals)
    return (f"The critical capital of the constant-capital market is c* = {fmt(c, se, 4)} "
            f"({result.critical_capital_source}): {side} it.")


def _significant(mean, se, runs) -> bool:
    """``|mean| > t se`` with the t quantile of ``runs - 1`` degrees of freedom (97.5%)."""
    t = t_quantile(runs)
    return math.isfinite(mean) and math.isfinite(se) and math.isfinite(t) and abs(mean) > t * se


def _verdict(result) -> str:
    """Plain statements the table carries (t quantile of the runs' degrees of freedom times the
    standard error between runs), nothing more."""
    parts = []
    for row in result.conditions:
        c, x = row["capital"], row["rate"]
        name = f"c0 = {c:g}, rate = {x:g}"
        start, end = row["lyapunov_start"], row["lyapunov_end"]
        if row["diverged"]:
            steps = ", ".join(str(s) for s in row["divergence_steps"])
            head = (f"every run diverged (steps {steps})" if row["diverged"] == row["runs"]
                    else f"{row['diverged']} of {row['runs']} runs diverged (steps {steps})")
            if row["end_step"] == 0:
                parts.append(f"{name}: {head} before the first checkpoint, with lambda_1 "
                             f"{fmt(start, row['lyapunov_start_se'])} at the start: the "
                             f"market blew up before capital adapted.")
                continue
            name = f"{name}: {head}; before that"
        start, end = row["lyapunov_start"], row["lyapunov_end"]
        drift, se = row["drift"], row["drift_se"]
        if row["collapsed"]:
            parts.append(f"{name}, {row['collapsed']} of {row['runs']} runs ended with "
                         f"lambda_1 = -inf: all but {fmt(row['traders_value'])} value "
                         f"investors and {fmt(row['traders_trend'])} trend followers (means) "
                         f"were ruined, most of them in the first burst of the market.")
            if not math.isfinite(end) or row["collapsed"] == row["runs"]:
                continue
            name = f"{name}; in the other runs"
        if not math.isfinite(se) and math.isfinite(drift):
            parts.append(f"{name}, one run only: lambda_1 went from {fmt(start)} to "
                         f"{fmt(end)} by step {row['end_step']} (no spread to judge it by).")
            continue
        n = row["runs"] - row["collapsed"]
        if not _significant(drift, se, n):
            parts.append(f"{name}, no drift of lambda_1 resolved ({fmt(drift, se)} over "
                         f"{row['end_step']} steps).")
            continue
        toward = abs(end) < abs(start)
        crossed = (start < 0) != (end < 0)
        what = ("toward zero" if toward and not crossed
                else "across zero" if crossed else "away from zero")
        text = (f"{name}, lambda_1 moved {what}, from {fmt(start, row['lyapunov_start_se'])} "
                f"to {fmt(end, row['lyapunov_end_se'])} by step {row['end_step']}")
        if math.isfinite(row["half_time"]):
            text += f", half of the change by step {fmt(row['half_time'], row['half_time_se'])}"
        if _significant(end, row["lyapunov_end_se"], n):
            text += "; it is still distinguishable from zero at the end"
        else:
            text += (f"; at the end it is within t({n - 1}) = {t_quantile(n):.2f} standard "
                     f"errors of zero")
        text += (f" (largest single capital then {fmt(row['capital_max'])}, "
                 f"{fmt(row['ruined'])} traders ruined)")
        parts.append(text + ".")
    by_capital = {}
    for row in result.conditions:
        by_capital.setdefault(row["capital"], []).append(row)
    for c, rows in by_capital.items():
        if len(rows) >= 2 and all(math.isfinite(r["drift"]) and r["end_step"] > 0
                                  for r in rows):
            a, b = rows[0], rows[-1]
            diff = b["drift"] - a["drift"]
            se = math.hypot(a["drift_se"], b["drift_se"])
            if not math.isfinite(se):
                parts.append(f"At c0 = {c:g} whether the drift depends on the rate cannot be "
                             f"judged: one run per rate (rate {b['rate']:g} minus rate "
                             f"{a['rate']:g}: {fmt(diff)}, no spread).")
                continue
            # The smaller of the two sets gives the degrees of freedom: the conservative choice.
            n = min(a["runs"] - a["collapsed"], b["runs"] - b["collapsed"])
            dep = "depends" if _significant(diff, se, n) else "does not measurably depend"
            parts.append(f"At c0 = {c:g} the drift {dep} on the rate (rate {b['rate']:g} minus "
                         f"rate {a['rate']:g}: {fmt(diff, se)}).")
    return "\n".join(f"- {p}" for p in parts)
