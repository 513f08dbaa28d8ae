"""Value investors only, in closed form: the binomial moments, the intervals and Kesten's mu.

Paper section 2.4 and appendix B (``docs/model.md``, "Value investors only"): with ``N``
investors of normalised capital ``alpha`` and activity ``p``, ``E[alpha_n^k] = alpha^k M^(k)``;
the paper's case ``N = 1000, p = 9.5e-3, alpha = 0.1`` gives 0.95, 0.996598, 1.13478 and
``alpha`` in ``I_{2,3}``, so Kesten's exponent ``mu`` lies between 2 and 3, "very close to 2".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.kesten import (
    activity_moment,
    binomial_moment,
    kesten_exponent,
    moment_intervals,
)
from market.io import write_frame

from .common import ScenarioResult, Timer, pyplot, save_figure

__all__ = ["KestenScenario", "kesten"]


@dataclass(frozen=True, eq=False, kw_only=True)
class KestenScenario(ScenarioResult):
    """Moments, intervals and ``mu`` of the value-investor Kesten process.

    Attributes
    ----------
    binomial_moments : dict
        ``M^(k)`` for ``k = 1..4`` (keys ``"M1"`` ..).
    activity_moments : dict
        ``E[alpha_n^k]`` for ``k = 1..4`` (keys ``"E[alpha^1]"`` ..).
    intervals : list of dict
        ``I_{k,k+1}`` for ``k = 1..6``: ``{"k", "lower", "upper"}``.
    interval_k : int or None
        The ``k`` with ``alpha`` in ``I_{k,k+1}``.
    mu : float
        Kesten's exponent, the root of ``E[alpha_n^mu] = 1``.
    """

    name = "kesten"

    binomial_moments: dict
    activity_moments: dict
    intervals: list
    interval_k: int | None
    mu: float


def kesten(out=None, n: int = 1000, p: float = 9.5e-3, alpha: float = 0.1,
           quiet: bool = True) -> KestenScenario:
    """Compute the moments, intervals and ``mu``; with ``out``, write the figure and CSV."""
    timer = Timer()
    ks = np.arange(1, 5).astype(float)
    m = binomial_moment(ks, n, p)
    e = activity_moment(ks, n, p, alpha)
    intervals = moment_intervals(n, p, k_max=6)
    res = kesten_exponent(n, p, alpha)
    figures = ()
    if out is not None:
        out = Path(out)
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6, 4))
        res.plot(ax=ax)
        ax.set_title(f"Kesten: log E[alpha_n^s], N={n}, p={p:g}, alpha={alpha:g}; "
                     f"mu = {res.mu:.4f}")
        figures = (save_figure(fig, out / "kesten_moments.png"),)
        write_frame(out / "kesten_moments.csv",
                    pd.DataFrame({"s": res.s, "log_moment": res.log_moment}).set_index("s"))
    result = KestenScenario(
        parameters={"n": n, "p": p, "alpha": alpha},
        binomial_moments={f"M{int(k)}": float(v) for k, v in zip(ks, m)},
        activity_moments={f"E[alpha^{int(k)}]": float(v) for k, v in zip(ks, e)},
        intervals=[{"k": int(k), "lower": float(lo), "upper": float(hi)}
                   for k, lo, hi in zip(intervals.k, intervals.lower, intervals.upper)],
        interval_k=res.interval,
        mu=float(res.mu),
        figures=figures,
        wall_seconds=timer.elapsed,
    )
    if out is not None:
        result.write_summary(out)
    return result
