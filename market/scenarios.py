"""The paper's experiments as functions: each runs, measures, draws and writes one folder.

Every scenario here is what ``python run.py <name>`` calls, and a notebook can call it the same
way. Each returns its summary (a JSON-ready dict) and, given ``out``, writes PNG figures, the
CSV data behind each figure and ``summary.json`` (parameters, seeds, versions, run length, wall
time and every statistic reported). :func:`paper` runs them all and writes ``REPORT.md``: each
claim of Carvalho (2001) with the paper's value, ours with its uncertainty, and a verdict.

Uncertainties: across independent seeds the standard error of a mean is ``std / sqrt(seeds)``
(with ``ddof = 1``); single-run estimators carry their own standard errors (Hill:
``alpha / sqrt(k)``; Lyapunov: batch means; power-law slopes: OLS).
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from .io import atomic_write, return_statistics, versions, write_frame, write_json, write_text
from .model import FarmerModel, MarketDivergence
from .model import progress_bar as _model_bar

__all__ = ["SCENARIOS", "kesten", "value_investors", "critical", "always_active", "lyapunov",
           "paper", "CRITICAL", "VALUE_ONLY"]

#: The paper's value-investor-only market (section 2.4, figure 1).
VALUE_ONLY = dict(value_investors=1000, trend_followers=0, capital=0.1, activity=9.5e-3,
                  liquidity=1.0, value_noise=0.1)

#: The paper's critical population (section 2.5, figures 2 to 4).
CRITICAL = dict(value_investors=5000, trend_followers=5000, capital=0.08, activity=0.01,
                lag=(1, 100), liquidity=1.0, value_noise=0.1)


# ----------------------------------------------------------------------------- helpers
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> str:
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=120, bbox_inches="tight")
    _plt().close(fig)
    return path.name


def _mean_se(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    if v.size == 1:
        return float(v[0]), math.nan
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size))


def _bar(total, quiet, desc):
    return _model_bar(total, not quiet, desc=desc, unit="run", leave=False)


def _finish(summary: dict, out, start: float) -> dict:
    summary["wall_seconds"] = time.perf_counter() - start
    summary["versions"] = versions()
    if out is not None:
        write_json(Path(out) / "summary.json", summary)
    return summary


def _run_model(params: dict, steps: int, seed: int,
               progress: bool = False) -> tuple[FarmerModel, dict | None]:
    model = FarmerModel(**params, rng=seed)
    try:
        model.run(steps, progress=progress)
    except MarketDivergence as exc:
        return model, {"step": exc.step, "message": str(exc)}
    return model, None


def _check_sizes(steps=None, seeds=None):
    if steps is not None and (not isinstance(steps, (int, np.integer)) or steps < 1):
        raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")
    if seeds is not None and (not isinstance(seeds, (int, np.integer)) or seeds < 1):
        raise ValueError(f"seeds: expected an integer >= 1, got {seeds!r}")


# ----------------------------------------------------------------------------- kesten
def kesten(out=None, n: int = 1000, p: float = 9.5e-3, alpha: float = 0.1, quiet=True) -> dict:
    """Moments ``M^(1..4)``, ``E[alpha_n^k]``, the intervals ``I_{k,k+1}`` and ``mu``."""
    from analysis.kesten import activity_moment, binomial_moment, kesten_exponent, moment_intervals

    start = time.perf_counter()
    ks = np.arange(1, 5)
    m = binomial_moment(ks.astype(float), n, p)
    e = activity_moment(ks.astype(float), n, p, alpha)
    intervals = moment_intervals(n, p, k_max=6)
    res = kesten_exponent(n, p, alpha)
    summary = {
        "scenario": "kesten",
        "parameters": {"n": n, "p": p, "alpha": alpha},
        "binomial_moments": {f"M{k}": float(v) for k, v in zip(ks, m)},
        "activity_moments": {f"E[alpha^{k}]": float(v) for k, v in zip(ks, e)},
        "intervals": [{"k": int(k), "lower": float(lo), "upper": float(hi)}
                      for k, lo, hi in zip(intervals.k, intervals.lower, intervals.upper)],
        "interval_k": res.interval,
        "mu": res.mu,
        "paper": {"E[alpha^1]": 0.95, "E[alpha^2]": 0.996598, "E[alpha^3]": 1.13478,
                  "interval_k": 2, "mu": "very close to 2"},
    }
    if out is not None:
        out = Path(out)
        plt = _plt()
        fig, ax = plt.subplots(figsize=(6, 4))
        res.plot(ax=ax)
        ax.set_title(f"Kesten: log E[alpha_n^s], N={n}, p={p:g}, alpha={alpha:g}; mu = {res.mu:.4f}")
        summary["figures"] = [_save(fig, out / "kesten_moments.png")]
        write_frame(out / "kesten_moments.csv",
                    pd.DataFrame({"s": res.s, "log_moment": res.log_moment}).set_index("s"))
    return _finish(summary, out, start)


# ----------------------------------------------------------------------------- figure 1
def value_investors(out=None, steps: int = 4_000_000, seeds: int = 4, seed: int = 2001,
                    quiet=False, **overrides) -> dict:
    """The value-investor-only market: tail index from the simulation against Kesten's ``mu``."""
    from analysis.kesten import kesten_exponent
    from analysis.tails import alternative_hill, ccdf, ccdf_plot, tail_index

    _check_sizes(steps, seeds)
    start = time.perf_counter()
    params = {**VALUE_ONLY, **overrides}
    mu = kesten_exponent(params["value_investors"], params["activity"],
                         params["capital"] / params["liquidity"]).mu
    runs, first = [], None
    bar = _bar(seeds, quiet, "value-investors")
    for j in range(seeds):
        model, diverged = _run_model(params, steps, seed + j)
        r = model.datacollector.model_vars["ret"]  # a view: no copy of the other columns
        est = tail_index(r, rng=seed + j)
        runs.append({"seed": seed + j, "steps": int(r.size), "diverged": diverged,
                     "tail_index": est.alpha, "stderr": est.stderr, "k": est.k,
                     "k_method": est.method, "returns": return_statistics(r)})
        if first is None:
            first = (r, est)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    mean, se = _mean_se([x["tail_index"] for x in runs])
    summary = {"scenario": "value-investors", "parameters": params, "steps": steps,
               "seeds": [x["seed"] for x in runs], "kesten_mu": mu, "runs": runs,
               "tail_index_mean": mean, "tail_index_se": se,
               "paper": {"plateau": "near 2", "mu": "very close to 2"}}
    if out is not None:
        out = Path(out)
        r, est = first
        plt = _plt()
        alt = alternative_hill(r)
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        alt.plot(ax=ax, reference=mu, reference_label=f"Kesten mu = {mu:.3f}")
        ax.set_title(f"Alternative Hill plot, value investors only\n"
                     f"N={params['value_investors']}, p={params['activity']:g}, "
                     f"alpha={params['capital']:g}, {r.size:,} steps, seed {runs[0]['seed']}")
        figs = [_save(fig, out / "fig1_alternative_hill.png")]
        write_frame(out / "fig1_alternative_hill.csv",
                    pd.DataFrame({"theta": alt.theta, "k": alt.k, "alpha": alt.alpha}).set_index("theta"))
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        est.plot(ax=ax)
        ax.axhline(mu, color="C3", ls="--", lw=1, label=f"Kesten mu = {mu:.3f}")
        ax.legend()
        ax.set_title(f"Hill plot, value investors only (k chosen: {est.k})")
        figs.append(_save(fig, out / "hill_plot.png"))
        write_frame(out / "hill_plot.csv",
                    pd.DataFrame({"k": est.hill.k, "alpha": est.hill.alpha}).set_index("k"))
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        ccdf_plot(r, tail_fit=est, ax=ax)
        ax.set_title("Tail of |r|: empirical CCDF, fitted power law and a Gaussian")
        figs.append(_save(fig, out / "tail_ccdf.png"))
        values, prob = ccdf(r)
        # Points evenly spaced on the log axis from the largest value down, as the figure draws.
        pick = np.unique(np.round(np.geomspace(1, values.size, 2000)).astype(np.int64) - 1)
        write_frame(out / "tail_ccdf.csv", pd.DataFrame(
            {"abs_return": values[::-1][pick], "ccdf": prob[::-1][pick]}).set_index("abs_return"))
        summary["figures"] = figs
    return _finish(summary, out, start)


# ----------------------------------------------------------------------------- figures 2-4
#: Lags at which the critical run's volatility autocorrelation is tabulated and its decay fitted
#: (the fit uses every lag up to the first that falls inside the band).
VOL_LAGS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000)

#: Block-bootstrap replicates for the error of beta_1 on long windows.
BOOTSTRAP = 100


def _taus(n: int) -> np.ndarray:
    """About 50 log-spaced window lengths from 1 to min(10^5, n/100)."""
    hi = max(2, min(100_000, n // 100))
    return np.unique(np.round(np.logspace(0, math.log10(hi), 50)).astype(np.int64))


def critical(out=None, steps: int = 3_000_000, seeds: int = 3, seed: int = 2002,
             lyapunov_steps: int = 1_000_000, quiet=False, **overrides) -> dict:
    """The paper's critical population: series, correlations, delta_1, tails and lambda_1."""
    from analysis.correlations import autocorrelation, cumulative_variance
    from market.lyapunov import largest_lyapunov
    from analysis.stationarity import adf_test
    from analysis.stylized import stylized_facts

    _check_sizes(steps, seeds)
    start = time.perf_counter()
    params = {**CRITICAL, **overrides}
    runs, first = [], None
    bar = _bar(seeds, quiet, "critical")
    for j in range(seeds):
        s = seed + j
        model, diverged = _run_model(params, steps, s)
        series = model.datacollector.model_vars  # views: no copy of the columns
        r = series["ret"]
        row = {"seed": s, "steps": int(r.size), "diverged": diverged,
               "returns": return_statistics(r)}
        if diverged is None and r.size > 1000:
            vol_lags = tuple(x for x in VOL_LAGS if x < r.size // 10)
            # One rule for k in every seed and both tails: the double bootstrap's premise
            # (k2 < k1) fails on some of these clustered tails, and averaging estimates made
            # with different rules would mix estimators.
            tail_k = max(10, math.isqrt(r.size // 2))
            facts = stylized_facts(r, rng=s, vol_lags=vol_lags, tail_k=tail_k)
            delta = cumulative_variance(r, q=1.0, taus=_taus(r.size))
            fit = delta.fit(tau_range=(10, max(11, min(1000, r.size // 100))))
            lyap = largest_lyapunov(model.population, steps=lyapunov_steps, rng=s)
            # Past a few correlation times 1/|lambda_1| the increments of the cumulative |r|
            # decorrelate, and delta_1 must fall as 1/tau if the memory is short. The OLS error
            # ignores that delta_1 at neighbouring tau are dependent: a block bootstrap gives
            # the error used in the report.
            long_lo = max(1000, math.ceil(3 / abs(lyap.exponent))) if lyap.exponent < 0 else 1000
            long_hi = min(100_000, r.size // 100)
            fit_long = None
            if long_hi >= 3 * long_lo:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # block length capped
                    fit_long = delta.fit(tau_range=(long_lo, long_hi), bootstrap=BOOTSTRAP,
                                         rng=s)
            m = series["mispricing"]
            thin = m[:: max(1, m.size // 20000)]
            row.update({"stylized": facts.to_dict(), "tail_k": tail_k,
                        "beta_1": fit.beta,
                        "beta_1_stderr": fit.stderr, "beta_1_range": list(fit.tau_range),
                        "beta_1_long": None if fit_long is None else fit_long.beta,
                        "beta_1_long_stderr": None if fit_long is None else fit_long.stderr,
                        "beta_1_long_bootstrap_stderr":
                            None if fit_long is None else fit_long.bootstrap_stderr,
                        "beta_1_long_range": None if fit_long is None else list(fit_long.tau_range),
                        "lyapunov": lyap.exponent, "lyapunov_stderr": lyap.stderr,
                        "mispricing_adf": adf_test(thin).statistic})
            if first is None:
                first = (model.results(), facts, delta, fit, fit_long, lyap)
        runs.append(row)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    ok = [x for x in runs if "stylized" in x]

    def agg(key):
        return _mean_se([x["stylized"][key] for x in ok])

    tail_u, tail_u_se = agg("tail_upper")
    tail_l, tail_l_se = agg("tail_lower")
    summary = {
        "scenario": "critical", "parameters": params, "steps": steps,
        "seeds": [x["seed"] for x in runs], "runs": runs,
        "diverged_runs": sum(x["diverged"] is not None for x in runs),
        "tail_upper_mean": tail_u, "tail_upper_se": tail_u_se,
        "tail_lower_mean": tail_l, "tail_lower_se": tail_l_se,
        "beta_1_mean": _mean_se([x["beta_1"] for x in ok])[0],
        "beta_1_se": _mean_se([x["beta_1"] for x in ok])[1],
        "beta_1_range": ok[0]["beta_1_range"] if ok else None,
        "beta_1_long_mean": _mean_se([x["beta_1_long"] for x in ok])[0],
        "beta_1_long_se": _mean_se([x["beta_1_long"] for x in ok])[1],
        "beta_1_long_bootstrap_stderr": [x["beta_1_long_bootstrap_stderr"] for x in ok],
        "tail_runs": [{"seed": x["seed"], "k": x["tail_k"],
                       "upper": x["stylized"]["tail_upper"],
                       "upper_stderr": x["stylized"]["tail_upper_stderr"],
                       "lower": x["stylized"]["tail_lower"],
                       "lower_stderr": x["stylized"]["tail_lower_stderr"]} for x in ok],
        "acf_inside_band": [x["stylized"]["acf_inside_band"] for x in ok],
        "volatility_clustering": [x["stylized"]["volatility_clustering"] for x in ok],
        "beta_1_long_range": ok[0]["beta_1_long_range"] if ok else None,
        "vol_fit_max_lag": [x["stylized"]["vol_fit_max_lag"] for x in ok],
        "lyapunov_mean": _mean_se([x["lyapunov"] for x in ok])[0],
        "lyapunov_se": _mean_se([x["lyapunov"] for x in ok])[1],
        "vol_acf_lag1_mean": _mean_se([x["stylized"]["vol_acf"][0] for x in ok])[0],
        "vol_acf_lag1_se": _mean_se([x["stylized"]["vol_acf"][0] for x in ok])[1],
        "acf_lag1_mean": _mean_se([x["stylized"]["acf"][0] for x in ok])[0],
        "acf_lag1_se": _mean_se([x["stylized"]["acf"][0] for x in ok])[1],
        "vol_decay": [x["stylized"]["vol_decay"] for x in ok],
        "mispricing_adf": [x["mispricing_adf"] for x in ok],
        "paper": {"lyapunov": 0.0, "tail_index": "about 3 (2 to 4)", "beta_1": "close to 1",
                  "volatility": "clustered, autocorrelation decays exponentially"},
    }
    if out is not None and first is not None:
        out = Path(out)
        frame, facts, delta, fit, fit_long, lyap = first
        plt = _plt()
        title = (f"N_v = N_tf = {params['value_investors']}, c = {params['capital']:g}, "
                 f"p = {params['activity']:g}, lags {params['lag']}, seed {ok[0]['seed']}")
        thin = frame.iloc[:: max(1, len(frame) // 20000)]
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        axes[0].plot(thin.index, thin["price"], lw=0.6, label="log price p_n")
        axes[0].plot(thin.index, thin["value"], lw=0.6, label="log value v_n")
        axes[0].set_ylabel("log price / value")
        axes[0].legend()
        axes[1].plot(thin.index, thin["ret"], lw=0.4, color="k")
        axes[1].set_ylabel("return r_n")
        axes[1].set_xlabel("step n")
        axes[0].set_title("Figure 2: critical point\n" + title)
        figs = [_save(fig, out / "fig2_series.png")]
        write_frame(out / "fig2_series.csv", thin[["price", "value", "ret"]])
        acf_r = autocorrelation(frame["ret"].to_numpy(), nlags=200)
        acf_a = autocorrelation(frame["ret"].to_numpy(), nlags=200, absolute=True)
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        acf_r.plot(ax=axes[0])
        axes[0].set_title("returns")
        acf_a.plot(ax=axes[1])
        axes[1].set_title("absolute returns (volatility)")
        fig.suptitle("Figure 3: autocorrelation, " + title, fontsize=9)
        figs.append(_save(fig, out / "fig3_acf.png"))
        write_frame(out / "fig3_acf.csv", pd.DataFrame(
            {"lag": acf_r.lags, "acf_returns": acf_r.acf, "acf_abs_returns": acf_a.acf,
             "band": acf_r.band}).set_index("lag"))
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        shown = fit_long if fit_long is not None else fit
        delta.plot(ax=ax, fit=shown)
        err = shown.bootstrap_stderr if math.isfinite(shown.bootstrap_stderr) else shown.stderr
        ax.set_title(f"Figure 4: delta_1(tau), beta_1 = {shown.beta:.3f} +- {err:.3f} on tau in "
                     f"{shown.tau_range} (below: {fit.beta:.2f} on {fit.tau_range})\n" + title,
                     fontsize=8)
        figs.append(_save(fig, out / "fig4_delta.png"))
        write_frame(out / "fig4_delta.csv",
                    pd.DataFrame({"tau": delta.tau, "delta_1": delta.delta}).set_index("tau"))
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        lyap.plot(ax=ax)
        ax.set_title(f"Largest Lyapunov exponent: {lyap.exponent:.2e} +- {lyap.stderr:.1e}")
        figs.append(_save(fig, out / "lyapunov_running.png"))
        write_frame(out / "lyapunov_running.csv", pd.DataFrame(
            {"step": lyap.running_steps, "running_exponent": lyap.running_exponent}).set_index("step"))
        summary["figures"] = figs
    return _finish(summary, out, start)


# ----------------------------------------------------------------------------- always active
#: Lagged differences of the long-lag ADF test of the always-active mispricing.
ADF_LONG_LAGS = 200


def _companion_radius(pop) -> float:
    """Spectral radius of the constant companion matrix when every trader is always active."""
    a = pop.alpha
    vi = float(a[: pop.n_value].sum())
    tf_lags = pop.lag[pop.n_value:]
    A = np.bincount(tf_lags, weights=a[pop.n_value:], minlength=pop.max_lag + 1)
    dim = max(pop.max_lag, 0) + 1
    J = np.zeros((dim, dim))
    J[:-1, 1:] = np.eye(dim - 1)
    J[-1, -1] = -(vi - A.sum())
    for theta in range(1, pop.max_lag + 1):
        J[-1, -1 - theta] = -A[theta]
    return float(np.max(np.abs(np.linalg.eigvals(J))))


def always_active(out=None, steps: int = 50_000, seed: int = 2003, quiet=False,
                  **overrides) -> dict:
    """Every trader active at every step with the critical population's expected capital."""
    from analysis.stationarity import adf_test, variance_ratio

    _check_sizes(steps)
    start = time.perf_counter()
    base = {**CRITICAL, **overrides}
    params = {**base, "activity": 1.0, "capital": base["capital"] * base["activity"]}
    # The paper's capital with activity 1 explodes at once: report it in one line.
    blow, blow_div = _run_model({**base, "activity": 1.0}, 5000, seed)
    # 10^4 orders a step: about 0.2-0.3 ms each, so a bar unless quiet.
    model, diverged = _run_model(params, steps, seed, progress=not quiet)
    frame = model.results()
    r = frame["ret"].to_numpy()
    m = frame["mispricing"].to_numpy()
    radius = _companion_radius(model.population)
    summary = {"scenario": "always-active", "parameters": params, "steps": steps, "seed": seed,
               "diverged": diverged, "spectral_radius": radius,
               "paper_capital_with_activity_1": {
                   "capital": base["capital"],
                   "diverged_at_step": None if blow_div is None else blow_div["step"]},
               "returns": return_statistics(r),
               "paper": {"mispricing": "random walk", "returns": "stationary"}}
    if diverged is None:
        adf_m, adf_r = adf_test(m), adf_test(r)
        vr = variance_ratio(m)
        # With constant coefficients, summing the aggregate law over n gives
        # (1 + alpha_vi) sum r = alpha_vi sum eta + O(1), so m_n = -v_n / (1 + alpha_vi) + a
        # stationary part: a random walk whose steps have sd sigma_eta / (1 + alpha_vi).
        pop = model.population
        a_vi = float(pop.alpha[: pop.n_value].sum())
        v = frame["value"].to_numpy()
        slope = float(np.polyfit(v, m, 1)[0])
        predicted = -1.0 / (1.0 + a_vi)
        adf_resid = adf_test(m - predicted * v)
        walk = predicted * v
        rest = m - walk
        # Delta m = Delta walk + Delta rest with var(Delta rest) >> var(Delta walk): an MA root
        # near -1, where ADF with few lags over-rejects a unit root (Schwert 1989). Long lags
        # absorb it.
        long_lags = min(ADF_LONG_LAGS, m.size // 8)
        adf_long = adf_test(m, lags=long_lags)
        summary.update({"mispricing_adf": adf_m.statistic, "mispricing_adf_lags": adf_m.lags,
                        "mispricing_unit_root": not adf_m.stationary,
                        "mispricing_adf_long": adf_long.statistic,
                        "mispricing_adf_long_lags": long_lags,
                        "mispricing_unit_root_long": not adf_long.stationary,
                        "returns_adf": adf_r.statistic, "returns_stationary": adf_r.stationary,
                        "adf_critical_5pct": adf_m.critical_values["5%"],
                        "mispricing_variance_ratio": dict(zip(map(str, vr.horizons), vr.ratio)),
                        "alpha_vi": a_vi,
                        "mispricing_on_value_slope": slope,
                        "mispricing_on_value_slope_predicted": predicted,
                        "residual_adf": adf_resid.statistic,
                        "residual_stationary": adf_resid.stationary,
                        "walk_variance": float(np.var(walk)), "rest_variance": float(np.var(rest)),
                        "walk_increment_variance": float(np.var(np.diff(walk))),
                        "rest_increment_variance": float(np.var(np.diff(rest)))})
        if out is not None:
            out = Path(out)
            plt = _plt()
            fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
            axes[0].plot(frame.index, m, lw=0.6)
            axes[0].set_ylabel("mispricing m_n")
            axes[1].plot(frame.index, r, lw=0.4, color="k")
            axes[1].set_ylabel("return r_n")
            axes[2].plot(frame.index, frame["price"], lw=0.6, label="log price")
            axes[2].plot(frame.index, frame["value"], lw=0.6, label="log value")
            axes[2].legend()
            axes[2].set_xlabel("step n")
            axes[0].set_title(f"Always active: c = {params['capital']:g}, p = 1, "
                              f"spectral radius {radius:.4f}; ADF m: {adf_m.statistic:.2f}, "
                              f"ADF r: {adf_r.statistic:.2f}", fontsize=9)
            summary["figures"] = [_save(fig, out / "always_active_series.png")]
            write_frame(out / "always_active_series.csv", frame[["price", "value", "ret", "mispricing"]])
    return _finish(summary, out, start)


# ----------------------------------------------------------------------------- lyapunov
def lyapunov(out=None, steps: int = 500_000, seed: int = 2004, points: int = 9,
             lag_draws: int = 3, quiet=False, **overrides) -> dict:
    """Largest Lyapunov exponent against capital and against activity, with the critical point.

    The grid uses one draw of the lags; the critical capital and activity are searched for
    ``lag_draws`` independent draws and reported as mean and standard error across them.
    """
    from market.lyapunov import critical_activity, critical_capital, largest_lyapunov
    from market.population import build_population

    _check_sizes(steps)
    start = time.perf_counter()
    params = {**CRITICAL, **overrides}
    nv, nt = params["value_investors"], params["trend_followers"]
    lags = build_population(nv, nt, capital=params["capital"], activity=params["activity"],
                            lag=params["lag"], liquidity=params["liquidity"], rng=seed).lag[nv:]
    caps = np.linspace(0.5 * params["capital"], 1.5 * params["capital"], points)
    acts = np.linspace(0.5 * params["activity"], 1.5 * params["activity"], points)
    bar = _bar(2 * points + 2 * lag_draws, quiet, "lyapunov")
    rows, errors = [], []
    for kind, grid in (("capital", caps), ("activity", acts)):
        for x in grid:
            kw = dict(capital=params["capital"], activity=params["activity"])
            kw[kind] = float(x)
            pop = build_population(nv, nt, lag=lags.tolist(), liquidity=params["liquidity"], **kw)
            res = largest_lyapunov(pop, steps=steps, rng=seed)
            rows.append({"vary": kind, "value": float(x), "exponent": res.exponent,
                         "stderr": res.stderr})
            if bar is not None:
                bar.update(1)
    # The critical point depends on the lags drawn: search it for several independent lag
    # draws and report the spread across draws (common random numbers within each search).
    found_c, found_p = [], []
    for d in range(lag_draws):
        draw = lags if d == 0 else build_population(
            nv, nt, lag=params["lag"], liquidity=params["liquidity"], rng=seed + d).lag[nv:]
        try:
            found_c.append(critical_capital(nv, nt, params["activity"], draw.tolist(),
                                            liquidity=params["liquidity"], steps=steps,
                                            rng=seed + d,
                                            bracket=(float(caps[0]), float(caps[-1]))))
            found_p.append(critical_activity(nv, nt, params["capital"], draw.tolist(),
                                             liquidity=params["liquidity"], steps=steps,
                                             rng=seed + d,
                                             bracket=(float(acts[0]), float(acts[-1]))))
        except ValueError as exc:  # no sign change inside the grid's range
            errors.append(str(exc))
        if bar is not None:
            bar.update(2)
    if bar is not None:
        bar.close()
    def across(found):
        values = [f.value for f in found]
        if len(values) >= 2:
            return _mean_se(values)
        return (values[0], found[0].stderr) if values else (math.nan, math.nan)

    c_mean, c_se = across(found_c)
    p_mean, p_se = across(found_p)
    table = pd.DataFrame(rows)
    summary = {"scenario": "lyapunov", "parameters": params, "steps": steps, "seed": seed,
               "grid": rows,
               "critical_capital": c_mean, "critical_capital_stderr": c_se,
               "critical_capital_draws": [{"lag_seed": seed + d, "value": f.value,
                                           "stderr": f.stderr} for d, f in enumerate(found_c)],
               "critical_activity": p_mean, "critical_activity_stderr": p_se,
               "critical_activity_draws": [{"lag_seed": seed + d, "value": f.value,
                                            "stderr": f.stderr} for d, f in enumerate(found_p)],
               "search_errors": errors,
               "paper": {"critical_capital": 0.08, "critical_activity": 0.01}}
    if out is not None:
        out = Path(out)
        write_frame(out / "lyapunov_grid.csv", table.set_index(["vary", "value"]))
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for ax, kind, crit, paper_val in ((axes[0], "capital", (c_mean, c_se), params["capital"]),
                                          (axes[1], "activity", (p_mean, p_se),
                                           params["activity"])):
            t = table[table["vary"] == kind]
            ax.errorbar(t["value"], t["exponent"], yerr=2 * t["stderr"], fmt="o-", ms=3,
                        label="lambda_1 +- 2 se")
            ax.axhline(0, color="0.5", lw=0.8)
            if _ok(crit[0]):
                ax.axvline(crit[0], color="C3", ls="--",
                           label=f"zero crossing {_fmt(crit[0], crit[1], 4)} "
                                 f"({len(found_c)} lag draws)")
            ax.axvline(paper_val, color="C2", ls=":", label=f"paper {paper_val:g}")
            ax.set_xlabel(kind)
            ax.set_ylabel("largest Lyapunov exponent")
            ax.legend(fontsize=8)
        fig.suptitle(f"Critical population N_v = N_tf = {nv}, lags {params['lag']}; "
                     f"{steps:,} steps per point, common random numbers (seed {seed})", fontsize=9)
        summary["figures"] = [_save(fig, out / "lyapunov_vs_parameters.png")]
    return _finish(summary, out, start)


SCENARIOS = {
    "kesten": (kesten, "moments M^(1..4), E[alpha_n^k], intervals I_{k,k+1} and Kesten's mu"),
    "value-investors": (value_investors, "figure 1: value investors only, Hill plots vs mu"),
    "critical": (critical, "figures 2-4: the critical population, tails, ACF, delta_1, lambda_1"),
    "always-active": (always_active, "every trader active: mispricing random walk? returns stationary?"),
    "lyapunov": (lyapunov, "largest Lyapunov exponent against capital and activity"),
}


# ----------------------------------------------------------------------------- paper + report
def _fmt(x, se=None, digits=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    text = f"{x:.{digits}g}"
    if se is not None and isinstance(se, float) and math.isfinite(se):
        text += f" ± {se:.2g}"
    return text


def _ok(*values) -> bool:
    """True when every value is a finite number (a measured quantity)."""
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


NOT_MEASURED = "does not hold: not measured"


def _claims(s: dict) -> list[tuple[str, str, str, str]]:
    """(claim, paper's value, ours, verdict) for every claim the report checks.

    The rules, claim by claim: published moments to the printed digits; ``mu`` within 0.1 of 2;
    a simulated tail index within 2 standard errors (across seeds) of ``mu``; ``lambda_1 = 0``
    within 3 standard errors in every run; the critical capital within 3 standard errors
    (across lag draws) of 0.08, or else within half a unit of the paper's one printed digit;
    tail indices in [2, 4] in every run and tail; clustering and decay shape as classified by
    :func:`analysis.stylized.stylized_facts` in every run; ``beta_1`` within 2 standard errors
    of 1; lag-1 return autocorrelation inside the +-1.96/sqrt(n) band in every run; ADF at 5%.
    A quantity that could not be measured is never a "holds".
    """
    rows = []
    k = s["kesten"]
    e = k["activity_moments"]
    digits_ok = (round(e["E[alpha^1]"], 2) == 0.95 and round(e["E[alpha^2]"], 6) == 0.996598
                 and round(e["E[alpha^3]"], 5) == 1.13478)
    rows.append(("E[alpha_n^k], k = 1, 2, 3 (N=1000, p=9.5e-3, alpha=0.1)",
                 "0.95, 0.996598, 1.13478",
                 f"{e['E[alpha^1]']:.6g}, {e['E[alpha^2]']:.6g}, {e['E[alpha^3]']:.6g}",
                 "holds" if digits_ok else "does not hold"))
    rows.append(("alpha = 0.1 lies in I_{2,3}", "yes",
                 f"I_{{{k['interval_k']},{(k['interval_k'] or 0) + 1}}}",
                 "holds" if k["interval_k"] == 2 else "does not hold"))
    rows.append(("Kesten's mu is very close to 2", "≈ 2", f"{k['mu']:.4f}",
                 "holds" if abs(k["mu"] - 2) < 0.1 else "does not hold"))

    v = s["value-investors"]
    tmean, tse, mu = v["tail_index_mean"], v["tail_index_se"], v["kesten_mu"]
    methods = sorted({x.get("k_method", "?") for x in v["runs"]})
    if not _ok(tmean, tse):
        verdict = NOT_MEASURED
    elif abs(tmean - mu) <= 2 * tse:
        verdict = "holds"
    elif abs(tmean - 2) < 0.3:
        verdict = f"holds only roughly: within 0.3 of 2 but {abs(tmean - mu) / tse:.1f} se from mu"
    else:
        verdict = "does not hold"
    rows.append(("Figure 1: the tail index of r (Hill plot plateau) is near 2, Kesten's mu", "≈ 2",
                 f"{_fmt(tmean, tse)} over {len(v['seeds'])} seeds (mu = {mu:.3f}; k by "
                 + "; ".join(methods) + ")", verdict))

    c = s["critical"]
    ok_runs = [x for x in c.get("runs", []) if "stylized" in x]
    per_run = [(x["lyapunov"], x["lyapunov_stderr"]) for x in ok_runs]
    if per_run and all(_ok(x, e_) for x, e_ in per_run):
        zero_ok = all(abs(x) <= 3 * e_ for x, e_ in per_run)
        rows.append(("c = 0.08, p = 0.01 is the zero-Lyapunov (critical) point", "lambda_1 = 0",
                     "lambda_1 per run: " + ", ".join(_fmt(x, e_, 2) for x, e_ in per_run),
                     "holds" if zero_ok else "does not hold"))
    else:
        rows.append(("c = 0.08, p = 0.01 is the zero-Lyapunov (critical) point", "lambda_1 = 0",
                     "n/a", NOT_MEASURED))
    ly = s.get("lyapunov")
    if ly is not None:
        cc, cse = ly["critical_capital"], ly["critical_capital_stderr"]
        draws = ly.get("critical_capital_draws", [])
        if not _ok(cc, cse):
            verdict = NOT_MEASURED
        elif abs(cc - 0.08) <= 3 * cse:
            verdict = "holds"
        elif abs(cc - 0.08) <= 0.005:
            verdict = "holds only to the paper's one printed digit (0.08 ± 0.005)"
        else:
            verdict = "does not hold"
        offset = f" ({cc - 0.08:+.2g} from the paper's)" if _ok(cc) else ""
        rows.append(("critical capital at p = 0.01", "0.08",
                     f"{_fmt(cc, cse, 4)} over {max(1, len(draws))} lag draws{offset}", verdict))
    if ok_runs:
        tails_ = [(t["upper"], t["lower"]) for t in c["tail_runs"]]
        flat = [t for pair in tails_ for t in pair]
        if not flat or not _ok(*flat):
            verdict = NOT_MEASURED
        elif all(2 <= t <= 4 for t in flat):
            verdict = "holds"
        elif (_ok(c["tail_upper_mean"], c["tail_lower_mean"])
              and 2 <= c["tail_upper_mean"] <= 4 and 2 <= c["tail_lower_mean"] <= 4):
            verdict = "holds only on average over seeds"
        else:
            verdict = "does not hold"
        rows.append(("critical run: return tails fat, index about 3 (2 to 4)", "≈ 3",
                     f"upper {_fmt(c['tail_upper_mean'], c['tail_upper_se'])}, lower "
                     f"{_fmt(c['tail_lower_mean'], c['tail_lower_se'])} (Hill, k = sqrt(n/2) = "
                     f"{c['tail_runs'][0]['k']}; per run: "
                     + ", ".join(f"{_fmt(u)}/{_fmt(lo)}" for u, lo in tails_) + ")", verdict))
        va, vse = c["vol_acf_lag1_mean"], c["vol_acf_lag1_se"]
        band = 1.96 / math.sqrt(c["steps"])
        clustered = c["volatility_clustering"]
        rows.append(("volatility is clustered (|r| autocorrelated)", "yes",
                     f"acf of |r| at lag 1: {_fmt(va, vse)} (band ±{band:.1g})",
                     "holds" if clustered and all(clustered) else "does not hold"))
        decays = c["vol_decay"]
        rows.append(("volatility autocorrelation decays exponentially, not as a power law",
                     "exponential", ", ".join(decays) + " (fits on lags 1.."
                     + "/".join(str(x) for x in c["vol_fit_max_lag"]) + ")",
                     "holds" if all(d == "exponential" for d in decays) else
                     "does not hold" if all(d != "exponential" for d in decays) else
                     "mixed across seeds"))
        bm, bse = c["beta_1_mean"], c["beta_1_se"]
        bl, blse = c.get("beta_1_long_mean"), c.get("beta_1_long_se")
        boots = [b for b in c.get("beta_1_long_bootstrap_stderr", []) if _ok(b)]
        if _ok(bl) and not _ok(blse) and boots:
            blse = float(np.mean(boots))  # one seed: the block-bootstrap error of that run
        ours = f"{_fmt(bm, bse)} on tau in {c['beta_1_range']}"
        if _ok(bl, blse):
            ours += f"; {_fmt(bl, blse)} on tau in {c['beta_1_long_range']}"
            gap = abs(bl - 1) / blse
            verdict = ("holds" if gap <= 2 else
                       f"holds only approximately: {bl:.2f} on tau in {c['beta_1_long_range']}, "
                       f"{gap:.0f} se from 1" if abs(bl - 1) < 0.15 else "does not hold")
        elif _ok(bm, bse):
            verdict = "holds" if abs(bm - 1) <= 2 * bse else "does not hold"
        else:
            verdict = NOT_MEASURED
        rows.append(("beta_1 from delta_1(tau) is close to 1 (short memory)", "≈ 1", ours, verdict))
        am, ase = c["acf_lag1_mean"], c["acf_lag1_se"]
        inside = [bool(x[0]) for x in c["acf_inside_band"]]
        if not _ok(am):
            verdict = NOT_MEASURED
        elif all(inside):
            verdict = "holds"
        elif abs(am) < 0.05:
            verdict = (f"holds only in size: {am:.3f} is small but outside the ±{band:.1g} band "
                       f"in {inside.count(False)} of {len(inside)} runs")
        else:
            verdict = "does not hold"
        rows.append(("returns show no relevant autocorrelation", "≈ 0",
                     f"lag-1 acf {_fmt(am, ase)} (band ±{band:.1g})", verdict))
        adf = c["mispricing_adf"]
        rows.append(("price and value do not cointegrate (mispricing has a unit root)",
                     "no cointegration",
                     "ADF t of m_n: " + ", ".join(f"{x:.2f}" for x in adf) + " (5% critical -2.86)",
                     "holds" if adf and all(x > -2.86 for x in adf) else "does not hold"))
    a = s["always-active"]
    if a.get("mispricing_adf") is not None:
        slope, pred = a["mispricing_on_value_slope"], a["mispricing_on_value_slope_predicted"]
        rw = abs(slope - pred) <= 0.1 * abs(pred) and a["residual_stationary"]
        if rw and a["mispricing_unit_root"]:
            verdict = "holds"
        elif rw and a["mispricing_unit_root_long"]:
            verdict = (f"holds only with a long-lag ADF test ({a['mispricing_adf_long_lags']} "
                       f"lags); with {a['mispricing_adf_lags']} it rejects")
        elif rw:
            verdict = "holds only through the value regression: every ADF test on m_n rejects"
        else:
            verdict = "does not hold"
        rows.append(("always active: the mispricing is a random walk", "random walk",
                     f"m_n on v_n slope {slope:.4f} (predicted {pred:.4f}); ADF t of "
                     f"m_n + v_n/(1+alpha_vi) = {a['residual_adf']:.1f}; ADF t of m_n = "
                     f"{a['mispricing_adf']:.2f} ({a['mispricing_adf_lags']} lags), "
                     f"{a['mispricing_adf_long']:.2f} ({a['mispricing_adf_long_lags']} lags); "
                     f"5% critical {a['adf_critical_5pct']}", verdict))
        rows.append(("always active: returns are stationary", "stationary",
                     f"ADF t = {a['returns_adf']:.2f}; spectral radius of J = "
                     f"{a['spectral_radius']:.4f}",
                     "holds" if a["returns_stationary"] and a["spectral_radius"] < 1
                     else "does not hold"))
    return rows


def _differences(s: dict) -> list[str]:
    """Explanations, from the measured numbers, of the claims that do not simply hold."""
    out = []
    c, ly = s["critical"], s.get("lyapunov")
    runs = [x for x in c.get("runs", []) if "stylized" in x]
    lams = [(x["lyapunov"], x["lyapunov_stderr"]) for x in runs if _ok(x["lyapunov"])]
    lm = c.get("lyapunov_mean")
    if lams and all(x < 0 for x, _ in lams) and all(e > 0 for _, e in lams):
        below = min(-x / e for x, e in lams)
        text = (f"- **The critical point.** At c = 0.08 the largest Lyapunov exponent is "
                f"{lm:.2g} per step, at least {below:.0f} standard errors below zero in every "
                f"run: the market is slightly subcritical, with a correlation time of about "
                f"1/|lambda_1| = {1 / abs(lm):.0f} steps.")
        if ly is not None and _ok(ly["critical_capital"]):
            text += (f" The zero crossing is at c* = {_fmt(ly['critical_capital'], ly['critical_capital_stderr'], 4)} "
                     f"at p = 0.01 and at p* = {_fmt(ly['critical_activity'], ly['critical_activity_stderr'], 4)} "
                     "at c = 0.08 (figure `lyapunov/lyapunov_vs_parameters.png`): the paper's "
                     f"c = 0.08 lies {100 * (1 - 0.08 / ly['critical_capital']):.1f}% below c*. "
                     "The paper does not say how it located its critical point.")
        out.append(text)
        bm, bl = c.get("beta_1_mean"), c.get("beta_1_long_mean")
        rate, rate_se = _mean_se([x["stylized"]["vol_exp_rate"] for x in runs])
        if _ok(bm, bl) and bl > bm:
            text = (f"- **beta_1.** delta_1(tau) falls as tau^-{bm:.2f} on {c['beta_1_range']}, "
                    f"below the correlation time, which alone would read as long memory; past "
                    f"three correlation times it falls as tau^-{bl:.2f} on "
                    f"{c['beta_1_long_range']}, closer to the short-memory value 1 the paper "
                    "reports.")
            if all(d == "exponential" for d in c["vol_decay"]) and _ok(rate):
                text += (f" The volatility autocorrelation decays exponentially, at a fitted "
                         f"rate of {_fmt(rate, rate_se, 2)} per step against |lambda_1| = "
                         f"{abs(lm):.2g}: short memory, whose time scale is the distance to "
                         "the critical point.")
            out.append(text)
    a = s["always-active"]
    if a.get("mispricing_adf") is not None:
        slope, pred = a["mispricing_on_value_slope"], a["mispricing_on_value_slope_predicted"]
        rw = abs(slope - pred) <= 0.1 * abs(pred) and a["residual_stationary"]
        if rw and not a["mispricing_unit_root"]:
            out.append(
                f"- **Always active.** With constant coefficients, summing the aggregate law "
                f"gives m_n = -v_n/(1 + alpha_vi) + a stationary part (alpha_vi = "
                f"{a['alpha_vi']:g}); the regression of m_n on v_n recovers the slope "
                f"({slope:.4f} against {pred:.4f}), so the mispricing is a random walk as the "
                f"paper says. Its increments are dominated by the stationary part (variance "
                f"{a['rest_increment_variance']:.3g} per step against "
                f"{a['walk_increment_variance']:.2g} for the walk), which puts a root near -1 in "
                f"their moving average: the case where an ADF test with few lags over-rejects a "
                f"unit root (Schwert 1989). With {a['mispricing_adf_lags']} lags it gives "
                f"{a['mispricing_adf']:.1f}; with {a['mispricing_adf_long_lags']} lags, "
                f"{a['mispricing_adf_long']:.2f}.")
    if not out:
        out.append("- Every claim checked holds as stated.")
    return out


def _report(s: dict, elapsed: float) -> str:
    lines = [
        "# Reproducing Carvalho (2001), \"The Dynamics of the Linear Random Farmer Model\"",
        "",
        f"Made by `python run.py paper` in {elapsed:.0f} s with farmer-abm "
        f"{s['kesten']['versions'].get('farmer-abm')}, numpy {s['kesten']['versions'].get('numpy')}, "
        f"numba {s['kesten']['versions'].get('numba')}. Every number below is in the "
        "`summary.json` of its scenario folder; uncertainties are one standard error "
        "(across seeds where several were run). Verdicts follow the rules in "
        "`market/scenarios.py::_claims`.",
        "",
        "| claim | paper | ours | verdict |",
        "|---|---|---|---|",
    ]
    def cell(text):
        return str(text).replace("|", "\\|")

    for row in _claims(s):
        lines.append("| " + " | ".join(cell(x) for x in row) + " |")
    a = s["always-active"]
    blow = a["paper_capital_with_activity_1"]
    lines += ["", "## Where we differ from the paper, and why", ""]
    lines += _differences(s)
    lines += ["", "## Notes", "",
              (f"- With the paper's c = {blow['capital']:g} and activity 1 the market explodes at "
               f"step {blow['diverged_at_step']}; the always-active scenario therefore uses "
               f"c = {a['parameters']['capital']:g}, the same expected active capital."
               if blow["diverged_at_step"] is not None else
               f"- With the paper's c = {blow['capital']:g} and activity 1 the market did not "
               f"explode within the steps tried; the always-active scenario uses "
               f"c = {a['parameters']['capital']:g}, the same expected active capital."),
              f"- Sizes: value investors {s['value-investors']['steps']:,} steps x "
              f"{len(s['value-investors']['seeds'])} seeds; critical {s['critical']['steps']:,} "
              f"steps x {len(s['critical']['seeds'])} seeds; always active {a['steps']:,} steps. "
              "`--steps` and `--seeds` make them larger (the always-active run stays at most "
              "50,000 steps: each of its steps asks all 10^4 traders).",
              ""]
    for name in ("kesten", "value-investors", "critical", "always-active", "lyapunov"):
        sub = s.get(name)
        if sub and sub.get("figures"):
            lines.append(f"## {name}")
            lines.append("")
            for fig in sub["figures"]:
                lines.append(f"![{fig}]({name}/{fig})")
            lines.append("")
    return "\n".join(lines)


def paper(out="results/paper", steps: int | None = None, seeds: int | None = None,
          quiet=False) -> dict:
    """Run every scenario into ``out/<scenario>/`` and write ``out/REPORT.md``.

    ``steps`` and ``seeds``, when given, replace each scenario's defaults (the always-active
    run, whose every step asks all 10^4 traders, is capped at 50,000 steps).
    """
    _check_sizes(steps, seeds)
    start = time.perf_counter()
    out = Path(out)
    scale = {} if steps is None else {"steps": steps}
    many = {} if seeds is None else {"seeds": seeds}
    s = {"kesten": kesten(out / "kesten")}
    s["value-investors"] = value_investors(out / "value-investors", quiet=quiet, **scale, **many)
    s["critical"] = critical(out / "critical", quiet=quiet, **scale, **many,
                             **({} if steps is None else {"lyapunov_steps": steps}))
    s["always-active"] = always_active(out / "always-active", quiet=quiet,
                                       **({} if steps is None else {"steps": min(steps, 50_000)}))
    s["lyapunov"] = lyapunov(out / "lyapunov", quiet=quiet,
                             **({} if steps is None else {"steps": steps}))
    elapsed = time.perf_counter() - start
    write_text(out / "REPORT.md", _report(s, elapsed))
    summary = {"scenario": "paper", "wall_seconds": elapsed,
               "claims": [dict(zip(("claim", "paper", "ours", "verdict"), row)) for row in _claims(s)]}
    write_json(out / "summary.json", summary)
    return summary
