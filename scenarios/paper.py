"""The main job: every scenario into one folder, then REPORT.md (``python run.py paper``)."""

from __future__ import annotations

from pathlib import Path

from market.io import write_json, write_text

from .always_active import always_active
from .claims import evaluate
from .common import Timer, check_sizes
from .critical import critical
from .kesten import kesten
from .lyapunov import lyapunov
from .report import render
from .value_investors import value_investors

__all__ = ["paper", "ALWAYS_ACTIVE_MAX_STEPS"]

#: The always-active run asks every trader at every step; ``--steps`` is capped here for it.
ALWAYS_ACTIVE_MAX_STEPS = 50_000


def paper(out="results/paper", steps: int | None = None, seeds: int | None = None,
          quiet: bool = False) -> dict:
    """Run every scenario into ``out/<scenario>/`` and write ``out/REPORT.md``.

    ``steps`` and ``seeds``, when given, replace each scenario's defaults. Returns the
    scenario results by name; ``out/summary.json`` holds every claim with its verdict.
    """
    check_sizes(steps, seeds)
    timer = Timer()
    out = Path(out)
    scale = {} if steps is None else {"steps": steps}
    many = {} if seeds is None else {"seeds": seeds}
    results = {"kesten": kesten(out / "kesten")}
    results["value-investors"] = value_investors(out / "value-investors", quiet=quiet,
                                                 **scale, **many)
    results["critical"] = critical(out / "critical", quiet=quiet, **scale, **many,
                                   **({} if steps is None else {"lyapunov_steps": steps}))
    results["always-active"] = always_active(
        out / "always-active", quiet=quiet,
        **({} if steps is None else {"steps": min(steps, ALWAYS_ACTIVE_MAX_STEPS)}))
    results["lyapunov"] = lyapunov(out / "lyapunov", quiet=quiet, **scale)
    elapsed = timer.elapsed
    write_text(out / "REPORT.md", render(results, elapsed))
    write_json(out / "summary.json", {
        "scenario": "paper", "wall_seconds": elapsed,
        "claims": [{"key": c.key, "claim": c.says, "paper": c.paper, "ours": m.text,
                    "value": m.value, "stderr": m.stderr, "how": m.how, "verdict": v.word,
                    "why": v.reason} for c, m, v in evaluate(results)]})
    return results
