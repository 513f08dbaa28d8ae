"""Sweep benchmark: throughput with one and two Dask workers, and the scheduler's overhead.

Cells are runs of the paper's critical population (``scenarios.critical.CRITICAL``, 10^4
traders) measured by their variance only, so that a cell's time is the simulation's. Each
configuration gets a fresh ``LocalCluster``; one warm-up cell per worker (numba cache load,
first-touch memory) runs before the clock starts. Reported per configuration:

- ``cells_per_s``: finished cells over the wall time of the timed sweep;
- ``overhead``: ``(wall x workers - sum of the cells' own run times) / sum of run times``, the
  share of worker time not spent inside a cell (scheduling, transfer, writing the files).

The targets of the sweep issue: two workers at least 1.7 times the throughput of one, for
cells of 10^6 steps; overhead below 5% of a cell at 10^5 steps.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time

__all__ = ["run", "print_table"]


def _spec(steps: int, cells: int, seed: int):
    from scenarios.critical import CRITICAL
    from scenarios.sweep import SweepSpec

    base = {k: v for k, v in CRITICAL.items() if k != "lag"}
    base["lag"] = "1:100"
    return SweepSpec(base=base, points=[{} for _ in range(cells)], seeds=1, seed=seed,
                     steps=steps, measures={"variance": {}}, name=f"bench-{steps}")


def _one(workers: int, steps: int, cells: int) -> dict:
    from scenarios.executor import dask_client
    from scenarios.sweep import run_sweep

    with dask_client(workers=workers) as client:
        with tempfile.TemporaryDirectory() as warm:
            run_sweep(_spec(1000, workers, seed=1), warm, client=client, progress=False)
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            table = run_sweep(_spec(steps, cells, seed=2), out, client=client, progress=False)
            wall = time.perf_counter() - start
    busy = float(table["seconds"].sum())
    return {"workers": workers, "steps": steps, "cells": cells, "wall_s": wall,
            "cells_per_s": cells / wall, "cell_s_median": float(statistics.median(
                table["seconds"])), "overhead": (wall * workers - busy) / busy}


def run(quick: bool = False, echo: bool = True) -> dict:
    """Time sweeps of 10^6-step cells on 1 and 2 workers, and of 10^5-step cells on 2."""
    big, cells = (100_000, 4) if quick else (1_000_000, 8)
    rows = [_one(1, big, cells), _one(2, big, cells), _one(2, 100_000, 4 * cells)]
    result = {"rows": rows, "speedup_2_vs_1": rows[1]["cells_per_s"] / rows[0]["cells_per_s"],
              "targets": {"speedup_2_vs_1": 1.7, "overhead_at_1e5": 0.05}}
    if echo:
        print_table(result)
    return result


def print_table(result: dict) -> None:
    print(f"\n{'workers':>8}{'steps':>11}{'cells':>7}{'wall s':>9}{'cells/s':>9}"
          f"{'cell s':>8}{'overhead':>10}")
    for r in result["rows"]:
        print(f"{r['workers']:>8}{r['steps']:>11,}{r['cells']:>7}{r['wall_s']:>9.2f}"
              f"{r['cells_per_s']:>9.3f}{r['cell_s_median']:>8.2f}{r['overhead']:>9.1%}")
    print(f"sweep throughput, 2 workers against 1: {result['speedup_2_vs_1']:.2f}x "
          f"(target {result['targets']['speedup_2_vs_1']}x)")


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
