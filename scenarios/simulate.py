"""One run of the model from keyword parameters, written to a folder: the ``simulate`` job.

:func:`simulate` builds a :class:`~market.FarmerModel`, runs it, and (given ``out``) writes
``series.csv`` (the frame of :meth:`FarmerModel.results`) and ``summary.json`` (every
parameter, the seed, package versions, steps run, wall time and statistics of the returns). A
divergence is not an error here: the run stops, what was simulated is written, and the summary
says where and why (``summary["diverged"]``).
"""

from __future__ import annotations

import inspect
import time
from pathlib import Path

from .io import return_statistics, versions, write_frame, write_json
from .model import FarmerModel, MarketDivergence

__all__ = ["simulate", "MODEL_KEYWORDS"]

#: The keywords of FarmerModel that a simulation takes, with their defaults (read off the
#: signature, so that the two never disagree; rng and the run options are simulate's own).
MODEL_KEYWORDS = {
    name: p.default
    for name, p in inspect.signature(FarmerModel).parameters.items()
    if name not in ("rng", "divergence_threshold", "record_active")
}


def simulate(params: dict, steps: int, seed: int | None = None, out=None, engine: str = "auto",
             progress: bool | None = None):
    """Run one model and summarise it; return ``(model, summary)``.

    Parameters
    ----------
    params : dict
        Keywords of :class:`FarmerModel` (see :data:`MODEL_KEYWORDS`); unknown keys raise.
    steps : int
        Steps to run.
    seed : int, optional
        The generator's seed; ``None`` draws one and records it.
    out : path, optional
        Folder to write ``series.csv`` and ``summary.json`` into (created if needed).
    """
    unknown = sorted(set(params) - set(MODEL_KEYWORDS))
    if unknown:
        raise ValueError(f"params: unknown model keywords {unknown}; known: {list(MODEL_KEYWORDS)}")
    kwargs = {**MODEL_KEYWORDS, **params}
    model = FarmerModel(**kwargs, rng=seed)
    start = time.perf_counter()
    diverged = None
    try:
        model.run(steps, progress=progress, engine=engine)
    except MarketDivergence as exc:
        diverged = {"step": exc.step, "quantity": exc.quantity, "message": str(exc)}
    wall = time.perf_counter() - start
    frame = model.results()
    summary = {
        "parameters": kwargs,
        "seed": model.seed,
        "steps_requested": steps,
        "steps_run": model.steps,
        "engine": engine,
        "wall_seconds": wall,
        "diverged": diverged,
        "returns": return_statistics(frame["ret"].to_numpy()),
        "mean_active": {
            "value": float(frame["active_value"].mean()) if len(frame) else 0.0,
            "trend": float(frame["active_trend"].mean()) if len(frame) else 0.0,
        },
        "versions": versions(),
    }
    if out is not None:
        out = Path(out)
        write_frame(out / "series.csv", frame)
        write_json(out / "summary.json", summary)
        summary["files"] = [str(out / "series.csv"), str(out / "summary.json")]
    return model, summary
