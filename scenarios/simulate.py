"""One run of the model from keyword parameters, written to a folder: the ``simulate`` job.

:func:`simulate` builds a :class:`~market.FarmerModel`, runs it, and (given ``out``) writes
``series.csv`` (the frame of :meth:`FarmerModel.results`) and ``summary.json`` (every
parameter, the seed, package versions, steps run, wall time and statistics of the returns). A
divergence is not an error here: the run stops, what was simulated is written, and the summary
says where and why (``summary["diverged"]``).
"""

from __future__ import annotations

import inspect
import os
import tempfile
import time
from pathlib import Path

from market.io import return_statistics, versions, write_frame, write_json
from market.model import FarmerModel, MarketDivergence

__all__ = ["simulate", "MODEL_KEYWORDS", "check_memory", "check_output_folder"]

#: The keywords of FarmerModel that a simulation takes, with their defaults (read off the
#: signature, so that the two never disagree; rng and the run options are simulate's own).
MODEL_KEYWORDS = {
    name: p.default
    for name, p in inspect.signature(FarmerModel).parameters.items()
    if name not in ("rng", "divergence_threshold", "record_active", "agent_reporters")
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
    check_memory(steps)
    if out is not None:
        check_output_folder(out)
    kwargs = {**MODEL_KEYWORDS, **params}
    start = time.perf_counter()
    model = FarmerModel(**kwargs, rng=seed)
    diverged = None
    try:
        model.run(steps, progress=progress, engine=engine)
    except MarketDivergence as exc:
        diverged = {"step": exc.step, "quantity": exc.quantity, "message": str(exc)}
    simulated = time.perf_counter() - start
    frame = model.results()
    summary = {
        "parameters": kwargs,
        "seed": model.seed,
        "steps_requested": steps,
        "steps_run": model.steps,
        "engine_requested": engine,
        "engine": getattr(model, "last_engine", None) or engine,
        "simulate_seconds": simulated,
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
        summary["write_seconds"] = time.perf_counter() - start - simulated
    summary["wall_seconds"] = time.perf_counter() - start
    if out is not None:
        write_json(out / "summary.json", summary)
        summary["files"] = [str(out / "series.csv"), str(out / "summary.json")]
    return model, summary


#: Bytes a step of the series costs at its peak (9 columns of 8 bytes, kept and then copied
#: into the results frame and its CSV text).
BYTES_PER_STEP = 3 * 72


def physical_memory() -> int | None:
    """This machine's physical memory in bytes, or None where it cannot be read."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(steps: int, fraction: float = 0.5) -> None:
    """Refuse, before any work, a run whose series would not fit in ``fraction`` of memory."""
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps: expected an integer >= 0, got {steps!r}")
    total = physical_memory()
    need = steps * BYTES_PER_STEP
    if total is not None and need > fraction * total:
        raise ValueError(
            f"steps: {steps:,} steps need about {need / 2**30:,.1f} GiB of memory for the "
            f"series, more than half of this machine's {total / 2**30:.1f} GiB; run at most "
            f"{int(fraction * total // BYTES_PER_STEP):,} steps")


def check_output_folder(out) -> Path:
    """``out`` is a folder that exists or can be made, and can be written; checked up front."""
    text = str(out)
    if not text.strip():
        raise ValueError("out: expected a folder name, got an empty string")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out: {text!r} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise ValueError(f"out: cannot write into {text!r} ({exc.strerror or exc})") from None
    return path
