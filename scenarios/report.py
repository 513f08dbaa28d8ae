"""REPORT.md from the scenario results: the claims table, the differences, the figures.

Nothing here decides anything: verdicts come from :mod:`scenarios.claims`, numbers from the
scenario results. The text under the table explains each claim that does not simply hold,
from the same numbers the table prints.
"""

from __future__ import annotations

import math

from .claims import APPROX, FAILS, HOLDS, INCONCLUSIVE, NOT_MEASURED, PAPER, evaluate

__all__ = ["render"]

ORDER = ("kesten", "value-investors", "critical", "always-active", "lyapunov",
         "self-organisation")


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _differences(results: dict, verdicts: dict) -> list[str]:
    out = []
    c, ly = results["critical"], results["lyapunov"]
    lyap = verdicts["lyapunov"]
    if lyap[1].word in (FAILS, APPROX) and _finite(c.lyapunov_mean) and c.lyapunov_mean != 0:
        side = "subcritical" if c.lyapunov_mean < 0 else "supercritical"
        text = (f"- **The critical point.** At c = {PAPER['critical_capital']:g} the largest "
                f"Lyapunov exponent is {lyap[0].text}: {lyap[1].reason}. The market is "
                f"slightly {side}, with a correlation time of about 1/|lambda_1| = "
                f"{1 / abs(c.lyapunov_mean):.0f} steps.")
        if _finite(ly.critical_capital):
            text += (f" The zero crossing is at c* = {verdicts['critical-capital'][0].text} at "
                     f"p = {PAPER['critical_activity']:g}, and p* = "
                     f"{verdicts['critical-activity'][0].text} at c = "
                     f"{PAPER['critical_capital']:g} (figure "
                     "`lyapunov/lyapunov_vs_parameters.png`): the paper's c lies "
                     f"{100 * abs(1 - PAPER['critical_capital'] / ly.critical_capital):.1f}% "
                     f"{'below' if PAPER['critical_capital'] < ly.critical_capital else 'above'}"
                     " c*. The paper does not say how it located its critical point.")
        out.append(text)
    beta = verdicts["beta"]
    if beta[1].word != NOT_MEASURED:
        out.append(
            f"- **beta_1.** delta_1(tau) falls as tau^-{c.beta_1_mean:.2f} on "
            f"{c.beta_1_range}, below the correlation time, which alone would read as long "
            f"memory. Past three correlation times it falls as tau^-{c.beta_1_long_mean:.2f} "
            f"on {c.beta_1_long_range}. A series whose volatility autocorrelation decays "
            f"exponentially (as fitted here, at {c.vol_exp_rate_mean:.2g} per step) is short-"
            f"memory, yet on that finite window its delta_1 falls only as "
            f"tau^-{c.beta_1_short_memory_mean:.2f}: the right comparison for the paper's "
            f"'close to 1' ({beta[1].reason}).")
    acf = verdicts["acf"]
    if acf[1].word in (APPROX, FAILS):
        out.append(f"- **Return autocorrelation.** {acf[0].text}: {acf[1].reason}. The band "
                   "±1.96/sqrt(n) assumes independent data; with clustered volatility the "
                   "spread between independent runs is the honest yardstick.")
    a = results["always-active"].measured
    walk = verdicts["always-walk"]
    if walk[1].word == APPROX and a:
        out.append(
            f"- **Always active.** With constant coefficients, summing the aggregate law gives "
            f"m_n = -v_n/(1 + alpha_vi) + a stationary part (alpha_vi = {a['alpha_vi']:g}); "
            f"the regression of m_n on v_n recovers the slope "
            f"({a['mispricing_on_value_slope']:.4f} against "
            f"{a['mispricing_on_value_slope_predicted']:.4f}), so the mispricing is a random "
            f"walk as the paper says. Its increments are dominated by the stationary part "
            f"(variance {a['rest_increment_variance']:.3g} per step against "
            f"{a['walk_increment_variance']:.2g} for the walk), which puts a root near -1 in "
            f"their moving average: the case where an ADF test with few lags over-rejects a "
            f"unit root (Schwert 1989). With {a['mispricing_adf_lags']} lags it gives "
            f"{a['mispricing_adf']:.1f}; with {a['mispricing_adf_long_lags']} lags, "
            f"{a['mispricing_adf_long']:.2f}.")
    for key, (m, v) in verdicts.items():
        if v.word == INCONCLUSIVE:
            out.append(f"- **{key}: inconclusive.** {m.text}: {v.reason}. More runs or longer "
                       "runs would decide it.")
        if v.word == NOT_MEASURED:
            out.append(f"- **{key}: not measured.** {m.text or v.reason}.")
    if not out:
        out.append("- Every claim checked holds as stated.")
    return out


def render(results: dict, elapsed: float) -> str:
    """The text of REPORT.md for ``results`` (scenario name -> result) made in ``elapsed`` s."""
    decided = evaluate(results)
    verdicts = {claim.key: (m, v) for claim, m, v in decided}
    ver = results["kesten"].versions
    counts = {w: sum(v.word == w for _, _, v in decided)
              for w in (HOLDS, APPROX, INCONCLUSIVE, FAILS, NOT_MEASURED)}
    lines = [
        "# Reproducing Carvalho (2001), \"The Dynamics of the Linear Random Farmer Model\"",
        "",
        f"Made by `python run.py paper` in {elapsed:.0f} s with farmer-abm "
        f"{ver.get('farmer-abm')}, numpy {ver.get('numpy')}, numba {ver.get('numba')}. Every "
        "number below is in the `summary.json` of its scenario folder; uncertainties are one "
        "standard error, between independent runs unless the cell says otherwise. Each "
        "verdict follows from the numbers in its row by the rule named in "
        "`scenarios/claims.py` (the 'why' column gives the rule's arithmetic).",
        "",
        "Verdicts: " + ", ".join(f"{n} {w}" for w, n in counts.items() if n) + ".",
        "",
        "| claim | paper | ours | verdict | why |",
        "|---|---|---|---|---|",
    ]
    for claim, m, v in decided:
        lines.append("| " + " | ".join(_cell(x) for x in (claim.says, claim.paper, m.text,
                                                            v.word, v.reason)) + " |")
    aa = results["always-active"]
    lines += ["", "## Where we differ from the paper, and why", ""]
    lines += _differences(results, verdicts)
    if results.get("self-organisation") is not None:
        from .self_organisation import report_section

        lines += ["", "# Beyond the paper", "", report_section(results["self-organisation"])]
    blow = aa.paper_capital_diverged_at_step
    lines += ["", "## Notes", "",
              (f"- With the paper's c = {aa.paper_capital:g} and activity 1 the market explodes "
               f"at step {blow}; the always-active scenario therefore uses "
               f"c = {aa.parameters['capital']:g}, the same expected active capital."
               if blow is not None else
               f"- With the paper's c = {aa.paper_capital:g} and activity 1 the market did not "
               f"explode within the steps tried; the always-active scenario uses "
               f"c = {aa.parameters['capital']:g}, the same expected active capital."),
              f"- Sizes: value investors {results['value-investors'].steps:,} steps x "
              f"{results['value-investors'].seeds} runs; critical "
              f"{results['critical'].steps:,} steps x {len(results['critical'].runs)} runs; "
              f"always active {aa.steps:,} steps; Lyapunov grid "
              f"{results['lyapunov'].steps:,} steps a point. `--steps N` gives every "
              "scenario (and every Lyapunov estimate) N steps, the always-active run at most "
              "50,000; `--seeds` sets the runs of each. Runs are seeded from one root seed per "
              "scenario with `numpy.random.SeedSequence.spawn`.",
              ""]
    for name in ORDER:
        res = results.get(name)
        if res is not None and res.figures:
            lines += [f"## {name}", ""]
            lines += [f"![{fig}]({name}/{fig})" for fig in res.figures]
            lines.append("")
    return "\n".join(lines)
