"""Engine benchmark: plain Mesa model vs the agent engine vs the compiled engine.

Each measurement runs in its own fresh Python process (the ``--child`` mode of this module),
so that peak memory (``VmHWM``, see :func:`peak_rss_kb`) belongs to that configuration alone and the compiled
engine's start-up shows what a new process pays: the first child compiles into an empty numba
cache (compile time), later children load it (cache reuse). A child imports the very copy of
the package the parent runs (a checkout or an installed ``site-packages``), from any working
directory.

The plain Mesa model (:mod:`scenarios.bench.plain_mesa`) is the market as a Mesa user would
write it: one agent per trader, ``agents.do("step")``, activity from ``model.random``. The
``floor`` rows time :mod:`scenarios.bench.engine_floor` on the same population: the draws of
the active set and one pass that reads two fields and writes one of each active row, a floor
under the compiled engine's step (:func:`floor_ratios`), measured in the same run. The
``floor_fill`` rows time the same floor whose pass books each active row's fill as well, the
five fields the engine's fill writes (at 10^6 traders inside the draws, prefetched as the
engine prefetches): what the engine's step costs at least, before its orders, sums, series
and noise.

Populations: half value investors, half trend followers with lags uniform on 1..100, activity
p = 0.01, lambda = 1, sigma_eta = 0.1: the paper's critical population, c = 0.08 at N = 10^4.
At other N the same capital makes the market explode (N = 10^5) or go quiet, so c is scaled
to keep it near the edge and finite over the benchmark's runs (checked with seed 1):
``c = 0.08 (10^4/N)^(1/2)`` for N <= 10^4 (this keeps the variance of the active value-minus-
trend capital, N p c^2, at the paper's value) and ``c = 0.08 (10^4/N)^(3/4)`` above. Should a
run still diverge, the child builds a new market with the next seed and carries on timing;
the row counts such restarts. The cost of a step depends on the number of active traders, not
on the values they trade.

Timings are medians over ``repeats`` consecutive runs of the same market in one process, with
their range (``<key>_min``, ``<key>_max``; the per-repeat values in ``<key>_all``), in
wall time and in the process's CPU time (on a busy shared machine a process can get half a
core, which doubles its wall time but not its CPU time); compare the rows of one table, not
tables of different days.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

from .summary import add_spread, ratio_spread

PAPER_N = 10_000
PAPER_C = 0.08
ACTIVITY = 0.01

# (implementation, traders, steps per timed repeat)
FULL = [
    ("plain_mesa", 1_000, 1_000), ("plain_mesa", 10_000, 100), ("plain_mesa", 100_000, 10),
    ("agents", 1_000, 20_000), ("agents", 10_000, 3_000), ("agents", 100_000, 300),
    ("compiled", 1_000, 2_000_000), ("compiled", 10_000, 1_000_000),
    ("compiled", 100_000, 100_000), ("compiled", 1_000_000, 10_000),
    ("floor", 10_000, 1_000_000), ("floor", 1_000_000, 10_000),
    ("floor_fill", 10_000, 1_000_000), ("floor_fill", 1_000_000, 10_000),
]
QUICK = [
    ("plain_mesa", 1_000, 100), ("plain_mesa", 10_000, 10),
    ("agents", 1_000, 1_000), ("agents", 10_000, 200),
    ("compiled", 1_000, 100_000), ("compiled", 10_000, 50_000),
    ("floor", 10_000, 50_000), ("floor_fill", 10_000, 50_000),
]


def capital_for(n_traders: int) -> float:
    ratio = PAPER_N / n_traders
    return PAPER_C * (ratio**0.5 if n_traders <= PAPER_N else ratio**0.75)


def peak_rss_kb() -> int:
    """This process's peak resident set size in kB, its own since its ``exec``.

    ``VmHWM`` of ``/proc/self/status`` where there is one (Linux). ``ru_maxrss`` is only the
    fallback: Linux carries the parent's resident size at the fork into a child's
    ``ru_maxrss`` (through the ``exec``), so a child of a large parent would report the
    parent's size.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak // 1024 if sys.platform == "darwin" else peak  # bytes on macOS


def time_runs(advance, steps: int, repeats: int) -> tuple[float, list, list]:
    """``advance(1)`` once (the compiled engine compiles or loads its cache there), then
    ``repeats`` timed calls of ``advance(steps)``: ``(first step s, wall times, CPU times)``."""
    t1 = time.perf_counter()
    advance(1)
    first = time.perf_counter() - t1
    times, cpu_times = [], []
    for _ in range(repeats):
        t, cpu = time.perf_counter(), time.process_time()
        advance(steps)
        times.append(time.perf_counter() - t)
        cpu_times.append(time.process_time() - cpu)
    return first, times, cpu_times


def _market(n_traders: int, seed: int):
    """The benchmark's population (module docstring) as a ``FarmerModel``: what the engines
    run and the floor kernel's book."""
    from market import FarmerModel

    return FarmerModel(n_traders // 2, n_traders - n_traders // 2,
                       capital=capital_for(n_traders), activity=ACTIVITY, lag=(1, 100),
                       rng=seed)


def _child(impl: str, n_traders: int, steps: int, repeats: int) -> dict:
    """Build one market, time ``repeats`` runs of ``steps`` steps, report as a dict."""
    rss0 = peak_rss_kb()
    restarts = []
    t0 = time.perf_counter()
    c = capital_for(n_traders)
    if impl == "plain_mesa":
        from scenarios.bench.plain_mesa import make

        model = make(n_traders, c, ACTIVITY, seed=1)
        build = time.perf_counter() - t0

        def advance(k):
            for _ in range(k):
                model.step()
    elif impl in ("floor", "floor_fill"):
        from .engine_floor import FloorMarket

        floor = FloorMarket(_market(n_traders, 1))
        build = time.perf_counter() - t0
        fill = impl == "floor_fill"

        def advance(k):
            floor.run(k, fill=fill)
    else:
        from market import MarketDivergence

        model = _market(n_traders, 1)
        build = time.perf_counter() - t0

        def advance(k):
            nonlocal model
            while k > 0:
                before = model.steps
                try:
                    model.run(k, engine=impl, progress=False)
                    k = 0
                except MarketDivergence:
                    k -= model.steps - before
                    restarts.append(model.steps)
                    model = _market(n_traders, 1 + len(restarts))

    first, times, cpu_times = time_runs(advance, steps, repeats)
    rss1 = peak_rss_kb()
    row = {
        "impl": impl, "traders": n_traders, "capital": c, "activity": ACTIVITY,
        "steps_per_repeat": steps, "repeats": repeats,
    }
    add_spread(row, "us_per_step", times, 1e6 / steps)
    add_spread(row, "cpu_us_per_step", cpu_times, 1e6 / steps)
    add_spread(row, "trader_steps_per_s", [n_traders * steps / t for t in times])
    row.update({
        "build_s": build, "first_step_s": first,
        "peak_rss_mb": rss1 / 1024, "rss_growth_mb": (rss1 - rss0) / 1024,
        "restarts": len(restarts),
    })
    return row


#: Where the ``scenarios`` package (and ``market``, installed beside it) was imported from.
PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: The child's program: import this module from ``PROJECT_ROOT`` first, whatever the working
#: directory, so the child times the same code as the parent (checkout or installed).
_CHILD_PATH = "import sys, importlib; sys.path.insert(0, sys.argv.pop(1)); "
_CHILD = _CHILD_PATH + "importlib.import_module(sys.argv.pop(1)).main(sys.argv[1:])"


def child_command(module: str, *args) -> list:
    """The command that runs ``module.main(["--child", *args])`` in a new Python process,
    importing the code from :data:`PROJECT_ROOT`."""
    return [sys.executable, "-c", _CHILD, PROJECT_ROOT, module, "--child", *map(str, args)]


def cli_command(*args) -> list:
    """The command that runs the package's command line (``farmer-abm *args``) in a new
    Python process, importing the code from :data:`PROJECT_ROOT`."""
    program = _CHILD_PATH + "from scenarios.cli import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", program, PROJECT_ROOT, *map(str, args)]


def spawn_child(module: str, args, cache_dir: str, what: str) -> dict:
    """Run ``module.main(["--child", *args])`` in a new process (the numba cache in
    ``cache_dir``) and return the JSON its last line prints; ``what`` names it in an error."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    cmd = child_command(module, *args)
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"benchmark child {what} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _spawn(impl, n_traders, steps, repeats, cache_dir) -> dict:
    return spawn_child("scenarios.bench.engine", (impl, n_traders, steps, repeats), cache_dir,
                       f"{impl} N={n_traders}")


def progress(text: str) -> None:
    """Show what is being timed on a terminal's stderr, overwritten by the next line."""
    if sys.stderr.isatty():
        print(f"\r\033[K{text}", end="", file=sys.stderr, flush=True)


def run(quick: bool = False, repeats: int = 3, echo: bool = True) -> dict:
    """Run every configuration side by side; return rows, compile times and ratios."""
    plan = QUICK if quick else FULL
    rows = []
    with tempfile.TemporaryDirectory(prefix="farmer-numba-cache-") as cache:
        # A cold process compiles into the empty cache; the next one reuses it.
        if echo:
            progress("bench: compiled engine start-up")
        cold = _spawn("compiled", 1_000, 10, 1, cache)
        warm = _spawn("compiled", 1_000, 10, 1, cache)
        for impl, n, steps in plan:
            if echo:
                progress(f"bench: {impl} N={n:,} ({repeats} x {steps:,} steps)")
            rows.append(_spawn(impl, n, steps, repeats, cache))
        if echo:
            progress("")
    ratios = [{"impl": impl, **r} for n in sorted({r["traders"] for r in rows})
              for impl in ("agents", "compiled")
              for r in _ratio(rows, n, "plain_mesa", impl, "speedup_vs_plain_mesa")]
    result = {
        "rows": rows,
        "floor_ratios": floor_ratios(rows),
        "floor_fill_ratios": floor_ratios(rows, floor="floor_fill"),
        "compile": {"cold_first_step_s": cold["first_step_s"],
                    "cached_first_step_s": warm["first_step_s"]},
        "speedups": ratios,
        "targets": {
            # issue 21: <= 0.9 us a step at 10^4 traders, <= 150 us at 10^6
            "compiled_us_per_step_at_1e4": 0.9,
            "compiled_us_per_step_at_1e6": 150,
            "compiled_speedup_vs_plain_mesa_at_1e4": 2000,
            "agents_speedup_vs_plain_mesa": 10,
        },
    }
    if echo:
        print_table(result)
    return result


def _ratio(rows: list, n: int, num: str, den: str, key: str) -> list:
    """``[{traders, key, key_min, key_max, repeats}]`` for the time per step of ``num`` over
    that of ``den`` at ``n`` traders (:func:`ratio_spread` of their repeats), or ``[]`` when
    one of them was not timed there."""
    by = {(r["impl"], r["traders"]): r for r in rows}
    a, b = by.get((num, n)), by.get((den, n))
    if a is None or b is None:
        return []
    med, low, high = ratio_spread(a["us_per_step_all"], b["us_per_step_all"])
    return [{"traders": n, key: med, f"{key}_min": low, f"{key}_max": high,
             "repeats": min(a["repeats"], b["repeats"])}]


def floor_ratios(rows: list, floor: str = "floor") -> list:
    """The compiled engine's time per step over the floor kernel's
    (:mod:`scenarios.bench.engine_floor`; ``floor="floor_fill"``: the floor that books the
    fills), at each size where both were timed: the ratio of the medians, with the range over
    every pairing of their repeats, under the key ``compiled_over_<floor>``."""
    return [r for n in sorted({r["traders"] for r in rows})
            for r in _ratio(rows, n, "compiled", floor, f"compiled_over_{floor}")]


def print_table(result: dict) -> None:
    print()
    print(f"{'engine':<11}{'traders':>10}{'us/step':>13}{'cpu us/step':>13}{'trader-steps/s':>16}"
          f"{'peak RSS MB':>13}{'build s':>9}")
    for r in result["rows"]:
        print(f"{r['impl']:<11}{r['traders']:>10,}{r['us_per_step']:>13.3f}"
              f"{r['cpu_us_per_step']:>13.3f}{r['trader_steps_per_s']:>16.3e}"
              f"{r['peak_rss_mb']:>13.1f}{r['build_s']:>9.2f}")
    print("(us/step: wall time; cpu us/step: this process's CPU time, which other load on a "
          "shared machine inflates less)")
    c = result["compile"]
    print(f"\ncompiled engine, first step in a new process: {c['cold_first_step_s']:.2f} s with "
          f"an empty numba cache, {c['cached_first_step_s']:.2f} s reusing it")
    for s in result["speedups"]:
        print(f"{s['impl']:>9} engine at N={s['traders']:,}: "
              f"{s['speedup_vs_plain_mesa']:,.0f}x faster per step than the plain Mesa model")
    for f in result.get("floor_ratios", []):
        print(f" compiled engine at N={f['traders']:,}: {f['compiled_over_floor']:.2f}x the "
              f"floor kernel's time per step")
    for f in result.get("floor_fill_ratios", []):
        print(f" compiled engine at N={f['traders']:,}: {f['compiled_over_floor_fill']:.2f}x "
              f"the time per step of the floor kernel that books the fills")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", nargs=4, metavar=("IMPL", "N", "STEPS", "REPEATS"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.child:
        impl, n, steps, repeats = args.child
        print(json.dumps(_child(impl, int(n), int(steps), int(repeats))))
        return
    result = run(quick=args.quick, repeats=args.repeats, echo=not args.json)
    if args.json:
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
