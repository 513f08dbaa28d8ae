"""Sweep benchmark: a sweep's overhead against the same cells run in a plain loop.

Cells are runs of the paper's critical population (``scenarios.critical.CRITICAL``, 10^4
traders) measured by their variance only, so that a cell's time is the simulation's: one
point of a sweep, with as many replicates as cells. Each
configuration gets a fresh ``LocalCluster``; one warm-up sweep (numba cache load, first-touch
memory) runs on it before the clock starts.

The loop is what a user would write without the sweep, in a process of its own (a child
that runs nothing else, as a user's script would: the driver's process holds the cluster's
scheduler and client, whose threads would tick inside the loop), after the same warm-up as a
worker's (:data:`WARM_CELLS` cells of 1000 steps): for each cell, its generators from
``SeedSequence(seed, spawn_key=(0, replicate))``, ``FarmerModel(...)``, ``run(steps)``,
``np.var(model.datacollector.series["ret"])``, the per-cell work of the sweep's variance
measure (``model.results()`` would build a DataFrame the sweep does not: about 1% of a
10^5-step cell's CPU time, a cost the baseline should not carry). Its numbers equal the
sweep's: checked. With
more than one worker, ``workers`` such loops also run at once, each over a consecutive share
of the cells: the plain way to use the machine's cores without a sweep, which pays what two
simulations running side by side cost the hardware and nothing of the sweep's.

Each repeat times the loop, the parallel loops and the sweep, in an order alternated from
one repeat to the next. Reported per configuration, each a median over ``repeats`` repeats,
with its range over them (``<key>_min``, ``<key>_max``; the per-repeat values in
``<key>_all``; the overheads per repeat):

- ``cells_per_s``: finished cells over the wall time of the timed sweep;
- ``overhead``: ``wall x workers / loop wall - 1``, the share of worker time not spent on the
  cells' own work, against the loop of the same cells;
- ``cpu_overhead``: the same with CPU seconds (the workers', the driver's and its in-process
  scheduler's, against the loop's). The machine is shared, so a second worker may not get a
  whole core: CPU time does not depend on that, wall time does;
- ``cell_overhead``: ``(wall x workers - sum of the cells' own run times) / sum of run
  times``, the share of worker time outside ``run_cell`` (scheduling, transfer, files);
- ``parallel_overhead``, ``parallel_cpu_overhead`` (more than one worker): the sweep's wall
  and CPU time over those of the parallel loops, minus 1;
- ``hardware_share`` (more than one worker): the parallel loops' wall x workers over the
  loop's, minus 1: what running ``workers`` simulations side by side costs the machine (the
  shared cache, memory and cores), which a sweep on as many workers pays too;
- ``others_cores``: the CPU the rest of the machine used during the sweeps (``/proc/stat``
  minus this benchmark's processes, over the wall time; absent where there is no
  ``/proc/stat``): a wall figure taken while ``others_cores`` is well above 0 measured other
  programs as much as the sweep;
- ``quiet_repeats`` and ``quiet_<overhead>``: how many repeats had the rest of the machine
  below :data:`QUIET_CORES` in all their windows, and the overheads over those alone.

The targets of the sweep issue: two workers at least 1.7 times the throughput of one, for
cells of 10^6 steps; overhead below 5% at 10^5 steps. The configurations: 10^6-step cells on
1 and 2 workers, and 10^5-step cells on 2 workers and on 1 (where no second simulation runs
beside a cell, so that its overhead is the sweep's own). The timed window of a sweep is
``run_sweep`` itself, with its files; removing its folder afterwards is not timed.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

from .summary import add_spread, ratio_spread

__all__ = ["run", "print_table"]


def _spec(steps: int, cells: int, seed: int):
    from scenarios.critical import CRITICAL
    from scenarios.sweep import SweepSpec

    base = {k: v for k, v in CRITICAL.items() if k != "lag"}
    base["lag"] = "1:100"
    # One point, ``cells`` replicates: how a user asks for many runs of one market.
    return SweepSpec(base=base, points=[{}], seeds=cells, seed=seed, steps=steps,
                     measures={"variance": {}}, name=f"bench-{steps}")


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _others(machine: float | None, ours: float, wall: float) -> float | None:
    """Cores the rest of the machine used in a window: its CPU seconds less ours, over the
    window's wall time (the timed loops' windows count the idle cluster's ticks, about 0.02
    of a core, as the rest's)."""
    return None if machine is None else max(0.0, machine - ours) / wall


#: A repeat is quiet when the rest of the machine used less than this many cores in each of
#: its windows (the loop's, the parallel loops' and the sweep's).
QUIET_CORES = 0.1


def _machine_cpu() -> float | None:
    """CPU seconds every process of this machine has used since boot (None off Linux)."""
    try:
        with open("/proc/stat") as stat:
            ticks = [int(v) for v in stat.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")  # less idle, iowait


#: Warm-up cells of 1000 steps a loop's process runs before its first timed loop: what each
#: worker runs, on average, of the warm-up sweep (4 cells a worker).
WARM_CELLS = 4


def _cells(steps: int, first: int, count: int, seed: int = 2) -> dict:
    """The cells (replicates) ``first .. first + count - 1`` of ``_spec(steps, ..., seed)``,
    in a loop."""
    import numpy as np

    from market import FarmerModel
    from scenarios.critical import CRITICAL

    variances = []
    start, clock, cpu = time.time(), time.perf_counter(), _cpu()
    for replicate in range(first, first + count):
        model_ss, _ = np.random.SeedSequence(seed, spawn_key=(0, replicate)).spawn(2)
        model = FarmerModel(**CRITICAL, rng=np.random.default_rng(model_ss))
        model.run(steps, progress=False)
        variances.append(float(np.var(model.datacollector.series["ret"])))
    return {"wall_s": time.perf_counter() - clock, "cpu_s": _cpu() - cpu, "start": start,
            "end": time.time(), "variances": variances}


def _child(steps: int, first: int, count: int) -> None:
    """A loop's process: warm up, then one loop of the cells per ``go`` line on stdin."""
    _cells(1000, 0, WARM_CELLS, seed=1)
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() != "go":
            break
        print(json.dumps(_cells(steps, first, count)), flush=True)


class _Loops:
    """Plain loops in processes of their own: ``shares`` consecutive shares of the cells."""

    def __init__(self, steps: int, cells: int, shares: int):
        from .engine import child_command

        bounds = [cells * k // shares for k in range(shares + 1)]
        self.children = [subprocess.Popen(
            child_command("scenarios.bench.sweep", steps, lo, hi - lo), stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, text=True) for lo, hi in zip(bounds, bounds[1:])]
        for child in self.children:
            if child.stdout.readline().strip() != "ready":
                self.close()
                raise RuntimeError("bench sweep: a loop's process did not start")

    def run(self) -> dict:
        """One loop of every share at once: the wall time from the first start to the last
        end, the CPU seconds of them all and the variances in cell order."""
        machine = _machine_cpu()
        for child in self.children:
            child.stdin.write("go\n")
            child.stdin.flush()
        parts = [json.loads(child.stdout.readline()) for child in self.children]
        machine = None if machine is None else _machine_cpu() - machine
        wall = (max(p["end"] for p in parts) - min(p["start"] for p in parts)
                if len(parts) > 1 else parts[0]["wall_s"])
        cpu = sum(p["cpu_s"] for p in parts)
        return {"wall_s": wall, "cpu_s": cpu, "others_cores": _others(machine, cpu, wall),
                "variances": [v for p in parts for v in p["variances"]]}

    def close(self) -> None:
        for child in self.children:
            child.stdin.close()
            child.wait(timeout=60)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _sweep(client, workers: int, steps: int, cells: int) -> dict:
    from scenarios.sweep import run_sweep

    worker_cpu = client.run(_cpu)
    machine = _machine_cpu()
    with tempfile.TemporaryDirectory() as out:  # its removal is the benchmark's, not timed
        start, cpu = time.perf_counter(), _cpu()
        table = run_sweep(_spec(steps, cells, seed=2), out, client=client, progress=False)
        wall, cpu = time.perf_counter() - start, _cpu() - cpu
    machine = None if machine is None else _machine_cpu() - machine
    after = client.run(_cpu)
    cpu += sum(after[w] - worker_cpu.get(w, 0.0) for w in after)
    busy = float(table["seconds"].sum())
    return {"wall_s": wall, "cpu_s": cpu, "busy_s": busy,
            "others_cores": _others(machine, cpu, wall),
            "cell_s_median": float(statistics.median(table["seconds"])),
            "variances": table.sort_values(["point", "replicate"])["variance"].tolist()}


def _one(workers: int, steps: int, cells: int, repeats: int) -> dict:
    from scenarios.executor import dask_client
    from scenarios.sweep import run_sweep

    sweeps, loops, parallels = [], [], []
    with contextlib.ExitStack() as stack:
        loop = stack.enter_context(_Loops(steps, cells, 1))
        parallel = stack.enter_context(_Loops(steps, cells, workers)) if workers > 1 else None
        client = stack.enter_context(dask_client(workers=workers))
        with tempfile.TemporaryDirectory() as warm:
            run_sweep(_spec(1000, WARM_CELLS * workers, seed=1), warm, client=client,
                      progress=False)
        for k in range(max(1, repeats)):
            timings = [lambda: loops.append(loop.run()),
                       lambda: sweeps.append(_sweep(client, workers, steps, cells))]
            if parallel is not None:
                timings.insert(1, lambda: parallels.append(parallel.run()))
            for timing in timings if k % 2 == 0 else timings[::-1]:
                timing()
    if any(x["variances"] != loops[0]["variances"] for x in sweeps + loops + parallels):
        raise AssertionError("bench sweep: the sweep's cells differ from the loop's")
    row = {"workers": workers, "steps": steps, "cells": cells, "repeats": len(sweeps)}
    add_spread(row, "wall_s", [s["wall_s"] for s in sweeps])
    add_spread(row, "loop_wall_s", [x["wall_s"] for x in loops])
    row["cpu_s_all"] = [s["cpu_s"] for s in sweeps]
    row["loop_cpu_s_all"] = [x["cpu_s"] for x in loops]
    add_spread(row, "cells_per_s", [cells / s["wall_s"] for s in sweeps])
    row["cells_per_s"] = cells / row["wall_s"]  # the median wall's, as it always was
    row["cell_s_median"] = statistics.median(s["cell_s_median"] for s in sweeps)
    add_spread(row, "overhead", [s["wall_s"] * workers / x["wall_s"] - 1
                                 for s, x in zip(sweeps, loops)])
    add_spread(row, "cpu_overhead", [s["cpu_s"] / x["cpu_s"] - 1 for s, x in zip(sweeps, loops)])
    add_spread(row, "cell_overhead", [(s["wall_s"] * workers - s["busy_s"]) / s["busy_s"]
                                      for s in sweeps])
    if parallels:
        add_spread(row, "parallel_wall_s", [x["wall_s"] for x in parallels])
        # What two simulations side by side cost the hardware, with no sweep at all.
        add_spread(row, "hardware_share", [p["wall_s"] * workers / x["wall_s"] - 1
                                           for p, x in zip(parallels, loops)])
        add_spread(row, "parallel_overhead", [s["wall_s"] / x["wall_s"] - 1
                                              for s, x in zip(sweeps, parallels)])
        add_spread(row, "parallel_cpu_overhead", [s["cpu_s"] / x["cpu_s"] - 1
                                                  for s, x in zip(sweeps, parallels)])
    others = [s["others_cores"] for s in sweeps]
    if None not in others:
        add_spread(row, "others_cores", others)
        # The repeats no other program disturbed, and the overheads over them alone.
        windows = [sweeps, loops] + ([parallels] if parallels else [])
        quiet = [k for k in range(len(sweeps))
                 if max(w[k]["others_cores"] for w in windows) < QUIET_CORES]
        row["quiet_repeats"] = len(quiet)
        for key in ("overhead", "cpu_overhead", "parallel_overhead", "parallel_cpu_overhead"):
            if quiet and key in row:
                add_spread(row, f"quiet_{key}", [row[f"{key}_all"][k] for k in quiet])
    return row


def run(quick: bool = False, echo: bool = True, repeats: int = 3) -> dict:
    """Time sweeps of 10^6-step cells on 1 and 2 workers, and of 10^5-step cells on 2 and 1
    (one worker: the sweep's own overhead, with no second simulation beside the cells)."""
    big, cells = (100_000, 4) if quick else (1_000_000, 8)
    rows = [_one(1, big, cells, repeats), _one(2, big, cells, repeats),
            _one(2, 100_000, 4 * cells, repeats), _one(1, 100_000, 4 * cells, repeats)]
    # Throughput of 2 workers over 1 = the 1-worker sweep's wall over the 2-worker one's.
    speedup, low, high = ratio_spread(rows[0]["wall_s_all"], rows[1]["wall_s_all"])
    result = {"rows": rows, "speedup_2_vs_1": rows[1]["cells_per_s"] / rows[0]["cells_per_s"],
              "speedup_2_vs_1_min": low, "speedup_2_vs_1_max": high,
              "targets": {"speedup_2_vs_1": 1.7, "overhead_at_1e5": 0.05}}
    if echo:
        print_table(result)
    return result


def print_table(result: dict) -> None:
    def pct(row, key):
        return f"{row[key]:>9.1%}" if key in row else f"{'-':>9}"

    print(f"\n{'workers':>8}{'steps':>11}{'cells':>7}{'wall s':>9}{'loop s':>9}{'cells/s':>9}"
          f"{'cell s':>8}{'overhead':>10}{'cpu ovh':>9}{'cell ovh':>10}{'par ovh':>9}"
          f"{'par cpu':>9}{'hw':>8}{'others':>8}")
    for r in result["rows"]:
        others = f"{r['others_cores']:>8.2f}" if "others_cores" in r else f"{'-':>8}"
        print(f"{r['workers']:>8}{r['steps']:>11,}{r['cells']:>7}{r['wall_s']:>9.2f}"
              f"{r['loop_wall_s']:>9.2f}{r['cells_per_s']:>9.3f}{r['cell_s_median']:>8.2f}"
              f"{r['overhead']:>9.1%}{r['cpu_overhead']:>9.1%}{r['cell_overhead']:>10.1%}"
              f"{pct(r, 'parallel_overhead')}{pct(r, 'parallel_cpu_overhead')}"
              f"{pct(r, 'hardware_share')[1:]}{others}")
        if r.get("quiet_repeats"):
            print(f"{'':>8} quiet repeats (the rest of the machine < {QUIET_CORES} core): "
                  f"{r['quiet_repeats']} of {r['repeats']}, overhead {r['quiet_overhead']:.1%}, "
                  f"cpu {r['quiet_cpu_overhead']:.1%}"
                  + (f", par {r['quiet_parallel_overhead']:.1%}, par cpu "
                     f"{r['quiet_parallel_cpu_overhead']:.1%}" if "quiet_parallel_overhead" in r
                     else ""))
    print(f"medians of {result['rows'][0]['repeats']} alternated runs; overhead = sweep wall "
          f"x workers / loop wall - 1 (target < {result['targets']['overhead_at_1e5']:.0%} at "
          f"10^5 steps); par = against as many plain loops at once as workers; hw = those loops' "
          f"wall x workers over the loop's (the hardware's share, no sweep); others = cores "
          f"the rest of the machine used during the sweeps; sweep throughput, 2 workers "
          f"against 1: {result['speedup_2_vs_1']:.2f}x (target "
          f"{result['targets']['speedup_2_vs_1']}x)")


def main(argv=None):
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["--child"]:
        _child(*(int(a) for a in args[1:4]))
        return
    print(json.dumps(run(), indent=2))


if __name__ == "__main__":
    main()
