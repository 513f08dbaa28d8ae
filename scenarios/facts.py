"""``run.py facts``: the stylized facts of real indices, and of a simulated market beside them.

:func:`facts` loads each data source (:func:`analysis.data.load_prices`: ``"sp500"``,
``"nasdaq"`` or a CSV/Parquet file), optionally simulates a market for as many days as the
first source has returns (:func:`scenarios.daily.simulate_daily`), and measures them all with
one call of :func:`analysis.stylized.compare_facts`: a :class:`analysis.stylized.FactsTable`
whose ``to_dict()`` is the ``--json`` output, ``{label: {"statistics": {name: {"value",
"stderr"}}, ...}}`` with the names of :data:`analysis.stylized.STATISTICS`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from analysis.data import load_prices
from analysis.stylized import compare_facts

__all__ = ["facts", "DEFAULT_DAYS"]

#: Days simulated when no data source sets the length (the 5030 returns of arch's series).
DEFAULT_DAYS = 5030


def facts(data=("sp500",), *, simulate: dict | None = None, model: str = "farmer",
          steps_per_day: int = 1, days: int | None = None, seed: int = 0,
          bootstrap: int = 500, date_column: str = "Date", price_column: str | None = None,
          volume_column: str | None = None, plot=None):
    """The stylized facts of the ``data`` sources and of an optional simulated market.

    Parameters
    ----------
    data : sequence of str or path
        Sources for :func:`analysis.data.load_prices` (may be empty when ``simulate`` is
        given).
    simulate : dict, optional
        Parameters of ``model`` (:func:`scenarios.daily.simulate_daily`): a simulated series
        labelled ``"<model> (simulated)"`` is added. Bad parameters are refused
        (:func:`scenarios.daily.model_keywords`) before any source is read.
    steps_per_day : int
        Model steps summed into one daily return.
    days : int, optional
        Days simulated; default the first source's number of returns (else
        :data:`DEFAULT_DAYS`).
    seed : int
        Root seed: the model gets ``SeedSequence(seed).spawn(2)[0]``, the bootstraps the other.
    bootstrap : int
        Stationary-bootstrap resamples per series.
    date_column, price_column, volume_column
        Column names for a file source (:func:`analysis.data.load_prices`).
    plot : path, optional
        Write the side-by-side figure there (PNG, atomically).

    Returns
    -------
    analysis.stylized.FactsTable
    """
    from market.io import atomic_write

    from .daily import model_keywords, simulate_daily

    if isinstance(data, (str, Path)):
        data = [data]
    data = list(data)
    if not data and simulate is None:
        raise ValueError("source: give a data source (sp500, nasdaq or a file) or --simulate")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    if simulate is not None:
        model_keywords(model, simulate)  # bad parameters refused before any data is read
    series, volume = {}, {}
    for source in data:
        prices = load_prices(source, date_column=date_column, price_column=price_column,
                             volume_column=volume_column)
        label = prices.name
        series[label] = prices.returns()
        if prices.volume is not None:
            volume[label] = prices.return_volume()
    model_ss, boot_ss = np.random.SeedSequence(seed).spawn(2)
    if simulate is not None:
        n = days if days is not None else (next(iter(series.values())).size if series
                                           else DEFAULT_DAYS)
        series[f"{model} (simulated)"] = simulate_daily(model, simulate, n, steps_per_day,
                                                        np.random.default_rng(model_ss))
    table = compare_facts(series, volume=volume, bootstrap=bootstrap,
                          rng=np.random.default_rng(boot_ss))
    if plot is not None:
        from .common import pyplot

        plt = pyplot()
        fig, ax = plt.subplots(figsize=(7, 4.5))
        table.plot(ax=ax)
        with atomic_write(Path(plot), "wb") as handle:
            fig.savefig(handle, format="png", dpi=120, bbox_inches="tight")
        plt.close(fig)
    return table
