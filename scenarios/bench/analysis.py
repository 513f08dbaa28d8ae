"""Analysis benchmark: the estimators of the paper's figures 1, 3 and 4 on 10^7 points.

On ``n`` Student-t(3) returns (fat tails with index 3, as the paper's critical run) this times

- ``analysis.tails.alternative_hill`` with its default arguments (figure 1), target 5 s;
- ``analysis.correlations.autocorrelation`` to lag 1000 of ``r`` and of ``|r|`` together
  (figure 3), target 2 s;
- ``analysis.correlations.cumulative_variance`` on its 30 default window lengths (figure 4),
  target 2 s;
- the fit of ``delta_1`` from ``tau = 1000`` to ``min(10^5, n / 100)`` with
  :data:`BOOTSTRAP_REPLICATES` block-bootstrap replicates (the critical scenario's long-range
  fit, which draws 100), no target;
- ``analysis.lyapunov.largest_lyapunov`` on the paper's critical population (``N_v = N_tf =
  5000``, ``c = 0.08``, ``p = 0.01``, lags uniform on 1..100, ``lambda = 1``) over ``n / 10``
  steps (10^6 by default), target 2 s once compiled;
- ``market.lyapunov.critical_capital`` on the same population with ``n / 20`` steps per
  evaluation (5 x 10^5, as the paper's lyapunov scenario) in the bracket (0.04, 0.12), twice:
  with the common seed's active sets kept and replayed (the default), and drawn afresh at
  every evaluation (``replay_bytes=0``); same result to the bit, no target;
- ``market.lyapunov.critical_activity`` likewise in the bracket (0.005, 0.015), with the
  common seed's exponentials kept (the default) and drawn at every evaluation.

Each function is called once to warm up (numba compilation or cache load, first-touch page
faults); that call is reported as ``first_seconds`` and left out of the statistics. Then it is
called ``repeats`` more times and the median, minimum and maximum are reported. Targets apply to the
default sizes. The machine may be shared: the minimum is the better guide to what the code can
do, the median to what a user will see. A function that cannot be imported is skipped with a
warning.

Run ``python -m scenarios.bench.analysis`` (or ``python run.py bench``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

#: Target wall time of one call (median), at the default sizes.
TARGETS = {
    "alternative_hill": 5.0,
    "autocorrelation": 2.0,
    "cumulative_variance": 2.0,
    "largest_lyapunov": 2.0,
}

#: The sizes the targets are set for: returns, and steps of the Lyapunov run.
DEFAULT_N, DEFAULT_LYAPUNOV_STEPS = 10**7, 10**6

#: Largest lag of the autocorrelations timed.
ACF_LAGS = 1000

#: Replicates of the timed block-bootstrap fit.
BOOTSTRAP_REPLICATES = 10


def _measure(name: str, size: int, target: float | None, call, repeats: int,
             default: int = DEFAULT_N) -> dict:
    start = time.perf_counter()
    call()
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {
        "name": name,
        "n": int(size),
        "repeats": repeats,
        "median_seconds": median,
        "min_seconds": min(times),
        "max_seconds": max(times),
        "seconds_all": times,
        "first_seconds": first,
        "target_seconds": target,
        "at_target_size": bool(size >= default),
        "meets_target": None if target is None else bool(median <= target),
    }


def run(n: int = 10**7, repeats: int = 3, seed: int = 0, *, lyapunov_steps: int | None = None
        ) -> list[dict]:
    """Time the analysis functions; return one row per function.

    Parameters
    ----------
    n : int
        Number of Student-t(3) returns (>= 10 * ACF_LAGS).
    repeats : int
        Timed calls per function after the warm-up call (>= 1).
    seed : int
        Seed of the returns and of the Lyapunov run.
    lyapunov_steps : int, optional
        Steps of the Lyapunov run; default ``n // 10`` (10^6 at the default ``n``).

    Returns
    -------
    list of dict
        Keys ``name``, ``n`` (points or steps), ``repeats``, ``median_seconds``,
        ``min_seconds``, ``max_seconds``, ``seconds_all`` (every timed call),
        ``first_seconds`` (the warm-up call), ``target_seconds``, ``meets_target`` (median
        within target), ``at_target_size`` (the size is at least the one the target is set
        for, :data:`DEFAULT_N` or :data:`DEFAULT_LYAPUNOV_STEPS`).
    """
    from analysis.correlations import (
        autocorrelation,
        cumulative_variance,
        log_spaced_taus,
    )
    from analysis.tails import alternative_hill
    from market.lyapunov import critical_activity, critical_capital, largest_lyapunov
    from market.population import as_generator, build_population

    if isinstance(n, bool) or not isinstance(n, int) or n < 10 * ACF_LAGS:
        raise ValueError(f"n: expected an integer >= {10 * ACF_LAGS}, got {n!r}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats: expected an integer >= 1, got {repeats!r}")
    steps = n // 10 if lyapunov_steps is None else lyapunov_steps
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"lyapunov_steps: expected an integer >= 1, got {steps!r}")

    r = as_generator(seed).standard_t(3, n)
    rows = []

    rows.append(_measure("alternative_hill", n, TARGETS["alternative_hill"],
                         lambda: alternative_hill(r), repeats))

    def both_acfs():
        autocorrelation(r, ACF_LAGS)
        autocorrelation(r, ACF_LAGS, absolute=True)

    rows.append(_measure(f"autocorrelation r and |r|, lags 0..{ACF_LAGS}", n,
                         TARGETS["autocorrelation"], both_acfs, repeats))

    taus = log_spaced_taus(n)
    rows.append(_measure(f"cumulative_variance, {taus.size} taus up to {int(taus[-1])}", n,
                         TARGETS["cumulative_variance"],
                         lambda: cumulative_variance(r, 1.0, taus), repeats))

    # The critical scenario's long-range fit: window lengths up to 10^5, fitted from 1000 on,
    # with a block bootstrap (the scenario draws 100 replicates; each costs about as much as
    # the window variances themselves).
    long_taus = np.unique(np.round(np.logspace(0, 5, 50)).astype(np.int64))
    long_taus = long_taus[long_taus <= max(2000, n // 100)]
    delta = cumulative_variance(r, 1.0, long_taus)
    hi = int(long_taus[-1])
    rows.append(_measure(
        f"delta_1 fit, {BOOTSTRAP_REPLICATES} bootstrap replicates, tau 1000..{hi}", n, None,
        # Blocks of n / 20, the longest the fit takes (its default, 10 tau_max, is capped there).
        lambda: delta.fit(tau_range=(1000, hi), bootstrap=BOOTSTRAP_REPLICATES,
                          block_length=n // 20, rng=seed), repeats))

    population = build_population(5000, 5000, capital=0.08, activity=0.01, lag=(1, 100),
                                  liquidity=1.0, rng=0)
    rows.append(_measure("largest_lyapunov, critical population", steps,
                         TARGETS["largest_lyapunov"],
                         lambda: largest_lyapunov(population, steps=steps, rng=seed),
                         repeats, default=DEFAULT_LYAPUNOV_STEPS))
    search_steps = steps // 2
    for label, budget in (("active sets replayed", None), ("drawn at every evaluation", 0)):
        rows.append(_measure(
            f"critical_capital, {label}", search_steps, None,
            lambda budget=budget: critical_capital(population, steps=search_steps, rng=seed,
                                                   bracket=(0.04, 0.12), replay_bytes=budget),
            repeats, default=DEFAULT_LYAPUNOV_STEPS // 2))
    for label, budget in (("exponentials kept", None), ("drawn at every evaluation", 0)):
        rows.append(_measure(
            f"critical_activity, {label}", search_steps, None,
            lambda budget=budget: critical_activity(population, steps=search_steps, rng=seed,
                                                    bracket=(0.005, 0.015),
                                                    replay_bytes=budget),
            repeats, default=DEFAULT_LYAPUNOV_STEPS // 2))
    return rows


def print_table(rows: list[dict], file=None) -> None:
    """Print the rows of :func:`run` as a table."""
    file = sys.stdout if file is None else file
    print(f"{'benchmark':<52}{'n':>12}{'median s':>10}{'min s':>9}{'max s':>9}{'first s':>9}"
          f"{'target s':>10}  ok", file=file)
    for row in rows:
        target, ok = row["target_seconds"], row["meets_target"]
        print(f"{row['name']:<52}{row['n']:>12,}{row['median_seconds']:>10.3f}"
              f"{row['min_seconds']:>9.3f}{row['max_seconds']:>9.3f}{row['first_seconds']:>9.3f}"
              f"{'-' if target is None else f'{target:.1f}':>10}  "
              f"{'-' if ok is None else 'yes' if ok else 'NO'}", file=file)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scenarios.bench.analysis",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10**7, help="number of returns (default 1e7)")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per function")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    try:
        rows = run(n=args.n, repeats=args.repeats, seed=args.seed)
    except ValueError as exc:
        parser.exit(2, f"error: {exc}\n")
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
